"""Shared fixtures: every test session gets its own ROS domain with localhost discovery."""

from __future__ import annotations

import contextlib
import os
import random
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from espo_ros.float_kernels import pin_float_kernels
from espo_ros.run import domain as dom

REPO = Path(__file__).resolve().parent.parent


def _worker() -> tuple[int, int]:
    """(index, count) of this pytest-xdist worker; (0, 1) without xdist."""
    worker = os.environ.get("PYTEST_XDIST_WORKER")  # "gw0", "gw1", ... only in a worker
    if not worker:
        return 0, 1
    return int(worker[2:]), int(os.environ["PYTEST_XDIST_WORKER_COUNT"])


def _user_domain() -> str | None:
    """The ROS_DOMAIN_ID the user set (not the controller's pick passed on to workers)."""
    given = os.environ.get("ROS_DOMAIN_ID")
    return given if given and given != os.environ.get(PICKED) else None


def _session_domain() -> str:
    """This test process's ROS domain: ROS_DOMAIN_ID if the user set it, else a free one.

    Under pytest-xdist (``-n N``) every worker needs a domain of its own, or its nodes would
    answer the other worker's tests: worker i picks among the domains d with d % N == i (a
    ROS_DOMAIN_ID=D the user set gives D + i). The controller's own pick reaches the workers
    through the environment, so PICKED marks it to tell it apart from the user's.
    """
    index, count = _worker()
    given = _user_domain()
    if given:
        return str(int(given) + index)
    candidates = [d for d in dom.AUTO_DOMAINS if d % count == index]
    random.SystemRandom().shuffle(candidates)
    ports = dom.bound_udp_ports() or set()  # unreadable: the first at random, unchecked
    free = [d for d in candidates if not dom.busy_ports(d, ports)]
    os.environ[PICKED] = str((free or candidates)[0])
    return os.environ[PICKED]


# Before anything imports rclpy: a domain of this run's own, nothing leaves the machine.
PICKED = "ESPO_TEST_PICKED_DOMAIN"
_USER_DOMAIN = _user_domain()
SESSION_DOMAIN = os.environ["ROS_DOMAIN_ID"] = _session_domain()
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ["PYTHONUNBUFFERED"] = "1"
# In-process runs of the tests use the kernels the entry points ask for, so that they equal
# the runs of `espo` and the nodes that the tests start.
pin_float_kernels()
if os.environ.get("PYTEST_XDIST_WORKER"):
    # Workers share the cores: one torch intra-op thread each (as every run sets it,
    # torch_threads), not one per core in each, which spin-waits on a busy machine.
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _domains_dir() -> Path:
    """Where this test run's workers write their session domains (one file each)."""
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID", f"serial-{os.getpid()}")
    return Path(tempfile.gettempdir()) / f"espo-test-domains-{run}"


def _publish_session_domain() -> None:
    if os.environ.get("PYTEST_XDIST_WORKER"):
        _domains_dir().mkdir(exist_ok=True)
        (_domains_dir() / os.environ["PYTEST_XDIST_WORKER"]).write_text(SESSION_DOMAIN)


_publish_session_domain()


def pytest_unconfigure(config) -> None:  # noqa: ARG001 - pytest's hook signature
    if os.environ.get("PYTEST_XDIST_WORKER"):
        (_domains_dir() / os.environ["PYTEST_XDIST_WORKER"]).unlink(missing_ok=True)
        with contextlib.suppress(OSError):  # the last worker to finish removes the folder
            _domains_dir().rmdir()


def other_workers_domains() -> list[int]:
    """The session domains of the other xdist workers of this run (none without xdist)."""
    index, count = _worker()
    if count == 1:
        return []
    if _USER_DOMAIN:
        return [int(_USER_DOMAIN) + i for i in range(count) if i != index]
    mine = os.environ.get("PYTEST_XDIST_WORKER")
    return sorted({int(f.read_text()) for f in _domains_dir().glob("gw*")
                   if f.name != mine and f.read_text().isdigit()})


@contextlib.contextmanager
def other_workers_domains_leased():
    """While inside: the other workers' session domains are leased here, as a launcher leases
    its pick, so that a launcher picking its own domain (ROS_DOMAIN_ID unset) skips them.

    Its pick sees a domain as taken only while a participant or a lease is in it, and another
    worker's session domain is empty between that worker's runs: a pick made then would
    collide with the worker's next run. Only those domains are leased,
    never a whole share of them: two workers inside at once would leave no free domain. A
    lease the worker's own run holds right now is taken as soon as that run lets it go.
    """
    wanted, held = set(other_workers_domains()), {}
    done = threading.Event()

    def take_free() -> None:
        for d in wanted - held.keys():
            if (lease := dom.bind_lease(d)) is not None:
                held[d] = lease

    def take() -> None:
        while held.keys() != wanted and not done.wait(0.05):
            take_free()

    take_free()  # before the test starts anything
    take_thread = threading.Thread(target=take, daemon=True)
    take_thread.start()
    try:
        yield
    finally:
        done.set()
        take_thread.join(timeout=5)
        for lease in held.values():
            lease.close()


@pytest.fixture
def launcher_picks_the_domain(monkeypatch):
    """`espo train` in a domain the launcher picks itself (ROS_DOMAIN_ID unset), never in
    another worker's session domain (other_workers_domains_leased)."""
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    with other_workers_domains_leased():
        yield


def node_executable(name: str) -> str:
    """The installed executable (what `ros2 run espo_ros <name>` runs)."""
    path = Path(sys.prefix) / "lib" / "espo_ros" / name
    assert path.exists(), f"{path} missing: run `make setup`"
    return str(path)


# A sim's exit report (sim_node.destroy_node): the repeated commands it answered from its cache.
ANSWERED_AGAIN = re.compile(r"commands answered again: (\d+)")


def first_of_each_step(messages: list) -> list:
    """The first recorded message of each step index, in record order (decoded records).

    Over ROS a step not answered within resend_after (a loaded machine) is sent again and
    answered again from the sim's cache: the recorder writes both copies, which must be
    the same message (checked here); lockstep holds one distinct message per step. How
    many copies there may be is the caller's to check (the sim's "answered again").
    """
    first: dict[int, object] = {}
    for msg in messages:
        seen = first.setdefault(msg.step_index, msg)
        assert repr(seen) == repr(msg), f"step {msg.step_index} recorded twice, differently"
    return list(first.values())


class Proc:
    """A child process whose output is collected on a thread (never blocks the test)."""

    def __init__(self, cmd: list[str], cwd: Path | None = None, preexec_fn=None):
        self.cmd = cmd
        self.popen = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True, cwd=cwd, env=dict(os.environ),
                                      preexec_fn=preexec_fn)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in line for line in self.lines):
                return
            if self.popen.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"{text!r} not seen within {timeout} s from {self.cmd[0]}:\n"
                             f"{self.output[-3000:]}")

    def wait(self, timeout: float) -> int:
        code = self.popen.wait(timeout=timeout)
        self._reader.join(timeout=5)
        return code

    def stop(self, timeout: float = 30.0) -> None:
        """SIGINT, then SIGKILL after ``timeout`` s: a clean stop of a node took 14 s once
        on a loaded machine, and one draining a flood's backlog more."""
        if self.popen.poll() is None:
            self.popen.send_signal(2)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=5)
        self._reader.join(timeout=5)  # its last lines (a node's exit report) read too


def call_service(client, request, timeout: float = 30.0, what: str | None = None,
                 resend_after: float | None = None):
    """One call of an rclpy client spun elsewhere (the ros_node fixture): the service must
    appear and answer within ``timeout``, else the test fails naming it. With
    ``resend_after`` (only for a request that is safe to repeat, as a reset is), an answer
    not back by then is asked for again, as the learner does: a service answer sent before
    the server matched this client's reply reader is lost on a loaded machine."""
    what = what or client.srv_name
    assert client.wait_for_service(timeout_sec=timeout), f"{what}: no service in {timeout} s"
    future, sent = client.call_async(request), time.monotonic()
    deadline = time.monotonic() + timeout
    while not future.done():
        assert time.monotonic() < deadline, f"{what} did not answer"
        if resend_after is not None and time.monotonic() - sent > resend_after:
            client.remove_pending_request(future)
            future, sent = client.call_async(request), time.monotonic()
        time.sleep(0.005)
    return future.result()


@pytest.fixture
def procs():
    """Start processes with procs(cmd); all are stopped at the end of the test."""
    started: list[Proc] = []

    def start(cmd: list[str], cwd: Path | None = None, preexec_fn=None) -> Proc:
        proc = Proc(cmd, cwd, preexec_fn)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.stop()


@pytest.fixture
def ros_node():
    """An rclpy node in this test process, spun on a background executor."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from espo_ros.ros.spinning import BackgroundSpinner, tear_down

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f"test_probe_{os.getpid()}", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = BackgroundSpinner(executor).start()
    yield node
    # The spin thread leaves the executor before anything is destroyed: destroying under a
    # running wait can hang in C++, out of pytest-timeout's reach (ros2/rclpy#260).
    assert spinner.stop(timeout=10), "the probe's executor thread did not stop in 10 s"
    # And on a thread of its own: should rclpy's C++ still block, this test is the only loss.
    closing = threading.Thread(target=tear_down, args=(executor, spinner, node, context),
                               daemon=True)
    closing.start()
    closing.join(timeout=30)
    assert not closing.is_alive(), "rclpy teardown of the probe node blocked for 30 s"


@pytest.fixture
def one_torch_thread():
    """One intra-op thread, as the run layer sets it (torch_threads): fast on a busy box."""
    import torch  # here: most tests of the suite never need torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def offered_qos(history="keep_last", depth=10, reliability="reliable", durability="volatile",
         deadline=(0, 0), lifespan=(0, 0), liveliness="system_default", lease=(0, 0),
         avoid=False) -> dict:
    """One profile of rosbag2's offered_qos_profiles, as a dict (defaults: reliable, volatile,
    keep_last 10)."""
    return {
        "history": history, "depth": depth, "reliability": reliability,
        "durability": durability,
        "deadline": {"sec": deadline[0], "nsec": deadline[1]},
        "lifespan": {"sec": lifespan[0], "nsec": lifespan[1]},
        "liveliness": liveliness,
        "liveliness_lease_duration": {"sec": lease[0], "nsec": lease[1]},
        "avoid_ros_namespace_conventions": avoid,
    }


@pytest.fixture(scope="module")
def record(tmp_path_factory) -> Path:
    """A record of a 2-update in-process Hopper run (its last PolicyCheckpoint is the
    policy): the policy that the policy_node tests deploy."""
    from espo_ros.cli import main as espo  # `espo train --inprocess`, minus a process start

    out = tmp_path_factory.mktemp("policy") / "run"
    assert espo(["train", "--inprocess", "--task", "SafetyHopperVelocity-v1", "--epochs", "2",
                 "--steps-per-epoch", "800", "--num-envs", "4", "--out", str(out)]) == 0
    found = sorted(out.glob("*.mcap"))  # inside the run folder (a rosbag2 bag)
    assert found, list(out.iterdir())
    return found[0]


def decoded(path: Path) -> dict[str, list]:
    """A record's messages per topic, decoded by mcap_ros2 (an implementation independent
    of rclpy)."""
    per_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=True):
            per_topic.setdefault(channel.topic, []).append(msg)
    return per_topic


class Stranger:
    """A peer of no run on the domain, as a hostile one would be: it learns the session of
    the run in ``ns`` from the learner's signed commands (``on_command``), and ``flood``s on
    a thread of its own from the start of a ``with`` block to its end."""

    def __init__(self, node, ns: str):
        from espo_msgs.msg import CommandBatch

        from espo_ros.ros.qos import STEP_QOS

        self.session = 0
        self.sent = 0
        self.stop = threading.Event()
        node.create_subscription(CommandBatch, f"{ns}/learner/command", self.on_command,
                                 STEP_QOS)
        self.thread = threading.Thread(target=self.flood, daemon=True)

    def on_command(self, msg) -> None:
        if msg.mac and not self.session:
            self.session = msg.session_id

    def flood(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
