"""The learner's side of a sim's lease: the signed reset that opens a session with a sim,
and the release that ends one (docs/ros.md, "The run session protocol").

Split from remote_env.py, which steps the sims of a session.
"""

from __future__ import annotations

import array
import time

from espo_msgs.srv import Reset

from espo_ros.contract import RESET_TYPE
from espo_ros.protocol import RESET_REQUEST_SIGNED, RESET_RESPONSE_SIGNED, Signer
from espo_ros.ros.sim_link import SimLink


def reset_request(signer: Signer, learner_id: str, session: int, seed: int,
                  link: SimLink | None = None) -> Reset.Request:
    """A reset opening ``session`` with ``link``'s groups; without a link, a release of
    ``session``; signed with ``signer``'s run key."""
    sizes = array.array("I", [part.count for part in link.groups] if link else [])
    request = Reset.Request(seed=int(seed), session_id=session,
                            learner_id=learner_id, group_sizes=sizes,
                            release=link is None)
    request.mac = signer.sign(RESET_TYPE + "_Request", {
        "session_id": session, "learner_id": learner_id,
        "seed": int(seed), "group_sizes": sizes, "release": link is None},
        RESET_REQUEST_SIGNED)["mac"]
    return request


def release(signer: Signer, learner_id: str, links: list[SimLink], session: int,
            timeout: float) -> dict[str, tuple[Reset.Response | None, bool]]:
    """Sends a signed release of ``session`` to each of ``links`` whose reset service is
    there; waits at most ``timeout`` in all. Per namespace: the answer (None: none in time)
    and whether it is signed with the run key."""
    calls = {link.namespace: (link, link.reset_client.call_async(
                 reset_request(signer, learner_id, session, 0)))
             for link in links if link.reset_client.service_is_ready()}
    deadline = time.monotonic() + timeout
    while (not all(f.done() for _, f in calls.values())
           and time.monotonic() < deadline):
        time.sleep(0.005)
    answers: dict[str, tuple[Reset.Response | None, bool]] = {}
    for ns, (link, future) in calls.items():
        if not future.done():
            link.reset_client.remove_pending_request(future)
            answers[ns] = (None, False)
            continue
        result = future.result()
        answers[ns] = (result, signer.verify(RESET_TYPE + "_Response", result,
                                                 RESET_RESPONSE_SIGNED))
    return answers
