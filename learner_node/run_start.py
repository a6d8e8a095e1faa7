"""What learner_node does between finding its sims and its first step: take the sims over
from the run folder's last learner, and wait for a recorder.

Split from learner_node.py, which declares the node's parameters and runs the training.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus

from espo_ros.contract import RESTART_ENV, RESTART_STATUS, SIM_TRANSITIONS, in_namespace
from espo_ros.ros.convert import diagnostic_msg
from espo_ros.ros.remote_env import RemoteVectorEnv
from espo_ros.ros.sim_specs import UNKNOWN_NODE_NAME


class RecorderTimeoutError(RuntimeError):
    """wait_for_recorder gave up: the sims are there, the recorder is not."""


def wait_for_recorder(node, env: RemoteVectorEnv, timeout: float,
                      settle: float = 1.0) -> None:
    """Bounded wait until one node (the recorder) subscribes to every run topic and the
    learner's publishers have matched it; then up to ``settle`` s more for any other
    subscriber the graph shows (a second recorder) to match, without blocking on one that
    never will (a reader of incompatible QoS)."""
    ours = [node.stats_pub, node.policy_pub] + [link.command_pub for link in env.links]
    theirs = [in_namespace(link.namespace, SIM_TRANSITIONS) for link in env.links]

    def subscribers(topic: str) -> list:
        return node.get_subscriptions_info_by_topic(topic)

    def recorder_known() -> bool:
        # A node subscribed to all run topics; a policy_node or `ros2 topic echo` on one
        # topic is not a recorder, and neither is the learner (it reads the transitions).
        # A reader whose node the graph does not know yet (its participant's node list comes
        # after its endpoints) is nobody's: every such reader has the same placeholder name.
        nodes = None
        for topic in [pub.topic_name for pub in ours] + theirs:
            here = {(info.node_namespace, info.node_name) for info in subscribers(topic)
                    if info.node_name != UNKNOWN_NODE_NAME}
            nodes = here if nodes is None else nodes & here
        return bool(nodes)

    def matched(at_least_known: bool) -> bool:
        for pub in ours:
            need = 2 if pub not in (node.stats_pub, node.policy_pub) else 1  # sim + recorder
            if at_least_known:
                need = max(need, len(subscribers(pub.topic_name)))
            if pub.get_subscription_count() < need:
                return False
        return all(node.count_subscribers(topic) >= 2 for topic in theirs)

    deadline = time.monotonic() + timeout
    while not (recorder_known() and matched(False)):
        if time.monotonic() > deadline:
            raise RecorderTimeoutError(
                f"no recorder subscribed to every run topic within {timeout:g} s "
                "(wait_for_recorder is set): start a recorder_node for these sims, or set "
                "wait_for_recorder:=false to train unrecorded")
        time.sleep(0.05)
    settled = time.monotonic() + settle
    while not matched(True) and time.monotonic() < settled:
        time.sleep(0.05)


SESSION_FILE = "learner_session"
"""In a run folder: the session of the learner that last leased its sims (hex)."""


def take_over_the_sims(env: RemoteVectorEnv, run_dir: Path, resuming: bool, log) -> None:
    """A resumed learner first releases the sims from the session of the run folder's last
    learner: one killed (kill -9, a restart by `espo train --restarts`) left its lease on
    them, which would otherwise hold them for lease_timeout. The run folder's lock says that
    learner is gone; the release is signed with the run key. Once its own reset has leased
    the sims, this learner's session is the one written down."""
    path = run_dir / SESSION_FILE
    if resuming and path.exists():
        try:
            before = int(path.read_text().strip(), 16)
        except ValueError:
            before = 0
        if before and before != env.session_id and env.release_predecessor(before):
            log.info(f"released the sims from session {before:016x}, this run's last learner")

    def write_session() -> None:
        tmp = path.with_name(f".{SESSION_FILE}.tmp")
        tmp.write_text(f"{env.session_id:016x}\n")
        tmp.replace(path)

    env.on_leased = write_session


def announce_restart(node, env: RemoteVectorEnv) -> None:
    """A learner `espo train --restarts` started again says why on /diagnostics (a warning,
    ``<learner>: restart``) before its first step, so its record says it too."""
    why = os.environ.get(RESTART_ENV)
    if not why:
        return
    count, _, reason = why.partition(": ")
    env.diag_pub.publish(diagnostic_msg(
        f"{env.learner_id}{RESTART_STATUS}", env.learner_id, reason,
        {"restart": count, "session": f"{env.session_id:016x}"},
        node.get_clock().now().to_msg(), level=DiagnosticStatus.WARN))
