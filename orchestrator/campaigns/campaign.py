"""Campaigns: every case of a sweep file run on Dask, gathered into one table.

``run_campaign(sweep_path, out_dir, ...)`` is the API behind ``auh-formation sweep``:

1. The sweep file is parsed and expanded (:mod:`orchestrator.campaigns.sweep_file`); every case's
   scenario is built with :func:`~orchestrator.formation.scenario.with_overrides` and checked
   against the FMUs' modelDescriptions before anything runs (a bad case is bad input).
2. The cases are submitted to a ``distributed`` cluster (a ``LocalCluster`` of one-thread
   worker processes, or an existing scheduler). Each runs
   :func:`orchestrator.runner.run_scenario` in a worker's own temporary folder and sends
   back its summary (and its results table with ``keep_tables``), so workers on other
   machines need no shared file system.
3. The client writes ``DIR/cases/<id>/summary.json`` and rewrites ``DIR/campaign.csv``
   atomically after every case, so an interrupted campaign loses no finished case.

A case that fails (bad initialization, FMU error, divergence) is recorded with its error.
A case whose worker dies is submitted once more (Dask replaces the worker), then recorded
as failed.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from auh_formation.files import atomic_write_text

# The project's scenario and run API, in one place (see the module docstring).
from ..formation.scenario import Scenario, ScenarioError, load_scenario, parse_scenario, with_overrides
from ..formation.structure import formation
from ..master.execution import available_cores, temporary_environment
from ..runner import InputError, prepare, run_scenario
from .sweep_file import Case, Sweep, SweepError, expand, load_sweep

DONE = ("ok", "failed")  # statuses a resume does not run again
DOFS = 6
STATE_FILE = "campaign.json"


@dataclass
class Plan:
    """A validated campaign: the sweep, its cases and each case's scenario."""

    sweep: Sweep
    base: Scenario
    cases: list[Case]
    scenarios: dict[str, Scenario] = field(repr=False)


@dataclass
class CampaignResult:
    """What a campaign produced; ``rows`` by case id in case order."""

    out_dir: Path
    rows: list[dict]
    interrupted: bool
    files: dict

    @property
    def exit_code(self) -> int:
        """0 when every case is ok, 1 when any failed or the campaign was interrupted."""
        return 0 if not self.interrupted and all(r["status"] == "ok" for r in self.rows) else 1


# -- planning ------------------------------------------------------------------
def plan_campaign(sweep_path: str | Path) -> Plan:
    """Parse the sweep and validate every case's scenario (no FMU is stepped).

    Raises
    ------
    SweepError
        Naming the sweep file, the case (id and values) and the field.
    """
    sweep = load_sweep(sweep_path)
    try:
        base = load_scenario(sweep.base)
    except ScenarioError as err:
        raise SweepError(f"{sweep.source}: base: {err}") from None
    cases = expand(sweep, base.raw)
    seeded = "network" in base.raw  # the scenario's own random source, if it has one (D33)
    scenarios, prepared = {}, {}
    for case in cases:
        overrides = case.overrides | ({"network.seed": case.seed} if seeded else {})
        try:
            scenario = with_overrides(base, overrides)
            if scenario.workers > 1:  # Dask's worker processes are daemons: they cannot start processes
                raise ScenarioError(f"simulation.workers: {scenario.workers}, but a campaign runs each case in one "
                                    "process (the cases run in parallel on the Dask workers); set it to 1 or leave it out")
            key = (scenario.controller_nodes, tuple(sorted((r, str(p)) for r, p in scenario.fmus.items())))
            if key not in prepared:  # FMUs resolved and read once per distinct set
                prepared[key] = prepare(scenario)
            else:
                formation(scenario, prepared[key].fmus, prepared[key].descriptions)
        except ScenarioError as err:
            raise SweepError(f"{sweep.source}: case {case.id} ({_describe(case.values)}): {err}") from None
        scenarios[case.id] = scenario
    return Plan(sweep, base, cases, scenarios)


def _describe(values: dict) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in values.items())


# -- one case, in a worker -----------------------------------------------------
def run_case(job: dict) -> dict:
    """Run one case (in a worker process); never raises for a failing case.

    Parameters
    ----------
    job : dict
        ``raw`` and ``source`` (the case's scenario), ``keep_tables`` (bool).

    Returns
    -------
    dict
        ``status`` (``ok`` | ``failed`` | ``interrupted``), ``error`` (str or None),
        ``summary`` (the run's summary dict, or None if it failed before the first step),
        ``table`` (results.csv text with ``keep_tables``), ``wall_time`` (s, set-up included).
    """
    wall0 = time.perf_counter()
    folder = tempfile.mkdtemp(prefix="auh_case_")
    summary = table = None
    try:
        scenario = parse_scenario(job["raw"], Path(job["source"]) if job["source"] else None)
        result = run_scenario(scenario, out_dir=folder)
        summary = result.summary
        status = "ok" if summary["complete"] else "interrupted" if summary["interrupted"] else "failed"
        error = summary["error"]
        if job["keep_tables"] and result.files.get("results") is not None:
            table = Path(result.files["results"]).read_text()
    except (ScenarioError, InputError) as err:
        status, error = "failed", str(err)
    except Exception as err:  # an FMU or library error must not stop the campaign
        status, error = "failed", f"{type(err).__name__}: {err}"
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {"status": status, "error": error, "summary": summary, "table": table,
            "wall_time": time.perf_counter() - wall0, "worker": f"{os.uname().nodename}:{os.getpid()}"}


def job_for(scenario: Scenario, keep_tables: bool) -> dict:
    """The picklable description of a case that :func:`run_case` needs."""
    return {"raw": scenario.raw, "source": str(scenario.source) if scenario.source else None, "keep_tables": keep_tables}


# -- rows of campaign.csv ------------------------------------------------------
def metrics(summary: dict | None) -> dict:
    """The campaign.csv figures of one run summary.

    ``e_tf_j``: the largest ``|e1_j|`` after ``t_f`` over the agents (m for j = 1-3, rad
    for 4-6), empty if the run did not pass every agent's ``t_f``; ``e_max_j``: the same
    over the whole run; ``funnel_violations``: summed over the agents; ``switch_time``:
    the latest switch to experience (s); ``network.*``: the numbers of the summary's
    ``network`` object, when it has one.
    """
    out = {f"e_tf_{j + 1}": None for j in range(DOFS)} | {f"e_max_{j + 1}": None for j in range(DOFS)}
    out |= {"funnel_violations": None, "switch_time": None}
    if not summary or not summary.get("agents"):
        return out
    agents = list(summary["agents"].values())
    past_tf = all(a["t_f"] is not None and summary["time_reached"] > a["t_f"] for a in agents)
    for j in range(DOFS):
        out[f"e_max_{j + 1}"] = max(a["max_abs_error"][j] for a in agents)
        if past_tf:
            out[f"e_tf_{j + 1}"] = max(a["max_abs_error_after_tf"][j] for a in agents)
    violations = [a["funnel_violations"] for a in agents]
    out["funnel_violations"] = None if None in violations else sum(violations)
    switches = [a["switch_time"] for a in agents if a["switch_time"] is not None]
    out["switch_time"] = max(switches) if switches else None
    if isinstance(summary.get("network"), dict):
        out |= _flatten(summary["network"], "network")
    return out


def _flatten(data: dict, prefix: str) -> dict:
    out = {}
    for key, value in data.items():
        name = f"{prefix}.{key}"
        if isinstance(value, dict):
            out |= _flatten(value, name)
        elif isinstance(value, (bool, int, float)) or value is None:
            out[name] = int(value) if isinstance(value, bool) else value
    return out


def make_row(case: Case, record: dict | None, unfinished: str = "interrupted") -> dict:
    """One campaign.csv row; ``record`` is a case's ``campaign`` record, or None for a case
    without a result, whose status is ``unfinished`` (``pending`` while the campaign runs)."""
    row = {"id": case.id, "index": case.index} | dict(case.values) | {"seed": case.seed}
    if record is None:
        why = "not run yet" if unfinished == "pending" else "not run (campaign interrupted)"
        return row | {"status": unfinished} | metrics(None) | {"error": why, "wall_time": None}
    return row | {"status": record["status"]} | metrics(record["summary"]) | {"error": record["error"],
                                                                              "wall_time": record["wall_time"]}


def csv_text(rows: list[dict], value_columns: list[str]) -> str:
    """campaign.csv: fixed columns, the swept values, figures, ``error``; ``wall_time`` last.

    Every column but the last is deterministic (same sweep, same bytes). Floats are written
    with ``repr`` (round-trip exact), missing values as empty fields, arrays as JSON.
    """
    fixed = ["id", "index", *value_columns, "seed", "status"]
    extra = sorted({k for r in rows for k in r if k.startswith("network.")})
    figures = [k for k in metrics(None)] + extra
    columns = fixed + figures + ["error", "wall_time"]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    return buffer.getvalue()


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


# -- the campaign ----------------------------------------------------------------
class ProgressLine:
    """Cases done, failed, left and the ETA on one stderr line."""

    def __init__(self, total: int, already: int, stream=sys.stderr):
        self.total, self.already, self.stream = total, already, stream
        self.wall0 = time.perf_counter()
        self.tty = stream.isatty()

    def __call__(self, rows: dict) -> None:
        done = sum(r["status"] == "ok" for r in rows.values())
        failed = sum(r["status"] == "failed" for r in rows.values())
        left = self.total - done - failed
        ran = done + failed - self.already
        wall = time.perf_counter() - self.wall0
        eta = f"{wall / ran * left:.0f} s" if ran > 0 else "?"
        line = f"cases: {done} done, {failed} failed, {left} left of {self.total}   wall {wall:.0f} s   ETA {eta}"
        self.stream.write(("\r" + line + ("\n" if left == 0 else "")) if self.tty else line + "\n")
        self.stream.flush()


def run_campaign(sweep_path: str | Path, out_dir: str | Path | None = None, workers: int | None = None,
                 scheduler: str | None = None, resume: bool = False, keep_tables: bool = False, plots: bool = True,
                 log=None, task=run_case) -> CampaignResult:
    """Run (or resume) a campaign; see the module docstring.

    ``task`` is the function the workers run for a job (:func:`run_case`; a replacement
    must be importable by the workers). Raises :class:`SweepError` for bad input found
    before the first case runs.
    """
    log = log or (lambda text: print(text, file=sys.stderr))
    plan = plan_campaign(sweep_path)
    out = Path(out_dir) if out_dir is not None else Path("campaigns") / plan.sweep.name
    records = _open_out_dir(out, plan, resume)
    rows = {c.id: make_row(c, records[c.id]) for c in plan.cases if c.id in records}
    todo = [c for c in plan.cases if c.id not in records]
    log(f"{plan.sweep.name}: {len(plan.cases)} cases ({len(rows)} done before), output in {out}")
    interrupted = False
    files = {"csv": out / "campaign.csv"}
    with engine(workers, scheduler, log) if todo else contextlib.nullcontext() as client:
        if not resume:  # only once the engine is up: a failed start leaves no campaign behind
            atomic_write_text(out / STATE_FILE, json.dumps(_state(plan), indent=2))
        try:
            if todo:
                interrupted = _gather(client, plan, todo, out, rows, keep_tables, log, task)
        finally:
            all_rows = [rows.get(c.id) or make_row(c, None) for c in plan.cases]
            atomic_write_text(files["csv"], csv_text(all_rows, _value_columns(plan)))
    if plots and not interrupted:
        from .campaign_plots import plot_campaign

        try:
            files["plots"] = plot_campaign(out, plan.sweep, all_rows)
        except Exception as err:  # a figure must never lose the results
            log(f"auh-formation: warning: campaign plots failed: {err}")
    return CampaignResult(out, all_rows, interrupted, files)


def _value_columns(plan: Plan) -> list[str]:
    return [a.path for a in plan.sweep.axes] + [d.path for d in plan.sweep.draws]


def _open_out_dir(out: Path, plan: Plan, resume: bool) -> dict[str, dict]:
    """Check the campaign folder (nothing is written); the finished cases' records by id (resume)."""
    state_file, state = out / STATE_FILE, _state(plan)
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out: {out} is a file; give a folder for the campaign")
    if not resume:
        if state_file.exists() or (out / "campaign.csv").exists():
            raise SweepError(f"--out: {out} already holds a campaign; pass --resume to finish it or choose another --out")
        if out.is_dir() and any(out.iterdir()):
            raise SweepError(f"--out: {out} already holds files that are not a campaign; give a new or empty folder")
        return {}
    if not state_file.is_file():
        raise SweepError(f"--resume: {out} holds no campaign ({STATE_FILE} missing); run without --resume first")
    try:
        old = json.loads(state_file.read_text())
    except (OSError, ValueError) as err:
        raise SweepError(f"--resume: {state_file} is unreadable ({err}); start a new campaign in another --out") from None
    for key, what in (("sweep_hash", "sweep file"), ("base_hash", "base scenario")):
        if old.get(key) != state[key]:
            raise SweepError(f"--resume: the {what} changed since {out} was started (hash {str(old.get(key))[:12]} "
                             f"then, {state[key][:12]} now); resume with the same file or choose another --out")
    records = {}
    for case in plan.cases:
        record = _read_record(out / "cases" / case.id / "summary.json")
        if record is not None and record["status"] in DONE:
            records[case.id] = record
    return records


def _state(plan: Plan) -> dict:
    return {"sweep": str(plan.sweep.source), "sweep_hash": plan.sweep.hash, "base_hash": plan.base.hash,
            "cases": len(plan.cases)}


def _read_record(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text()).get("campaign")
    except (OSError, ValueError, AttributeError):
        return None  # missing or half-written: run the case again


def _write_case(out: Path, case: Case, result: dict) -> dict:
    """Write ``cases/<id>/summary.json`` (the run's summary plus a ``campaign`` record)."""
    folder = out / "cases" / case.id
    record = {"id": case.id, "index": case.index, "values": case.values, "seed": case.seed,
              "status": result["status"], "error": result["error"], "wall_time": result["wall_time"],
              "worker": result.get("worker"), "summary": result["summary"]}
    summary = dict(result["summary"] or {"complete": False, "error": result["error"]})
    summary["campaign"] = record
    if result.get("table") is not None:
        atomic_write_text(folder / "results.csv", result["table"])
    atomic_write_text(folder / "summary.json", json.dumps(summary, indent=2))
    return record


#: The periodic work of the LocalCluster's processes, paced for cases that run for seconds (D54).
#: Dask's defaults suit short tasks; here each tick takes the GIL from the case's thread (a
#: worker) or a core from the workers (the scheduler's process). Measured on 2 cores: a case in
#: a worker 6-8 % faster, as fast as in a plain process pool.
LOCAL_CLUSTER_PACE = {
    "distributed.worker.profile.interval": "100ms",  # the dashboard's profile: a sample each 100 ms, not 10
    "distributed.admin.tick.interval": "1s",  # the event loop's blocked-loop watchdog (20 ms)
    "distributed.admin.system-monitor.interval": "5s",  # the dashboard's CPU and memory plots (500 ms)
    "distributed.worker.memory.monitor-interval": "2s",  # the nannies' memory limit check (100 ms)
}


#: What the LocalCluster's fork server imports once, before it forks the workers (D55).
FORKSERVER_PRELOAD = ("distributed", "numpy", "fmpy", "orchestrator.runner", "orchestrator.campaigns.campaign")


def start_fork_server() -> bool:
    """Start the fork server of the LocalCluster's workers now, in the background (D55).

    Dask's nannies spawn each worker as a fresh interpreter that imports ``distributed`` again
    (0.5-0.7 s each), after this process has imported it and started the scheduler and its
    dashboard (another 1.2 s). With ``multiprocessing-method = forkserver`` the workers fork
    from one single-threaded server that imports :data:`FORKSERVER_PRELOAD` on another core
    while this process is still busy. The server starts with the environment Dask's nanny
    sets before a spawn (``distributed.nanny.pre-spawn-environ``: BLAS on one thread,
    ``MALLOC_TRIM_THRESHOLD_``), which must hold when numpy is imported, and without the
    current folder on its ``sys.path`` (Python 3.11's server ignores the path it is sent and
    puts that folder first, where a package of one of these names would shadow the real one).
    It lives as long as this process and serves every LocalCluster it starts, and any other
    ``forkserver`` use in this process (Python 3.14's default start method).

    Returns False, having started nothing, where the platform has no fork server.
    """
    import importlib.util
    import multiprocessing
    import multiprocessing.forkserver

    import dask

    from .worker_setup import SAFE_PATH_ADDED

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    # distributed's own defaults file, read (by dask's loader) without importing distributed: that is what overlaps
    package = importlib.util.find_spec("distributed").submodule_search_locations[0]
    (shipped,) = dask.config.collect_yaml(paths=[str(Path(package, "distributed.yaml"))])
    defaults = shipped["distributed"]["nanny"]["pre-spawn-environ"]
    configured = dask.config.get("distributed.nanny.pre-spawn-environ", default={})
    env = {k: os.environ.get(k, str(v)) for k, v in (defaults | configured).items() if v is not None}
    env.setdefault("PYTHONHASHSEED", "6640")  # the seed Dask's nanny gives a spawned worker
    if "PYTHONSAFEPATH" not in os.environ:  # the workers drop it again (worker_setup)
        env |= {"PYTHONSAFEPATH": "1", SAFE_PATH_ADDED: "1"}
    multiprocessing.get_context("forkserver").set_forkserver_preload(list(FORKSERVER_PRELOAD))
    with temporary_environment(env):
        multiprocessing.forkserver.ensure_running()
    return True


@contextlib.contextmanager
def engine(workers: int | None, scheduler: str | None, log):
    """A ``distributed.Client``: of a LocalCluster of ``workers`` one-thread processes started
    (and stopped) here, or of the existing cluster at ``scheduler``."""
    import dask

    # Dask's default (spawn) is replaced by the warm fork server; a user's explicit fork is kept
    method = dask.config.get("distributed.worker.multiprocessing-method", "spawn")
    if scheduler is None and method != "fork":
        try:  # first: it imports on another core while this process starts the scheduler
            if start_fork_server():
                method = "forkserver"
        except Exception as err:  # e.g. no room for its Unix socket: only a speed-up, Dask's default still works
            log(f"auh-formation: warning: no fork server for the workers ({type(err).__name__}: {err}); "
                "spawning them instead")
    from distributed import Client, LocalCluster

    cluster = None
    preload = [*dask.config.get("distributed.worker.preload", []), "orchestrator.campaigns.worker_setup"]
    local = {**LOCAL_CLUSTER_PACE, "distributed.worker.multiprocessing-method": method,
             "distributed.worker.preload": preload}  # the user's preloads, then ours: Ctrl-C is the command's
    with dask.config.set({"distributed.scheduler.allowed-failures": 0,  # we retry a dead worker's case once (D34)
                          "distributed.scheduler.worker-saturation": 1.0,  # one case per worker at a time
                          **(local if scheduler is None else {})}):
        try:
            if scheduler is None:
                with warnings.catch_warnings():  # "port 8787 in use": the address we print says where it went
                    warnings.filterwarnings("ignore", message="Port .* is already in use")
                    cluster = LocalCluster(n_workers=workers or available_cores(), threads_per_worker=1,
                                           processes=True, silence_logs=logging.ERROR)
                client = Client(cluster)
            else:
                client = Client(scheduler, timeout="15s")
        except (OSError, TimeoutError) as err:
            raise SweepError(f"--scheduler: cannot reach {scheduler}: {err}; start one with 'dask scheduler'") from None
        except ValueError as err:
            raise SweepError(f"--scheduler: {scheduler!r} is not an address ({err}); give e.g. tcp://host:8786") from None
    tornado_log = logging.getLogger("tornado.application")
    level = tornado_log.level
    try:
        log(f"dashboard: {client.dashboard_link}")
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
        tornado_log.setLevel(level)  # (raised by _gather after a Ctrl-C)


def _gather(client, plan: Plan, todo: list[Case], out: Path, rows: dict, keep_tables: bool, log, task) -> bool:
    """Submit ``todo``, gather the results into ``rows``; True if interrupted (Ctrl-C)."""
    from distributed import as_completed

    progress = ProgressLine(len(plan.cases), len(rows))
    attempts = {c.id: 0 for c in todo}
    futures = {}
    by_id = {c.id: c for c in todo}

    def submit(case: Case):  # a fresh key per attempt: a retry must not find the dead attempt
        attempts[case.id] += 1
        future = client.submit(task, job_for(plan.scenarios[case.id], keep_tables), pure=False,
                               key=task_key(case.id, plan.sweep.hash, attempts[case.id]))
        futures[future] = case.id
        return future

    pending = as_completed([submit(c) for c in todo])
    try:
        for future in pending:
            case = by_id[futures.pop(future)]
            try:
                result = future.result()
            except Exception as err:  # the worker died (KilledWorker) or the task could not run
                if attempts[case.id] < 2 and _worker_lost(err):
                    log(f"{case.id}: worker lost ({type(err).__name__}); retrying once")
                    pending.add(submit(case))
                    continue
                result = {"status": "failed", "error": f"{type(err).__name__}: {err} (attempts: {attempts[case.id]})",
                          "summary": None, "table": None, "wall_time": None}
            rows[case.id] = make_row(case, _write_case(out, case, result))
            atomic_write_text(out / "campaign.csv", csv_text([rows.get(c.id) or make_row(c, None, "pending")
                                                              for c in plan.cases], _value_columns(plan)))
            progress(rows)
    except KeyboardInterrupt:
        # a Ctrl-C inside distributed's sync() makes its cancel callback fail with a NameError that tornado
        # logs with a traceback (distributed's race, not an error of the run): quiet until the engine closes
        logging.getLogger("tornado.application").setLevel(logging.CRITICAL)
        for case in todo:  # written (atomically) just before the Ctrl-C, not in the table yet
            record = None if case.id in rows else _read_record(out / "cases" / case.id / "summary.json")
            if record is not None:
                rows[case.id] = make_row(case, record)
        log("auh-formation: interrupted; finished cases kept, campaign.csv written")
        client.cancel(list(futures))
        return True
    return False


def task_key(case_id: str, sweep_hash: str, attempt: int) -> str:
    """A fresh Dask key for one attempt of a case, in the task group ``run_case``.

    Dask groups tasks by the key's prefix (``dask.utils.key_split``). With one group for all
    cases the scheduler queues them and hands one to each worker that becomes free
    (``worker-saturation`` 1.0, one thread per worker); a group per case would assign every case
    to a worker at submission, and the last ones could wait behind a busy worker while another
    idles.
    """
    return f"run_case-{case_id}-{sweep_hash[:8]}-try{attempt}-{time.time_ns()}"


def _worker_lost(err: Exception) -> bool:
    from distributed.scheduler import KilledWorker

    return isinstance(err, KilledWorker) or type(err).__name__ in ("CommClosedError", "FutureCancelledError")
