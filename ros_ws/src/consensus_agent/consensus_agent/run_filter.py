"""Another run's messages stop at the middleware: a DDS content filter by ``run_id`` on each subscription.

Every message type that carries ``run_id`` (:data:`consensus_core.wire.RUN_ID_TYPES`) shares its topics with
any other run on the same domain and namespace. The receivers refuse such messages (``foreign_run``), but
only after the middleware has put them into the reader's keep-last history, where enough of them push this
run's samples out before they are taken. A content filter (:data:`consensus_core.wire.RUN_FILTER_EXPRESSION`,
the run id as its parameter) makes the middleware drop them before the history. What was measured, where
Fast DDS evaluates the filter and why the writers carry a finite liveliness lease: docs/topics.md,
"Isolation of runs".

rclpy (Jazzy) has no Python API for content filters; rcl has one (``rcl_subscription_set_content_filter``),
called here through ctypes on the ``rcl_subscription_t *`` of an rclpy subscription
(``Subscription.handle.pointer``), from the ``librcl.so`` that rclpy itself loaded. rmw_fastrtps implements
it by re-creating the subscription's DataReader on a ContentFilteredTopic, so it is set right after the
subscription is created, before it has matched anything.

Fallback: an RMW without content filters (rmw_cyclonedds) returns ``RCL_RET_UNSUPPORTED`` and leaves the
subscription as it was: the node logs it once (a warning), :func:`status` counts the subscriptions left
unfiltered, with the reason, and the receivers' own ``foreign_run`` check still refuses what the
middleware lets through. Any other failure is not recoverable: rmw_fastrtps deletes the old DataReader
before it asks Fast DDS for the filter, so a refused filter leaves a subscription without a reader, and
destroying that subscription crashes the process (seen with a filter naming a field the type lacks). So the
filter is only set on a type that has the uint64 ``run_id`` it names (checked first, a ``ValueError``
otherwise), and a failure other than "unsupported" is a :class:`RunFilterError`, the broken subscription
held aside, never destroyed.
"""

from __future__ import annotations

import ctypes
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from consensus_core import wire
from consensus_core.errors import ConsensusError

__all__ = ["RunFilterError", "create_subscription", "filter_id", "filterable", "set_filter", "status",
           "RCL_RET_UNSUPPORTED"]

RCL_RET_OK = 0
#: rcl's return code of an RMW without content filters
RCL_RET_UNSUPPORTED = 3


class RunFilterError(ConsensusError, RuntimeError):
    """The middleware refused the run filter in a way that left the subscription unusable."""


class _Allocator(ctypes.Structure):          # rcutils_allocator_t
    _fields_ = [("allocate", ctypes.c_void_p), ("deallocate", ctypes.c_void_p), ("reallocate", ctypes.c_void_p),
                ("zero_allocate", ctypes.c_void_p), ("state", ctypes.c_void_p)]


class _StringArray(ctypes.Structure):        # rcutils_string_array_t
    _fields_ = [("size", ctypes.c_size_t), ("data", ctypes.POINTER(ctypes.c_char_p)), ("allocator", _Allocator)]


class _FilterOptions(ctypes.Structure):
    """rcl_subscription_content_filter_options_t (its one member, rmw_subscription_content_filter_options_t)."""

    _fields_ = [("filter_expression", ctypes.c_char_p), ("expression_parameters", _StringArray)]


class _ErrorString(ctypes.Structure):        # rcutils_error_string_t
    _fields_ = [("str", ctypes.c_char * 1024)]


class _Rcl:
    """The rcl content-filter functions, from the librcl.so / librcutils.so mapped into this process."""

    def __init__(self) -> None:
        rcl, rcutils = (ctypes.CDLL(_mapped(name) or name) for name in ("librcl.so", "librcutils.so"))
        p, opts = ctypes.c_void_p, ctypes.POINTER(_FilterOptions)
        self.init = _fn(rcl.rcl_subscription_content_filter_options_init,
                        [p, ctypes.c_char_p, ctypes.c_size_t, ctypes.POINTER(ctypes.c_char_p), opts])
        self.set = _fn(rcl.rcl_subscription_set_content_filter, [p, opts])
        self.fini = _fn(rcl.rcl_subscription_content_filter_options_fini, [p, opts])
        self.enabled = _fn(rcl.rcl_subscription_is_cft_enabled, [p], ctypes.c_bool)
        self.error = _fn(rcutils.rcutils_get_error_string, [], _ErrorString)
        self.reset_error = _fn(rcutils.rcutils_reset_error, [], None)


def _fn(f: Any, argtypes: list, restype: Any = ctypes.c_int) -> Any:
    f.argtypes, f.restype = argtypes, restype
    return f


def _mapped(name: str) -> str | None:
    """The path of the library ``name`` already mapped into this process (the one rclpy uses), if any."""
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                path = line.rstrip("\n").partition("/")[2]
                if path.endswith("/" + name):
                    return "/" + path
    except OSError:
        pass
    return None


_RCL: list[_Rcl | str] = []       # loaded once per process: the functions, or why they cannot be


def _rcl() -> _Rcl | str:
    if not _RCL:
        try:
            _RCL.append(_Rcl())
        except (OSError, AttributeError) as exc:
            _RCL.append(f"rcl's content-filter functions are not available here ({exc})")
    return _RCL[0]


@dataclass
class _NodeFilters:
    filtered: list[str] = field(default_factory=list)
    unfiltered: list[str] = field(default_factory=list)
    reason: str | None = None


_BY_NODE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def set_filter(subscription: Any, run_id: int) -> tuple[int, str] | None:
    """Set the run filter on ``subscription``: None, or (rcl return code, why not)."""
    rcl = _rcl()
    if isinstance(rcl, str):
        return RCL_RET_UNSUPPORTED, rcl
    params = wire.run_filter_parameters(run_id)
    argv = (ctypes.c_char_p * len(params))(*(p.encode() for p in params))
    options = _FilterOptions()                       # zero-initialized, as rcl wants
    with subscription.handle:                        # the rcl_subscription_t stays alive meanwhile
        ptr = subscription.handle.pointer
        ret = rcl.init(ptr, wire.RUN_FILTER_EXPRESSION.encode(), len(params), argv, ctypes.byref(options))
        if ret != RCL_RET_OK:
            return ret, _error(rcl, "rcl_subscription_content_filter_options_init", ret)
        try:
            ret = rcl.set(ptr, ctypes.byref(options))
            if ret != RCL_RET_OK:
                return ret, _error(rcl, "rcl_subscription_set_content_filter", ret)
        finally:
            if rcl.fini(ptr, ctypes.byref(options)) != RCL_RET_OK:
                rcl.reset_error()
        if not rcl.enabled(ptr):
            return RCL_RET_UNSUPPORTED, "the middleware accepted the filter but does not report it enabled"
    return None


def _error(rcl: _Rcl, call: str, ret: int) -> str:
    text = rcl.error().str.decode("utf-8", "replace")
    rcl.reset_error()
    what = "the middleware has no content filters" if ret == RCL_RET_UNSUPPORTED else "failed"
    return f"{call} returned {ret} ({what}): {text}"


def filter_id(runtime: Any) -> int | None:
    """The run id a subscription filters by under ``runtime`` (a config's RuntimeSpec): ``runtime.run_id``, or
    None with ``runtime.run_filter: false`` (no filter: the receivers' own check only)."""
    return runtime.run_id if runtime.run_filter else None


def filterable(msg_type: type) -> bool:
    """True for a message type with the uint64 ``run_id`` field :data:`~consensus_core.wire.RUN_FILTER_EXPRESSION`
    names."""
    fields = getattr(msg_type, "get_fields_and_field_types", None)
    return fields is not None and fields().get("run_id") == "uint64"


#: subscriptions a refused filter left without a reader: held, never destroyed (that crashes)
_BROKEN: list[Any] = []


def create_subscription(node: Any, msg_type: type, topic: str, callback: Callable, profile: Any, *,
                        run_id: int | None, **kwargs: Any) -> Any:
    """``node.create_subscription(msg_type, topic, callback, profile, **kwargs)``, whose middleware drops
    every message with a ``run_id`` other than ``run_id`` before the reader history (None: no filter).

    An RMW without content filters: the subscription works unfiltered, logged once per node, counted in
    :func:`status`.

    Raises
    ------
    ValueError
        ``msg_type`` has no uint64 ``run_id``, or ``run_id`` is not a uint64 (nothing created).
    RunFilterError
        The middleware refused the filter otherwise (the subscription is unusable).
    """
    if run_id is None:
        return node.create_subscription(msg_type, topic, callback, profile, **kwargs)
    wire.run_filter_parameters(run_id)
    if not filterable(msg_type):
        raise ValueError(f"{topic}: a run filter needs a message type with a uint64 run_id, found "
                         f"{getattr(msg_type, '__name__', msg_type)!r}")
    sub = node.create_subscription(msg_type, topic, callback, profile, **kwargs)
    rec = _BY_NODE.setdefault(node, _NodeFilters())
    problem = set_filter(sub, run_id)
    if problem is None:
        rec.filtered.append(sub.topic_name)
        return sub
    ret, why = problem
    if ret != RCL_RET_UNSUPPORTED:
        _detach(node, sub)
        raise RunFilterError(f"{sub.topic_name}: the middleware refused the run filter "
                             f"{wire.RUN_FILTER_EXPRESSION!r}: {why}; the subscription has no reader left")
    rec.unfiltered.append(sub.topic_name)
    if rec.reason is None:
        rec.reason = why
        node.get_logger().warning(
            f"no content filter by run id on {sub.topic_name} ({why}); another run's messages on this node's "
            f"topics reach the reader history and are refused only after it (foreign_run), so a flood of them "
            f"can push this run's samples out [logged once per node; run_filter in the report counts them]")
    return sub


def _detach(node: Any, sub: Any) -> None:
    """Keep rclpy from destroying ``sub`` with its node (rclpy 7.1 keeps them in ``Node.__subscriptions``)."""
    _BROKEN.append(sub)
    subs = getattr(node, "_Node__subscriptions", None)
    if isinstance(subs, list) and sub in subs:
        subs.remove(sub)


def status(node: Any) -> dict[str, Any]:
    """The node's run filters: topics filtered by the middleware, topics left unfiltered, the first reason."""
    rec = _BY_NODE.get(node) or _NodeFilters()
    return {"filtered": len(rec.filtered), "unfiltered": sorted(rec.unfiltered), "reason": rec.reason}
