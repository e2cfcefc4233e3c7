"""Export a scenario's system structure for other co-simulation tools.

* ``osp``: a folder with ``OspSystemStructure.xml`` (OSP-IS, read by libcosim and its
  front ends), the FMUs, and ``<modelName>_OspModelDescription.xml`` declaring the weight
  ports as variable groups. The weight exchange becomes one ``VectorSum`` function per
  controller (``W_sum_i = sum over neighbours of W_hat_k``), so the formation runs complete.
* ``ssp``: an SSP 1.0 archive (``SystemStructure.ssd``, ``resources/*.fmu``) with every
  parameter in a component-level parameter set named ``initial``. SSP 1.0 connections are
  one-to-one, so they cannot form the neighbour sums: the controllers of an SSP export
  adapt independently (``degree = 0``), which the file states in its annotation.

Both are Jacobi-stepped by the tools known to read them (libcosim, ecos, OMSimulator), which
the paper scenario at h = 0.01 s does not survive (docs/deviations.md D7): export with a
smaller step (``--step-size``) for those tools.
"""

from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from auh_formation.files import atomic_write_text

from .runner import Session, prepare
from .scenario import Scenario, ScenarioError
from .slave import SimulationError
from .system import SystemStructure

FORMATS = ("osp", "ssp")


def _initial_inputs(scenario: Scenario, system: SystemStructure, descriptions) -> dict[str, dict[str, float]]:
    """The controllers' inputs at t0, as the orchestrator's initialization sets them."""
    session = None
    try:
        session = Session(system, descriptions)
        session.start(scenario, None)
        out = {a.controller: {} for a in system.agents}
        for c in system.connections:
            if c.target in out:
                values = session.slaves[c.target].block(c.target_variables).values
                out[c.target].update(zip(c.target_variables, values.tolist()))
        return out
    except SimulationError as err:
        raise ScenarioError(f"export: the system does not initialize: {err}") from None
    finally:
        if session is not None:
            session.close()


def _xml_value(kind: str, value) -> str:
    if kind == "Boolean":
        return "true" if value else "false"
    return repr(float(value)) if kind == "Real" else str(value)


#: Largest step at which the tools an export is for (libcosim, ecos, OMSimulator, fmpy.ssp:
#: all step every FMU in parallel, Jacobi) keep a Gauss-Seidel scenario stable (s; D7, D25, D27).
JACOBI_SAFE_STEP = 0.005


def check_jacobi_step(scenario: Scenario) -> None:
    """Refuse to export a Gauss-Seidel scenario at a step the Jacobi tools do not survive.

    The paper's funnel ends at ``beta_inf = 0.03``; with Jacobi's one-step delay on ``tau``
    it diverges at 0.01 s (``paper_lozenge`` in libcosim reaches 1e20 within 30 s, D7).
    A scenario written for Jacobi already runs in this master as it will in the tools.
    """
    if scenario.algorithm == "gauss-seidel" and scenario.step_size > JACOBI_SAFE_STEP * (1 + 1e-12):
        raise ScenarioError(
            f"--step-size: {scenario.name} is stepped Gauss-Seidel at {scenario.step_size:g} s, but the tools an "
            f"export is for step Jacobi, which this formation does not survive above {JACOBI_SAFE_STEP:g} s "
            f"(docs/deviations.md D7, D27); add --step-size {JACOBI_SAFE_STEP:g}", "simulation.step_size")


def export_scenario(scenario: Scenario, fmt: str, out: str | Path) -> Path:
    """Write the scenario as ``fmt`` (``osp`` folder or ``ssp`` archive) at ``out``.

    Raises :class:`ScenarioError` for a Gauss-Seidel scenario whose step the Jacobi tools
    do not survive (:func:`check_jacobi_step`).
    """
    if fmt not in FORMATS:
        raise ScenarioError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    _, descriptions, system = prepare(scenario)
    out = Path(out)
    if fmt == "osp":
        return _export_osp(scenario, system, descriptions, out)
    return _export_ssp(scenario, system, descriptions, out)


def _instance_values(system: SystemStructure, descriptions, inst) -> list[tuple[str, str, str]]:
    variables = {v.name: v for v in descriptions[inst.role].modelVariables}
    return [(name, variables[name].type, _xml_value(variables[name].type, value)) for name, value in inst.parameters.items()]


def _export_osp(scenario: Scenario, system: SystemStructure, descriptions, out: Path) -> Path:
    A = system.adjacency
    if system.nodes and not np.all(np.isin(A, (0.0, 1.0))):
        raise ScenarioError("graph: OSP's VectorSum adds its inputs unweighted; export needs edge weights of 1")
    if scenario.exchange_every != 1:
        raise ScenarioError("simulation.exchange_period: OSP functions run every step; export needs exchange_period = step_size")
    check_jacobi_step(scenario)  # after what OSP cannot express at all
    out.mkdir(parents=True, exist_ok=True)
    copied = {}
    for inst in system.instances:
        if inst.fmu not in copied:
            target = out / inst.fmu.name
            shutil.copy2(inst.fmu, target)
            copied[inst.fmu] = target.name
    lines = ['<?xml version="1.0" encoding="utf-8" ?>',
             '<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure" version="0.1">',
             f"    <StartTime>{scenario.start_time!r}</StartTime>",
             f"    <BaseStepSize>{scenario.step_size!r}</BaseStepSize>",
             "    <Algorithm>fixedStep</Algorithm>",
             "    <Simulators>"]
    degrees = dict(zip([a.controller for a in system.agents], A.sum(axis=1)))
    for inst in system.instances:
        lines.append(f"        <Simulator name={quoteattr(inst.name)} source={quoteattr(copied[inst.fmu])}>")
        values = _instance_values(system, descriptions, inst)
        if inst.role == "controller":
            values.append(("degree", "Real", repr(float(degrees[inst.name]))))
        if values:
            lines.append("            <InitialValues>")
            for name, kind, text in values:
                lines.append(f"                <InitialValue variable={quoteattr(name)}><{kind} value={quoteattr(text)}/></InitialValue>")
            lines.append("            </InitialValues>")
        lines.append("        </Simulator>")
    lines.append("    </Simulators>")
    exchanging = system.nodes and A.any()  # an AUH without neighbours keeps W_sum = 0 and degree = 0
    if exchanging:
        lines.append("    <Functions>")
        for agent, row in zip(system.agents, A):
            if row.any():
                lines.append(f'        <VectorSum name="{agent.name}_W_sum" inputCount="{int(row.sum())}" dimension="{6 * system.nodes}"/>')
        lines.append("    </Functions>")
    lines.append("    <Connections>")
    for c in system.connections:
        for s, t in zip(c.source_variables, c.target_variables):
            lines.append(f'        <VariableConnection><Variable simulator="{c.source}" name="{s}"/>'
                         f'<Variable simulator="{c.target}" name="{t}"/></VariableConnection>')
    if exchanging:
        for agent, row in zip(system.agents, A):
            if not row.any():
                continue
            for slot, k in enumerate(np.flatnonzero(row)):
                lines.append(f'        <SignalGroupConnection><VariableGroup simulator="{system.agents[k].controller}" name="W_hat"/>'
                             f'<SignalGroup function="{agent.name}_W_sum" name="in[{slot}]"/></SignalGroupConnection>')
            lines.append(f'        <SignalGroupConnection><SignalGroup function="{agent.name}_W_sum" name="out"/>'
                         f'<VariableGroup simulator="{agent.controller}" name="W_sum"/></SignalGroupConnection>')
    lines += ["    </Connections>", "</OspSystemStructure>", ""]
    atomic_write_text(out / "OspSystemStructure.xml", "\n".join(lines))
    if exchanging:
        out_names, in_names = system.weight_ports
        model = descriptions["controller"].modelName
        md = ['<?xml version="1.0" encoding="utf-8" ?>',
              '<OspModelDescription xmlns="http://opensimulationplatform.com/MSMI/OSPModelDescription">',
              "    <VariableGroups>"]
        for group, names in (("W_hat", out_names), ("W_sum", in_names)):
            md.append(f'        <Generic name="{group}">')
            md += [f'            <Variable ref="{n}"/>' for n in names]
            md.append("        </Generic>")
        md += ["    </VariableGroups>", "</OspModelDescription>", ""]
        atomic_write_text(out / f"{model}_OspModelDescription.xml", "\n".join(md))
    return out / "OspSystemStructure.xml"


def _export_ssp(scenario: Scenario, system: SystemStructure, descriptions, out: Path) -> Path:
    check_jacobi_step(scenario)
    starts = _initial_inputs(scenario, system, descriptions)
    variables = {role: {v.name: v for v in md.modelVariables} for role, md in descriptions.items()}
    connected = {}
    for c in system.connections:
        for name in c.source_variables:
            connected.setdefault(c.source, {})[name] = "output"
        for name in c.target_variables:
            connected.setdefault(c.target, {})[name] = "input"
    files = {}
    components = []
    for inst in system.instances:
        source = files.setdefault(inst.fmu, f"resources/{inst.fmu.name}")
        connectors = "\n".join(
            f'          <ssd:Connector name={quoteattr(n)} kind="{kind}"><ssc:{variables[inst.role][n].type}/></ssd:Connector>'
            for n, kind in connected.get(inst.name, {}).items())
        values = _instance_values(system, descriptions, inst)
        if inst.role == "controller":
            values += [("degree", "Real", "0.0")] + [(n, "Real", repr(v)) for n, v in starts[inst.name].items()]
        parameters = "\n".join(f'                <ssv:Parameter name={quoteattr(n)}><ssv:{k} value={quoteattr(t)}/></ssv:Parameter>'
                               for n, k, t in values)
        components.append(f'''      <ssd:Component name={quoteattr(inst.name)} source={quoteattr(source)} type="application/x-fmu-sharedlibrary">
        <ssd:Connectors>
{connectors}
        </ssd:Connectors>
        <ssd:ParameterBindings>
          <ssd:ParameterBinding>
            <ssd:ParameterValues>
              <ssv:ParameterSet version="1.0" name="initial">
                <ssv:Parameters>
{parameters}
                </ssv:Parameters>
              </ssv:ParameterSet>
            </ssd:ParameterValues>
          </ssd:ParameterBinding>
        </ssd:ParameterBindings>
      </ssd:Component>''')
    connections = "\n".join(
        f'      <ssd:Connection startElement="{c.source}" startConnector="{s}" endElement="{c.target}" endConnector="{t}"/>'
        for c in system.connections for s, t in zip(c.source_variables, c.target_variables))
    note = ("auh-formation export of scenario {name} (hash {hash}). SSP 1.0 connections cannot form the neighbour "
            "sums of the weight exchange, so every controller here adapts alone (degree = 0); the OSP export keeps "
            "the exchange. The controllers' inputs carry their t0 values as start values for masters that do not "
            "propagate outputs during initialization.").format(name=scenario.name, hash=scenario.hash[:16])
    ssd = f'''<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
                                xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
                                xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
                                version="1.0" name={quoteattr(scenario.name)} generationTool="auh-formation">
  <ssd:System name="formation" description={quoteattr(note)}>
    <ssd:Elements>
{chr(10).join(components)}
    </ssd:Elements>
    <ssd:Connections>
{connections}
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="{scenario.start_time!r}" stopTime="{scenario.stop_time!r}"/>
</ssd:SystemStructureDescription>
'''
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        for fmu, arcname in files.items():
            z.write(fmu, arcname)
    os.replace(tmp, out)
    return out

