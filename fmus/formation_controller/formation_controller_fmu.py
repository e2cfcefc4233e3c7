"""FMI 2.0 co-simulation slave: the formation controller of one AUH.

A thin adapter over :mod:`auh_formation.controller`; see docs/fmus/formation_controller.md
for the port table. The FMU does not know the graph: the master writes the neighbour
sum ``W_sum[j,k] = sum_k' a_ik' W_hat_k'[j,k]`` and the ``degree``, and reads ``W_hat``.
Next to the ``6 q`` Real ports of each, the weights have a pointer path (ASAM OSMP's
notional binary variable, :mod:`auh_formation.pointer_ports`) for a master in the same
process, so 1,200 values need no per-value boxing:

* Integers ``W_hat.base.lo``, ``W_hat.base.hi``, ``W_hat.size``: the address (lower
  and upper 32 bits, signed) and byte size of a contiguous float64 buffer holding what the
  ``W_hat[j,k]`` Real outputs publish (row-major; with triggering the last broadcast). They are
  calculated parameters of variability ``fixed``: the buffer is the ports' own array, updated
  in place at every fmi2DoStep, at the same address (within this process) until
  fmi2FreeInstance, so a master reads them once;
* Integer inputs ``W_sum.base.lo``, ``W_sum.base.hi``, ``W_sum.size``: the address and byte
  size (``8 * 6 q``) of the master's float64 buffer of the neighbour sum, same order; when
  set, each fmi2DoStep reads ``W_sum`` from there instead of from the ``W_sum[j,k]`` Real
  inputs. Size 0 or a null address (the default) means the Real ports, so every other host
  is unaffected. The pointer inputs are not part of the FMU state (an address is not a value).

The per-step signals have the same path: the inputs ``reference.*`` (``eta_d`` then
``eta_d_dot``, 12 float64) and ``eta.*`` (6), copied into their Real ports at the start of each
fmi2DoStep, and the fixed ``tau.*`` (the ``tau`` ports' own buffer, as ``W_hat.*``).

The Integer outputs a master reads every step (``broadcasts``, ``mode``, ``funnel_violations``) have a
fixed binary form each, ``<name>.base.lo/.base.hi/.size``: one float64 holding the value.

With event triggering on (``trigger_abs`` or ``trigger_rel`` > 0) the ``W_hat`` outputs
carry the last broadcast weights ``W_b`` (:mod:`auh_formation.broadcast`).
"""

import math
from dataclasses import fields, replace

import numpy as np
from pythonfmu.enums import Fmi2Status

from auh_formation import __version__
from auh_formation.broadcast import TRIGGER_INFO, make_trigger, published, trigger_from_parameters
from auh_formation.controller import MODE_ADAPTIVE, PARAMETER_INFO, ControllerParameters, controller_from_parameters
from auh_formation.controller import FormationController as ControllerCore
from auh_formation.fmi_ports import (
    ACCELERATION_UNITS,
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
from auh_formation.learning import Experience
from auh_formation.pointer_ports import GatheredOutput, PointerInput, PointerOutput
from auh_formation.rbf import NETWORK_INFO, NetworkShape

#: Integer outputs with a fixed binary form each (one float64): what a master reads every step
#: (mirrored in this order by ``FormationController._mirror_counts``).
COUNTS = ("broadcasts", "mode", "funnel_violations")

MASS_UNITS = tuple(
    tuple("kg" if i < 3 and j < 3 else "kg.m2" if i >= 3 and j >= 3 else "kg.m" for j in range(6)) for i in range(6)
)


#: The diagnostic outputs (6 each, computed when read), in the order of ControllerCore.diagnostics
DIAGNOSTICS = (
    ("e1", POSE_UNITS, "tracking error eta - eta_r"),
    ("z1", None, "transformed error atanh(e1 / beta)"),
    ("z2", VELOCITY_UNITS, "virtual-control error x2_hat - alpha"),
    ("beta", POSE_UNITS, "funnel width"),
    ("x2_hat", VELOCITY_UNITS, "estimated velocity eta_dot"),
    ("d_hat", ACCELERATION_UNITS, "disturbance estimate"),
    ("F_hat", ACCELERATION_UNITS, "NN estimate W' S(x) of the lumped uncertainty F"),
)


class FormationController(PortSlave):
    """One AUH's controller: FTPF, NN-SO, DO, cooperative RBF learning, experience."""

    description = "Prescribed-performance formation controller with cooperative RBF learning (Wu, Song, Huang 2024)"
    author = "auh-formation"
    version = __version__
    state_attributes = ("core", "_stale", "trigger")

    def __init__(self, nodes: int = 200, **kwargs):
        super().__init__(**kwargs)
        ports = self.ports
        defaults = ControllerParameters(network=replace(NetworkShape(), q=nodes))
        for f in fields(ControllerParameters):
            if f.name == "network":
                continue
            units, text = PARAMETER_INFO[f.name]
            value = getattr(defaults, f.name)
            if f.name == "M":
                ports.vector("M", value, PARAMETER, [u for row in MASS_UNITS for u in row], text)
            elif isinstance(value, np.ndarray):
                ports.vector(f.name, value, PARAMETER, units, text, DOF_NAMES)
            else:
                ports.scalar(f.name, value, PARAMETER, units, text)
        ports.scalar("q", nodes, None, None, "nodes per sub-network (fixed when the FMU is built)")
        for name, (value, unit, text) in NETWORK_INFO.items():
            ports.scalar(name, value, PARAMETER, unit, text)
        ports.scalar("experience_file", "", PARAMETER, None, "experience file to start from (learning = experience or to seed W_bar)")
        ports.scalar("experience_out", "", PARAMETER, None, "where to write W_bar when the learning window closes ('' = do not write)")
        for name, (unit, text) in TRIGGER_INFO.items():
            ports.scalar(name, 0.0, PARAMETER, unit, text)
        self._signals = signals = np.zeros(18)  # the three signal inputs in one array: one test of them a step
        self.eta = ports.vector("eta", np.zeros(6), INPUT, POSE_UNITS, "measured pose of this AUH", DOF_NAMES,
                                out=signals[:6])
        self.eta_d = ports.vector("eta_d", np.zeros(6), INPUT, POSE_UNITS, "leader pose", DOF_NAMES, out=signals[6:12])
        self.eta_d_dot = ports.vector("eta_d_dot", np.zeros(6), INPUT, VELOCITY_UNITS, "leader pose rate", DOF_NAMES,
                                      out=signals[12:])
        ports.scalar("degree", 0.0, INPUT, "1", "sum_k a_ik: number (weight) of this AUH's neighbours")
        self.W_sum = ports.vector("W_sum", np.zeros((6, nodes)), INPUT, None,
                                  "neighbour sum sum_k a_ik W_hat_k (sub-network j, node k)").reshape(6, nodes)
        # tau, then the diagnostics, one after the other: the buffer a results table reads ("record")
        self._record = np.zeros(6 * (1 + len(DIAGNOSTICS)))
        self.tau = ports.vector("tau", np.zeros(6), OUTPUT, LOAD_UNITS, "control force and moment, body frame (held over the step)", DOF_NAMES,
                                out=self._record[:6])
        refresh = self._refresh
        self.W_hat = ports.vector("W_hat", np.zeros((6, nodes)), OUTPUT, None,
                                  "weights in use: W_hat while adapting, W_bar with experience")
        self.diagnostics = {
            name: ports.vector(name, np.zeros(6), OUTPUT, units, text, DOF_NAMES, refresh=refresh,
                               out=self._record[6 * (i + 1):6 * (i + 2)])
            for i, (name, units, text) in enumerate(DIAGNOSTICS)
        }
        ports.scalar("mode", 0, OUTPUT, None, "0 off, 1 adaptive, 2 experience")
        ports.scalar("funnel_violation", False, OUTPUT, None, "|e1| >= beta in some DOF during the last step")
        ports.scalar("funnel_violations", 0, OUTPUT, None, "steps with a funnel violation so far")
        ports.scalar("switch_time", -1.0, OUTPUT, "s", "time of the switch to experience (-1 before)")
        ports.scalar("broadcasts", 0, OUTPUT, None, "weight broadcasts so far, the one at t0 included; without "
                     "triggering every change of the weights in use (each adaptive step, the switch to W_bar) is one")
        # fixed pointers (D62): the port arrays themselves, updated in place at every doStep
        PointerOutput(self, "W_hat", self.W_hat, "W_hat as one float64 buffer (order of the W_hat[j,k] ports)",
                      fixed=True)
        self.W_sum_pointer = PointerInput(self, "W_sum", 6 * nodes,
                                          "W_sum from the master's float64 buffer (order of the W_sum[j,k] ports)")
        # the per-step signals have the same path (issue 12: no fmi2SetReal / fmi2GetReal per step)
        self.reference_pointer = PointerInput(self, "reference", 12,
                                              "eta_d then eta_d_dot from the master's float64 buffer",
                                              ports=(self.eta_d, self.eta_d_dot))
        self.eta_pointer = PointerInput(self, "eta", 6, "eta from the master's float64 buffer", ports=(self.eta,))
        PointerOutput(self, "tau", self.tau, "tau as one float64 buffer (order of the tau[i] ports)", fixed=True)
        # the Integers a master reads every step, each mirrored as one float64 behind a fixed pointer (D62)
        self._counts = np.zeros(len(COUNTS))
        for i, name in enumerate(COUNTS):
            PointerOutput(self, name, self._counts[i:i + 1], f"{name} as one float64", fixed=True)
        # what a results table records, read with one fmi2GetInteger a row (issue 12)
        GatheredOutput(self, "record", [self.tau, *self.diagnostics.values()],
                       f"tau, {', '.join(self.diagnostics)} as one float64 buffer (in this order)", refresh,
                       buffer=self._record)
        self.core = None
        self.trigger = None  # EventTrigger, or None without triggering
        self._stale = False

    def exit_initialization_mode(self):
        try:
            params, experience_file = controller_from_parameters(self.ports.parameters())
            experience = Experience.load(experience_file, params.network) if experience_file else None
            self.core = ControllerCore(params, experience)
            self.tau[:] = self.core.initialize(self.time, self.eta.copy(), self.eta_d.copy(), self.eta_d_dot.copy())
            self.trigger = make_trigger(trigger_from_parameters(self.ports.parameters()), self.time, self.core.weights)
            self.broadcasts = 1
        except Exception as err:  # ParameterError, ExperienceError, FunnelError
            fail(self, f"{self.instance_name}: {err}")
        self._publish()

    def do_step(self, current_time, step_size):
        core = self.core
        was_adapting, was_violated = core.mode, self.funnel_violation
        # an exception here (a wrong pointer buffer, tau not finite) moves no state: the step wrapper logs it
        self.reference_pointer.read()
        self.eta_pointer.read()
        shared = self.W_sum_pointer.view()  # the master's buffer, or None: the Real ports
        W_sum = self.W_sum if shared is None else shared.reshape(self.W_sum.shape)
        problem = self._input_problem(W_sum, was_adapting == MODE_ADAPTIVE)
        if problem is not None:
            return self.refuse_step(f"{problem} at t = {current_time:.6g} s")
        tau = core.step(current_time, step_size, self.eta, self.eta_d, self.eta_d_dot, W_sum, self.degree)
        self.tau[:] = tau
        self.time = current_time + step_size
        # the event check, at the end of the step on the updated weights (docs/deviations.md D38)
        trigger = self.trigger
        if trigger is None:
            if core.mode == MODE_ADAPTIVE or core.mode != was_adapting:  # the weights in use moved
                self.broadcasts += 1
        elif trigger.update(self.time, core.weights):
            self.broadcasts = trigger.broadcasts
        self._publish()
        if self.funnel_violation and not was_violated:
            dofs = ", ".join(DOF_NAMES[j] for j in np.flatnonzero(core.violated))
            self.log(f"{self.instance_name}: funnel violation at t = {current_time:.6g} s in {dofs}: "
                     f"|e1| >= beta; e1/beta saturated at +-{core.params.ratio_limit}", Fmi2Status.warning)
        if core.mode != was_adapting:
            return self._on_switch()
        return True

    def _input_problem(self, W_sum, adapting: bool) -> str | None:
        """The first input that is not finite, named, or None; the neighbour sums only while ``adapting``
        (the only mode that reads them). A sum tests the signals, a dot product the 1,200 sums (0.6 us, no
        overflow warning); a sum or a square of finite values that overflows only sends the test to the
        exact path."""
        flat = W_sum.reshape(-1)
        if math.isfinite(sum(self._signals.tolist()) + self.degree) and (
                not adapting or math.isfinite(np.dot(flat, flat))):
            return None
        named = [("eta", self.eta), ("eta_d", self.eta_d), ("eta_d_dot", self.eta_d_dot), ("degree", self.degree)]
        return non_finite_input(named + ([("W_sum", W_sum)] if adapting else []))

    def _on_switch(self) -> bool:
        self.log(f"{self.instance_name}: learning window closed, experience mode from t = {self.core.switch_time:.6g} s")
        if self.experience_out:
            try:
                path = self.core.experience(source=self.instance_name).save(self.experience_out)
            except OSError as err:
                self.log(f"{self.instance_name}: experience_out: cannot write {self.experience_out}: {err.strerror}",
                         Fmi2Status.error)
                return False
            self.log(f"{self.instance_name}: experience written to {path}")
        return True

    def _publish(self):
        core = self.core
        self.mode = core.mode
        self.funnel_violation = core.funnel_violated
        self.funnel_violations = core.violations
        self.switch_time = core.switch_time if core.switch_time == core.switch_time else -1.0
        # eagerly: the W_hat.base pointer serves this buffer without a get call
        self.W_hat[:] = published(self.trigger, core.weights).ravel()
        self._stale = True
        self._mirror_counts()

    def _mirror_counts(self):
        counts = self._counts  # (one item at a time: a third of a slice assignment's cost)
        counts[0], counts[1], counts[2] = self.broadcasts, self.mode, self.funnel_violations

    def _set_fmu_state(self, state):
        super()._set_fmu_state(state)
        self._mirror_counts()  # the mirrors are not part of the state: they follow the restored Integers

    def _refresh(self):
        if self._stale:
            self._record[6:] = self.core.diagnostics()  # the diagnostic ports, in the order of DIAGNOSTICS
            self._stale = False
