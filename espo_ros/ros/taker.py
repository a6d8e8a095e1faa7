"""Taking messages on the thread that needs them, bypassing the rclpy executor.

rclpy's Python executor costs a few hundred microseconds per callback (wait-set rebuild,
task machinery, GIL hand-offs between threads). On the lockstep path that is paid twice per
vector step, so the learner's StepBatch and the sim's CommandBatch subscriptions are kept
out of every executor and read here with a wait set of their own. Uses rclpy's pybind
layer (rclpy 7.1, pinned in requirements.lock.txt).
"""

from __future__ import annotations

from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile


class NeverExecuted(CallbackGroup):
    """A callback group no executor ever runs: its entities stay out of their wait sets."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


def _not_called(_msg: Any) -> None:
    raise AssertionError("taken by SubscriptionTaker, never by an executor")


class SubscriptionTaker:
    """Subscriptions whose messages the calling thread waits for and takes itself."""

    def __init__(self, node: Node):
        self.node = node
        self.group = NeverExecuted()
        self.subscriptions = []
        self._wait_set = None

    def subscribe(self, msg_type, topic: str, qos: QoSProfile, raw: bool = False):
        """``raw``: take_all returns the serialised bytes (the reader decides what to decode).
        """
        # Default QoS event callbacks would put event handlers in the executor's wait set,
        # which then wakes on every message too: off.
        sub = self.node.create_subscription(
            msg_type, topic, _not_called, qos, callback_group=self.group,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False), raw=raw)
        self.subscriptions.append(sub)
        return sub

    @staticmethod
    def take_all(sub) -> list:
        """Every message that has arrived on ``sub`` (never blocks)."""
        out = []
        with sub.handle:
            while True:
                info = sub.handle.take_message(sub.msg_type, sub.raw)
                if info is None:
                    return out
                out.append(info[0])

    def wait(self, subs: list, timeout: float) -> None:
        """Blocks until one of ``subs`` has data or ``timeout`` seconds pass."""
        if self._wait_set is None:
            self._wait_set = _rclpy.WaitSet(len(self.subscriptions), 0, 0, 0, 0, 0,
                                            self.node.context.handle)
        handles = [s.handle for s in subs]
        for h in handles:
            h.__enter__()
        try:
            with self.node.context.handle:
                self._wait_set.clear_entities()
                for h in handles:
                    self._wait_set.add_subscription(h)
                self._wait_set.wait(int(timeout * 1e9))
        finally:
            for h in handles:
                h.__exit__(None, None, None)

    def close(self) -> None:
        """Frees the wait set now: left to the garbage collector it could outlive the context."""
        if self._wait_set is not None:
            self._wait_set.destroy_when_not_in_use()
            self._wait_set = None
