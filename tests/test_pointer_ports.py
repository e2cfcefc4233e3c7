"""The controller FMU's pointer path for the weights (ASAM OSMP's binary variable), issue 12.

The weights read through ``W_hat.base.lo/.hi/.size`` equal those read through fmi2GetReal bit
for bit, and a neighbour sum handed over through ``W_sum.base.*`` gives the same controller
steps as the same values written to the ``W_sum[j,k]`` Real ports.
"""

import ctypes
import sys

import numpy as np
import pytest
from fmpy import read_model_description
from numpy.testing import assert_array_equal

from auh_formation.pointer_ports import (SUFFIXES, GatheredOutput, float64_view, is_fixed, join_address,
                                         split_address)
from orchestrator.master.slave import BinaryBlock, SimulationError, Slave, unpack

Q, H = 200, 0.01
W_HAT = [f"W_hat[{j},{k}]" for j in range(1, 7) for k in range(1, Q + 1)]
W_SUM = [f"W_sum[{j},{k}]" for j in range(1, 7) for k in range(1, Q + 1)]


@pytest.mark.parametrize(
    "address, lo, hi",
    [
        (0, 0, 0),
        (1, 1, 0),
        (0x7FFF_FFFF, 0x7FFF_FFFF, 0),
        (0x8000_0000, -(1 << 31), 0),  # bit 31 set: a negative fmi2Integer (two's complement, as OSMP)
        (0xFFFF_FFFF, -1, 0),
        (0x1_0000_0000, 0, 1),
        (0x7F12_3456_89AB_CDEF, 0x89AB_CDEF - (1 << 32), 0x7F12_3456),
        (0xFFFF_FFFF_FFFF_FFFF, -1, -1),
    ],
)
def test_address_split_into_two_signed_32_bit_integers(address, lo, hi):
    assert split_address(address) == (lo, hi)
    assert all(-(1 << 31) <= v < (1 << 31) for v in split_address(address))
    assert join_address(lo, hi) == address
    assert join_address(lo & 0xFFFF_FFFF, hi & 0xFFFF_FFFF) == address  # unsigned halves read back the same


class _Registry:
    """What a pointer output asks of a slave: its variables, by name."""

    def __init__(self):
        self.vars = {}

    def register_variable(self, var, nested=False):
        self.vars[var.name] = var


def test_a_gathered_output_over_its_ports_own_buffer_copies_nothing_and_checks_the_slices():
    """``GatheredOutput(..., buffer=...)``: the ports are the buffer's consecutive slices, in order, so
    the pointer is the buffer's address and a read only refreshes; anything else is refused."""
    buffer = np.arange(12.0)
    slave, refreshed = _Registry(), []
    GatheredOutput(slave, "record", [buffer[:6], buffer[6:]], "two ports", lambda: refreshed.append(1), buffer=buffer)
    lo, hi, size = (slave.vars[f"record.{suffix}"].getter() for suffix in SUFFIXES)
    assert join_address(lo, hi) == buffer.ctypes.data and size == 96 and refreshed == [1]
    for arrays, message in (([buffer[6:], buffer[:6]], "consecutive slices, in order"),
                            ([buffer[:6], np.zeros(6)], "consecutive slices, in order"),
                            ([buffer[:6], buffer[6:10]], "the ports hold 10 values, the buffer 12")):
        with pytest.raises(ValueError, match=message):
            GatheredOutput(_Registry(), "record", arrays, "ports", buffer=buffer)


def test_float64_view_is_the_memory_itself():
    buffer = np.arange(12.0)
    view = float64_view(buffer.ctypes.data, buffer.nbytes)
    assert_array_equal(view, buffer)
    buffer[3] = -7.5
    assert view[3] == -7.5 and ctypes.addressof(ctypes.c_double.from_buffer(view)) == buffer.ctypes.data


def controller(fmus, name: str) -> Slave:
    """An adaptive controller FMU instance, initialised 1 m off its slot."""
    path = fmus["formation_controller"]
    slave = Slave(name, read_model_description(str(path)), unpack(path))
    slave.instantiate()
    slave.setup(0.0)
    slave.set_parameters({"eta_star[2]": 5.0, "learning": "adaptive", "Gamma[1]": 0.5, "Gamma[2]": 0.5}, 0.0)
    slave.enter_initialization(0.0)
    slave.block([f"eta[{i}]" for i in range(1, 7)]).set(0.0, np.array([20.0, -29.0, 0, 0, 0, 0]))
    slave.block([f"eta_d[{i}]" for i in range(1, 7)]).set(0.0, np.array([20.0, -30.0, 0, 0, 0, 0]))
    slave.block([f"eta_d_dot[{i}]" for i in range(1, 7)]).set(0.0, np.array([3.0, 2.0, 0, 0, 0, 0.1]))
    slave.set_parameters({"degree": 2.0}, 0.0)
    slave.exit_initialization(0.0)
    return slave


def neighbour_sum(k: int) -> np.ndarray:
    """A neighbour sum that changes every step (what two neighbours' weights might be)."""
    return np.sin(0.37 * k + np.linspace(0.0, 6.0, 6 * Q)) * 1e-3 * (1 + k)


@pytest.mark.fmu
@pytest.mark.parametrize("steps", [1, 30])
def test_weights_through_the_pointer_equal_fmi2GetReal_bit_for_bit(fmus, steps):
    slave = controller(fmus, "pointer_out")
    try:
        real = slave.block(W_HAT)
        binary = BinaryBlock(slave, "W_hat", 6 * Q)
        for k in range(steps):
            slave.block(W_SUM).set(k * H, neighbour_sum(k))
            slave.do_step(k * H, H)
            through_pointer = binary.get((k + 1) * H).copy()
            assert_array_equal(through_pointer, real.get((k + 1) * H))
        assert np.abs(through_pointer).max() > 0.0  # the weights moved, so the comparison means something
        assert not binary.get(0.0).flags.writeable
    finally:
        slave.close()


class _CountingLibrary:
    """The FMU's library, counting its fmi2GetInteger calls."""

    def __init__(self, dll):
        self.dll, self.get_integer_calls = dll, 0

    def __getattr__(self, name):
        function = getattr(self.dll, name)
        if name != "fmi2GetInteger":
            return function

        def counted(*args):
            self.get_integer_calls += 1
            return function(*args)

        return counted


@pytest.mark.fmu
def test_what_a_master_reads_every_step_costs_no_fmi_call_after_the_first_reads(fmus):
    """The exchange's gate (``broadcasts``), ``mode`` and ``W_hat`` through their fixed pointers (D62):
    each pointer is read once, at the first read after Initialization Mode, and its value checked
    against fmi2GetInteger / fmi2GetReal at the first two reads; then no fmi2GetInteger at all
    until the recheck after RECHECK versions of the instance, and the values are those of
    separate FMI calls."""
    slave = controller(fmus, "fixed_reads")
    try:
        library = slave.fmu.dll = _CountingLibrary(slave.fmu.dll)
        broadcasts, binary = slave.integer_reader("broadcasts"), BinaryBlock(slave, "W_hat", 6 * Q, names=W_HAT)
        assert binary.fixed and not binary.watched and binary in slave.fixed_blocks
        assert slave.integer_reader("broadcasts") is broadcasts  # shared by every reader of it
        mode = slave.integer_reader("mode")
        calls, first = [], None
        for k in range(BinaryBlock.RECHECK):  # two versions a step (W_sum set, doStep)
            slave.block(W_SUM).set(k * H, neighbour_sum(k))
            slave.do_step(k * H, H)
            t = (k + 1) * H
            seen = (broadcasts(t), binary.get(t).copy(), mode(t), broadcasts(t))
            first = slave.version if first is None else first
            calls.append((slave.version - first, library.get_integer_calls))
            if k < 3 or k % 100 == 0:
                assert seen[0] == seen[3] == slave.get("broadcasts", t) == k + 2  # one at t0, one a step
                assert seen[2] == slave.get("mode", t) == 1
                assert_array_equal(seen[1], slave.block(W_HAT).get(t))
        # the three pointers once (the checks' fmi2GetInteger goes through fmpy's own getInteger), then
        # nothing until each recheck reads the three once more
        assert all(n == 3 * (1 + versions // BinaryBlock.RECHECK) for versions, n in calls), calls[::100]
        assert calls[-1] == (2 * BinaryBlock.RECHECK - 2, 6)  # one recheck in these 1,998 versions
    finally:
        slave.close()


@pytest.mark.fmu
@pytest.mark.parametrize("serialized", [False, True])
def test_the_integer_mirrors_follow_a_restored_fmu_state(fmus, serialized):
    """The float64 mirrors of ``broadcasts`` etc. are not part of the FMU state; after
    fmi2SetFMUstate they hold the restored Integers, at the same (fixed) address."""
    slave = controller(fmus, "restored")
    try:
        def mirror(name):
            lo, hi, size = (slave.get(n, 0.0) for n in (f"{name}.base.lo", f"{name}.base.hi", f"{name}.size"))
            return float64_view(join_address(lo, hi), size)

        views = {name: mirror(name) for name in ("broadcasts", "mode", "funnel_violations")}
        for k in range(3):
            slave.do_step(k * H, H)
        state = slave.fmu.getFMUstate()
        for k in range(3, 7):
            slave.do_step(k * H, H)
        assert views["broadcasts"][0] == slave.get("broadcasts", 7 * H) == 8
        slave.fmu.setFMUstate(slave.fmu.deSerializeFMUstate(slave.fmu.serializeFMUstate(state)) if serialized else state)
        for name, view in views.items():
            assert view[0] == slave.get(name, 3 * H) and np.shares_memory(view, mirror(name))
        assert views["broadcasts"][0] == 4
        slave.fmu.freeFMUstate(state)
    finally:
        slave.close()


@pytest.mark.fmu
@pytest.mark.parametrize("found_by", ["a read after RECHECK versions", "the end of a run"])
def test_a_fixed_pointer_that_moves_is_an_error(fmus, found_by):
    """An FMU that changes a fixed pointer after Initialization Mode breaks FMI 2.0's rule for
    calculated parameters; the master's recheck reports it instead of reading stale memory."""
    slave = controller(fmus, "moving")
    try:
        binary = BinaryBlock(slave, "tau", 6, names=[f"tau[{i}]" for i in range(1, 7)])
        binary.get(0.0)
        slave.do_step(0.0, H)
        binary.get(H)
        lo, hi, size = binary._key
        binary._key = (lo + 8, hi, size)  # as if the FMU had published another address before
        slave.do_step(H, H)
        message = (r"moving\.tau: the FMU moved its buffer from 0x[0-9a-f]+ \(48 bytes\) to 0x[0-9a-f]+ \(48 bytes\) "
                   r"although tau\.base\.lo/\.base\.hi/\.size are fixed calculated parameters: the FMU must update "
                   r"that array in place, or declare the three as discrete outputs")
        if found_by == "the end of a run":
            binary.get(2 * H)  # within RECHECK versions: the buffer only
            with pytest.raises(SimulationError, match=message):
                slave.recheck_pointers(2 * H)
        else:
            slave.version += BinaryBlock.RECHECK
            with pytest.raises(SimulationError, match=message):
                binary.get(2 * H)
    finally:
        slave.close()


@pytest.mark.fmu
def test_a_new_instance_reads_its_fixed_pointers_again(fmus):
    """After fmi2FreeInstance and a new fmi2Instantiate the addresses are new: the blocks forget theirs."""
    slave = controller(fmus, "again")
    try:
        block = BinaryBlock(slave, "tau", 6, names=[f"tau[{i}]" for i in range(1, 7)])
        counter = slave.integer_reader("broadcasts")
        block.get(0.0), counter(0.0)
        slave.do_step(0.0, H)
        assert counter(H) == 2
        slave.close()
        slave.instantiate()
        slave.setup(0.0)
        slave.enter_initialization(0.0)
        slave.exit_initialization(0.0)
        assert not block._settled and block._key is None
        assert counter(0.0) == slave.get("broadcasts", 0.0) == 1
        assert_array_equal(block.get(0.0), slave.block([f"tau[{i}]" for i in range(1, 7)]).get(0.0))
    finally:
        slave.close()


@pytest.mark.fmu
@pytest.mark.parametrize("switch_back_at", [None, 10])
def test_W_sum_through_the_pointer_gives_the_same_steps_as_the_real_ports(fmus, switch_back_at):
    """Two instances from the same start; one gets W_sum as Reals, the other through its buffer."""
    by_real, by_pointer = controller(fmus, "by_real"), controller(fmus, "by_pointer")
    try:
        shared = BinaryBlock(by_pointer, "W_sum", 6 * Q)
        shared.attach(0.0)
        outputs = [f"tau[{i}]" for i in range(1, 7)] + W_HAT
        for k in range(20):
            values = neighbour_sum(k)
            by_real.block(W_SUM).set(k * H, values)
            if k == switch_back_at:
                shared.detach(k * H)
            if switch_back_at is not None and k >= switch_back_at:
                by_pointer.block(W_SUM).set(k * H, values)  # the Real ports again
                shared.values[:] = np.nan  # ignored after detach
            else:
                shared.values[:] = values  # in place: no FMI call
            by_real.do_step(k * H, H)
            by_pointer.do_step(k * H, H)
            assert_array_equal(by_pointer.block(outputs).get((k + 1) * H), by_real.block(outputs).get((k + 1) * H))
    finally:
        by_real.close()
        by_pointer.close()


@pytest.mark.fmu
def test_a_row_of_the_masters_sum_matrix_serves_as_the_buffer(fmus):
    """The rows of ``Y = A W`` are contiguous: the FMU reads its neighbour sum straight from its row."""
    by_real, by_row = controller(fmus, "row_real"), controller(fmus, "row_pointer")
    try:
        Y = np.zeros((3, 6 * Q))
        shared = BinaryBlock(by_row, "W_sum", 6 * Q, values=Y[1])
        shared.attach(0.0)
        for k in range(5):
            np.matmul(np.array([[0, 1, 1], [1, 0, 1], [1, 1, 0]], float), np.tile(neighbour_sum(k), (3, 1)), out=Y)
            by_real.block(W_SUM).set(k * H, Y[1])
            by_real.do_step(k * H, H)
            by_row.do_step(k * H, H)
            assert_array_equal(by_row.block(W_HAT).get((k + 1) * H), by_real.block(W_HAT).get((k + 1) * H))
        with pytest.raises(ValueError, match="W_sum: the buffer must be 1200 contiguous float64"):
            BinaryBlock(by_row, "W_sum", 6 * Q, values=Y[:, :1200].T.copy().T[0])
    finally:
        by_real.close()
        by_row.close()


@pytest.mark.fmu
@pytest.mark.parametrize(
    "fmu, prefix, causality, variability",
    [
        ("formation_controller", "W_hat", "calculatedParameter", "fixed"),  # D62: the address of a port array
        ("formation_controller", "tau", "calculatedParameter", "fixed"),
        ("formation_controller", "broadcasts", "calculatedParameter", "fixed"),  # an Integer's float64 mirror
        ("formation_controller", "mode", "calculatedParameter", "fixed"),
        ("formation_controller", "funnel_violations", "calculatedParameter", "fixed"),
        ("formation_controller", "record", "output", "discrete"),  # gathered when read: an OSMP output
        ("formation_controller", "W_sum", "input", "discrete"),
        ("formation_controller", "reference", "input", "discrete"),
        ("formation_controller", "eta", "input", "discrete"),
        ("auh_plant", "eta", "calculatedParameter", "fixed"),
        ("auh_plant", "record", "output", "discrete"),
        ("auh_plant", "tau", "input", "discrete"),
        ("leader", "reference", "calculatedParameter", "fixed"),
    ],
)
def test_other_hosts_see_standard_integer_variables(fmus, fmu, prefix, causality, variability):
    """Three Integers per binary variable; the fixed ones are calculated parameters, which FMI 2.0
    lists among the InitialUnknowns (and forbids to change after Initialization Mode)."""
    md = read_model_description(str(fmus[fmu]))
    variables = {v.name: v for v in md.modelVariables}
    initial_unknowns = {u.variable.name for u in md.initialUnknowns}
    for suffix in SUFFIXES:
        v = variables[f"{prefix}.{suffix}"]
        assert (v.type, v.causality, v.variability) == ("Integer", causality, variability)
        assert is_fixed(v) == (variability == "fixed")
        assert (v.name in initial_unknowns) == (causality != "input")
        if causality == "input":
            assert int(v.start) == 0  # default: the Real ports


@pytest.mark.fmu
def test_integer_reads_follow_the_values_and_refuse_a_real(fmus):
    """The slave's Integer reads look the getters up once per list of references (issue 12):
    repeated reads still follow the outputs, and a Real asked for as an Integer still fails."""
    slave = controller(fmus, "integers")
    try:
        counter = slave.integer_reader("broadcasts")
        seen = [counter(0.0)]
        for k in range(3):
            slave.do_step(k * H, H)
            seen.append(counter((k + 1) * H))
        assert seen == [1, 2, 3, 4]  # adaptive: every step moves the weights in use
    finally:
        slave.close()


def _wrong_call(slave, call: str) -> int:
    """A status of ``call`` on a variable of another type, or on an output that cannot be set."""
    dll, c = slave.fmu.dll, slave.component
    real = (ctypes.c_uint * 1)(slave.reference("tau[1]"))
    output = (ctypes.c_uint * 1)(slave.reference("W_hat.base.lo"))
    ints, strings = (ctypes.c_int * 1)(), (ctypes.c_char_p * 1)()
    return {
        "fmi2GetInteger": lambda: dll.fmi2GetInteger(c, real, 1, ints),
        "fmi2GetBoolean": lambda: dll.fmi2GetBoolean(c, real, 1, ints),
        "fmi2GetString": lambda: dll.fmi2GetString(c, real, 1, strings),
        "fmi2SetInteger": lambda: dll.fmi2SetInteger(c, output, 1, ints),
        "fmi2SetBoolean": lambda: dll.fmi2SetBoolean(c, real, 1, ints),
        "fmi2SetString": lambda: dll.fmi2SetString(c, real, 1, (ctypes.c_char_p * 1)(b"x")),
        "fmi2GetReal": lambda: dll.fmi2GetReal(c, output, 1, (ctypes.c_double * 1)()),
    }[call]()


@pytest.mark.fmu
@pytest.mark.parametrize("call", ["fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetInteger",
                                  "fmi2SetBoolean", "fmi2SetString", "fmi2GetReal"])
def test_a_refused_accessor_call_is_an_error_that_keeps_the_slave_class_alive(fmus, call):
    """pythonfmu (0.7) releases the slave and its class once too often after a Python exception
    (once in the call, once in fmi2FreeInstance); unbalanced, each such call cost the class one
    reference until a later garbage collection crashed the interpreter. Every accessor raises
    through ``fmi_ports.fail``, which keeps one of each, so the count never falls."""
    import gc

    gc.collect()  # instances of earlier tests, gone before the count
    cls = sys.modules["formation_controller_fmu"].FormationController  # the FMU's own copy of the slave
    before = sys.getrefcount(cls)
    slave = controller(fmus, f"refused_{call}")
    try:
        assert _wrong_call(slave, call) > 1
        assert any("valueReference" in m or "only inputs and parameters can be set" in m for _, m in slave.messages), \
            slave.messages
    finally:
        slave.close()
    gc.collect()
    assert sys.getrefcount(cls) >= before


def plant(fmus, name: str) -> Slave:
    path = fmus["auh_plant"]
    slave = Slave(name, read_model_description(str(path)), unpack(path))
    slave.instantiate()
    slave.setup(0.0)
    slave.set_parameters({"nu0[1]": 0.5, "nu0[6]": 0.1}, 0.0)
    slave.enter_initialization(0.0)
    slave.exit_initialization(0.0)
    return slave


TAU = [f"tau[{i}]" for i in range(1, 7)]
STATE = [f"{v}[{i}]" for v in ("eta", "nu") for i in range(1, 7)]


@pytest.mark.fmu
def test_plant_tau_through_the_pointer_equals_the_real_ports(fmus):
    """The plant's ``tau.base.*`` input: the master's buffer, read at each doStep, gives the same
    states as fmi2SetReal of the same loads, and the ``tau`` ports then hold what the step used."""
    by_pointer, by_ports = plant(fmus, "pointer"), plant(fmus, "ports")
    try:
        shared = BinaryBlock(by_pointer, "tau", 6)
        shared.attach(0.0)
        for k in range(20):
            loads = np.array([200.0, -40.0 * k, 10.0, 1.0, -2.0, 3.0 + k])
            shared.values[:] = loads
            by_ports.block(TAU).set(k * H, loads)
            for slave in (by_pointer, by_ports):
                slave.do_step(k * H, H)
            assert_array_equal(by_pointer.block(STATE).get((k + 1) * H), by_ports.block(STATE).get((k + 1) * H))
            assert_array_equal(by_pointer.block(TAU).get((k + 1) * H), loads)
    finally:
        by_pointer.close()
        by_ports.close()


@pytest.mark.fmu
@pytest.mark.parametrize("fmu, prefix, count, size, message", [
    ("controller", "W_sum", 6 * Q, 8 * Q, r"W_sum\.size: 1600 bytes, expected 9600"),  # one row only
    ("plant", "tau", 6, 40, r"tau\.size: 40 bytes, expected 48 \(6 float64\)"),
])
def test_a_wrong_buffer_size_fails_the_step_with_a_message(fmus, fmu, prefix, count, size, message):
    slave = {"controller": controller, "plant": plant}[fmu](fmus, f"bad_{prefix}")
    try:
        shared = BinaryBlock(slave, prefix, count)
        shared.attach(0.0)
        shared._set((*split_address(shared.values.ctypes.data), size), 0.0)
        with pytest.raises(SimulationError, match=message):
            slave.do_step(0.0, H)
    finally:
        slave.close()


RECORD = {
    "plant": [f"{v}[{i}]" for v in ("eta", "nu", "eta_dot", "F", "tau_d", "a_d") for i in range(1, 7)],
    "controller": [f"{v}[{i}]" for v in ("tau", "e1", "z1", "z2", "beta", "x2_hat", "d_hat", "F_hat")
                   for i in range(1, 7)],
}


STEPPED = {"plant": 12, "controller": 6}  # the values at the head of the record a doStep writes


@pytest.mark.fmu
@pytest.mark.parametrize("fmu", ["plant", "controller"])
def test_the_record_buffer_is_filled_when_its_address_is_read_and_equals_the_real_outputs(fmus, fmu):
    """``record.*``: every recorded Real output in one buffer, bit for bit those of fmi2GetReal; a block
    read less often than every step reads the pointer itself (one fmi2GetInteger when read, none
    otherwise), and the FMU computes the diagnostic outputs then, not at doStep (the buffer is the
    ports themselves: the ones a doStep writes, the plant's eta and nu and the controller's tau, lead
    it and follow each doStep, which a pointer valid until the next doStep allows)."""
    slave = {"controller": controller, "plant": plant}[fmu](fmus, f"record_{fmu}")
    try:
        library = slave.fmu.dll = _CountingLibrary(slave.fmu.dll)
        record = BinaryBlock(slave, "record", len(RECORD[fmu]), names=RECORD[fmu], watch=False)
        real = slave.block(RECORD[fmu])
        earlier = None
        for k in range(12):
            if fmu == "controller":
                slave.block(W_SUM).set(k * H, neighbour_sum(k))
            else:
                slave.block(TAU).set(k * H, np.array([200.0, -40.0 * k, 10.0, 1.0, -2.0, 3.0 + k]))
            slave.do_step(k * H, H)
            t = (k + 1) * H
            if k % 4:
                continue
            calls = library.get_integer_calls
            if earlier is not None:  # the diagnostics still hold the row read last, until read again
                assert_array_equal(record.values[STEPPED[fmu]:], earlier[STEPPED[fmu]:])
            earlier = record.get(t).copy()
            assert library.get_integer_calls == calls + 1
            assert_array_equal(earlier, real.get(t))
        assert np.count_nonzero(earlier) > len(earlier) // 2
    finally:
        slave.close()


@pytest.mark.fmu
def test_a_buffer_that_does_not_hold_the_variables_named_for_it_is_an_error(fmus):
    """The first view is checked against fmi2GetReal: the record buffer read as if beta came before z1."""
    slave = controller(fmus, "record_order")
    try:
        names = RECORD["controller"]
        swapped = names[:12] + names[24:30] + names[12:24] + names[30:]  # tau, e1, beta, z1, z2, ...
        slave.do_step(0.0, H)
        with pytest.raises(SimulationError, match=r"record_order\.record: the FMU's buffer does not hold the "
                                                  r"values of tau\[1\]\.\.F_hat\[6\]: beta\[1\] is"):
            BinaryBlock(slave, "record", len(names), names=swapped, watch=False).get(H)
    finally:
        slave.close()


@pytest.mark.fmu
def test_a_wrong_order_that_looks_right_at_t0_is_found_at_the_next_read(fmus):
    """At t0 with zero attitude ``eta_dot = J nu = nu``: the plant's buffer read as if ``eta_dot`` came
    before ``nu`` agrees with fmi2GetReal there; the second read, after a step, is checked too."""
    slave = plant(fmus, "record_t0")
    try:
        names = RECORD["plant"]
        swapped = names[:6] + names[12:18] + names[6:12] + names[18:]
        assert_array_equal(slave.block(names[6:12]).get(0.0), slave.block(names[12:18]).get(0.0))
        block = BinaryBlock(slave, "record", len(names), names=swapped, watch=False)
        block.get(0.0)
        slave.block(TAU).set(0.0, np.array([200.0, 0.0, 0.0, 0.0, 0.0, 50.0]))
        slave.do_step(0.0, H)
        with pytest.raises(SimulationError, match=r"record_t0\.record: the FMU's buffer does not hold the values of "
                                                  r"eta\[1\]\.\.a_d\[6\]: eta_dot\[1\] is"):
            block.get(H)
        with pytest.raises(SimulationError, match="does not hold"):  # and again: a failed check is not skipped
            block.get(H)
    finally:
        slave.close()


@pytest.mark.fmu
def test_an_outputs_binary_block_is_shared_by_its_readers_and_an_inputs_is_not(fmus):
    """As RealBlocks: the connections, monitors and recorder that read one binary output share one
    block (one check and one view a version); a binary input's block is the master's own buffer."""
    slave = controller(fmus, "shared")
    try:
        tau, eta = [f"tau[{i}]" for i in range(1, 7)], [f"eta[{i}]" for i in range(1, 7)]
        assert slave.binary("tau", tau) is slave.binary("tau", tau, watch=False)  # fixed: never watched anyway
        record = RECORD["controller"]  # an OSMP output: read by the per-step Integer read, or by itself
        assert slave.binary("record", record) is slave.binary("record", record)
        assert slave.binary("record", record) is not slave.binary("record", record, watch=False)
        assert slave.binary("eta", eta) is not slave.binary("eta", eta)
        assert slave.binary("eta", eta).values is not None  # an input: its own buffer
    finally:
        slave.close()


@pytest.mark.fmu
def test_instances_of_one_fmu_share_the_prototyped_library_and_step_apart(fmus):
    """The second instance takes the first one's prototyped FMI functions (fmpy would prototype them per
    instance): the same CDLL with its argument types, and yet two components that step on their own."""
    first, second = controller(fmus, "first"), controller(fmus, "second")
    try:
        assert first.fmu.dll is second.fmu.dll
        assert first.fmu._functions["fmi2DoStep"] is second.fmu._functions["fmi2DoStep"]
        assert second.do_step_raw.argtypes is not None and second.do_step_raw.restype is not None
        assert first.component != second.component
        tau = [f"tau[{i}]" for i in range(1, 7)]
        for k in range(3):
            first.do_step(k * H, H)
        second.do_step(0.0, H)
        assert first.get("broadcasts", 3 * H) == 4 and second.get("broadcasts", H) == 2
        fresh = controller(fmus, "fresh")
        try:
            fresh.do_step(0.0, H)
            assert_array_equal(second.block(tau).get(H), fresh.block(tau).get(H))
        finally:
            fresh.close()
    finally:
        first.close()
        second.close()
