"""FMI 2.0 co-simulation slave: one autonomous underwater helicopter (6-DOF plant).

A thin adapter over :mod:`auh_formation.plant`; see docs/fmus/auh_plant.md for ports.
"""

import math
from dataclasses import fields

import numpy as np

from auh_formation import __version__
from auh_formation.fmi_ports import (
    ACCELERATION_UNITS,
    BODY_DOF_NAMES,
    DOF_NAMES,
    INPUT,
    LOAD_UNITS,
    OUTPUT,
    PARAMETER,
    POSE_UNITS,
    VELOCITY_UNITS,
    PortSlave,
    fail,
    non_finite_input,
)
from auh_formation.kinematics import THETA_LIMIT
from auh_formation.plant import plant_from_parameters
from auh_formation.pointer_ports import GatheredOutput, PointerInput, PointerOutput
from auh_formation.vehicles import PARAMETER_INFO, VECTOR_FIELDS, Vehicle, vehicle


class AuhPlant(PortSlave):
    """6-DOF AUH: inputs body-frame loads, outputs pose, velocity and diagnostics."""

    description = "Autonomous underwater helicopter, 6-DOF rigid body with hydrodynamics (Wu, Song, Huang 2024, eq. 1)"
    author = "auh-formation"
    version = __version__
    state_attributes = ("model", "x", "_stale")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        ports = self.ports
        defaults = vehicle()
        for f in fields(Vehicle):
            units, text = PARAMETER_INFO[f.name]
            value = getattr(defaults, f.name)
            if f.name in VECTOR_FIELDS:
                labels = BODY_DOF_NAMES if value.size == 6 else ("x", "y", "z")
                ports.vector(f.name, value, PARAMETER, units, text, labels)
            else:
                ports.scalar(f.name, float(value), PARAMETER, units, text)
        ports.scalar("uncertainty_enabled", True, PARAMETER, None, "apply the paper's model uncertainty Delta(nu)")
        ports.scalar("uncertainty_gain", 1.0, PARAMETER, "1", "scale of Delta(nu)")
        ports.scalar("disturbance_enabled", True, PARAMETER, None, "apply the paper's disturbance tau_d(t) (Table 2)")
        ports.scalar("disturbance_gain", 1.0, PARAMETER, "1", "scale of tau_d(t)")
        ports.scalar("substeps", 1, PARAMETER, None, "RK4 sub-steps per communication step (inputs held)")
        ports.scalar("theta_limit", THETA_LIMIT, PARAMETER, "rad", "pitch magnitude at which the step fails (T_zyx singular at 90 deg)")
        ports.vector("eta0", np.zeros(6), PARAMETER, POSE_UNITS, "initial pose", DOF_NAMES)
        ports.vector("nu0", np.zeros(6), PARAMETER, VELOCITY_UNITS, "initial body velocity", BODY_DOF_NAMES)
        self.tau = ports.vector("tau", np.zeros(6), INPUT, LOAD_UNITS, "control force and moment, body frame", BODY_DOF_NAMES)
        self.tau_ext = ports.vector("tau_ext", np.zeros(6), INPUT, LOAD_UNITS, "extra external load, body frame", BODY_DOF_NAMES)
        # every Real output, one after the other: the buffer a results table reads ("record")
        self._record = record = np.zeros(36)
        self.eta = ports.vector("eta", np.zeros(6), OUTPUT, POSE_UNITS, "pose, earth frame", DOF_NAMES,
                                refresh=self._refresh_state, out=record[:6])
        self.nu = ports.vector("nu", np.zeros(6), OUTPUT, VELOCITY_UNITS, "velocity, body frame", BODY_DOF_NAMES,
                               refresh=self._refresh_state, out=record[6:12])
        self.eta_dot = ports.vector("eta_dot", np.zeros(6), OUTPUT, VELOCITY_UNITS, "pose rate J(eta) nu", DOF_NAMES,
                                    refresh=self._refresh, out=record[12:18])
        self.F = ports.vector(
            "F", np.zeros(6), OUTPUT, ACCELERATION_UNITS,
            "true lumped uncertainty F of x2_dot = J1 tau + J1 tau_d + F (paper eq. 3)", DOF_NAMES,
            refresh=self._refresh, out=record[18:24],
        )
        self.tau_d = ports.vector("tau_d", np.zeros(6), OUTPUT, LOAD_UNITS, "applied disturbance, body frame", BODY_DOF_NAMES,
                                  refresh=self._refresh, out=record[24:30])
        self.a_d = ports.vector("a_d", np.zeros(6), OUTPUT, ACCELERATION_UNITS,
                                "disturbance as an earth-frame acceleration J M^-1 (tau_d + tau_ext): what a DO estimates",
                                DOF_NAMES, refresh=self._refresh, out=record[30:])
        # OSMP-style pointer input (auh_formation.pointer_ports): a master in this process hands over
        # its buffer of tau once, copied into the tau ports at each doStep (no fmi2SetReal per step)
        self.tau_pointer = PointerInput(self, "tau", 6, "tau from the master's float64 buffer (order of the tau[i] ports)",
                                        ports=(self.tau,))
        # the pose as a fixed pointer (D62): the port array itself, updated in place at every doStep
        PointerOutput(self, "eta", self.eta, "eta as one float64 buffer (order of the eta[i] ports)",
                      refresh=self._refresh_state, fixed=True)
        # every Real output, as a results table records them, read with one fmi2GetInteger a row (issue 12)
        GatheredOutput(self, "record", [self.eta, self.nu, self.eta_dot, self.F, self.tau_d, self.a_d],
                       "eta, nu, eta_dot, F, tau_d, a_d as one float64 buffer (in this order)", self._refresh,
                       buffer=record)
        self.model = None
        self.x = np.zeros(12)
        self._stale = True

    def exit_initialization_mode(self):
        try:
            self.model, self.x, self.substeps = plant_from_parameters(self.ports.parameters())
        except Exception as err:
            fail(self, f"{self.instance_name}: bad parameter: {err}")
        self._publish()

    def do_step(self, current_time, step_size):
        try:
            self.tau_pointer.read()
        except ValueError as err:  # a wrong buffer size
            return self.refuse_step(str(err))
        # in Python floats: the same sums as numpy's, and inf + -inf gives nan without numpy's RuntimeWarning
        load = [a + b for a, b in zip(self.tau.tolist(), self.tau_ext.tolist())]
        if not math.isfinite(sum(load)):  # one cheap test of both inputs; find the culprit only if it fails
            problem = non_finite_input((("tau", self.tau), ("tau_ext", self.tau_ext)))
            if problem is not None:  # (a sum of finite values can overflow too)
                return self.refuse_step(f"{problem} at t = {current_time:.6g} s")
        # PitchSingularityError, FloatingPointError: the step wrapper (fmi_ports) logs it, x stays as it was
        self.x = self.model.step(current_time, self.x, load, step_size, self.substeps)
        self.time = current_time + step_size
        self._publish()
        return True

    def _publish(self):
        self.eta[:] = self.x[:6]
        self.nu[:] = self.x[6:]
        self._stale = True

    def _refresh_state(self):
        if self.model is None:  # Initialization Mode: the outputs follow the parameters set so far
            self._refresh()

    def _refresh(self):
        """The diagnostic outputs, computed only when somebody reads them.

        In Initialization Mode (no model yet) every output is computed from the current
        parameters, as FMI 2.0 requires of the ModelStructure's InitialUnknowns.
        """
        model = self.model
        if model is None:
            try:
                model, x, _ = plant_from_parameters(self.ports.parameters())
            except Exception:  # parameters not valid (yet): exitInitializationMode reports it
                return
            self.eta[:], self.nu[:] = x[:6], x[6:]
        elif not self._stale:
            return
        self._record[12:] = model.diagnostic_values(self.time, self.eta, self.nu, self.tau_ext)  # eta_dot .. a_d
        self._stale = self.model is None
