"""Node classes by kind, from the setuptools entry-point group ``consensus_agent.nodes``.

Like rclcpp_components, the container does not depend on its components: the in-process runner
(:mod:`consensus_agent.inprocess`) builds every node of an experiment, but ``consensus_agent`` never
imports ``topology_manager``, which depends on ``consensus_agent`` (the node kit lives here). Each ROS
package registers its node classes in its ``setup.py``::

    entry_points={'consensus_agent.nodes': [
        'topology_manager = topology_manager.topology_node:TopologyManagerNode']}

and :func:`node_class` finds them in the installed distributions' metadata
(:func:`importlib.metadata.entry_points`). The kinds of this project and the packages that provide
them are :data:`PROVIDERS`; a kind that is not installed is a :class:`NodeKindError` naming the
package to install.
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

from consensus_core.errors import ConsensusError

__all__ = ["GROUP", "PROVIDERS", "NodeKindError", "node_class", "installed_kinds"]

#: the entry-point group every ROS package of this project registers its node classes in
GROUP = "consensus_agent.nodes"
#: kind -> the ROS package that provides it (for the "install it" hint)
PROVIDERS = {
    "agent": "consensus_agent",
    "recorder": "consensus_agent",
    "topology_manager": "topology_manager",
}


class NodeKindError(ConsensusError, LookupError):
    """A node kind is not registered in :data:`GROUP`, or its entry point does not load a class."""


def _entry_points() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def installed_kinds() -> list[str]:
    """The node kinds registered by the installed packages, sorted."""
    return sorted(_entry_points())


def node_class(kind: str) -> type:
    """The node class registered as ``kind`` in :data:`GROUP` (imported on first use).

    Raises
    ------
    NodeKindError
        ``kind`` is not registered (the message names the package that provides it, or the kinds
        known here), or its entry point fails to import or is not a class.
    """
    eps = _entry_points()
    ep = eps.get(kind)
    if ep is None:
        provider = PROVIDERS.get(kind)
        hint = (f"install the ROS package {provider!r} (colcon build --packages-select {provider}, or "
                f"bash scripts/setup.sh here), whose setup.py registers it" if provider is not None
                else f"known kinds: {sorted(PROVIDERS)}")
        raise NodeKindError(f"no node kind {kind!r} in entry-point group {GROUP!r} (installed: "
                            f"{sorted(eps) or 'none'}); {hint}")
    try:
        cls = ep.load()
    except Exception as exc:  # noqa: BLE001 - any import failure of a plug-in is reported as one line
        raise NodeKindError(f"node kind {kind!r} of entry-point group {GROUP!r}: cannot load {ep.value!r}: "
                            f"{type(exc).__name__}: {exc}") from None
    if not isinstance(cls, type):
        raise NodeKindError(f"node kind {kind!r} of entry-point group {GROUP!r}: {ep.value!r} is a "
                            f"{type(cls).__name__}, expected a node class")
    return cls
