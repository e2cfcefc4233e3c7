"""Sweep files: a grid of scenario overrides and Monte Carlo draws, expanded into cases.

A sweep file (TOML, see ``docs/campaigns.md``)::

    base = "../scenarios/paper_lozenge.toml"    # relative to the sweep file
    seed = 7                                    # campaign seed without [monte_carlo]
    [overrides]                                 # applied to every case
    "simulation.stop_time" = 40.0
    [[axes]]                                    # combined as a grid (first axis slowest)
    path = "controller.parameters.Gamma"
    values = [0.001, 0.01, 0.1]
    [monte_carlo]                               # `runs` replicates of every grid point
    runs = 50
    seed = 2024
    [[monte_carlo.draw]]
    path = "plant.parameters.disturbance_gain"
    distribution = "uniform"                    # uniform: low, high; normal: mean, std;
    low = 0.5                                   # choice: values
    high = 1.5
    mode = "set"                                # or "add": added to the base value

Every path is a dotted scenario field (:func:`orchestrator.formation.scenario.parse_path`). The
case seed and the draws come from :class:`numpy.random.SeedSequence` so the same file
always gives the same cases (docs/deviations.md, D32).
"""

from __future__ import annotations

import hashlib
import itertools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..formation.scenario import ScenarioError, did_you_mean, folder_name_problem, parse_path

DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "choice": ("values",)}
MODES = ("set", "add")
#: cases of one campaign: each is validated before any runs, and a row of campaign.csv rewritten per case
MAX_CASES = 100_000
TOP_KEYS = ("base", "name", "seed", "overrides", "axes", "monte_carlo")


class SweepError(ValueError):
    """A sweep file is invalid; ``str(err)`` names the file, the field and the fix."""


@dataclass(frozen=True)
class Axis:
    """One grid axis: a scenario path and the values it takes."""

    path: str
    values: tuple


@dataclass(frozen=True)
class Draw:
    """One Monte Carlo draw: a scenario path, a distribution and its parameters."""

    path: str
    distribution: str
    parameters: dict
    mode: str = "set"


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file. ``hash`` covers the file's bytes (resume checks it)."""

    source: Path
    name: str
    base: Path
    seed: int
    overrides: dict
    axes: tuple[Axis, ...]
    runs: int | None
    draws: tuple[Draw, ...]
    hash: str


@dataclass(frozen=True)
class Case:
    """One run of a campaign.

    ``values`` are the axis values and drawn values by path (the CSV columns);
    ``overrides`` is everything to set in the base scenario (fixed overrides included);
    ``seed`` is the case seed (a 32-bit integer).
    """

    index: int
    id: str
    values: dict
    overrides: dict
    seed: int


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file (not yet its cases' scenarios)."""
    path = Path(path)
    try:
        data = path.read_bytes()
        raw = tomllib.loads(data.decode("utf-8-sig"))  # (a BOM is skipped)
    except FileNotFoundError:
        raise SweepError(f"{path}: no such sweep file") from None
    except OSError as err:
        raise SweepError(f"{path}: cannot read: {err.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise SweepError(f"{path}: not valid TOML: {err}") from None
    return parse_sweep(raw, path, hashlib.sha256(data).hexdigest())


def parse_sweep(raw: dict, source: Path, digest: str) -> Sweep:
    """Check the dict a sweep file parses to; raises :class:`SweepError` naming the field."""
    where = str(source)
    _unknown(raw, TOP_KEYS, where, "")
    base_text = raw.get("base")
    if not isinstance(base_text, str) or not base_text:
        raise SweepError(f"{where}: base: required, the path of the base scenario relative to the sweep file")
    base = (source.parent / base_text).resolve()
    if not base.is_file():
        raise SweepError(f"{where}: base: no scenario file at {base} (the path is relative to the sweep file)")
    name = raw.get("name", source.stem)
    if not isinstance(name, str):
        raise SweepError(f"{where}: name: expected a string, got {name!r}")
    if (problem := folder_name_problem(name, "the campaign folder (campaigns/NAME without --out)")) is not None:
        raise SweepError(f"{where}: name: {problem}")
    overrides = raw.get("overrides", {})
    if not isinstance(overrides, dict):
        raise SweepError(f"{where}: overrides: expected a table of \"dotted.path\" = value")
    for key in overrides:
        _path(key, where, f"overrides.{key!r}")
    axes = tuple(_axis(item, where, i) for i, item in enumerate(_array_of_tables(raw, "axes", where)))
    mc = raw.get("monte_carlo")
    runs, draws, seed = None, (), raw.get("seed", 0)
    if mc is not None:
        if not isinstance(mc, dict):
            raise SweepError(f"{where}: monte_carlo: expected a table with runs, seed and [[monte_carlo.draw]]")
        _unknown(mc, ("runs", "seed", "draw"), where, "monte_carlo.")
        if "seed" in raw:
            raise SweepError(f"{where}: seed: give the campaign seed once, as monte_carlo.seed")
        runs = _whole(mc.get("runs"), where, "monte_carlo.runs", minimum=1)
        seed = mc.get("seed")
        if seed is None:
            raise SweepError(f"{where}: monte_carlo.seed: required (a whole number >= 0), so the draws are repeatable")
        draws = tuple(_draw(item, where, i) for i, item in enumerate(_array_of_tables(mc, "draw", where, "monte_carlo.")))
        if not draws:
            raise SweepError(f"{where}: monte_carlo.draw: needs at least one [[monte_carlo.draw]] entry")
    seed = _whole(seed, where, "monte_carlo.seed" if mc is not None else "seed", minimum=0)
    paths = [a.path for a in axes] + [d.path for d in draws]
    for i, p in enumerate(paths):
        if p in paths[:i]:
            raise SweepError(f"{where}: {p!r} is swept twice (axes and draws must name different paths)")
        if p in overrides:
            raise SweepError(f"{where}: overrides.{p!r}: also an axis or a draw; give it in one place")
    if not axes and not draws:
        raise SweepError(f"{where}: axes: a sweep needs at least one [[axes]] entry or a [monte_carlo] table")
    sizes = [len(a.values) for a in axes] + ([runs] if runs else [])
    if (cases := math.prod(sizes)) > MAX_CASES:
        raise SweepError(f"{where}: {' x '.join(map(str, sizes))} = {cases} cases (axes, then Monte Carlo "
                         f"runs) is more than the {MAX_CASES} a campaign may have; split it into several sweeps")
    return Sweep(source, name, base, seed, dict(overrides), axes, runs, draws, digest)


def expand(sweep: Sweep, base_raw: dict) -> list[Case]:
    """The cases of a sweep: the grid (first axis slowest) times the Monte Carlo runs.

    Case ``i`` gets the seed ``SeedSequence(seed, spawn_key=(1, i))``; Monte Carlo run
    ``r`` draws from ``SeedSequence(seed, spawn_key=(0, r))``, the same draws at every
    grid point (common random numbers, D32). ``base_raw`` is the base scenario as parsed
    from TOML (for draws with ``mode = "add"``).
    """
    grid = list(itertools.product(*(a.values for a in sweep.axes)))
    runs = sweep.runs or 1
    draws = [draw_values(sweep, r, base_raw) for r in range(runs)] if sweep.draws else [{}]
    cases = []
    for g, point in enumerate(grid):
        for r in range(runs):
            index = g * runs + r
            values = {a.path: v for a, v in zip(sweep.axes, point)} | draws[r if sweep.draws else 0]
            cases.append(Case(index, f"c{index:04d}", values, {**sweep.overrides, **values}, case_seed(sweep.seed, index)))
    return cases


def case_seed(campaign_seed: int, index: int) -> int:
    """The 32-bit seed of case ``index``, from ``SeedSequence(campaign_seed, spawn_key=(1, index))``."""
    return int(np.random.SeedSequence(campaign_seed, spawn_key=(1, index)).generate_state(1, np.uint32)[0])


def draw_values(sweep: Sweep, run: int, base_raw: dict) -> dict:
    """The drawn values of Monte Carlo run ``run`` by path (in the file's order)."""
    rng = np.random.default_rng(np.random.SeedSequence(sweep.seed, spawn_key=(0, run)))
    out = {}
    for d in sweep.draws:
        p = d.parameters
        if d.distribution == "uniform":
            value = float(rng.uniform(p["low"], p["high"]))
        elif d.distribution == "normal":
            value = float(rng.normal(p["mean"], p["std"]))
        else:
            value = p["values"][int(rng.integers(len(p["values"])))]
        out[d.path] = value + _base_value(base_raw, d.path, sweep.source) if d.mode == "add" else value
    return out


def _base_value(raw: dict, path: str, source: Path) -> float:
    node = raw
    for key in parse_path(path):
        try:
            node = node[key]
        except (KeyError, IndexError, TypeError):
            raise SweepError(f"{source}: monte_carlo.draw {path!r}: mode = \"add\" needs the base scenario to have "
                             "this field; use mode = \"set\"") from None
    if isinstance(node, bool) or not isinstance(node, (int, float)):
        raise SweepError(f"{source}: monte_carlo.draw {path!r}: mode = \"add\" needs a number in the base scenario, "
                         f"found {node!r}")
    return float(node)


def _array_of_tables(table: dict, key: str, where: str, prefix: str = "") -> list:
    items = table.get(key, [])
    if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
        raise SweepError(f"{where}: {prefix}{key}: expected [[{prefix}{key}]] tables")
    return items


def _unknown(table: dict, known, where: str, prefix: str) -> None:
    for key in table:
        if key not in known:
            raise SweepError(f"{where}: {prefix}{key}: unknown key{did_you_mean(key, known)} "
                             f"(known keys here: {', '.join(known)})")


def _path(value, where: str, field: str) -> str:
    if not isinstance(value, str):
        raise SweepError(f"{where}: {field}: expected a dotted scenario path such as controller.parameters.Gamma, "
                         f"got {value!r}")
    try:
        parse_path(value)
    except ScenarioError as err:
        raise SweepError(f"{where}: {field}: {err}") from None
    return value


def _whole(value, where: str, field: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SweepError(f"{where}: {field}: expected a whole number >= {minimum}, got {value!r}")
    return value


def _number(value, where: str, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SweepError(f"{where}: {field}: expected a finite number, got {value!r}")
    return float(value)


def _axis(item: dict, where: str, i: int) -> Axis:
    field = f"axes[{i}]"
    _unknown(item, ("path", "values"), where, f"{field}.")
    path = _path(item.get("path"), where, f"{field}.path")
    values = item.get("values")
    if not isinstance(values, list) or not values:
        raise SweepError(f"{where}: {field}.values: expected a non-empty array of values for {path}")
    if len({repr(v) for v in values}) != len(values):
        raise SweepError(f"{where}: {field}.values: repeated values for {path} (replicate with [monte_carlo] instead)")
    return Axis(path, tuple(values))


def _draw(item: dict, where: str, i: int) -> Draw:
    field = f"monte_carlo.draw[{i}]"
    path = _path(item.get("path"), where, f"{field}.path")
    distribution = item.get("distribution")
    if distribution not in DISTRIBUTIONS:
        raise SweepError(f"{where}: {field}.distribution: {distribution!r} is not one of {', '.join(DISTRIBUTIONS)}")
    names = DISTRIBUTIONS[distribution]
    _unknown(item, ("path", "distribution", "mode") + names, where, f"{field}.")
    mode = item.get("mode", "set")
    if mode not in MODES:
        raise SweepError(f"{where}: {field}.mode: {mode!r} is not one of {', '.join(MODES)}")
    for name in names:
        if name not in item:
            raise SweepError(f"{where}: {field}.{name}: required by distribution = {distribution!r}")
    if distribution == "choice":
        values = item["values"]
        if not isinstance(values, list) or not values:
            raise SweepError(f"{where}: {field}.values: expected a non-empty array to choose from")
        if mode == "add" and not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            raise SweepError(f"{where}: {field}.values: mode = \"add\" needs numbers")
        return Draw(path, distribution, {"values": list(values)}, mode)
    a, b = (_number(item[name], where, f"{field}.{name}") for name in names)
    if distribution == "uniform" and not a < b:
        raise SweepError(f"{where}: {field}.high: must exceed low = {a:g}, got {b:g}")
    if distribution == "normal" and not b > 0:
        raise SweepError(f"{where}: {field}.std: must be positive, got {b:g}")
    return Draw(path, distribution, dict(zip(names, (a, b))), mode)
