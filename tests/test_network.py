"""The channel model (issue 11): the [network] table, the seeded per-edge channel, the consensus error."""

import copy
import math
import re
import tomllib

import numpy as np
import pytest
import tomlw
from numpy.testing import assert_allclose

from conftest import ROOT
from orchestrator.cli import main
from orchestrator.formation.direct import run_direct
from orchestrator.formation.network import (Channel, CommunicationMonitor, GilbertElliott, NetworkExchange,
                                           consensus_error, require_ideal)
from orchestrator.campaigns.campaign import metrics
from orchestrator.master.recorder import read_table
from orchestrator.outputs.communication import Point, breaking_point, point
from orchestrator.outputs.plots import broadcast_instants, plot_run
from orchestrator.runner import run_scenario
from orchestrator.formation.scenario import ScenarioError, load_scenario, parse_scenario

PAPER = ROOT / "scenarios" / "paper_lozenge.toml"
RAW = tomllib.loads(PAPER.read_text())
NAMES = ["auh1", "auh2", "auh3", "auh4"]  # the paper's 4-cycle: 1-2, 1-3, 2-4, 3-4
T = 0.01  # the paper's exchange period


def scenario(network=None, exchange_period=T, graph=None):
    raw = copy.deepcopy(RAW)
    raw["simulation"]["exchange_period"] = exchange_period
    if network is not None:
        raw["network"] = network
    if graph is not None:
        raw["graph"] = graph
    return parse_scenario(raw, PAPER)


def channel(network=None, values=3, W0=None, **kwargs):
    sc = scenario(network, **kwargs)
    W0 = np.zeros((len(NAMES), values)) if W0 is None else W0
    return Channel(sc.network, sc.adjacency, sc.exchange_period, sc.start_time, W0), sc


def labelled(n, values=3):
    """Weights that say who sent them and when: W[s] = 1000 s + n (+ the value index / 10)."""
    return 1000.0 * np.arange(len(NAMES))[:, None] + n + 0.1 * np.arange(values)[None, :]


def sender_of(value):
    return int(value // 1000)


def sent_at(value):
    return round(value % 1000)


DIRECTED = {"kind": "directed", "adjacency": [[0, 1, 0, 0], [0, 0, 0, 1], [1, 0, 0, 0], [0, 0, 1, 0]]}  # 2->1->3->4->2


# -- the ideal network ----------------------------------------------------------------------


def test_no_network_table_is_an_ideal_network():
    assert scenario().network is None


def test_ideal_network_reproduces_A_at_W_bit_for_bit():
    rng = np.random.default_rng(5)
    ch, sc = channel(values=1200, W0=rng.normal(size=(4, 1200)))
    for n in range(20):
        W = rng.normal(size=(4, 1200)) * 10.0 ** rng.integers(-8, 3)
        np.testing.assert_array_equal(ch.exchange(n * T, W), sc.adjacency @ W)
    assert ch.counters(NAMES)["totals"] == {"broadcasts": 80, "delivered": 160, "lost": 0, "values_sent": 96000,
                                            "in_flight": 0}


def test_ideal_network_with_triggering_sums_the_last_broadcasts():
    rng = np.random.default_rng(6)
    ch, sc = channel(values=50)
    held = np.zeros((4, 50))
    for n in range(30):
        W = rng.normal(size=(4, 50))
        sent = rng.random(4) < 0.3
        held[sent] = W[sent]
        np.testing.assert_array_equal(ch.exchange(n * T, W, sent), sc.adjacency @ held)


def test_lossless_network_table_equals_A_at_W_to_rounding():
    rng = np.random.default_rng(7)
    ch, sc = channel({"seed": 3}, values=1200)
    for n in range(10):
        W = rng.normal(size=(4, 1200))
        assert_allclose(ch.exchange(n * T, W), sc.adjacency @ W, rtol=1e-14, atol=1e-14)


# -- delivery, loss, delay, outages ----------------------------------------------------------


def replay(ch, exchanges, values=3):
    """Run ``exchanges`` exchanges of labelled weights; per exchange, what every receiver holds."""
    seen = []
    for n in range(exchanges):
        ch.exchange(n * T, labelled(n, values))
        seen.append(ch.last[:, :, 0].copy())
    return np.array(seen)  # (exchange, receiver, sender)


def independent_last(edges, exchanges, lost_at, lag=0):
    """What each receiver should hold, from an independent list of lost broadcasts per edge."""
    expected = np.zeros((exchanges, 4, 4))
    for s, r in edges:
        held = 0.0
        for n in range(exchanges):
            if n - lag >= 0 and not lost_at(s, r, n - lag):
                held = 1000.0 * s + (n - lag)
            expected[n, r, s] = held
    return expected


def stream(seed, s, r):
    """The documented stream of edge s -> r (docs/scenarios.md), built here independently of the module."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(s, r))))


EDGES = [(0, 1), (1, 0), (0, 2), (2, 0), (1, 3), (3, 1), (2, 3), (3, 2)]


@pytest.mark.parametrize("seed, loss", [(0, 0.3), (11, 0.3), (12345, 0.05), (7, 0.9)])
def test_bernoulli_delivery_sequence_matches_an_independent_draw(seed, loss):
    N = 400
    ch, _ = channel({"seed": seed, "loss": loss})
    seen = replay(ch, N)
    draws = {e: stream(seed, *e).random(N) for e in EDGES}
    expected = independent_last(EDGES, N, lambda s, r, n: draws[(s, r)][n] < loss)
    for s, r in EDGES:
        np.testing.assert_array_equal(seen[:, r, s], expected[:, r, s], err_msg=f"edge {s}->{r}")
    lost = sum(int(np.sum(draws[e] < loss)) for e in EDGES)
    totals = ch.counters(NAMES)["totals"]
    assert totals["lost"] == lost and totals["delivered"] == 8 * N - lost


def independent_gilbert_elliott(seed, s, r, N, p_bad, p_good, loss_good, loss_bad):
    rng = stream(seed, s, r)
    bad, out = False, []
    for _ in range(N):
        u, v = rng.random(), rng.random()
        bad = (u >= p_good) if bad else (u < p_bad)
        out.append(v < (loss_bad if bad else loss_good))
    return out


@pytest.mark.parametrize("p_bad, p_good, loss_good, loss_bad", [(0.05, 0.2, 0.02, 0.8), (0.3, 0.3, 0.0, 1.0)])
def test_gilbert_elliott_sequence_matches_an_independent_draw(p_bad, p_good, loss_good, loss_bad):
    N, seed = 300, 21
    burst = {"p_bad": p_bad, "p_good": p_good, "loss_good": loss_good, "loss_bad": loss_bad}
    ch, _ = channel({"seed": seed, "burst": burst})
    seen = replay(ch, N)
    lost = {e: independent_gilbert_elliott(seed, *e, N, p_bad, p_good, loss_good, loss_bad) for e in EDGES}
    expected = independent_last(EDGES, N, lambda s, r, n: lost[(s, r)][n])
    np.testing.assert_array_equal(seen, expected)


@pytest.mark.parametrize(
    "p_bad, p_good, loss_good, loss_bad",
    [(0.05, 0.2, 0.02, 0.8), (0.01, 0.09, 0.0, 1.0), (0.2, 0.6, 0.1, 0.5)],
)
def test_gilbert_elliott_stationary_loss_rate(p_bad, p_good, loss_good, loss_bad):
    N = 25000
    ch, _ = channel({"seed": 99, "burst": {"p_bad": p_bad, "p_good": p_good, "loss_good": loss_good,
                                          "loss_bad": loss_bad}}, values=1)
    W = np.zeros((4, 1))
    for n in range(N):
        ch.exchange(n * T, W)
    rate = ch.lost.sum() / (8 * N)
    analytic = (p_good * loss_good + p_bad * loss_bad) / (p_bad + p_good)  # by hand, the stationary weighting
    assert GilbertElliott(p_bad, p_good, loss_good, loss_bad).stationary_loss == pytest.approx(analytic, rel=1e-12)
    # 8 N correlated draws: the state's correlation time is 1 / (p_bad + p_good) broadcasts
    sigma = math.sqrt(analytic * (1 - analytic) / (8 * N) * (1 + 2 / (p_bad + p_good)))
    assert abs(rate - analytic) < 5 * sigma, (rate, analytic, sigma)


@pytest.mark.parametrize("periods", [0, 1, 3, 10])
def test_delay_of_k_periods_delivers_exactly_k_exchanges_later(periods):
    N = 40
    ch, _ = channel({"delay": periods * 0.02}, exchange_period=0.02)
    seen = []
    for n in range(N):
        ch.exchange(n * 0.02, labelled(n))
        seen.append(ch.last[:, :, 0].copy())
    expected = independent_last(EDGES, N, lambda s, r, n: False, lag=periods)
    np.testing.assert_array_equal(np.array(seen), expected)
    assert ch.counters(NAMES)["totals"]["in_flight"] == 8 * periods


def test_per_link_delay_and_loss_override_the_default():
    N = 30
    ch, _ = channel({"delay": 0.01, "links": [{"edge": ["auh1", "auh2"], "delay": 0.05, "loss": 0.0},
                                              {"edge": ["auh3", "auh4"], "loss": 1.0}]})
    seen = replay(ch, N)
    lag = {e: 5 if e in ((0, 1), (1, 0)) else 1 for e in EDGES}
    for s, r in EDGES:
        dead = (s, r) in ((2, 3), (3, 2))
        expected = independent_last([(s, r)], N, lambda *_: dead, lag=lag[(s, r)])
        np.testing.assert_array_equal(seen[:, r, s], expected[:, r, s], err_msg=f"{s}->{r}")


@pytest.mark.parametrize(
    "outage, down",
    [
        ({"edge": ["auh1", "auh2"], "start": 0.1, "stop": 0.25}, {(0, 1), (1, 0)}),  # undirected: both ways
        ({"agent": "auh4", "start": 0.0, "stop": 0.05}, {(3, 1), (3, 2)}),  # an AUH silent: what it sends
        ({"edge": ["auh2", "auh4"], "start": 0.3, "stop": 10.0}, {(1, 3), (3, 1)}),
    ],
)
def test_outage_intervals_are_honoured(outage, down):
    N, seed, loss = 40, 4, 0.2
    with_outage = replay(channel({"seed": seed, "loss": loss, "outages": [outage]})[0], N)
    draws = {e: stream(seed, *e).random(N) for e in EDGES}

    def lost(s, r, n):
        return draws[(s, r)][n] < loss or ((s, r) in down and outage["start"] <= n * T < outage["stop"] - 1e-12)

    np.testing.assert_array_equal(with_outage, independent_last(EDGES, N, lost))
    # the outage changed nothing else: every other edge as without it, draw for draw
    without = replay(channel({"seed": seed, "loss": loss})[0], N)
    for s, r in set(EDGES) - down:
        np.testing.assert_array_equal(with_outage[:, r, s], without[:, r, s])


def test_directed_graph_links_and_outages_are_one_way():
    N = 20
    outage = {"edge": ["auh2", "auh1"], "start": 0.0, "stop": 0.1}
    ch, sc = channel({"outages": [outage]}, graph=DIRECTED)
    seen = replay(ch, N)
    edges = [(1, 0), (0, 2), (2, 3), (3, 1)]  # A[r, s] > 0
    expected = independent_last(edges, N, lambda s, r, n: (s, r) == (1, 0) and n * T < 0.1 - 1e-12)
    np.testing.assert_array_equal(seen, expected)
    with pytest.raises(ScenarioError, match=r"network.links\[0\].edge: .*auh1 does not send to auh2"):
        scenario({"links": [{"edge": ["auh1", "auh2"], "delay": 0.01}]}, graph=DIRECTED)


def test_same_seed_same_bytes_and_another_seed_other_draws():
    runs = []
    for seed in (8, 8, 9):
        ch, _ = channel({"seed": seed, "loss": 0.3, "delay": 0.02}, values=20)
        out = b"".join(ch.exchange(n * T, labelled(n, 20)).tobytes() for n in range(200))
        runs.append((out, ch.counters(NAMES)))
    assert runs[0] == runs[1]
    assert runs[0][0] != runs[2][0]


def test_counters_balance():
    ch, _ = channel({"seed": 1, "loss": 0.25, "delay": 0.03}, values=7)
    rng = np.random.default_rng(2)
    for n in range(500):
        ch.exchange(n * T, labelled(n, 7), rng.random(4) < 0.5)
    c = ch.counters(NAMES)
    for i, name in enumerate(NAMES):
        a = c["agents"][name]
        assert a["values_sent"] == 7 * a["broadcasts"]
    t = c["totals"]
    assert t["delivered"] + t["lost"] + t["in_flight"] == sum(2 * c["agents"][n]["broadcasts"] for n in NAMES)


# -- the consensus error ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "W, expected",
    [
        ([[1.0, 0.0], [3.0, 0.0]], 0.5),  # mean (2, 0); both 1 away: 1 / 2
        ([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]], 0.0),
        ([[3.0, 4.0], [0.0, 0.0], [0.0, 0.0]], 2.0),  # mean (1, 4/3), |.| = 5/3; auh1 is (2, 8/3) away: 10/3
        ([[0.0, 0.0], [0.0, 0.0]], 0.0),
        ([[1.0, 0.0], [-1.0, 0.0]], math.inf),  # the mean is zero, the weights are not
        ([[1e200, 0.0], [3e200, 0.0]], 0.5),  # squares beyond float64: the norms that scale
        ([[1e-200, 0.0], [3e-200, 0.0]], 0.5),  # squares below the smallest float64
    ],
)
def test_consensus_error_against_a_hand_computation(W, expected):
    assert consensus_error(np.array(W)) == pytest.approx(expected, rel=1e-14)


def test_consensus_error_equals_the_definition_on_a_formation_s_weights():
    """16 AUHs of 6 x 200 weights: the largest distance from the mean over the mean's norm, each norm a
    correctly rounded sum of squares (math.fsum) taken one AUH at a time."""
    W = np.random.default_rng(12).normal(1.0, 0.3, size=(16, 6, 200))
    mean = [math.fsum(W[:, j, k]) / 16 for j in range(6) for k in range(200)]
    rows = W.reshape(16, -1)
    spread = max(math.sqrt(math.fsum((x - m) ** 2 for x, m in zip(row, mean))) for row in rows)
    assert consensus_error(W) == pytest.approx(spread / math.sqrt(math.fsum(m * m for m in mean)), rel=1e-13)


def test_consensus_error_takes_matrices_per_agent():
    W = np.zeros((2, 6, 200))
    W[0, 1, 3], W[1, 1, 3] = 2.0, 4.0
    assert consensus_error(W) == pytest.approx(1.0 / 3.0, rel=1e-14)


def test_the_communication_monitor_reduces_a_sample_when_completed_from_the_weights_of_its_step():
    """A sample reads the weights at its step; ``complete`` (D71: an execution may call it later)
    records their consensus error, as do the next sample and reading ``rows`` or ``max_after_tf``.
    Two AUHs, a broadcast counter each, exchange every step, a sample every 2 steps, t_f = 0.5 s."""
    W = [np.array([1.0, 1.0]), np.array([1.0, 3.0])]
    counts = [0, 0]
    blocks = [type("Block", (), {"get": lambda self, t, i=i: W[i].copy()})() for i in range(2)]
    readers = [lambda t, i=i: counts[i] for i in range(2)]
    monitor = CommunicationMonitor(["a", "b"], blocks, readers, 1, 2, 10, 0.5)
    first = consensus_error(np.array(W))
    monitor.observe(0, 0.0)
    W[1][:] = [1.0, 1.0]  # the next step's weights: not the sample's
    assert monitor.pending is not None and monitor.complete() and not monitor.complete()
    counts[1] = 1
    monitor.observe(1, 0.5)
    monitor.observe(2, 1.0)  # consensus: error 0 after t_f
    assert monitor.rows == [(0.0, first, [1, 1]), (1.0, 0.0, [1, 2])] and monitor.pending is None
    W[0][:] = [2.0, 2.0]
    monitor.observe(3, 1.5)
    monitor.observe(4, 2.0)
    assert monitor.max_after_tf == pytest.approx(consensus_error(np.array([[2.0, 2.0], [1.0, 1.0]])), rel=1e-15)
    assert len(monitor.rows) == 3 and monitor.pending is None


# -- validation -------------------------------------------------------------------------------

LINK = {"edge": ["auh1", "auh2"]}
CASES = [
    ("not a table", 3, r"network: must be a table"),
    ("unknown key", {"los": 0.3}, r"network.los: unknown key; did you mean 'loss'\? \(known keys here: .*loss"),
    ("seed not whole", {"seed": 1.5}, r"network.seed: expected a whole number >= 0, got 1.5"),
    ("seed negative", {"seed": -1}, r"network.seed: expected a whole number >= 0"),
    ("seed a string", {"seed": "abc"}, r"network.seed: expected a whole number"),
    ("negative delay", {"delay": -0.1}, r"network.delay: must be >= 0 s"),
    ("delay off the grid", {"delay": 0.015}, r"network.delay: 0.015 s is not a whole number of exchange periods"),
    ("delay a string", {"delay": "long"}, r"network.delay: expected a number"),
    ("loss above 1", {"loss": 1.5}, r"network.loss: is a probability, must lie in \[0, 1\], got 1.5"),
    ("loss negative", {"loss": -0.1}, r"network.loss: is a probability"),
    ("loss not finite", {"loss": float("nan")}, r"network.loss: must be finite"),
    ("loss and burst", {"loss": 0.1, "burst": {"p_bad": 0.1, "p_good": 0.5}}, r"network.burst: give either loss"),
    ("burst without p_good", {"burst": {"p_bad": 0.1}}, r"network.burst.p_good: is required"),
    ("burst p_bad above 1", {"burst": {"p_bad": 2.0, "p_good": 0.5}}, r"network.burst.p_bad: is a probability"),
    ("burst stuck", {"burst": {"p_bad": 0.0, "p_good": 0.0}}, r"network.burst.p_good: p_bad \+ p_good must be > 0"),
    ("burst loss_bad negative", {"burst": {"p_bad": 0.1, "p_good": 0.5, "loss_bad": -1.0}},
     r"network.burst.loss_bad: is a probability"),
    ("burst unknown key", {"burst": {"p_bad": 0.1, "p_good": 0.5, "p_ugly": 0.1}}, r"network.burst.p_ugly: unknown key"),
    ("links not an array", {"links": {"edge": ["auh1", "auh2"]}}, r"network.links: expected an array"),
    ("link without edge", {"links": [{"delay": 0.01}]}, r"network.links\[0\].edge: is required"),
    ("link edge of one name", {"links": [{"edge": ["auh1"]}]}, r"network.links\[0\].edge: expected \[sender, receiver\]"),
    ("link unknown agent", {"links": [{"edge": ["auh1", "auh9"]}]}, r"network.links\[0\].edge: 'auh9' is not an agent name"),
    ("link not in the graph", {"links": [{"edge": ["auh1", "auh4"]}]},
     r"network.links\[0\].edge: .*auh1 does not send to auh4 in the graph"),
    ("link self-loop", {"links": [{"edge": ["auh2", "auh2"]}]}, r"network.links\[0\].edge: .*does not send to itself"),
    ("link listed twice", {"links": [LINK, {"edge": ["auh2", "auh1"]}]}, r"network.links\[1\].edge: .*listed twice"),
    ("link delay off the grid", {"links": [{**LINK, "delay": 0.005}]}, r"network.links\[0\].delay: 0.005 s is not a whole"),
    ("link loss above 1", {"links": [{**LINK, "loss": 3.0}]}, r"network.links\[0\].loss: is a probability"),
    ("link unknown key", {"links": [{**LINK, "latency": 0.1}]}, r"network.links\[0\].latency: unknown key"),
    ("outage with edge and agent", {"outages": [{**LINK, "agent": "auh1", "start": 1.0, "stop": 2.0}]},
     r"network.outages\[0\].edge: give exactly one of edge"),
    ("outage with neither", {"outages": [{"start": 1.0, "stop": 2.0}]}, r"network.outages\[0\].edge: give exactly one"),
    ("outage unknown agent", {"outages": [{"agent": "auh7", "start": 1.0, "stop": 2.0}]},
     r"network.outages\[0\].agent: 'auh7' is not an agent name"),
    ("outage stop before start", {"outages": [{**LINK, "start": 5.0, "stop": 5.0}]},
     r"network.outages\[0\].stop: must exceed start = 5 s"),
    ("outage without start", {"outages": [{**LINK, "stop": 5.0}]}, r"network.outages\[0\].start: is required"),
    ("outage unknown key", {"outages": [{**LINK, "start": 1.0, "stop": 2.0, "until": 3}]},
     r"network.outages\[0\].until: unknown key"),
    ("outage edge not in the graph", {"outages": [{"edge": ["auh2", "auh3"], "start": 1.0, "stop": 2.0}]},
     r"network.outages\[0\].edge: .*auh2 does not send to auh3"),
]


@pytest.mark.parametrize("what, network, message", CASES, ids=[c[0] for c in CASES])
def test_every_network_field_is_validated_by_name(what, network, message):
    with pytest.raises(ScenarioError) as err:
        scenario(network)
    assert re.search(message, str(err.value)), str(err.value)
    assert str(err.value).startswith(str(PAPER))


@pytest.mark.parametrize("what, network, message", [c for c in CASES if c[0] in ("loss above 1", "link not in the graph")])
def test_network_errors_exit_2_from_the_command_line(tmp_path, capsys, what, network, message):
    raw = copy.deepcopy(RAW)
    raw["network"] = network
    path = tmp_path / "scenario.toml"
    path.write_text(tomlw.dumps(raw))
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("auh-formation: error: ") and re.search(message, err) and "Traceback" not in err


def test_hosts_without_a_channel_refuse_a_non_ideal_network_by_name():
    require_ideal(scenario(), "this host")  # an ideal network passes
    with pytest.raises(ScenarioError, match=r"paper_lozenge.toml: network: this host cannot model a non-ideal network.*auh-formation run"):
        require_ideal(scenario({"loss": 0.3}), "this host")


def two_auh(network, stop_time=2.0):
    raw = tomllib.loads((ROOT / "scenarios" / "two_auh.toml").read_text())
    raw["simulation"]["stop_time"] = stop_time
    if network is not None:
        raw["network"] = network
    return parse_scenario(raw, ROOT / "scenarios" / "two_auh.toml")


@pytest.mark.parametrize(
    "network, same_as_ideal",
    [({"seed": 1}, True), ({"seed": 1, "loss": 0.3, "delay": 0.05}, False), ({"loss": 1.0}, False)],
)
def test_the_direct_run_goes_through_the_channel(network, same_as_ideal):
    ideal = run_direct(two_auh(None))
    run = run_direct(two_auh(network))
    W = np.array([c.W_hat for c in run.controllers])
    W_ideal = np.array([c.W_hat for c in ideal.controllers])
    if same_as_ideal:  # a lossless, undelayed channel: the ideal exchange to rounding
        assert_allclose(W, W_ideal, rtol=1e-9, atol=1e-15)
        assert_allclose(run.states, ideal.states, rtol=1e-12, atol=1e-12)
    else:
        assert np.abs(W - W_ideal).max() > 1e-6 * np.abs(W_ideal).max()
    c = run.channel.counters(["port", "starboard"])["totals"]
    assert c["broadcasts"] == 2 * run.steps  # one per AUH per exchange, no triggering
    assert c["delivered"] + c["lost"] + c["in_flight"] == c["broadcasts"]  # one neighbour each
    if network.get("loss") == 1.0:
        assert c["delivered"] == 0
        np.testing.assert_array_equal(run.channel.W_sum, 0.0)  # only the t0 weights, zero, were ever held


def test_the_lossy_scenario_describes_what_it_says():
    net = load_scenario(ROOT / "scenarios" / "lossy_network.toml").network
    assert (net.default.loss, net.default.delay, net.default.burst) == (0.3, 0.1, None)
    (outage,) = net.outages
    assert outage.stop - outage.start == 20.0 and outage.pairs == {(0, 1), (1, 0)}


@pytest.mark.scenario
def test_lossy_scenario_still_tracks_and_loses_what_it_says():
    run = run_direct(ROOT / "scenarios" / "lossy_network.toml")
    assert run.maxima.max_after_tf.max() < 0.03
    t = run.channel.counters(NAMES)["totals"]
    sent = t["delivered"] + t["lost"] + t["in_flight"]
    # 30 % Bernoulli on every message, plus the 70 % that would have passed over auh1-auh2 for
    # 20 s = 2,000 exchanges, both ways: 0.3 + 0.7 * 4000 / sent
    expected = 0.3 + 0.7 * 4000 / sent
    sigma = math.sqrt(0.3 * 0.7 / sent)
    assert abs(t["lost"] / sent - expected) < 5 * sigma


# -- the channel as a function of the master (phase 2) ------------------------------------


def test_network_exchange_delivers_delayed_messages_without_a_broadcast():
    """delay = 2 periods, no loss; hand computation of which receivers change when, on the 4-cycle."""
    sc = scenario({"delay": 2 * T})
    f = NetworkExchange("x", sc.network, sc.adjacency, 3, T, 0.0)
    A = sc.adjacency

    def send(n, W, changed):
        f.X[...] = W
        return f.calculate(n * T, changed)

    W0, W1 = labelled(0), labelled(1)
    assert send(0, W0, {"in[0]", "in[1]", "in[2]", "in[3]"}) == {f"out[{i}]" for i in range(4)}  # the t0 sums
    assert_allclose([f.port(f"out[{i}]") for i in range(4)], A @ W0, rtol=0, atol=0)
    assert send(1, W1, {"in[0]"}) == set()  # auh1's message is in flight for two periods
    assert send(2, W1, set()) == {f"out[{i}]" for i in range(4)}  # the t0 broadcasts arrive (same values)
    assert send(3, W1, set()) == {"out[1]", "out[2]"}  # auh1's t1 message reaches auh2 and auh3
    held = W0.copy()
    held[0] = W1[0]  # auh2 and auh3 now hold auh1's t1 weights, the others' t0 weights
    for i in (1, 2):
        assert_allclose(f.port(f"out[{i}]"), A[i] @ held, rtol=0, atol=0)
    assert not send(4, W1, set())  # nothing sent, nothing in flight: nothing written


def test_the_master_calculates_a_gated_function_when_no_input_changed():
    """The algorithm calls calculate at every due step, with an empty set when no counter moved."""
    from orchestrator.master.algorithm import FixedStepAlgorithm, _FunctionInput

    calls = []

    class Recording(NetworkExchange):
        def calculate(self, t, changed=None):
            calls.append(set(changed))
            return ()

    class Block:
        def get(self, t):
            return np.zeros(3)

    sc = scenario({"delay": T})
    f = Recording("x", sc.network, sc.adjacency, 3, T, 0.0)
    algorithm = FixedStepAlgorithm(T)
    algorithm.slaves, algorithm.incoming, algorithm.order = {}, {}, []
    counts = iter([1, 1, 2, 2])
    algorithm.functions = [(f, [_FunctionInput(Block(), f.port("in[0]"), "in[0]", lambda t: next(counts))], [], True)]
    for k in range(4):
        algorithm.step(k)
    assert calls == [{"in[0]"}, set(), {"in[0]"}, set()]


def lossy_case(stop_time, trigger):
    raw = tomllib.loads((ROOT / "scenarios" / "lossy_network.toml").read_text())
    raw["simulation"]["stop_time"] = stop_time
    raw["network"]["outages"][0].update(start=0.2, stop=0.4)  # the outage inside the short run
    raw["controller"]["parameters"].update(trigger)
    return raw


def two_auh_case(stop_time, trigger, network):
    raw = tomllib.loads((ROOT / "scenarios" / "two_auh.toml").read_text())
    raw["simulation"]["stop_time"] = stop_time
    raw["simulation"]["algorithm"] = "gauss-seidel"
    raw["controller"]["parameters"].update(trigger, t_f=0.5, beta_inf=3.0)  # a funnel this short needs room
    raw["learning"] = {"mode": "learn_then_experience", "window": [0.5, 1.2]}
    if network is not None:
        raw["network"] = network
    return raw


TRIGGER = {"trigger_abs": 1e-4, "trigger_rel": 0.05, "min_interval": 0.05}


@pytest.mark.scenario
@pytest.mark.parametrize(
    "raw, switched",
    [
        (lossy_case(0.6, {}), False),
        (lossy_case(0.6, TRIGGER), False),
        (two_auh_case(1.5, {}, {"seed": 3, "loss": 0.4, "delay": 0.03}), True),
        (two_auh_case(1.5, TRIGGER, None), True),
    ],
    ids=["lossy_network", "lossy_network-triggered", "two_auh-lossy-switch", "two_auh-ideal-triggered"],
)
def test_cosimulation_through_the_channel_equals_the_direct_run(tmp_path, raw, switched):
    path = tmp_path / "s.toml"
    path.write_text(tomlw.dumps(raw))
    cosim = run_scenario(path, tmp_path / "run")
    direct = run_direct(path, record=True)
    assert cosim.exit_code == 0, cosim.summary["error"]
    table = cosim.table()
    names = list(cosim.summary["agents"])
    for i, agent in enumerate(names):
        eta = np.column_stack([table[f"{agent}_plant.eta[{j + 1}]"] for j in range(6)])
        np.testing.assert_array_equal(eta, direct.history["eta"][:, i])  # bit for bit
    network = cosim.summary["network"]
    expected = direct.channel.counters(names)  # the direct run's own channel
    assert network["ideal"] == ("network" not in raw)
    if "network" in raw:  # the function's channel
        assert network["agents"] == expected["agents"] and network["totals"] == expected["totals"]
    else:  # the observer's count of the master's transfers against the direct run's channel
        assert {n: a["broadcasts"] for n, a in network["agents"].items()} == \
            {n: a["broadcasts"] for n, a in expected["agents"].items()}
        assert network["totals"]["delivered"] == expected["totals"]["delivered"]
    if switched:  # every AUH ends in experience mode: the consensus of W_bar, from the direct run's controllers
        W_bar = np.array([c.W_bar for c in direct.controllers])
        assert_allclose(network["consensus_error_experience"], consensus_error(W_bar), rtol=1e-12)
    else:
        assert network["consensus_error_experience"] is None and network["consensus_error"] is None  # t < t_f
    if switched and not raw["controller"]["parameters"].get("trigger_rel"):
        # without triggering the published weights are the weights in use: the direct run's history
        t = direct.history["time"]
        assert_allclose(network["consensus_error"], direct.history["consensus"][t > 0.5].max(), rtol=1e-12)
    communication = read_table(cosim.run_dir / "communication.csv")
    assert_allclose(communication["time"], direct.history["time"], atol=1e-12)
    for agent in names:
        assert communication[f"{agent}.broadcasts"][-1] == network["agents"][agent]["broadcasts"]
    if switched:
        assert cosim.run_dir / "communication.png" in plot_run(cosim.run_dir)
    row = metrics(cosim.summary)  # the campaign table's columns of the network object
    assert row["network.totals.values_sent"] == network["totals"]["values_sent"] == \
        int(direct.channel.broadcasts.sum()) * direct.controllers[0].W_hat.size
    assert row["network.consensus_error"] == network["consensus_error"]


@pytest.mark.parametrize(
    "t, counts, expected",
    [
        ([0.0, 0.1, 0.2, 0.3], [1, 1, 3, 4], [0.0, 0.2, 0.3]),  # t0 broadcast, none, two, one
        ([0.0, 0.1, 0.2], [1, 1, 1], [0.0]),  # only the t0 broadcast
        ([0.0, 0.1, 0.2], [0, 0, 2], [0.2]),  # a counter that starts at 0 (no t0 broadcast)
    ],
)
def test_broadcast_instants_are_the_rows_where_the_counter_moved(t, counts, expected):
    assert_allclose(broadcast_instants(np.array(t), np.array(counts)), expected, rtol=0, atol=0)


def _point(setting, error):
    return Point(setting, error, None, None, 0, 0, 0)


@pytest.mark.parametrize(
    "errors, expected",
    [
        ([1e-4, 2e-4, 5e-4], None),  # never reaches the bound
        ([1e-4, 0.03, 0.5], 0.6),  # the bound itself breaks (the paper asks for < 0.03)
        ([0.04, 0.01, 0.5], 0.3),  # the first in sweep order, not the largest
        ([1e-4, math.nan], 0.6),  # a run that diverged to nan breaks
    ],
)
def test_breaking_point_is_the_first_setting_at_or_above_the_bound(errors, expected):
    points = [_point(s, e) for s, e in zip((0.3, 0.6, 0.9), errors)]
    broken = breaking_point(points, 0.03)
    assert (broken.setting if broken is not None else None) == expected


def test_point_reads_the_network_object_of_a_summary():
    summary = {"agents": {"a": {"max_abs_error_after_tf": [1e-4, 3e-4, 0, 0, 0, 0]},
                          "b": {"max_abs_error_after_tf": [2e-4, 0, 0, 0, 0, 5e-4]}},
               "network": {"totals": {"values_sent": 2400, "lost": 3, "delivered": 5}, "consensus_error": 0.1,
                           "consensus_error_experience": None}}
    assert point(0.5, summary) == Point(0.5, 5e-4, 0.1, None, 2400, 3, 8)


def test_a_run_that_diverged_is_a_broken_point():
    summary = {"complete": False, "time_reached": 93.5, "error": "auh2_plant: pitch singular",
               "agents": {"a": {"max_abs_error_after_tf": [1e-4] * 6}},
               "network": {"totals": {"values_sent": 0, "lost": 8, "delivered": 0}, "consensus_error": None,
                           "consensus_error_experience": None}}
    p = point(1.0, summary)
    assert math.isinf(p.max_error) and p.failed == "stopped at t = 93.5 s: auh2_plant: pitch singular"
    assert breaking_point([_point(0.3, 1e-4), p]) is p
