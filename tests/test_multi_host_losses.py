"""A sim host cut off from the learner's host, and back: the run survives it.

The two network namespaces and veth pair of test_multi_host.py, the sims on one side and
`espo train --remote-sims --restarts 1` on the other. The learner's end of the veth goes
down for longer than the step timeout: the learner ends with status 3, the launcher starts
it again from its checkpoint, and once the link is up the new learner finds the sims,
releases the old session's lease and trains to the end.
"""

from __future__ import annotations

import pytest
from test_multi_host import SETTINGS, hosts, ip, node_commands, read_progress  # noqa: F401

pytestmark = [pytest.mark.ros, pytest.mark.slow]

EPOCHS = 6


def test_a_sim_host_cut_off_past_the_step_timeout_rejoins_the_run(hosts, procs,  # noqa: F811
                                                                  tmp_path) -> None:
    sim_cmds, learner_cmd = node_commands(tmp_path, {**SETTINGS, "epochs": EPOCHS})
    for cmd in sim_cmds:
        procs(hosts.exec(hosts.sim_ns, hosts.learner_addr, cmd))
    learner = procs(hosts.exec(hosts.learner_ns, hosts.sim_addr, [
        *learner_cmd, "--connect-timeout", "90", "--step-timeout", "3", "--restarts", "1"]))
    learner.wait_for(f"epoch    2/{EPOCHS}", timeout=180)
    ip("-n", hosts.learner_ns, "link", "set", hosts.learner_dev, "down")
    try:
        learner.wait_for("espo: learner_node lost its sims: sim node(s) stopped answering",
                         timeout=60)
    finally:
        # Up before the new learner's DDS participant exists (its imports take seconds): one
        # made while the link was down never found the sims here in 90 s (Fast DDS takes a
        # participant's interfaces when it is made).
        ip("-n", hosts.learner_ns, "link", "set", hosts.learner_dev, "up")
    assert learner.wait(timeout=240) == 0, learner.output
    assert "espo: restarts: 1 of 1: 0 sims lost, 0 rejoined; 1 learner lost" in learner.output
    assert len(read_progress(tmp_path / "ros" / "progress.csv")) == EPOCHS
    assert "Traceback" not in learner.output
