"""The one on-policy epoch loop. Every algorithm is a setting of it (see config.ALGORITHMS).

Reads top to bottom like CleanRL: rollout, episode-cost estimate J_c, mode, directions,
sample manipulation (top-up), policy step, critics, metrics. The parts that differ between
algorithms (policy step, cost rule, sample manipulation) are strategy objects chosen by
name through espo_ros/algo/registry.py; the paper's symbols (b, J_c, h+, h-, g_r, g_c, x_r,
x_c, zeta+, zeta-, X) are defined in espo_ros/algo/espo.py.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import torch

from espo_ros.algo.buffer import (
    RECENT,
    Batch,
    EpisodeTracker,
    RolloutBuffer,
    StepRow,
    batch_is_finite,
)
from espo_ros.algo.metrics import Metrics, merge_metrics
from espo_ros.algo.multi_objective import MultiObjective
from espo_ros.algo.networks import Critic, seeded_networks
from espo_ros.algo.normalizer import RunningNormalizer
from espo_ros.algo.optim_steps import flat_adam_step, mse_grads
from espo_ros.algo.policy_steps import Directions
from espo_ros.algo.registry import POLICY_STEPS, build_parts
from espo_ros.config import TrainConfig
from espo_ros.envs.groups import StepInGroups, group_slices, resolve_groups
from espo_ros.envs.tasks import EPISODE_STEPS, FIXED_LENGTH_TASKS
from espo_ros.envs.vector_env import VectorEnvLike

__all__ = ["JC_EPISODES", "JC_LAST_N", "JC_RATE", "JC_WINDOW", "Callback", "Metrics",
           "Trainer"]

GROUP_SEED_STRIDE = 1_000_003
"""Env group g > 0 draws its actions from a generator seeded with seed + g * this."""

JC_EPISODES, JC_RATE, JC_WINDOW, JC_LAST_N = 0, 1, 2, 3
"""``ESPO/JcSource``: J_c from this epoch's finished episodes, from this epoch's cost per step
times the episode length, from the last-100 window as a last resort (``jc_window: epoch``),
or from the last N finished episodes (``jc_window: N``, N in the run's config: OmniSafe's
window). Numbers, as every metric that travels in UpdateStats.values."""

Callback = Callable[[Metrics], bool | None]
"""Called with every update's metrics row; returning False ends the run after that update."""


class Trainer:
    """Trains one policy on any VectorEnvLike (in-process or over ROS 2).

    Its random numbers come from its own generators (seeded by ``cfg.seed``), never from
    torch's global state, so runs in one process do not disturb each other.
    """

    def __init__(self, cfg: TrainConfig, env: VectorEnvLike,
                 on_update: list[Callback] | None = None):
        self.cfg = cfg
        self.env = env
        self.on_update = list(on_update or [])
        self.policy, self.critic_r, self.critic_c, self.sample_gen = seeded_networks(
            cfg, env.obs_dim, env.act_dim)
        self.shuffle_gen = torch.Generator().manual_seed(cfg.seed + 1)
        # PPO-Lagrangian's critics as OmniSafe's PPOLag (their own lr, inside PPO's passes).
        critic_lr = (cfg.ppo_critic_lr if POLICY_STEPS.get(cfg.algorithm.policy_step)
                     .trains_critics else cfg.critic_lr)
        self.critic_r_opt = torch.optim.Adam(self.critic_r.parameters(), lr=critic_lr)
        self.critic_c_opt = torch.optim.Adam(self.critic_c.parameters(), lr=critic_lr)
        self.normalizer = RunningNormalizer(env.obs_dim, cfg.obs_clip, cfg.obs_normalize)
        self.policy_step, self.cost_rule, self.sampler = build_parts(
            cfg, self.policy, self.shuffle_gen, env.num_envs)
        self.policy_step.critics = self.critics_minibatch
        # Pipelined lockstep: each env group is its own lockstep chain with its own action
        # stream (group 0's is sample_gen, so one group is plain lockstep, unchanged).
        self.groups = group_slices(env.num_envs, resolve_groups(cfg.groups, env.num_envs))
        self.group_gens = [self.sample_gen] + [
            torch.Generator().manual_seed(cfg.seed + GROUP_SEED_STRIDE * g)
            for g in range(1, len(self.groups))]
        if hasattr(env, "send"):
            env.set_groups(self.groups)  # before any reset: a sim's session holds its groups
            self.stepper = env
        else:
            self.stepper = StepInGroups(env, self.groups)
        self.jc_window = cfg.resolved_jc_window  # "epoch" or N (config.TrainConfig.jc_window)
        window = self.jc_window if isinstance(self.jc_window, int) else 0
        self.episodes = EpisodeTracker(env.num_envs, max(RECENT, window))
        self.buffer = RolloutBuffer(env.num_envs)
        self.mo = MultiObjective.build(cfg, env)  # K reward critics (None: one reward)
        self.epoch = 0
        self.total_steps = 0
        self.stop_requested = False
        self.history: list[Metrics] = []
        self._obs_norm: np.ndarray | None = None
        self._start_time = time.perf_counter()
        self._clipped = 0
        self._non_finite_obs = 0
        self.skipped_updates = 0

    # ----------------------------------------------------------------- rollout
    def reset_envs(self, seed: int | None = None) -> None:
        obs = self.env.reset(self.cfg.seed if seed is None else seed)
        self.episodes.drop_running()
        self._non_finite_obs += self.normalizer.update(obs)
        self._obs_norm = self.normalizer.normalize(obs)

    def _act(self, group: int, obs_norm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Actions and their log-probabilities for one group's normalised observations."""
        # A non-finite observation (its update is skipped) is acted on at the mean.
        acting = obs_norm if np.isfinite(obs_norm).all() else np.nan_to_num(
            obs_norm, nan=0.0, posinf=0.0, neginf=0.0)
        with torch.no_grad():
            act, logp = self.policy.sample(torch.as_tensor(acting, dtype=torch.float32),
                                           self.group_gens[group])
        return act.numpy(), logp.numpy()

    def collect(self, vector_steps: int) -> None:
        """Appends ``vector_steps`` steps of all envs to the buffer with the current policy.

        Group by group (pipelined lockstep): as soon as group g's step k is in, its step
        k+1 is sent, so the sims step it while the next group's answer is handled. The order
        of every normaliser update and every draw is fixed by (k, g), so the metrics are the
        same in-process and over ROS. Nothing is left in flight when it returns: the policy
        may change before the next collect."""
        if self._obs_norm is None:
            self.reset_envs()
        if vector_steps <= 0:
            return
        n = self.env.num_envs
        acting = []  # per group: the normalised observations acted on, actions, log-probs
        for g, sl in enumerate(self.groups):
            obs_g = self._obs_norm[sl]
            act, logp = self._act(g, obs_g)
            acting.append((obs_g, act, logp))
            self.stepper.send(g, act.astype(np.float64))
        for k in range(vector_steps):
            row = StepRow(n)
            new_norm = np.empty_like(self._obs_norm)
            for g, sl in enumerate(self.groups):
                step = self.stepper.receive(g)
                self._clipped += step.clipped_actions
                self._non_finite_obs += self.normalizer.update(step.observations)
                group_norm = self.normalizer.normalize(step.observations)
                next_norm = group_norm.copy()
                for i, final_obs in step.final_observations.items():
                    next_norm[i] = self.normalizer.normalize(final_obs)
                row.fill(sl, *acting[g], step.rewards, step.costs, step.terminated,
                         step.truncated, next_norm)
                if self.mo is not None:
                    self.mo.receive(sl, step.reward_vectors)
                new_norm[sl] = group_norm
                if k + 1 < vector_steps:
                    act, logp = self._act(g, group_norm)
                    acting[g] = (group_norm, act, logp)
                    self.stepper.send(g, act.astype(np.float64))
            done = row.terminated | row.truncated
            self.buffer.add(row.obs_norm, row.act, row.logp, row.rewards, row.costs,
                            row.terminated.copy(), done, row.next_norm)
            if self.mo is not None:  # before episodes.add: len 0 marks a fresh episode
                self.mo.add_step(done, self.episodes.len == 0)
            self.episodes.add(row.rewards, row.costs, done)
            self._obs_norm = new_norm
        self.total_steps += vector_steps * n

    def finish_batch(self) -> Batch:
        batch = self.buffer.finish(self.critic_r, self.critic_c, self.cfg.gamma,
                                   self.cfg.gae_lambda)
        return batch if self.mo is None else self.mo.extend(batch, self.buffer, self.cfg.gamma,
                                                             self.cfg.gae_lambda)

    # -------------------------------------------------------------- estimates
    def episode_cost_estimate(self) -> tuple[float, int]:
        """J_c for the cost rule (mode, multiplier, switch, projection) and its source (``JC_*``).

        ``jc_window: N`` (OmniSafe's rules): the mean EpCost of the last N finished episodes,
        this epoch's included, as OmniSafe's ``get_stats('Metrics/EpCost')`` over its
        100-episode window. ``epoch`` (ESPO, PCRPO, CR-MOPO), never from older policies where
        the epoch can tell: the mean EpCost of the episodes that finished in this epoch;
        else, on fixed-length tasks, this epoch's mean cost per step times the episode
        length; else the last-100 window. Before any episode has finished at all, the rate
        estimate on every task and for either setting (OmniSafe's empty window would give
        NaN). See docs/algorithm.md, "Estimate J_c".
        """
        if isinstance(self.jc_window, int) and self.episodes.recent:
            costs = [c for _, c, _ in self.episodes.last(self.jc_window)]
            return float(np.mean(costs)), JC_LAST_N
        if self.episodes.finished:
            return float(np.mean([c for _, c, _ in self.episodes.finished])), JC_EPISODES
        horizon = getattr(self.env, "max_episode_steps", EPISODE_STEPS)
        rate = float(np.mean(np.stack(self.buffer.cost))) * horizon
        if self.cfg.task in FIXED_LENGTH_TASKS or not self.episodes.recent:
            return rate, JC_RATE
        return float(np.mean([c for _, c, _ in self.episodes.last(RECENT)])), JC_WINDOW

    def finite_directions(self, batch: Batch, j_c: float) -> Directions | None:
        """The batch's directions, or None where the batch, J_c or a direction is not finite."""
        if not (math.isfinite(j_c) and batch_is_finite(batch)):
            return None
        dirs = self.policy_step.directions(batch)
        finite = bool(torch.isfinite(dirs.g_r).all() and torch.isfinite(dirs.g_c).all())
        return dirs if finite else None

    # ---------------------------------------------------------------- critics
    def update_critics(self, batch: Batch) -> tuple[float, float]:
        """Separate critic passes (TRPO family); PPO trains them inside its own passes."""
        if self.policy_step.trains_critics:
            return self.policy_step.critic_losses
        n, last = batch.obs.shape[0], (0.0, 0.0)
        for critic, opt, target, k in ((self.critic_r, self.critic_r_opt, batch.ret_r, 0),
                                       (self.critic_c, self.critic_c_opt, batch.ret_c, 1)):
            for _ in range(self.cfg.critic_iters):
                perm = torch.randperm(n, generator=self.shuffle_gen)
                for start in range(0, n, self.cfg.critic_batch_size):
                    loss = self.critic_step(critic, opt, batch.obs, target,
                                            perm[start:start + self.cfg.critic_batch_size])
                    last = (loss, last[1]) if k == 0 else (last[0], loss)
        return last

    def critic_step(self, critic: torch.nn.Module, opt: torch.optim.Optimizer,
                    obs: torch.Tensor, target: torch.Tensor, idx: torch.Tensor) -> float:
        """One Adam step on MSE + critic_l2 * |params|^2 (every parameter, biases too, as
        OmniSafe's use_critic_norm and CMORL's weight decay), gradient norm clipped. The MSE's
        gradients are written out, the l2 term's added directly, the clip and Adam run on flat
        buffers, all torch's own arithmetic (optim_steps.py): the same bits, a faster step."""
        x, y = obs[idx], target[idx]
        written = mse_grads(critic.net, x, y) if isinstance(critic, Critic) else None
        loss, grads = written if written else (((critic(x) - y) ** 2).mean(), None)
        flat_adam_step(opt, loss, self.cfg.max_grad_norm, self.cfg.critic_l2, grads)
        return loss.item()

    def critics_minibatch(self, batch: Batch, idx: torch.Tensor) -> tuple[float, float]:
        """Both critics one step on the minibatch ``idx`` (PPO: inside its passes)."""
        return (self.critic_step(self.critic_r, self.critic_r_opt, batch.obs, batch.ret_r, idx),
                self.critic_step(self.critic_c, self.critic_c_opt, batch.obs, batch.ret_c, idx))

    # ------------------------------------------------------------------ epoch
    def train_epoch(self) -> Metrics:
        """One update; its metrics row (core, then each part's, Time/* last)."""
        cfg, epoch, n = self.cfg, self.epoch, self.env.num_envs
        t0 = time.perf_counter()
        self.buffer.clear()
        self.episodes.new_epoch()
        if self.mo is not None:
            self.mo.new_epoch()
        self._clipped = self._non_finite_obs = 0
        self.policy_step.start_update(epoch)
        self.collect(self.sampler.first_count(epoch) // n)
        t_rollout = time.perf_counter() - t0

        j_c, j_c_source = self.episode_cost_estimate()
        mode = self.cost_rule.mode(j_c, epoch)
        batch = self.finish_batch()
        dirs = self.finite_directions(batch, j_c)
        decision = dirs  # the conflict that sets the sample count (logged as AtDecision)
        extra = self.sampler.top_up(epoch, j_c, mode, bool(dirs and dirs.conflict),
                                    len(self.buffer))
        if extra:
            # Sample manipulation: the conflict seen now buys this update more samples,
            # collected with the same policy; both directions are recomputed on all of them.
            t1 = time.perf_counter()
            self.collect(extra // n)
            t_rollout += time.perf_counter() - t1
            batch = self.finish_batch()
            dirs = self.finite_directions(batch, j_c)

        # A non-finite batch or step (a NaN observation, an overflowing ratio) skips the
        # update: policy, critics and multiplier stay as they were; counted and logged.
        if dirs is None:
            self.cost_rule.skip(self.policy_step, mode)
        else:
            self.cost_rule.update(self.policy_step, batch, mode, dirs, j_c)
        skipped = self.policy_step.non_finite
        loss_vr, loss_vc = (math.nan, math.nan) if skipped else self.update_critics(batch)
        self.skipped_updates += int(skipped)
        if self.mo is not None:
            self.mo.train_critics(batch, self.critic_step, self.shuffle_gen, skipped, dirs)

        # The row: the loop's own metrics, then each part's report, the wall clock last.
        ep_ret, ep_cost, ep_len, _ = self.episodes.epoch_means()
        core: Metrics = {
            "Train/Epoch": epoch, "TotalEnvSteps": self.total_steps,
            "Metrics/EpRet": ep_ret, "Metrics/EpCost": ep_cost, "Metrics/EpLen": ep_len,
            "Metrics/EpisodesFinished": len(self.episodes.finished),
            "Metrics/CostLimit": cfg.cost_limit, "Train/ClippedActions": self._clipped,
            "Train/NonFiniteObs": self._non_finite_obs, "Train/UpdateSkipped": skipped,
            "Train/SkippedUpdates": self.skipped_updates,
            "Loss/Loss_reward_critic": loss_vr, "Loss/Loss_cost_critic": loss_vc,
            "ESPO/Jc": j_c, "ESPO/JcSource": j_c_source,
            "ESPO/ConflictCosine": dirs.cosine if dirs else math.nan,
            "ESPO/Conflict": bool(dirs and dirs.conflict),
            "ESPO/ConflictCosineAtDecision": decision.cosine if decision else math.nan,
            "ESPO/ConflictAtDecision": bool(decision and decision.conflict),
        }
        t_epoch = time.perf_counter() - t0
        times: Metrics = {
            "Time/Rollout": t_rollout, "Time/Update": t_epoch - t_rollout,
            "Time/Epoch": t_epoch, "Time/Total": time.perf_counter() - self._start_time,
        }
        row = merge_metrics(core, self.mo.metrics() if self.mo else {},
                            self.policy_step.metrics(), self.cost_rule.metrics(),
                            self.sampler.metrics(), times)
        self.history.append(row)
        self.epoch += 1
        # Every callback sees the row (SB3's CallbackList); any False ends the run.
        answers = [callback(row) for callback in self.on_update]
        self.stop_requested = any(answer is False for answer in answers)
        return row

    def train(self, epochs: int | None = None) -> list[Metrics]:
        """Runs until ``cfg.epochs`` (or ``epochs`` more) updates are done or a callback stops."""
        end = self.cfg.epochs if epochs is None else self.epoch + epochs
        while self.epoch < end:
            self.train_epoch()
            if self.stop_requested:
                break
        return self.history

    # ------------------------------------------------------------ state I/O
    def stateful(self) -> dict[str, object]:
        """Everything a checkpoint holds, by name (espo_ros/algo/state.py saves and loads it)."""
        return {"policy": self.policy, "normalizer": self.normalizer,
                "critic_r": self.critic_r, "critic_c": self.critic_c,
                "opt.critic_r": self.critic_r_opt, "opt.critic_c": self.critic_c_opt,
                **self.policy_step.stateful(), **self.cost_rule.stateful(),
                **(self.mo.stateful() if self.mo else {}),
                "rng.torch": self.sample_gen, "rng.shuffle": self.shuffle_gen,
                **{f"rng.torch.group{g}": gen for g, gen in enumerate(self.group_gens) if g}}

    def counters(self) -> dict[str, int]:
        """The run's position: updates done, env steps taken, size of the next update."""
        return {"epoch": self.epoch, "total_steps": self.total_steps,
                "next_samples": self.sampler.next_samples,
                "skipped_updates": self.skipped_updates}

    def set_counters(self, counters: dict[str, int]) -> None:
        """Takes ``counters()`` of a saved run; ``reset_at_epoch`` then restarts the envs."""
        self.epoch = int(counters["epoch"])
        self.total_steps = int(counters["total_steps"])
        self.sampler.next_samples = int(counters["next_samples"])
        self.skipped_updates = int(counters.get("skipped_updates", 0))  # older checkpoints

    def reset_at_epoch(self) -> None:
        """A fresh reset seeded by the epoch, so resumed episodes differ from the first ones."""
        self.reset_envs(self.cfg.seed + 7919 * self.epoch)

    def act_deterministic(self, obs: np.ndarray) -> np.ndarray:
        """Mean action for raw observations (evaluation)."""
        with torch.no_grad():
            obs_t = torch.as_tensor(self.normalizer.normalize(obs), dtype=torch.float32)
            return self.policy.mean(obs_t).double().numpy()
