"""consensus_agent.registry: node classes by kind from the entry-point group consensus_agent.nodes.

* every kind of the project resolves to its class, as registered by the installed packages'
  setup.py (consensus_agent: agent, recorder; topology_manager: topology_manager);
* an unknown kind, a kind whose package is not installed, an entry point that does not import and
  one that is not a class are one-line NodeKindErrors naming the group (and the package to install).
"""

from __future__ import annotations

from importlib.metadata import EntryPoint

import pytest

from consensus_agent import registry
from consensus_agent.agent_node import AgentNode
from consensus_agent.recorder_node import RecorderNode
from consensus_agent.registry import GROUP, PROVIDERS, NodeKindError, installed_kinds, node_class
from consensus_core.errors import ConsensusError
from topology_manager.topology_node import TopologyManagerNode


@pytest.mark.parametrize("kind, cls", [("agent", AgentNode), ("recorder", RecorderNode),
                                       ("topology_manager", TopologyManagerNode)])
def test_every_kind_resolves_to_its_class(kind, cls):
    assert node_class(kind) is cls


def test_installed_kinds_are_the_projects():
    # the three kinds are registered by the two setup.py files (scripts/setup.sh installs both)
    assert set(installed_kinds()) >= set(PROVIDERS) == {"agent", "recorder", "topology_manager"}


def test_unknown_kind_names_the_group():
    with pytest.raises(NodeKindError) as info:
        node_class("teleporter")
    text = str(info.value)
    assert f"no node kind 'teleporter' in entry-point group '{GROUP}'" in text
    assert "known kinds: ['agent', 'recorder', 'topology_manager']" in text
    assert "\n" not in text
    assert isinstance(info.value, ConsensusError) and isinstance(info.value, LookupError)


def _only(monkeypatch, *eps: EntryPoint) -> None:
    """Pretend the installed distributions register exactly ``eps`` in the group."""
    monkeypatch.setattr(registry, "entry_points", lambda group: [ep for ep in eps if ep.group == group])


def test_kind_of_a_package_not_installed_names_the_package(monkeypatch):
    _only(monkeypatch, EntryPoint("agent", "consensus_agent.agent_node:AgentNode", GROUP))
    with pytest.raises(NodeKindError) as info:
        node_class("topology_manager")
    text = str(info.value)
    assert "(installed: ['agent'])" in text
    assert "install the ROS package 'topology_manager'" in text


def test_entry_point_that_does_not_import_is_named(monkeypatch):
    _only(monkeypatch, EntryPoint("agent", "no_such_module_here.sub:Node", GROUP))
    with pytest.raises(NodeKindError, match=r"node kind 'agent' .*cannot load 'no_such_module_here.sub:Node': "
                                            r"ModuleNotFoundError"):
        node_class("agent")


def test_entry_point_that_is_not_a_class_is_named(monkeypatch):
    _only(monkeypatch, EntryPoint("agent", "os:sep", GROUP))
    with pytest.raises(NodeKindError, match=r"'os:sep' is a str, expected a node class"):
        node_class("agent")
