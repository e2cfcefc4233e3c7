"""The master algorithm: fixed-step co-simulation of a :class:`SystemStructure`.

Time is ``t_k = start + k h`` (no accumulated drift). Each macro step ``k``:

1. **Weight exchange** (every ``exchange_every`` steps, while any controller adapts):
   read every controller's ``W_hat``, write ``W_sum_i = sum_k a_ik W_hat_k``. All
   controllers see their neighbours' weights of the same instant ``t_k``.
2. **Stepping**, by the chosen algorithm:

   * ``jacobi``: every instance reads its inputs (the outputs at ``t_k``), then all
     step. The plant's ``tau`` is the controller's output of the previous step, a
     one-step delay (``h``) in the control loop.
   * ``gauss-seidel``: instances step in order (each agent's controller, then its
     plant, then the leader), each reading its inputs just before it steps. The
     plant applies the ``tau`` computed from ``y(t_k)``: no delay, as in a
     monolithic simulation.
3. **Observers** see the new outputs at ``t_{k+1}`` (recorder, tracking monitor).

A failure of an FMU (error status, exception, non-finite output) raises
:class:`~orchestrator.slave.SimulationError`; :meth:`Execution.run` catches it and
KeyboardInterrupt, and reports how far the run got.
"""

from __future__ import annotations

import time as wallclock
from dataclasses import dataclass

import numpy as np

from .interrupts import interrupt_requested
from .slave import RealBlock, SimulationError, Slave
from .system import SystemStructure, vector


@dataclass
class Outcome:
    completed: bool
    steps: int  # completed macro steps
    time: float  # simulated time reached
    wall_time: float
    error: str | None = None
    interrupted: bool = False
    mid_step: bool = False  # stopped inside a step: some instances are already at the next time


class Transfer:
    """One connection on the raw data path: a source block and a target block."""

    def __init__(self, source: RealBlock, target: RealBlock):
        self.source, self.target = source, target

    def __call__(self, t: float) -> None:
        self.target.set(t, self.source.get(t))


class Execution:
    """Runs a system structure on instantiated slaves (see the module docstring).

    Parameters
    ----------
    system : SystemStructure
    slaves : dict[str, Slave]
        Instantiated and initialized slaves by instance name.
    start_time, step_size : float
    algorithm : str
        ``"jacobi"`` or ``"gauss-seidel"``.
    exchange_every : int
        Weight exchange period in steps.
    observers : list
        Objects with ``observe(k, t)`` called after every step (and at ``k = 0``).
    """

    def __init__(self, system: SystemStructure, slaves: dict[str, Slave], start_time: float, step_size: float,
                 algorithm: str, exchange_every: int, observers=()):
        self.system, self.slaves = system, slaves
        self.start, self.h = start_time, step_size
        self.exchange_every = exchange_every
        self.observers = list(observers)
        self.transfers = {name: [] for name in slaves}  # incoming transfers per target instance
        for c in system.connections:
            src = slaves[c.source].block(c.source_variables)
            dst = slaves[c.target].block(c.target_variables)
            self.transfers[c.target].append(Transfer(src, dst))
        self.gauss_seidel = algorithm == "gauss-seidel"
        self.order = [n for a in system.agents for n in (a.controller, a.plant)] + ["leader"]
        self._setup_exchange()

    def _setup_exchange(self) -> None:
        system = self.system
        controllers = [self.slaves[a.controller] for a in system.agents]
        self.exchange_enabled = system.nodes > 0
        if not self.exchange_enabled:
            return
        out_names, in_names = system.weight_ports
        self.W = np.zeros((len(controllers), len(out_names)))
        self.W_sum = np.zeros_like(self.W)
        self.weight_out = [c.block(out_names) for c in controllers]
        self.weight_in = [c.block(in_names) for c in controllers]
        self.mode_readers = [c.integer_reader("mode") for c in controllers if "mode" in c.variables]
        self.adapting = True  # (the degrees are inputs set once, at initialization)

    def exchange(self, t: float) -> None:
        """Weight exchange over the graph (step 1 of the module docstring)."""
        if self.mode_readers:
            self.adapting = any(read(t) == 1 for read in self.mode_readers)
        if not self.adapting:
            return
        for i, block in enumerate(self.weight_out):
            self.W[i] = block.get(t)
        np.matmul(self.system.adjacency, self.W, out=self.W_sum)
        for i, block in enumerate(self.weight_in):
            block.set(t, self.W_sum[i])

    def step(self, k: int) -> None:
        """Macro step ``k``: from ``t_k = start + k h`` to ``t_{k+1}``."""
        t = self.start + k * self.h
        if self.exchange_enabled and k % self.exchange_every == 0:
            self.exchange(t)
        slaves, transfers, h = self.slaves, self.transfers, self.h
        for name in self.order:
            for transfer in transfers[name]:
                transfer(t)
            if self.gauss_seidel:  # each instance steps right after reading its inputs
                slaves[name].do_step(t, h)
        if not self.gauss_seidel:  # Jacobi: all read at t_k, then all step
            for name in self.order:
                slaves[name].do_step(t, h)

    def run(self, steps: int, progress=None) -> Outcome:
        """Run ``steps`` macro steps; never raises for FMU failures or Ctrl-C."""
        wall0 = wallclock.perf_counter()
        done, stepping = 0, False
        try:
            for obs in self.observers:
                obs.observe(0, self.start)
            for k in range(steps):
                if interrupt_requested():  # [reliability hook] Ctrl-C ends the run between steps
                    raise KeyboardInterrupt
                stepping = True
                self.step(k)
                stepping = False
                done = k + 1
                t_next = self.start + done * self.h
                for obs in self.observers:
                    obs.observe(done, t_next)
                if progress is not None:
                    progress(done, t_next)
            return Outcome(True, steps, self.start + steps * self.h, wallclock.perf_counter() - wall0)
        except (SimulationError, KeyboardInterrupt) as err:
            t_done = self.start + done * self.h
            interrupted = isinstance(err, KeyboardInterrupt)
            message = f"interrupted (Ctrl-C) at t = {t_done:.6g} s" if interrupted else str(err)
            return Outcome(False, done, t_done, wallclock.perf_counter() - wall0, message, interrupted, stepping)


class ErrorMaxima:
    """Per AUH and DOF, the largest ``|eta - eta_d - eta*|`` seen, in three phases.

    All steps, ``t > t_f`` and ``t > t_b`` (experience), ``t_f`` and ``t_b`` per agent.
    """

    def __init__(self, offsets: np.ndarray, t_f: np.ndarray, t_b: np.ndarray):
        self.offsets = np.asarray(offsets, float)
        n = len(self.offsets)
        self.max_all = np.zeros((n, 6))
        self.max_after_tf = np.zeros((n, 6))
        self.max_after_tb = np.zeros((n, 6))
        self.t_f, self.t_b = np.asarray(t_f, float), np.asarray(t_b, float)

    def update(self, t: float, eta: np.ndarray, eta_d: np.ndarray) -> None:
        e = np.abs(eta - eta_d - self.offsets)
        np.maximum(self.max_all, e, out=self.max_all)
        for maxima, start in ((self.max_after_tf, self.t_f), (self.max_after_tb, self.t_b)):
            after = t > start
            if after.all():
                np.maximum(maxima, e, out=maxima)
            elif after.any():  # e >= 0 and the maxima start at 0: masking by multiplication is exact
                np.maximum(maxima, e * after[:, None], out=maxima)


class TrackingMonitor(ErrorMaxima):
    """Observer: :class:`ErrorMaxima` at every step, from the plants' ``eta`` and the
    leader's ``eta_d`` (not from the controllers' own outputs)."""

    def __init__(self, system: SystemStructure, slaves: dict[str, Slave], t_f: np.ndarray, t_b: np.ndarray):
        super().__init__(np.array([a.offset for a in system.agents]), t_f, t_b)
        self.plants = [slaves[a.plant].block(vector("eta")) for a in system.agents]
        # the block the controllers' connection reads too, so one fmi2GetReal serves both
        self.leader = slaves["leader"].block(vector("eta_d") + vector("eta_d_dot"))
        self.eta = np.zeros((len(self.plants), 6))

    def observe(self, k: int, t: float) -> None:
        for i, plant in enumerate(self.plants):
            self.eta[i] = plant.get(t)
        self.update(t, self.eta, self.leader.get(t)[:6])
