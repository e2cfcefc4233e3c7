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

import numpy as np
from lxml import etree
from lxml.builder import ElementMaker

from auh_formation.files import atomic_write_text

from ..formation.network import require_ideal
from ..formation.scenario import Scenario, ScenarioError
from ..formation.structure import Formation, weight_ports
from ..master.execution import Execution
from ..master.functions import AdjacencySum
from ..master.osp import MD_NS, NS
from ..master.slave import SimulationError
from ..runner import prepare

FORMATS = ("osp", "ssp")
SSP = {"ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
       "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
       "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}


def _initial_inputs(form: Formation) -> dict[str, dict[str, float]]:
    """The controllers' inputs at t0, as the master's initialization sets them."""
    out = {}

    def capture(execution):
        for c in form.structure.connections:
            if form.roles[c.target] == "controller":
                values = execution.block(c.target, c.target_variables).get(execution.start_time)  # as set
                out.setdefault(c.target, {}).update(zip(c.target_variables, values.tolist()))

    try:
        with Execution(form.structure, form.algorithm(), form.fmu_descriptions) as execution:
            execution.initialize(capture)
    except SimulationError as err:
        raise ScenarioError(f"export: the system does not initialize: {err}") from None
    return out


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


def export_scenario(scenario: Scenario, fmt: str, out: str | Path, check_step: bool = True) -> Path:
    """Write the scenario as ``fmt`` (``osp`` folder or ``ssp`` archive) at ``out``.

    Raises :class:`ScenarioError` for a Gauss-Seidel scenario whose step the Jacobi tools
    do not survive (:func:`check_jacobi_step`), unless ``check_step`` is False (an export
    meant for this master's Gauss-Seidel, ``auh-formation run OspSystemStructure.xml
    --algorithm gauss-seidel``).
    """
    if fmt not in FORMATS:
        raise ScenarioError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    require_ideal(scenario, "an OSP or SSP export (their connections cannot delay or lose messages)")
    form = prepare(scenario)
    out = Path(out)
    if fmt == "osp":
        return _export_osp(form, out, check_step)
    if check_step:
        check_jacobi_step(scenario)
    return _export_ssp(form, out)


def _typed_values(form: Formation, simulator) -> list[tuple[str, str, str]]:
    variables = {v.name: v for v in form.descriptions[form.roles[simulator.name]].modelVariables}
    return [(name, variables[name].type, _xml_value(variables[name].type, value))
            for name, value in simulator.initial_values.items()]


def _write_xml(root, path: Path) -> Path:
    text = etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="utf-8").decode()
    return atomic_write_text(path, text)


def _exchange(form: Formation) -> AdjacencySum | None:
    return next((f for f in form.structure.functions if isinstance(f, AdjacencySum)), None)


def _export_osp(form: Formation, out: Path, check_step: bool) -> Path:
    scenario, A = form.scenario, form.adjacency
    exchange = _exchange(form)
    if exchange is not None and not np.all(np.isin(A, (0.0, 1.0))):
        raise ScenarioError("graph: OSP's VectorSum adds its inputs unweighted; export needs edge weights of 1")
    if scenario.exchange_every != 1:
        raise ScenarioError("simulation.exchange_period: OSP functions run every step; export needs exchange_period = step_size")
    if check_step:
        check_jacobi_step(scenario)  # after what OSP cannot express at all
    out.mkdir(parents=True, exist_ok=True)
    copied = {}
    for sim in form.structure.simulators:
        if sim.fmu not in copied:
            shutil.copy2(sim.fmu, out / Path(sim.fmu).name)
            copied[sim.fmu] = Path(sim.fmu).name
    E = ElementMaker(namespace=NS, nsmap={None: NS})
    simulators = E.Simulators()
    for sim in form.structure.simulators:  # in Gauss-Seidel order: --algorithm gauss-seidel reproduces the scenario
        element = E.Simulator(name=sim.name, source=copied[sim.fmu])
        values = _typed_values(form, sim)
        if values:
            element.append(E.InitialValues(*[E.InitialValue(getattr(E, kind)(value=text), variable=name)
                                             for name, kind, text in values]))
        simulators.append(element)
    root = E.OspSystemStructure(E.StartTime(repr(scenario.start_time)), E.EndTime(repr(scenario.stop_time)),
                                E.BaseStepSize(repr(scenario.step_size)), E.Algorithm("fixedStep"), simulators,
                                version="0.1")
    exchanging = exchange is not None and A.any()  # an AUH without neighbours keeps W_sum = 0 and degree = 0
    connections = E.Connections()
    for c in form.structure.connections:
        for s, t in zip(c.source_variables, c.target_variables):
            connections.append(E.VariableConnection(E.Variable(simulator=c.source, name=s),
                                                    E.Variable(simulator=c.target, name=t)))
    if exchanging:
        functions = E.Functions()
        for agent, row in zip(form.agents, A):
            if row.any():
                functions.append(E.VectorSum(name=f"{agent.name}_W_sum", inputCount=str(int(row.sum())),
                                             dimension=str(6 * form.nodes)))
        root.insert(root.index(simulators) + 1, functions)
        for agent, row in zip(form.agents, A):
            if not row.any():
                continue
            for slot, k in enumerate(np.flatnonzero(row)):
                connections.append(E.SignalGroupConnection(
                    E.VariableGroup(simulator=form.agents[k].controller, name="W_hat"),
                    E.SignalGroup(function=f"{agent.name}_W_sum", name=f"in[{slot}]")))
            connections.append(E.SignalGroupConnection(E.SignalGroup(function=f"{agent.name}_W_sum", name="out"),
                                                       E.VariableGroup(simulator=agent.controller, name="W_sum")))
    root.append(connections)
    path = _write_xml(root, out / "OspSystemStructure.xml")
    if exchanging:
        out_names, in_names = weight_ports(form.nodes)
        M = ElementMaker(namespace=MD_NS, nsmap={None: MD_NS})
        groups = M.VariableGroups(*[M.Generic(*[M.Variable(ref=n) for n in names], name=group)
                                    for group, names in (("W_hat", out_names), ("W_sum", in_names))])
        model = form.descriptions["controller"].modelName
        _write_xml(M.OspModelDescription(groups), out / f"{model}_OspModelDescription.xml")
    return path


def _export_ssp(form: Formation, out: Path) -> Path:
    scenario = form.scenario
    starts = _initial_inputs(form)
    variables = {role: {v.name: v for v in md.modelVariables} for role, md in form.descriptions.items()}
    connected = {}
    for c in form.structure.connections:
        for name in c.source_variables:
            connected.setdefault(c.source, {})[name] = "output"
        for name in c.target_variables:
            connected.setdefault(c.target, {})[name] = "input"
    ssc, ssd, ssv = (ElementMaker(namespace=SSP[p], nsmap=SSP) for p in ("ssc", "ssd", "ssv"))
    files, elements = {}, ssd.Elements()
    for sim in form.structure.simulators:
        role = form.roles[sim.name]
        source = files.setdefault(sim.fmu, f"resources/{Path(sim.fmu).name}")
        connectors = ssd.Connectors(*[ssd.Connector(getattr(ssc, variables[role][n].type)(), name=n, kind=kind)
                                      for n, kind in connected.get(sim.name, {}).items()])
        values = _typed_values(form, sim)
        if role == "controller":  # SSP 1.0 cannot sum: each controller adapts alone (degree 0, deviation D26)
            values = [v for v in values if v[0] != "degree"] + [("degree", "Real", "0.0")]
            values += [(n, "Real", repr(v)) for n, v in starts[sim.name].items()]
        parameters = ssv.Parameters(*[ssv.Parameter(getattr(ssv, kind)(value=text), name=name)
                                      for name, kind, text in values])
        elements.append(ssd.Component(
            connectors,
            ssd.ParameterBindings(ssd.ParameterBinding(ssd.ParameterValues(
                ssv.ParameterSet(parameters, version="1.0", name="initial")))),
            name=sim.name, source=source, type="application/x-fmu-sharedlibrary"))
    connections = ssd.Connections(*[
        ssd.Connection(startElement=c.source, startConnector=s, endElement=c.target, endConnector=t)
        for c in form.structure.connections for s, t in zip(c.source_variables, c.target_variables)])
    note = ("auh-formation export of scenario {name} (hash {hash}). SSP 1.0 connections cannot form the neighbour "
            "sums of the weight exchange, so every controller here adapts alone (degree = 0); the OSP export keeps "
            "the exchange. The controllers' inputs carry their t0 values as start values for masters that do not "
            "propagate outputs during initialization.").format(name=scenario.name, hash=scenario.hash[:16])
    root = ssd.SystemStructureDescription(
        ssd.System(elements, connections, name="formation", description=note),
        ssd.DefaultExperiment(startTime=repr(scenario.start_time), stopTime=repr(scenario.stop_time)),
        version="1.0", name=scenario.name, generationTool="auh-formation")
    document = etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="UTF-8")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", document)
        for fmu, arcname in files.items():
            z.write(fmu, arcname)
    os.replace(tmp, out)
    return out
