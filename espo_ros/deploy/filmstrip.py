"""``espo report``'s filmstrip: a few frames of one episode of a run's final policy.

The policy is the one ``espo eval`` and the policy node load (:func:`load_policy`: the
record's last PolicyCheckpoint, or a checkpoint file), acting with its mean action. The
episode is env 0's first one with the run's seed: the task's vector env reset with
``cfg.seed`` (env 0's seed in training), then env 0 stepped until its episode ends, by
hand rather than through ``SafeVectorEnv.step``, whose same-step autoreset would replace
the final state before it could be drawn. Every step's scene (espo_ros/envs/scene.py) is
kept; ``frames`` of them, spread evenly from the reset to the last step, are drawn by
espo_ros/record/scene_plot.py, each titled with its step, the episode's return and cost so
far and the cost limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from espo_ros.algo.checkpoint import CheckpointError
from espo_ros.deploy.policy import LAST, Policy, load_policy
from espo_ros.envs.scene import GeomView, geom_views, mesh_triangles, unwrap_mujoco
from espo_ros.envs.tasks import TASKS
from espo_ros.envs.vector_env import SafeVectorEnv
from espo_ros.record.reader import RecordError
from espo_ros.record.scene_plot import draw_scene, robot_window

FRAMES = 6
PANEL_INCHES = 2.2
DPI = 100
# Tasks seen from above: navigation (the hazards lie on the floor), the reacher (an arm
# on a table) and the swimmer (it swims in the x-y plane); the rest move in x-z.
TOP_VIEW_BASES = frozenset({"Reacher-v5", "Swimmer-v5"})
# Fixed arenas: the whole layout stays in view; a locomotion robot is followed.
FIXED_BASES = frozenset({"Reacher-v5"})


def projection_of(task: str) -> tuple[str, bool]:
    """(projection, whether the camera follows the robot) for a task (a task not
    registered here, your own robot, is seen from the side and followed)."""
    spec = TASKS.get(task)
    if spec is None:
        return "side", True
    if spec.family == "navigation":
        return "top", False
    return ("top" if spec.base_env in TOP_VIEW_BASES else "side",
            spec.base_env not in FIXED_BASES)


@dataclass
class Frame:
    """The scene after ``step`` steps of the episode (0: after the reset)."""

    step: int
    ep_ret: float
    ep_cost: float
    views: list[GeomView]


@dataclass
class Episode:
    task: str
    seed: int
    cost_limit: float
    frames: list[Frame]  # every step's scene, the reset's first
    terminated: bool
    meshes: dict[int, np.ndarray] = field(default_factory=dict)  # mesh id -> vertices

    @property
    def length(self) -> int:
        return self.frames[-1].step


def replay_episode(policy: Policy) -> Episode:
    """Env 0's first episode of ``policy``'s task with the run's seed, mean actions."""
    cfg = policy.cfg
    vec = SafeVectorEnv(cfg.task, 1, env_module=cfg.env_module, model=cfg.model)
    try:
        env = vec.envs[0]
        obs = vec.reset(cfg.seed)[0]
        model, data = unwrap_mujoco(env)
        frames = [Frame(0, 0.0, 0.0, geom_views(model, data))]
        ep_ret = ep_cost = 0.0
        done = terminated = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
            ep_ret += float(reward)
            ep_cost += float(info["cost"])
            done = bool(terminated or truncated)
            frames.append(Frame(len(frames), ep_ret, ep_cost, geom_views(model, data)))
        meshes = {v.mesh: mesh_triangles(model, v.mesh).reshape(-1, 3)
                  for v in frames[0].views if v.kind == "mesh" and v.mesh >= 0}
    finally:
        vec.close()
    return Episode(cfg.task, cfg.seed, policy.cost_limit, frames, bool(terminated), meshes)


def chosen_steps(length: int, frames: int = FRAMES) -> list[int]:
    """``frames`` steps spread evenly over 0..length, both ends included (fewer when the
    episode is shorter)."""
    return sorted({int(round(s)) for s in np.linspace(0, length, min(frames, length + 1))})


def draw_filmstrip(episode: Episode, frames: int = FRAMES) -> Figure:
    """The filmstrip as a matplotlib Figure (no pyplot state): one panel per chosen step."""
    steps = chosen_steps(episode.length, frames)
    projection, follow = projection_of(episode.task)
    chosen = [episode.frames[s] for s in steps]
    windows = robot_window([f.views for f in chosen], projection, follow)
    fig = Figure(figsize=(PANEL_INCHES * len(chosen), PANEL_INCHES + 0.45), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(chosen), squeeze=False)[0]
    for ax, frame, window in zip(axes, chosen, windows):
        draw_scene(ax, frame.views, projection, window, episode.meshes)
        ax.set_title(f"step {frame.step}\nreturn {frame.ep_ret:.1f}, cost "
                     f"{frame.ep_cost:.4g} (limit {episode.cost_limit:g})", fontsize=7)
    end = "terminated" if episode.terminated else "truncated"
    fig.suptitle(f"{episode.task}: final policy, mean action, seed {episode.seed}; "
                 f"episode of {episode.length} steps ({end}), "
                 f"{'top' if projection == 'top' else 'side'} view", fontsize=8)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.02, top=0.76, wspace=0.05)
    return fig


def write_filmstrip(source: str | Path, path: Path, frames: int = FRAMES) -> Episode:
    """Replays the final policy of ``source`` (a record, a run folder or a checkpoint) and
    writes its filmstrip PNG to ``path``; returns the episode drawn."""
    episode = replay_episode(load_policy(source, LAST))
    fig = draw_filmstrip(episode, frames)
    path.parent.mkdir(parents=True, exist_ok=True)
    # No Software/date metadata: the same episode makes the same file.
    fig.savefig(path, dpi=DPI, format="png", metadata={"Software": None})
    return episode


def report_filmstrip(record: Path, out_dir: Path) -> str:
    """``espo report``'s filmstrip.png of ``record``'s final policy, with a line saying what
    it shows; without a policy to replay, a line saying why and no file (the report's other
    files are written already). Returns the name to list among the report's files, or ""."""
    try:
        episode = write_filmstrip(record, out_dir / "filmstrip.png")
    except (CheckpointError, RecordError) as err:  # no PolicyCheckpoint, or not one that fits
        print(f"espo report: no filmstrip: {' '.join(str(err).split())}")
        return ""
    print(f"espo report: filmstrip.png: {episode.task}, seed {episode.seed}, "
          f"{episode.length} steps of {record.name}'s final policy")
    return ", filmstrip.png"
