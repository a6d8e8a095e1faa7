"""recorder_node: records a run's topics to one MCAP file, as the CDR bytes that arrived.

Subscribes with raw=True (no deserialisation on the hot path), writes with the ROS-free
RunRecorder, flushes on a timer, fsyncs when a policy arrives, finishes on SIGINT/SIGTERM,
and reports per topic what it received, wrote and found missing in the step sequence.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from espo_ros.contract import (
    DEEP_HISTORY,
    LEARNER_POLICY,
    RECORDING_REPORT,
    RUN_METADATA,
    Topic,
    run_topics,
)
from espo_ros.record.metadata import GapTracker, sequence_number
from espo_ros.record.qos import qos_profiles_yaml
from espo_ros.record.writer import RunRecorder
from espo_ros.ros.node_help import print_help_if_asked
from espo_ros.ros.qos import message_class, offered_profile, rclpy_qos


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder_node")
        ro = dict(read_only=True)
        self.declare_parameter("output", "run.mcap", ParameterDescriptor(
            description="MCAP file to write", **ro))
        self.declare_parameter("sim_namespaces", ["/espo"], ParameterDescriptor(
            description="namespaces of the run's sim nodes", **ro))
        self.declare_parameter("metadata_file", "", ParameterDescriptor(
            description="JSON file of the run metadata record (espo_run)", **ro))
        self.declare_parameter("flush_period", 1.0, ParameterDescriptor(
            description="seconds between flushes of the open chunk to disk", **ro))
        self.declare_parameter("compression", "zstd", ParameterDescriptor(
            description="zstd, lz4 or none", **ro))
        output = Path(self.get_parameter("output").value)
        output.parent.mkdir(parents=True, exist_ok=True)
        meta_file = self.get_parameter("metadata_file").value
        metadata = {}
        if meta_file:
            metadata[RUN_METADATA] = {k: str(v) for k, v in
                                      json.loads(Path(meta_file).read_text()).items()}
        self.writer = RunRecorder(output, compression=self.get_parameter("compression").value,
                                  metadata=metadata)
        self.gaps = GapTracker()
        self.channels: dict[str, int] = {}
        self.topics = run_topics(list(self.get_parameter("sim_namespaces").value),
                                 learner_namespace=self.get_namespace())
        for topic in self.topics:
            # A deep reader history: a recorder that falls behind for a moment must not drop.
            self.create_subscription(message_class(topic.type_name), topic.name,
                                     self._callback(topic),
                                     rclpy_qos(topic.qos, min_depth=DEEP_HISTORY), raw=True)
        self.create_timer(float(self.get_parameter("flush_period").value), self.writer.flush)
        self.get_logger().info(f"recording {len(self.topics)} topics to {output}")

    def _channel(self, topic: Topic) -> int:
        """Created at the first message, when the publishers' offered QoS can be asked."""
        if topic.name not in self.channels:
            infos = self.get_publishers_info_by_topic(topic.name)
            qos_yaml = (qos_profiles_yaml([offered_profile(i.qos_profile) for i in infos])
                        if infos else qos_profiles_yaml([topic.qos]))
            type_hash = str(infos[0].topic_type_hash) if infos else None
            self.channels[topic.name] = self.writer.add_channel(
                topic.name, topic.type_name, qos_yaml, type_hash=type_hash)
        return self.channels[topic.name]

    def _callback(self, topic: Topic):
        def on_message(data: bytes, info: dict) -> None:
            self.gaps.count(topic.name)
            seq = sequence_number(topic.type_name, data)
            if seq is not None:
                self.gaps.sequence(topic.name, seq)
            self.writer.write(self._channel(topic), data, int(info["received_timestamp"]),
                              int(info["source_timestamp"]))
            if topic.name.endswith(LEARNER_POLICY):
                self.writer.flush_and_fsync()  # a checkpoint: make everything so far durable
        return on_message

    def finish(self) -> dict[str, str]:
        report = self.gaps.report(self.writer.message_counts)
        if not self.writer.finished:
            self.writer.add_metadata(RECORDING_REPORT, report)
            self.writer.finish()
        return report


def main(args: list[str] | None = None) -> int:
    argv = sys.argv if args is None else args
    if print_help_if_asked(argv, "recorder_node", __doc__, [
            "output", "sim_namespaces", "metadata_file", "flush_period", "compression"]):
        return 0
    # SIGINT and SIGTERM both shut the context down, so spin returns and the file finishes.
    rclpy.init(args=argv, signal_handler_options=rclpy.signals.SignalHandlerOptions.ALL)
    node = None
    try:
        node = RecorderNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            report = node.finish()
            for topic, line in report.items():
                print(f"recorder: {topic}: {line}", flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
