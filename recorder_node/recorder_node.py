"""recorder_node: records a run's topics to one MCAP file, as the CDR bytes that arrived.

Subscribes with raw=True (no deserialisation on the hot path unless key_file is set) and
takes what arrived in batches (BatchExecutor: one wake-up per burst, batch_period apart,
not one executor wake-up per message; docs/recording.md, "What recording costs"); writes
with the ROS-free RunRecorder, flushes on a timer, fsyncs when a policy arrives,
finishes on SIGINT/SIGTERM (ignoring further ones until the file is done), and reports per
topic what it received, wrote, found missing in the step sequence of the run's own session
and received from outside it (foreign: other sessions; with key_file also messages without
the run key's MAC). A foreign learner output (UpdateStats, PolicyCheckpoint, RunInfo: what
the record's readers trust) or, with key_file, an EnvSpec without the run key's MAC (a sim
of another run in the same namespace) is written on a hidden topic of its own,
``/_foreign<topic>``, never on the run's. The run's session and metadata come from the
learner's latched learner/run_info (RunInfo); with no metadata_file (ros2 run, ros2
launch) that is the record's espo_run metadata. A failed write (disk full, file size
limit, I/O error) ends it with one line naming the file and exit status 5; the timer
touches heartbeat_file, so a launcher can tell a hung recorder from a quiet run.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message

from espo_ros.contract import (
    COMMAND_BATCH_TYPE,
    ENV_SPEC_TYPE,
    EXIT_OK,
    EXIT_RECORD_FAILED,
    POLICY_CHECKPOINT_TYPE,
    RECORDER_HISTORY,
    RECORDING_REPORT,
    RUN_INFO_TYPE,
    RUN_METADATA,
    STEP_BATCH_TYPE,
    UPDATE_STATS_TYPE,
    QosProfile,
    Topic,
    foreign_topic,
    run_topics,
)
from espo_ros.protocol import (
    COMMAND_SIGNED,
    POLICY_SIGNED,
    RUN_INFO_SIGNED,
    SPEC_SIGNED,
    STATS_SIGNED,
    STEP_SIGNED,
    Signer,
)
from espo_ros.record.bag import finish_record
from espo_ros.record.loss_report import GapTracker
from espo_ros.record.metadata import metadata_of_run_info
from espo_ros.record.qos import qos_profiles_yaml
from espo_ros.record.writer import RunRecorder
from espo_ros.ros.batch_spin import BatchExecutor
from espo_ros.ros.node_help import declare_seconds
from espo_ros.ros.node_main import NodeEntry, NodeRun, node_main
from espo_ros.ros.qos import message_class, offered_profile, rclpy_qos
from espo_ros.ros.spinning import join_signal_handling
from espo_ros.ros.taker import NeverExecuted
from espo_ros.wire.cdr import sequence_key


def read_metadata_file(path: str) -> dict[str, str]:
    """The run metadata JSON object the launcher wrote; a one-line ValueError otherwise."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as err:
        raise ValueError(f"parameter metadata_file:={path}: cannot read it "
                         f"({err.strerror})") from None
    except ValueError as err:
        raise ValueError(f"parameter metadata_file:={path} is not JSON ({err}); expected a "
                         "JSON object of run metadata") from None
    if not isinstance(data, dict):
        raise ValueError(f"parameter metadata_file:={path} holds a JSON "
                         f"{type(data).__name__}; expected a JSON object of run metadata")
    return {k: str(v) for k, v in data.items()}


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder_node")
        ro = dict(read_only=True)
        self.declare_parameter("output", "run.mcap", ParameterDescriptor(
            description="MCAP file to write", **ro))
        self.declare_parameter("sim_namespaces", [self.get_namespace()], ParameterDescriptor(
            description="namespaces of the run's sim nodes (default: the recorder's)", **ro))
        self.declare_parameter("metadata_file", "", ParameterDescriptor(
            description="JSON file of the run metadata record (espo_run)", **ro))
        flush_period = declare_seconds(self, "flush_period", 1.0, "seconds between flushes of "
                                       "the open chunk to disk", 0.01, 3600.0)
        self.batch_period = declare_seconds(
            self, "batch_period", BATCH_PERIOD, "seconds a wake-up lets the rest of a burst "
            "arrive before taking it (the reader history holds it)", 0.0, 1.0)
        self.declare_parameter("compression", "zstd", ParameterDescriptor(
            description="zstd, lz4 or none", **ro))
        self.declare_parameter("heartbeat_file", "", ParameterDescriptor(
            description="file whose mtime the recorder renews every flush_period", **ro))
        self.declare_parameter("key_file", "", ParameterDescriptor(
            description="run key (0600 file): commands, answers and run info without its "
                        "MAC are counted as foreign (empty: trusted by session id)", **ro))
        output = Path(self.get_parameter("output").value)
        meta_file = self.get_parameter("metadata_file").value
        self.file_metadata: dict[str, str] | None = None
        if meta_file:
            self.file_metadata = read_metadata_file(meta_file)
        self.signer = Signer.from_key_file(self.get_parameter("key_file").value or None)
        self.gaps = GapTracker()
        self.run_session: int | None = None  # from the first accepted run info
        self.warned_unsigned = False
        self.channels: dict[str, int] = {}
        self.written_as: dict[str, str] = {}  # topic in the file -> topic it arrived on
        self.topics = run_topics(list(self.get_parameter("sim_namespaces").value),
                                 learner_namespace=self.get_namespace())
        self.declare_parameter("extra_topics", Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description="more topics to record, each NAME=pkg/msg/Type (a policy node's "
                        "action, a robot's joint states)", **ro))
        self.topics += extra_topics(self.get_parameter_or(
            "extra_topics", Parameter("extra_topics", value=[])).value)
        # Taken by _take_all (BatchExecutor), never by rclpy's executor, which rebuilds its
        # wait set in Python at each of its wake-ups. No QoS event handlers: they wake it too.
        never = NeverExecuted()
        self.readers = []
        for topic in self.topics:
            # A deep reader history: a recorder that falls behind for a moment must not drop.
            sub = self.create_subscription(
                message_class(topic.type_name), topic.name, _not_called,
                rclpy_qos(topic.qos, min_depth=RECORDER_HISTORY), raw=True,
                callback_group=never,
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
            self.readers.append((sub, self._callback(topic)))
        self.heartbeat = self.get_parameter("heartbeat_file").value
        if self.heartbeat:
            Path(self.heartbeat).touch()
        self.create_timer(flush_period, self._on_timer)
        # Opened last: once it exists, serve holds the node and its teardown finishes the
        # file; a stop or a bad parameter before this leaves no file behind.
        output.parent.mkdir(parents=True, exist_ok=True)
        self.writer = RunRecorder(output, compression=self.get_parameter("compression").value,
                                  metadata={RUN_METADATA: self.file_metadata}
                                  if self.file_metadata is not None else {})
        self.get_logger().info(f"recording {len(self.topics)} topics to {output}")

    def _channel(self, topic: Topic, foreign: bool = False) -> int:
        """Created at the first message, when the publishers' offered QoS can be asked."""
        name = foreign_topic(topic.name) if foreign else topic.name
        if name not in self.channels:
            infos = self.get_publishers_info_by_topic(topic.name)
            qos_yaml = (qos_profiles_yaml([offered_profile(i.qos_profile) for i in infos])
                        if infos else qos_profiles_yaml([topic.qos]))
            type_hash = str(infos[0].topic_type_hash) if infos else None
            self.channels[name] = self.writer.add_channel(
                name, topic.type_name, qos_yaml, type_hash=type_hash)
            self.written_as[name] = topic.name
        return self.channels[name]

    def _callback(self, topic: Topic):
        signed = SIGNED.get(topic.type_name)
        cls = message_class(topic.type_name)

        def on_message(data: bytes, info: dict) -> None:
            self.gaps.count(topic.name)
            if topic.type_name == RUN_INFO_TYPE:
                own = self._on_run_info(topic, deserialize_message(data, cls))
            else:
                own = self._judge(topic, data, cls, signed)
            # Everything that arrived is written, foreign messages too: the record is
            # evidence; the report says which were the run's. A learner output that is not
            # the run's goes to its hidden foreign topic, where no reader takes it.
            apart = topic.type_name in KEPT_APART
            self.writer.write(self._channel(topic, foreign=apart and not own), data,
                              int(info["received_timestamp"]), int(info["source_timestamp"]))
            if own and topic.type_name == POLICY_CHECKPOINT_TYPE:
                self.writer.flush_and_fsync()  # a checkpoint: make everything so far durable
        return on_message

    def _judge(self, topic: Topic, data: bytes, cls, signed: tuple[str, ...] | None) -> bool:
        """Whether a message is the run's own, counted as such (its step in the sequence) or
        as foreign: another session than the run info's, or a missing or wrong MAC."""
        if topic.type_name == ENV_SPEC_TYPE:  # sent before any session: only the key tells
            if self.signer.enabled and not self.signer.verify(
                    ENV_SPEC_TYPE, deserialize_message(data, cls), SPEC_SIGNED):
                self.gaps.reject(topic.name)
                return False
            return True
        if topic.type_name == POLICY_CHECKPOINT_TYPE:  # rare and numbered by no sequence
            msg = deserialize_message(data, cls)
            session, seq = msg.session_id, None
        else:
            msg, (session, seq) = None, sequence_key(topic.type_name, data)
        # The MAC is checked (a deserialisation and an HMAC, ~0.1-0.2 ms) only where it
        # decides something: another session's message is foreign anyway.
        if (signed is not None and self.signer.enabled
                and self.run_session in (None, session)
                and not self.signer.verify(topic.type_name,
                                           msg or deserialize_message(data, cls), signed)):
            self.gaps.reject(topic.name)  # not the run's: no step of its sequence
            return False
        if seq is not None:
            self.gaps.sequence(topic.name, seq, session if signed else None)
        if signed is None or self.run_session in (None, session):
            return True
        if seq is None:  # a sequence's foreign sessions are counted in the report
            self.gaps.reject(topic.name)
        return False

    def _on_run_info(self, topic: Topic, msg) -> bool:
        """The run's session and metadata: the first run info accepted (signed with the run
        key when key_file is set) names the run; any later one of another session is
        foreign (a second learner, a rogue)."""
        if not self.signer.verify(RUN_INFO_TYPE, msg, RUN_INFO_SIGNED) or (
                self.run_session is not None and msg.session_id != self.run_session):
            self.gaps.reject(topic.name)
            return False
        try:
            meta = metadata_of_run_info(msg.metadata_json, msg.session_id, msg.learner_id,
                                        base=self.file_metadata)
        except ValueError as err:
            self.get_logger().warn(f"ignoring run info of {msg.learner_id}: {err}")
            self.gaps.reject(topic.name)
            return False
        if self.run_session is None:
            self.get_logger().info(f"run session {msg.session_id:016x} of {msg.learner_id}")
        self.run_session = msg.session_id
        if msg.authenticated and not self.signer.enabled and not self.warned_unsigned:
            self.warned_unsigned = True
            self.get_logger().warn(
                "the run signs its messages but this recorder has no key_file: a forged "
                "message with the run's session id would be counted as the run's")
        self.writer.add_metadata(RUN_METADATA, meta)  # now: a crash keeps it too
        return True

    def _take_all(self) -> None:
        """Everything that has arrived, written in order of arrival."""
        batch = []
        for sub, on_message in self.readers:
            with sub.handle:
                while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                    batch.append((taken[1]["received_timestamp"], on_message, taken))
        batch.sort(key=lambda item: item[0])  # stable: one topic keeps its order
        for _, on_message, (data, info) in batch:
            on_message(data, info)

    def _on_timer(self) -> None:
        self._take_all()  # the flushed chunk holds all that arrived until now
        self.writer.flush()
        if self.heartbeat:
            os.utime(self.heartbeat)  # after the flush: a write that hangs stops the beat

    def finish(self) -> dict[str, str]:
        """The loss report, written into the file with its summary and footer."""
        if not self.writer.finished:
            self._take_all()  # what arrived since the last take: the learner's last messages
        # A foreign topic's messages arrived on the run's topic: counted there, as written.
        written: dict[str, int] = {}
        for name, count in self.writer.message_counts.items():
            arrived_on = self.written_as.get(name, name)
            written[arrived_on] = written.get(arrived_on, 0) + count
        report = self.gaps.report(written, self.run_session)
        if not self.writer.finished:
            self.writer.add_metadata(RECORDING_REPORT, report)
            finish_record(self.writer)  # and metadata.yaml when output is a bag's file
        return report


def extra_topics(entries: list[str]) -> list[Topic]:
    """NAME=pkg/msg/Type entries as topics; BEST_AVAILABLE matches reliable and sensor-data
    (best-effort) publishers alike."""
    topics = []
    for entry in entries:
        name, _, type_name = entry.partition("=")
        try:
            if not name.startswith("/") or type_name.count("/") != 2:
                raise ValueError
            message_class(type_name)  # an unknown type fails now, not at the first message
        except (ValueError, ImportError, AttributeError):
            raise ValueError(f"parameter extra_topics entry {entry!r} is invalid; expected "
                             "/NAME=pkg/msg/Type of an installed type, e.g. "
                             "/action=std_msgs/msg/Float64MultiArray") from None
        topics.append(Topic(name, type_name, QosProfile(reliability="reliable",
                                                         depth=RECORDER_HISTORY)))
    return topics


BATCH_PERIOD = 0.02
"""At most 50 wake-ups a second however fast the run goes; the reader history
(RECORDER_HISTORY messages per topic) holds hundreds of batch periods."""
SERVICE_PERIOD = 0.25
"""Seconds between runs of the node's timers (flush, heartbeat) and services."""


def _not_called(_data: bytes) -> None:
    raise AssertionError("taken by RecorderNode._take_all, never by an executor")


SIGNED = {COMMAND_BATCH_TYPE: COMMAND_SIGNED, STEP_BATCH_TYPE: STEP_SIGNED,
          UPDATE_STATS_TYPE: STATS_SIGNED, POLICY_CHECKPOINT_TYPE: POLICY_SIGNED}
"""The session-scoped types and their signed fields (what a MAC check deserialises)."""
KEPT_APART = frozenset({UPDATE_STATS_TYPE, POLICY_CHECKPOINT_TYPE, RUN_INFO_TYPE,
                        ENV_SPEC_TYPE})
"""What readers of a record trust (espo eval, espo report, policy_node: the learner's outputs
and the sims' EnvSpecs): a foreign one is written on its foreign topic
(:func:`espo_ros.contract.foreign_topic`)."""


class Recording:
    """The recorder's serve and teardown: the file is finished on every path, a write
    failure (disk full, ENOSPC; file size limit, EFBIG; an I/O error) reported as such."""

    def __init__(self) -> None:
        self.failure: OSError | None = None

    def serve(self, run: NodeRun) -> None:
        # SIGINT and SIGTERM both shut the context down, so spin returns and the file
        # finishes.
        try:
            node = run.node = RecorderNode()
            run.executor = BatchExecutor([sub for sub, _ in node.readers], node._take_all,
                                         node.batch_period, SERVICE_PERIOD,
                                         context=node.context)
            rclpy.spin(node, executor=run.executor)
        except OSError as err:
            self.failure = err

    def tear_down(self, run: NodeRun, code: int) -> int:
        join_signal_handling()  # and a second Ctrl-C, or launch's SIGTERM, is ignored
        if run.executor is not None:
            run.executor.shutdown(timeout_sec=0)
        if run.node is not None:
            code = finish_file(run.node, self.failure) or code
            run.node.destroy_node()
        elif self.failure is not None:
            print(f"recorder_node: error: cannot record: {self.failure}", file=sys.stderr,
                  flush=True)
            code = EXIT_RECORD_FAILED
        rclpy.try_shutdown()
        return code


def main(args: list[str] | None = None) -> int:
    recording = Recording()
    return node_main(NodeEntry("recorder_node", __doc__, [
        "output", "sim_namespaces", "metadata_file", "flush_period", "batch_period",
        "compression", "heartbeat_file", "key_file", "extra_topics"],
        tear_down=recording.tear_down), recording.serve, args)


def finish_file(node: RecorderNode, failure: OSError | None) -> int:
    """Finishes the file as far as the disk allows; prints the report or what went wrong."""
    output = node.writer.path
    try:
        report = node.finish()
    except OSError as err:
        failure = failure or err
        report = {}
    if failure is None:
        for topic, line in report.items():
            print(f"recorder: {topic}: {line}", flush=True)
        return EXIT_OK
    done = "but its summary was written" if report else "and it has no summary/footer"
    print(f"recorder_node: error: writing {output} failed ({failure.strerror or failure}) "
          f"after {sum(node.writer.message_counts.values())} messages, {done}; repair a "
          f"copy with `espo recover {output} -o FIXED.mcap`", file=sys.stderr, flush=True)
    return EXIT_RECORD_FAILED


if __name__ == "__main__":
    sys.exit(main())
