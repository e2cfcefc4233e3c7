"""Argument types the benchmarks share: a bad value is argparse's usage error (exit code 2) naming the
option and what it takes, never a traceback from inside a run."""

from __future__ import annotations

import argparse
import math
import sys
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
    """``result`` (a :class:`~orchestrator.runner.Result`) if its run completed, else :func:`stop` naming
    the run ``what`` and its error; the run's folder keeps what it computed."""
    if not result.complete:
        stop(f"{what} did not complete: {result.summary['error']} (its results: {result.run_dir})")
    return result
