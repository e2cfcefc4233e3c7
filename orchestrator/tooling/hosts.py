"""What a non-Python host needs to load the pythonfmu FMUs, and the ecos tools' set-up.

pythonfmu's binaries embed the host's Python but do not link libpython: a C/C++ host
(ecos, Simulink, OpenModelica, Dymola) must have it loaded, and the embedded interpreter
must find numpy and scipy. :func:`python_host_environment` gives the environment that does
that on Linux (``LD_PRELOAD`` of libpython, ``PYTHONPATH`` of this environment's
site-packages); on Windows put the folder of ``python3X.dll`` on ``PATH`` instead.
"""

from __future__ import annotations

import os
import shutil
import site
import stat
import sys
import sysconfig
from pathlib import Path


def libpython() -> Path | None:
    """The shared libpython of this interpreter, if there is one."""
    libdir, name = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    if not libdir or not name:
        return None
    path = Path(libdir) / name
    return path if path.exists() else None


def python_host_environment(base: dict | None = None) -> dict:
    """Environment for a non-Python host process that loads the FMUs (Linux)."""
    env = dict(os.environ if base is None else base)
    lib = libpython()
    if lib is None:
        raise RuntimeError("this Python has no shared libpython (built with --enable-shared?): a non-Python "
                           "host cannot load pythonfmu FMUs with it")
    env["LD_PRELOAD"] = str(lib)
    paths = [p for p in site.getsitepackages() if Path(p).is_dir()]
    env["PYTHONPATH"] = os.pathsep.join(paths + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    tbb = Path(sys.prefix) / "lib"
    env["LD_LIBRARY_PATH"] = os.pathsep.join([str(tbb)] + ([env["LD_LIBRARY_PATH"]] if env.get("LD_LIBRARY_PATH") else []))
    return env


def load_tbb() -> None:
    """ecos needs libtbb.so.12; the PyPI package ``tbb`` puts it in ``sys.prefix/lib``."""
    import ctypes

    path = Path(sys.prefix) / "lib" / "libtbb.so.12"
    if path.exists():
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


def ecos_executable(folder: Path) -> Path:
    """A runnable copy of the ``ecos`` command-line program shipped in ecospy (its wheel drops the exec bit)."""
    load_tbb()
    import ecospy

    source = Path(ecospy.__file__).parent / "binaries" / "ecos"
    target = Path(folder) / "ecos"
    shutil.copy2(source, target)
    target.chmod(target.stat().st_mode | stat.S_IXUSR)
    return target
