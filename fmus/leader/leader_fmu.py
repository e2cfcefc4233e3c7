"""FMI 2.0 co-simulation slave: the formation's virtual leader (reference trajectory).

A thin adapter over :mod:`auh_formation.trajectories`; see docs/fmus/leader.md for ports.
Next to the Real outputs, the fixed pointer ``reference.base.lo/.base.hi/.size`` (calculated
parameters) gives a master in this process the address of ``eta_d`` then ``eta_d_dot`` as 12
float64, updated in place at every fmi2DoStep (docs/deviations.md D62).
"""

import numpy as np

from auh_formation import __version__
from auh_formation.fmi_ports import (
    ACCELERATION_UNITS,
    DOF_NAMES,
    OUTPUT,
    PARAMETER,
    POSE_UNITS,
    VELOCITY_UNITS,
    PortSlave,
    fail,
)
from auh_formation.pointer_ports import PointerOutput
from auh_formation.trajectories import TRAJECTORIES, Orbit, trajectory_from_parameters


class Leader(PortSlave):
    """Virtual leader: outputs eta_d and its first two time derivatives."""

    description = "Virtual leader of the AUH formation: periodic orbit (paper Table 2) or a trajectory table"
    author = "auh-formation"
    version = __version__
    state_attributes = ("reference",)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        ports = self.ports
        orbit = Orbit()
        ports.scalar("trajectory", "orbit", PARAMETER, None, "trajectory family: " + " | ".join(TRAJECTORIES))
        ports.scalar("table_file", "lawnmower_survey.csv", PARAMETER, None,
                     "CSV time,x,y,z,phi,theta,psi for trajectory=table; relative paths are looked up in the FMU resources, then the working directory")
        ports.vector("centre", orbit.centre, PARAMETER, "m", "orbit centre", DOF_NAMES[:3])
        ports.vector("sin_amplitude", orbit.sin_amplitude, PARAMETER, "m", "orbit: amplitude of sin(omega t)", DOF_NAMES[:3])
        ports.vector("cos_amplitude", orbit.cos_amplitude, PARAMETER, "m", "orbit: amplitude of cos(omega t)", DOF_NAMES[:3])
        ports.scalar("omega", orbit.omega, PARAMETER, "rad/s", "orbit angular frequency")
        ports.scalar("phi", orbit.phi, PARAMETER, "rad", "orbit: constant roll")
        ports.scalar("theta", orbit.theta, PARAMETER, "rad", "orbit: constant pitch")
        ports.scalar("psi_0", orbit.psi_0, PARAMETER, "rad", "orbit: yaw at t = 0")
        ports.scalar("psi_rate", orbit.psi_rate, PARAMETER, "rad/s", "orbit: yaw rate")
        refresh = self._refresh_initial
        signals = np.zeros(18)  # the three outputs in one array: the `reference` pointer serves eta_d, eta_d_dot
        self.eta_d = ports.vector("eta_d", np.zeros(6), OUTPUT, POSE_UNITS, "leader pose", DOF_NAMES, refresh=refresh,
                                  out=signals[:6])
        self.eta_d_dot = ports.vector("eta_d_dot", np.zeros(6), OUTPUT, VELOCITY_UNITS, "leader pose rate", DOF_NAMES,
                                      refresh=refresh, out=signals[6:12])
        self.eta_d_ddot = ports.vector("eta_d_ddot", np.zeros(6), OUTPUT, ACCELERATION_UNITS, "leader pose acceleration",
                                       DOF_NAMES, refresh=refresh, out=signals[12:])
        # a fixed pointer (D62, auh_formation.pointer_ports): what a controller's reference input takes
        PointerOutput(self, "reference", signals[:12], "eta_d then eta_d_dot as one float64 buffer",
                      refresh=refresh, fixed=True)
        self.reference = None

    def exit_initialization_mode(self):
        try:
            self.reference = trajectory_from_parameters(self.ports.parameters(), self.resources)
        except Exception as err:
            fail(self, f"{self.instance_name}: bad parameter: {err}")
        self._publish(self.reference, self.time)

    def do_step(self, current_time, step_size):
        t = current_time + step_size
        self._publish(self.reference, t)  # first: a trajectory that raises leaves the time where it was
        self.time = t
        return True

    def _refresh_initial(self):
        """In Initialization Mode the outputs follow the parameters set so far (InitialUnknowns)."""
        if self.reference is None:
            try:
                reference = trajectory_from_parameters(self.ports.parameters(), self.resources)
            except Exception:  # not valid (yet): exitInitializationMode reports it
                return
            self._publish(reference, self.time)

    def _publish(self, reference, t: float):
        self.eta_d[:], self.eta_d_dot[:], self.eta_d_ddot[:] = reference(t)
