"""Experiment files: the records a validated YAML file becomes, loading and validation, expression
parsing, and overrides.

* :mod:`.specs`: :class:`ExperimentConfig` and its parts (agents, design, topology, simulation,
  runtime, impairments) and :data:`DEFAULTS`, the one place defaults live.
* :mod:`.loader`: :func:`load_experiment` / :func:`parse_experiment` (every check that needs no
  symbolic design; errors name file, key and agent).
* :mod:`.adjacency`: :func:`validate_adjacency`, the one check of an adjacency matrix (the loader,
  the graph functions and the wire's decoder call it).
* :mod:`.expressions`: safe parsing of f, g, h strings into sympy.
* :mod:`.overrides`: :func:`merge_overrides` (nested mappings) and ``--set key=value`` dotted
  overrides (:func:`apply_overrides`).
* :mod:`.scaled`: :func:`scaled_config`, N agents from a base experiment's agent types (raw mapping).
"""

from .loader import is_absolute_namespace, load_experiment, parse_experiment
from .overrides import apply_overrides, format_overrides, merge_overrides, parse_override
from .specs import (
    DEFAULTS,
    GAIN_KINDS,
    RUNTIME_MODES,
    AgentSpec,
    DesignSpec,
    ExperimentConfig,
    GraphSpec,
    ImpairmentSpec,
    LinkImpairment,
    RuntimeSpec,
    SimulationSpec,
    TopologySpec,
)

__all__ = [
    "DEFAULTS", "GAIN_KINDS", "RUNTIME_MODES", "AgentSpec", "DesignSpec", "ExperimentConfig", "GraphSpec",
    "ImpairmentSpec", "LinkImpairment", "RuntimeSpec", "SimulationSpec", "TopologySpec", "apply_overrides", "format_overrides", "is_absolute_namespace", "load_experiment", "merge_overrides",
    "parse_experiment", "parse_override",
]
