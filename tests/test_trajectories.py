"""Leader trajectories: analytic derivatives against finite differences, the Table 2 orbit."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from auh_formation.trajectories import Orbit, TableTrajectory, TrajectoryError, paper_orbit, waypoint_table
from orchestrator.tooling.build import FMU_SOURCES

SURVEY = FMU_SOURCES / "leader" / "resources" / "lawnmower_survey.csv"


def central_difference(f, t, h=1e-5):
    return (f(t + h) - f(t - h)) / (2 * h)


@pytest.mark.parametrize("t", [0.0, 3.7, 20.0, 62.8, 150.0])
def test_orbit_derivatives_match_finite_differences(t):
    orbit = paper_orbit()
    eta, eta_dot, eta_ddot = orbit(t)
    assert_allclose(eta_dot, central_difference(lambda s: orbit(s)[0], t), atol=1e-8)
    assert_allclose(eta_ddot, central_difference(lambda s: orbit(s)[1], t), atol=1e-8)


def test_table2_orbit_radius_period_and_speed():
    orbit = paper_orbit()
    t = np.linspace(0.0, 200.0, 2001)
    xy = np.array([orbit(s)[0][:2] for s in t])
    assert_allclose(np.hypot(xy[:, 0], xy[:, 1]), math.sqrt(1300.0), rtol=1e-12)
    assert math.isclose(orbit.period, 20.0 * math.pi, rel_tol=1e-15)
    assert_allclose(orbit(orbit.period)[0][:3], orbit(0.0)[0][:3], atol=1e-12)
    speed = np.array([np.linalg.norm(orbit(s)[1][:2]) for s in t])
    assert_allclose(speed, 0.1 * math.sqrt(1300.0), rtol=1e-12)  # 3.606 m/s
    assert_allclose(orbit(0.0)[0], [20.0, -30.0, 0.0, 0.0, 0.0, 0.0], atol=1e-15)
    assert orbit(10.0)[0][5] == pytest.approx(1.0)  # psi = 0.1 t, not wrapped


def test_table_spline_passes_through_the_rows_and_is_differentiated_exactly():
    table = TableTrajectory.from_csv(SURVEY)
    rows = np.loadtxt(SURVEY, delimiter=",", comments="#", skiprows=3)
    for row in rows[1:-1]:
        assert_allclose(table(row[0])[0], row[1:], atol=1e-9)
    for t in (5.0, 41.3, 77.7, 199.0):
        eta, eta_dot, eta_ddot = table(t)
        assert_allclose(eta_dot, central_difference(lambda s: table(s)[0], t), atol=1e-6)
        assert_allclose(eta_ddot, central_difference(lambda s: table(s)[1], t), atol=1e-5)


def test_table_holds_its_end_pose_outside_its_time_range():
    table = TableTrajectory([0.0, 10.0, 20.0], np.array([[0, 0, 0, 0, 0, 0], [10, 0, 0, 0, 0, 0], [10, 10, 0, 0, 0, 1.0]]))
    eta, eta_dot, eta_ddot = table(25.0)
    assert_allclose(eta, [10, 10, 0, 0, 0, 1.0], atol=1e-12)
    assert not eta_dot.any() and not eta_ddot.any()


def test_waypoint_table_follows_the_legs_at_the_speed():
    rows = waypoint_table([[0, 0, 5], [30, 0, 5], [30, 20, 5]], speed=2.0, spacing=10.0)
    assert_allclose(rows[-1, 0], 25.0)  # 50 m at 2 m/s
    assert_allclose(rows[:, 3], 5.0)
    assert_allclose(rows[3, 6], math.pi / 4)  # the corner heading is the mean of 0 and pi/2


@pytest.mark.parametrize(
    "text, message",
    [
        ("t,x,y\n0,1,2\n", "header"),
        ("time,x,y,z,phi,theta,psi\n0,0,0,0,0,0,0\n0,1,0,0,0,0,0\n", "increase strictly"),
        ("time,x,y,z,phi,theta,psi\n0,0,0,0,0,0,0\n1,a,0,0,0,0,0\n", "could not convert"),
        ("time,x,y,z,phi,theta,psi\n0,0,0,0,0,0,0\n", "at least two rows"),
    ],
)
def test_bad_tables_are_refused(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(TrajectoryError, match=message):
        TableTrajectory.from_csv(path)


def test_orbit_family_is_general():
    orbit = Orbit(centre=[1, 2, 3], sin_amplitude=[0, 0, 2], cos_amplitude=[5, 5, 0], omega=0.5, psi_0=1.0, psi_rate=0.0)
    eta, eta_dot, _ = orbit(math.pi)  # omega t = pi/2
    assert_allclose(eta[:3], [1, 2, 5], atol=1e-12)
    assert_allclose(eta_dot[:3], [-2.5, -2.5, 0], atol=1e-12)
    assert eta[5] == 1.0
