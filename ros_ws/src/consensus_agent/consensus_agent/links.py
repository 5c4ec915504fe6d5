"""Transport: how an agent node receives what its peers send for the cooperative input.

The control loop of :mod:`consensus_agent.agent_node` sees only this interface:

* ``payload_at(j, k)`` -- what agent j sent for the cooperative input at sample k, or None if not
  (yet) here: xi_hat_j (``design.exchange: full``) or the pair (theta_j, v_j) (``observer``);
* ``newest(j)`` -- the newest sample index received from j (-1: never heard from; lockstep: the end of
  the admitted prefix 0..newest, a lower bound of j's progress);
* ``newest_sample(j)`` -- that sample (k, t_k, payload), or None;
* ``release_before(k)`` -- samples < k are no longer needed (buffers shrink);
* ``admit_held()`` -- lockstep: the agent's sample grew, so held samples within its window now count;
* ``dropped`` -- counts of rejected messages by (sender, reason); :meth:`rejected` as a nested dict.

Every message is checked before anything of it is used (reasons: :data:`consensus_core.wire.REJECT_REASONS`):
another run's ``run_id``, a wrong sender identity, wrong lengths, NaN/inf, ``t`` or the header stamp not
``k h``, a sample beyond the last one of the run or (real time) beyond what the sender can have reached
by the schedule (``limit``, given by the node), a duplicate and (real time) an out-of-order sample.
A rejected message never reaches the buffers (so never the control law); it is counted per sender and
reason and logged at most every 5 s per sender.

In lockstep a real sample is never refused for the window alone (:mod:`consensus_core.holding`): one
beyond the window (``limit``: this agent's sample + W), or after a gap, is held and admitted in order
once this agent reaches it; only a sample more than ``depth`` samples beyond the window is refused
(``beyond_depth``). A forged or mistaken progress report can make an in-neighbour run ahead of this
agent; its samples wait here instead of being lost. Held samples are counted per sender (:meth:`held`).

With ``design.exchange: full`` the link subscribes to the peers' ``<name>/state`` (AgentState); with
``observer`` to their ``<name>/exchange`` (AgentExchange: theta and v only), never to their state.

:class:`NeighbourLink` is the ideal transport (DDS, what arrives is used as is). An impaired link
(delay, loss, quantisation) is another class with the same constructor and methods, passed to the
node as ``link_factory``; the control loop does not change. :class:`ImpairedLink` is the real-time
impairment layer (``impairments:`` section): each accepted sample is dropped or held back for its delay
(:class:`consensus_core.network.impairments.RealtimeDelivery`) and ``newest_sample`` returns the newest
one released by now. The node picks it from the config in real time; in lockstep the layer is a pure
function of the sample indices that the node applies itself (the same calls as the reference), over
the ideal link's history.

Per peer the link decides the transport: a peer whose node lives in this process (declared on the
process-local bus by the agent host or the in-process runner, :mod:`consensus_agent.local_bus`) is
served by the bus, the others by a DDS subscription; ``runtime.local_delivery: false`` makes every
peer DDS. Both hand the same CDR bytes to the same ``_receive``, so the checks, the counters and the
impairment layer (:class:`ImpairedLink`) apply to local peers exactly as to DDS ones. A co-hosted
peer cannot die alone (its process is this one), so a local peer needs no liveliness.

The subscriptions are raw (``raw=True``): each message arrives as its CDR bytes and is decoded by
:mod:`consensus_core.cdr` (bytes that are not a message: reason ``malformed``), then checked by
:func:`consensus_core.wire.check_state` / :func:`~consensus_core.wire.check_exchange` and ordered, in one
:class:`consensus_core.receiver.Receiver` (the receive path every reader of the wire shares). The
received topology segments live in :mod:`consensus_core.runtime.topology_book`, log throttling in
:mod:`consensus_agent.throttle`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable
from typing import NamedTuple

import time

import numpy as np
from rclpy.node import Node

from consensus_interfaces.msg import AgentExchange, AgentState
from consensus_core import cdr, wire
from consensus_core.design import NetworkDesign
from consensus_core.holding import SampleHold
from consensus_core.network.impairments import RealtimeDelivery
from consensus_core.receiver import Receiver, newer

from . import local_bus, qos, run_filter
from .throttle import LogThrottle

__all__ = ["Sample", "NeighbourLink", "ImpairedLink"]


class Sample(NamedTuple):
    """One received sample of a peer."""

    sample: int
    t: float
    payload: np.ndarray | tuple[np.ndarray, np.ndarray]   # xi_hat, or (theta, v) with the observer exchange


class NeighbourLink:
    """Subscriptions to peers' ``<ns>/<name>/state`` (or ``/exchange``) topics, with validation and buffers.

    Parameters
    ----------
    node
        The node that owns the subscriptions (and whose logger reports rejected messages).
    design
        The network design (agent names, r).
    peers
        Agent indices to subscribe to (the agent node: its in-neighbours, in both modes; lockstep flow
        control reads the out-neighbours' progress topics, :mod:`consensus_core.progress`).
    buffered
        The subset whose xi_hat is kept per sample (in-neighbours); for the others only the newest
        sample index is tracked (flow control needs no more).
    depth
        State QoS depth (topics are the peers' ``<name>/state``, relative to the node's namespace).
    keep_history
        True (lockstep): keep every buffered sample until :meth:`release_before`; False (real time):
        keep only the newest.
    on_receive
        Called with j after each accepted message (the node's "maybe advance" hook).
    limit
        ``limit(j)``: the highest sample agent j can have published by now and why (``(k_max, reason)``),
        or None when nothing bounds it (then only the run's last sample does). Real time: a higher one is
        rejected as ``ahead`` (a forged or foreign sample must not pose as the newest). Lockstep: it is
        held until the limit reaches it (at most ``depth`` samples beyond the limit; beyond that,
        ``beyond_depth``).
    """

    def __init__(self, node: Node, *, design: NetworkDesign, peers: Iterable[int], buffered: Iterable[int],
                 depth: int, keep_history: bool,
                 on_receive: Callable[[int], None] | None = None,
                 limit: Callable[[int], tuple[int, str] | None] | None = None) -> None:
        self._node = node
        self._run_id = design.config.runtime.run_id
        self._h = design.config.simulation.h
        self._last = design.config.simulation.num_samples
        self._limit = limit
        self._names = [a.name for a in design.agents]
        self._r = design.xi_len
        self._theta = design.observer.c if design.observer is not None else None
        self._keep_history = bool(keep_history)
        self._on_receive = on_receive
        self.peers = tuple(sorted(set(int(j) for j in peers)))
        self.buffered = frozenset(int(j) for j in buffered)
        if not self.buffered <= set(self.peers):
            raise ValueError(f"buffered peers {sorted(self.buffered)} are not all in peers {list(self.peers)}")
        self._newest = {j: -1 for j in self.peers}
        self._depth = int(depth)
        # lockstep: each peer's samples in order, the early ones held (consensus_core.holding)
        self._holds = {j: SampleHold(depth=depth) for j in self.peers} if self._keep_history else {}
        self._latest: dict[int, Sample] = {}
        self._buffers: dict[int, dict[int, object]] = {j: {} for j in self.buffered}
        self._floor = 0
        self._throttle = LogThrottle(5.0)
        profile = qos.state_qos(depth)
        # the observer exchange: the peers' AgentExchange (theta, v) topics; never their AgentState
        msg_type, topic, codec = ((AgentState, wire.state_topic, cdr.STATE) if self._theta is None
                                  else (AgentExchange, wire.exchange_topic, cdr.EXCHANGE))
        self._receiver = Receiver(codec, self._names, self._check_content)
        self._window_bound: int | None = None       # lockstep: the bound the newest ordering used
        # raw: the CDR bytes, decoded by consensus_core.cdr (no rclpy message objects on the hot path); a
        # co-hosted peer's bytes come through the process-local bus instead of DDS (same _receive)
        local = design.config.runtime.local_delivery
        self._subs = [
            local_bus.subscribe_raw(node, msg_type, topic(self._names[j]), lambda raw, j=j: self._receive(j, raw),
                                    profile, publisher_node=self._names[j], local=local,
                                    run_id=run_filter.filter_id(design.config.runtime))
            for j in self.peers
        ]
        #: the peers served by the process-local bus (no DDS subscription)
        self.local_peers = frozenset(j for j, sub in zip(self.peers, self._subs)
                                     if isinstance(sub, local_bus.LocalSubscription))

    @property
    def subscriptions(self) -> list:
        """One subscription per peer (in :attr:`peers` order): DDS, or the bus's for a co-hosted peer."""
        return list(self._subs)

    # ------------------------------------------------------------------ control-loop interface
    def payload_at(self, j: int, k: int):
        """What agent j sent for v at sample k (xi_hat, or (theta, v)), if received (and not released)."""
        if self._keep_history:
            return self._buffers[j].get(k)
        s = self._latest.get(j)
        return s.payload if s is not None and s.sample == k else None

    def newest(self, j: int) -> int:
        """Newest sample index received from j; -1 if never heard from. Lockstep: samples 0..newest are all
        admitted (a held sample does not count)."""
        return self._newest[j]

    def admit_held(self) -> None:
        """Lockstep: admit the held samples the (grown) limit now covers, in order (no ``on_receive`` call:
        the node calls this as it advances)."""
        for j, hold in self._holds.items():
            if len(hold):
                for _, sample in hold.admit(self._bound(j)):
                    self._admit(j, sample)

    def held(self) -> dict[str, dict[str, int]]:
        """Lockstep, per sender that had any: samples held beyond the window on arrival (``ahead``), held
        now (``now``; the first of them: ``first``), the most held at once (``peak``)."""
        out = {}
        for j, hold in sorted(self._holds.items()):
            if hold.peak:
                now = hold.held
                out[self._names[j]] = {"ahead": hold.ahead, "now": len(now), "peak": hold.peak,
                                       **({"first": now[0]} if now else {})}
        return out

    def newest_sample(self, j: int) -> Sample | None:
        """The newest sample received from j (real-time zero-order hold), or None."""
        return self._latest.get(j)

    def release_before(self, k: int) -> None:
        """Samples < k are not needed any more."""
        if not self._keep_history or k <= self._floor:
            return
        for buf in self._buffers.values():
            for old in range(self._floor, k):
                buf.pop(old, None)
        self._floor = k

    def buffered_count(self) -> int:
        return sum(len(b) for b in self._buffers.values())

    @property
    def dropped(self) -> Counter:
        """Rejected messages per (sender, reason)."""
        return self._receiver.dropped

    def rejected(self) -> dict[str, dict[str, int]]:
        """Rejected messages: sender (the topic's agent) -> reason -> count."""
        return self._receiver.rejected()

    # ------------------------------------------------------------------ reception
    def check(self, j: int, msg: wire.StateSample | wire.ExchangeSample) -> tuple[str, str] | None:
        """Why the (decoded) message on agent j's topic is rejected (``(reason, detail)``), or None."""
        return self._receiver.check(j, msg, lambda m: self._order(j, m))

    def _check_content(self, msg, j: int) -> tuple[str, str] | None:
        if self._theta is None:
            return wire.check_state(msg, j, self._names[j], self._r, run_id=self._run_id, h=self._h, last=self._last)
        # the observer exchange: AgentExchange (theta, v)
        return wire.check_exchange(msg, j, self._names[j], self._theta, run_id=self._run_id, h=self._h,
                                   last=self._last)

    def _order(self, j: int, msg) -> tuple[str, str] | None:
        """Lockstep: in order, the early ones held (consensus_core.holding), by the window's bound (kept
        for the offer); real time: newer than the newest and not beyond the sender's limit."""
        k = int(msg.sample)
        if self._keep_history:
            self._window_bound = bound = self._bound(j)
            return self._holds[j].refusal(k, bound)
        problem = newer(k, self._newest[j])
        if problem is not None:
            return problem
        limit = self._limit(j) if self._limit is not None else None
        if limit is not None and k > limit[0]:
            return ("ahead", f"sample {k}, but {self._names[j]!r} cannot be beyond sample {limit[0]} yet "
                             f"({limit[1]})")
        return None

    def _receive(self, j: int, raw: bytes) -> None:
        msg, problem = self._receiver.take(j, raw, lambda m: self._order(j, m))
        if problem is not None:
            name = self._names[j]
            if self._throttle(name):
                self._node.get_logger().warning(
                    f"dropped a message on the topic of {name!r}: {problem[1]} [{self._receiver.total(j)} dropped "
                    f"from {name!r} so far; logged at most every {self._throttle.period:g} s]")
            return
        k = msg.sample
        # read-only views of the received bytes (immutable): nothing writes to a payload
        payload = msg.xi_hat if self._theta is None else (msg.theta, msg.v)
        if self._keep_history:
            admitted = self._holds[j].offer(k, Sample(k, msg.t, payload), self._window_bound)
            for _, sample in admitted:
                self._admit(j, sample)
            if not admitted:
                return                          # held: it counts once this agent reaches it
        else:
            self._newest[j] = k
            self._deliver(j, Sample(k, msg.t, payload))
        if self._on_receive is not None:
            self._on_receive(j)

    def _bound(self, j: int) -> int | None:
        """The window's bound on j's samples (lockstep), or None."""
        bound = self._limit(j) if self._limit is not None else None
        return None if bound is None else bound[0]

    def _admit(self, j: int, sample: Sample) -> None:
        self._newest[j] = sample.sample
        self._deliver(j, sample)

    def _deliver(self, j: int, sample: Sample) -> None:
        """An accepted sample becomes visible to the control loop (the ideal transport: at once)."""
        self._latest[j] = sample
        if j in self.buffered and self._keep_history and sample.sample >= self._floor:
            self._buffers[j][sample.sample] = sample.payload


class ImpairedLink(NeighbourLink):
    """Real time through the impairment layer: :class:`NeighbourLink` (same checks, counters and
    subscriptions) whose accepted samples are dropped or released after their delay.

    Extra parameters (bound by the node): ``receiver`` (this agent's index i) and ``time_scale`` (a
    delay of d samples is d h / time_scale wall seconds). A dropped sample is counted in
    :meth:`impaired`, not among the rejected messages.
    """

    def __init__(self, node: Node, *, design: NetworkDesign, receiver: int, time_scale: float, **kwargs) -> None:
        spec = design.config.impairments
        h = design.config.simulation.h
        self._delivery = {j: RealtimeDelivery(spec, receiver, j, h=h, time_scale=time_scale)
                          for j in kwargs.get("buffered", ())}
        super().__init__(node, design=design, **kwargs)
        if self._keep_history:
            raise ValueError("ImpairedLink is the real-time layer; in lockstep the node applies the layer itself")

    def _deliver(self, j: int, sample: Sample) -> None:
        q = self._delivery.get(j)
        if q is None:
            super()._deliver(j, sample)
        else:
            q.offer(sample.sample, time.monotonic(), sample)

    def newest_sample(self, j: int) -> Sample | None:
        """The newest sample of j the layer has released by now (held; never an older one after it)."""
        q = self._delivery.get(j)
        return super().newest_sample(j) if q is None else q.newest(time.monotonic())

    def payload_at(self, j: int, k: int):
        s = self.newest_sample(j)
        return s.payload if s is not None and s.sample == k else None

    def impaired(self) -> dict[str, dict[str, int]]:
        """Per sender: samples received (``offered``, the newest ``last``), dropped by the layer, released so far."""
        return {self._names[j]: {"offered": q.offered, "last": q.last, "dropped": q.dropped,
                                 "delivered": q.delivered}
                for j, q in sorted(self._delivery.items())}
