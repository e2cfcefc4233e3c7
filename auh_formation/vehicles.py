"""Vehicle parameter sets for the AUH plant.

The paper takes its AUH model "from [14]" and prints no numbers, and no public source of
the disc-shaped AUH's hydrodynamic coefficients exists (docs/method.md section 1.2). The
default set is therefore a documented surrogate; see ``docs/vehicles.md`` for the derivation
of every number. Each field maps onto FMU parameters of the same name (vectors as
``name[1]..name[n]``), so a user can load any vehicle without code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from .errors import ParameterError
from .hydrodynamics import rigid_body_mass

RHO_SEAWATER = 1025.0  # kg/m^3
G_N = 9.81  # m/s^2


@dataclass
class Vehicle:
    """Physical parameters of one vehicle (SI units, body frame, z down).

    Attributes
    ----------
    m : float
        Mass (kg).
    Ix, Iy, Iz, Ixy, Ixz, Iyz : float
        Inertia about the centre of gravity (kg m^2), Fossen's sign convention
        ``I_g = [[Ix, -Ixy, -Ixz], [-Ixy, Iy, -Iyz], [-Ixz, -Iyz, Iz]]``.
    r_g, r_b : (3,) array
        Centres of gravity and buoyancy relative to the body origin CO (m).
    W, B : float
        Weight and buoyancy (N).
    M_A : (6,) array
        Diagonal added mass ``-[X_udot, Y_vdot, Z_wdot, K_pdot, M_qdot, N_rdot]`` (kg, kg m^2).
    D_lin : (6,) array
        Linear damping ``-[X_u, Y_v, Z_w, K_p, M_q, N_r]`` (N s/m, N m s/rad).
    D_quad : (6,) array
        Quadratic damping ``-[X_u|u|, ..., N_r|r|]`` (N s^2/m^2, N m s^2/rad^2).
    """

    m: float
    Ix: float
    Iy: float
    Iz: float
    Ixy: float = 0.0
    Ixz: float = 0.0
    Iyz: float = 0.0
    r_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    r_b: np.ndarray = field(default_factory=lambda: np.zeros(3))
    W: float = 0.0
    B: float = 0.0
    M_A: np.ndarray = field(default_factory=lambda: np.zeros(6))
    D_lin: np.ndarray = field(default_factory=lambda: np.zeros(6))
    D_quad: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self):
        for name, size in VECTOR_FIELDS.items():
            setattr(self, name, np.array(getattr(self, name), dtype=float).reshape(size))

    @property
    def I_g(self) -> np.ndarray:
        """Inertia tensor about the CG (kg m^2)."""
        return np.array(
            [
                [self.Ix, -self.Ixy, -self.Ixz],
                [-self.Ixy, self.Iy, -self.Iyz],
                [-self.Ixz, -self.Iyz, self.Iz],
            ]
        )

    @property
    def M_RB(self) -> np.ndarray:
        return rigid_body_mass(self.m, self.r_g, self.I_g)

    @property
    def M(self) -> np.ndarray:
        """System inertia matrix ``M = M_RB + M_A`` about CO."""
        return self.M_RB + np.diag(self.M_A)

    def validate(self) -> None:
        """Raise :class:`ParameterError` naming the first invalid parameter."""
        for f in fields(self):
            value = np.asarray(getattr(self, f.name), dtype=float)
            if not np.all(np.isfinite(value)):
                raise ParameterError(f"{f.name}: value {value} is not finite; give a finite number")
        if self.m <= 0.0:
            raise ParameterError(f"m: mass {self.m} kg must be positive")
        for name in ("W", "B"):
            if getattr(self, name) < 0.0:
                raise ParameterError(f"{name}: {getattr(self, name)} N must be >= 0")
        for name in ("M_A", "D_lin", "D_quad"):
            value = getattr(self, name)
            bad = np.flatnonzero(value < 0.0)
            if bad.size:
                i = int(bad[0])
                raise ParameterError(
                    f"{name}[{i + 1}]: {value[i]} is negative; {name} holds the positive "
                    "coefficients (e.g. D_lin = -X_u), so it must be >= 0 for a passive vehicle"
                )
        self._validate_rigid_body_inertia()
        M = self.M
        eig = np.linalg.eigvalsh(0.5 * (M + M.T))
        if eig[0] <= 0.0:
            raise ParameterError(
                f"m, I*, r_g, M_A: M = M_RB + M_A is not positive definite (smallest "
                f"eigenvalue {eig[0]:.4g}); check the inertia (Ix, Iy, Iz > 0 and the "
                "triangle inequalities) and the added mass"
            )

    def _validate_rigid_body_inertia(self) -> None:
        """The rigid body on its own, before any added mass: ``Ix, Iy, Iz > 0``, ``I_g``
        positive definite and its principal moments ``I1 <= I2 <= I3`` with ``I1 + I2 >= I3``
        (true of every mass distribution). The added mass ``M_A`` may keep ``M`` positive
        definite with a negative ``Ix``; that vehicle still does not exist."""
        for name in ("Ix", "Iy", "Iz"):
            value = getattr(self, name)
            if value <= 0.0:
                raise ParameterError(f"{name}: moment of inertia {value} kg m^2 must be positive (the rigid body's "
                                     "own inertia about the CG, without added mass)")
        principal = np.linalg.eigvalsh(self.I_g)
        if principal[0] <= 0.0:
            raise ParameterError(f"Ixy, Ixz, Iyz: the rigid-body inertia tensor I_g is not positive definite (smallest "
                                 f"principal moment {principal[0]:.4g} kg m^2); the products of inertia are too large")
        if principal[0] + principal[1] < principal[2] * (1.0 - 1e-12):
            raise ParameterError(f"Ix, Iy, Iz: principal moments {principal[0]:.4g}, {principal[1]:.4g}, "
                                 f"{principal[2]:.4g} kg m^2 break the triangle inequality I1 + I2 >= I3 that every "
                                 "rigid body satisfies")

    def to_parameters(self) -> dict[str, float]:
        """FMU parameter names and values, vectors flattened as ``name[i]`` (1-based)."""
        out: dict[str, float] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in VECTOR_FIELDS:
                for i, v in enumerate(value, start=1):
                    out[f"{f.name}[{i}]"] = float(v)
            else:
                out[f.name] = float(value)
        return out


VECTOR_FIELDS = {"r_g": 3, "r_b": 3, "M_A": 6, "D_lin": 6, "D_quad": 6}

_TRANS_ROT = lambda t, r: (t, t, t, r, r, r)  # noqa: E731 - units of a 6-DOF vector

#: Unit(s) and description of each :class:`Vehicle` field, for the FMU and its docs.
PARAMETER_INFO: dict[str, tuple[str | tuple[str, ...], str]] = {
    "m": ("kg", "mass"),
    "Ix": ("kg.m2", "moment of inertia about the CG, body x"),
    "Iy": ("kg.m2", "moment of inertia about the CG, body y"),
    "Iz": ("kg.m2", "moment of inertia about the CG, body z"),
    "Ixy": ("kg.m2", "product of inertia about the CG, xy (Fossen sign convention)"),
    "Ixz": ("kg.m2", "product of inertia about the CG, xz (Fossen sign convention)"),
    "Iyz": ("kg.m2", "product of inertia about the CG, yz (Fossen sign convention)"),
    "r_g": ("m", "centre of gravity relative to the body origin CO, body frame"),
    "r_b": ("m", "centre of buoyancy relative to the body origin CO, body frame"),
    "W": ("N", "weight m g"),
    "B": ("N", "buoyancy rho g volume"),
    "M_A": (_TRANS_ROT("kg", "kg.m2"), "diagonal added mass -[X_udot, Y_vdot, Z_wdot, K_pdot, M_qdot, N_rdot]"),
    "D_lin": (_TRANS_ROT("N.s/m", "N.m.s/rad"), "linear damping -[X_u, Y_v, Z_w, K_p, M_q, N_r]"),
    "D_quad": (
        _TRANS_ROT("N.s2/m2", "N.m.s2/rad2"),
        "quadratic damping -[X_u|u|, Y_v|v|, Z_w|w|, K_p|p|, M_q|q|, N_r|r|]",
    ),
}


def oblate_spheroid_added_mass(a: float, c: float, rho: float) -> np.ndarray:
    """Added mass of an oblate spheroid with semi-axes ``a = b > c`` (Lamb 1932, sec. 373).

    Returns ``[A11, A22, A33, A44, A55, A66]`` with the symmetry axis along body z.
    """
    e = math.sqrt(1.0 - (c / a) ** 2)
    s = math.sqrt(1.0 - e * e) / e**3 * math.asin(e)
    alpha0 = s - (1.0 - e * e) / (e * e)  # = beta0 (equatorial axes)
    gamma0 = 2.0 / (e * e) - 2.0 * s  # polar axis
    mass = rho * 4.0 / 3.0 * math.pi * a * a * c
    a_edge = alpha0 / (2.0 - alpha0) * mass
    a_face = gamma0 / (2.0 - gamma0) * mass
    d2 = a * a - c * c
    a_rock = 0.2 * d2 * d2 * (gamma0 - alpha0) / (2.0 * d2 + (a * a + c * c) * (alpha0 - gamma0)) * mass
    return np.array([a_edge, a_edge, a_face, a_rock, a_rock, 0.0])


def _disc(stabilised: bool) -> Vehicle:
    """300-kg disc surrogate: oblate spheroid, 1.2 m diameter, 0.4 m high, neutrally buoyant."""
    a, c = 0.6, 0.2
    m = RHO_SEAWATER * 4.0 / 3.0 * math.pi * a * a * c  # neutrally buoyant: 309.1 kg
    M_A = oblate_spheroid_added_mass(a, c, RHO_SEAWATER)
    D_lin = np.array([30.0, 30.0, 80.0, 20.0, 20.0, 10.0])
    # Quadratic drag 0.5 rho Cd A: edgewise Cd 0.6 on pi a c, face-on Cd 1.1 on pi a^2.
    x_uu = 0.5 * RHO_SEAWATER * 0.6 * math.pi * a * c
    z_ww = 0.5 * RHO_SEAWATER * 1.1 * math.pi * a * a
    D_quad = np.array([x_uu, x_uu, z_ww, 15.0, 15.0, 5.0])
    if stabilised:
        # Fins/shape stabilisation surrogate: the heave added mass is set to the edgewise
        # value, which removes the destabilising Munk moment (A33 - A11) u w, and the fins
        # add roll/pitch damping (docs/method.md section 1.2, docs/vehicles.md).
        M_A = M_A.copy()
        M_A[2] = M_A[0]
        D_lin[3:5] += 100.0
    W = m * G_N
    return Vehicle(
        m=m,
        Ix=m * (a * a + c * c) / 5.0,
        Iy=m * (a * a + c * c) / 5.0,
        Iz=2.0 * m * a * a / 5.0,
        r_g=np.array([0.0, 0.0, 0.05]),
        r_b=np.zeros(3),
        W=W,
        B=W,
        M_A=M_A,
        D_lin=D_lin,
        D_quad=D_quad,
    )


def _bluerov2_heavy() -> Vehicle:
    """BlueROV2 Heavy, von Benzon et al., J. Mar. Sci. Eng. 10(12) 1898, 2022, Table A1."""
    g, rho, volume, m = 9.82, 1000.0, 0.0134, 13.5
    return Vehicle(
        m=m,
        Ix=0.26,
        Iy=0.23,
        Iz=0.37,
        r_g=np.zeros(3),
        r_b=np.array([0.0, 0.0, -0.01]),
        W=m * g,
        B=rho * g * volume,
        M_A=np.array([6.36, 7.12, 18.68, 0.189, 0.135, 0.222]),
        D_lin=np.array([13.7, 0.0, 33.0, 0.0, 0.8, 0.0]),
        D_quad=np.array([141.0, 217.0, 190.0, 1.19, 0.47, 1.5]),
    )


#: Named parameter sets. ``paper_disc`` is the default of the plant FMU.
VEHICLES = {
    "paper_disc": lambda: _disc(stabilised=True),
    "disc_unstabilised": lambda: _disc(stabilised=False),
    "bluerov2_heavy": _bluerov2_heavy,
}

DEFAULT_VEHICLE = "paper_disc"


def vehicle(name: str = DEFAULT_VEHICLE) -> Vehicle:
    """A fresh copy of a named parameter set (see :data:`VEHICLES`)."""
    try:
        return VEHICLES[name]()
    except KeyError:
        raise ParameterError(
            f"vehicle: unknown parameter set {name!r}; choose one of {sorted(VEHICLES)}"
        ) from None
