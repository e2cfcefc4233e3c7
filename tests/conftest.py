"""Shared fixtures: the built FMUs and a plain-fmpy driver for one FMU instance."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from orchestrator.tooling.build import DEFAULT_BUILD_DIR, build_all

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def fmus() -> dict[str, Path]:
    """name -> path of the three FMUs, built (incrementally) once per session."""
    return build_all(DEFAULT_BUILD_DIR, log=lambda *a: None)


class FmuInstance:
    """One FMU instance driven through fmpy's FMU2Slave only (independent of the orchestrator)."""

    def __init__(self, path: Path, name: str = "instance", unzipdir: str | None = None):
        self.md = read_model_description(str(path))
        self.own_dir = unzipdir is None
        self.unzipdir = unzipdir or extract(str(path), unzipdir=tempfile.mkdtemp(prefix="auh_test_"))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        cb = self.callbacks = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self._log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)
        self.initialized = False

    def _log(self, env, instance, status, category, message):
        self.messages.append((status, message.decode()))

    def set_value(self, name: str, value) -> None:
        v = self.vars[name]
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "Boolean": self.fmu.setBoolean,
                  "String": self.fmu.setString}[v.type]
        setter([v.valueReference], [value])

    def set_vector(self, name: str, values) -> None:
        self.fmu.setReal([self.vars[f"{name}[{i + 1}]"].valueReference for i in range(len(values))],
                         [float(x) for x in values])

    def get(self, name: str):
        v = self.vars[name]
        getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger, "Boolean": self.fmu.getBoolean,
                  "String": self.fmu.getString}[v.type]
        return getter([v.valueReference])[0]

    def vector(self, name: str, n: int = 6) -> np.ndarray:
        return np.array(self.fmu.getReal([self.vars[f"{name}[{i + 1}]"].valueReference for i in range(n)]))

    def initialize(self) -> None:
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.initialized = True

    def close(self) -> None:
        try:
            if self.initialized:
                self.fmu.terminate()
        except Exception:
            pass
        # fmi2FreeInstance without fmpy's freeLibrary(): unloading a pythonfmu binary while
        # Python objects it created are alive crashes the interpreter at the next GC.
        self.fmu.fmi2FreeInstance(self.fmu.component)
        if self.own_dir:
            shutil.rmtree(self.unzipdir, ignore_errors=True)


@pytest.fixture
def instance(fmus):
    """Factory ``instance("auh_plant", name=...)``; every instance is freed after the test."""
    made = []

    def make(fmu: str, name: str = "instance", unzipdir=None) -> FmuInstance:
        inst = FmuInstance(fmus[fmu], name, unzipdir)
        made.append(inst)
        return inst

    yield make
    for inst in reversed(made):
        inst.close()


# -- the end of a pytest process (docs/deviations.md D51) ---------------------------------------
_SESSION = {}


def pytest_sessionfinish(session, exitstatus):
    _SESSION["exitstatus"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """End a command-line pytest run with its exit status, after every report is written, without
    the C libraries' destructors: pythonfmu's can abort the process at exit after every test
    passed (:func:`orchestrator.master.slave.exit_skipping_library_teardown`). Not when pytest
    runs inside another program (``pytest.main`` from a script or an IDE)."""
    import sys

    started_as_pytest = "pytest" in Path(sys.argv[0]).parts[-2:] or Path(sys.argv[0]).name in ("pytest", "py.test")
    if "exitstatus" in _SESSION and started_as_pytest:
        from orchestrator.master.slave import exit_skipping_library_teardown

        exit_skipping_library_teardown(_SESSION["exitstatus"])
