"""Gaussian MLP policy, value critics and the running observation normaliser."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from espo_ros.config import TrainConfig


def mlp(sizes: list[int], activation: str) -> nn.Sequential:
    act = {"tanh": nn.Tanh, "relu": nn.ReLU}[activation]
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


def mlp_forward(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``net(x)`` for an ``mlp`` without nn.Module's per-layer call overhead (no hooks are
    used): each Linear and Tanh runs what its forward runs, so the same bits."""
    for layer in net:
        if type(layer) is nn.Linear:
            x = F.linear(x, layer.weight, layer.bias)
        elif type(layer) is nn.Tanh:
            x = torch.tanh(x)
        else:
            x = layer(x)
    return x


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian with a state-independent log std (OmniSafe's GaussianLearningActor)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], activation: str,
                 log_std_init: float):
        super().__init__()
        self.mean = mlp([obs_dim, *hidden, act_dim], activation)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(mlp_forward(self.mean, obs), self.log_std.exp())

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.distribution(obs).log_prob(act).sum(-1)

    def sample(self, obs: torch.Tensor, generator: torch.Generator
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """(action, its log-probability) drawn with ``generator``, not the global one."""
        dist = self.distribution(obs)
        # What Normal.sample() computes, with the run's generator.
        act = torch.normal(dist.loc, dist.scale, generator=generator)
        return act, dist.log_prob(act).sum(-1)


class Critic(nn.Module):
    def __init__(self, obs_dim: int, hidden: tuple[int, ...], activation: str):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, 1], activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return mlp_forward(self.net, obs).squeeze(-1)


def add_l2_grad(params: list[torch.Tensor], coef: float) -> None:
    """Adds the gradient of ``coef * sum(|p|^2)`` to every ``p.grad``: coef * (2 p), what
    autograd's pow backward adds for that term (2 p is exact; the products and the one sum
    into p.grad are the same roundings), without building the term's graph."""
    with torch.no_grad():
        twice = torch._foreach_mul(params, 2.0)
        torch._foreach_mul_(twice, coef)
        torch._foreach_add_([p.grad for p in params], twice)


def clip_grad_norm(params: list[torch.Tensor], max_norm: float) -> None:
    """``torch.nn.utils.clip_grad_norm_(params, max_norm)`` (2-norm, foreach, every p has a
    gradient) with torch's own expressions; the product with a clamped coefficient of exactly
    1 is skipped, as x * 1.0 == x bit for bit (a NaN or smaller coefficient still scales)."""
    with torch.no_grad():
        grads = [p.grad for p in params]
        total_norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads, 2.0)), 2.0)
        clip_coef = float(max_norm) / (total_norm + 1e-6)
        clamped = torch.clamp(clip_coef, max=1.0)
        if float(clamped) != 1.0:
            torch._foreach_mul_(grads, clamped)


def zero_grad(params: list[torch.Tensor]) -> None:
    """``optimizer.zero_grad()`` (set_to_none) without its per-call profiler hooks."""
    for p in params:
        p.grad = None


def adam_step(opt: torch.optim.Adam) -> None:
    """``opt.step()`` of torch's single-tensor Adam (the CPU default) as foreach ops: the same
    operations on every element in the same order, so the same bits
    (tests/test_update_equivalence.py), without Optimizer.step's per-call hooks, profiler
    marks and state grouping; the state is torch's own (checkpoints are unchanged). Settings
    this does not write out (amsgrad, weight decay, ...) go to ``opt.step()``."""
    plain = all(not (g["amsgrad"] or g["weight_decay"] or g["maximize"] or g["capturable"]
                     or g["differentiable"] or g["fused"] or torch.is_tensor(g["lr"]))
                for g in opt.param_groups)
    if not plain:
        opt.step()
        return
    scalar_dtype = torch.float64 if torch.get_default_dtype() == torch.float64 else torch.float32
    with torch.no_grad():
        for group in opt.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            states = [opt.state[p] for p in params]
            for p, state in zip(params, states):
                if not state:  # Adam._init_group's lazy state
                    state["step"] = torch.tensor(0.0, dtype=scalar_dtype)
                    state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["exp_avg_sq"] = torch.zeros_like(p,
                                                           memory_format=torch.preserve_format)
            grads = [p.grad for p in params]
            exp_avgs = [s["exp_avg"] for s in states]
            exp_avg_sqs = [s["exp_avg_sq"] for s in states]
            steps = [s["step"] for s in states]
            beta1, beta2 = group["betas"]
            lr, eps = group["lr"], group["eps"]
            torch._foreach_add_(steps, 1)
            torch._foreach_lerp_(exp_avgs, grads, 1 - beta1)
            torch._foreach_mul_(exp_avg_sqs, beta2)
            torch._foreach_addcmul_(exp_avg_sqs, grads, grads, 1 - beta2)
            counts = [s.item() for s in steps]
            denom = torch._foreach_sqrt(exp_avg_sqs)
            torch._foreach_div_(denom, [(1 - beta2 ** t) ** 0.5 for t in counts])
            torch._foreach_add_(denom, eps)
            torch._foreach_addcdiv_(params, exp_avgs, denom,
                                    [-(lr / (1 - beta1 ** t)) for t in counts])


class RunningNormalizer:
    """Running mean/variance (parallel Welford), clipped output; float64 statistics."""

    def __init__(self, dim: int, clip: float, enabled: bool = True):
        self.mean = np.zeros(dim)
        self.var = np.ones(dim)
        self.count = 1e-4
        self.clip = clip
        self.enabled = enabled

    def update(self, batch: np.ndarray) -> int:
        """Adds the finite rows of ``batch``; returns how many rows were not finite.

        A NaN or inf observation would poison the statistics for the rest of the run, so it
        never enters them (the trainer skips the update whose batch holds it).
        """
        batch = np.asarray(batch, dtype=np.float64).reshape(-1, self.mean.shape[0])
        finite = np.isfinite(batch).all(axis=1)
        dropped = int(batch.shape[0] - finite.sum())
        if not self.enabled:
            return dropped
        batch = batch[finite]
        if batch.shape[0] == 0:
            return dropped
        b_mean, b_var, b_count = batch.mean(0), batch.var(0), batch.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean = self.mean + delta * b_count / total
        m2 = self.var * self.count + b_var * b_count + delta ** 2 * self.count * b_count / total
        self.var = m2 / total
        self.count = total
        return dropped

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if not self.enabled:
            return np.asarray(obs, dtype=np.float64)
        out = (obs - self.mean) / np.sqrt(self.var + 1e-8)
        return np.clip(out, -self.clip, self.clip)

    def state(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean.copy(), "var": self.var.copy(),
                "count": np.array([self.count])}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        self.mean = np.asarray(state["mean"], dtype=np.float64).copy()
        self.var = np.asarray(state["var"], dtype=np.float64).copy()
        self.count = float(np.asarray(state["count"]).reshape(-1)[0])


def seeded_networks(cfg: TrainConfig, obs_dim: int, act_dim: int
                    ) -> tuple[GaussianPolicy, Critic, Critic, torch.Generator]:
    """The policy and both critics initialised from ``cfg.seed``, and the run's generator.

    The modules draw their initial weights from torch's global generator, so they are built
    under ``fork_rng`` (the caller's global state is left as it was) and the returned
    generator continues the same seeded stream: action sampling draws exactly the numbers
    it drew when it used the global generator right after ``torch.manual_seed``.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        policy = GaussianPolicy(obs_dim, act_dim, cfg.hidden_sizes, cfg.activation,
                                cfg.log_std_init)
        critic_r = Critic(obs_dim, cfg.hidden_sizes, cfg.activation)
        critic_c = Critic(obs_dim, cfg.hidden_sizes, cfg.activation)
        generator = torch.Generator()
        generator.set_state(torch.get_rng_state())
    return policy, critic_r, critic_c, generator
