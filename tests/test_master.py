"""The generic master: functions, OSP-IS systems that are not formations, the export read back."""

import json
import tomllib

import numpy as np
import pytest
import tomlw
from lxml import etree
from lxml.builder import ElementMaker
from numpy.testing import assert_allclose, assert_array_equal

from auh_formation.parameters import group
from auh_formation.plant import plant_from_parameters
from auh_formation.trajectories import trajectory_from_parameters
from conftest import ROOT
from orchestrator.cli import main
from orchestrator.formation.direct import defaults
from orchestrator.formation.network import NetworkExchange
from orchestrator.master import functions
from orchestrator.master.functions import AdjacencySum, LinearTransformation, NeighbourSums, Sum, VectorSum
from orchestrator.master.osp import MD_NS, NS, OspError, read_osp
from orchestrator.master.recorder import Recorder, format_reals, read_table
from orchestrator.outputs.export import export_scenario
from orchestrator.runner import run_scenario, run_system
from orchestrator.tooling.build import FMU_SOURCES, FMUS, source_model_description

SCHEMAS = ROOT / "tests" / "schemas"
E = ElementMaker(namespace=NS, nsmap={None: NS})


# -- the results table's number format ---------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recorded_floats_read_back_exactly_in_at_most_repr_s_digits(seed):
    rng = np.random.default_rng(seed)
    values = rng.standard_normal(5000) * 10.0 ** rng.integers(-320, 300, 5000)
    values[:8] = [0.0, -0.0, 0.1, 1e-5, 1e16, 5e-324, 1.7976931348623157e308, 123456789.0]
    fields = format_reals(values).decode().split(",")
    assert len(fields) == values.size
    assert_array_equal(np.array([float(f) for f in fields]), values)  # the round trip, bit for bit
    assert np.signbit(float(fields[1]))
    digits = [len(f.split("e")[0].replace("-", "").replace(".", "").strip("0")) for f in fields]
    shortest = [len(repr(v).split("e")[0].replace("-", "").replace(".", "").strip("0")) for v in values.tolist()]
    assert digits == shortest  # the same significant digits as repr's shortest round trip


def test_non_finite_recorded_values_are_written_as_python_and_numpy_read_them():
    values = np.array([1.5, np.nan, np.inf, -np.inf, 0.25])
    fields = format_reals(values).decode().split(",")
    assert fields == ["1.5", "nan", "inf", "-inf", "0.25"]
    assert_array_equal(np.loadtxt([",".join(fields)], delimiter=","), values)


# -- functions against hand computations --------------------------------------------------
class _Real:
    type = "Real"


class _Execution:
    """What a Recorder asks of an execution: one simulator ``s`` with the Reals ``a`` and ``b``, whose
    block reads ``now`` (a list the test changes between the steps)."""

    def __init__(self, now):
        self.now = now

    def variables(self, simulator):
        return {"a": _Real(), "b": _Real()}

    def block(self, simulator, names, every, *binary):
        now = self.now
        return type("Block", (), {"get": lambda self, t: np.array(now)})()


def test_a_recorder_reads_a_row_at_its_step_and_writes_it_when_completed(tmp_path):
    """``observe`` reads the row of a step on the grid; ``complete`` writes it (D71: an execution may
    call it later), before the next row is read and at ``close``; rows off the grid are only seen.
    The values written are the ones of the row's step, not of the moment it is written."""
    now = [1.0, 2.0]
    path = tmp_path / "results.csv"
    recorder = Recorder(path, _Execution(now), [("s", ["a", "b"])], every=2)
    partial = recorder.partial

    def rows():
        return partial.read_text().splitlines()[1:]

    recorder.observe(0, 0.0)
    now[:] = [3.0, 4.0]  # the next step's values: not the row's
    assert rows() == []
    assert recorder.complete() and not recorder.complete()
    assert rows() == ["0.0,1.0,2.0"]
    recorder.observe(1, 0.5)  # off the grid
    assert not recorder.complete()
    recorder.observe(2, 1.0)
    now[:] = [5.0, 6.0]
    recorder.observe(3, 1.5)
    recorder.observe(4, 2.0)  # the row of t = 1 s first
    assert rows() == ["0.0,1.0,2.0", "1.0,3.0,4.0"]
    now[:] = [7.0, 8.0]
    recorder.observe(5, 2.5)
    assert recorder.close() == path  # the pending row of t = 2 s, then the last step's, off the grid
    assert path.read_text().splitlines() == ["time,s.a,s.b", "0.0,1.0,2.0", "1.0,3.0,4.0", "2.0,5.0,6.0",
                                             "2.5,7.0,8.0"]


def test_linear_transformation():
    f = LinearTransformation("f", factor=-2.5, offset=0.75)
    f.port("in")[0] = 4.0
    f.calculate(0.0)
    assert f.port("out")[0] == -2.5 * 4.0 + 0.75


@pytest.mark.parametrize("inputs", [[[1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0], [0.5, -1.0, 1e-9]], [[1e16, 1.0, -1.0]] * 3])
def test_vector_sum(inputs):
    f = VectorSum("v", len(inputs), 3)
    for i, values in enumerate(inputs):
        f.port(f"in[{i}]")[:] = values
    f.calculate(0.0)
    expected = np.zeros(3)
    for values in inputs:  # left to right, as libcosim sums
        expected = expected + np.array(values)
    assert_array_equal(f.port("out"), expected)


def test_sum_of_scalars():
    f = Sum("s", 3)
    for i, v in enumerate((1.5, -0.25, 2.0)):
        f.port(f"in[{i}]")[0] = v
    f.calculate(0.0)
    assert f.port("out")[0] == 3.25


def test_adjacency_sum_equals_the_neighbour_sums_and_reports_only_affected_receivers():
    A = np.array([[0, 1, 0, 1], [1, 0, 2.5, 0], [0, 1, 0, 0], [0, 0, 0, 0]], float)
    f = AdjacencySum("x", A, 5)
    W = np.random.default_rng(3).normal(size=(4, 5))
    for k in range(4):
        f.port(f"in[{k}]")[:] = W[k]
    assert f.calculate(0.0) is None
    for i in range(4):
        assert_allclose(f.port(f"out[{i}]"), sum(A[i, k] * W[k] for k in range(4)), rtol=1e-15)
    assert f.calculate(0.0, {"in[2]"}) == {"out[1]"}  # only AUH 2 receives from 3
    assert f.calculate(0.0, {"in[0]"}) == {"out[1]"}
    assert f.calculate(0.0, {"in[1]"}) == {"out[0]", "out[2]"}
    assert f.calculate(0.0, set()) == ()
    # every input changed (an adaptive exchange's step, answered from a set built once): AUH 3 receives nothing
    assert f.calculate(0.0, {f"in[{k}]" for k in range(4)}) == {"out[0]", "out[1]", "out[2]"}
    assert f.calculate(0.0, ["in[0]", "in[0]", "in[1]", "in[2]"]) == {"out[0]", "out[1]", "out[2]"}  # a list
    assert f.calculate(0.0, ["in[2]", "in[2]", "in[2]", "in[2]"]) == {"out[1]"}  # as many names as inputs, one input


def _graph(kind: str, n: int, rng) -> np.ndarray:
    A = np.zeros((n, n))
    if kind == "ring":
        for i in range(n):
            A[i, (i + 1) % n] = A[i, (i - 1) % n] = 1.0
    elif kind == "complete":
        A = 1.0 - np.eye(n)
    elif kind == "star":
        A[0, 1:] = A[1:, 0] = 1.0
    else:  # weighted, directed, with an isolated receiver
        A = (rng.random((n, n)) < 0.4) * rng.uniform(0.1, 3.0, (n, n))
        np.fill_diagonal(A, 0.0)
        A[n // 2] = 0.0
    return A


@pytest.mark.parametrize("kernel", [True, False], ids=["kernel", "public-product"])
@pytest.mark.parametrize("kind, n", [("ring", 4), ("ring", 64), ("complete", 16), ("star", 9), ("weighted", 12)])
def test_neighbour_sums_are_each_rows_ordered_sum_whatever_rows_come_with_it(monkeypatch, kernel, kind, n):
    """Each row is sum_k a_ik X[k] term by term in ascending k: with unit weights every term is exact and
    the sums equal a left-to-right loop bit for bit; weighted, within rounding (a platform whose compiler
    fuses a * x + y rounds once less). A row's value never depends on the other rows (a parallel run
    computes any subset), and every row and the public product give the same bits."""
    if not kernel:
        monkeypatch.setattr(functions, "_csr_matvecs", None)
    rng = np.random.default_rng(n)
    A = _graph(kind, n, rng)
    X = rng.normal(size=(n, 50)) * rng.uniform(0.1, 1e3, (n, 1))
    sums = NeighbourSums(A)
    Y = sums(X)
    loop = np.zeros_like(X)
    for i in range(n):
        for k in np.flatnonzero(A[i]):
            loop[i] = loop[i] + A[i, k] * X[k]
    if kind == "weighted":
        assert_allclose(Y, loop, rtol=1e-14, atol=0)
    else:
        assert_array_equal(Y, loop)
    assert_array_equal(Y, sums.matrix @ X)
    out = np.full_like(X, np.nan)
    assert sums(X, out=out) is out
    assert_array_equal(out, Y)
    for i in range(n):
        assert_array_equal(sums.row(i, X), Y[i])
    assert_array_equal(NeighbourSums(A[n // 3:])(X), Y[n // 3:])  # a block of rows alone
    assert_array_equal(Y[np.flatnonzero(~A.any(axis=1))], 0.0)


@pytest.mark.parametrize("kind, n", [("ring", 16), ("complete", 5), ("star", 9), ("weighted", 12)])
def test_an_adjacency_sum_split_into_blocks_of_rows_computes_each_block_as_the_whole(kind, n):
    """The blocks a parallel run's processes compute (AdjacencySum.split, D68): each block's rows equal the
    whole product's bit for bit, over the same X and Y; a block reads the inputs of its non-zero columns;
    what the function reports does not need the calculation."""
    rng = np.random.default_rng(n)
    A = _graph(kind, n, rng)
    f = AdjacencySum("x", A, 7)
    f.X[:] = rng.normal(size=f.X.shape)
    whole = f.sums(f.X)
    for first, stop in [(0, n), (0, 1), (1, n // 2), (n // 2, n), (n - 1, n)]:
        f.Y[:] = np.nan
        part = f.split([f"out[{i}]" for i in range(stop - 1, first - 1, -1)])  # in any order
        part.bind(f.X, f.Y)()
        assert_array_equal(f.Y[first:stop], whole[first:stop])
        assert np.isnan(f.Y[:first]).all() and np.isnan(f.Y[stop:]).all()  # nothing else written
        assert part.reads == {f"in[{k}]" for k in range(n) if A[first:stop, k].any()}
    assert f.split(["out[0]", "out[2]"]) is None and f.split([]) is None  # not one contiguous block
    every = {f"in[{k}]" for k in range(n)}
    for changed in (None, set(), {"in[0]"}, {"in[1]", f"in[{n - 1}]"}, every, every - {"in[0]"}):
        assert f.reports(changed) == f.calculate(0.0, changed) if changed != set() else f.calculate(0.0, changed) == ()
        if changed:  # the receivers of the changed inputs, from the adjacency's columns
            assert f.reports(changed) == {f"out[{i}]" for port in changed for i in np.flatnonzero(A[:, int(port[3:-1])])}


@pytest.mark.parametrize("X_shape, out_shape, message", [
    ((3, 5), None, r"X must have shape \(4, values\), got \(3, 5\)"),
    ((4,), None, r"X must have shape \(4, values\)"),
    ((4, 5), (4, 4), r"out must have shape \(4, 5\), got \(4, 4\)"),
    ((4, 5), (3, 5), r"out must have shape \(4, 5\)"),
])
def test_neighbour_sums_refuse_shapes_that_do_not_fit(X_shape, out_shape, message):
    """scipy's kernel reads and writes by the sizes it is given: a wrong shape must be an error before it."""
    sums = NeighbourSums(_graph("ring", 4, None))
    X, out = np.ones((4, 5)), np.zeros((4, 5))
    sums(X, out=out)  # arrays that fit, checked once and remembered: the next ones are checked again
    with pytest.raises(ValueError, match=message):
        sums(np.ones(X_shape), out=None if out_shape is None else np.zeros(out_shape))


def test_neighbour_sums_into_their_own_input_are_right():
    """``out`` overlapping ``X`` takes the product that reads X whole before writing."""
    A = _graph("ring", 6, None)
    X = np.random.default_rng(7).normal(size=(6, 8))
    expected = NeighbourSums(A)(X)
    assert_array_equal(NeighbourSums(A)(X, out=X), expected)


def test_neighbour_sums_cost_the_edges_not_the_square():
    """The product visits each edge once: a sparse matrix of the graph, not N x N (the dense product
    of a 256-AUH ring took 4.1 ms against 0.27 ms, docs/benchmarks-log.md)."""
    sums = NeighbourSums(_graph("ring", 256, None))
    assert sums.matrix.nnz == 512 and sums.matrix.format == "csr"


def _bump(memory):
    """An allocator handing out consecutive pieces of ``memory``."""
    used = [0]

    def allocate(shape):
        view = memory[used[0]:used[0] + int(np.prod(shape))].reshape(shape)
        used[0] += view.size
        return view

    return allocate, used


@pytest.mark.parametrize(
    "make",
    [
        lambda: AdjacencySum("x", [[0, 1, 0], [1, 0, 2.5], [0, 1, 0]], 4),
        lambda: NetworkExchange("n", None, [[0, 1, 0], [1, 0, 2.5], [0, 1, 0]], 4, 0.01, 0.0),
        lambda: VectorSum("v", 3, 2),
        lambda: Sum("s", 3),
        lambda: LinearTransformation("l", 2.0, -1.0),
    ],
    ids=["AdjacencySum", "NetworkExchange", "VectorSum", "Sum", "LinearTransformation"],
)
def test_a_placed_function_computes_in_the_memory_it_was_given_as_before(make):
    f, twin = make(), make()
    rng = np.random.default_rng(7)
    for port in f.inputs:
        f.port(port)[:] = twin.port(port)[:] = rng.normal(size=f.inputs[port])
    memory = np.full(sum({**f.inputs, **f.outputs}.values()), np.nan)
    allocate, used = _bump(memory)
    f.place(allocate)
    assert used[0] == memory.size  # every port, once
    for port in {**f.inputs, **f.outputs}:
        assert np.shares_memory(f.port(port), memory)
        assert_array_equal(f.port(port), twin.port(port))  # the values kept (outputs still zero)
    for name in ("X", "Y"):  # a matrix of rows stays whole: one product over the ports in place
        if hasattr(f, name):
            matrix = getattr(f, name)
            assert np.shares_memory(matrix, memory) and matrix.flags.c_contiguous
            assert all(np.shares_memory(matrix[k], f.port(p)) for k, p in enumerate(f._matrices[name]))
    f.calculate(0.0)
    twin.calculate(0.0)
    for port in f.outputs:
        assert_array_equal(f.port(port), twin.port(port))
    f.place(np.zeros)  # back into memory of its own
    assert not any(np.shares_memory(f.port(port), memory) for port in {**f.inputs, **f.outputs})
    memory[:] = np.nan
    f.calculate(0.0)
    for port in f.outputs:
        assert_array_equal(f.port(port), twin.port(port))


@pytest.mark.parametrize("writers", ["two connections", "a connection and a function", "two functions"])
def test_an_input_written_by_two_sources_is_refused(writers):
    from orchestrator.master.structure import (Connection, FunctionOutput, Simulator, StructureError,
                                               SystemStructure)

    sims = [Simulator(n, "x.fmu") for n in ("a", "b", "c")]
    connections = [Connection("a", ("y",), "c", ("u",))] if writers != "two functions" else []
    if writers == "two connections":
        connections.append(Connection("b", ("y",), "c", ("u",)))
    outputs = [FunctionOutput(f"f{i}", "out", "c", ("u",)) for i in range(2 if writers == "two functions" else
                                                                           1 if writers != "two connections" else 0)]
    functions = [LinearTransformation(f"f{i}") for i in range(len(outputs))]
    structure = SystemStructure(sims, connections, functions, [], outputs)
    with pytest.raises(StructureError, match=r"c\.u is written by .+ and by .+; connect each input to one source"):
        structure.check()


def test_the_first_input_written_twice_in_a_connections_order_is_named():
    from orchestrator.master.structure import Connection, Simulator, StructureError, SystemStructure

    sims = [Simulator(n, "x.fmu") for n in ("a", "b", "c")]
    connections = [Connection("a", ("y1", "y2", "y3"), "c", ("u1", "u2", "u3")),
                   Connection("b", ("y1", "y2", "y3"), "c", ("u4", "u3", "u2"))]
    with pytest.raises(StructureError, match=r"^c\.u3 is written by the connection from a and by the connection from b"):
        SystemStructure(sims, connections, [], [], []).check()
    connections[1] = Connection("b", ("y1", "y2"), "c", ("u4", "u5"))
    SystemStructure(sims, connections, [], [], []).check()  # other inputs of the same target: fine


def test_duplicate_names_are_refused():
    from orchestrator.master.structure import Simulator, StructureError, SystemStructure

    sims = [Simulator(n, "x.fmu") for n in ("a", "b", "a")]
    with pytest.raises(StructureError, match=r"duplicate simulator or function name 'a'"):
        SystemStructure(sims, [], [LinearTransformation("b")], [], []).check()


# -- a system that is not a formation ----------------------------------------------------------
def _variable(sim, name):
    return E.Variable(simulator=sim, name=name)


def _one_plant_system(folder, fmus):
    """leader + plant with three functions: tau[1] = 100 eta_d_dot[1] (LinearTransformation),
    tau[6] = psi_d + psi_d_dot (Sum), tau_ext[1..3] = eta_d_dot[1..3] + eta_d_ddot[1..3] (VectorSum)."""
    connections = [E.SignalConnection(_variable("leader", "eta_d_dot[1]"), E.Signal(function="gain", name="in")),
                   E.SignalConnection(E.Signal(function="gain", name="out"), _variable("plant", "tau[1]")),
                   E.SignalConnection(_variable("leader", "eta_d[6]"), E.Signal(function="yaw", name="in[0]")),
                   E.SignalConnection(_variable("leader", "eta_d_dot[6]"), E.Signal(function="yaw", name="in[1]")),
                   E.SignalConnection(E.Signal(function="yaw", name="out"), _variable("plant", "tau[6]"))]
    for j in range(3):
        connections += [
            E.SignalConnection(_variable("leader", f"eta_d_dot[{j + 1}]"), E.Signal(function="load", name=f"in[0][{j}]")),
            E.SignalConnection(_variable("leader", f"eta_d_ddot[{j + 1}]"), E.Signal(function="load", name=f"in[1][{j}]")),
            E.SignalConnection(E.Signal(function="load", name=f"out[{j}]"), _variable("plant", f"tau_ext[{j + 1}]")),
        ]
    root = E.OspSystemStructure(
        E.StartTime("0.0"), E.EndTime("3.0"), E.BaseStepSize("0.01"), E.Algorithm("fixedStep"),
        E.Simulators(E.Simulator(name="leader", source=str(fmus["leader"])),
                     E.Simulator(E.InitialValues(E.InitialValue(E.Real(value="2.0"), variable="eta0[1]"),
                                                 E.InitialValue(E.Integer(value="2"), variable="substeps")),
                                 name="plant", source=str(fmus["auh_plant"]))),
        E.Functions(E.LinearTransformation(name="gain", factor="100", offset="0"), E.Sum(name="yaw", inputCount="2"),
                    E.VectorSum(name="load", inputCount="2", dimension="3")),
        E.Connections(*connections), version="0.1")
    path = folder / "OspSystemStructure.xml"
    path.write_bytes(etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="utf-8"))
    return path


def _reference_plant(stop, h):
    """The same system computed with the maths modules (no FMI, no master)."""
    leader = group(defaults(source_model_description(FMUS["leader"])))
    plant = {**group(defaults(source_model_description(FMUS["auh_plant"])))}
    plant["eta0"] = np.array(plant["eta0"], float)
    plant["eta0"][0], plant["substeps"] = 2.0, 2
    trajectory = trajectory_from_parameters(leader, FMU_SOURCES / "leader" / "resources")
    model, x, substeps = plant_from_parameters(plant)
    eta = [x[:6].copy()]
    for k in range(round(stop / h)):
        t = k * h  # Jacobi: the functions see the leader at t_k
        eta_d, eta_d_dot, eta_d_ddot = trajectory(t)
        tau, tau_ext = np.zeros(6), np.zeros(6)
        tau[0] = 100.0 * eta_d_dot[0]
        tau[5] = eta_d[5] + eta_d_dot[5]
        tau_ext[:3] = eta_d_dot[:3] + eta_d_ddot[:3]
        x = model.step(t, x, tau + tau_ext, h, substeps)
        eta.append(x[:6].copy())
    return np.array(eta)


@pytest.mark.fmu
def test_the_master_runs_a_system_that_is_not_a_formation(fmus, tmp_path):
    path = _one_plant_system(tmp_path, fmus)
    etree.XMLSchema(etree.parse(str(SCHEMAS / "OspSystemStructure.xsd"))).assertValid(etree.parse(str(path)))
    result = run_system(tmp_path, tmp_path / "run")  # a folder holding the file
    assert result.exit_code == 0, result.summary["error"]
    table = read_table(tmp_path / "run" / "results.csv")
    eta = np.column_stack([table[f"plant.eta[{j + 1}]"] for j in range(6)])
    assert len(eta) == 301 and "plant.tau[1]" not in table  # inputs are not recorded, outputs are
    assert "plant.a_d[6]" in table and not [c for c in table if ".base." in c or c.endswith(".size")]  # no addresses
    assert_allclose(eta, _reference_plant(3.0, 0.01), rtol=1e-12, atol=1e-12)
    assert abs(eta[-1, 0] - eta[0, 0]) > 0.01  # the functions really drive the plant


@pytest.mark.fmu
def test_run_command_takes_an_osp_file(fmus, tmp_path, capsys):
    path = _one_plant_system(tmp_path, fmus)
    out = tmp_path / "cli"
    assert main(["run", str(path), "--out", str(out), "--stop-time", "0.5", "--step-size", "0.005"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["steps"] == 100 and summary["system"]["functions"] == ["gain", "yaw", "load"]
    assert "2 simulators, 3 functions, 100 steps" in capsys.readouterr().out


@pytest.mark.parametrize("change, message", [
    (lambda r: r.find(f"{{{NS}}}Algorithm").__setattr__("text", "ecco"), "Algorithm"),
    (lambda r: r.find(f"{{{NS}}}Simulators")[1].set("source", "missing.fmu"), "no FMU at"),
    (lambda r: r.find(f"{{{NS}}}Functions")[0].set("name", "other"), "no function 'gain'"),
    (lambda r: r.find(f"{{{NS}}}Connections")[0][0].set("name", "nothing[1]"), "no variable 'nothing[1]'"),
    (lambda r: r.find(f"{{{NS}}}Connections")[0][1].set("name", "in[3]"), "'in[3]' is not a signal"),
    (lambda r: r.find(f"{{{NS}}}Functions")[2].set("dimension", "x"), "VectorSum 'load'"),
    (lambda r: r.find(f"{{{NS}}}Simulators")[1][0][0].set("variable", "eta9"), "InitialValue 'eta9'"),
    (lambda r: r.find(f"{{{NS}}}Functions")[2].set("inputCount", "abc"),
     "VectorSum 'load': inputCount = 'abc' is not a whole number"),
    (lambda r: r.find(f"{{{NS}}}Functions")[1].attrib.pop("inputCount"), "Sum 'yaw': inputCount: required"),
    (lambda r: r.find(f"{{{NS}}}Simulators")[1][0][1][0].__setattr__("tag", f"{{{NS}}}Real"),
     "InitialValue 'substeps' is an Integer variable of its FMU, given as <Real>; write <Integer"),
])
@pytest.mark.fmu
def test_bad_osp_files_are_refused_naming_the_element(fmus, tmp_path, change, message):
    path = _one_plant_system(tmp_path, fmus)
    tree = etree.parse(str(path))
    change(tree.getroot())
    tree.write(str(path))
    with pytest.raises(OspError, match=message.replace("[", r"\[").replace("]", r"\]")):
        read_osp(path)
    assert main(["run", str(path), "--out", str(tmp_path / "x")]) == 2


def _set_text(tag, text):
    return lambda r: r.find(f"{{{NS}}}{tag}").__setattr__("text", text)


@pytest.mark.parametrize("change, argv, message", [
    (_set_text("BaseStepSize", "-0.01"), [], "BaseStepSize: -0.01 s must be positive"),
    (_set_text("BaseStepSize", "nan"), [], "BaseStepSize: 'nan' must be a finite number of seconds"),
    (_set_text("StartTime", "nan"), [], "StartTime: 'nan' must be a finite number of seconds"),
    (None, ["--stop-time", "0.5", "--step-size", "0.003"],
     "--stop-time: 0.5 s is not a whole number of steps of --step-size = 0.003 s (166.667 steps)"),
    (None, ["--step-size", "0.007"], "EndTime: 3 s is not a whole number of steps of --step-size = 0.007 s"),
    (_set_text("StartTime", "1.0"), ["--step-size", "0.003"],
     "EndTime: the run from StartTime = 1 s to 3 s is not a whole number of steps of --step-size = 0.003 s"),
    (None, ["--stop-time", "1e300"], "--stop-time: 1e+302 steps of 0.01 s is more than the 100000000"),
])
@pytest.mark.fmu
def test_bad_osp_times_name_where_they_came_from(fmus, tmp_path, capsys, change, argv, message):
    path = _one_plant_system(tmp_path, fmus)
    if change is not None:
        tree = etree.parse(str(path))
        change(tree.getroot())
        tree.write(str(path))
    assert main(["run", str(path), "--out", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err) < 400
    assert not (tmp_path / "x").exists()


def test_a_non_xml_file_is_bad_input(tmp_path, capsys):
    path = tmp_path / "OspSystemStructure.xml"
    path.write_text("<OspSystemStructure")
    assert main(["run", str(path)]) == 2
    assert "not a readable XML file" in capsys.readouterr().err


# -- the export read back ---------------------------------------------------------------------
def _short_paper(tmp_path, stop=1.0):
    raw = tomllib.loads((ROOT / "scenarios" / "paper_lozenge.toml").read_text())
    raw["simulation"]["stop_time"] = stop
    path = tmp_path / "paper.toml"
    path.write_text(tomlw.dumps(raw))
    return path


@pytest.mark.scenario
def test_the_osp_export_of_the_paper_scenario_reproduces_its_run(tmp_path):
    from orchestrator.formation.scenario import load_scenario

    scenario = load_scenario(_short_paper(tmp_path))
    exported = export_scenario(scenario, "osp", tmp_path / "osp", check_step=False)  # for our Gauss-Seidel
    etree.XMLSchema(etree.parse(str(SCHEMAS / "OspSystemStructure.xsd"))).assertValid(etree.parse(str(exported)))
    md = next((tmp_path / "osp").glob("*_OspModelDescription.xml"))
    etree.XMLSchema(etree.parse(str(SCHEMAS / "OspModelDescription.xsd"))).assertValid(etree.parse(str(md)))
    system = read_osp(exported)
    assert [type(f).__name__ for f in system.structure.functions] == ["VectorSum"] * 4
    assert ("auh1_controller", "W_hat[1,1]") in system.grouped
    ours = run_scenario(scenario, tmp_path / "scenario")
    osp = run_system(exported, tmp_path / "from_osp", algorithm=scenario.algorithm, output_interval=scenario.output_interval)
    assert ours.complete and osp.complete
    a, b = ours.table(), osp.table()
    assert_array_equal(a["time"], b["time"])
    for agent in ("auh1", "auh2", "auh3", "auh4"):
        for j in range(6):
            column = f"{agent}_plant.eta[{j + 1}]"
            assert np.abs(a[column] - b[column]).max() <= 1e-9, column
        assert_allclose(a[f"{agent}_controller.tau[1]"], b[f"{agent}_controller.tau[1]"], rtol=1e-12, atol=1e-9)
    assert np.abs(a["auh1_plant.eta[1]"] - a["auh1_plant.eta[1]"][0]).max() > 1.0  # the formation really moved


@pytest.mark.parametrize("variable, value, reason", [
    ("eta0[5]", "1.6", "eta0[5]: initial pitch 1.6 rad is beyond theta_limit"),
    ("nu0[2]", "NaN", "nu0: the initial state must be finite"),
])
@pytest.mark.scenario
def test_a_plant_refusing_its_parameters_in_an_osp_run_says_so(tmp_path, capsys, variable, value, reason):
    """The OSP file lists the controller before its plant: the controller leaves Initialization Mode
    first and refuses the pose it reads from the plant, which has none; the plant's own reason, which
    the next exit gives, must be in the error too (it once was not)."""
    from orchestrator.formation.scenario import load_scenario

    exported = export_scenario(load_scenario(ROOT / "scenarios" / "two_auh.toml"), "osp", tmp_path / "osp")
    tree = etree.parse(str(exported))
    plant = next(s for s in tree.getroot().iter(f"{{{NS}}}Simulator") if s.get("name") == "port_plant")
    initial = next(v for v in plant.iter(f"{{{NS}}}InitialValue") if v.get("variable") == variable)
    initial[0].set("value", value)
    tree.write(str(exported))
    assert main(["run", str(exported), "--out", str(tmp_path / "run"), "--stop-time", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "initialization failed: port_controller:" in err and "; and port_plant: " in err and reason in err
    assert "Traceback" not in err


@pytest.mark.parametrize("size", [6, 64, 65, 1200])  # a Python sum up to 64 values, a dot product above
@pytest.mark.parametrize(
    "position, value",
    [(None, None), (0, np.nan), (-1, np.inf), (3, -np.inf), (slice(0, 2), (np.inf, -np.inf)), (None, 1e307)],
    ids=["finite", "nan-first", "inf-last", "minus-inf", "inf-minus-inf", "huge"],
)
# numpy's warnings of the sum itself ('huge' overflows, inf - inf is invalid), as with .sum() before
@pytest.mark.filterwarnings("ignore:overflow encountered", "ignore:invalid value encountered")
def test_a_block_read_names_its_first_value_that_is_not_finite(size, position, value):
    """``check_finite`` against numpy's own ``isfinite``: the first culprit named, finite values passed
    however large (their sum overflows, which only sends the check to the exact path)."""
    from orchestrator.master.slave import SimulationError, check_finite

    values = np.linspace(-3.0, 5.0, size)
    if value is not None:
        values[slice(None) if position is None else position] = value
    assert np.isfinite(values).all() == (position is None)
    names = [f"x[{i + 1}]" for i in range(size)]
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size == 0:
        check_finite("inst", names, values, 0.5)
    else:
        with pytest.raises(SimulationError, match=rf"inst\.x\[{bad[0] + 1}\] is not finite \((nan|-?inf)\) at t = 0\.5 s"):
            check_finite("inst", names, values, 0.5)
