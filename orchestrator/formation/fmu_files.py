"""Checks of a user's FMU file before it is unpacked or loaded.

A corrupt zip member or a missing binary otherwise surfaces as an exception from deep
inside zipfile or fmpy, naming a temporary folder; here it is a
:class:`~orchestrator.formation.scenario.ScenarioError` naming the scenario field and the user's file.
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

from .scenario import ScenarioError


def check_fmu_file(role: str, path: Path) -> None:
    """Refuse an FMU that is not a sound zip or has no co-simulation binary for this platform.

    Parameters
    ----------
    role : str
        ``leader``, ``plant`` or ``controller``: the scenario field ``fmus.<role>``.
    path : Path
        The FMU file.
    """
    import fmpy

    where = f"fmus.{role}: {path}"
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()  # reads every member: CRC and decompression
            names = z.namelist()
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, NotImplementedError) as err:
        raise ScenarioError(f"{where} is not a readable FMU (zip: {err}); rebuild it or use \"builtin\"",
                            f"fmus.{role}") from None
    if bad is not None:
        raise ScenarioError(f"{where} is corrupt (zip member {bad} fails its CRC check); rebuild it or use \"builtin\"",
                            f"fmus.{role}")
    if "modelDescription.xml" not in names:
        raise ScenarioError(f"{where} is not an FMU (no modelDescription.xml); give an FMI 2.0 .fmu file",
                            f"fmus.{role}")
    platforms = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2
                        and not n.endswith("/")})
    if not any(n.startswith(f"binaries/{fmpy.platform}/") and not n.endswith("/") for n in names):
        has = ", ".join(platforms) if platforms else "none"
        raise ScenarioError(f"{where} has no binary for this platform ({fmpy.platform}; it has: {has}); build the FMU "
                            f"for {fmpy.platform} or use \"builtin\"", f"fmus.{role}")
