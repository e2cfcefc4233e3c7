"""Event-triggered broadcasting of the network weights (issue 11).

The paper exchanges the weights continuously; its abstract calls the controller
event-triggered but prints no rule. Here an AUH broadcasts its weights ``W`` (the
weights in use: ``W_hat`` while adapting, ``W_bar`` with experience) only when they have
moved far enough from the last broadcast ``W_b``:

    ||W - W_b||_F >= trigger_abs + trigger_rel ||W||_F   and   t - t_b >= min_interval

(``t_b`` the time of the last broadcast; ``min_interval`` excludes Zeno behaviour) and
``||W - W_b||_F > 0`` (an unchanged value is never sent again). Between broadcasts the
neighbours see ``W_b``. The first broadcast is at ``t0``, so neighbours start from the
t0 weights (docs/deviations.md D37). The check runs once per controller step, at its
end, on the updated weights (D38).

Triggering is off when ``trigger_abs = trigger_rel = 0``: then nothing here runs and
the weight outputs carry ``W`` itself, as without the feature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError

#: Two times this close (s) count as equal in the ``min_interval`` test: times are sums
#: of steps (``t0 + k h``), so 0.1 s after a broadcast may read 0.09999999999999.
TIME_TOLERANCE = 1e-9

#: Unit and description of each trigger parameter, for the controller FMU and its docs.
TRIGGER_INFO: dict[str, tuple[str | None, str]] = {
    "trigger_abs": (None, "event trigger, absolute threshold on ||W_hat - W_b||_F (weights' own unit); "
                          "0 and trigger_rel = 0: no triggering, W_hat outputs carry W_hat every step"),
    "trigger_rel": ("1", "event trigger, relative threshold: broadcast when ||W_hat - W_b||_F >= "
                         "trigger_abs + trigger_rel ||W_hat||_F"),
    "min_interval": ("s", "event trigger, least time between two broadcasts (no Zeno behaviour)"),
}


@dataclass(frozen=True)
class TriggerParameters:
    """Thresholds of :class:`EventTrigger`.

    Parameters
    ----------
    trigger_abs : float
        Absolute threshold on ``||W - W_b||_F`` (the weights' unit), >= 0.
    trigger_rel : float
        Relative threshold (1), >= 0, multiplies ``||W||_F``.
    min_interval : float
        Least time between broadcasts (s), >= 0.
    """

    trigger_abs: float = 0.0
    trigger_rel: float = 0.0
    min_interval: float = 0.0

    def validate(self) -> None:
        """Raise :class:`ParameterError` naming the first negative or non-finite value."""
        for name in ("trigger_abs", "trigger_rel", "min_interval"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f"{name}: {value} must be a finite number >= 0 (0 = no such condition)")

    @property
    def enabled(self) -> bool:
        """Triggering is on when a threshold is positive."""
        return self.trigger_abs > 0.0 or self.trigger_rel > 0.0


def trigger_from_parameters(p) -> TriggerParameters:
    """Validated :class:`TriggerParameters` from a mapping with the controller FMU's names."""
    params = TriggerParameters(*(float(p[name]) for name in TRIGGER_INFO))
    params.validate()
    return params


def broadcast_due(W: np.ndarray, W_b: np.ndarray, elapsed: float, params: TriggerParameters) -> bool:
    """The trigger rule: is a broadcast of ``W`` due, ``elapsed`` s after the last one of ``W_b``?

    ``||W - W_b||_F >= trigger_abs + trigger_rel ||W||_F``, ``||W - W_b||_F > 0`` and
    ``elapsed >= min_interval`` (within :data:`TIME_TOLERANCE`).
    """
    if elapsed < params.min_interval - TIME_TOLERANCE:
        return False
    gap = _frobenius(W - W_b)
    return gap > 0.0 and gap >= params.trigger_abs + params.trigger_rel * _frobenius(W)


def _frobenius(W: np.ndarray) -> float:
    """``||W||_F``, as numpy.linalg.norm computes it (sqrt of the dot product), without its overhead."""
    w = W.ravel()
    return math.sqrt(float(w @ w))


class EventTrigger:
    """The broadcast state of one AUH: the last broadcast ``W_b``, its time and a counter.

    Parameters
    ----------
    params : TriggerParameters
        Validated on construction.
    t0 : float
        Start time (s): the first broadcast, of ``W0``.
    W0 : numpy.ndarray
        The weights at ``t0`` (copied).
    """

    def __init__(self, params: TriggerParameters, t0: float, W0: np.ndarray):
        params.validate()
        self.params = params
        self.W_b = np.array(W0, dtype=float)
        self.t_b = float(t0)
        self.broadcasts = 1

    def update(self, t: float, W: np.ndarray) -> bool:
        """Check the rule at ``t`` on ``W``; on a broadcast store ``W`` and count it. Returns whether it did."""
        if not broadcast_due(W, self.W_b, t - self.t_b, self.params):
            return False
        self.W_b[...] = W
        self.t_b = float(t)
        self.broadcasts += 1
        return True


def make_trigger(params: TriggerParameters, t0: float, W0: np.ndarray) -> EventTrigger | None:
    """An :class:`EventTrigger` broadcasting ``W0`` at ``t0``, or None when triggering is off."""
    return EventTrigger(params, t0, W0) if params.enabled else None


def published(trigger: EventTrigger | None, W: np.ndarray) -> np.ndarray:
    """What the neighbours see of the weights ``W``: the last broadcast, or ``W`` without triggering."""
    return W if trigger is None else trigger.W_b
