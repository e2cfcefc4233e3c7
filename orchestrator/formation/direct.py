"""The same formation without FMI: the core classes called directly, in one process.

:func:`run_direct` runs a scenario with the maths the FMUs wrap (``PlantModel``,
``FormationController``, the leader's trajectory), the same parameter values (the FMUs'
modelDescription defaults plus the scenario's overrides, mapped by the same factories the
FMU adapters use), the same stepping order and weight exchange. It is the reference for
the FMI overhead (benchmarks/) and for the co-simulation's numbers (tests/test_direct.py).

No FMU is built: the parameter values are the initial values of the same system structure
(:func:`orchestrator.formation.structure.formation`), checked against modelDescriptions
read from the slave scripts themselves (:func:`orchestrator.tooling.build.source_model_description`).
"""

from __future__ import annotations

import time as wallclock
from dataclasses import dataclass

import numpy as np

from auh_formation.broadcast import make_trigger, published, trigger_from_parameters
from auh_formation.controller import MODE_ADAPTIVE, FormationController, controller_from_parameters
from auh_formation.learning import Experience
from auh_formation.parameters import group
from auh_formation.plant import plant_from_parameters
from auh_formation.trajectories import trajectory_from_parameters

from ..tooling.build import FMU_SOURCES, FMUS, controller_spec, source_model_description
from .monitor import ErrorMaxima
from .network import Channel, consensus_error
from .scenario import Scenario, ScenarioError, load_scenario
from .structure import Formation, formation


@dataclass
class DirectResult:
    steps: int
    wall_time: float
    maxima: ErrorMaxima
    states: np.ndarray  # final [eta, nu] per agent
    history: dict | None  # time, eta, F, F_hat, d_hat (n, agents, 6), eta_d (n, 6) at the output interval
    controllers: list
    triggers: list  # EventTrigger or None per agent (auh_formation.broadcast)
    channel: Channel  # the network (orchestrator.formation.network), with its counters


def defaults(md) -> dict:
    """Start values of every parameter of a modelDescription, typed."""
    out = {}
    for v in md.modelVariables:
        if v.causality == "parameter" or (v.causality == "local" and v.variability == "constant"):
            kind = {"Real": float, "Integer": int, "Boolean": lambda s: s in (True, "true", "1", 1), "String": str}[v.type]
            out[v.name] = kind(v.start) if v.start is not None else ""
    return out


def direct_formation(scenario: Scenario) -> Formation:
    """The scenario's formation over the built-in FMUs' modelDescriptions, read from the sources."""
    custom = [role for role, path in scenario.fmus.items() if path is not None]
    if custom:
        raise ScenarioError(f"fmus.{custom[0]}: the run without FMI uses the built-in models only")
    specs = {"leader": FMUS["leader"], "plant": FMUS["auh_plant"], "controller": controller_spec(scenario.controller_nodes)}
    descriptions = {role: source_model_description(spec) for role, spec in specs.items()}
    return formation(scenario, {role: FMU_SOURCES / spec.name for role, spec in specs.items()}, descriptions)


def run_direct(scenario: Scenario | str, record: bool = False) -> DirectResult:
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    system = direct_formation(scenario)
    values = {s.name: group({**defaults(system.descriptions[system.roles[s.name]]), **s.initial_values})
              for s in system.structure.simulators}
    t0, h = scenario.start_time, scenario.step_size
    leader = trajectory_from_parameters(values["leader"], FMU_SOURCES / "leader" / "resources")
    plants, x, controllers, triggers = [], [], [], []
    eta_d, eta_d_dot, _ = leader(t0)
    for agent in system.agents:
        model, x0, substeps = plant_from_parameters(values[agent.plant])
        plants.append((model, substeps))
        x.append(x0)
        params, experience_file = controller_from_parameters(values[agent.controller])
        experience = Experience.load(experience_file, params.network) if experience_file else None
        ctrl = FormationController(params, experience)
        ctrl.initialize(t0, x0[:6], eta_d, eta_d_dot)
        controllers.append(ctrl)
        triggers.append(make_trigger(trigger_from_parameters(values[agent.controller]), t0, ctrl.weights))
    A = system.adjacency
    degrees = A.sum(axis=1)
    taus = [c.tau.copy() for c in controllers]
    maxima = ErrorMaxima(np.array([a.offset for a in system.agents]),
                         [c.params.t_f for c in controllers], [c.params.t_b for c in controllers])
    history = {"time": [], "eta": [], "eta_d": [], "F": [], "F_hat": [], "d_hat": [], "consensus": []} if record else None
    W_sum = [None] * len(controllers)
    channel = Channel(scenario.network, A, scenario.exchange_period, t0, published_weights(triggers, controllers))
    counts = np.ones(len(controllers), dtype=np.int64)  # each controller FMU's `broadcasts` output
    carried = None  # the counts the master read at the last exchange (none yet: all are new)
    gauss_seidel = scenario.algorithm == "gauss-seidel"
    wall0 = wallclock.perf_counter()

    def observe(t, eta_d):
        eta = np.array([xi[:6] for xi in x])
        maxima.update(t, eta, eta_d)
        if record and round((t - t0) / h) % scenario.output_every == 0:
            history["time"].append(t)
            history["eta"].append(eta)
            history["eta_d"].append(eta_d)
            history["F"].append([model.lumped_uncertainty(xi[:6], xi[6:]) for (model, _), xi in zip(plants, x)])
            history["F_hat"].append([c.F_hat.copy() for c in controllers])
            history["d_hat"].append([c.d_hat.copy() for c in controllers])
            history["consensus"].append(consensus_error(np.array([c.weights for c in controllers])))

    observe(t0, eta_d)
    for k in range(scenario.steps):
        t = t0 + k * h
        if k % scenario.exchange_every == 0:
            # as the master's exchange: a controller broadcasts when its counter moved; the
            # channel runs at every exchange instant (delayed messages arrive without a broadcast)
            sent = np.ones(len(controllers), dtype=bool) if carried is None else counts != carried
            carried = counts.copy()
            W_sum = [row.reshape(6, -1) for row in channel.exchange(t, published_weights(triggers, controllers), sent)]
        modes = [c.mode for c in controllers]
        new = [c.step(t, h, x[i][:6], eta_d, eta_d_dot, W_sum[i], degrees[i]) for i, c in enumerate(controllers)]
        for i, (b, c) in enumerate(zip(triggers, controllers)):  # the event check at the end of the step, as in the FMU
            counts[i] = broadcast_count(b, c, modes[i], counts[i], t + h)
        applied = new if gauss_seidel else taus
        for i, (model, substeps) in enumerate(plants):
            x[i] = model.step(t, x[i], applied[i], h, substeps)
        taus = new
        # the leader FMU's own clock is t_k + h, as FMI hands it (not t0 + (k + 1) h)
        eta_d, eta_d_dot, _ = leader(t + h)
        observe(t + h, eta_d)
    wall = wallclock.perf_counter() - wall0
    if record:
        history = {k: np.array(v) for k, v in history.items()}
    return DirectResult(scenario.steps, wall, maxima, np.array(x), history, controllers, triggers, channel)


def broadcast_count(trigger, controller, mode_before: int, count: int, t: float) -> int:
    """The controller FMU's ``broadcasts`` output after a step ending at ``t`` (s).

    With triggering the trigger's count (after its check at ``t``); without, ``count + 1``
    when the weights in use moved (an adaptive step, or the switch to ``W_bar``).
    """
    if trigger is not None:
        trigger.update(t, controller.weights)
        return trigger.broadcasts
    moved = controller.mode == MODE_ADAPTIVE or controller.mode != mode_before
    return count + 1 if moved else count


def published_weights(triggers: list, controllers: list) -> np.ndarray:
    """What each AUH publishes (its last broadcast with triggering), one flattened row per AUH."""
    return np.array([published(b, c.weights).ravel() for b, c in zip(triggers, controllers)])
