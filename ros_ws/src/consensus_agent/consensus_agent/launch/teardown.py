"""A node that hangs in the middleware's teardown after its work is done: a named warning, not a failure.
ROS-free.

A node's work is done when its report says so: every agent of the process has written its report with
``done`` (an agent writes it just before its node is destroyed), the recorder its report with ``closed``
(the bag is closed). If such a node then needs SIGTERM or SIGKILL to stop, nothing it computed or recorded
is lost: the summary line still says how it ended, marked as a teardown hang, the run's reliability report
carries one warning naming it (``teardown_hangs``), and the exit status is the run's. Seen on this machine: an agent stuck inside rclpy's ``Node.destroy_node`` (``rcl_node_fini``) after its last
sample, once in ten runs of the main command (docs/launch.md, "When a node dies").

A node killed before its report says its work is done is a failure as before.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

from .spec import Ending, ProcessResult

__all__ = ["work_done", "teardown_hangs"]


def work_done(report: Mapping | None, *, recorder: bool) -> bool:
    """Whether a node's report (None: it wrote none) says its work is complete."""
    if not isinstance(report, Mapping):
        return False
    return report.get("closed") is True if recorder else report.get("done") is True


def teardown_hangs(results: Iterable[ProcessResult], *, agents_of: Callable[[str], Iterable[str]],
                   report: Callable[[str], Mapping | None], recorder: str) -> dict[str, str]:
    """Process name -> one-line warning, for each process that needed SIGTERM or SIGKILL to stop after every
    node in it had reported its work done (``agents_of(name)``: the agents a process hosts, empty for a
    node that is not an agent; ``report(node)``: its report)."""
    out: dict[str, str] = {}
    for r in results:
        if r.ok or r.early or r.ending not in (Ending.SIGTERM, Ending.SIGKILL) or r.leftover:
            continue
        nodes = [r.name] if r.name == recorder else list(agents_of(r.name))
        if nodes and all(work_done(report(n), recorder=r.name == recorder) for n in nodes):
            out[r.name] = (f"node {r.name!r} hung in its teardown after its work was done ({r.reason}); "
                           f"nothing it computed or recorded is lost")
    return out
