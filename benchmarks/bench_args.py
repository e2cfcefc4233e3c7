"""What the benchmarks share on the command line: a bad value is argparse's usage error (exit code 2)
naming the option and what it takes, before any run; a run that fails stops the benchmark with its
error and a kept copy of its folder (exit code 1). Never a traceback from inside a run."""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
from pathlib import Path
from typing import NoReturn


def count(minimum: int = 1):
    """``type=`` for a whole number of at least ``minimum`` (repeats, rounds, calls, cases, workers)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    return parse


def seconds(text: str) -> float:
    """``type=`` for a simulated time (s): finite and positive."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a time in s, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive, finite time in s, got {text!r}")
    return value


def stop(message: str) -> NoReturn:
    """End the benchmark with ``message`` on stderr, prefixed with the script's name, and exit code 1."""
    raise SystemExit(f"{Path(sys.argv[0]).stem}: {message}")


def completed(result, what: str):
    """``result`` (a :class:`~orchestrator.runner.Result`) if its run completed; else :func:`stop` naming the
    run ``what`` and its error, after copying its folder out of the benchmark's temporary folder (which
    goes when the benchmark stops) into a folder of its own that stays."""
    if result.complete:
        return result
    kept = ""
    if result.run_dir is not None and Path(result.run_dir).is_dir():
        folder = Path(tempfile.mkdtemp(prefix=f"{Path(sys.argv[0]).stem}_failed_")) / Path(result.run_dir).name
        shutil.copytree(result.run_dir, folder)
        kept = f" (what it computed is kept in {folder})"
    stop(f"{what} did not complete: {result.summary['error']}{kept}")


def valid_scenarios(parser: argparse.ArgumentParser, make):
    """``make()``: the scenarios a benchmark will run, made from its arguments before any run; argparse's
    usage error with the scenario's own message when they are not valid (e.g. a stop time that is not a
    whole number of steps)."""
    from orchestrator.formation.scenario import ScenarioError

    try:
        return make()
    except ScenarioError as err:
        parser.error(f"the scenario these options make is not valid: {err}")
