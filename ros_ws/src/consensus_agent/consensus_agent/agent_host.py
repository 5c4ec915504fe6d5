"""consensus_agent host: several agent nodes in one OS process (issue 11, many agents per process).

Each agent is still its own :class:`~consensus_agent.agent_node.AgentNode`: its own node name
(the agent's), its own topics and parameters. The nodes share one Context (one DDS participant) and
one executor, so N agents cost one Python interpreter, one sympy import and one participant instead
of N. The launcher chooses how many agents each process hosts (``runtime.agents_per_process``,
``scripts/launch.py --agents-per-process``; docs/launch.md).

Usage (the CLI contract the launcher relies on)::

    python -m consensus_agent.agent_host --agents agent1,agent2,agent3 [--report-dir DIR] \\
        [--executor single|events] --ros-args -p config:=/abs/path.yaml [-p design:=/abs/design.bin] \\
        [-p mode:=lockstep|realtime] [-r __ns:=/consensus]

The ``--ros-args`` parameters (config, design, mode, ...) apply to every hosted agent, as for
:mod:`consensus_agent.agent_node`; ``agent`` and ``report`` (``<report-dir>/<agent>.json``) are set
per node. A ``-r __node:=`` remap would rename every node of the process and is refused.

Exit codes as for one agent (:func:`consensus_agent.spinning.run_node_main`): 0 clean stop, 1 a
run-time failure of any hosted agent (the error line names the agent), 2 bad input (naming the agent
whose design or parameters are wrong). One failing agent ends the whole process, like an in-process run.

Between the hosted agents the state goes through the process-local bus (:mod:`consensus_agent.local_bus`:
the same CDR bytes, no DDS subscription, delivered from the executor), and on DDS to everyone else
(agents of other processes, the launcher's monitor, the recorder); ``runtime.local_delivery: false``
puts every link on DDS. A hosted agent cannot die alone (see above), so its local links need no
liveliness. The launcher tells the topology manager the layout (parameter ``layout``) so that its start
gate does not wait for DDS subscriptions the hosted agents do not create.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rclpy.parameter import Parameter

from consensus_core.errors import ConfigError, SimulationError

from . import local_bus, params
from .agent_node import AgentNode
from .spinning import EXECUTORS, run_node_main

__all__ = ["main", "parse_host_args", "PROG"]

PROG = "agent_host"


def _agent_list(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of agent names, e.g. agent1,agent2")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"agent names repeated in {text!r}")
    return names


def parse_host_args(argv: list[str]) -> argparse.Namespace:
    """The host's own options (everything before ``--ros-args``).

    Raises
    ------
    ConfigError
        A missing or malformed option (one line naming it).
    """
    own = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    ros = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    for a, b in zip(ros, ros[1:]):
        if a in ("-r", "--remap") and (b.startswith("__node:=") or b.startswith("__name:=")):
            raise ConfigError("a __node remap would give every hosted agent the same node name; each agent "
                              "node is named after its agent", source="command line", key="__node")
    ap = argparse.ArgumentParser(prog=PROG, add_help=False, exit_on_error=False)
    ap.add_argument("--agents", type=_agent_list, required=True)
    ap.add_argument("--report-dir", default=None)
    ap.add_argument("--executor", default="single")
    try:
        ns, rest = ap.parse_known_args(own)
    except (argparse.ArgumentError, argparse.ArgumentTypeError) as exc:
        raise ConfigError(str(exc), source="command line") from None
    except SystemExit:      # argparse's own exit for a missing required option
        raise ConfigError("option --agents is required (e.g. --agents agent1,agent2)",
                          source="command line", key="--agents") from None
    if rest:
        raise ConfigError(f"unknown option(s) {rest}", source="command line")
    if ns.executor not in EXECUTORS:
        raise ConfigError(f"expected one of {list(EXECUTORS)}, found {ns.executor!r}", source="command line",
                          key="--executor")
    return ns


def main(args: list[str] | None = None) -> int:
    """Entry point. Returns the process exit code."""
    argv = list(sys.argv if args is None else args)
    try:
        opts = parse_host_args(argv)
    except ConfigError as exc:
        print(params.describe_error(PROG, exc), file=sys.stderr)
        return 2
    ros_argv = [argv[0], *argv[argv.index("--ros-args"):]] if "--ros-args" in argv else argv[:1]
    namespace = params.config_namespace(ros_argv)

    def make_nodes() -> list[AgentNode]:
        nodes: list[AgentNode] = []
        # the hosted agents exchange their state through the process-local bus (runtime.local_delivery)
        local_bus.bus_of(None).declare(opts.agents)
        try:
            for name in opts.agents:
                over = [Parameter("agent", value=name)]
                if opts.report_dir is not None:
                    over.append(Parameter("report", value=str(Path(opts.report_dir) / f"{name}.json")))
                nodes.append(AgentNode(node_name=name, namespace=namespace, parameter_overrides=over, services=False))
        except BaseException:
            for n in nodes:
                n.destroy_node()
            raise
        return nodes

    return run_node_main(PROG, make_nodes, ros_argv, failures=(SimulationError,), executor=opts.executor)


if __name__ == "__main__":
    sys.exit(main())
