"""The report's metrics against hand computations, and the Markdown rendered from them (no FMU runs)."""

import copy
import math
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import ROOT
from orchestrator.formation.scenario import load_scenario, parse_scenario, with_overrides
from orchestrator.outputs import evidence as ev
from orchestrator.outputs.report import render

PAPER = ROOT / "scenarios" / "paper_lozenge.toml"


@pytest.mark.parametrize("F, F_hat, expected", [
    ([[1.0], [-1.0], [1.0], [-1.0]], [[0.5], [-0.5], [0.5], [-0.5]], [0.5]),
    # column 0: the estimate is 0, so NRMS = 1; column 1: RMS([0, 1]) / RMS([1, 1]) = sqrt(1/2)
    ([[3.0, 1.0], [4.0, 1.0]], [[0.0, 1.0], [0.0, 0.0]], [1.0, math.sqrt(0.5)]),
    ([[2.0, -2.0]], [[2.0, -2.0]], [0.0, 0.0]),
])
def test_nrms_against_hand_values(F, F_hat, expected):
    assert_allclose(ev.nrms(np.array(F), np.array(F_hat)), expected, rtol=1e-12)


@pytest.mark.parametrize("values, expected", [
    ([[3.0], [4.0]], [math.sqrt(12.5)]),
    ([[1.0, -2.0], [-1.0, 2.0]], [1.0, 2.0]),
    (np.empty((0, 2)), [math.nan, math.nan]),
])
def test_rms_against_hand_values(values, expected):
    assert_allclose(ev.rms(np.array(values)), expected)


def test_nrms_of_no_rows_is_undefined():
    assert np.isnan(ev.nrms(np.empty((0, 6)), np.empty((0, 6)))).all()


@pytest.mark.parametrize("e, band, expected", [
    ([0.5, 0.1, 0.01, 0.02, 0.001], 0.03, 2.0),     # last sample outside at t = 1
    ([-0.5, 0.01, -0.04, 0.0, 0.0], 0.03, 3.0),     # |e| counts, the sign does not
    ([0.01, 0.01, 0.01, 0.01, 0.01], 0.03, 0.0),    # inside from the start
    ([0.01, 0.01, 0.01, 0.01, 0.05], 0.03, math.nan),  # outside at the end: never for good
    ([0.5, 0.1, 0.01, 0.002, 0.001], 0.003, 3.0),
    ([0.03, 0.0, 0.0, 0.0, 0.0], 0.03, 1.0),        # on the band is outside (|e| < band is inside)
])
def test_time_to_stay_within_against_hand_values(e, band, expected):
    assert_allclose(ev.time_to_stay_within(np.arange(5.0), np.array(e), band), expected)


@pytest.mark.parametrize("t, expected", [
    (0.0, 5.0),
    (20.0, 0.03 + 4.97 * 0.018315638888734179),  # e^-4 = 0.0183156...: 0.121 m, the "0.12 at 20 s"
    (5.0, 0.03 + 4.97 * 0.36787944117144233),     # e^-1
    (1e3, 0.03),
])
def test_ppc_width_is_the_exponential_funnel(t, expected):
    assert_allclose(ev.ppc_width([5.0], [0.03], 0.2, t), [expected], rtol=1e-12, atol=1e-15)


def _ftpf_closed_form(t):
    """beta_inf + tan(atan((beta_0 - beta_inf)^(1 - k2)) (1 - t / t_f))^(1 / (1 - k2)), k2 = 0.8, t_f = 20."""
    a = 0.2
    return 0.03 + math.tan(math.atan(4.97**a) * (1.0 - t / 20.0)) ** (1.0 / a)


@pytest.mark.parametrize("t, expected", [
    (0.0, 5.0),
    (10.0, _ftpf_closed_form(10.0)),
    (20.0, 0.03),   # beta(t_f) = beta_inf exactly
    (30.0, 0.03),
])
def test_ftpf_width_reaches_beta_inf_at_t_f(t, expected):
    assert_allclose(ev.ftpf_width([5.0], [0.03], 0.8, 20.0, t), [expected], rtol=1e-12)


@pytest.mark.parametrize("nodes, expected", [(200, 1200), (225, 1350), (1, 6)])
def test_exchanged_values_are_six_sub_networks_of_weights(nodes, expected):
    assert ev.exchanged_values(nodes) == expected


@pytest.mark.parametrize("t, expected", [
    (20.0, 0.0), (20.0 + 20.0 * math.pi, 1.0), (82.83185307179586, 1.0), (145.66370614359172, 2.0), (25.0, 5.0 / (20.0 * math.pi)),
])
def test_orbits_after_t_f(t, expected):
    assert_allclose(ev.orbits_after(t, 20.0, 20.0 * math.pi), expected, rtol=1e-12)


@pytest.mark.parametrize("nodes, dims, expected", [(225, 2, 15), (200, 2, None), (8, 3, 2), (200, 1, 200)])
def test_lattice_side(nodes, dims, expected):
    assert ev.lattice_side(nodes, dims) == expected


def test_worst_abs_takes_every_error_and_only_the_masked_rows():
    e1 = np.array([[1.0] * 6, [-0.2] * 6, [0.1] * 6])
    e2 = np.array([[9.0] * 6, [0.1, -0.3, 0.0, 0.0, 0.0, 0.0], [0.0] * 6])
    mask = np.array([False, True, True])
    assert_allclose(ev.worst_abs([e1, e2], mask), [0.2, 0.3, 0.2, 0.2, 0.2, 0.2])
    assert np.isnan(ev.worst_abs([e1, e2], np.zeros(3, bool))).all()


def _table(rows: int = 3) -> dict:
    t = np.arange(float(rows))
    table = {"time": t}
    for j in range(6):
        table[f"a_plant.eta[{j + 1}]"] = t + j
        table[f"leader.eta_d[{j + 1}]"] = 0.5 * t
        table[f"a_plant.F[{j + 1}]"] = np.array([1.0, -1.0, 1.0, -1.0, 1.0][:rows])
        table[f"a_controller.F_hat[{j + 1}]"] = np.array([0.0, 0.0, 0.5, -0.5, 1.0][:rows])
    return table


def test_tracking_error_is_eta_minus_eta_d_minus_offset():
    offset = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    e = ev.tracking_error(_table(), "a", offset)
    # eta_j - eta_d_j - offset_j = (t + j) - 0.5 t - offset_j
    expected = np.array([[0.5 * t + j - offset[j] for j in range(6)] for t in range(3)])
    assert_allclose(e, expected)


def test_nn_rows_split_the_last_orbit_of_learning_and_the_experience_phase():
    # t = 0..4, window [1, 3], period 1: last orbit (2, 3] = row 3, experience t > 3 = row 4
    (row,) = ev.nn_rows("paper", _table(5), ["a"], (1.0, 3.0), 1.0)
    assert_allclose(row.last_orbit, [0.5] * 6)   # F = -1, F_hat = -0.5
    assert_allclose(row.experience, [0.0] * 6)   # F = F_hat = 1


@pytest.mark.parametrize("walls, direct, expected", [
    ([3.0, 1.0, 2.0], [0.4, 0.6, 0.5], (2.0, 0.5)),
    ([32.86], [10.65], (32.86, 10.65)),
])
def test_table3_row_takes_medians_and_the_largest_errors(walls, direct, expected):
    summary = {"agents": {"auh1": {"max_abs_error_after_tf": [1e-4, 2e-4, 0.0, 3e-5, 0.0, 1e-5]},
                          "auh2": {"max_abs_error_after_tf": [3e-4, 0.0, 0.0, 0.0, 4e-5, 0.0]}}}
    row = ev.table3_row("adaptive", walls, direct, summary)
    assert_allclose((row.wall, row.direct, row.translation, row.rotation, row.paper), (*expected, 3e-4, 4e-5, 97.62))


@pytest.mark.parametrize("adaptive, experience, expected", [((32.86, 10.65), (17.22, 10.29), (17.22 / 32.86, 10.29 / 10.65)),
                                                           ((97.62, 1.0), (83.67, 2.0), (0.857099, 2.0))])
def test_experience_adaptive_ratios(adaptive, experience, expected):
    rows = {m: ev.Table3Row(m, w, d, 0.0, 0.0, ev.PAPER_TIMES[m]) for m, (w, d) in
            (("adaptive", adaptive), ("experience", experience))}
    assert_allclose((ev.ratio(rows, "wall"), ev.ratio(rows, "direct")), expected, rtol=1e-6)


@pytest.mark.parametrize("overrides, name, expected", [
    ({}, "beta_0", 5.0),                    # the scenario's [controller.parameters]
    ({}, "ppc_rate", 0.2),                  # not in the scenario: the controller's default (D18)
    ({}, "t_b", 82.83185307179586),         # the [learning] window
    ({"agents[0].controller_parameters.k2": 0.5}, "k2", 0.5),  # the agent's own wins
    ({"controller.parameters.width": 2.0}, "width", 2.0),
])
def test_controller_parameter_follows_the_scenario_then_the_default(overrides, name, expected):
    scenario = with_overrides(load_scenario(PAPER), overrides)
    assert_allclose(ev.controller_parameter(scenario, name), expected)


@pytest.mark.parametrize("name, expected", [("centre_layout", "diagonal"), ("nn_input", "x2_hat"), ("learning_signal", "z2")])
def test_controller_parameter_of_a_shape_default(name, expected):
    raw = copy.deepcopy(load_scenario(PAPER).raw)
    raw["controller"]["parameters"].pop(name, None)
    assert str(ev.controller_parameter(parse_scenario(raw, PAPER), name)) == expected


# -- rendering -------------------------------------------------------------------------------


def _evidence(quick: bool = False) -> ev.Evidence:
    six = lambda *v: np.array(v, dtype=float)  # noqa: E731
    rows = (ev.NnRow("paper", "auh1", six(1.018, 1.026, 0.24, 0.997, 1.001, 0.702), six(0.99, 1.006, 0.241, 0.997, 1.0, 0.697)),
            ev.NnRow("learning", "auh1", six(0.066, 0.064, 0.168, 0.166, 0.059, 10.175), six(0.065, 0.055, 0.209, 0.189, 0.057, 9.768)))
    settings = ev.LearningSettings(225, ev.lattice_side(225, 2), 1.0, 0.1,
                                   (ev.orbits_after(82.83185307179586, 20.0, ev.TWO_PI_20), ev.orbits_after(145.66370614359172, 20.0, ev.TWO_PI_20)))
    learning = ev.Learning(rows, True, 1.77e-4, (0.99, 1.006), 9.768, 0.0213, settings,
                           {"paper": "paper's law", "learning": "law made real"})
    tracking = ev.Tracking(4, 20.0, {"adaptive": six(1.42e-4, 1.41e-4, 6.06e-6, 1.18e-5, 5.58e-6, 2.82e-5),
                                     "experience": np.full(6, np.nan)}, 0)
    observers = ev.Observers("auh1", 20.0, {"NN-SO + DO": six(1.45e-2, 0, 0, 0, 0, 0), "ESO": six(2.73e-2, 0, 0, 0, 0, 0)},
                             {"NN-SO + DO": six(4.66e-2, 0, 0, 0, 0, 0), "ESO": six(1.33e-1, 0, 0, 0, 0, 0)})
    performance = ev.Performance("auh1", ev.BAND, {"FTPPC": [1.8, 4.9, 0, 2.4, 0.8, 0], "PPC": [1.8, 4.8, 0, 2.1, 0.8, math.nan]},
                                 {"FTPPC": [6.9, 7.1, 2.8, 3.0, 3.1, 2.1], "PPC": [16.9, 8.0, 2.2, 3.1, 3.2, 2.0]},
                                 {"FTPPC": six(1.42e-4, 1, 1, 1, 1, 1), "PPC": six(1.15e-3, 1, 1, 1, 1, 1)}, 20.0, 4.97, 0.2,
                                 float(ev.ppc_width([5.0], [0.03], 0.2, 20.0)[0]), float(ev.ftpf_width([5.0], [0.03], 0.8, 20.0, 20.0)[0]),
                                 (1.7, 9.5))
    t3rows = (ev.Table3Row("adaptive", 32.86, 10.65, 1.42e-4, 2.88e-5, 97.62), ev.Table3Row("experience", 17.22, 10.29, 1.4e-4, 2.79e-5, 83.67))
    t3 = ev.Table3(200.0, 4, 0.01, 3, t3rows, ev.ratio({r.mode: r for r in t3rows}, "wall"),
                   ev.ratio({r.mode: r for r in t3rows}, "direct"), 83.67 / 97.62, ev.exchanged_values(200))
    provenance = (ev.Provenance("paper", "paper_lozenge", "4b9f5ec132b78dab", 200.0, 21.85),)
    return ev.Evidence(quick, "2026-12-13T21:11:35", tracking, learning, observers, performance, t3, provenance, {"numpy": "2.4.6"})


@pytest.fixture(scope="module")
def text():
    return render(_evidence(), "| D1 | deviation row |")


@pytest.mark.parametrize("expected", [
    "4 AUHs in a lozenge",
    "| adaptive, 20 s < t <= t_b | 1.42e-04 | 1.41e-04 | 6.06e-06 | 1.18e-05 | 5.58e-06 | 2.82e-05 |",
    "| experience, t > t_b | - | - | - | - | - | - |",               # no rows: a dash, never nan
    "**0**", "by t_f = 20 s",
    "| paper's law | auh1 | last orbit of learning | 1.018 | 1.026 | 0.240 | 0.997 | 1.001 | 0.702 |",
    "| law made real | auh1 | experience | 0.065 | 0.055 | 0.209 | 0.189 | 0.057 | 9.768 |",
    "**reached** (largest tracking error after t_f: 1.77e-04)",
    "NRMS 0.99 to 1.01 in x and y",
    "a 15 x 15 lattice over the horizontal velocity estimate (width 1 m/s, 225 nodes), Gamma = 0.1",
    "from 1.00 to 2.00 orbits after t_f",
    "The yaw row (9.8)", "RMS 0.021 rad/s2",
    "| NN-SO + DO | 1.45e-02 |", "| ESO | 1.33e-01 |",
    "| PPC: |e1| < 0.03 from (s) | 1.80 | 4.80 | 0.00 | 2.10 | 0.80 | - |",
    "Both enter 0.03 within 4.9 s",
    "1.7 to 9.5 times the FTPPC's",
    "beta_inf + 4.97 e^(-0.2 t) (0.12 at 20 s, where the FTPF is at 0.03)",
    "200 s simulated, 4 AUHs, h = 0.01 s", "median of 3 run(s)",
    "| adaptive | 32.86 s | 10.65 s | 97.62 s | 1.42e-04 | 2.88e-05 | < 0.03 |",
    "| experience | 17.22 s | 10.29 s | 83.67 s | 1.40e-04 | 2.79e-05 | < 0.03 |",
    "Experience / adaptive: 0.524 (co-simulation), 0.966 (without FMI); paper 0.857",
    "2 x 1,200 values per AUH and step",
    "| D1 | deviation row |",
    "| paper | paper_lozenge | `4b9f5ec132b78dab` | 200 | 21.85 |",
    "Versions: numpy 2.4.6",
])
def test_rendered_markdown_states_the_metrics(text, expected):
    assert expected in text


def test_rendered_markdown_has_every_section_and_no_nan(text):
    sections = re.findall(r"^## (.+?):", text, flags=re.M) + re.findall(r"^## (What differs|Provenance)", text, flags=re.M)
    assert sections == ["Figure 2", "Figure 3", "Figure 4", "Figure 5", "Figure 6", "Figure 7", "Table 3",
                        "What differs", "Provenance"]
    assert not re.search(r"\bnan\b", text, flags=re.I)
    assert "QUICK" not in text


def test_a_quick_report_says_so():
    assert "**QUICK configuration**" in render(_evidence(quick=True), "")


class _Result:
    """What the evidence reads of a run: its table and summary."""

    def __init__(self, table, summary):
        self._table, self.summary = table, summary

    def table(self):
        return self._table


def test_tracking_evidence_splits_the_phases_at_t_f_and_t_b():
    t = np.array([10.0, 21.0, 50.0, 90.0])
    eta = {10.0: 3.0, 21.0: 0.02, 50.0: -0.05, 90.0: 0.01}  # x error of agent a; leader at 0, offset 1
    table = {"time": t}
    for j in range(6):
        table[f"a_plant.eta[{j + 1}]"] = np.array([eta[v] + 1.0 for v in t]) if j == 0 else np.zeros(4)
        table[f"leader.eta_d[{j + 1}]"] = np.zeros(4)
    summary = {"agents": {"a": {"offset": [1.0, 0, 0, 0, 0, 0], "funnel_violations": 2}}}
    result = ev.tracking_evidence(_Result(table, summary), load_scenario(PAPER), (20.0, 82.83185307179586))
    assert (result.agents, result.violations) == (1, 2)
    assert_allclose(result.t_f, 20.0)
    assert_allclose(result.worst["adaptive"], [0.05, 0, 0, 0, 0, 0])   # 20 < t <= t_b: rows 21 and 50 s
    assert_allclose(result.worst["experience"], [0.01, 0, 0, 0, 0, 0])  # t > t_b: row 90 s


@pytest.mark.parametrize("label, stop, mode, observer, performance", [
    ("paper", 200.0, "learn_then_experience", "nnso", "ftppc"),
    ("learning", 200.0, "learn_then_experience", "nnso", "ftppc"),
    ("nnso", 100.0, "adaptive", "nnso", "ftppc"),
    ("eso", 100.0, "adaptive", "eso", "ftppc"),
    ("ppc", 100.0, "adaptive", "nnso", "ppc"),
])
def test_the_report_plan_changes_the_shipped_scenarios_as_each_section_needs(label, stop, mode, observer, performance):
    cfg = ev.Config.full()
    (name, overrides), = [(n, o) for lab, n, o in ev.plan(cfg) if lab == label]
    scenario = ev.shipped(name, overrides)
    window = cfg.learning_window if label == "learning" else cfg.window
    assert_allclose([scenario.stop_time, scenario.learning_parameters["t_a"], scenario.learning_parameters["t_b"]],
                    [stop, *window])
    assert [str(ev.controller_parameter(scenario, k)) for k in ("learning", "observer", "performance")] == [mode, observer, performance]
