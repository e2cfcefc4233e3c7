"""Scenario files: a human-edited TOML description of one formation run.

See ``docs/scenarios.md`` for the format and ``scenarios/paper_lozenge.toml`` for an
example. :func:`load_scenario` validates everything that can be checked without the
FMUs and raises :class:`ScenarioError` naming the offending field; the checks that need
the FMUs' modelDescriptions (parameter names, ports) are in :mod:`orchestrator.formation.structure`.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..tooling.build import DEFAULT_NODES
from .graph import GraphError, adjacency_from_edges, check_adjacency

ALGORITHMS = ("jacobi", "gauss-seidel")
ROLES = ("leader", "plant", "controller")
LEARNING_MODES = ("adaptive", "learn_then_experience", "experience", "off")
TABLES = ("scenario", "simulation", "fmus", "leader", "plant", "controller", "learning", "agents", "graph", "network")

#: Bounds of the sizes (inclusive), checked before anything is built (docs/scenarios.md).
MAX_CONTROLLER_NODES = 2000  # RBF nodes per sub-network: 12 FMU ports per node, built into the controller
MAX_AGENTS = 256  # follower AUHs: two FMU instances each (N = 256: a start of some 8 s, 0.42 GB, D28)
MAX_STEPS = 100_000_000  # macro steps of one run (e.g. 1e5 s at 1 ms)
#: Characters of a name that becomes part of a path (scenario name: the run folder).
NAME_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


class ScenarioError(ValueError):
    """A scenario is invalid; ``str(err)`` names the file, the field and the fix.

    ``field`` (e.g. ``simulation.stop_time``) and ``detail`` (the message without file and
    field) are set when one field is at fault, so a command-line flag that overrides the
    field can name itself instead.
    """

    def __init__(self, message: str, field: str | None = None, detail: str | None = None):
        super().__init__(message)
        self.field, self.detail = field, detail if detail is not None else message


@dataclass
class Agent:
    """One follower AUH: a plant and its controller."""

    name: str
    offset: np.ndarray
    eta0: np.ndarray
    nu0: np.ndarray
    plant_parameters: dict = field(default_factory=dict)
    controller_parameters: dict = field(default_factory=dict)
    experience_file: Path | None = None


@dataclass
class Scenario:
    """A validated scenario. Times in s; parameter dicts map FMU names to TOML values."""

    name: str
    description: str
    source: Path | None
    start_time: float
    stop_time: float
    step_size: float
    output_interval: float
    algorithm: str
    exchange_period: float
    fmus: dict[str, Path | None]
    controller_nodes: int
    leader_parameters: dict
    plant_parameters: dict
    controller_parameters: dict
    learning_parameters: dict  # the [learning] table as controller parameters (learning, t_a, t_b)
    agents: list[Agent]
    adjacency: np.ndarray
    directed: bool
    raw: dict
    network: "NetworkSpec | None" = None  # orchestrator.formation.network; None: an ideal network
    workers: int = 1  # processes stepping the agents (orchestrator.master.parallel); never changes the numbers
    master_agents: int | None = None  # agents the master steps itself when workers > 1 (None: structure.master_share)

    @property
    def steps(self) -> int:
        return round((self.stop_time - self.start_time) / self.step_size)

    @property
    def output_every(self) -> int:
        return round(self.output_interval / self.step_size)

    @property
    def exchange_every(self) -> int:
        return round(self.exchange_period / self.step_size)

    @property
    def hash(self) -> str:
        """SHA-256 of the scenario's canonical content (after overrides)."""
        raw = copy.deepcopy(self.raw)
        for how in ("workers", "master_agents"):  # how it runs, not what: the same numbers
            raw.get("simulation", {}).pop(how, None)
        text = json.dumps(raw, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def with_stop_time(self, stop_time: float) -> "Scenario":
        """This scenario run until ``stop_time`` (s); see :func:`with_overrides`."""
        return with_overrides(self, {"simulation.stop_time": stop_time})

    def with_workers(self, workers: int) -> "Scenario":
        """This scenario stepped by ``workers`` processes (the numbers do not change)."""
        return with_overrides(self, {"simulation.workers": workers})


class _Table:
    """A TOML table being read: remembers its path and rejects keys nobody asked for."""

    def __init__(self, data, path: str, source: str):
        if not isinstance(data, dict):
            raise ScenarioError(f"{source}: {path}: must be a table, got {type(data).__name__}")
        self.data, self.path, self.source, self.used = data, path, source, set()

    def error(self, key: str, message: str) -> ScenarioError:
        where = f"{self.path}.{key}" if self.path else key
        return ScenarioError(f"{self.source}: {where}: {message}", where, message)

    def get(self, key: str, kind, default=None, required: bool = False):
        self.used.add(key)
        if key not in self.data:
            if required:
                raise self.error(key, "is required")
            return default
        value = self.data[key]
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.error(key, f"expected a number, got {value!r}")
            if not math.isfinite(value):
                raise self.error(key, f"must be finite, got {value!r}")
            return float(value)
        if kind is str and not isinstance(value, str):
            raise self.error(key, f"expected a string, got {value!r}")
        if kind is list and not isinstance(value, list):
            raise self.error(key, f"expected an array, got {value!r}")
        if kind is dict and not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {value!r}")
        return value

    def vector(self, key: str, default=None, size: int = 6) -> np.ndarray:
        value = self.get(key, list, default, required=default is None)
        if len(value) != size or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
            raise self.error(key, f"expected {size} numbers, got {value!r}")
        array = np.array(value, dtype=float)
        if not np.all(np.isfinite(array)):
            raise self.error(key, "must be finite")
        return array

    def table(self, key: str) -> "_Table":
        self.used.add(key)
        return _Table(self.data.get(key, {}), f"{self.path}.{key}" if self.path else key, self.source)

    def finish(self) -> None:
        self.refuse_unknown(self.used, "key")

    def refuse_unknown(self, known, what: str) -> None:
        """Raise for the first key not in ``known``, with a did-you-mean."""
        unknown = sorted(set(self.data) - set(known))
        if unknown:
            raise self.error(unknown[0], f"unknown {what}{did_you_mean(unknown[0], known)} "
                                         f"(known {what}s here: {', '.join(sorted(known))})")


def did_you_mean(word: str, known) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``known``, or ``""``."""
    close = difflib.get_close_matches(word, sorted(known), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


def with_overrides(scenario: Scenario, overrides: Mapping[str, object]) -> Scenario:
    """The scenario with values replaced at dotted paths, validated again.

    Parameters
    ----------
    scenario : Scenario
        Left unchanged: a deep copy of ``scenario.raw`` is edited and re-parsed.
    overrides : mapping of str to value
        ``{dotted.path: value}`` in the TOML file's terms, e.g. ``simulation.stop_time``
        (s), ``controller.parameters.observer``, ``learning.window`` ([t_a, t_b] in s),
        ``agents[1].eta0`` (indices from 0, as in the validation messages). Missing tables
        on the way are created; a segment that is not ``name`` or ``name[i]`` (e.g. a
        parameter ``M[1,2]``) is taken as a literal key. Tuples and arrays become lists.

    Returns
    -------
    Scenario
        Validated by :func:`parse_scenario`; its ``hash`` covers the overrides.

    Raises
    ------
    ScenarioError
        A path that does not lead to a value (naming the path), or a value the scenario
        validation refuses (naming the field).
    """
    label = str(scenario.source) if scenario.source else "<scenario>"
    if not isinstance(overrides, Mapping):
        raise ScenarioError(f"{label}: overrides: expected a mapping {{dotted.path: value}}, got {type(overrides).__name__}")
    raw = copy.deepcopy(scenario.raw)
    for path, value in overrides.items():
        _set_path(raw, path, _plain(value), label)
    return parse_scenario(raw, scenario.source)


def _path_steps(path: str, label: str) -> list[str | int]:
    """``"agents[1].eta0"`` -> ``["agents", 1, "eta0"]``."""
    if not isinstance(path, str) or not path or any(not part for part in path.split(".")):
        raise ScenarioError(f"{label}: override {path!r}: expected a dotted path such as simulation.stop_time")
    steps: list[str | int] = []
    for part in path.split("."):
        match = _SEGMENT.fullmatch(part)
        if match is None:
            steps.append(part)
            continue
        steps.append(match.group(1))
        steps += [int(i) for i in re.findall(r"\d+", match.group(2))]
    return steps


def _set_path(raw: dict, path: str, value, label: str) -> None:
    """Set ``value`` at ``path`` in ``raw`` (tables created on the way, list items must exist)."""
    steps = _path_steps(path, label)
    node = raw
    for depth, step in enumerate(steps):
        where = _path_text(steps[: depth + 1])
        last = depth == len(steps) - 1
        if isinstance(step, int):
            if not isinstance(node, list):
                raise ScenarioError(f"{label}: override {path!r}: {_path_text(steps[:depth])} is not an array")
            if step >= len(node):
                raise ScenarioError(f"{label}: override {path!r}: {where} does not exist (the array has {len(node)} items)")
        elif not isinstance(node, dict):
            raise ScenarioError(f"{label}: override {path!r}: {_path_text(steps[:depth])} is a value, not a table")
        if last:
            node[step] = value
        elif isinstance(step, str) and step not in node:
            node[step] = [] if isinstance(steps[depth + 1], int) else {}
            node = node[step]
        else:
            node = node[step]


def _path_text(steps: list[str | int]) -> str:
    return "".join(f"[{s}]" if isinstance(s, int) else ("." if i else "") + s for i, s in enumerate(steps))


def _plain(value):
    """TOML-like plain data: tuples and arrays as lists, NumPy scalars as Python numbers."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    return value


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    path = Path(path)
    if str(path).strip() in ("", "."):
        raise ScenarioError(f"scenario: {str(path)!r} is not a scenario file (an empty path?); give the path of a .toml file")
    if path.is_dir():
        raise ScenarioError(f"{path}: is a folder; give the path of a scenario .toml file")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8-sig"))  # (a BOM, as some Windows editors write, is skipped)
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(f"{path}: not UTF-8 text (byte {err.object[err.start]:#04x} at offset {err.start}); "
                            "save the scenario file as UTF-8") from None
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: not valid TOML: {err}") from None
    return parse_scenario(raw, path)


def parse_scenario(raw: dict, source: Path | None = None) -> Scenario:
    """Validate a scenario given as the dict a TOML file parses to."""
    label = str(source) if source else "<scenario>"
    base = source.parent if source else Path.cwd()
    top = _Table(copy.deepcopy(raw), "", label)
    top.refuse_unknown(TABLES, "table")  # first: a misspelt [simulaton] is not a missing stop_time

    meta = top.table("scenario")
    name = meta.get("name", str, source.stem if source else "scenario")
    if (problem := folder_name_problem(name, "the run folder")) is not None:
        raise meta.error("name", problem)
    description = meta.get("description", str, "")
    meta.finish()

    sim = top.table("simulation")
    start = sim.get("start_time", float, 0.0)
    stop = sim.get("stop_time", float, required=True)
    h = sim.get("step_size", float, required=True)
    if not h > 0:
        raise sim.error("step_size", f"must be positive, got {h}")
    if not stop > start:
        raise sim.error("stop_time", f"must exceed start_time = {start}, got {stop}")
    _multiple(sim, "stop_time", stop - start, h, "the simulated time stop_time - start_time")
    output_interval = sim.get("output_interval", float, h)
    _multiple(sim, "output_interval", output_interval, h, "output_interval")
    exchange_period = sim.get("exchange_period", float, h)
    _multiple(sim, "exchange_period", exchange_period, h, "exchange_period")
    algorithm = sim.get("algorithm", str, "jacobi")
    if algorithm not in ALGORITHMS:
        raise sim.error("algorithm", f"{algorithm!r} is not one of {', '.join(ALGORITHMS)}")
    steps = round((stop - start) / h)
    if steps > MAX_STEPS:
        raise sim.error("stop_time", f"(stop_time - start_time) / step_size = {steps:.6g} steps is more than the "
                                     f"{MAX_STEPS} a run may have; shorten the run or raise step_size")
    workers = sim.get("workers", float, 1.0)
    master_agents = sim.get("master_agents", float, None)
    sim.finish()

    fmus_table = top.table("fmus")
    fmus = {}
    for role in ROLES:
        value = fmus_table.get(role, str, "builtin")
        if value == "builtin":
            fmus[role] = None
        else:
            fmu = (base / value).resolve()
            if not fmu.is_file():
                raise fmus_table.error(role, f"no FMU at {fmu}; give the path of an .fmu file or \"builtin\"")
            fmus[role] = fmu
    nodes = fmus_table.get("controller_nodes", float, float(DEFAULT_NODES))
    if nodes != int(nodes) or not 1 <= nodes <= MAX_CONTROLLER_NODES:
        raise fmus_table.error("controller_nodes", f"must be a whole number from 1 to {MAX_CONTROLLER_NODES}, "
                                                   f"got {nodes:g}")
    if nodes != DEFAULT_NODES and fmus["controller"] is not None:
        raise fmus_table.error("controller_nodes", "applies to the built-in controller only (a user FMU fixes its own size)")
    fmus_table.finish()

    sections = {}
    for role in ROLES:
        section = top.table(role)
        sections[role] = _parameters(section, "parameters")
        section.finish()
    _resolve_table_file(sections["leader"], fmus["leader"] is None, base, label)

    learning = top.table("learning")
    controller = sections["controller"]
    learned = {}  # [learning] as controller parameters (formation.structure applies them)
    mode = learning.get("mode", str)
    if mode is not None:
        if mode not in LEARNING_MODES:
            raise learning.error("mode", f"{mode!r} is not one of {', '.join(LEARNING_MODES)}")
        learned["learning"] = mode
    window = learning.get("window", list)
    if window is not None:
        if len(window) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in window):
            raise learning.error("window", f"expected [t_a, t_b] in s, got {window!r}")
        if not 0 <= window[0] < window[1]:
            raise learning.error("window", f"needs 0 <= t_a < t_b, got {window!r}")
        learned["t_a"], learned["t_b"] = float(window[0]), float(window[1])
    shared_experience = learning.get("experience_file", str)
    learning.finish()

    agents_raw = top.get("agents", list, required=True)
    if not agents_raw:
        raise top.error("agents", "needs at least one agent")
    if len(agents_raw) > MAX_AGENTS:
        raise top.error("agents", f"{len(agents_raw)} agents is more than the {MAX_AGENTS} a scenario may have")
    agents = []
    for i, item in enumerate(agents_raw):
        a = _Table(item, f"agents[{i}]", label)
        agent_name = a.get("name", str, required=True)
        if not agent_name.isidentifier():
            raise a.error("name", f"{agent_name!r} must be an identifier (letters, digits, _), it names FMU instances")
        if agent_name in {x.name for x in agents}:
            raise a.error("name", f"duplicate agent name {agent_name!r}")
        experience = a.get("experience_file", str, shared_experience)
        agents.append(
            Agent(
                name=agent_name,
                offset=a.vector("offset"),
                eta0=a.vector("eta0"),
                nu0=a.vector("nu0", [0.0] * 6),
                plant_parameters=_parameters(a, "plant_parameters"),
                controller_parameters=_parameters(a, "controller_parameters"),
                experience_file=_experience_path(experience, agent_name, base),
            )
        )
        a.finish()
        if abs(agents[-1].eta0[4]) >= math.pi / 2:
            raise a.error("eta0", "the initial pitch eta0[5] must be within (-pi/2, pi/2)")
    names = [a.name for a in agents]
    if workers != int(workers) or not 1 <= workers <= len(agents):
        raise sim.error("workers", f"must be a whole number from 1 to the number of agents ({len(agents)}), "
                                   f"got {workers:g}")
    if master_agents is not None and (problem := master_agents_problem(master_agents, int(workers), len(agents))):
        raise sim.error("master_agents", problem)
    if {**controller, **learned}.get("learning") == "experience" or any(
        a.controller_parameters.get("learning") == "experience" for a in agents
    ):
        missing = [a.name for a in agents if a.experience_file is None]
        if missing:
            raise learning.error("experience_file", f"learning mode 'experience' needs an experience file (missing for {', '.join(missing)})")
    for a in agents:
        if a.experience_file is not None and not a.experience_file.is_file():
            raise ScenarioError(f"{label}: learning.experience_file / agents.experience_file: no file {a.experience_file} for agent {a.name!r}")

    graph = top.table("graph")
    kind = graph.get("kind", str, "undirected")
    if kind not in ("undirected", "directed"):
        raise graph.error("kind", f"{kind!r} is not one of undirected, directed")
    edges = graph.get("edges", list)
    matrix = graph.get("adjacency", list)
    try:
        if (edges is None) == (matrix is None):
            raise graph.error("edges", "give exactly one of graph.edges and graph.adjacency")
        if edges is not None:
            A = adjacency_from_edges(names, edges, "graph.edges")
        else:
            if not all(isinstance(r, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r) for r in matrix):
                raise graph.error("adjacency", "expected a matrix of numbers (an array of arrays)")
            if len({len(r) for r in matrix}) > 1:
                raise graph.error("adjacency", "all rows must have the same length")
            A = np.array(matrix, dtype=float)
        check_adjacency(A, names, undirected=kind == "undirected", field="graph.adjacency" if matrix is not None else "graph.edges")
    except GraphError as err:
        raise ScenarioError(f"{label}: {err}") from None
    graph.finish()
    from .network import parse_network  # (imported here: orchestrator.formation.network builds on this module)

    network = parse_network(top, names, A, kind == "directed", exchange_period)
    top.finish()

    return Scenario(
        name=name,
        description=description,
        source=source,
        start_time=start,
        stop_time=stop,
        step_size=h,
        output_interval=output_interval,
        algorithm=algorithm,
        exchange_period=exchange_period,
        fmus=fmus,
        controller_nodes=int(nodes),
        leader_parameters=sections["leader"],
        plant_parameters=sections["plant"],
        controller_parameters=controller,
        learning_parameters=learned,
        agents=agents,
        adjacency=A,
        directed=kind == "directed",
        raw=raw,
        network=network,
        workers=int(workers),
        master_agents=None if master_agents is None else int(master_agents),
    )


def folder_name_problem(name: str, what: str) -> str | None:
    """What is wrong with ``name`` as the name of a folder the command creates (``what``), or None:
    one path component of letters, digits, '_', '-' and '.', never '..' nor a hidden name."""
    if NAME_PATTERN.fullmatch(name) and ".." not in name:
        return None
    return (f"{name!r} names {what}: use letters, digits, '_', '-' and '.' only "
            "(no path separators, no '..', not starting with '.')")


def master_agents_problem(value: float, workers: int, agents: int) -> str | None:
    """What is wrong with ``simulation.master_agents = value`` for ``workers`` processes and ``agents``
    agents (None: nothing): a whole number from 1 to the agents less one per worker; with
    ``workers = 1``, where it has no use, up to all of them, so that a sweep over ``workers`` can keep it."""
    top = agents - (workers - 1)
    if value == int(value) and 1 <= value <= top:
        return None
    less = {1: "", 2: f" (the {agents} agents less one for the worker)"}.get(
        workers, f" (the {agents} agents less one for each of the {workers - 1} workers)")
    return f"must be a whole number from 1 to {top}{less}, got {value:g}"


def _multiple(table: _Table, key: str, value: float, h: float, what: str) -> None:
    if not value > 0:
        raise table.error(key, f"must be positive, got {value}")
    n = value / h
    if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
        raise table.error(key, f"{what} = {value:g} s is not a whole number of steps of step_size = {h:g} s ({n:.6g} steps)")


def _parameters(table: _Table, key: str) -> dict:
    params = table.get(key, dict, {})
    for name, value in params.items():
        if not _is_parameter_value(value):
            if _has_non_finite(value):
                raise table.error(f"{key}.{name}", f"must be finite, got {value!r}")
            raise table.error(f"{key}.{name}", f"expected a number, boolean, string or array of numbers, got {value!r}")
    return dict(params)


def _is_parameter_value(value) -> bool:
    if isinstance(value, (bool, int, float, str)):
        return not isinstance(value, float) or math.isfinite(value)
    if isinstance(value, list):
        return all(_is_parameter_value(v) and not isinstance(v, (str, bool)) for v in value)
    return False


def _has_non_finite(value) -> bool:
    """Whether ``value`` is, or an array of it holds, a float NaN or infinity (TOML's nan, inf)."""
    if isinstance(value, list):
        return any(_has_non_finite(v) for v in value)
    return isinstance(value, float) and not math.isfinite(value)


def _resolve_table_file(leader: dict, builtin: bool, base: Path, label: str) -> None:
    """Make ``leader.parameters.table_file`` absolute: relative to the scenario file (docs/scenarios.md).

    A bare name of a table shipped in the built-in leader's resources stays as it is
    (the FMU looks it up in its resources).
    """
    value = leader.get("table_file")
    if value is None:
        return
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(f"{label}: leader.parameters.table_file: expected the path of a CSV file, got {value!r}",
                            "leader.parameters.table_file")
    path = base / value
    if path.is_file():
        leader["table_file"] = str(path.resolve())
        return
    from ..tooling.build import FMU_SOURCES  # the built-in leader's resources

    if builtin and Path(value).name == value and (FMU_SOURCES / "leader" / "resources" / value).is_file():
        return
    raise ScenarioError(f"{label}: leader.parameters.table_file: no file {path} (relative paths are relative to the "
                        "scenario file); give the path of a CSV file time,x,y,z,phi,theta,psi",
                        "leader.parameters.table_file")


def _experience_path(value: str | None, agent: str, base: Path) -> Path | None:
    if not value:
        return None
    return (base / value.replace("{name}", agent)).resolve()


def parse_path(path: str) -> list[str | int]:
    """Split a dotted scenario path into keys and list indices.

    ``"agents[1].eta0[0]"`` -> ``["agents", 1, "eta0", 0]`` (indices from 0, as the
    scenario errors count them). Raises :class:`ScenarioError` naming the path.
    """
    if not isinstance(path, str) or not path:
        raise ScenarioError(f"override path {path!r}: expected a dotted field such as controller.parameters.Gamma")
    steps: list[str | int] = []
    for segment in path.split("."):
        match = _SEGMENT.fullmatch(segment)
        if match is None:
            raise ScenarioError(f"override path {path!r}: {segment!r} is not a key or key[index] (e.g. agents[1].eta0)")
        steps.append(match.group(1))
        steps += [int(i) for i in re.findall(r"\[(\d+)\]", match.group(2))]
    return steps


