"""FTPF (paper eq. 7), exponential PPC and the error transformation (eq. 16, 21)."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from auh_formation.errors import ParameterError
from auh_formation.performance import ExponentialPerformance, FiniteTimePerformance, error_transform

PAPER = dict(beta_0=np.full(6, 5.0), beta_inf=np.full(6, 0.03), k2=0.8, t_f=20.0)
CASES = [PAPER, dict(beta_0=np.array([6.0, 2.0, 1.0, 0.5, 0.5, 3.0]), beta_inf=np.full(6, 0.01), k2=0.3, t_f=7.5)]


@pytest.mark.parametrize("p", CASES)
def test_ftpf_starts_at_beta0_and_reaches_beta_inf_at_tf_exactly(p):
    f = FiniteTimePerformance(**p)
    assert_allclose(f(0.0)[0], p["beta_0"], rtol=1e-14)
    beta, beta_dot = f(p["t_f"])
    np.testing.assert_array_equal(beta, p["beta_inf"])
    np.testing.assert_array_equal(beta_dot, 0.0)
    assert_allclose(f(p["t_f"] * (1 - 1e-12))[0], p["beta_inf"], atol=1e-9)
    np.testing.assert_array_equal(f(3 * p["t_f"])[0], p["beta_inf"])


@pytest.mark.parametrize("p", CASES)
def test_ftpf_is_monotone_and_its_derivative_is_the_ode(p):
    f = FiniteTimePerformance(**p)
    t = np.linspace(0.0, p["t_f"], 400)
    betas = np.array([f(s)[0] for s in t])
    assert np.all(np.diff(betas, axis=0) < 0)
    for s in t[1:-1:37]:
        beta, beta_dot = f(s)
        assert_allclose(beta_dot, f.rhs(beta), rtol=1e-12)
        assert_allclose(beta_dot, (f(s + 1e-6)[0] - f(s - 1e-6)[0]) / 2e-6, rtol=1e-6)


def test_ftpf_closed_form_solves_the_ode():
    f = FiniteTimePerformance(**PAPER)
    sol = solve_ivp(lambda t, b: f.rhs(b), (0.0, 15.0), PAPER["beta_0"], rtol=1e-11, atol=1e-12, dense_output=True)
    for t in (1.0, 5.0, 10.0, 15.0):
        assert_allclose(sol.sol(t), f(t)[0], rtol=1e-7)


def test_ftpf_paper_values():
    """Section 5: k1 = atan(4.97^0.2) / (0.2 * 20) and the steepness quoted in method.md."""
    f = FiniteTimePerformance(**PAPER)
    assert_allclose(f.k1, math.atan(4.97**0.2) / 4.0)
    g = FiniteTimePerformance(np.full(6, 6.0), np.full(6, 0.03), 0.8, 20.0)
    assert g(1.0)[0][0] == pytest.approx(3.6, abs=0.05)  # method.md quotes 3.6 and 0.5
    assert g(5.0)[0][0] == pytest.approx(0.55, abs=0.01)


def test_exponential_ppc_baseline():
    f = ExponentialPerformance(np.full(6, 5.0), np.full(6, 0.03), rate=0.2)
    assert_allclose(f(0.0)[0], 5.0)
    assert_allclose(f(200.0)[0], 0.03, atol=1e-15 + 5 * math.exp(-40))
    t = np.linspace(0, 50, 200)
    b = np.array([f(s)[0][0] for s in t])
    assert np.all(np.diff(b) < 0)
    for s in (0.5, 10.0, 30.0):
        assert_allclose(f(s)[1], (f(s + 1e-6)[0] - f(s - 1e-6)[0]) / 2e-6, rtol=1e-6)
        assert_allclose(f(s)[1], -0.2 * (f(s)[0] - 0.03), rtol=1e-12)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(k2=1.0), "k2"),
        (dict(k2=0.0), "k2"),
        (dict(t_f=0.0), "t_f"),
        (dict(t_f=-1.0), "t_f"),
        (dict(beta_0=np.full(6, 0.03)), r"beta_0\[1\]"),
        (dict(beta_inf=np.array([0.03, 0.03, -0.1, 0.03, 0.03, 0.03])), r"beta_inf\[3\]"),
    ],
)
def test_ftpf_refuses_bad_constants(kwargs, field):
    with pytest.raises(ParameterError, match=field):
        FiniteTimePerformance(**{**PAPER, **kwargs})


def test_z1_dot_formula_matches_a_finite_difference():
    """z1_dot = chi (x2 - eta_r_dot) - theta e1 for z1 = atanh(e1 / beta) (eq. 21)."""
    f = FiniteTimePerformance(**PAPER)
    x1 = lambda t: np.array([0.3 * math.sin(t), 1.0 - 0.5 * t, 0.1 * t * t, 0.0, 0.2 * math.cos(2 * t), 0.0])  # noqa: E731
    x2 = lambda t: np.array([0.3 * math.cos(t), -0.5, 0.2 * t, 0.0, -0.4 * math.sin(2 * t), 0.0])  # noqa: E731
    eta_r = lambda t: np.array([0.0, 0.5, 0.0, 0.1 * t, 0.0, -0.2]) + 0.1  # noqa: E731
    eta_r_dot = np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0])
    for t in (0.5, 1.3, 2.2):
        beta, beta_dot = f(t)
        tr = error_transform(x1(t) - eta_r(t), beta, beta_dot, 0.999)
        assert not tr.violated.any()
        z1 = lambda s: np.arctanh((x1(s) - eta_r(s)) / f(s)[0])  # noqa: E731
        fd = (z1(t + 1e-6) - z1(t - 1e-6)) / 2e-6
        assert_allclose(tr.chi * (x2(t) - eta_r_dot) - tr.theta * tr.e1, fd, rtol=1e-6, atol=1e-8)
        assert_allclose(tr.chi, 0.5 * (1 / (beta + tr.e1) + 1 / (beta - tr.e1)), rtol=1e-12)


def test_transformation_saturates_outside_the_funnel():
    beta = np.full(6, 0.03)
    e1 = np.array([0.0, 0.029, 0.03, -0.05, 10.0, math.inf])
    tr = error_transform(e1, beta, np.zeros(6), 0.999)
    np.testing.assert_array_equal(tr.violated, [False, False, True, True, True, True])
    assert np.all(np.isfinite(tr.z1)) and np.all(np.isfinite(tr.chi))
    assert_allclose(tr.z1[2:], np.arctanh(0.999) * np.sign(e1[2:]))


@pytest.mark.parametrize("e1, beta, expected", [
    ([0.1, -0.2, 0.0, 0.0, 0.0, 0.0], [1.0] * 6, None),
    ([0.1, -1.0, 0.0, 0.0, 2.0, 0.0], [1.0] * 6, 1),  # on the boundary is outside (strict)
    ([0.0, 0.0, 0.0, 0.0, 0.0, float("nan")], [1.0] * 6, 5),  # a non-finite error is never inside
    ([0.5] * 6, [0.6, 0.6, 0.4, 0.6, 0.6, 0.6], 2),
])
def test_first_outside_is_the_strict_funnel_test(e1, beta, expected):
    from auh_formation.performance import first_outside

    assert first_outside(e1, beta) == expected
