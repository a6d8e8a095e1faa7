"""An executor that takes a node's busy subscriptions in batches (recorder_node).

rclpy's executor rebuilds its wait set in Python at every wake-up (0.5-1 ms of CPU on this
2-core machine) and wakes once per message of a subscription it runs. BatchExecutor waits
on those subscriptions (kept out of rclpy's wait sets by NeverExecuted) with a wait set of
its own, lets the rest of a burst arrive for ``batch_period``, then calls ``take`` once for
all of it. The node's timers and services still run through the ordinary executor, one
``service_period`` apart. ``rclpy.spin(node, executor=BatchExecutor(...))`` stays the
node's loop, and a SIGINT/SIGTERM (rclpy's signal guard condition) wakes it at once.
Uses rclpy's pybind layer like espo_ros/ros/taker.py (rclpy 7.1).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


class BatchExecutor(SingleThreadedExecutor):
    def __init__(self, subscriptions: list, take: Callable[[], None], batch_period: float,
                 service_period: float, context=None):
        super().__init__(context=context)
        self.subscriptions = list(subscriptions)
        self.take = take
        self.batch_period = batch_period
        self.service_period = service_period
        self.wake_ups = 0
        self._wait_set = None
        self._next_service = 0.0

    def spin_once(self, timeout_sec: float | None = None) -> None:
        now = time.monotonic()
        if now >= self._next_service:
            self._next_service = now + self.service_period
            super().spin_once(timeout_sec=0)  # the node's timers and services
            return
        if self._wait(self._next_service - now):
            self.wake_ups += 1
            time.sleep(self.batch_period)  # the rest of the burst arrives meanwhile
            self.take()

    def _wait(self, timeout: float) -> bool:
        """Blocks until a batched subscription has data (True), a stop signal or the
        executor's own guard condition fires, or ``timeout`` seconds pass."""
        guards = [self._sigint_gc.handle, self._guard.handle]
        if self._wait_set is None:
            self._wait_set = _rclpy.WaitSet(len(self.subscriptions), len(guards), 0, 0, 0, 0,
                                            self.context.handle)
        handles = [s.handle for s in self.subscriptions]
        for h in handles + guards:
            h.__enter__()
        try:
            with self.context.handle:
                self._wait_set.clear_entities()
                for h in handles:
                    self._wait_set.add_subscription(h)
                for h in guards:
                    self._wait_set.add_guard_condition(h)
                self._wait_set.wait(int(max(timeout, 0.0) * 1e9))
                return bool(self._wait_set.get_ready_entities("subscription"))
        finally:
            for h in handles + guards:
                h.__exit__(None, None, None)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        if self._wait_set is not None:  # before the context it belongs to goes
            self._wait_set.destroy_when_not_in_use()
            self._wait_set = None
        return super().shutdown(timeout_sec)
