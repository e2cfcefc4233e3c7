"""The formation as a system structure: the only module that knows what the FMUs are.

:func:`formation` turns a :class:`~orchestrator.formation.scenario.Scenario` into a generic
:class:`~orchestrator.master.structure.SystemStructure` with simulators ``leader``,
``<agent>_plant`` and ``<agent>_controller`` (parameters, initial values including
``eta_star``, ``experience_out`` and ``degree``), the connections

    leader.eta_d, leader.eta_d_dot -> <agent>_controller.eta_d, .eta_d_dot
    <agent>_plant.eta              -> <agent>_controller.eta
    <agent>_controller.tau         -> <agent>_plant.tau

and the weight exchange as one function: an
:class:`~orchestrator.master.functions.AdjacencySum` ``W_sum_i = sum_k a_ik W_hat_k`` over
the graph (an ideal network), or with a ``[network]`` table a
:class:`~orchestrator.formation.network.NetworkExchange` summing what each receiver last
received through the lossy, delayed channel; either is fed by every controller's ``W_hat``
(gated by its ``broadcasts`` counter when the FMU has one) and feeds every controller's
``W_sum``, through the pointer variables ``W_hat.base.*`` / ``W_sum.base.*`` when the FMU has
them. The FMUs never see the graph.

The :class:`Formation` it returns also answers what the generic master must not know:
the Gauss-Seidel order, which outputs to record, the tracking monitor, the initial-funnel
check, and the controllers' end-of-run figures. Parameter overrides are checked against
each FMU's modelDescription here, so a typo fails before anything runs.
"""

from __future__ import annotations

import difflib
import math
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from auh_formation.performance import first_outside
from auh_formation.pointer_ports import has_pointer

from ..master.algorithm import FixedStepAlgorithm
from ..master.functions import AdjacencySum
from ..master.structure import Connection, FunctionInput, FunctionOutput, Simulator, SystemStructure
from .monitor import TrackingMonitor
from .network import CommunicationMonitor, NetworkExchange, network_summary
from .scenario import Scenario, ScenarioError, master_agents_problem

DOF = 6
EXCHANGE = "weight_exchange"

#: Ports every FMU of a role must have (name, causality, size); size 0 = a scalar.
REQUIRED_PORTS = {
    "leader": [("eta_d", "output", DOF), ("eta_d_dot", "output", DOF)],
    "plant": [("tau", "input", DOF), ("eta", "output", DOF), ("eta0", "parameter", DOF), ("nu0", "parameter", DOF)],
    "controller": [
        ("eta", "input", DOF),
        ("eta_d", "input", DOF),
        ("eta_d_dot", "input", DOF),
        ("degree", "input", 0),
        ("tau", "output", DOF),
        ("eta_star", "parameter", DOF),
        ("experience_file", "parameter", 0),
        ("experience_out", "parameter", 0),
    ],
}

#: Variables recorded per role, if the FMU has them (vectors expand to [1..6]).
RECORDED = {
    "leader": ["eta_d", "eta_d_dot"],
    "plant": ["eta", "nu", "eta_dot", "F", "tau_d", "a_d"],
    "controller": ["tau", "e1", "z1", "z2", "beta", "x2_hat", "d_hat", "F_hat", "mode", "funnel_violations"],
}

#: The OSMP-style pointer output holding a role's recorded Reals in :data:`RECORDED`'s order, read
#: instead of them when the FMU has it and the Reals recorded are exactly those it holds.
RECORD_BINARY = {"plant": "record", "controller": "record", "leader": "reference"}

#: The controller's ``mode`` output in experience mode (weights in use: W_bar).
MODE_EXPERIENCE = 2

#: Integer output of a controller counting the changes of its W_hat outputs (gates the exchange).
REVISION = "broadcasts"

#: OSMP-style pointer variables of a controller for its W_hat outputs and W_sum inputs
#: (auh_formation.pointer_ports); the master uses them within its process when the FMU has them.
BINARY = ("W_hat", "W_sum")

#: The same for the per-step signals (no fmi2SetReal / fmi2GetReal per step): the controller's inputs
#: ``reference`` (eta_d, eta_d_dot) and ``eta`` and its output ``tau``, the plant's input ``tau`` and
#: output ``eta``, and the leader's output ``reference``. The outputs are fixed pointers (D62): read
#: once, after Initialization Mode.
SIGNAL_BINARY = {"controller": ("reference", "eta", "tau"), "plant": ("tau", "eta"), "leader": ("reference",)}


def vector(name: str, n: int = DOF) -> list[str]:
    return [f"{name}[{i + 1}]" for i in range(n)]


def weight_ports(nodes: int) -> tuple[list[str], list[str]]:
    """Names of the weight outputs and neighbour-sum inputs (``W_hat[j,k]``, ``W_sum[j,k]``)."""
    idx = [f"{j + 1},{k + 1}" for j in range(DOF) for k in range(nodes)]
    return [f"W_hat[{i}]" for i in idx], [f"W_sum[{i}]" for i in idx]


#: The parallel master's own work in a step besides its agents' (the leader, the observers, the weight
#: exchange's bookkeeping) less a worker's besides its agents' (its rows of the exchange, its publishing), in
#: agent steps: ``MASTER_WORK[0] + MASTER_WORK[1] * N`` for ``N`` agents, measured with the paper's settings
#: on 2 processes by ``benchmarks/bench_step.py`` (``master_work``, each process's work in its own agents'
#: steps: 0.23 at N = 4, 0.33 at 8, 0.36 at 16, 0.74 at 32, 1.36 at 64 with an even split; docs/deviations.md D67)
MASTER_WORK = (0.25, 0.016)


def master_work(agents: int) -> float:
    """``e`` of :data:`MASTER_WORK` for ``agents`` agents, in agent steps."""
    return MASTER_WORK[0] + MASTER_WORK[1] * agents


def master_share(agents: int, workers: int) -> int:
    """How many of ``agents`` the master of ``workers`` processes steps itself, so that it finishes its
    share of a step when the workers finish theirs: ``m`` with ``m + e = (agents - m) / (workers - 1)``,
    ``e`` the master's own work less a worker's in agent steps (:data:`MASTER_WORK`), rounded half up, kept from
    1 to ``agents - (workers - 1)`` (every worker steps one agent at least). One process steps them all."""
    if workers == 1:
        return agents
    share = math.floor((agents - (workers - 1) * master_work(agents)) / workers + 0.5)
    return min(max(share, 1), agents - (workers - 1))


def _even_split(n: int, parts: int) -> list[int]:
    """``n`` in ``parts`` sizes that differ by at most one, the larger first."""
    size, extra = divmod(n, parts)
    return [size + (1 if i < extra else 0) for i in range(parts)]


@dataclass
class AgentInstances:
    name: str
    plant: str
    controller: str
    offset: np.ndarray


@dataclass
class Formation:
    """A scenario's system structure and the formation knowledge around it."""

    scenario: Scenario
    structure: SystemStructure
    agents: list[AgentInstances]
    adjacency: np.ndarray
    nodes: int  # RBF nodes per sub-network (0 if the controllers have no weight ports)
    roles: dict[str, str]  # simulator -> leader | plant | controller
    fmus: dict[str, Path]  # role -> FMU
    descriptions: dict[str, object]  # role -> ModelDescription
    exchange: object = None  # the weight exchange function (AdjacencySum, NetworkExchange) or None

    def simulators(self, role: str) -> list[Simulator]:
        return [s for s in self.structure.simulators if self.roles[s.name] == role]

    @property
    def fmu_descriptions(self) -> dict[Path, object]:
        return {self.fmus[role]: md for role, md in self.descriptions.items()}

    def algorithm(self) -> FixedStepAlgorithm:
        """The scenario's algorithm; Gauss-Seidel steps each controller, then its plant, then the leader."""
        s = self.scenario
        return FixedStepAlgorithm(s.step_size, s.algorithm, s.start_time, [x.name for x in self.structure.simulators])

    def partition(self, workers: int) -> list[list[str]]:
        """The simulators of each of ``workers`` processes, the master's last: the agents in contiguous
        blocks, each agent's controller and plant together; the leader stays in the master. The master
        steps ``scenario.master_agents`` agents, by default :func:`master_share`'s, and the other
        processes the rest (sizes differ by at most one, the larger first). Contiguous blocks keep the
        Gauss-Seidel order within a worker and make every connection between processes one from the
        leader, which steps last (docs/deviations.md, D50 and D67)."""
        n = len(self.agents)
        if not 1 <= workers <= n:
            raise ScenarioError(f"simulation.workers: must be from 1 to the number of agents ({n}), got {workers}")
        own = self.scenario.master_agents
        if own is None or workers == 1:
            own = master_share(n, workers)
        elif problem := master_agents_problem(own, workers, n):
            raise ScenarioError(f"simulation.master_agents: {problem}")
        sizes = (_even_split(n - own, workers - 1) if workers > 1 else []) + [own]
        blocks, start = [], 0
        for size in sizes:
            blocks.append([name for a in self.agents[start:start + size] for name in (a.controller, a.plant)])
            start += size
        return blocks

    def recorded(self, execution) -> list[tuple]:
        """The recorder's columns: :data:`RECORDED` per role, leader first, then each agent's plant and
        controller, as ``(simulator, names)``, or ``(simulator, names, binary)`` where the FMU has the
        :data:`RECORD_BINARY` pointer output (it holds all of the role's recorded Reals)."""
        columns = []
        for name in ["leader"] + [n for a in self.agents for n in (a.plant, a.controller)]:
            variables = execution.variables(name)
            names, complete = [], True
            for base in RECORDED[self.roles[name]]:
                present = [n for n in (vector(base) if f"{base}[1]" in variables else [base]) if n in variables]
                complete = complete and bool(present)
                names += present
            binary = RECORD_BINARY.get(self.roles[name])
            if binary and complete and has_pointer(variables, binary):
                columns.append((name, names, binary))
            else:
                columns.append((name, names))
        return columns

    def monitor(self, execution) -> TrackingMonitor:
        """The tracking monitor over the plants' ``eta`` and the leader's ``eta_d``, with each controller's
        ``t_f`` and ``t_b`` (infinite if the FMU has none)."""
        t_f = np.nan_to_num(self.controller_values(execution, "t_f"), nan=math.inf)
        t_b = np.nan_to_num(self.controller_values(execution, "t_b"), nan=math.inf)
        # the blocks the controllers' connections read (their fixed pointers where the FMUs have them: no
        # FMI call a step), so the monitor costs no read of its own
        pointers = signal_pointers(self.descriptions)
        plants = [execution.block(a.plant, vector("eta"), 1, pointers.get(("plant", "eta"))) for a in self.agents]
        leader = execution.block("leader", vector("eta_d") + vector("eta_d_dot"), 1,
                                 pointers.get(("leader", "reference")))
        return TrackingMonitor(np.array([a.offset for a in self.agents]), t_f, t_b, plants, leader)

    def communication_monitor(self, execution) -> CommunicationMonitor | None:
        """The observer of the weight exchange (None without one): broadcasts and consensus error
        over the controllers' ``W_hat`` outputs, maximised after the latest ``t_f``."""
        if self.exchange is None:
            return None
        s = self.scenario
        names, _ = weight_ports(self.nodes)
        # through the execution's own readers, so that a parallel execution publishes what is read, when
        counters = [execution.integer(a.controller, REVISION, s.exchange_every) if execution.has(a.controller, REVISION)
                    else None for a in self.agents]
        t_f = np.nan_to_num(self.controller_values(execution, "t_f"), nan=-math.inf).max()
        pointer = pointer_prefix(self.descriptions["controller"], BINARY[0])
        weights = [execution.block(a.controller, names, s.output_every, pointer) for a in self.agents]
        return CommunicationMonitor([a.name for a in self.agents], weights, counters, s.exchange_every,
                                    s.output_every, s.steps, float(t_f))

    def network_summary(self, execution, monitor: CommunicationMonitor) -> dict:
        """The ``network`` object of summary.json (:func:`~orchestrator.formation.network.network_summary`);
        the experience consensus from the ``W_hat`` outputs when every controller is in experience mode."""
        from ..master.slave import SimulationError

        try:
            modes = self.controller_values(execution, "mode")
        except SimulationError:  # a failed FMU may not answer any more
            modes = np.full(len(self.agents), math.nan)
        W_bar = monitor.last_W if monitor.last_W is not None and np.all(modes == MODE_EXPERIENCE) else None
        channel = self.exchange.channel if isinstance(self.exchange, NetworkExchange) else None
        return network_summary([a.name for a in self.agents], monitor, channel, self.adjacency, DOF * self.nodes, W_bar)

    def controller_values(self, execution, name: str) -> np.ndarray:
        """One scalar output of every controller (nan where the FMU has no such variable)."""
        return np.array([execution.value(a.controller, name) if execution.has(a.controller, name) else math.nan
                         for a in self.agents])

    def check_initial_funnel(self, execution) -> None:
        """|e1(t0)| < beta_0 per DOF, named by scenario field (the funnel at t0 <= beta_0; the
        controller itself checks beta(t0) when it initializes). Runs in Initialization Mode, after
        taking the leader and the plants out of it (an FMU refusing its parameters says so first)."""
        execution.leave_initialization(["leader"] + [a.plant for a in self.agents])
        for i, agent in enumerate(self.agents):
            if not execution.has(agent.controller, "beta_0[1]"):
                continue
            beta_0 = np.array([execution.value(agent.controller, f"beta_0[{j + 1}]") for j in range(DOF)])
            if not np.all(beta_0 > 0.0):  # no funnel: the controller says what is wrong with its parameters
                execution.leave_initialization([agent.controller])
            t0 = execution.start_time  # the inputs as just set from the plant and the leader (read back)
            eta = execution.block(agent.controller, vector("eta")).get(t0)
            eta_d = execution.block(agent.controller, vector("eta_d")).get(t0)
            e1 = eta - eta_d - agent.offset
            j = first_outside(e1, beta_0)
            if j is not None:
                raise ScenarioError(
                    f"agents[{i}].eta0: the initial error of {agent.name} in DOF {j + 1} is |e1| = {abs(e1[j]):.6g}, "
                    f"not strictly inside the funnel beta_0[{j + 1}] = {beta_0[j]:.6g} (e1 = eta0 - eta_d(t0) - offset); "
                    "start the vehicle closer to its slot or raise controller.parameters.beta_0"
                )

    def end_figures(self, execution) -> dict[str, np.ndarray | None]:
        """``switch_time`` and ``funnel_violations`` per controller after a run (None if a failed FMU
        no longer answers)."""
        from ..master.slave import SimulationError

        out = {}
        for name in ("switch_time", "funnel_violations"):
            try:
                out[name] = self.controller_values(execution, name)
            except SimulationError:
                out[name] = None
        return out


def formation(scenario: Scenario, fmus: dict[str, Path], descriptions: dict, run_dir: Path | None = None) -> Formation:
    """The formation of a scenario; ``descriptions`` maps role -> ModelDescription.

    ``run_dir`` (if given) receives the controllers' experience files, ``experience/<agent>.json``.
    """
    for role, md in descriptions.items():
        check_ports(role, fmus[role], md)
    nodes = _weight_nodes(descriptions["controller"], fmus["controller"])
    A = scenario.adjacency.copy()
    leader = Simulator("leader", fmus["leader"], expand_parameters(descriptions["leader"], scenario.leader_parameters,
                                                                   "leader.parameters"))
    simulators, agents, connections = [], [], []
    roles = {"leader": "leader"}
    pointers = signal_pointers(descriptions)
    reference, eta_in, tau_out = (pointers.get(("controller", p)) for p in ("reference", "eta", "tau"))
    tau_in, eta_out = pointers.get(("plant", "tau")), pointers.get(("plant", "eta"))
    reference_out = pointers.get(("leader", "reference"))
    for i, agent in enumerate(scenario.agents):
        plant, ctrl = f"{agent.name}_plant", f"{agent.name}_controller"
        plant_values = {**scenario.plant_parameters, **agent.plant_parameters, "eta0": agent.eta0.tolist(),
                        "nu0": agent.nu0.tolist()}
        ctrl_values = {**scenario.controller_parameters, **scenario.learning_parameters, **agent.controller_parameters,
                       "eta_star": agent.offset.tolist()}
        if agent.experience_file is not None:
            ctrl_values["experience_file"] = str(agent.experience_file)
        if run_dir is not None:
            ctrl_values["experience_out"] = str((Path(run_dir) / "experience" / f"{agent.name}.json").resolve())
        ctrl_initial = expand_parameters(descriptions["controller"], ctrl_values,
                                         f"controller.parameters / agents[{i}].controller_parameters")
        ctrl_initial["degree"] = float(A[i].sum())
        simulators += [
            Simulator(ctrl, fmus["controller"], ctrl_initial),
            Simulator(plant, fmus["plant"], expand_parameters(descriptions["plant"], plant_values,
                                                              f"plant.parameters / agents[{i}].plant_parameters")),
        ]
        roles.update({plant: "plant", ctrl: "controller"})
        connections += [
            Connection("leader", tuple(vector("eta_d") + vector("eta_d_dot")), ctrl,
                       tuple(vector("eta_d") + vector("eta_d_dot")), source_binary=reference_out,
                       target_binary=reference),
            Connection(plant, tuple(vector("eta")), ctrl, tuple(vector("eta")), source_binary=eta_out,
                       target_binary=eta_in),
            Connection(ctrl, tuple(vector("tau")), plant, tuple(vector("tau")), source_binary=tau_out,
                       target_binary=tau_in),
        ]
        agents.append(AgentInstances(agent.name, plant, ctrl, agent.offset.copy()))
    structure = SystemStructure(simulators + [leader], connections)
    exchange = _add_exchange(structure, agents, scenario, nodes, descriptions["controller"]) if nodes else None
    structure.check()
    return Formation(scenario, structure, agents, A, nodes, roles, dict(fmus), dict(descriptions), exchange)


def exchange_function(scenario: Scenario, dimension: int):
    """The weight exchange of a scenario: :class:`AdjacencySum` over an ideal network (no
    ``[network]`` table), else :class:`NetworkExchange` over its channel."""
    A, period = scenario.adjacency, scenario.exchange_every
    if scenario.network is None:
        return AdjacencySum(EXCHANGE, A, dimension, period)
    return NetworkExchange(EXCHANGE, scenario.network, A, dimension, scenario.exchange_period, scenario.start_time,
                           period)


def signal_pointers(descriptions: dict) -> dict[tuple[str, str], str | None]:
    """``{(role, prefix): prefix or None}`` for every binary variable of :data:`SIGNAL_BINARY`: the
    prefix where the role's FMU has it (:func:`pointer_prefix`). Read with ``.get``: a binary
    variable :data:`SIGNAL_BINARY` does not name is not used (None)."""
    return {(role, prefix): pointer_prefix(descriptions[role], prefix)
            for role, prefixes in SIGNAL_BINARY.items() for prefix in prefixes}


def pointer_prefix(md, prefix: str) -> str | None:
    """``prefix`` if the FMU has the OSMP binary variable ``prefix`` (``<prefix>.base.lo``, ...), else None."""
    return prefix if has_pointer(_variables(md)[0], prefix) else None


def _add_exchange(structure: SystemStructure, agents, scenario: Scenario, nodes: int, md):
    """The weight exchange as one function (see the module docstring); None if nobody listens."""
    A = scenario.adjacency
    out_names, in_names = weight_ports(nodes)
    revision = REVISION if any(v.name == REVISION and v.causality == "output" for v in md.modelVariables) else None
    outputs, inputs = (pointer_prefix(md, prefix) for prefix in BINARY)
    if not A.any():  # nobody listens: every W_sum stays at its start value 0
        return None
    function = exchange_function(scenario, DOF * nodes)
    structure.functions.append(function)
    for k, agent in enumerate(agents):
        if A[:, k].any():  # somebody receives from k (else its 1,200 values need not be read)
            structure.function_inputs.append(FunctionInput(agent.controller, tuple(out_names), EXCHANGE, f"in[{k}]",
                                                           revision, binary=outputs))
        if A[k].any():
            structure.function_outputs.append(FunctionOutput(EXCHANGE, f"out[{k}]", agent.controller, tuple(in_names),
                                                             binary=inputs))
    return function


def check_ports(role: str, fmu: Path, md) -> None:
    """Raise :class:`ScenarioError` if an FMU lacks a port its role needs."""
    if md.coSimulation is None:
        raise ScenarioError(f"fmus.{role}: {fmu} is not a co-simulation FMU")
    variables = {v.name: v for v in md.modelVariables}
    missing = []
    for name, causality, size in REQUIRED_PORTS[role]:
        for var in vector(name, size) if size else [name]:
            if var not in variables or variables[var].causality != causality:
                missing.append(f"{var} ({causality})")
    if missing:
        raise ScenarioError(
            f"fmus.{role}: {fmu} does not have the ports of a {role} FMU; missing: {', '.join(missing[:6])}"
            + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        )


def _weight_nodes(md, fmu: Path) -> int:
    names = {v.name for v in md.modelVariables}
    q = 0
    while f"W_hat[1,{q + 1}]" in names:
        q += 1
    for j in range(1, DOF + 1):
        for prefix in ("W_hat", "W_sum"):
            if q and (f"{prefix}[{j},{q}]" not in names or f"{prefix}[{j},{q + 1}]" in names):
                raise ScenarioError(f"fmus.controller: {fmu} has an incomplete {prefix}[j,k] block for j = {j}")
    return q


_VARIABLES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _variables(md) -> tuple[dict, dict, list]:
    """``md``'s variables by name, the element names of each vector family ``name[...]``, and the
    sorted base names (for hints), cached per description: a controller has 2,400 weight
    variables, and a formation of 64 agents expands 64 controllers' parameters."""
    if md not in _VARIABLES:
        variables = {v.name: v for v in md.modelVariables}
        families: dict[str, list[str]] = {}
        for name in variables:
            if "[" in name:
                families.setdefault(name.split("[", 1)[0], []).append(name)
        _VARIABLES[md] = (variables, families, sorted({n.split("[")[0] for n in variables}))
    return _VARIABLES[md]


def expand_parameters(md, values: dict, where: str) -> dict:
    """Map TOML parameter values to FMU variable names, checking names, causality and types.

    A scalar given for a vector parameter is broadcast to all its elements; a nested
    array gives a matrix ``name[i,j]``.
    """
    variables, families, bases = _variables(md)
    out = {}
    for key, value in values.items():
        if key in variables:
            targets = {key: value}
        else:
            elements = families.get(key, [])
            if not elements:
                close = difflib.get_close_matches(key, bases, n=3, cutoff=0.5)
                hint = f"; did you mean {', '.join(close)}?" if close else ""
                raise ScenarioError(f"{where}: {key!r} is not a parameter of {md.modelName}{hint}")
            targets = _expand_array(key, value, elements, where)
        for name, v in targets.items():
            var = variables[name]
            if var.causality != "parameter":
                raise ScenarioError(f"{where}: {name!r} of {md.modelName} has causality {var.causality}, only parameters can be set")
            out[name] = _typed(var, v, where)
    return out


def _expand_array(key: str, value, elements: list[str], where: str) -> dict:
    shape = np.array([[int(i) for i in n[len(key) + 1 : -1].split(",")] for n in elements]).max(axis=0)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return {n: float(value) for n in elements}
    if not isinstance(value, list):
        raise ScenarioError(f"{where}: {key} takes {'x'.join(map(str, shape))} numbers (or one number to broadcast), got {value!r}")
    array = np.array(value, dtype=object)
    if array.shape != tuple(shape):
        raise ScenarioError(f"{where}: {key} needs {'x'.join(map(str, shape))} numbers (or one to broadcast), got shape {array.shape}")
    return {f"{key}[{','.join(str(i + 1) for i in idx)}]": float(array[idx]) for idx in np.ndindex(array.shape)}


def _typed(var, value, where: str):
    kind = var.type
    if kind == "Real" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if kind == "Integer" and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind == "Boolean" and isinstance(value, bool):
        return value
    if kind == "String" and isinstance(value, str):
        return value
    raise ScenarioError(f"{where}: {var.name} is a {kind} parameter, got {value!r}")
