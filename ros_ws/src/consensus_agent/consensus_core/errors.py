"""Named errors of the consensus design library.

Every error this library raises on purpose is a :class:`ConsensusError`. Each also subclasses the
builtin that fits (``ValueError`` for bad input, ``RuntimeError`` for a computation that failed), so
callers that do not know this module still catch them sensibly. Messages say what was expected, what
was found, and where (file, key, agent).
"""

from __future__ import annotations

__all__ = [
    "ConsensusError",
    "ConfigError",
    "ExpressionError",
    "OverrideError",
    "DesignFileError",
    "LinearizationError",
    "AssumptionError",
    "GraphError",
    "MarkovError",
    "RiccatiError",
    "SimulationError",
    "StallError",
    "BagError",
    "MessageError",
    "MetricError",
    "CompilationError",
    "WriteError",
]


class ConsensusError(Exception):
    """Base class of every error this library raises on purpose."""


def _where(source: str | None, key: str | None, agent: str | None) -> str:
    parts = []
    if source:
        parts.append(str(source))
    if agent:
        parts.append(f"agent {agent!r}")
    if key:
        parts.append(f"key {key!r}")
    return ": ".join(parts)


class ConfigError(ConsensusError, ValueError):
    """An experiment configuration is malformed.

    Parameters
    ----------
    message
        What was expected and what was found.
    source
        The file (or other origin, e.g. ``"<dict>"`` or ``"ROS parameter"``) the value came from.
    key
        Dotted key path inside the configuration, e.g. ``"agents[2].f[1]"``.
    agent
        Name of the agent the value belongs to, when there is one.
    """

    def __init__(
        self,
        message: str,
        *,
        source: str | None = None,
        key: str | None = None,
        agent: str | None = None,
    ) -> None:
        self.source = source
        self.key = key
        self.agent = agent
        self.detail = message
        where = _where(source, key, agent)
        super().__init__(f"{where}: {message}" if where else message)


class ExpressionError(ConfigError):
    """A symbolic expression in the configuration cannot be parsed or uses unknown symbols."""


class OverrideError(ConfigError):
    """A ``--set key=value`` override is malformed or names no place in the configuration."""


class DesignFileError(ConfigError):
    """A precomputed design file (:mod:`consensus_core.design.design_file`) is unreadable, of another
    format, or stale: made from another configuration file or by another version of this library."""


class LinearizationError(ConsensusError, ValueError):
    """Input-output feedback linearization is not possible for an agent."""

    def __init__(self, agent: str, message: str) -> None:
        self.agent = agent
        self.detail = message
        super().__init__(f"agent {agent!r}: {message}")


class AssumptionError(ConsensusError, ValueError):
    """A standing assumption of the design (A1, A4, characteristic roots, ...) does not hold."""

    def __init__(self, assumption: str, message: str) -> None:
        self.assumption = assumption
        self.detail = message
        super().__init__(f"assumption {assumption} failed: {message}")


class GraphError(ConsensusError, ValueError):
    """An adjacency matrix is malformed."""


class MarkovError(ConsensusError, ValueError):
    """A Markov generator or switching specification is malformed."""


class RiccatiError(ConsensusError, RuntimeError):
    """The algebraic Riccati equation has no acceptable solution (or its residual is too large)."""


class SimulationError(ConsensusError, RuntimeError):
    """A simulation produced non-finite values or could not proceed."""


class StallError(SimulationError):
    """A lockstep run made no progress within ``runtime.stall_timeout`` (the message names who waits for whom)."""


class BagError(ConsensusError, ValueError):
    """A recorded bag is missing, unreadable or lacks expected topics."""


class MessageError(ConsensusError, ValueError):
    """An incoming message is malformed (wrong length, non-finite values, unknown sender)."""


class MetricError(ConsensusError, ValueError):
    """A metric cannot be computed from the given signal (wrong shape, too few usable points)."""


class CompilationError(ConsensusError, RuntimeError):
    """The compiled agent step could not be generated, built or loaded (no C compiler, compiler error)."""


class WriteError(ConsensusError, OSError):
    """An output could not be written (full disk, no permission, read-only file system): a failure of
    the run, not of its input. The message names the path, the system's reason and what to do; whatever
    was partly written is removed and the input is left as it was."""
