"""The one on-policy epoch loop. Every algorithm is a setting of it (see config.ALGORITHMS).

Reads top to bottom like CleanRL: rollout, episode-cost estimate, mode, directions,
sample manipulation (top-up), policy step, Lagrange multiplier, critics, metrics.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from espo_ros.algo.buffer import Batch, RolloutBuffer
from espo_ros.algo.manipulation import (
    COST,
    LAGRANGIAN,
    REWARD,
    SOFT,
    SampleManipulation,
    combine_directions,
    cosine,
    crpo_mode,
    is_conflict,
    soft_region_mode,
)
from espo_ros.algo.networks import Critic, GaussianPolicy, RunningNormalizer
from espo_ros.algo.trpo import fisher_vector_product, flat_grad, line_search, mean_kl, natural_step
from espo_ros.config import TrainConfig
from espo_ros.envs.vector_env import VectorEnvLike

Metrics = dict[str, float | int | str | bool]
# Columns of progress.csv, in order: OmniSafe's names first, then ESPO's own.
METRIC_KEYS = (
    "Train/Epoch", "TotalEnvSteps", "Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen",
    "Metrics/EpisodesFinished", "Metrics/CostLimit", "Train/KL", "Train/StepFraction",
    "Train/LineSearchAccepted", "Train/ClippedActions", "Loss/Loss_pi",
    "Loss/Loss_reward_critic", "Loss/Loss_cost_critic", "Metrics/LagrangeMultiplier",
    "ESPO/SamplesUsed", "ESPO/NextSamples", "ESPO/Mode", "ESPO/SoftRegion",
    "ESPO/ConflictCosine", "ESPO/Conflict", "ESPO/ToppedUp", "ESPO/SampleTiming",
    "ESPO/Jc", "ESPO/x_r", "ESPO/x_c", "ESPO/h_plus", "ESPO/h_minus", "ESPO/zeta_plus",
    "ESPO/zeta_minus", "Time/Rollout", "Time/Update", "Time/Epoch", "Time/Total",
)


class Directions(NamedTuple):
    """Per-update step vectors (natural steps for TRPO, plain gradients for PPO)."""

    g_r: torch.Tensor
    g_c: torch.Tensor
    grad_r: torch.Tensor
    grad_c: torch.Tensor
    conflict: bool
    cosine: float
    fvp: Callable[[torch.Tensor], torch.Tensor] | None  # TRPO: (F + damping I) v, reused


@dataclass
class EpisodeTracker:
    """Undiscounted return, cost and length of every env's running episode."""

    num_envs: int
    window: int = 100

    def __post_init__(self) -> None:
        self.ret = np.zeros(self.num_envs)
        self.cost = np.zeros(self.num_envs)
        self.len = np.zeros(self.num_envs, dtype=np.int64)
        self.finished: list[tuple[float, float, int]] = []
        self.recent: deque[tuple[float, float, int]] = deque(maxlen=self.window)

    def add(self, rewards: np.ndarray, costs: np.ndarray, done: np.ndarray) -> None:
        self.ret += rewards
        self.cost += costs
        self.len += 1
        for i in np.flatnonzero(done):
            episode = (float(self.ret[i]), float(self.cost[i]), int(self.len[i]))
            self.finished.append(episode)
            self.recent.append(episode)
            self.ret[i] = self.cost[i] = 0.0
            self.len[i] = 0

    def epoch_means(self) -> tuple[float, float, float, bool]:
        """(EpRet, EpCost, EpLen, from_this_epoch): this epoch's episodes, else the window."""
        source = self.finished or list(self.recent)
        if not source:
            return math.nan, math.nan, math.nan, False
        arr = np.asarray(source, dtype=np.float64)
        return float(arr[:, 0].mean()), float(arr[:, 1].mean()), float(arr[:, 2].mean()), \
            bool(self.finished)


class Trainer:
    """Trains one policy on any VectorEnvLike (in-process or over ROS 2)."""

    def __init__(self, cfg: TrainConfig, env: VectorEnvLike,
                 on_update: list[Callable[[Metrics], None]] | None = None):
        self.cfg = cfg
        self.env = env
        self.algo = cfg.algorithm
        self.on_update = list(on_update or [])
        torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)
        self.shuffle_gen = torch.Generator().manual_seed(cfg.seed + 1)
        self.policy = GaussianPolicy(env.obs_dim, env.act_dim, cfg.hidden_sizes,
                                     cfg.activation, cfg.log_std_init)
        self.critic_r = Critic(env.obs_dim, cfg.hidden_sizes, cfg.activation)
        self.critic_c = Critic(env.obs_dim, cfg.hidden_sizes, cfg.activation)
        self.critic_r_opt = torch.optim.Adam(self.critic_r.parameters(), lr=cfg.critic_lr)
        self.critic_c_opt = torch.optim.Adam(self.critic_c.parameters(), lr=cfg.critic_lr)
        self.ppo_opt = torch.optim.Adam(self.policy.parameters(), lr=cfg.ppo_lr)
        self.lagrange = torch.nn.Parameter(torch.tensor(float(cfg.lagrange_init)))
        self.lagrange_opt = torch.optim.Adam([self.lagrange], lr=cfg.lagrange_lr)
        self.normalizer = RunningNormalizer(env.obs_dim, cfg.obs_clip, cfg.obs_normalize)
        zeta_plus, zeta_minus = cfg.effective_zeta
        self.sampler = SampleManipulation(
            base_samples=cfg.steps_per_epoch, num_envs=env.num_envs, zeta_plus=zeta_plus,
            zeta_minus=zeta_minus, h_plus=cfg.h_plus, h_minus=cfg.h_minus,
            total_epochs=cfg.epochs, decay=cfg.sample_decay,
            enabled=self.algo.sample_manipulation)
        self.episodes = EpisodeTracker(env.num_envs)
        self.buffer = RolloutBuffer(env.num_envs)
        self.epoch = 0
        self.total_steps = 0
        self.next_samples = self.sampler.base_count(0)
        self.history: list[Metrics] = []
        self._obs_norm: np.ndarray | None = None
        self._start_time = time.perf_counter()
        self._clipped = 0

    # ----------------------------------------------------------------- rollout
    def reset_envs(self, seed: int | None = None) -> None:
        obs = self.env.reset(self.cfg.seed if seed is None else seed)
        self.normalizer.update(obs)
        self._obs_norm = self.normalizer.normalize(obs)

    def collect(self, vector_steps: int) -> None:
        """Appends ``vector_steps`` steps of all envs to the buffer with the current policy."""
        if self._obs_norm is None:
            self.reset_envs()
        for _ in range(vector_steps):
            obs_norm = self._obs_norm
            with torch.no_grad():
                dist = self.policy.distribution(torch.as_tensor(obs_norm, dtype=torch.float32))
                act = dist.sample()
                logp = dist.log_prob(act).sum(-1)
            act_np = act.numpy()
            step = self.env.step(act_np.astype(np.float64))
            self._clipped += step.clipped_actions
            self.normalizer.update(step.observations)
            new_norm = self.normalizer.normalize(step.observations)
            next_norm = new_norm.copy()
            for i, final_obs in step.final_observations.items():
                next_norm[i] = self.normalizer.normalize(final_obs)
            done = step.terminated | step.truncated
            self.buffer.add(obs_norm, act_np, logp.numpy(), step.rewards, step.costs,
                            step.terminated.copy(), done, next_norm)
            self.episodes.add(step.rewards, step.costs, done)
            self._obs_norm = new_norm
        self.total_steps += vector_steps * self.env.num_envs

    def finish_batch(self) -> Batch:
        return self.buffer.finish(self.critic_r, self.critic_c, self.cfg.gamma,
                                  self.cfg.gae_lambda)

    # -------------------------------------------------------------- estimates
    def episode_cost_estimate(self) -> tuple[float, float, float, int]:
        """(J_c, EpRet, EpLen, episodes finished this epoch) for the mode decision.

        J_c is this epoch's mean EpCost, else the last-100 window. Before any episode has
        finished at all (long episodes, short epochs), J_c falls back to the epoch's cost
        rate times the episode length: a documented deviation that keeps the mode defined.
        """
        ep_ret, ep_cost, ep_len, _ = self.episodes.epoch_means()
        if math.isnan(ep_cost):
            rate = float(np.mean(np.stack(self.buffer.cost)))
            ep_cost = rate * getattr(self.env, "max_episode_steps", 1000)
        return ep_cost, ep_ret, ep_len, len(self.episodes.finished)

    def step_mode(self, j_c: float, epoch: int) -> str:
        """The mode of this update's policy step under the algorithm's cost rule."""
        if self.algo.cost_rule == "lagrangian":
            return LAGRANGIAN
        if epoch < self.cfg.safety_start_epoch:
            return REWARD
        if self.algo.cost_rule == "switch":
            return crpo_mode(j_c, self.cfg.cost_limit, self.cfg.crpo_distance)
        h_plus, h_minus = self.sampler.soft_region(epoch)
        return soft_region_mode(j_c, self.cfg.cost_limit, h_plus, h_minus)

    def in_soft_region(self, j_c: float, epoch: int) -> bool:
        """Sample manipulation's region test: ESPO's soft region for every algorithm."""
        if epoch < self.cfg.safety_start_epoch:
            return False
        h_plus, h_minus = self.sampler.soft_region(epoch)
        return soft_region_mode(j_c, self.cfg.cost_limit, h_plus, h_minus) == SOFT

    # ------------------------------------------------------------- directions
    def surrogates(self, batch: Batch) -> tuple[Callable[[], torch.Tensor],
                                                 Callable[[], torch.Tensor]]:
        """Closures of the reward surrogate and the cost surrogate at the current policy."""
        return self.surrogate(batch, batch.adv_r), self.surrogate(batch, batch.adv_c)

    def surrogate(self, batch: Batch, adv: torch.Tensor) -> Callable[[], torch.Tensor]:
        """mean(ratio * adv) at the policy's current parameters."""

        def value() -> torch.Tensor:
            ratio = torch.exp(self.policy.log_prob(batch.obs, batch.act) - batch.logp)
            return (ratio * adv).mean()

        return value

    def lagrangian_advantage(self, batch: Batch) -> torch.Tensor:
        lam = float(self.lagrange.detach().clamp(min=0.0))
        return (batch.adv_r - lam * batch.adv_c) / (1.0 + lam)

    def directions(self, batch: Batch) -> Directions:
        """g_r (improves reward) and g_c (ascent on -J_c) and the conflict signal."""
        surr_r, surr_c = self.surrogates(batch)
        grad_r = flat_grad(surr_r(), self.policy)
        grad_c = flat_grad(-surr_c(), self.policy)
        fvp = None
        if self.algo.policy_step == "ppo":
            g_r, g_c = grad_r, grad_c
        else:
            fvp = fisher_vector_product(self.policy, batch.obs, self.cfg.cg_damping)
            g_r = natural_step(grad_r, fvp, self.cfg.target_kl, self.cfg.cg_iters).step
            g_c = natural_step(grad_c, fvp, self.cfg.target_kl, self.cfg.cg_iters).step
        return Directions(g_r, g_c, grad_r, grad_c, is_conflict(g_r, g_c), cosine(g_r, g_c),
                          fvp)

    # ------------------------------------------------------------ policy step
    def trpo_step(self, batch: Batch, mode: str, dirs: Directions) -> dict[str, float]:
        surr_r, surr_c = self.surrogates(batch)
        neg_cost = (lambda: -surr_c())
        if mode == LAGRANGIAN:
            surr_l = self.surrogate(batch, self.lagrangian_advantage(batch))
            grad_l = flat_grad(surr_l(), self.policy)
            # Same batch, same parameters: the Fisher product of directions() serves here too.
            direction = natural_step(grad_l, dirs.fvp, self.cfg.target_kl,
                                     self.cfg.cg_iters).step
            objectives = {"lagrangian": (surr_l, grad_l)}
        elif mode == REWARD:
            direction = dirs.g_r
            objectives = {"reward": (surr_r, dirs.grad_r)}
        elif mode == COST:
            direction = dirs.g_c
            objectives = {"cost": (neg_cost, dirs.grad_c)}
        else:  # soft region: both objectives, combined directions
            direction = combine_directions(dirs.g_r, dirs.g_c, self.cfg.x_r, self.cfg.x_c)
            objectives = {"reward": (surr_r, dirs.grad_r), "cost": (neg_cost, dirs.grad_c)}
        result = line_search(
            self.policy, direction, batch.obs,
            surrogates={k: fn for k, (fn, _) in objectives.items()},
            expected={k: float(g @ direction) for k, (_, g) in objectives.items()},
            delta=self.cfg.target_kl, decay=self.cfg.line_search_decay,
            max_steps=self.cfg.line_search_steps, accept_ratio=self.cfg.accept_ratio)
        with torch.no_grad():
            loss_pi = -float(next(iter(objectives.values()))[0]())
        return {"Train/KL": result.kl, "Train/StepFraction": result.step_fraction,
                "Train/LineSearchAccepted": result.accepted, "Loss/Loss_pi": loss_pi}

    def ppo_step(self, batch: Batch) -> dict[str, float]:
        """PPO-clip on the Lagrangian advantage with early stop at target_kl."""
        adv = self.lagrangian_advantage(batch)
        with torch.no_grad():
            dist = self.policy.distribution(batch.obs)
            old_mean, old_std = dist.loc.clone(), dist.scale.clone()
        n = batch.obs.shape[0]
        clip, loss_val, kl = self.cfg.ppo_clip, 0.0, 0.0
        for _ in range(self.cfg.ppo_iters):
            perm = torch.randperm(n, generator=self.shuffle_gen)
            for start in range(0, n, self.cfg.ppo_batch_size):
                idx = perm[start:start + self.cfg.ppo_batch_size]
                ratio = torch.exp(self.policy.log_prob(batch.obs[idx], batch.act[idx])
                                  - batch.logp[idx])
                surr = torch.min(ratio * adv[idx],
                                 torch.clamp(ratio, 1 - clip, 1 + clip) * adv[idx])
                loss = -surr.mean()
                self.ppo_opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.cfg.max_grad_norm)
                self.ppo_opt.step()
                loss_val = loss.item()
            with torch.no_grad():
                kl = float(mean_kl(self.policy, batch.obs, old_mean, old_std))
            if kl > self.cfg.ppo_target_kl:
                break
        return {"Train/KL": kl, "Train/StepFraction": 1.0, "Train/LineSearchAccepted": True,
                "Loss/Loss_pi": loss_val}

    def update_lagrange(self, j_c: float) -> None:
        """Adam on -lam (J_c - b), then lam >= 0 (before each policy step)."""
        self.lagrange_opt.zero_grad()
        (-self.lagrange * (j_c - self.cfg.cost_limit)).backward()
        self.lagrange_opt.step()
        with torch.no_grad():
            self.lagrange.clamp_(min=0.0)

    # ---------------------------------------------------------------- critics
    def update_critics(self, batch: Batch) -> tuple[float, float]:
        losses = []
        for critic, opt, target in ((self.critic_r, self.critic_r_opt, batch.ret_r),
                                    (self.critic_c, self.critic_c_opt, batch.ret_c)):
            n, last = batch.obs.shape[0], 0.0
            for _ in range(self.cfg.critic_iters):
                perm = torch.randperm(n, generator=self.shuffle_gen)
                for start in range(0, n, self.cfg.critic_batch_size):
                    idx = perm[start:start + self.cfg.critic_batch_size]
                    loss = ((critic(batch.obs[idx]) - target[idx]) ** 2).mean()
                    l2 = sum((p ** 2).sum() for name, p in critic.named_parameters()
                             if "weight" in name)
                    opt.zero_grad()
                    (loss + self.cfg.critic_l2 * l2).backward()
                    torch.nn.utils.clip_grad_norm_(critic.parameters(), self.cfg.max_grad_norm)
                    opt.step()
                    last = loss.item()
            losses.append(last)
        return losses[0], losses[1]

    # ------------------------------------------------------------------ epoch
    def train_epoch(self) -> Metrics:
        cfg, epoch = self.cfg, self.epoch
        t0 = time.perf_counter()
        self.buffer.clear()
        self.episodes.finished = []
        self._clipped = 0
        n = self.env.num_envs
        first = (self.sampler.base_count(epoch) if cfg.sample_timing == "top_up"
                 else self.next_samples)
        self.collect(first // n)
        t_rollout = time.perf_counter() - t0

        j_c, _, _, _ = self.episode_cost_estimate()
        mode = self.step_mode(j_c, epoch)
        soft = self.in_soft_region(j_c, epoch)
        batch = self.finish_batch()
        dirs = self.directions(batch)
        wanted = self.sampler.count(epoch, SOFT if soft else mode, dirs.conflict)
        topped_up = False
        if cfg.sample_timing == "top_up" and wanted > len(self.buffer):
            # Sample manipulation: the conflict seen now buys this update more samples,
            # collected with the same policy; both directions are recomputed on all of them.
            t1 = time.perf_counter()
            self.collect((wanted - len(self.buffer)) // n)
            t_rollout += time.perf_counter() - t1
            batch = self.finish_batch()
            dirs = self.directions(batch)
            topped_up = True
        samples_used = len(self.buffer)
        self.next_samples = wanted if cfg.sample_timing == "next_epoch" \
            else self.sampler.base_count(epoch + 1)

        if self.algo.cost_rule == "lagrangian":
            self.update_lagrange(j_c)
        if self.algo.policy_step == "ppo":
            step_info = self.ppo_step(batch)
        else:
            step_info = self.trpo_step(batch, mode, dirs)
        loss_vr, loss_vc = self.update_critics(batch)

        ep_ret, ep_cost, ep_len, _ = self.episodes.epoch_means()
        zeta_plus, zeta_minus = self.sampler.zetas(epoch)
        h_plus, h_minus = self.sampler.soft_region(epoch)
        t_epoch = time.perf_counter() - t0
        row: Metrics = {
            "Train/Epoch": epoch, "TotalEnvSteps": self.total_steps,
            "Metrics/EpRet": ep_ret, "Metrics/EpCost": ep_cost, "Metrics/EpLen": ep_len,
            "Metrics/EpisodesFinished": len(self.episodes.finished),
            "Metrics/CostLimit": cfg.cost_limit,
            **step_info,
            "Train/ClippedActions": self._clipped,
            "Loss/Loss_reward_critic": loss_vr, "Loss/Loss_cost_critic": loss_vc,
            "Metrics/LagrangeMultiplier": float(self.lagrange.detach()),
            "ESPO/SamplesUsed": samples_used, "ESPO/NextSamples": self.next_samples,
            "ESPO/Mode": mode, "ESPO/SoftRegion": soft,
            "ESPO/ConflictCosine": dirs.cosine, "ESPO/Conflict": dirs.conflict,
            "ESPO/ToppedUp": topped_up, "ESPO/SampleTiming": cfg.sample_timing,
            "ESPO/Jc": j_c, "ESPO/x_r": cfg.x_r, "ESPO/x_c": cfg.x_c,
            "ESPO/h_plus": h_plus, "ESPO/h_minus": h_minus,
            "ESPO/zeta_plus": zeta_plus, "ESPO/zeta_minus": zeta_minus,
            "Time/Rollout": t_rollout, "Time/Update": t_epoch - t_rollout,
            "Time/Epoch": t_epoch, "Time/Total": time.perf_counter() - self._start_time,
        }
        self.history.append(row)
        self.epoch += 1
        for callback in self.on_update:
            callback(row)
        return row

    def train(self, epochs: int | None = None) -> list[Metrics]:
        """Runs until ``cfg.epochs`` (or ``epochs`` more) updates are done."""
        end = self.cfg.epochs if epochs is None else self.epoch + epochs
        while self.epoch < end:
            self.train_epoch()
        return self.history

    # ------------------------------------------------------------ state I/O
    def policy_tensors(self) -> dict[str, torch.Tensor]:
        """What acting needs (deployment, `espo eval`): the policy and the normaliser."""
        out = {f"policy.{name}": value.detach().clone()
               for name, value in self.policy.state_dict().items()}
        for name, value in self.normalizer.state().items():
            out[f"normalizer.{name}"] = torch.as_tensor(value, dtype=torch.float64)
        return out

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """Everything needed to resume, as plain tensors (saved with safetensors)."""
        out = self.policy_tensors()
        for prefix, module in (("critic_r", self.critic_r), ("critic_c", self.critic_c)):
            for name, value in module.state_dict().items():
                out[f"{prefix}.{name}"] = value.detach().clone()
        out["lagrange"] = self.lagrange.detach().clone().reshape(1)
        for prefix, opt in (("opt.critic_r", self.critic_r_opt),
                            ("opt.critic_c", self.critic_c_opt), ("opt.ppo", self.ppo_opt),
                            ("opt.lagrange", self.lagrange_opt)):
            for idx, state in opt.state_dict()["state"].items():
                for key, value in state.items():
                    out[f"{prefix}.{idx}.{key}"] = torch.as_tensor(value).clone().reshape(-1) \
                        if key == "step" else value.clone()
        out["rng.torch"] = torch.get_rng_state()
        out["rng.shuffle"] = self.shuffle_gen.get_state()
        return out

    def load_state_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        for prefix, module in (("policy", self.policy), ("critic_r", self.critic_r),
                               ("critic_c", self.critic_c)):
            module.load_state_dict({k[len(prefix) + 1:]: v for k, v in tensors.items()
                                    if k.startswith(prefix + ".")})
        self.normalizer.load_state({k: tensors[f"normalizer.{k}"].numpy()
                                    for k in ("mean", "var", "count")})
        with torch.no_grad():
            self.lagrange.copy_(tensors["lagrange"].reshape(()))
        for prefix, opt, params in (
                ("opt.critic_r", self.critic_r_opt, list(self.critic_r.parameters())),
                ("opt.critic_c", self.critic_c_opt, list(self.critic_c.parameters())),
                ("opt.ppo", self.ppo_opt, list(self.policy.parameters())),
                ("opt.lagrange", self.lagrange_opt, [self.lagrange])):
            for idx, param in enumerate(params):
                keys = {k.split(".")[-1]: v for k, v in tensors.items()
                        if k.startswith(f"{prefix}.{idx}.")}
                if keys:
                    state = {k: (v.reshape(()) if k == "step" else v.clone())
                             for k, v in keys.items()}
                    opt.state[param] = state
        torch.set_rng_state(tensors["rng.torch"])
        self.shuffle_gen.set_state(tensors["rng.shuffle"])

    def act_deterministic(self, obs: np.ndarray) -> np.ndarray:
        """Mean action for raw observations (evaluation)."""
        with torch.no_grad():
            obs_t = torch.as_tensor(self.normalizer.normalize(obs), dtype=torch.float32)
            return self.policy.mean(obs_t).double().numpy()
