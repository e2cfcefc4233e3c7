"""The fast core maths (issue 12) against the frozen previous formulation (tests/reference_core.py).

The plant's reformulation (unrolled RK4 stages, fused force terms, one disturbance for the
two mid-point stages) keeps every floating-point operation and its order, so it equals the
old one bit for bit. Trajectories are the closed loop of the paper's controller, so the
states, loads and velocities have realistic sizes.
"""

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from reference_core import ReferencePlantStep

from auh_formation.controller import ControllerParameters, FormationController
from auh_formation.plant import PlantModel
from auh_formation.trajectories import paper_orbit
from auh_formation.vehicles import VEHICLES, vehicle

H = 0.01


def closed_loop(plant, steps, start=(20.0, -29.0, 0.0, 0.05, -0.03, 0.1), substeps=1):
    """``(t, x, tau)`` along a closed loop of the paper's controller and ``plant``."""
    leader = paper_orbit()
    ctrl = FormationController(ControllerParameters(eta_star=np.array([0.0, 5.0, 0.0, 0.0, 0.0, 0.0]),
                                                    learning="adaptive"))
    x = np.r_[start, np.zeros(6)]
    eta_d, eta_d_dot, _ = leader(0.0)
    ctrl.initialize(0.0, x[:6], eta_d, eta_d_dot)
    for k in range(steps):
        t = k * H
        eta_d, eta_d_dot, _ = leader(t)
        tau = ctrl.step(t, H, x[:6], eta_d, eta_d_dot, np.zeros((6, 200)), 0.0)
        yield t, x, tau
        x = plant.step(t, x, tau, H, substeps)


@pytest.mark.parametrize(
    "name, uncertainty_gain, disturbance_gain, substeps",
    [
        ("paper_disc", 1.0, 1.0, 1),
        ("paper_disc", 0.0, 0.0, 1),
        ("paper_disc", 2.0, 0.5, 3),
        ("disc_unstabilised", 1.0, 1.0, 1),
        ("bluerov2_heavy", 1.0, 1.0, 2),
    ],
)
def test_plant_step_equals_the_previous_formulation_bit_for_bit(name, uncertainty_gain, disturbance_gain, substeps):
    assert name in VEHICLES
    v = vehicle(name)
    new = PlantModel(v, uncertainty_gain=uncertainty_gain, disturbance_gain=disturbance_gain)
    old = ReferencePlantStep(v, uncertainty_gain, disturbance_gain)
    moved = 0.0
    for t, x, tau in closed_loop(new, 300, substeps=substeps):
        assert_array_equal(new.step(t, x, tau, H, substeps), old.step(t, x, tau, H, substeps))
        moved = max(moved, float(np.abs(x[6:]).max()))
    assert moved > 0.1  # the loop really moved the vehicle (m/s, rad/s)


def test_plant_open_loop_trajectory_equals_the_previous_formulation():
    """1,000 steps under a varying load: the two formulations never part."""
    v = vehicle()
    new, old = PlantModel(v), ReferencePlantStep(v)
    x_new = x_old = np.r_[0.0, 0.0, 0.0, 0.1, -0.1, 0.3, 1.5, 0.3, -0.2, 0.05, 0.02, 0.2]
    for k in range(1000):
        tau = np.array([200.0 * np.sin(0.01 * k), -50.0, 30.0 * np.cos(0.02 * k), 5.0, -3.0, 8.0])
        x_new, x_old = new.step(k * H, x_new, tau, H), old.step(k * H, x_old, tau, H)
    assert_array_equal(x_new, x_old)
