"""Rigid-body and hydrodynamic identities, and the plant model against an independent ODE."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from reference_core import paper_uncertainty
from reference_model import ReferencePlant
from scipy.integrate import solve_ivp

from auh_formation import hydrodynamics as hd
from auh_formation.errors import ParameterError
from auh_formation.kinematics import PitchSingularityError
from auh_formation.plant import PlantModel
from auh_formation.vehicles import VEHICLES, Vehicle, oblate_spheroid_added_mass, vehicle

RNG = np.random.default_rng(20241206)
NAMES = sorted(VEHICLES)


@pytest.mark.parametrize("name", NAMES)
def test_mass_matrix_is_symmetric_positive_definite(name):
    M = vehicle(name).M
    assert_allclose(M, M.T, atol=1e-12)
    assert np.linalg.eigvalsh(M)[0] > 0.0


@pytest.mark.parametrize("name", NAMES)
def test_coriolis_does_no_work(name):
    M = vehicle(name).M
    for nu in RNG.normal(size=(20, 6)) * 2.0:
        C = hd.m2c(M, nu)
        assert_allclose(C, -C.T, atol=1e-12)  # skew-symmetric parametrisation
        assert abs(nu @ C @ nu) < 1e-9 * (1 + np.abs(M).max() * nu @ nu)
        coriolis_only = hd.force_constants(M, np.zeros(6), np.zeros(6), 0.0, 0.0, np.zeros(3), np.zeros(3))
        assert_allclose(hd.internal_forces(coriolis_only, 0.3, -0.2, nu, 0.0), C @ nu, atol=1e-10)


def test_rigid_body_mass_uses_the_parallel_axis_theorem():
    v = vehicle("paper_disc")
    I_o = v.M_RB[3:, 3:]
    zg = v.r_g[2]
    assert_allclose(I_o[0, 0], v.Ix + v.m * zg**2)
    assert_allclose(I_o[1, 1], v.Iy + v.m * zg**2)
    assert_allclose(I_o[2, 2], v.Iz)


@pytest.mark.parametrize("name", NAMES)
def test_restoring_forces_are_the_gradient_of_the_potential(name):
    """g(eta) = J(eta)^T dU/deta: compare with a finite difference of the potential energy."""
    v = vehicle(name)
    v.r_g = np.array([0.01, -0.02, 0.05])
    v.r_b = np.array([0.0, 0.01, -0.01])
    ref = ReferencePlant(v)
    from auh_formation.kinematics import J

    for angles in RNG.uniform(-1.0, 1.0, size=(5, 3)):
        eta = np.concatenate([[1.0, 2.0, 3.0], angles])
        grad = np.zeros(6)
        for i in range(6):
            d = np.zeros(6)
            d[i] = 1e-6
            grad[i] = (ref.energy(np.r_[eta + d, np.zeros(6)]) - ref.energy(np.r_[eta - d, np.zeros(6)])) / 2e-6
        constants = hd.force_constants(v.M, v.D_lin, v.D_quad, v.W, v.B, v.r_g, v.r_b)
        g = hd.internal_forces(constants, eta[3], eta[4], np.zeros(6), 0.0)  # at rest: only g(eta)
        assert_allclose(g, J(eta).T @ grad, atol=1e-5 * max(1.0, v.W))


def test_spheroid_added_mass_tends_to_the_sphere():
    """A sphere (c -> a) has A = rho V / 2 in translation and none in rotation."""
    a, rho = 0.5, 1025.0
    A = oblate_spheroid_added_mass(a, a * (1 - 1e-6), rho)
    half_displaced = 0.5 * rho * 4 / 3 * math.pi * a**3
    assert_allclose(A[:3], half_displaced, rtol=1e-5)
    assert A[3] < 1e-5 * half_displaced * a * a


@pytest.mark.parametrize("name", NAMES)
def test_plant_matches_the_independent_reference(name):
    v = vehicle(name)
    plant, ref = PlantModel(v), ReferencePlant(v)
    for _ in range(10):
        x = RNG.normal(size=12) * 0.5
        tau = RNG.normal(size=6) * 20
        t = RNG.uniform(0, 100)
        assert_allclose(plant.rhs(t, x, tau), ref.rhs(t, x, tau), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("smooth", [True, False])
def test_rk4_step_converges_to_solve_ivp(smooth):
    """Fourth order on a smooth right-hand side; |nu| nu (quadratic drag) is only C1 at nu = 0."""
    v = vehicle()
    if smooth:
        v.D_quad = np.zeros(6)
    plant = PlantModel(v)
    x0 = np.r_[0, 0, 0, 0.1, -0.1, 0.3, 1.5, 0.3, -0.2, 0.05, 0.02, 0.2]
    tau = np.array([200.0, -50.0, 30.0, 5.0, -3.0, 8.0])
    sol = solve_ivp(lambda t, x: plant.rhs(t, x, tau), (0, 2.0), x0, method="DOP853", rtol=1e-13, atol=1e-13)
    errors = []
    for h in (0.02, 0.01):
        x = x0
        for k in range(round(2.0 / h)):
            x = plant.step(k * h, x, tau, h)
        errors.append(np.abs(x - sol.y[:, -1]).max())
    assert errors[1] < 5e-9
    if smooth:
        assert 12 < errors[0] / errors[1] < 20  # fourth order: 2^4 = 16


def test_substeps_are_smaller_steps():
    plant = PlantModel(vehicle())
    x0 = np.r_[0, 0, 0, 0.1, -0.1, 0.3, 1.5, 0.3, -0.2, 0.05, 0.02, 0.2]
    tau = np.array([200.0, -50.0, 30.0, 5.0, -3.0, 8.0])
    x = plant.step(0.0, x0, tau, 0.005)
    x = plant.step(0.005, x, tau, 0.005)
    assert_allclose(plant.step(0.0, x0, tau, 0.01, substeps=2), x, rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", NAMES)
def test_energy_decays_without_input_and_disturbance(name):
    v = vehicle(name)
    plant = PlantModel(v, uncertainty_gain=0.0, disturbance_gain=0.0)
    ref = ReferencePlant(v, 0.0, 0.0)
    x = np.r_[0, 0, 0, 0.2, -0.15, 0.0, 1.0, -0.5, 0.3, 0.2, -0.1, 0.3]
    energy = [ref.energy(x)]
    for k in range(500):
        x = plant.step(k * 0.01, x, np.zeros(6), 0.01)
        energy.append(ref.energy(x))
    assert np.all(np.diff(energy) <= 1e-9 * abs(energy[0]))
    assert energy[-1] < energy[0]


@pytest.mark.parametrize("name", ["paper_disc", "disc_unstabilised"])
def test_neutrally_buoyant_vehicle_at_rest_stays_at_rest(name):
    plant = PlantModel(vehicle(name), uncertainty_gain=0.0, disturbance_gain=0.0)
    x0 = np.r_[3.0, -2.0, 10.0, 0, 0, 0.7, np.zeros(6)]
    x = x0
    for k in range(1000):
        x = plant.step(k * 0.01, x, np.zeros(6), 0.01)
    assert_allclose(x, x0, atol=1e-14)


def test_lumped_uncertainty_is_the_acceleration_minus_the_applied_loads():
    """x2_dot = J1 (tau + tau_d) + F (paper eq. 3), with x2_dot by finite differences."""
    plant = PlantModel(vehicle())
    from auh_formation.kinematics import J

    x = np.r_[1, 2, 3, 0.2, -0.1, 0.5, 1.2, -0.4, 0.3, 0.1, 0.05, -0.2]
    tau = np.array([100.0, -40.0, 20.0, 3.0, -2.0, 5.0])
    t, h = 3.0, 1e-6
    eta_dot = lambda s: J(s[:6]) @ s[6:]  # noqa: E731
    x_p = x + h * plant.rhs(t, x, tau)
    x_m = x - h * plant.rhs(t, x, tau)
    x2_dot = (eta_dot(x_p) - eta_dot(x_m)) / (2 * h)
    J1 = J(x[:6]) @ plant.M_inv
    F = plant.lumped_uncertainty(x[:6], x[6:])
    assert_allclose(x2_dot, J1 @ (tau + plant.disturbance(t)) + F, rtol=1e-6, atol=1e-7)


def test_uncertainty_and_disturbance_are_switchable_and_scalable():
    v = vehicle()
    nu = np.array([0.5, 0.4, 0.3, 0.2, 0.1, 0.3])
    base = PlantModel(v, uncertainty_gain=0.0).internal_forces(np.zeros(6), nu)
    double = PlantModel(v, uncertainty_gain=2.0).internal_forces(np.zeros(6), nu)
    assert_allclose(double - base, 2.0 * np.array(paper_uncertainty(nu)))
    assert_allclose(PlantModel(v, disturbance_gain=0.5).disturbance(4.0), 0.5 * np.array(hd.paper_disturbance(4.0)))
    assert not PlantModel(v, disturbance_gain=0.0).disturbance(4.0).any()


def test_step_reports_the_singularity_instead_of_nan():
    plant = PlantModel(vehicle(), uncertainty_gain=0.0, disturbance_gain=0.0)
    x = np.r_[0, 0, 0, 0, 1.5, 0, 0, 0, 0, 0, 2.0, 0]  # pitching up fast at 86 deg
    with pytest.raises(PitchSingularityError):
        for k in range(100):
            x = plant.step(k * 0.01, x, np.zeros(6), 0.01)
    assert np.all(np.isfinite(x))


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(m=-1.0), "m:"),
        (dict(D_lin=[-1.0, 0, 0, 0, 0, 0]), "D_lin[1]"),
        (dict(D_quad=[0, 0, 0, 0, 0, -5.0]), "D_quad[6]"),
        (dict(M_A=[0, -3.0, 0, 0, 0, 0]), "M_A[2]"),
        (dict(Ix=-40.0), "Ix: moment of inertia -40.0 kg m\\^2 must be positive"),  # the rigid body alone (D29)
        # M = M_RB + M_A stays positive definite here, the rigid body does not exist (issue 9)
        (dict(Ix=-10.0, M_A=vehicle().M_A + [0, 0, 0, 100.0, 0, 0]), "Ix: moment of inertia -10.0"),
        (dict(Iz=1000.0), "triangle inequality"),
        (dict(Ixy=100.0), "Ixy, Ixz, Iyz: the rigid-body inertia tensor I_g is not positive definite"),
        (dict(W=math.nan), "W:"),
    ],
)
def test_bad_vehicle_parameters_are_refused(change, field):
    values = {**vehicle().__dict__, **change}
    with pytest.raises(ParameterError, match=field.replace("[", r"\[").replace("]", r"\]")):
        PlantModel(Vehicle(**values))
