"""Build the three FMUs with pythonfmu and complete their modelDescription.

``build_all()`` packages each slave script of ``fmus/`` together with the
:mod:`auh_formation` maths package (the one implementation of every equation) and the
FMU's resources. It then completes what pythonfmu leaves out of modelDescription.xml, so
that ``fmpy.validation.validate_fmu`` reports nothing: ``UnitDefinitions`` for every
unit used and ``ModelStructure/InitialUnknowns`` listing the outputs and calculated parameters. An FMU is rebuilt
only when one of its inputs (sources, resources, options, tool versions) has changed.

Each FMU carries its own copy of the maths package under a private name
(``<fmu>_core``, imports of the slave script rewritten to match): FMUs from different
builds, or an installed ``auh_formation`` of another version, can then share one Python
process without one FMU's modules standing in for another's.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

import auh_formation
from auh_formation.files import atomic_write_text
from auh_formation.fmi_ports import UNITS

REPO = Path(__file__).resolve().parents[2]
FMU_SOURCES = REPO / "fmus"
CORE_PACKAGE = Path(auh_formation.__file__).resolve().parent
DEFAULT_BUILD_DIR = Path(os.environ.get("AUH_FORMATION_BUILD_DIR", REPO / "build" / "fmus"))
STAMPS = ".build-stamps.json"
LOCK = ".build.lock"

#: What the FMU needs from the host's Python (read by ``pythonfmu deploy``).
REQUIREMENTS = "numpy>=1.24\nscipy>=1.10\n"


@dataclass(frozen=True)
class FmuSpec:
    """One FMU of the product: its source folder and slave script.

    ``nodes`` builds a controller variant with another number of RBF nodes per
    sub-network (the weight ports' size is fixed when an FMU is built). A variant gets
    its own file, script module and core package names (``<name>_q<nodes>...``), so it
    can share a Python process with the default build.
    """

    name: str
    script: str
    options: dict = field(default_factory=dict)
    nodes: int | None = None

    @property
    def folder(self) -> Path:
        return FMU_SOURCES / self.name

    @property
    def tag(self) -> str:
        return f"{self.name}_q{self.nodes}" if self.nodes is not None else self.name

    @property
    def filename(self) -> str:
        return f"{self.tag}.fmu"

    @property
    def module(self) -> str:
        return f"{self.tag}_fmu" if self.nodes is not None else Path(self.script).stem


_STATE = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}

FMUS = {
    "auh_plant": FmuSpec("auh_plant", "auh_plant_fmu.py", _STATE),
    "formation_controller": FmuSpec("formation_controller", "formation_controller_fmu.py", _STATE),
    "leader": FmuSpec("leader", "leader_fmu.py", _STATE),
}


DEFAULT_NODES = 200


def controller_spec(nodes: int = DEFAULT_NODES) -> FmuSpec:
    """The controller FMU with ``nodes`` RBF nodes per sub-network."""
    base = FMUS["formation_controller"]
    return base if nodes == DEFAULT_NODES else FmuSpec(base.name, base.script, base.options, nodes)


def core_name(spec: FmuSpec) -> str:
    """Name of the FMU's private copy of :mod:`auh_formation`."""
    return f"{spec.tag}_core"


def vendor_script(source: str, core: str, nodes: int | None = None) -> str:
    """Point the slave script's ``auh_formation`` imports at the FMU's private copy.

    With ``nodes``, also set the default of the slave's ``nodes`` argument.
    """
    source = re.sub(r"^(\s*(?:from|import)\s+)auh_formation\b", rf"\g<1>{core}", source, flags=re.M)
    if nodes is not None:
        source, count = re.subn(r"nodes: int = \d+", f"nodes: int = {int(nodes)}", source)
        if count != 1:
            raise BuildError("the slave script has no 'nodes: int = ...' argument to set")
    return source


class BuildError(RuntimeError):
    """An FMU could not be built; the message says which and why."""


def _inputs(spec: FmuSpec) -> list[Path]:
    files = [spec.folder / spec.script, Path(__file__).resolve(), CORE_PACKAGE.parent / "auh_formation" / "fmi_ports.py"]
    files += sorted(CORE_PACKAGE.glob("*.py"))
    resources = spec.folder / "resources"
    if resources.is_dir():
        files += sorted(p for p in resources.rglob("*") if p.is_file())
    return files


def input_hash(spec: FmuSpec) -> str:
    """Hash of everything that goes into the FMU (rebuild when it changes)."""
    import pythonfmu

    h = hashlib.sha256()
    h.update(json.dumps([spec.tag, spec.script, sorted(spec.options.items()), pythonfmu.__version__,
                         auh_formation.__version__, REQUIREMENTS]).encode())
    for path in _inputs(spec):
        h.update(str(path.relative_to(REPO) if path.is_relative_to(REPO) else path.name).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def build_all(out_dir: Path | str = DEFAULT_BUILD_DIR, names=None, force: bool = False, log=print) -> dict[str, Path]:
    """Build the named FMUs (all by default) into ``out_dir``; returns name -> path."""
    return build_specs(out_dir, [FMUS[name] for name in names or FMUS], force, log)


def build_specs(out_dir: Path | str, specs, force: bool = False, log=print) -> dict[str, Path]:
    """Build FMUs into ``out_dir``; returns tag -> path.

    Unchanged FMUs (same input hash, file present) are kept as they are.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with build_lock(out_dir):
        return _build_locked(out_dir, specs, force, log)


@contextlib.contextmanager
def build_lock(out_dir: Path):
    """Hold an exclusive ``fcntl.flock`` on ``out_dir/.build.lock``.

    Several processes (the workers of a campaign) may build into one folder at once: the
    first builds, the others wait and then find the hash stamps up to date. The kernel
    drops the lock when its holder dies, so a killed build never blocks the next.
    """
    with open(out_dir / LOCK, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _build_locked(out_dir: Path, specs, force: bool, log) -> dict[str, Path]:
    stamps_file = out_dir / STAMPS
    stamps = json.loads(stamps_file.read_text()) if stamps_file.exists() else {}
    built = {}
    for spec in specs:
        target = out_dir / spec.filename
        digest = input_hash(spec)
        if not force and target.exists() and stamps.get(spec.tag) == digest:
            log(f"{spec.filename}: up to date")
        else:
            build_fmu(spec, target)
            stamps[spec.tag] = digest
            atomic_write_text(stamps_file, json.dumps(stamps, indent=2, sort_keys=True))
            log(f"{spec.filename}: built")
        built[spec.tag] = target
    return built


def build_fmu(spec: FmuSpec, target: Path) -> Path:
    """Build one FMU into ``target`` (written atomically)."""
    from pythonfmu import FmuBuilder

    script = spec.folder / spec.script
    if not script.exists():
        raise BuildError(f"{spec.name}: slave script {script} is missing")
    module = spec.module
    saved_path = list(sys.path)
    with tempfile.TemporaryDirectory(prefix=f"auh_{spec.name}_") as tmp:
        stage = Path(tmp)
        core = stage / core_name(spec)
        core.mkdir()
        for src in CORE_PACKAGE.glob("*.py"):
            shutil.copy2(src, core / src.name)
        staged_script = stage / "script" / f"{module}.py"
        staged_script.parent.mkdir()
        staged_script.write_text(vendor_script(script.read_text(), core.name, spec.nodes))
        sys.path.insert(0, str(stage))  # pythonfmu imports the script to read its variables
        (stage / "requirements.txt").write_text(REQUIREMENTS)
        project_files = [core, stage / "requirements.txt"]
        resources = spec.folder / "resources"
        if resources.is_dir():
            project_files += sorted(resources.iterdir())
        raw = stage / spec.filename
        try:
            FmuBuilder.build_FMU(staged_script, dest=raw, project_files=project_files, **spec.options)
        except Exception as err:  # pythonfmu raises bare exceptions from user code
            raise BuildError(f"{spec.name}: pythonfmu could not build {script}: {err}") from err
        finally:
            sys.path[:] = saved_path
            for name in [m for m in sys.modules if m == module or m.split(".")[0] == core.name]:
                del sys.modules[name]  # the FMU must load its own bundled copy
        tmp_target = target.with_suffix(".fmu.tmp")
        _complete_model_description(raw, tmp_target)
        os.replace(tmp_target, target)
    return target


_SOURCE_DESCRIPTIONS: dict[str, object] = {}


def source_model_description(spec: FmuSpec):
    """The (completed) modelDescription of ``spec``'s FMU, read from its slave script without building.

    The slave class is instantiated in this process under a private module name (never the
    FMU's own, which pythonfmu imports when the FMU loads) and its ``to_xml`` is completed
    exactly as the build does, so the variables and start values equal the built FMU's.
    """
    if spec.tag in _SOURCE_DESCRIPTIONS:
        return _SOURCE_DESCRIPTIONS[spec.tag]
    import importlib.util

    from fmpy import read_model_description
    from pythonfmu import Fmi2Slave

    script = spec.folder / spec.script
    loader = importlib.util.spec_from_file_location(f"_auh_source_{spec.tag}", script)
    module = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(module)
    classes = [c for c in vars(module).values()
               if isinstance(c, type) and issubclass(c, Fmi2Slave) and c.__module__ == module.__name__]
    if len(classes) != 1:
        raise BuildError(f"{script}: expected one slave class, found {len(classes)}")
    kwargs = {"nodes": spec.nodes} if spec.nodes is not None else {}
    slave = classes[0](instance_name=spec.tag, resources=str(spec.folder / "resources"), **kwargs)
    xml = complete_model_description(ET.tostring(slave.to_xml()))
    with tempfile.TemporaryDirectory(prefix="auh_md_") as tmp:
        path = Path(tmp) / "modelDescription.xml"
        path.write_bytes(xml)
        _SOURCE_DESCRIPTIONS[spec.tag] = read_model_description(str(path))
    return _SOURCE_DESCRIPTIONS[spec.tag]


def complete_model_description(xml: bytes) -> bytes:
    """Add UnitDefinitions and ModelStructure/InitialUnknowns (outputs and calculated parameters) to a
    pythonfmu modelDescription."""
    root = ET.fromstring(xml)
    variables = root.find("ModelVariables")
    used = sorted({real.get("unit") for real in variables.iter("Real") if real.get("unit")})
    unknown_units = [u for u in used if u not in UNITS]
    if unknown_units:
        raise BuildError(f"units {unknown_units} have no entry in auh_formation.fmi_ports.UNITS")
    if used and root.find("UnitDefinitions") is None:
        definitions = ET.Element("UnitDefinitions")
        for name in used:
            unit = ET.SubElement(definitions, "Unit", name=name)
            ET.SubElement(unit, "BaseUnit", {k: str(v) for k, v in UNITS[name].items()})
        children = list(root)
        position = children.index(root.find("CoSimulation")) + 1
        root.insert(position, definitions)
    structure = root.find("ModelStructure")
    if structure.find("InitialUnknowns") is None:
        # FMI 2.0 (sec. 2.2.8): the outputs (but those with initial="exact") and the calculated parameters,
        # in ascending index order
        indices = [i for i, v in enumerate(variables, 1) if v.get("causality") == "calculatedParameter"
                   or (v.get("causality") == "output" and v.get("initial") != "exact")]
        if indices:
            initial = ET.SubElement(structure, "InitialUnknowns")
            for index in indices:
                ET.SubElement(initial, "Unknown", index=str(index))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _complete_model_description(src: Path, dst: Path) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = complete_model_description(data)
            zout.writestr(item.filename, data)

