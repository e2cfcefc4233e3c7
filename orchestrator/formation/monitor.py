"""Tracking errors of the formation, ``e1 = eta - eta_d - eta*`` per AUH and DOF, as maxima.

:class:`ErrorMaxima` is the arithmetic (shared with the run without FMI);
:class:`TrackingMonitor` is the observer that feeds it from the plants' and the leader's
outputs at every step (never from the controllers' own outputs).
"""

from __future__ import annotations

import numpy as np


class ErrorMaxima:
    """Per AUH and DOF, the largest ``|eta - eta_d - eta*|`` seen (m, rad), in three phases.

    All steps, ``t > t_f`` and ``t > t_b`` (experience), ``t_f`` and ``t_b`` per agent (s).
    """

    def __init__(self, offsets: np.ndarray, t_f: np.ndarray, t_b: np.ndarray):
        self.offsets = np.asarray(offsets, float)
        n = len(self.offsets)
        self.max_all = np.zeros((n, 6))
        self.max_after_tf = np.zeros((n, 6))
        self.max_after_tb = np.zeros((n, 6))
        self.t_f, self.t_b = np.asarray(t_f, float), np.asarray(t_b, float)
        self._e = np.zeros((n, 6))
        # per phase: its maxima, its start per agent, and the first and last start (a float
        # comparison per step decides whether none, some or all agents are in the phase)
        self._phases = [(maxima, start, float(start.min(initial=np.inf)), float(start.max(initial=-np.inf)))
                        for maxima, start in ((self.max_after_tf, self.t_f), (self.max_after_tb, self.t_b))]

    def update(self, t: float, eta: np.ndarray, eta_d: np.ndarray) -> None:
        e = self._e  # in place: this runs at every step
        np.subtract(eta, eta_d, out=e)
        np.subtract(e, self.offsets, out=e)
        np.abs(e, out=e)
        np.maximum(self.max_all, e, out=self.max_all)
        for maxima, start, first, last in self._phases:
            if t > last:
                np.maximum(maxima, e, out=maxima)
            elif t > first:  # e >= 0 and the maxima start at 0: masking by multiplication is exact
                np.maximum(maxima, e * (t > start)[:, None], out=maxima)


class TrackingMonitor(ErrorMaxima):
    """Observer: :class:`ErrorMaxima` at every step from raw blocks of the plants' ``eta`` and
    the leader's ``eta_d`` (its first six values)."""

    def __init__(self, offsets, t_f, t_b, plants, leader):
        super().__init__(offsets, t_f, t_b)
        self.plants, self.leader = plants, leader
        self.eta = np.zeros((len(self.plants), 6))

    def observe(self, k: int, t: float) -> None:
        for i, plant in enumerate(self.plants):
            self.eta[i] = plant.get(t)
        self.update(t, self.eta, self.leader.get(t)[:6])
