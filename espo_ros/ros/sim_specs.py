"""The checks that the sim nodes of one run fit together: one sim per namespace, one task.

RemoteVectorEnv runs them once every sim's EnvSpec is in (and ``check_alone`` again while a
reset is refused as leased); each failure is a SimMismatchError naming the sims and what
differs.
"""

from __future__ import annotations

from rclpy.node import Node

from espo_ros.envs.multi_objective import objective_names
from espo_ros.ros.sim_link import SimLink, SimMismatchError

# rmw_dds_common's name for the node of an endpoint whose participant's node list is unknown.
UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"


def spec_publishers(node: Node, link: SimLink) -> list:
    return node.get_publishers_info_by_topic(link.spec_topic)


def strangers_told_apart(node: Node, link: SimLink) -> bool:
    """Whether every other sim publishing ``link``'s sim/spec is known to be another run's:
    with a run key, each has sent an EnvSpec without this key's MAC. Without a key no sim
    can be told from another."""
    extra = len(spec_publishers(node, link)) - 1
    return extra <= 0 or (link.signer.enabled and link.foreign_specs >= extra)


def check_alone(node: Node, link: SimLink) -> None:
    """One namespace, one sim of this run: a second publisher of sim/spec that is not told
    apart as another run's (:func:`strangers_told_apart`) shares the command topic and
    reset service, so which sim a reset leases is a race; refuse it, naming them."""
    if strangers_told_apart(node, link):
        return
    pubs = spec_publishers(node, link)
    names = ", ".join(sorted(
        f"{p.node_namespace.rstrip('/')}/{p.node_name}"
        if p.node_name != UNKNOWN_NODE_NAME else "a node not yet named"
        for p in pubs))
    how = ("the run key tells another run's sim by an EnvSpec without its MAC, and not "
           "every other one sent such" if link.signer.enabled else
           "without a run key (key_file) no sim can be told from another")
    raise SimMismatchError(
        f"{len(pubs)} sim nodes in {link.namespace} ({names} publish "
        f"{link.spec_topic}; {how}): another run shares this ROS domain and namespace; "
        "give each run its own namespace or ROS domain (espo train picks a free domain "
        "unless ROS_DOMAIN_ID is set)")


def check_fit(links: list[SimLink]) -> int:
    """Checks that the sims' EnvSpecs (``links`` in env offset order) make one vector env:
    the same task, sizes and reward names (this learner's too), env offsets that tile
    0..num_envs-1 without gaps; returns num_envs."""
    first = links[0].spec
    offset = 0
    for link in links:
        spec = link.spec
        for key in ("task", "obs_dim", "act_dim", "objectives"):
            if spec[key] != first[key]:
                raise SimMismatchError(
                    f"sim {link.namespace} has {key}={spec[key]!r} but "
                    f"{links[0].namespace} has {first[key]!r}: all sims of one run "
                    "must run the same task")
        if spec["env_index_offset"] != offset:
            raise SimMismatchError(
                f"sim {link.namespace} has env_index_offset={spec['env_index_offset']}, "
                f"expected {offset} (offsets must tile 0..num_envs-1 without gaps)")
        offset += spec["num_envs"]
    task = first["task"]
    if first["objectives"] != objective_names(task):
        raise SimMismatchError(
            f"sim {links[0].namespace} names the rewards of {task} "
            f"{list(first['objectives'])} but this learner's {task} has "
            f"{list(objective_names(task))}: expected sims and learner of one "
            "espo_ros version")
    return offset
