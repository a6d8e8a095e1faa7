"""Conversion between the library's arrays and espo_msgs messages (the nodes' side).

The field values come from the ROS-free builders of :mod:`espo_ros.record.fields`, the same
ones the in-process recorder encodes, so both modes fill a message alike. float64[] (and
uint32[], uint8[]) values are array.array buffers: the generated setters accept those without
a per-element check, which keeps conversion off the per-step critical path.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from espo_msgs.msg import (
    CommandBatch,
    EnvSpec,
    PolicyCheckpoint,
    RunInfo,
    StepBatch,
    UpdateStats,
)

from espo_ros.contract import (
    COMMAND_BATCH_TYPE,
    ENV_SPEC_TYPE,
    POLICY_CHECKPOINT_TYPE,
    RUN_INFO_TYPE,
    STEP_BATCH_TYPE,
    UPDATE_STATS_TYPE,
)
from espo_ros.envs.vector_env import SafeVectorEnv, VectorStep
from espo_ros.protocol import (
    COMMAND_SIGNED,
    NO_SESSION,
    POLICY_SIGNED,
    RUN_INFO_SIGNED,
    SPEC_SIGNED,
    STATS_SIGNED,
    STEP_SIGNED,
    Signer,
)
from espo_ros.record.fields import (  # noqa: F401 - f64, policy_fields: the nodes' helpers too
    command_fields,
    f64,
    policy_fields,
    run_info_fields,
    spec_fields,
    stats_fields,
    step_fields,
)
from espo_ros.ros.fast_cdr import all_finite, serialize

M = TypeVar("M")


_NESTED: dict[type, dict[str, type]] = {}


def _nested(cls: type) -> dict[str, type]:
    """Field name -> message class, for the fields of ``cls`` that are messages (header)."""
    default = cls()
    return {name: type(getattr(default, name)) for name in cls.get_fields_and_field_types()
            if hasattr(getattr(default, name), "get_fields_and_field_types")}


def to_msg(cls: type[M], fields: Mapping[str, Any]) -> M:
    """The rclpy message ``cls`` of ``fields`` (espo_ros.record.fields values).

    Built by the generated constructor in one call: its per-field setters take the builders'
    array.array buffers and lists without a per-element check. Nested dicts become messages.
    """
    nested = _NESTED.get(cls)
    if nested is None:
        nested = _NESTED[cls] = _nested(cls)
    if nested and not nested.keys().isdisjoint(fields):
        fields = {name: to_msg(nested[name], value) if type(value) is dict else value
                  for name, value in fields.items()}
    return cls(**fields)


def _signed(tag: str, names: tuple[str, ...], fields: dict, signer: Signer | None) -> dict:
    """``fields`` with their MAC under the run key (unchanged without a key)."""
    if signer is not None and signer.enabled:
        signer.sign(tag, fields, names)
    return fields


def step_to_msg(step: VectorStep, step_index: int, sim_id: str, stamp_ns: int | None = None,
                session_id: int = NO_SESSION, signer: Signer | None = None,
                first_env: int = 0) -> StepBatch:
    return to_msg(StepBatch, _signed(STEP_BATCH_TYPE, STEP_SIGNED, step_fields(
        step, step_index, sim_id, stamp_ns, session_id, first_env), signer))


def msg_to_step(msg: StepBatch) -> VectorStep:
    n, d = msg.num_envs, msg.obs_dim
    obs = np.frombuffer(msg.observations, dtype=np.float64).reshape(n, d).copy()
    finals_flat = np.frombuffer(msg.final_observations, dtype=np.float64).reshape(-1, d)
    finals = {int(i): finals_flat[k].copy() for k, i in enumerate(msg.final_env_ids)}
    # check_answer made it num_envs*K long (K of the sim's EnvSpec; 0: one reward)
    vectors = (np.frombuffer(msg.reward_vectors, dtype=np.float64).reshape(n, -1).copy()
               if len(msg.reward_vectors) else None)
    return VectorStep(
        observations=obs,
        rewards=np.frombuffer(msg.rewards, dtype=np.float64).copy(),
        costs=np.frombuffer(msg.costs, dtype=np.float64).copy(),
        terminated=np.asarray(msg.terminated, dtype=bool),
        truncated=np.asarray(msg.truncated, dtype=bool),
        final_observations=finals,
        clipped_actions=int(msg.clipped_actions),
        reward_vectors=vectors,
    )


def step_bytes(step: VectorStep, step_index: int, sim_id: str, stamp_ns: int,
               session_id: int = NO_SESSION, signer: Signer | None = None,
               first_env: int = 0) -> bytes:
    """The StepBatch of :func:`step_to_msg` as CDR bytes, for a raw publish (no message
    built in Python, none converted in C: bench/results/round_trip.md)."""
    return serialize(StepBatch, _signed(STEP_BATCH_TYPE, STEP_SIGNED, step_fields(
        step, step_index, sim_id, stamp_ns, session_id, first_env), signer))


def command_bytes(actions: np.ndarray, step_index: int, stamp_ns: int,
                  session_id: int = NO_SESSION, signer: Signer | None = None,
                  first_env: int = 0) -> bytes:
    """The CommandBatch of :func:`command_msg` as CDR bytes, for a raw publish."""
    return serialize(CommandBatch, _signed(COMMAND_BATCH_TYPE, COMMAND_SIGNED, command_fields(
        actions, step_index, stamp_ns, session_id, first_env), signer))


def command_msg(actions: np.ndarray, step_index: int, stamp_ns: int | None = None,
                session_id: int = NO_SESSION, signer: Signer | None = None,
                first_env: int = 0) -> CommandBatch:
    return to_msg(CommandBatch, _signed(COMMAND_BATCH_TYPE, COMMAND_SIGNED, command_fields(
        actions, step_index, stamp_ns, session_id, first_env), signer))


def spec_msg(env: SafeVectorEnv, seed: int, sim_id: str, stamp_ns: int | None = None,
             signer: Signer | None = None) -> EnvSpec:
    """The latched EnvSpec of a sim's vector env, signed under the run key if there is one."""
    return to_msg(EnvSpec, _signed(ENV_SPEC_TYPE, SPEC_SIGNED,
                                   spec_fields(env, seed, sim_id, stamp_ns), signer))

def check_command(msg: CommandBatch, expected_step: int, num_envs: int,
                  act_dim: int, first_env: int = 0) -> str | None:
    """Why a command must be rejected, or None if it is valid: it must be for the step
    expected next and for that step's env group (``first_env``, ``num_envs``)."""
    if msg.step_index != expected_step:
        return (f"wrong step index {msg.step_index}: expected {expected_step} "
                "(one command per group step, in order)")
    if msg.first_env != first_env:
        return (f"wrong env group first_env={msg.first_env}: step {expected_step} is for "
                f"the envs from first_env={first_env} on (the groups of the session's reset)")
    if msg.num_envs != num_envs or msg.act_dim != act_dim:
        return (f"wrong shape num_envs={msg.num_envs} act_dim={msg.act_dim}: expected "
                f"num_envs={num_envs} act_dim={act_dim}")
    if len(msg.actions) != num_envs * act_dim:
        return (f"wrong length {len(msg.actions)} of actions: expected "
                f"num_envs*act_dim = {num_envs * act_dim}")
    if not all_finite(msg.actions):
        actions = np.frombuffer(msg.actions, dtype=np.float64)
        bad = int(np.count_nonzero(~np.isfinite(actions)))
        return f"{bad} non-finite action value(s) (NaN or inf): expected finite numbers"
    return None


def check_answer(msg: StepBatch, spec: Mapping[str, Any], session_id: int,
                 step_index: int, signer: Signer,
                 group: tuple[int, int] | None = None) -> tuple[str, str] | None:
    """Why an answer must not be trained on, as (kind, message), or None.

    It must be of this session, from the sim of ``spec``, for the step asked for, signed
    under the run key, of the env group asked for (``group``: first env and count; None:
    all of the sim's envs), with finite values, costs >= 0, valid final-observation ids and
    a reward vector per env of the spec's objectives (none for one reward).
    Cheapest checks first."""
    if msg.session_id != session_id:
        return "session", (f"session {msg.session_id:016x} is not this learner's "
                           f"({session_id:016x})")
    if msg.sim_id != spec["sim_id"]:
        return "sim_id", (f"sim_id {msg.sim_id!r} is not the sim of this namespace "
                          f"({spec['sim_id']!r})")
    if msg.step_index != step_index:
        return "step_index", (f"step index {msg.step_index} was not asked for (expected "
                              f"{step_index})")
    if not signer.verify(STEP_BATCH_TYPE, msg, STEP_SIGNED):
        return "mac", "bad MAC: not signed with this run's key (key_file)"
    first, n = group or (0, spec["num_envs"])
    d = spec["obs_dim"]
    if msg.first_env != first:
        return "group", (f"env group first_env={msg.first_env} was not asked for (expected "
                         f"{first})")
    if msg.num_envs != n or msg.obs_dim != d:
        return "shape", (f"wrong shape num_envs={msg.num_envs} obs_dim={msg.obs_dim}: "
                         f"expected num_envs={n} obs_dim={d}")
    lengths = {"observations": n * d, "rewards": n, "costs": n, "terminated": n,
               "truncated": n, "final_observations": len(msg.final_env_ids) * d,
               "reward_vectors": n * len(spec["objectives"])}
    for name, want in lengths.items():
        if len(getattr(msg, name)) != want:
            return "length", f"wrong length {len(getattr(msg, name))} of {name}: expected {want}"
    for name in ("observations", "rewards", "costs", "final_observations", "reward_vectors"):
        if not all_finite(getattr(msg, name)):
            return "non-finite", f"non-finite {name} (NaN or inf): expected finite numbers"
    if msg.costs and min(msg.costs) < 0:  # finite here: min is exact, and cheap
        return "negative cost", "negative cost: expected costs >= 0"
    ids = list(msg.final_env_ids)
    if ids != sorted(set(ids)) or (ids and ids[-1] >= n):
        return "final_env_ids", (f"final_env_ids {ids[:8]} are not distinct sorted env ids "
                                 f"below {n}")
    return None


def spec_to_dict(msg: EnvSpec) -> dict:
    return {"task": msg.task, "sim_id": msg.sim_id, "num_envs": msg.num_envs,
            "obs_dim": msg.obs_dim, "act_dim": msg.act_dim,
            "action_low": np.asarray(msg.action_low), "action_high": np.asarray(msg.action_high),
            "dt": msg.dt, "max_episode_steps": msg.max_episode_steps,
            "env_index_offset": msg.env_index_offset,
            "objectives": tuple(msg.objective_names)}


def diagnostic_msg(name: str, hardware_id: str, message: str, values: Mapping[str, Any],
                   stamp: Time, level: bytes = DiagnosticStatus.ERROR) -> DiagnosticArray:
    """A /diagnostics message of one status: the nodes' report of what they refused."""
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id)
    status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    diag = DiagnosticArray(status=[status])
    diag.header.stamp = stamp
    return diag


def stats_msg(row: Mapping[str, Any], stamp_ns: int, session_id: int,
              signer: Signer) -> UpdateStats:
    """learner/stats of one update, in the run's session and signed under the run key when
    there is one: a recorder, and so every reader of the record, takes no other."""
    fields = stats_fields(row, stamp_ns, session_id)
    if signer.enabled:
        signer.sign(UPDATE_STATS_TYPE, fields, STATS_SIGNED)
    return to_msg(UpdateStats, fields)


def policy_msg(epoch: int, format_name: str, data: bytes, stamp_ns: int, session_id: int,
               signer: Signer) -> PolicyCheckpoint:
    """learner/policy after an update, in the run's session and signed as :func:`stats_msg`
    (what espo eval and policy_node deploy from a record)."""
    fields = policy_fields(epoch, format_name, data, stamp_ns, session_id)
    if signer.enabled:
        signer.sign(POLICY_CHECKPOINT_TYPE, fields, POLICY_SIGNED)
    return to_msg(PolicyCheckpoint, fields)


def run_info_msg(metadata: dict[str, str], session_id: int, learner_id: str,
                 stamp_ns: int, signer: Signer) -> RunInfo:
    """The latched learner/run_info: the run's espo_run metadata and session, signed under
    the run key when there is one (a recorder with the key trusts only that)."""
    fields = run_info_fields(metadata, session_id, learner_id, signer.enabled, stamp_ns)
    if signer.enabled:
        signer.sign(RUN_INFO_TYPE, fields, RUN_INFO_SIGNED)
    return to_msg(RunInfo, fields)
