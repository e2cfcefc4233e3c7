"""One page per FMU, generated from its modelDescription (so it cannot drift).

``auh-formation docs`` writes ``docs/fmus/<fmu>.md``: what the FMU does, its port table
(families of scalars collapsed: names, value-reference ranges, causality, type, units,
defaults, descriptions), and how to use it in Simulink, OpenModelica, Dymola and other hosts.
``tests/test_compliance.py`` checks that the committed pages equal the generated ones.
"""

from __future__ import annotations

import re
from collections import OrderedDict
from pathlib import Path

from .build import REPO, REQUIREMENTS

DOCS = REPO / "docs" / "fmus"

INTRO = {
    "auh_plant": (
        "AUH plant",
        "One autonomous underwater helicopter: the 6-DOF rigid body with hydrodynamics of the paper's eq. 1 "
        "(Fossen's `M nu_dot + C(nu) nu + D(nu) nu + g(eta) = tau`, plus the paper's uncertainty `Delta(nu)` and "
        "disturbance `tau_d(t)`, each switchable and scalable), integrated by classical RK4 with inputs held over the "
        "communication step. Every physical number is a parameter; the defaults are the `paper_disc` surrogate "
        "([vehicles.md](../vehicles.md)). Outputs the pose, the velocity and diagnostics: the true lumped uncertainty "
        "`F` of the paper's eq. 3 and the applied disturbance. Near `theta = +-90 deg` (parameter `theta_limit`) and on "
        "any non-finite state or input a step returns fmi2Discard with an error message; the outputs keep their last "
        "valid values. A master in the same process may hand over its buffer of `tau` through the ASAM OSMP-style "
        "Integer inputs `tau.base.lo`, `tau.base.hi`, `tau.size` (48 bytes; 0, the default: the Real ports): each "
        "doStep then copies it into the `tau` ports first. The Integer outputs `record.*` point at one float64 "
        "buffer of every Real output (`eta`, `nu`, `eta_dot`, `F`, `tau_d`, `a_d`, 36 values), the ports' own "
        "array: the diagnostics are computed when `record.base.lo` is read, `eta` and `nu` follow every doStep, "
        "and a results table reads all of them with one fmi2GetInteger. The calculated "
        "parameters `eta.*` (variability fixed) give the address of the `eta` ports' own array, updated in place at "
        "every doStep and at the same address until fmi2FreeInstance: a master in the process reads them once and "
        "then the pose without any FMI call.",
    ),
    "formation_controller": (
        "Formation controller",
        "The controller of one AUH (paper sec. 3-4): the finite-time performance function and error transformation, "
        "the NN-based state observer (or the ESO baseline), the `alpha_dot` observer, the disturbance observer, six RBF "
        "sub-networks with the cooperative weight law (eq. 31), the control law (eq. 32), the learning window and the "
        "switch to experience (eq. 35-37). It samples its inputs at the start of each step and holds `tau` over it. "
        "It does not know the graph: each exchange period the master writes the neighbour sum "
        "`W_sum[j,k] = sum_i' a_ii' W_hat_i'[j,k]` and the `degree` (once), and reads the FMU's own weights `W_hat`. "
        "With experience (`learning = experience`, or after `t_b`) the weights are constant and need no exchange. "
        "Experience files are JSON with a header recording the network's shape "
        "(`auh_formation/learning.py`); a file of another network is refused at initialization. The number of nodes "
        "`q` is fixed when the FMU is built (`auh-formation build --nodes Q`). A master in the same process may skip "
        "the 2 x 6q Real weight ports: following ASAM OSMP's binary variable, the Integers `W_hat.base.lo`, "
        "`W_hat.base.hi`, `W_hat.size` give the address (lower and upper 32 bits, signed) and byte size of a float64 "
        "buffer with the weights in the order of the `W_hat[j,k]` ports; they are calculated parameters of "
        "variability fixed, since the buffer is the ports' own array, updated in place at every doStep, at the same "
        "address until fmi2FreeInstance (a master reads them once). Writing "
        "the address and size (8 x 6q bytes) of the master's own neighbour-sum buffer to the Integer inputs "
        "`W_sum.base.lo`, `W_sum.base.hi`, `W_sum.size` makes each doStep read `W_sum` from there instead of the "
        "`W_sum[j,k]` Real inputs (size 0, the default: the Real ports; `orchestrator.master.slave.BinaryBlock`). "
        "The per-step signals have the same path: the inputs `reference.*` (a buffer of `eta_d` then `eta_d_dot`, 12 "
        "float64) and `eta.*` (6), copied into their Real ports at the start of each doStep, and the fixed `tau.*`. "
        "So do the Integer outputs a master reads every step: `broadcasts.*`, `mode.*` and `funnel_violations.*` "
        "each point at one float64 holding the Integer's value (fixed). "
        "The output `record.*` points at `tau`, `e1`, `z1`, `z2`, `beta`, `x2_hat`, `d_hat` and `F_hat` in one "
        "buffer (48 float64), the ports' own array, for a results table: the diagnostics are computed when "
        "`record.base.lo` is read, `tau` follows every doStep.",
    ),
    "leader": (
        "Virtual leader",
        "The reference trajectory of the formation with analytic first and second derivatives. `trajectory = orbit` "
        "(default: the paper's Table 2, `[30 sin 0.1t + 20 cos 0.1t, 20 sin 0.1t - 30 cos 0.1t, 0, 0, 0, 0.1t]`, "
        "radius sqrt(1300) m, period 20 pi s, 3.6 m/s); `trajectory = table` splines a CSV "
        "`time,x,y,z,phi,theta,psi` (C2 cubic spline, its derivatives exact), by default the shipped "
        "`lawnmower_survey.csv` (5 legs of 60 m at 1.5 m/s). The calculated parameters `reference.*` (variability "
        "fixed, after ASAM OSMP's binary variable) give the address of `eta_d` then `eta_d_dot` as 12 float64, "
        "updated in place at every doStep: a master in the process reads them once, then the signals without any "
        "FMI call.",
    ),
}


def _families(md) -> "OrderedDict[str, list]":
    families: OrderedDict[str, list] = OrderedDict()
    for v in md.modelVariables:
        base = re.sub(r"\[.*\]$", "", v.name)
        families.setdefault(base, []).append(v)
    return families


def _units(variables) -> str:
    units = [v.unit or (v.declaredType.unit if v.declaredType is not None else None) or "" for v in variables]
    distinct = list(OrderedDict.fromkeys(units))
    if len(distinct) == 1:
        return distinct[0] or "-"
    if len(units) == 6:
        return ", ".join(u or "-" for u in units)
    return " / ".join(u or "-" for u in distinct)


def _start(variables) -> str:
    starts = [v.start for v in variables]
    if all(s is None for s in starts):
        return ""
    shown = [str(s) for s in starts]
    if len(set(shown)) == 1:
        return shown[0] if len(shown) == 1 else f"{shown[0]} (all)"
    if len(shown) <= 6:
        return "[" + ", ".join(_short(s) for s in shown) + "]"
    return f"{len(shown)} values"


def _short(text: str) -> str:
    try:
        return f"{float(text):.6g}"
    except ValueError:
        return text


def _name(base: str, variables) -> str:
    if len(variables) == 1 and "[" not in variables[0].name:
        return f"`{base}`"
    last = variables[-1].name[len(base):]
    ranges = re.sub(r"\d+", lambda m: "1.." + m.group(0), last)
    return f"`{base}{ranges}`"


def _description(variables) -> str:
    text = variables[0].description or ""
    if len(variables) == 6:
        text = re.sub(r" \((x|surge)\)$", "", text)
        labels = [re.search(r"\(([^()]*)\)$", v.description or "") for v in variables]
        if all(labels):
            text += " (" + ", ".join(m.group(1) for m in labels) + ")"
    return text.replace("|", "\\|")


def page(name: str, md) -> str:
    title, intro = INTRO[name]
    lines = [
        f"# {title}: `{name}.fmu`",
        "",
        "<!-- generated by `auh-formation docs` from the modelDescription; do not edit by hand -->",
        "",
        intro,
        "",
        f"FMI {md.fmiVersion} co-simulation, model identifier `{md.coSimulation.modelIdentifier}`, made with "
        f"{md.generationTool}. Capabilities: canGetAndSetFMUstate = "
        f"{str(md.coSimulation.canGetAndSetFMUstate).lower()}, canSerializeFMUstate = "
        f"{str(md.coSimulation.canSerializeFMUstate).lower()}, needsExecutionTool = "
        f"{str(md.coSimulation.needsExecutionTool).lower()} (a Python interpreter).",
        "",
        "## Ports and parameters",
        "",
        "Vectors and matrices are families of scalars (`eta[1]`..`eta[6]`, `W_hat[j,k]` row-major); their value "
        "references are consecutive in the order shown, so a master can read or write a family with one call.",
        "",
        "| name | value references | causality | type | unit | default | description |",
        "|---|---|---|---|---|---|---|",
    ]
    for causality in ("input", "output", "calculatedParameter", "parameter", "local"):
        for base, variables in _families(md).items():
            if variables[0].causality != causality:
                continue
            refs = [v.valueReference for v in variables]
            vr = str(refs[0]) if len(refs) == 1 else f"{refs[0]}-{refs[-1]}"
            variability = variables[0].variability
            kind = variables[0].type + (f" ({variability})" if variability in ("constant", "fixed")
                                        and causality != "parameter" else "")
            lines.append(f"| {_name(base, variables)} | {vr} | {causality} | {kind} | {_units(variables)} | "
                         f"{_start(variables)} | {_description(variables)} |")
    lines += ["", HOSTS.format(name=name, requirements=", ".join(REQUIREMENTS.split()))]
    return "\n".join(lines) + "\n"


HOSTS = """## Preparing the host's Python

The FMU runs Python code: its binaries (`binaries/linux64`, `binaries/win64`) embed the Python
interpreter of the host. It needs Python 3 with {requirements}: install them from the FMU's own
`resources/requirements.txt` with

    pip install pythonfmu
    pythonfmu deploy -f {name}.fmu

The FMU carries its maths (`resources/{name}_core/`) and pythonfmu's runtime; nothing of this
project needs to be installed on the host.

* **A Python host** (fmpy, libcosimpy, ecospy, `auh-formation`): libpython is already loaded.
* **A non-Python host** (Simulink, OpenModelica, Dymola, the `ecos` command line): the process must
  be able to load libpython. On Linux start the host with `LD_PRELOAD=/path/to/libpython3.X.so`
  (see `tests/test_interop.py` for `ecos`); on Windows put the Python installation (the folder of
  `python3X.dll`) on `PATH`. If numpy is in a virtual environment, also set `PYTHONPATH` to its
  `site-packages` (or `PYTHONHOME` for a relocated interpreter).

## Importing it

* **Simulink** (R2017b or newer): add an *FMU Import* block (Simscape > Utilities, or
  `fmu2slx`), point it at `{name}.fmu`, choose *Co-Simulation*; the families appear as scalar
  ports; set parameters in the block dialog. Use a fixed-step solver with the step of your
  scenario (0.01 s for the paper).
* **OpenModelica**: `File > Import > FMU` (or `importFMU("{name}.fmu")` in the OMShell), then
  instantiate the generated block; or run it directly with OMSimulator
  (`oms_addSubModel`, or an SSP from `auh-formation export --format ssp`).
* **Dymola**: `File > Import > FMU`, select co-simulation; the ports become Real connectors.
* **SSP / OSP tools**: `auh-formation export SCENARIO --format ssp|osp` writes the whole formation
  (FMUs, parameters, connections) for OMSimulator, libcosim or ecos.

Wiring in a formation (what the orchestrator does, `orchestrator/system.py`): leader `eta_d`,
`eta_d_dot` -> controller; plant `eta` -> controller `eta`; controller `tau` -> plant `tau`; the
controllers' weights through the neighbour sums.
"""


def generate(fmus: dict[str, Path], out_dir: Path = DOCS) -> list[Path]:
    """Write one page per FMU; returns the files."""
    from fmpy import read_model_description

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, path in fmus.items():
        if name not in INTRO:
            continue
        target = out_dir / f"{name}.md"
        target.write_text(page(name, read_model_description(str(path))))
        written.append(target)
    return written
