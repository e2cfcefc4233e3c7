"""The communication network between the AUHs: a seeded channel model per directed edge (issue 11).

The paper exchanges the weights perfectly and continuously; its conclusion names the
reliance on "reliable communication among AUHs" as its limitation. A ``[network]`` table
in the scenario (docs/scenarios.md) describes a non-ideal acoustic network:

* ``delay`` (s, a whole number of exchange periods): a message sent at exchange ``n``
  arrives at exchange ``n + delay / exchange_period``;
* ``loss``: probability that a broadcast does not reach a neighbour (Bernoulli, drawn per
  broadcast and directed edge), or a Gilbert-Elliott burst model ``[network.burst]``;
* ``[[network.links]]``: the same per edge; ``[[network.outages]]``: a link down or an
  AUH silent over ``[start, stop)``;
* ``seed``: the random draws of the edge ``sender -> receiver`` (agent indices ``s``,
  ``r`` in scenario order) come from ``Generator(PCG64(SeedSequence(seed, spawn_key=(s, r))))``,
  one ``random()`` per broadcast (two with the burst model: the state transition, then the
  loss). Each edge has its own stream, so an outage or another loss rate on one edge
  never changes the draws of another; a draw is consumed even while a link is down.

A receiver keeps, per neighbour, the last weights it received and its neighbour sum is
``sum_k a_ik W_last_ik``. With no ``[network]`` table the network is ideal and
:class:`Channel` computes ``A @ W`` itself with the master's
:class:`~orchestrator.master.functions.NeighbourSums`, bit for bit the master's exchange.

The graph's adjacency ``a_ik > 0`` means AUH ``i`` receives from AUH ``k``; an edge of
this module is written ``[sender, receiver]``. In an undirected graph an edge (a link,
an outage) means both directions; in a directed graph only the one written.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from auh_formation.files import atomic_write_text

from ..master.functions import Function, NeighbourSums
from .scenario import ScenarioError, _Table

#: Tolerance (in exchange periods) for a delay to be a whole number of exchange periods.
_WHOLE = 1e-9
#: Times this close (s) count as equal at an outage's ends (exchange instants are t0 + n T).
_TIME_TOLERANCE = 1e-9


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state burst-loss model of one directed link, stepped once per broadcast.

    Parameters
    ----------
    p_bad : float
        Probability of going from the good to the bad state at a broadcast (1).
    p_good : float
        Probability of going from the bad to the good state at a broadcast (1).
    loss_good, loss_bad : float
        Loss probability of a broadcast in the good and in the bad state (1).
    """

    p_bad: float
    p_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    @property
    def stationary_bad(self) -> float:
        """Long-run fraction of broadcasts sent in the bad state, ``p_bad / (p_bad + p_good)``."""
        return self.p_bad / (self.p_bad + self.p_good)

    @property
    def stationary_loss(self) -> float:
        """Long-run loss rate: the state losses weighted by the stationary distribution."""
        bad = self.stationary_bad
        return (1.0 - bad) * self.loss_good + bad * self.loss_bad


@dataclass(frozen=True)
class Link:
    """Channel of one directed edge: ``delay`` (s), Bernoulli ``loss`` or a ``burst`` model."""

    delay: float = 0.0
    loss: float = 0.0
    burst: GilbertElliott | None = None


@dataclass(frozen=True)
class Outage:
    """Every message on the directed edges ``pairs`` (sender, receiver) sent in ``[start, stop)`` is lost."""

    start: float
    stop: float
    pairs: frozenset
    label: str

    def covers(self, sender: int, receiver: int, t: float) -> bool:
        eps = _TIME_TOLERANCE
        return self.start - eps <= t < self.stop - eps and (sender, receiver) in self.pairs


@dataclass(frozen=True)
class NetworkSpec:
    """A validated ``[network]`` table; agents are indices in scenario order."""

    seed: int
    default: Link
    links: dict  # (sender, receiver) -> Link, the edges that differ from the default
    outages: tuple

    def link(self, sender: int, receiver: int) -> Link:
        return self.links.get((sender, receiver), self.default)


# -- parsing ------------------------------------------------------------------------------


def require_ideal(scenario, what: str) -> None:
    """Refuse (:class:`ScenarioError`, naming ``network``) a scenario with a ``[network]`` table
    in a host ``what`` that does not model the channel, instead of silently running an ideal one."""
    if scenario.network is not None:
        where = scenario.source or "<scenario>"
        raise ScenarioError(f"{where}: network: {what} cannot model a non-ideal network (delay, loss, outages); "
                            "remove the [network] table for the ideal network, or run the scenario with "
                            "'auh-formation run', whose master models the channel")


def parse_network(top: _Table, names: list[str], A: np.ndarray, directed: bool, exchange_period: float) -> NetworkSpec | None:
    """The ``[network]`` table of a scenario, validated; None without one (an ideal network).

    ``top`` is the scenario's top-level table, ``A`` the adjacency (``a_ik > 0``: ``i``
    receives from ``k``). Raises :class:`ScenarioError` naming the field.
    """
    if "network" not in top.data:
        top.used.add("network")
        return None
    net = top.table("network")
    seed = _seed(net)
    default = _link(net, exchange_period, Link())
    pairs_of = _EdgeReader(names, A, directed)
    links = {}
    for i, item in enumerate(net.get("links", list, [])):
        table = _Table(item, f"network.links[{i}]", net.source)
        pairs = pairs_of(table)
        if any(p in links for p in pairs):
            raise table.error("edge", f"{table.data['edge']!r}: this link is listed twice in network.links")
        link = _link(table, exchange_period, default)
        table.finish()
        links.update(dict.fromkeys(pairs, link))
    outages = []
    for i, item in enumerate(net.get("outages", list, [])):
        table = _Table(item, f"network.outages[{i}]", net.source)
        outages.append(_outage(table, names, A, pairs_of))
        table.finish()
    net.finish()
    return NetworkSpec(seed, default, links, tuple(outages))


def _seed(net: _Table) -> int:
    seed = net.get("seed", int, 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise net.error("seed", f"expected a whole number >= 0, got {seed!r}")
    return seed


def _probability(table: _Table, key: str, default=None, required: bool = False) -> float:
    value = table.get(key, float, default, required)
    if not 0.0 <= value <= 1.0:
        raise table.error(key, f"is a probability, must lie in [0, 1], got {value:g}")
    return value


def _link(table: _Table, exchange_period: float, inherited: Link) -> Link:
    """A :class:`Link` from ``delay``, ``loss``, ``burst``; what is not given is ``inherited``."""
    table.used.update(("loss", "burst"))  # read below only when present; listed as known keys
    delay = table.get("delay", float, inherited.delay)
    if delay < 0.0:
        raise table.error("delay", f"must be >= 0 s, got {delay:g}")
    periods = delay / exchange_period
    if abs(periods - round(periods)) > _WHOLE * max(1.0, periods):
        raise table.error("delay", f"{delay:g} s is not a whole number of exchange periods "
                                   f"(simulation.exchange_period = {exchange_period:g} s; {periods:.6g} periods)")
    if "loss" in table.data and "burst" in table.data:
        raise table.error("burst", "give either loss (Bernoulli) or burst (Gilbert-Elliott), not both")
    if "burst" in table.data:
        return Link(delay, 0.0, _burst(table.table("burst")))
    if "loss" in table.data:
        return Link(delay, _probability(table, "loss"), None)
    return Link(delay, inherited.loss, inherited.burst)


def _burst(table: _Table) -> GilbertElliott:
    model = GilbertElliott(
        _probability(table, "p_bad", required=True),
        _probability(table, "p_good", required=True),
        _probability(table, "loss_good", 0.0),
        _probability(table, "loss_bad", 1.0),
    )
    if model.p_bad + model.p_good == 0.0:
        raise table.error("p_good", "p_bad + p_good must be > 0 (otherwise the link never leaves its first state)")
    table.finish()
    return model


class _EdgeReader:
    """Reads ``edge = [sender, receiver]`` of a table into the directed pairs it means."""

    def __init__(self, names: list[str], A: np.ndarray, directed: bool):
        self.index = {n: i for i, n in enumerate(names)}
        self.names, self.A, self.directed = names, A, directed

    def __call__(self, table: _Table) -> list[tuple[int, int]]:
        edge = table.get("edge", list, required=True)
        if len(edge) != 2 or not all(isinstance(n, str) for n in edge):
            raise table.error("edge", f"expected [sender, receiver] (two agent names), got {edge!r}")
        for n in edge:
            if n not in self.index:
                raise table.error("edge", f"{n!r} is not an agent name; agents are {', '.join(self.names)}")
        s, r = self.index[edge[0]], self.index[edge[1]]
        if s == r:
            raise table.error("edge", f"{edge!r}: an AUH does not send to itself")
        if not self.A[r, s] > 0:
            how = "graph.adjacency[receiver][sender] is 0" if self.directed else "not an edge of graph.edges"
            raise table.error("edge", f"{edge!r}: {edge[0]} does not send to {edge[1]} in the graph ({how})")
        return [(s, r)] if self.directed else [(s, r), (r, s)]


def _outage(table: _Table, names: list[str], A: np.ndarray, pairs_of: _EdgeReader) -> Outage:
    has_edge, has_agent = "edge" in table.data, "agent" in table.data
    if has_edge == has_agent:
        raise table.error("edge", "give exactly one of edge = [sender, receiver] (a link down) and agent = name (an AUH silent)")
    if has_edge:
        pairs, label = pairs_of(table), "link " + "-".join(table.data["edge"])
    else:
        agent = table.get("agent", str)
        if agent not in names:
            raise table.error("agent", f"{agent!r} is not an agent name; agents are {', '.join(names)}")
        s = names.index(agent)
        pairs, label = [(s, r) for r in range(len(names)) if A[r, s] > 0], f"agent {agent}"
    start = table.get("start", float, required=True)
    stop = table.get("stop", float, required=True)
    if not stop > start:
        raise table.error("stop", f"must exceed start = {start:g} s, got {stop:g}")
    return Outage(start, stop, frozenset(pairs), label)


# -- the channel ---------------------------------------------------------------------------


def edge_generator(seed: int, sender: int, receiver: int) -> np.random.Generator:
    """The random stream of the directed edge ``sender -> receiver`` (see the module docstring)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(sender, receiver))))


class _EdgeChannel:
    """One directed edge: its random stream, burst state and messages in flight."""

    def __init__(self, sender: int, receiver: int, link: Link, seed: int, exchange_period: float):
        self.sender, self.receiver, self.link = sender, receiver, link
        self.rng = edge_generator(seed, sender, receiver)
        self.lag = round(link.delay / exchange_period)  # exchanges
        self.bad = False  # the burst model starts in the good state
        self.in_flight: deque = deque()  # (arrival exchange, weights)

    def draw_loss(self) -> bool:
        """One broadcast's fate from the edge's stream: True if it is lost."""
        burst = self.link.burst
        if burst is None:
            return self.rng.random() < self.link.loss
        u = self.rng.random()
        self.bad = u >= burst.p_good if self.bad else u < burst.p_bad
        return self.rng.random() < (burst.loss_bad if self.bad else burst.loss_good)


class Channel:
    """The network between the AUHs, stepped once per weight exchange.

    Parameters
    ----------
    spec : NetworkSpec or None
        None: an ideal network (every broadcast arrives at once).
    adjacency : numpy.ndarray
        ``A[i, k] > 0`` if AUH ``i`` receives from AUH ``k``, shape ``(n, n)``.
    exchange_period : float
        Time between exchanges (s).
    start_time : float
        Time of exchange 0 (s).
    W0 : numpy.ndarray
        Weights at ``start_time``, one flattened row per AUH, shape ``(n, values)``: what a
        receiver holds for a neighbour before its first message arrives
        (docs/deviations.md D39).
    """

    def __init__(self, spec: NetworkSpec | None, adjacency: np.ndarray, exchange_period: float, start_time: float,
                 W0: np.ndarray):
        self.spec, self.A = spec, np.asarray(adjacency, dtype=float)
        self.period, self.start = exchange_period, start_time
        W0 = np.asarray(W0, dtype=float)
        n = self.A.shape[0]
        self.values = W0.shape[1]
        self.edges = [_EdgeChannel(s, r, spec.link(s, r), spec.seed, exchange_period)
                      for s in range(n) for r in range(n) if self.A[r, s] > 0] if spec is not None else []
        self.out_degree = np.count_nonzero(self.A > 0, axis=0)
        # last[r, s]: the weights r last received from s; in an ideal network every receiver
        # holds the same, so one (n, values) array serves as every last[r]
        self.held = W0.copy()
        self.last = np.broadcast_to(self.held, (n, *W0.shape)) if spec is None else np.repeat(W0[None], n, axis=0)
        self.sums = NeighbourSums(self.A)
        self.W_sum = self.sums(W0)
        self.broadcasts = np.zeros(n, dtype=np.int64)
        self.delivered = np.zeros(n, dtype=np.int64)
        self.lost = np.zeros(n, dtype=np.int64)

    @property
    def values_sent(self) -> np.ndarray:
        """Values put on the (broadcast) medium per AUH: one weight vector per broadcast."""
        return self.broadcasts * self.values

    @property
    def in_flight(self) -> int:
        return sum(len(e.in_flight) for e in self.edges)

    def exchange_index(self, t: float) -> int:
        """The exchange number of time ``t``; ``t`` must be an exchange instant."""
        n = (t - self.start) / self.period
        if abs(n - round(n)) > 1e-6:
            raise ValueError(f"t = {t!r} s is not an exchange instant (start {self.start} s, period {self.period} s)")
        return round(n)

    def exchange(self, t: float, W: np.ndarray, sent=None) -> np.ndarray:
        """Send the broadcasts of exchange instant ``t``, deliver what arrives, return the neighbour sums.

        Parameters
        ----------
        t : float
            The exchange instant (s).
        W : numpy.ndarray
            The weights each AUH publishes, shape ``(n, values)`` (with event triggering the
            last broadcast ``W_b``).
        sent : array of bool, optional
            Which AUHs broadcast at ``t`` (default: all, as without triggering).

        Returns
        -------
        numpy.ndarray
            ``W_sum[i] = sum_k a_ik W_last_ik``, shape ``(n, values)`` (owned by the channel).
        """
        self.step(t, W, sent)
        return self.W_sum

    def step(self, t: float, W: np.ndarray, sent=None) -> list[int]:
        """:meth:`exchange`, returning the receivers whose neighbour sum was recomputed (ascending)."""
        everyone = sent is None
        sent = np.ones(len(self.A), dtype=bool) if everyone else np.asarray(sent, dtype=bool)
        self.broadcasts += sent
        if self.spec is None:  # ideal: every broadcast arrives at once, so all receivers hold the same view
            self.delivered += self.out_degree if everyone else sent * self.out_degree
            if everyone or sent.all():
                self.held[...] = W
            elif sent.any():
                self.held[sent] = W[sent]
            else:
                return []
            self.sums(self.held, out=self.W_sum)  # bit for bit the master's AdjacencySum
            return sorted({int(r) for s in np.flatnonzero(sent) for r in np.flatnonzero(self.A[:, s])})
        now = self.exchange_index(t)
        changed = set()
        payloads = {}  # one copy per broadcast, shared by the messages to every neighbour
        for edge in self.edges:
            s = edge.sender
            if sent[s]:
                lost = edge.draw_loss()  # drawn even during an outage, so the stream does not shift
                if lost or any(o.covers(s, edge.receiver, t) for o in self.spec.outages):
                    self.lost[s] += 1
                else:
                    if s not in payloads:
                        payloads[s] = W[s].copy()
                    edge.in_flight.append((now + edge.lag, payloads[s]))
            while edge.in_flight and edge.in_flight[0][0] <= now:
                self.last[edge.receiver, s] = edge.in_flight.popleft()[1]
                self.delivered[s] += 1
                changed.add(edge.receiver)
        changed = sorted(changed)
        self.W_sum[changed] = self._sums(changed)
        return changed

    def _sums(self, receivers) -> np.ndarray:
        return np.array([self.sums.row(r, self.last[r]) for r in receivers]).reshape(-1, self.values)

    def counters(self, names: list[str]) -> dict:
        """Per AUH ``broadcasts``, ``delivered``, ``lost``, ``values_sent`` and their totals (JSON-safe)."""
        per = {name: {"broadcasts": int(self.broadcasts[i]), "delivered": int(self.delivered[i]),
                      "lost": int(self.lost[i]), "values_sent": int(self.values_sent[i])}
               for i, name in enumerate(names)}
        totals = {key: sum(p[key] for p in per.values()) for key in ("broadcasts", "delivered", "lost", "values_sent")}
        return {"agents": per, "totals": {**totals, "in_flight": self.in_flight}}


class NetworkExchange(Function):
    """The weight exchange over a non-ideal network, as a function of the master (issue 11).

    Input ports ``in[k]`` (AUH ``k``'s published weights, gated by its broadcast counter)
    and output ports ``out[i] = sum_k a_ik W_last_ik``, the neighbour sum over the weights
    receiver ``i`` last received (:class:`Channel`). The changed inputs of a calculation
    are the broadcasts of that exchange instant. A delayed message changes its receiver's
    sum when it arrives, so the master calls :meth:`calculate` at every exchange instant;
    with nothing sent and nothing arriving it returns ``()``.

    The channel is made at the first calculation, from the weights read then (the master
    reads every input at its first exchange): what a receiver holds for a neighbour
    before its first message arrives (docs/deviations.md D39), as in the run without FMI.

    Parameters
    ----------
    name : str
        The function's name.
    spec : NetworkSpec or None
        The ``[network]`` table (None: ideal, for tests; the formation uses
        :class:`~orchestrator.master.functions.AdjacencySum` then).
    adjacency : numpy.ndarray
        ``A[i, k] > 0`` if AUH ``i`` receives from AUH ``k``, shape ``(n, n)``.
    dimension : int
        Values per AUH (``6 q``).
    exchange_period : float
        Time between exchanges (s).
    start_time : float
        Time of exchange 0 (s).
    period : int
        Macro steps per exchange.
    """

    def __init__(self, name: str, spec: NetworkSpec | None, adjacency, dimension: int, exchange_period: float,
                 start_time: float, period: int = 1):
        A = np.array(adjacency, dtype=float)
        n = len(A)
        super().__init__(name, {f"in[{k}]": dimension for k in range(n)}, {f"out[{i}]": dimension for i in range(n)},
                         period)
        self.spec, self.adjacency = spec, A
        self.exchange_period, self.start_time = exchange_period, start_time
        self.X = self._rows("X", list(self.inputs))  # the input ports are its rows: no copy into the channel
        self._index = {f"in[{k}]": k for k in range(n)}
        self.channel: Channel | None = None

    def calculate(self, t, changed=None):
        first = self.channel is None
        if first:
            self.channel = Channel(self.spec, self.adjacency, self.exchange_period, self.start_time, self.X)
        sent = None
        if changed is not None:
            sent = np.zeros(len(self.X), dtype=bool)
            sent[[self._index[port] for port in changed]] = True
        receivers = self.channel.step(t, self.X, sent)
        if first:  # every receiver starts from the sum over the t0 weights, as in the run without FMI
            receivers = range(len(self.X))
        W_sum = self.channel.W_sum
        for i in receivers:
            self.buffers[f"out[{i}]"][:] = W_sum[i]
        return {f"out[{i}]" for i in receivers}


def consensus_error(W: np.ndarray) -> float:
    """``max_i ||W_i - mean_j W_j||_F / ||mean_j W_j||_F`` over the AUHs (axis 0 of ``W``).

    0 when all AUHs hold the same weights (zero included); ``inf`` when they differ and
    their mean is zero.
    """
    W = np.asarray(W, dtype=float).reshape(len(W), -1)
    peak = float(np.abs(W).max()) if W.size else 0.0
    if not 1e-100 < peak < 1e100 and 0.0 < peak < math.inf:  # the ratio does not depend on the scale,
        W = W / peak  # the squares below do: they would overflow to inf or underflow to 0
    mean = W.mean(axis=0)
    deviation = W - mean
    # the squared norms of all rows in one call (a row's norm at a time cost twice as much at 16 x 1,200)
    spread, scale = math.sqrt(np.einsum("ij,ij->i", deviation, deviation).max()), math.sqrt(mean @ mean)
    if scale == 0.0:
        return 0.0 if spread == 0.0 else math.inf
    return spread / scale


class CommunicationMonitor:
    """Observer of the weight exchange: broadcasts per AUH and the consensus error over time.

    At every exchange instant it reads each controller's broadcast counter, as the master
    does before its exchange, and counts the instants at which it moved: the broadcasts the
    master transferred. At the output interval it reads the published weights (``W_hat``
    outputs: ``W_b`` with triggering, ``W_bar`` in experience mode) and records
    :func:`consensus_error` of them with the counters; the error is computed by :meth:`complete`,
    which an execution may call later (``Execution.add_observer``) and :attr:`rows` and
    :attr:`max_after_tf` call first.

    Parameters
    ----------
    names : list of str
        The AUHs.
    weights : list of RealBlock
        Each controller's ``W_hat`` outputs.
    counters : list of callable or None
        Each controller's broadcast counter reader ``read(t) -> int`` (None: the FMU has
        none, every exchange instant is a broadcast).
    exchange_every, output_every, steps : int
        Steps per exchange, per output row, and of the run (no exchange at the last instant).
    t_f : float
        The consensus error is maximised over ``t > t_f`` (s).
    """

    def __init__(self, names, weights, counters, exchange_every: int, output_every: int, steps: int, t_f: float):
        self.names, self.weights, self.counters = list(names), list(weights), list(counters)
        self.exchange_every, self.output_every, self.steps, self.t_f = exchange_every, output_every, steps, t_f
        self.seen = [None] * len(self.names)
        self.broadcasts = np.zeros(len(self.names), dtype=np.int64)
        self._rows = []  # (t, consensus error, broadcasts per AUH)
        self._max_after_tf = None
        self.last_W = None
        self.pending = None  # a sample read and not reduced yet: (t, W, broadcasts per AUH)

    def observe(self, k: int, t: float) -> None:
        if k % self.exchange_every == 0 and k < self.steps:
            for i, read in enumerate(self.counters):
                count = read(t) if read is not None else k
                if count != self.seen[i]:
                    self.broadcasts[i] += 1
                    self.seen[i] = count
        if k % self.output_every == 0 or k == self.steps:
            self.sample(t)

    def sample(self, t: float) -> None:
        """Read the published weights and the broadcast counts at ``t`` (after completing the sample
        before); :meth:`complete` records their consensus error."""
        self.complete()
        self.last_W = np.array([block.get(t) for block in self.weights])
        self.pending = (t, self.last_W, self.broadcasts.tolist())

    def complete(self) -> bool:
        """Record the consensus error of the sample read last, if it is not recorded yet; True if it was not."""
        if self.pending is None:
            return False
        t, W, counts = self.pending
        self.pending = None
        error = consensus_error(W)
        self._rows.append((t, error, counts))
        if t > self.t_f and (self._max_after_tf is None or error > self._max_after_tf):
            self._max_after_tf = error
        return True

    @property
    def rows(self) -> list[tuple]:
        """``(t, consensus error, broadcasts per AUH)`` per sample."""
        self.complete()
        return self._rows

    @property
    def max_after_tf(self) -> float | None:
        """The largest consensus error of the samples after ``t_f`` (None before any)."""
        self.complete()
        return self._max_after_tf

    def write(self, path) -> None:
        """``communication.csv``: time (s), consensus_error (1), broadcasts per AUH (so far)."""
        lines = [",".join(["time", "consensus_error"] + [f"{n}.broadcasts" for n in self.names])]
        lines += [",".join([repr(float(t)), repr(float(e))] + [str(c) for c in counts]) for t, e, counts in self.rows]
        atomic_write_text(path, "\n".join(lines) + "\n")


def network_summary(names, monitor: CommunicationMonitor, channel: Channel | None, adjacency: np.ndarray,
                    values: int, W_bar: np.ndarray | None) -> dict:
    """The ``network`` object of summary.json (see docs/scenarios.md).

    Parameters
    ----------
    names : list of str
        The AUHs.
    monitor : CommunicationMonitor
        The run's observer (broadcasts transferred, consensus error after ``t_f``).
    channel : Channel or None
        The non-ideal network's channel (delivered, lost, in flight); None: an ideal
        network, every broadcast reaches every neighbour at once.
    adjacency : numpy.ndarray
        ``A[i, k] > 0`` if ``i`` receives from ``k``.
    values : int
        Values per broadcast (``6 q``).
    W_bar : numpy.ndarray or None
        The experience weights per AUH at the end of the run, if every AUH has them.
    """
    if channel is not None:
        out = channel.counters(names)
    else:
        degree = np.count_nonzero(np.asarray(adjacency) > 0, axis=0)
        b = monitor.broadcasts
        per = {n: {"broadcasts": int(b[i]), "delivered": int(b[i] * degree[i]), "lost": 0,
                   "values_sent": int(b[i] * values)} for i, n in enumerate(names)}
        totals = {key: sum(p[key] for p in per.values()) for key in ("broadcasts", "delivered", "lost", "values_sent")}
        out = {"agents": per, "totals": {**totals, "in_flight": 0}}
    return {"ideal": channel is None, **out,
            "consensus_error": _json_number(monitor.max_after_tf),
            "consensus_error_experience": _json_number(consensus_error(W_bar)) if W_bar is not None else None}


def _json_number(value):
    return None if value is None or not math.isfinite(value) else float(value)
