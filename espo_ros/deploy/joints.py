"""An observation vector from a joint state, in a configured joint order (ROS-free).

``joint_names`` and ``joint_fields`` give the common layout, field by field (all positions
of those joints, then all velocities, ...); ``joint_layout`` entries ``JOINT/FIELD`` give any
other order (a Hopper's observation has the positions of all joints but the root's x, then
every velocity). A field is position, velocity or effort, as in sensor_msgs/JointState.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from espo_ros.envs.tasks import make_safe_env

FIELDS = ("position", "velocity", "effort")


def parse_layout(joint_names: Sequence[str], joint_fields: Sequence[str],
                 joint_layout: Sequence[str]) -> list[tuple[str, str]]:
    """[(joint, field), ...] in observation order; one-line ValueError for a bad entry."""
    if joint_layout:
        out = []
        for entry in joint_layout:
            joint, sep, field = str(entry).rpartition("/")
            if not sep or not joint or field not in FIELDS:
                raise ValueError(f"parameter joint_layout entry {entry!r} is invalid; "
                                 f"expected JOINT/FIELD with FIELD one of {', '.join(FIELDS)}")
            out.append((joint, field))
        return out
    for field in joint_fields:
        if field not in FIELDS:
            raise ValueError(f"parameter joint_fields entry {field!r} is invalid; expected "
                             f"one of {', '.join(FIELDS)}")
    if not joint_names:
        raise ValueError("input_type joint_state needs the joint order: set joint_names "
                         "(with joint_fields) or joint_layout")
    return [(joint, field) for field in joint_fields for joint in joint_names]


class JointLayout:
    """Picks the observation out of one joint state's name/position/velocity/effort."""

    def __init__(self, layout: list[tuple[str, str]]):
        self.layout = layout
        self._order: tuple[str, ...] | None = None
        self._index: list[tuple[int, int]] = []  # (field number, index in that array)

    def __len__(self) -> int:
        return len(self.layout)

    def extract(self, names: Sequence[str], arrays: Sequence[Sequence[float]]
                ) -> tuple[np.ndarray | None, str | None]:
        """(observation, None), or (None, what is missing); ``arrays`` in FIELDS order."""
        order = tuple(names)
        if order != self._order:  # a driver's order rarely changes: map it once
            where = {name: i for i, name in enumerate(order)}
            missing = [j for j, _ in self.layout if j not in where]
            if missing:
                return None, (f"joint state has no joint {missing[0]!r} ({len(missing)} of "
                              f"the configured joints missing; it names {len(order)})")
            self._order = order
            self._index = [(FIELDS.index(f), where[j]) for j, f in self.layout]
        obs = np.empty(len(self.layout))
        for k, (field, i) in enumerate(self._index):
            values = arrays[field]
            if i >= len(values):
                joint, name = self.layout[k]
                return None, (f"joint state has {len(values)} {name} values for "
                              f"{len(order)} joints: no {name} of {joint!r}")
            obs[k] = values[i]
        return obs, None


def sim_joints(task: str) -> tuple[list[str], int]:
    """(joint names, k) of a task whose observation is ``qpos[k:]`` then ``qvel`` of its
    joints (Hopper, Walker2d, HalfCheetah, Swimmer): what a bridge needs to
    publish the sim's observation as a joint state (the first k positions are not observed).
    Other tasks (Humanoid's observation holds more than joints) raise a one-line ValueError.
    """
    env = make_safe_env(task)
    try:
        model = env.unwrapped.model
        obs_dim = int(np.prod(env.observation_space.shape))
        names = [model.joint(i).name for i in range(model.njnt)]
        excluded = model.nq + model.nv - obs_dim
    finally:
        env.close()
    if model.nq != model.nv or not 0 <= excluded <= 2:
        raise ValueError(f"{task}'s observation is not the positions and velocities of "
                         "hinge and slide joints alone; a joint-state bridge cannot carry it")
    return names, excluded


def sim_layout(names: list[str], excluded: int) -> list[str]:
    """The policy node's joint_layout for ``sim_joints``: positions but the first k, then
    every velocity."""
    return ([f"{n}/position" for n in names[excluded:]] + [f"{n}/velocity" for n in names])
