"""OSP-IS system structures (``OspSystemStructure.xml``, version 0.1) as :class:`SystemStructure`.

:func:`read_osp` reads what libcosim reads: simulators with their initial values, the
``LinearTransformation``, ``Sum`` and ``VectorSum`` functions (libcosim's signal names:
``in``/``out``; ``in[i]``/``out``; ``in[i][j]``/``out[j]`` and the groups ``in[i]``/``out``),
and the four kinds of connection. Variable groups come from ``<modelName>_OspModelDescription.xml``
beside the FMU or beside the system file, as in libcosim. The direction of a connection
that touches a function follows the simulator variable's causality. Parsed with lxml; the
namespaces are OSP's.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlparse

from .execution import read_descriptions
from .functions import LinearTransformation, Sum, VectorSum
from .slave import SimulationError
from .structure import Connection, FunctionInput, FunctionOutput, Simulator, StructureError, SystemStructure

NS = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"
MD_NS = "http://opensimulationplatform.com/MSMI/OSPModelDescription"
FILE = "OspSystemStructure.xml"


class OspError(ValueError):
    """An OSP-IS file cannot be run; ``str(err)`` names the file, the element and the fix."""


@dataclass
class OspSystem:
    source: Path
    structure: SystemStructure
    start_time: float
    end_time: float | None
    step_size: float | None
    algorithm: str
    grouped: frozenset  # {(simulator, variable)} of every variable in a variable group


def _q(tag: str) -> str:
    return f"{{{NS}}}{tag}"


def _parse(path: Path):
    from lxml import etree

    try:
        return etree.parse(str(path)).getroot()
    except (OSError, etree.XMLSyntaxError) as err:
        raise OspError(f"{path}: not a readable XML file: {err}") from None


def _fmu_path(base: Path, source: str) -> Path:
    url = urlparse(source)
    if url.scheme == "file":
        return Path(unquote(url.path))
    if url.scheme and len(url.scheme) > 1:
        raise OspError(f"{base / FILE}: Simulator source {source!r}: only local FMU files are supported")
    return (base / unquote(source)).resolve()


def _whole_attribute(element, attribute: str) -> int:
    """A function's whole-number attribute (``inputCount``, ``dimension``); ValueError naming it."""
    text = element.get(attribute)
    if text is None:
        raise ValueError(f"{attribute}: required")
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"{attribute} = {text!r} is not a whole number") from None


def _value(element, where: str):
    kind = element.tag.split("}")[-1]
    text = element.get("value")
    try:
        if kind == "Real":
            return float(text)
        if kind == "Integer":
            return int(text)
        if kind == "Boolean":
            return text.strip().lower() in ("true", "1")
        if kind == "String":
            return text
    except (TypeError, ValueError):
        pass
    raise OspError(f"{where}: cannot read a {kind} value from {text!r}")


def _groups(md, fmu: Path, base: Path) -> dict[str, list[str]]:
    """Variable groups of a model: name -> variables, from its OspModelDescription (if any)."""
    name = f"{md.modelName}_OspModelDescription.xml"
    for folder in (fmu.parent, base):
        path = folder / name
        if path.is_file():
            root = _parse(path)
            groups = {}
            for group in root.iter(f"{{{MD_NS}}}*"):
                refs = [v.get("ref") for v in group if v.tag == f"{{{MD_NS}}}Variable"]
                if group.get("name") and refs:
                    groups[group.get("name")] = refs
            return groups
    return {}


_SIGNAL = re.compile(r"^(in|out)(?:\[(\d+)\])?(?:\[(\d+)\])?$")


def _port(function, signal: str, group: bool, where: str) -> tuple[str, int]:
    """(port, offset) of a function signal (or signal group) name."""
    m = _SIGNAL.match(signal)
    if m is None:
        raise OspError(f"{where}: {signal!r} is not a signal of function {function.name}")
    side, first, second = m.groups()
    if isinstance(function, VectorSum) and not isinstance(function, Sum):
        if side == "in":  # in[i] (group) or in[i][j] (signal)
            port, offset = f"in[{first}]", int(second) if second is not None else 0
            ok = first is not None and (second is not None) != group
        else:  # out (group) or out[j] (signal)
            port, offset = "out", int(first) if first is not None else 0
            ok = second is None and (first is not None) != group
    else:
        port, offset = (f"in[{first}]" if first is not None else "in") if side == "in" else "out", 0
        ok = second is None and not group and (side == "in" or first is None)
    ports = function.inputs if side == "in" else function.outputs
    if not ok or port not in ports:
        raise OspError(f"{where}: {signal!r} is not a {'signal group' if group else 'signal'} of "
                       f"{type(function).__name__} {function.name}")
    return port, offset


def read_osp(path: str | Path) -> OspSystem:
    """Read an OSP-IS system structure (a file, or a folder holding ``OspSystemStructure.xml``)."""
    path = Path(path)
    if path.is_dir():
        path = path / FILE
    if not path.is_file():
        raise OspError(f"{path}: no such file; give an {FILE} or the folder holding one")
    base = path.parent
    root = _parse(path)
    if root.tag != _q("OspSystemStructure"):
        raise OspError(f"{path}: the root element is {root.tag!r}, not OspSystemStructure in namespace {NS}")

    def number(tag, default=None):
        element = root.find(_q(tag))
        if element is None or element.text is None:
            return default
        try:
            value = float(element.text)
        except ValueError:
            raise OspError(f"{path}: {tag}: {element.text!r} is not a number") from None
        if not math.isfinite(value):
            raise OspError(f"{path}: {tag}: {element.text.strip()!r} must be a finite number of seconds")
        return value

    algorithm = (root.findtext(_q("Algorithm")) or "fixedStep").strip()
    if algorithm != "fixedStep":
        raise OspError(f"{path}: Algorithm: {algorithm!r} is not supported; this master runs fixedStep systems")

    simulators, fmus, kinds = [], {}, {}  # kinds: the element type of each InitialValue
    for element in root.iterfind(f"{_q('Simulators')}/{_q('Simulator')}"):
        name, source = element.get("name"), element.get("source")
        where = f"{path}: Simulator {name!r}"
        if not name or not source:
            raise OspError(f"{path}: every Simulator needs a name and a source")
        if element.get("stepSize") is not None:
            raise OspError(f"{where}: stepSize (multi-rate) is not supported; remove it to step at BaseStepSize")
        fmu = _fmu_path(base, source)
        if not fmu.is_file():
            raise OspError(f"{where}: no FMU at {fmu}")
        values = {}
        for iv in element.iterfind(f"{_q('InitialValues')}/{_q('InitialValue')}"):
            children = list(iv)
            if len(children) != 1:
                raise OspError(f"{where}: InitialValue {iv.get('variable')!r} needs one Real/Integer/Boolean/String")
            values[iv.get("variable")] = _value(children[0], f"{where}: InitialValue {iv.get('variable')!r}")
            kinds[(name, iv.get("variable"))] = children[0].tag.split("}")[-1]
        simulators.append(Simulator(name, fmu, values))
        fmus[name] = fmu
    if not simulators:
        raise OspError(f"{path}: Simulators: the system has no simulator")
    try:
        descriptions = read_descriptions(set(fmus.values()))
    except SimulationError as err:
        raise OspError(f"{path}: {err}") from None
    variables = {name: {v.name: v for v in descriptions[fmu].modelVariables} for name, fmu in fmus.items()}
    groups = {name: _groups(descriptions[fmu], fmu, base) for name, fmu in fmus.items()}
    for s in simulators:
        unknown = [v for v in s.initial_values if v not in variables[s.name]]
        if unknown:
            raise OspError(f"{path}: Simulator {s.name!r}: InitialValue {unknown[0]!r} is not a variable of its FMU")
        for v in s.initial_values:
            declared, given = variables[s.name][v].type, kinds[(s.name, v)]
            if given != declared and not (declared == "Real" and given == "Integer"):
                article = "an" if declared[0] in "AEIOU" else "a"
                raise OspError(f"{path}: Simulator {s.name!r}: InitialValue {v!r} is {article} {declared} variable "
                               f"of its FMU, given as <{given}>; write <{declared} value=\"...\"/>")

    functions = {}
    for element in root.iterfind(f"{_q('Functions')}/*"):
        kind, name = element.tag.split("}")[-1], element.get("name")
        try:
            if kind == "LinearTransformation":
                functions[name] = LinearTransformation(name, float(element.get("factor", 1.0)),
                                                       float(element.get("offset", 0.0)))
            elif kind == "Sum":
                functions[name] = Sum(name, _whole_attribute(element, "inputCount"))
            elif kind == "VectorSum":
                functions[name] = VectorSum(name, _whole_attribute(element, "inputCount"),
                                            _whole_attribute(element, "dimension"))
            else:
                raise OspError(f"{path}: function {kind} {name!r} is not one of LinearTransformation, Sum, VectorSum")
        except (TypeError, ValueError) as err:
            raise OspError(f"{path}: function {kind} {name!r}: {err}") from None

    def endpoint(element, group: bool, where: str) -> list[str]:
        simulator, name = element.get("simulator"), element.get("name")
        if simulator not in variables:
            raise OspError(f"{where}: no simulator {simulator!r}")
        if group:
            if name not in groups[simulator]:
                raise OspError(f"{where}: {simulator} has no variable group {name!r} (its OspModelDescription "
                               f"declares {', '.join(groups[simulator]) or 'none'})")
            names = groups[simulator][name]
        else:
            names = [name]
        missing = [n for n in names if n not in variables[simulator]]
        if missing:
            raise OspError(f"{where}: {simulator} has no variable {missing[0]!r}")
        return names

    def causality(simulator: str, names: list[str]) -> str:
        return variables[simulator][names[0]].causality

    structure = SystemStructure(simulators, functions=list(functions.values()))
    for n, element in enumerate(root.iterfind(f"{_q('Connections')}/*")):
        kind = element.tag.split("}")[-1]
        where = f"{path}: Connections[{n}] ({kind})"
        group = "Group" in kind
        if kind in ("VariableConnection", "VariableGroupConnection"):
            ends = element.findall(_q("VariableGroup" if group else "Variable"))
            if len(ends) != 2:
                raise OspError(f"{where}: needs two endpoints")
            a, b = ((e.get("simulator"), endpoint(e, group, where)) for e in ends)
            if causality(*a) != "output":
                a, b = b, a
            if causality(*a) != "output" or causality(*b) not in ("input", "parameter"):
                raise OspError(f"{where}: connects {a[0]}.{a[1][0]} and {b[0]}.{b[1][0]}: one must be an output, "
                               "the other an input")
            if len(a[1]) != len(b[1]):
                raise OspError(f"{where}: the groups have {len(a[1])} and {len(b[1])} variables")
            structure.connections.append(Connection(a[0], tuple(a[1]), b[0], tuple(b[1])))
        elif kind in ("SignalConnection", "SignalGroupConnection"):
            var = element.find(_q("VariableGroup" if group else "Variable"))
            sig = element.find(_q("SignalGroup" if group else "Signal"))
            if var is None or sig is None:
                raise OspError(f"{where}: needs a variable and a signal endpoint")
            simulator, names = var.get("simulator"), endpoint(var, group, where)
            function = functions.get(sig.get("function"))
            if function is None:
                raise OspError(f"{where}: no function {sig.get('function')!r}")
            port, offset = _port(function, sig.get("name"), group, where)
            if causality(simulator, names) == "output":
                if port not in function.inputs:
                    raise OspError(f"{where}: {simulator} output feeds {function.name}.{sig.get('name')}, not an input")
                structure.function_inputs.append(FunctionInput(simulator, tuple(names), function.name, port, None, offset))
            else:
                if port not in function.outputs:
                    raise OspError(f"{where}: {function.name}.{sig.get('name')} is not an output")
                structure.function_outputs.append(FunctionOutput(function.name, port, simulator, tuple(names), offset))
        else:
            raise OspError(f"{where}: {kind} is not supported")
    try:
        structure.check()
    except StructureError as err:
        raise OspError(f"{path}: {err}") from None
    grouped = frozenset((s, v) for s, g in groups.items() for names in g.values() for v in names)
    return OspSystem(path, structure, number("StartTime", 0.0), number("EndTime"), number("BaseStepSize"), algorithm,
                     grouped)
