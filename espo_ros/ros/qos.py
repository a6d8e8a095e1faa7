"""The QoS profiles of the topic contract (design.md)."""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

# Step and command path: reliable, keep_last. Lockstep keeps one message in flight for the
# learner, but a reliable KEEP_LAST writer drops its oldest sample when the history is full,
# so a recorder that lags (a loaded machine) would lose messages with depth 10. The depth
# is not part of QoS matching: a deep history costs memory only (~2 MB at N = 16).
STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# Latched: a late subscriber (learner, recorder, dashboard) still gets the last one.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
