"""The messages of a run as plain field values: the one place that fills message fields.

ROS-free. The in-process recorder and the nodes' raw publishes encode these values with the
one CDR codec (:mod:`espo_ros.wire.cdr`); ``espo_ros.ros.convert`` sets the same values on
rclpy messages for the nodes. Keys are the .msg field names of ``msg_schemas/msg/``; values
are held the way a ROS 2 Python message holds them, so the nodes' setters take them with no
per-element check:

- scalars: ``int``, ``float``, ``bool``, ``str``;
- ``float64[]`` / ``uint32[]`` / ``uint8[]``: ``array.array`` of typecode ``d`` / ``I`` / ``B``
  (a 1-D numpy array of that dtype is accepted too);
- ``bool[]`` and ``string[]``: lists;
- a nested message (``header``, ``stamp``): a dict of its own fields.

A field left out keeps the message's default (zero, empty), as a fresh rclpy message has it:
``header`` is only filled when a stamp is given.
"""

from __future__ import annotations

import array
import json
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from espo_ros.contract import UPDATE_STATS_TYPE
from espo_ros.wire.schema import message_fields

if TYPE_CHECKING:  # annotations only: the record needs no task or simulator
    from espo_ros.envs.vector_env import SafeVectorEnv, VectorStep

Fields = dict[str, Any]

# UpdateStats' typed fields and the metric each one carries (the metrics row's names).
STATS_FIELD_METRICS: dict[str, str] = {
    "epoch": "Train/Epoch", "conflict_cosine": "ESPO/ConflictCosine",
    "samples_used": "ESPO/SamplesUsed", "next_samples": "ESPO/NextSamples",
    "topped_up": "ESPO/ToppedUp", "ep_ret": "Metrics/EpRet", "ep_cost": "Metrics/EpCost",
    "ep_len": "Metrics/EpLen", "kl": "Train/KL", "total_env_steps": "TotalEnvSteps",
}
# Their Python types, as a ROS 2 message holds them, from UpdateStats.msg: a field renamed
# there and not here fails at import (KeyError), not at the first update.
_STATS_TYPES = {f.name: f.type for f in message_fields(UPDATE_STATS_TYPE)}
_STATS_FIELD_TYPES: dict[str, type] = {
    name: {"bool": bool, "float32": float, "float64": float}.get(_STATS_TYPES[name], int)
    for name in STATS_FIELD_METRICS}
MODE_METRIC = "ESPO/Mode"
"""The string metric carried by UpdateStats.mode (keys/values hold only numbers)."""
SAMPLE_TIMING_METRIC = "ESPO/SampleTiming"
"""The string metric a record keeps once, in the ``espo_run`` metadata (sample_timing)."""

_NS = 1_000_000_000


def time_fields(stamp_ns: int) -> dict[str, int]:
    """builtin_interfaces/Time of ``stamp_ns`` (integer nanoseconds >= 0)."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    return {"sec": sec, "nanosec": nanosec}


def _stamped(fields: Fields, stamp_ns: int | None) -> Fields:
    if stamp_ns is not None:
        fields["header"] = {"stamp": time_fields(stamp_ns)}
    return fields


def f64(values: Any) -> array.array:
    """float64[] values: ``values`` flattened (C order) into an ``array.array('d')``."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def step_fields(step: VectorStep, step_index: int, sim_id: str,
                stamp_ns: int | None = None, session_id: int = 0, first_env: int = 0) -> Fields:
    """StepBatch: one vector step of a sim's envs from ``first_env`` on (all of them, or one
    env group), final observations sorted by env; ``reward_vectors`` (N, K) flattened, empty
    for a task with one reward.

    ``session_id`` 0: outside any session (an in-process record); the ``mac`` is left empty
    (espo_ros.protocol.Signer.sign sets it)."""
    num_envs, obs_dim = step.observations.shape
    ids = sorted(step.final_observations)
    finals = array.array("d")
    for i in ids:  # appended one by one: cheaper than np.stack for the few that reset
        finals.frombytes(np.ascontiguousarray(step.final_observations[i],
                                              dtype=np.float64).tobytes())
    fields = {
        "session_id": int(session_id), "sim_id": sim_id, "step_index": int(step_index),
        "first_env": int(first_env), "num_envs": num_envs,
        "obs_dim": obs_dim, "observations": f64(step.observations),
        "rewards": f64(step.rewards), "costs": f64(step.costs),
        "terminated": step.terminated.tolist(), "truncated": step.truncated.tolist(),
        "final_env_ids": array.array("I", ids), "final_observations": finals,
        "clipped_actions": int(step.clipped_actions),
        "reward_vectors": array.array("d") if step.reward_vectors is None
        else f64(step.reward_vectors),
    }
    return fields if stamp_ns is None else _stamped(fields, stamp_ns)


def command_fields(actions: np.ndarray, step_index: int,
                   stamp_ns: int | None = None, session_id: int = 0,
                   first_env: int = 0) -> Fields:
    """CommandBatch: the actions (num_envs x act_dim) of the envs from ``first_env`` on for
    step ``step_index`` (session and mac as for :func:`step_fields`)."""
    num_envs, act_dim = actions.shape
    fields = {"session_id": int(session_id), "step_index": int(step_index),
              "first_env": int(first_env), "num_envs": num_envs, "act_dim": act_dim,
              "actions": f64(actions)}
    return fields if stamp_ns is None else _stamped(fields, stamp_ns)


def spec_fields(env: SafeVectorEnv, seed: int, sim_id: str,
                stamp_ns: int | None = None) -> Fields:
    """EnvSpec: what a sim's vector env is (sizes, bounds, dt, episode length, cost, the
    names of a multi-objective task's rewards)."""
    return _stamped({
        "task": env.task, "sim_id": sim_id, "num_envs": int(env.num_envs),
        "obs_dim": int(env.obs_dim), "act_dim": int(env.act_dim),
        "action_low": f64(env.action_low), "action_high": f64(env.action_high),
        "dt": float(env.dt), "max_episode_steps": int(env.max_episode_steps),
        "cost_limit_hint": float(env.spec.default_cost_limit), "seed": int(seed),
        "env_index_offset": int(env.env_index_offset),
        "cost_description": env.spec.cost_description,
        "objective_names": list(env.objectives),
    }, stamp_ns)


def stats_fields(row: Mapping[str, Any], stamp_ns: int | None = None,
                 session_id: int = 0) -> Fields:
    """UpdateStats of one metrics row: the typed fields, mode, and every numeric metric in
    ``keys``/``values`` in the row's order (string metrics are not repeated there), in the
    run's ``session_id`` (0: in-process)."""
    fields: Fields = {name: _STATS_FIELD_TYPES[name](row[metric])
                      for name, metric in STATS_FIELD_METRICS.items()}
    fields["session_id"] = int(session_id)
    fields["mode"] = str(row[MODE_METRIC])
    numeric = [(k, v) for k, v in row.items() if not isinstance(v, str)]
    fields["keys"] = [k for k, _ in numeric]
    fields["values"] = array.array("d", [float(v) for _, v in numeric])
    return _stamped(fields, stamp_ns)


def policy_fields(epoch: int, format_name: str, data: bytes,
                  stamp_ns: int | None = None, session_id: int = 0) -> Fields:
    """PolicyCheckpoint: ``data`` (the payload bytes, e.g. safetensors) in ``format_name``,
    in the run's ``session_id`` (0: in-process)."""
    return _stamped({"session_id": int(session_id), "epoch": int(epoch),
                     "format": format_name, "data": array.array("B", data)}, stamp_ns)


def run_info_fields(metadata: dict[str, str], session_id: int, learner_id: str,
                    authenticated: bool, stamp_ns: int | None = None) -> dict:
    """RunInfo (learner/run_info): the ``espo_run`` record as JSON, and the run's session."""
    fields = {"learner_id": learner_id, "session_id": int(session_id),
              "authenticated": bool(authenticated),
              "metadata_json": json.dumps(metadata, sort_keys=True)}
    return fields if stamp_ns is None else _stamped(fields, stamp_ns)


def clock_fields(stamp_ns: int) -> Fields:
    """rosgraph_msgs/Clock at ``stamp_ns``."""
    return {"clock": time_fields(stamp_ns)}
