"""sim_node: N copies of a safe MuJoCo task, stepped in lockstep with a learner over ROS 2.

A lifecycle node: configure reads the parameters and builds the envs; activate serves
(EnvSpec, resets, commands); deactivate stops serving, keeping lease and step index; cleanup
closes the envs; shutdown exits 0. autostart (default true) configures and activates at start.

Topics (relative to the node's namespace, /espo by default):
  sim/spec (EnvSpec, latched), sim/transitions (StepBatch), learner/command (CommandBatch, in),
  sim/reset (Reset service), /clock (sim time, never rewound), /diagnostics (rejections),
  sim/markers (MarkerArray of env markers_env at markers_rate Hz of sim time; off by default).
A reset opens a session; only that session's commands step the sims (signed with key_file
when one is given); a command sent again is answered again, never stepped twice.
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
from builtin_interfaces.msg import Time
from espo_msgs.msg import CommandBatch
from espo_msgs.srv import Reset
from rclpy.exceptions import InvalidHandle
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock

from espo_ros.config_ranges import MAX_GROUPS
from espo_ros.contract import (
    COMMAND_BATCH_TYPE,
    EXIT_IDLE,
    RESET_TYPE,
    SEED_MAX,
)
from espo_ros.protocol import (
    COMMAND_SIGNED,
    NO_SESSION,
    RESET_REQUEST_SIGNED,
    RESET_RESPONSE_SIGNED,
)
from espo_ros.ros.convert import check_command, diagnostic_msg, f64, spec_msg, step_bytes
from espo_ros.ros.fast_cdr import deserialize
from espo_ros.ros.node_main import NodeEntry, NodeRun, node_main
from espo_ros.ros.taker import SubscriptionTaker
from espo_ros.wire.cdr import sequence_key
from sim_node.lifecycle import SimLifecycle
from sim_node.params import PARAMETER_NAMES


class SimNode(SimLifecycle):
    # ---------------------------------------------------------------- messages
    def publish_spec(self) -> None:
        self.spec_pub.publish(spec_msg(self.env, self.last_seed, self.sim_id, self.sim_time_ns,
                                      self.signer))

    def reject(self, reason: str, step_index: int, what: str = "command") -> None:
        """Counts a rejected message; logs and reports it on /diagnostics (at most 10 a
        second, so a flood of foreign messages cannot flood the log in turn)."""
        self.rejected += 1
        if not self.report_limit.allow(time.monotonic()):
            return
        self.get_logger().warn(f"rejected {what} for step {step_index}: {reason}")
        self.diag_pub.publish(diagnostic_msg(
            f"{self.sim_id}: {what}", self.sim_id, reason,
            {"step_index": step_index, "expected_step_index": self.next_step,
             "rejected_total": self.rejected, "not_reported": self.report_limit.suppressed},
            self.get_clock().now().to_msg()))

    def on_command_bytes(self, data: bytes) -> None:
        # Cheapest checks first: a flood of foreign commands costs an offset read each.
        try:
            session, index = sequence_key(COMMAND_BATCH_TYPE, data)
            if not self.active:
                self.reject(self.inactive("commands are dropped"), index)
                return
            if session != self.lease.session or session == NO_SESSION:  # 0: not leased
                self.reject(self.lease.refusal(session), index)
                return
            msg = deserialize(data, CommandBatch)
        except Exception:  # noqa: BLE001 - any decoding failure is a malformed message
            self.reject("malformed: not a CommandBatch's bytes", -1)
            return
        self.on_command(msg)

    def on_command(self, msg: CommandBatch) -> None:
        """A command of the leased session (on_command_bytes checked it)."""
        if not self.signer.verify(COMMAND_BATCH_TYPE, msg, COMMAND_SIGNED):
            self.reject("bad MAC: not signed with this run's key (key_file)", msg.step_index)
            return
        now_ns = time.monotonic_ns()
        self.lease.renew(now_ns)
        self.last_command_ns = now_ns
        repeat = self.answers.get(msg.step_index)
        if repeat is not None:
            # The learner heard no answer and sent the command again: answer from the cache,
            # never step twice.
            self.duplicates += 1
            self.step_pub.publish(repeat)
            return
        first, count = self.expected_group()
        problem = check_command(msg, self.next_step, count, self.env.act_dim, first)
        if problem is not None:
            self.reject(problem, msg.step_index)
            return
        actions = np.frombuffer(msg.actions, dtype=np.float64).reshape(count, self.env.act_dim)
        step = self.env.step_range(first, count, actions)
        if first == 0:  # sim time advances once per round of groups, with env 0's
            self.sim_time_ns += self.dt_ns
        if step.clipped_actions:
            self.clipped_total += step.clipped_actions
        # CDR bytes, published raw: no StepBatch built in Python, none converted in C.
        out = step_bytes(step, msg.step_index, self.sim_id, self.sim_time_ns,
                         self.lease.session, self.signer, first)
        self.next_step += 1
        self.answers[msg.step_index] = out
        self.answers.pop(msg.step_index - len(self.groups), None)  # one round is kept
        self.step_pub.publish(out)
        if self.markers is not None:  # after the answer: off the learner's wait
            self.markers.after_step(first, step, self.sim_time_ns)
        if first == 0 and self.clock_pub is not None:
            sec, nanosec = divmod(self.sim_time_ns, 1_000_000_000)
            self.clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))

    def expected_group(self) -> tuple[int, int]:
        """(first env, count) of the group whose step ``next_step`` is."""
        if not self.groups:  # no reset yet: its commands fail the session check first
            return 0, self.env.num_envs
        return self.groups[(self.next_step - self.group_base) % len(self.groups)]

    def groups_of(self, request: Reset.Request) -> list[tuple[int, int]] | str:
        """The session's env groups from a reset's group_sizes, or why they are invalid."""
        sizes = [int(n) for n in request.group_sizes] or [self.env.num_envs]
        if (len(sizes) > MAX_GROUPS or min(sizes) < 1
                or sum(sizes) != self.env.num_envs):
            return (f"group_sizes {sizes[:MAX_GROUPS + 1]} are invalid: expected at most "
                    f"{MAX_GROUPS} sizes >= 1 that add up to this sim's {self.env.num_envs} "
                    "envs (empty: one group)")
        starts = np.cumsum([0] + sizes[:-1])
        return [(int(a), n) for a, n in zip(starts, sizes)]

    def inactive(self, what: str) -> str:
        return (f"{self.sim_id} is inactive: {what} until it is activated (ros2 lifecycle "
                f"set {self.sim_id} activate)")

    def reset_refusal(self, request: Reset.Request) -> str | None:
        if not self.signer.verify(RESET_TYPE + "_Request", request, RESET_REQUEST_SIGNED):
            return "bad MAC: the reset is not signed with this run's key (key_file)"
        if request.release:  # the session id travels in the clear: the MAC guards this
            return self.lease.release(request.session_id)  # inactive too: the envs stay
        if not self.active:
            return self.inactive("resets are refused")
        top = SEED_MAX - self.params.env_index_offset - self.env.num_envs
        if not 0 <= request.seed <= top:
            return (f"seed {request.seed} is invalid: expected 0 <= seed <= {top} (env i "
                    f"gets seed + {self.params.env_index_offset} + i, an int64)")
        groups = self.groups_of(request)
        if isinstance(groups, str):
            return groups
        return self.lease.open(request.session_id, request.learner_id, time.monotonic_ns())

    def on_reset(self, request: Reset.Request, response: Reset.Response) -> Reset.Response:
        with self.serving:  # on the executor's thread; commands are on main's
            return self._on_reset(request, response)

    def _on_reset(self, request: Reset.Request, response: Reset.Response) -> Reset.Response:
        # simulation_interfaces-like "reset all": state resets, time and step index go on.
        response.session_id = request.session_id
        response.next_step_index = self.next_step
        refusal = self.reset_refusal(request)
        if refusal is not None:
            self.reject(refusal, self.next_step, what="release" if request.release else "reset")
            response.success = False
            response.message = refusal
        elif request.release:
            self.answers = {}  # the session's re-sent commands are refused, not answered
            response.success = True
            response.message = (f"released session {request.session_id:016x} of "
                                f"{request.learner_id or 'a learner'}; the envs are not reset")
            self.get_logger().info(response.message)
        else:
            obs = self.env.reset(int(request.seed))
            if self.markers is not None:
                self.markers.reset()
            self.last_seed = int(request.seed)
            self.answers = {}  # a command from before the reset is not answered again
            self.groups, self.group_base = self.groups_of(request), self.next_step
            self.publish_spec()
            response.success = True
            response.message = (f"reset {self.env.num_envs} envs with seed {request.seed} "
                                f"(+ {self.params.env_index_offset} + i) for session "
                                f"{request.session_id:016x}")
            response.observations = f64(obs)
            self.last_command_ns = time.monotonic_ns()
        response.mac = self.signer.sign(RESET_TYPE + "_Response", {
            "session_id": response.session_id, "success": response.success,
            "message": response.message, "next_step_index": response.next_step_index,
            "observations": response.observations}, RESET_RESPONSE_SIGNED)["mac"]
        return response

    def check_idle(self) -> None:
        idle = (time.monotonic_ns() - self.last_command_ns) / 1e9
        if idle > self.params.idle_timeout:
            self.get_logger().error(
                f"no command for {idle:.1f} s (idle_timeout {self.params.idle_timeout} s); "
                "shutting down")
            raise SystemExit(EXIT_IDLE)

    def destroy_node(self) -> None:
        if self.rejected or self.clipped_total or self.duplicates:
            # Printed, not logged: after Ctrl-C the context (and /rosout) is already gone.
            print(f"sim_node {self.sim_id}: rejected messages: {self.rejected}, commands "
                  f"answered again: {self.duplicates}, clipped action values: "
                  f"{self.clipped_total}", flush=True)
        if self.env is not None:
            self.env.close()
        self.command_taker.close()
        super().destroy_node()


def serve_commands(node: SimNode) -> None:
    """Takes the commands on this thread, from the command subscription's own wait set, while
    an executor thread serves the rest (resets, lifecycle, parameters, the idle timer);
    node.serving keeps them apart. Returns once the node is finished; raises what the
    executor raised (SystemExit of the idle check, a shutdown)."""
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    failure: list[BaseException] = []

    def spin() -> None:
        try:
            executor.spin_until_future_complete(node.finished)
        except BaseException as err:  # noqa: BLE001 - handed to the main thread
            failure.append(err)

    spinner = threading.Thread(target=spin, name="sim_node executor", daemon=True)
    spinner.start()
    try:
        while spinner.is_alive():
            sub = node.command_sub
            if sub is None:  # unconfigured: nothing to take
                time.sleep(0.05)
                continue
            try:
                node.command_taker.wait([sub], 0.1)  # a stop is seen within 0.1 s
            except InvalidHandle:  # cleaned up meanwhile
                continue
            with node.serving:
                if node.command_sub is not sub:
                    continue
                for data in SubscriptionTaker.take_all(sub):
                    node.on_command_bytes(data)
    finally:
        executor.shutdown(timeout_sec=1.0)
        spinner.join(timeout=2.0)
    if failure:
        raise failure[0]


ENTRY = NodeEntry("sim_node", __doc__, PARAMETER_NAMES)


def serve(run: NodeRun) -> None:
    run.node = SimNode()  # a bad parameter raises ValueError here (autostart: configure)
    serve_commands(run.node)  # until shutdown, Ctrl-C or idle_timeout (SystemExit)


def main(args: list[str] | None = None) -> int:
    return node_main(ENTRY, serve, args)


if __name__ == "__main__":
    sys.exit(main())
