"""The plant and leader FMUs: behaviour, bad input, diagnostics (compliance: test_compliance.py)."""

import math
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from numpy.testing import assert_allclose
from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Variability
from pythonfmu.variables import Integer, Real

from auh_formation.fmi_ports import DOF_NAMES, INPUT, OUTPUT, PARAMETER, POSE_UNITS, PortMap, UnitReal

from auh_formation.plant import PlantModel
from auh_formation.trajectories import paper_orbit
from auh_formation.vehicles import vehicle
from orchestrator.tooling.build import FMUS, build_all

pytestmark = pytest.mark.fmu


@pytest.mark.parametrize("name", sorted(FMUS))
def test_fmu_carries_its_requirements_and_private_maths(fmus, name):
    with zipfile.ZipFile(fmus[name]) as z:
        names = z.namelist()
        requirements = z.read("resources/requirements.txt").decode()
    assert "numpy" in requirements and "scipy" in requirements
    assert f"resources/{name}_core/plant.py" in names  # its own copy of the maths
    assert any(n.startswith("binaries/linux64/") for n in names)


def test_build_is_incremental(fmus, tmp_path):
    messages = []
    build_all(fmus["leader"].parent, ["leader"], log=messages.append)
    assert messages == ["leader.fmu: up to date"]


def test_two_plant_instances_do_not_share_state(instance):
    a = instance("auh_plant", "a")
    b = instance("auh_plant", "b", unzipdir=a.unzipdir)
    b.set_vector("nu0", [1.0, 0, 0, 0, 0, 0.2])
    a.initialize()
    b.initialize()
    ra, rb = [], []
    for k in range(200):
        a.set_vector("tau", [500.0, 0, 0, 0, 0, 0])
        a.fmu.doStep(k * 0.01, 0.01)
        b.fmu.doStep(k * 0.01, 0.01)
        ra.append(a.vector("eta"))
        rb.append(b.vector("eta"))
    # each equals the core model run alone
    plant = PlantModel(vehicle())
    for rows, nu0, tau in ((ra, np.zeros(6), [500.0, 0, 0, 0, 0, 0]), (rb, [1.0, 0, 0, 0, 0, 0.2], np.zeros(6))):
        x = np.r_[np.zeros(6), nu0]
        for k in range(200):
            x = plant.step(k * 0.01, x, np.array(tau), 0.01)
        assert_allclose(rows[-1], x[:6], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "name, value, message",
    [
        ("D_lin[2]", -5.0, "D_lin[2]"),
        ("D_quad[4]", -1.0, "D_quad[4]"),
        ("Iy", -60.0, "Iy: moment of inertia -60.0 kg m^2 must be positive"),  # the rigid body alone (D29)
        ("m", 0.0, "m: mass"),
        ("substeps", 0, "substeps"),
    ],
)
def test_bad_plant_parameters_fail_at_initialization(instance, name, value, message):
    inst = instance("auh_plant")
    inst.set_value(name, value)
    inst.fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    assert any(message in text for status, text in inst.messages if status >= 3), inst.messages


def test_plant_reports_the_pitch_singularity_and_keeps_finite_outputs(instance):
    inst = instance("auh_plant")
    inst.set_vector("eta0", [0, 0, 0, 0, 1.45, 0])
    inst.set_vector("nu0", [0, 0, 0, 0, 1.0, 0])
    inst.set_value("uncertainty_enabled", False)
    inst.set_value("disturbance_enabled", False)
    inst.initialize()
    with pytest.raises(FMICallException) as err:
        for k in range(200):
            inst.fmu.doStep(k * 0.01, 0.01)
    assert err.value.status == 2  # fmi2Discard: the step was not taken
    assert any("pitch angle" in text and status == 3 for status, text in inst.messages)
    outputs = np.concatenate([inst.vector(n) for n in ("eta", "nu", "eta_dot", "F", "tau_d")])
    assert np.all(np.isfinite(outputs))
    assert abs(inst.vector("eta")[4]) < math.radians(88.0)


@pytest.mark.parametrize("tau, tau_ext, culprit", [
    ([math.nan, 0, 0, 0, 0, 0], [0] * 6, "input tau[1] = nan"),
    ([0] * 6, [0, 0, 0, 0, 0, math.inf], "input tau_ext[6] = inf"),
    ([0, math.inf, 0, 0, 0, 0], [0, -math.inf, 0, 0, 0, 0], "input tau[2] = inf"),  # their sum is nan
])
def test_plant_with_a_non_finite_input_fails_cleanly(instance, recwarn, tau, tau_ext, culprit):
    inst = instance("auh_plant")
    inst.initialize()
    inst.set_vector("tau", tau)
    inst.set_vector("tau_ext", tau_ext)
    with pytest.raises(FMICallException):
        inst.fmu.doStep(0.0, 0.01)
    assert any(f"{culprit} is not finite at t = 0 s; the step was not taken" in text for _, text in inst.messages)
    assert np.all(np.isfinite(inst.vector("eta")))
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_plant_F_output_is_the_lumped_uncertainty(instance):
    inst = instance("auh_plant")
    inst.set_vector("nu0", [1.0, 0.3, 0.0, 0.0, 0.0, 0.1])
    inst.initialize()
    for k in range(30):
        inst.fmu.doStep(k * 0.01, 0.01)
    plant = PlantModel(vehicle())
    assert_allclose(inst.vector("F"), plant.lumped_uncertainty(inst.vector("eta"), inst.vector("nu")), atol=1e-12)
    assert_allclose(inst.vector("tau_d"), plant.disturbance(0.3), atol=1e-12)


def test_leader_outputs_the_table2_orbit(instance):
    inst = instance("leader")
    inst.initialize()
    orbit = paper_orbit()
    for k in range(100):
        inst.fmu.doStep(k * 0.1, 0.1)
        eta, eta_dot, eta_ddot = orbit((k + 1) * 0.1)
        assert_allclose(inst.vector("eta_d"), eta, atol=1e-12)
        assert_allclose(inst.vector("eta_d_dot"), eta_dot, atol=1e-12)
        assert_allclose(inst.vector("eta_d_ddot"), eta_ddot, atol=1e-12)


def test_leader_swaps_to_a_shipped_trajectory_table(instance):
    inst = instance("leader")
    inst.set_value("trajectory", "table")
    inst.initialize()
    inst.fmu.doStep(0.0, 40.0)
    assert_allclose(inst.vector("eta_d")[:3], [60.0, 0.0, 10.0], atol=1e-9)


@pytest.mark.parametrize("name, value, message", [("trajectory", "spiral", "trajectory"), ("omega", 0.0, "omega"),
                                                  ("table_file", "/no/such.csv", "table_file")])
def test_bad_leader_parameters_fail_at_initialization(instance, name, value, message):
    inst = instance("leader")
    inst.set_value(name, value)
    if name == "table_file":
        inst.set_value("trajectory", "table")
    inst.fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    assert any(message in text for _, text in inst.messages)


@pytest.mark.parametrize("name, parameter, value, output, expected", [
    ("auh_plant", "eta0[2]", -29.0, "eta[2]", -29.0),
    ("leader", "omega", 0.2, "eta_d_dot[1]", 0.2 * 30.0),
])
def test_outputs_are_valid_in_initialization_mode(instance, name, parameter, value, output, expected):
    """FMI 2.0: outputs listed in InitialUnknowns can be read before exitInitializationMode."""
    inst = instance(name)
    inst.set_value(parameter, value)
    inst.fmu.enterInitializationMode()
    assert inst.get(output) == pytest.approx(expected)
    inst.fmu.exitInitializationMode()
    inst.initialized = True
    assert inst.get(output) == pytest.approx(expected)


class _Host(Fmi2Slave):
    def do_step(self, current_time, step_size):
        return True


@pytest.mark.parametrize("shape, causality, units, labels", [
    ((6,), INPUT, POSE_UNITS, DOF_NAMES),
    ((2, 3), OUTPUT, None, None),
    ((4,), PARAMETER, "kg", None),
])
def test_vector_port_elements_are_the_variables_pythonfmu_builds(shape, causality, units, labels):
    """PortMap.vector builds its elements without pythonfmu's constructors (speed): each must be the
    variable UnitReal(...) and Fmi2Slave.register_variable make, down to every attribute and the XML."""
    host = _Host(instance_name="host")
    host.register_variable(Integer("before", causality=OUTPUT, variability=Fmi2Variability.discrete), nested=False)
    ports = PortMap(host)
    values = np.arange(1.0, 1.0 + np.prod(shape)).reshape(shape)
    array = ports.vector("v", values, causality, units, "a port", labels)
    reference = _Host(instance_name="reference")
    reference.register_variable(Integer("before", causality=OUTPUT, variability=Fmi2Variability.discrete), nested=False)
    names = [f"v[{i + 1}]" for i in range(values.size)] if len(shape) == 1 else \
        [f"v[{i + 1},{j + 1}]" for i in range(shape[0]) for j in range(shape[1])]
    unit_list = [units] * values.size if units is None or isinstance(units, str) else list(units)
    for i, name in enumerate(names):
        reference.register_variable(UnitReal(
            name, unit=unit_list[i], causality=causality,
            variability=Fmi2Variability.fixed if causality == PARAMETER else Fmi2Variability.continuous,
            description="a port" + (f" ({labels[i]})" if labels else ""),
            getter=lambda i=i: float(array[i]),
            setter=None if causality == OUTPUT else (lambda v, i=i: array.__setitem__(i, v))), nested=False)
    assert list(host.vars) == list(reference.vars) == list(range(1 + values.size))
    reference.guid = host.guid
    xml = [host.to_xml(), reference.to_xml()]  # (start values applied)
    for root in xml:
        root.attrib.pop("generationDateAndTime")  # (to the second: two calls may fall on either side of one)
    assert ET.tostring(xml[0]) == ET.tostring(xml[1])
    for vr in range(1, 1 + values.size):
        ours, theirs = host.vars[vr], reference.vars[vr]
        assert isinstance(ours, Real)
        assert ET.tostring(ours.to_xml()) == ET.tostring(theirs.to_xml())
        for attribute in ("_ScalarVariable__attrs", "_Real__attrs", "name", "local_name", "value_reference",
                          "description", "causality", "variability", "initial", "start", "unit"):
            assert getattr(ours, attribute) == getattr(theirs, attribute), attribute
        assert ours.getter() == array[vr - 1] == vr
        assert (ours.setter is None) == (causality == OUTPUT)
        if ours.setter is not None:
            ours.setter(-2.5)
            assert array[vr - 1] == -2.5
