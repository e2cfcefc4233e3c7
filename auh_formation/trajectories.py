"""Reference trajectories of the virtual leader, with analytic derivatives.

Each trajectory maps time ``t`` (s) to ``(eta_d, eta_d_dot, eta_d_ddot)``, 6-vectors in
the earth frame (m and rad). Two families:

* :class:`Orbit`: ``centre + a sin(omega t) + b cos(omega t)`` per axis and a yaw ramp;
  the paper's Table 2 trajectory is :func:`paper_orbit`.
* :class:`TableTrajectory`: a C2 cubic spline through a table ``t, x, y, z, phi, theta, psi``
  (a mission planner's output, e.g. a lawnmower survey), differentiated exactly.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TABLE_COLUMNS = ("time", "x", "y", "z", "phi", "theta", "psi")


class TrajectoryError(ValueError):
    """A trajectory definition is invalid; the message names the field and the fix."""


@dataclass
class Orbit:
    """Periodic trajectory ``p_k(t) = c_k + a_k sin(omega t) + b_k cos(omega t)``, k = x, y, z.

    Roll and pitch are constant; yaw is ``psi_0 + psi_rate t`` (not wrapped, so it is
    continuous). Units: m, rad, rad/s.
    """

    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sin_amplitude: np.ndarray = field(default_factory=lambda: np.array([30.0, 20.0, 0.0]))
    cos_amplitude: np.ndarray = field(default_factory=lambda: np.array([20.0, -30.0, 0.0]))
    omega: float = 0.1
    phi: float = 0.0
    theta: float = 0.0
    psi_0: float = 0.0
    psi_rate: float = 0.1

    def __post_init__(self):
        for name in ("centre", "sin_amplitude", "cos_amplitude"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=float).reshape(3))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = self.omega
        s, c = math.sin(w * t), math.cos(w * t)
        a, b = self.sin_amplitude, self.cos_amplitude
        eta = np.empty(6)
        eta_dot = np.zeros(6)
        eta_ddot = np.zeros(6)
        eta[:3] = self.centre + a * s + b * c
        eta_dot[:3] = w * (a * c - b * s)
        eta_ddot[:3] = -w * w * (a * s + b * c)
        eta[3:] = (self.phi, self.theta, self.psi_0 + self.psi_rate * t)
        eta_dot[5] = self.psi_rate
        return eta, eta_dot, eta_ddot

    @property
    def period(self) -> float:
        return 2.0 * math.pi / abs(self.omega)


def paper_orbit() -> Orbit:
    """Table 2: ``eta_d = [30 sin 0.1t + 20 cos 0.1t, 20 sin 0.1t - 30 cos 0.1t, 0, 0, 0, 0.1t]``."""
    return Orbit()


class TableTrajectory:
    """C2 cubic spline through a pose table; derivatives are those of the spline.

    Outside ``[t_0, t_end]`` the pose is held at the end value with zero derivatives.

    Parameters
    ----------
    time : (n,) array
        Strictly increasing sample times (s), n >= 2.
    poses : (n, 6) array
        ``[x, y, z, phi, theta, psi]`` at each time (m, rad); angles must be unwrapped.
    """

    def __init__(self, time, poses):
        from scipy.interpolate import CubicSpline

        time = np.asarray(time, dtype=float)
        poses = np.asarray(poses, dtype=float)
        if time.ndim != 1 or time.size < 2:
            raise TrajectoryError("table: needs at least two rows")
        if poses.shape != (time.size, 6):
            raise TrajectoryError(f"table: poses must have shape ({time.size}, 6), got {poses.shape}")
        if not np.all(np.isfinite(time)) or not np.all(np.isfinite(poses)):
            raise TrajectoryError("table: contains a non-finite value")
        if np.any(np.diff(time) <= 0.0):
            row = int(np.flatnonzero(np.diff(time) <= 0.0)[0]) + 2
            raise TrajectoryError(f"table: time must increase strictly (row {row})")
        self.time = time
        self.spline = CubicSpline(time, poses, bc_type="natural")
        self._d1 = self.spline.derivative(1)
        self._d2 = self.spline.derivative(2)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if t <= self.time[0] or t >= self.time[-1]:
            end = self.time[0] if t <= self.time[0] else self.time[-1]
            return self.spline(end), np.zeros(6), np.zeros(6)
        return self.spline(t), self._d1(t), self._d2(t)

    @classmethod
    def from_csv(cls, path: str | Path) -> "TableTrajectory":
        """Read a CSV with the header ``time,x,y,z,phi,theta,psi`` (lines starting with # skipped)."""
        path = Path(path)
        try:
            with path.open(newline="") as f:
                rows = [r for r in csv.reader(line for line in f if not line.lstrip().startswith("#")) if r]
        except OSError as err:
            raise TrajectoryError(f"table_file: cannot read {path}: {err.strerror}") from None
        header = [h.strip() for h in rows[0]] if rows else []
        if tuple(header) != TABLE_COLUMNS:
            raise TrajectoryError(f"table_file: {path} must start with the header {','.join(TABLE_COLUMNS)}, got {','.join(header)}")
        try:
            data = np.array([[float(v) for v in r] for r in rows[1:]])
        except ValueError as err:
            raise TrajectoryError(f"table_file: {path}: {err}") from None
        if data.ndim != 2 or data.shape[1] != 7:
            raise TrajectoryError(f"table_file: {path}: every row needs 7 numbers")
        return cls(data[:, 0], data[:, 1:])


def waypoint_table(waypoints, speed: float, spacing: float = 10.0, start_time: float = 0.0) -> np.ndarray:
    """Rows ``t, x, y, z, 0, 0, psi`` along straight legs through 3-D waypoints.

    Each leg is sampled every ``spacing`` metres or less at the nominal ``speed``
    (m/s); the heading points along the leg (unwrapped) and is the mean of the two
    legs at a corner. Feed the rows to :class:`TableTrajectory`, whose spline rounds
    the corners.
    """
    p = np.asarray(waypoints, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise TrajectoryError("waypoints: give at least two [x, y, z] points")
    if speed <= 0.0 or spacing <= 0.0:
        raise TrajectoryError(f"speed, spacing: {speed} m/s and {spacing} m must be positive")
    legs = np.diff(p, axis=0)
    length = np.linalg.norm(legs, axis=1)
    if np.any(length == 0.0):
        raise TrajectoryError("waypoints: two consecutive waypoints coincide")
    heading = np.unwrap(np.arctan2(legs[:, 1], legs[:, 0]))
    rows = [(start_time, *p[0], heading[0])]
    t = start_time
    for k, (leg, L) in enumerate(zip(legs, length)):
        n = max(1, math.ceil(L / spacing))
        for j in range(1, n + 1):
            corner = j == n and k + 1 < len(legs)
            psi = 0.5 * (heading[k] + heading[k + 1]) if corner else heading[k]
            rows.append((t + j * L / n / speed, *(p[k] + leg * j / n), psi))
        t += L / speed
    rows = np.array(rows)
    return np.column_stack([rows[:, :4], np.zeros((len(rows), 2)), rows[:, 4]])


TRAJECTORIES = ("orbit", "table")


def trajectory_from_parameters(p, resources: str | Path | None = None):
    """The leader FMU's reference from its parameters grouped by name.

    ``trajectory = "orbit"`` uses ``centre``, ``sin_amplitude``, ``cos_amplitude``,
    ``omega``, ``phi``, ``theta``, ``psi_0``, ``psi_rate``; ``"table"`` reads ``table_file``,
    a relative path being looked up in ``resources`` first, then the working directory.
    """
    kind = p["trajectory"]
    if kind == "orbit":
        omega = float(p["omega"])
        if not math.isfinite(omega) or omega == 0.0:
            raise TrajectoryError(f"omega: {omega} rad/s must be finite and non-zero")
        for name in ("centre", "sin_amplitude", "cos_amplitude", "phi", "theta", "psi_0", "psi_rate"):
            values = np.atleast_1d(np.asarray(p[name], float))
            if not np.all(np.isfinite(values)):
                j = int(np.flatnonzero(~np.isfinite(values))[0])
                raise TrajectoryError(f"{name}{f'[{j + 1}]' if values.size > 1 else ''}: {values[j]} must be finite")
        amplitude = sum(np.abs(np.asarray(p[name], float)).sum() for name in ("sin_amplitude", "cos_amplitude"))
        if not math.isfinite(omega * omega * amplitude):  # eta_d_ddot = -omega^2 (amplitudes) would overflow
            raise TrajectoryError(f"omega: {omega} rad/s makes the acceleration omega^2 x amplitude overflow; "
                                  "use a realistic orbit frequency")
        return Orbit(np.array(p["centre"], float), np.array(p["sin_amplitude"], float), np.array(p["cos_amplitude"], float),
                     omega, float(p["phi"]), float(p["theta"]), float(p["psi_0"]), float(p["psi_rate"]))
    if kind == "table":
        path = Path(p["table_file"])
        if not path.is_absolute() and resources and (Path(resources) / path).exists():
            path = Path(resources) / path
        return TableTrajectory.from_csv(path)
    raise TrajectoryError(f"trajectory: {kind!r} is not one of {', '.join(TRAJECTORIES)}")
