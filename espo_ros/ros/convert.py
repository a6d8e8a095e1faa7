"""Conversion between the library's arrays and espo_msgs messages.

float64[] fields are filled from array.array buffers: the generated setters accept those
without a per-element check, which keeps conversion off the per-step critical path.
"""

from __future__ import annotations

import array

import numpy as np
from espo_msgs.msg import CommandBatch, EnvSpec, PolicyCheckpoint, StepBatch, UpdateStats

from espo_ros.envs.vector_env import VectorStep


def f64(values: np.ndarray) -> array.array:
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def step_to_msg(step: VectorStep, step_index: int, sim_id: str) -> StepBatch:
    msg = StepBatch()
    msg.sim_id = sim_id
    msg.step_index = step_index
    msg.num_envs, msg.obs_dim = step.observations.shape
    msg.observations = f64(step.observations)
    msg.rewards = f64(step.rewards)
    msg.costs = f64(step.costs)
    msg.terminated = step.terminated.tolist()
    msg.truncated = step.truncated.tolist()
    ids = sorted(step.final_observations)
    msg.final_env_ids = array.array("I", ids)
    if ids:
        msg.final_observations = f64(np.stack([step.final_observations[i] for i in ids]))
    msg.clipped_actions = step.clipped_actions
    return msg


def msg_to_step(msg: StepBatch) -> VectorStep:
    n, d = msg.num_envs, msg.obs_dim
    obs = np.frombuffer(msg.observations, dtype=np.float64).reshape(n, d).copy()
    finals_flat = np.frombuffer(msg.final_observations, dtype=np.float64).reshape(-1, d)
    finals = {int(i): finals_flat[k].copy() for k, i in enumerate(msg.final_env_ids)}
    return VectorStep(
        observations=obs,
        rewards=np.frombuffer(msg.rewards, dtype=np.float64).copy(),
        costs=np.frombuffer(msg.costs, dtype=np.float64).copy(),
        terminated=np.asarray(msg.terminated, dtype=bool),
        truncated=np.asarray(msg.truncated, dtype=bool),
        final_observations=finals,
        clipped_actions=int(msg.clipped_actions),
    )


def command_msg(actions: np.ndarray, step_index: int) -> CommandBatch:
    msg = CommandBatch()
    msg.step_index = step_index
    msg.num_envs, msg.act_dim = actions.shape
    msg.actions = f64(actions)
    return msg


def check_command(msg: CommandBatch, expected_step: int, num_envs: int,
                  act_dim: int) -> str | None:
    """Why a command must be rejected, or None if it is valid."""
    if msg.step_index != expected_step:
        return (f"wrong step index {msg.step_index}: expected {expected_step} "
                "(one command per step, in order)")
    if msg.num_envs != num_envs or msg.act_dim != act_dim:
        return (f"wrong shape num_envs={msg.num_envs} act_dim={msg.act_dim}: expected "
                f"num_envs={num_envs} act_dim={act_dim}")
    if len(msg.actions) != num_envs * act_dim:
        return (f"wrong length {len(msg.actions)} of actions: expected "
                f"num_envs*act_dim = {num_envs * act_dim}")
    actions = np.frombuffer(msg.actions, dtype=np.float64)
    if not np.all(np.isfinite(actions)):
        bad = int(np.count_nonzero(~np.isfinite(actions)))
        return f"{bad} non-finite action value(s) (NaN or inf): expected finite numbers"
    return None


def spec_to_dict(msg: EnvSpec) -> dict:
    return {"task": msg.task, "sim_id": msg.sim_id, "num_envs": msg.num_envs,
            "obs_dim": msg.obs_dim, "act_dim": msg.act_dim,
            "action_low": np.asarray(msg.action_low), "action_high": np.asarray(msg.action_high),
            "dt": msg.dt, "max_episode_steps": msg.max_episode_steps,
            "env_index_offset": msg.env_index_offset}


def stats_msg(row: dict) -> UpdateStats:
    msg = UpdateStats()
    msg.epoch = int(row["Train/Epoch"])
    msg.mode = str(row["ESPO/Mode"])
    msg.conflict_cosine = float(row["ESPO/ConflictCosine"])
    msg.samples_used = int(row["ESPO/SamplesUsed"])
    msg.next_samples = int(row["ESPO/NextSamples"])
    msg.topped_up = bool(row["ESPO/ToppedUp"])
    msg.ep_ret = float(row["Metrics/EpRet"])
    msg.ep_cost = float(row["Metrics/EpCost"])
    msg.ep_len = float(row["Metrics/EpLen"])
    msg.kl = float(row["Train/KL"])
    msg.total_env_steps = int(row["TotalEnvSteps"])
    numeric = [(k, v) for k, v in row.items() if not isinstance(v, str)]
    msg.keys = [k for k, _ in numeric]
    msg.values = [float(v) for _, v in numeric]
    return msg


def policy_msg(trainer) -> PolicyCheckpoint:
    """The latched policy message: safetensors of policy + normaliser, config in metadata."""
    from espo_ros.algo.checkpoint import FORMAT, encode_checkpoint  # torch: learner side only

    meta = {"config": trainer.cfg.to_dict(), "epoch": trainer.epoch,
            "total_steps": trainer.total_steps}
    return PolicyCheckpoint(epoch=trainer.epoch, format=FORMAT,
                            data=encode_checkpoint(trainer.policy_tensors(), meta))
