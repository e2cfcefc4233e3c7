"""Ctrl-C never crashes a run (issue 9): real SIGINTs sent to ``auh-formation run`` subprocesses.

Before the fix, a SIGINT raised ``KeyboardInterrupt`` inside an FMU's Python code and the
process ended with a segmentation fault (exit 139 / -11) in most tries, the summary saying
``interrupted: false``.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.master import interrupts
from orchestrator.tooling.build import DEFAULT_BUILD_DIR, build_all
from orchestrator.master.recorder import read_table

ROOT = Path(__file__).resolve().parents[1]
TWO = ROOT / "scenarios" / "two_auh.toml"
SEED = 20240912
TRIES = 20
PARALLEL = 4


def _plan(seed: int = SEED, tries: int = TRIES) -> list[dict]:
    """Seeded moments: the delay after the process announced the scenario (s), a second SIGINT
    for some tries, and a fresh (empty) build folder for one, so the SIGINT lands in the build.
    The first try comes at once after the announcement: on a fast machine the start is over
    within the shortest seeded delay (0.25 s), and some try must land before the first step."""
    rng = random.Random(seed)
    plan = []
    for i in range(tries):
        stepping = i % 3 != 0  # else during the build check, FMU loading and initialization
        delay = rng.uniform(0.0, 1.0) if stepping else rng.uniform(0.0, 0.6)
        plan.append({
            "after": "stepping" if stepping else "start",
            "delay": 0.0 if i == 0 else delay,
            "second": rng.uniform(0.05, 0.5) if i % 4 == 3 else None,  # within the 1 s window: stop at once
            "fresh_build": i == 1,
        })
    return plan


def _start(tmp: Path, i: int, fresh_build: bool) -> tuple[subprocess.Popen, Path]:
    out = tmp / f"run{i}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONFAULTHANDLER="1")  # a crash would show where
    if fresh_build:
        env["AUH_FORMATION_BUILD_DIR"] = str(tmp / f"build{i}")
    cmd = [sys.executable, "-m", "orchestrator.cli", "run", str(TWO), "--stop-time", "100000", "--no-plots",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, out


def _interrupt(proc: subprocess.Popen, out: Path, moment: dict) -> None:
    proc.stderr.readline()  # "two_auh: 2 AUHs, ...": the command has started (handler installed)
    if moment["after"] == "stepping":  # the recorder's table exists once initialization is done
        deadline = time.monotonic() + 60.0
        while not list(out.parent.glob(f".{out.name}.staging-*/results.csv.partial")) and time.monotonic() < deadline:
            time.sleep(0.02)
    time.sleep(moment["delay"])
    for delay in (0.0, moment["second"]):
        if delay is None:
            break
        time.sleep(delay)
        try:
            proc.send_signal(signal.SIGINT)
        except ProcessLookupError:
            break


def _check(proc: subprocess.Popen, out: Path, moment: dict) -> str:
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, f"{moment}: exit {proc.returncode}\n{err}"
    assert "Traceback" not in err and "Segmentation" not in err, err
    if moment["second"] is not None and not out.is_dir():
        return "stopped at once"
    assert out.is_dir(), f"{moment}: no run folder\n{err}"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["complete"] is False
    table = read_table(out / "results.csv")
    assert table["time"][-1] == summary["time_reached"]
    assert summary["time_recorded"] == summary["time_reached"]
    assert all(np.all(np.isfinite(v)) for v in table.values())
    return "stepped" if summary["steps"] > 0 else "before the first step"


@pytest.mark.fmu
@pytest.mark.scenario
def test_real_sigints_at_random_moments_never_crash(tmp_path):
    build_all(DEFAULT_BUILD_DIR, log=lambda *a: None)  # the shared FMUs are up to date before timing starts
    plan = _plan()
    seen = []
    for first in range(0, len(plan), PARALLEL):
        batch = [(i, plan[i], *_start(tmp_path, i, plan[i]["fresh_build"])) for i in range(first, min(first + PARALLEL, len(plan)))]
        for i, moment, proc, out in batch:
            _interrupt(proc, out, moment)
        for i, moment, proc, out in batch:
            seen.append(_check(proc, out, moment))
    assert len(seen) >= 20
    assert "stepped" in seen  # the tries covered stepping, and (fresh builds) the moments before it
    assert "before the first step" in seen or seen.count("stepped") < len(seen)


@pytest.mark.parametrize("presses, expected", [
    (1, "flag"),      # one SIGINT: only a flag, the block goes on
    (2, "exit 1"),    # a second one within the window: the process ends at once, code 1
])
def test_sigint_inside_catch_interrupts(presses, expected):
    code = ("import os, signal, time\n"
            "from orchestrator.master.interrupts import catch_interrupts, interrupt_requested\n"
            "with catch_interrupts():\n"
            f"    for _ in range({presses}):\n"
            "        os.kill(os.getpid(), signal.SIGINT); time.sleep(0.05)\n"
            "    print('flag' if interrupt_requested() else 'no flag', flush=True)\n"
            "print('handler restored' if signal.getsignal(signal.SIGINT) is signal.default_int_handler else 'not restored')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    if expected == "flag":
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.split() == ["flag", "handler", "restored"]
    else:
        assert proc.returncode == 1 and proc.stdout == "", (proc.returncode, proc.stdout, proc.stderr)
        assert "interrupted twice" in proc.stderr


def test_catch_interrupts_outside_the_main_thread_changes_nothing():
    import threading

    before, seen = signal.getsignal(signal.SIGINT), []

    def worker():
        with interrupts.catch_interrupts():
            seen.append(signal.getsignal(signal.SIGINT))

    thread = threading.Thread(target=worker)
    thread.start()
    thread.join()
    assert seen == [before] and signal.getsignal(signal.SIGINT) is before
