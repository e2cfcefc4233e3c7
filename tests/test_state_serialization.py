"""FMU states are serialised as data only (issue 9, security).

Before the fix ``fmi2DeSerializeFMUstate`` unpickled the bytes it was given, so a state from
elsewhere could run code in the host (the pickle-payload row below created its marker file).
"""

from __future__ import annotations

import io
import os
import pickle
import random
import zipfile
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from auh_formation.fmi_ports import STATE_MAGIC, StateError, deserialize, serialize
from test_compliance import NAMES, SETUP, drive


class _Inner:
    def __init__(self, scale):
        self.w = np.arange(6.0) * scale
        self.rows = ((1.0 * scale, 2.0), (3.0, 4.0))
        self.f = np.float64(scale)
        self.fn = np.sin  # configuration, kept from the receiving instance


def _state(scale: float) -> dict:
    inner = _Inner(scale)
    return {"eta": np.linspace(0.0, 1.0, 6) * scale, ".time": 0.01 * scale, ".mode": int(scale), ".on": scale > 1,
            ".name": f"s{scale}", ".none": None, ".inner": inner, ".same": inner.w, ".table": {"a": [scale, -0.0]},
            ".nan": float("nan") if scale > 1 else 0.5}


def _flat(value):
    """Every leaf of a state, in order, for a bitwise comparison."""
    if isinstance(value, dict):
        return [x for k, v in value.items() for x in (k, *_flat(v))]
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _flat(v)]
    if isinstance(value, (np.ndarray, np.generic)):
        return [np.asarray(value).tobytes(), np.asarray(value).dtype.str]
    if hasattr(value, "__dict__") and not callable(value):
        return _flat(vars(value))
    return [repr(value), type(value).__name__]


def test_round_trip_is_bit_exact_and_keeps_sharing():
    original, template = _state(3.0), _state(1.0)
    restored = deserialize(serialize(original)).into(template)
    assert _flat(restored) == _flat(original)
    assert restored[".same"] is restored[".inner"].w  # shared in the template, shared after
    assert _flat(template) == _flat(_state(1.0))  # the template itself is not changed


class _Holder:
    pass


def _holder(shared: bool, scale: float) -> _Holder:
    h = _Holder()
    h.a, h.arr, h.me = [scale, 2.0 * scale], np.arange(3.0) * scale, h
    h.b, h.arr2 = (h.a, h.arr) if shared else (list(h.a), h.arr.copy())
    return h


@pytest.mark.parametrize("sender_shares, receiver_shares", [(True, False), (False, True), (True, True)])
def test_a_restored_state_has_the_senders_sharing(sender_shares, receiver_shares):
    """An object met a second time restores as the sender's first occurrence, not as the
    receiver's object at that place: a sender sharing a list between two attributes and a
    receiver holding two lists (a controller past t_f, whose beta is its funnel's final
    values, restored into one before t_f) gave the receiver's values for the second."""
    sender, receiver = _holder(sender_shares, 3.0), _holder(receiver_shares, 1.0)
    restored = deserialize(serialize({".h": sender})).into({".h": receiver})[".h"]
    assert restored.a == [3.0, 6.0] and restored.b == [3.0, 6.0]
    assert_array_equal(restored.arr, [0.0, 3.0, 6.0])
    assert_array_equal(restored.arr2, [0.0, 3.0, 6.0])
    assert (restored.b is restored.a) == sender_shares and (restored.arr2 is restored.arr) == sender_shares
    assert restored.me is restored  # a reference back to the object itself


def test_a_reference_to_an_object_of_another_type_is_refused():
    sender, receiver = _Holder(), _Holder()
    sender.a = [1.0]
    sender.b = sender.a
    receiver.a, receiver.b = [0.0], np.zeros(1)
    with pytest.raises(StateError, match="expected a ndarray, got a shared list"):
        deserialize(serialize({".h": sender})).into({".h": receiver})


def _zip(members: dict) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return STATE_MAGIC + buffer.getvalue()


def _npy(array) -> bytes:
    b = io.BytesIO()
    np.save(b, array, allow_pickle=True)
    return b.getvalue()


class _Payload:
    """Unpickling this creates the marker file: the proof that code ran."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


GOOD = serialize(_state(2.0))
MARKER = Path(os.environ.get("TMPDIR", "/tmp")) / f"auh_state_payload_{os.getpid()}"


@pytest.mark.parametrize("label, data, message", [
    ("empty", b"", "magic"),
    ("pickle of a state (the old format)", pickle.dumps(_state(2.0)), "magic"),
    ("pickle payload", pickle.dumps(_Payload(MARKER)), "magic"),
    ("pickle payload behind the magic", STATE_MAGIC + pickle.dumps(_Payload(MARKER)), "malformed"),
    ("object array (pickled .npy)", _zip({"tree.json": '{"t":"a","i":0}', "a0.npy": _npy(np.array([_Payload(MARKER)]))}),
     "malformed"),
    ("truncated", GOOD[: len(GOOD) // 2], "malformed"),
    ("random bytes after the magic", STATE_MAGIC + random.Random(9).randbytes(4000), "malformed"),
    ("no tree", _zip({"a0.npy": _npy(np.zeros(3))}), "tree.json"),
    ("tree not JSON", _zip({"tree.json": "{not json"}), "malformed"),
    ("wrong structure", serialize({"x": 1.0}), "expected a dict"),
    ("wrong array shape", serialize({**_state(2.0), "eta": np.zeros(5)}), "expected ndarray"),
    ("wrong scalar type", serialize({**_state(2.0), ".mode": 2.5}), "expected a int"),
    ("array index out of range", _zip({"tree.json": '{"t":"a","i":7}'}), "no array"),
    ("unknown node type", _zip({"tree.json": '{"t":"x"}'}), "unknown node"),
])
def test_malformed_or_malicious_bytes_are_refused(label, data, message):
    template = _state(2.0)
    with pytest.raises(StateError, match=message):
        deserialize(data).into(template)
    assert not MARKER.exists(), "the payload ran"
    assert _flat(template) == _flat(_state(2.0))


def test_random_bytes_are_refused():
    rng = random.Random(20240912)
    for n in (1, 17, 64, 1000):
        with pytest.raises(StateError):
            deserialize(rng.randbytes(n))


@pytest.mark.fmu
@pytest.mark.parametrize("name", NAMES)
def test_an_fmu_refuses_bad_state_bytes_with_an_error_and_changes_nothing(instance, name):
    """Through fmi2DeSerializeFMUstate of the built FMU: an error status, no code run, and the
    instance steps on exactly as an untouched one."""
    reference, inst = instance(name, "reference"), instance(name, "target")
    drive(reference, name, steps=20)
    drive(inst, name, steps=20)
    good = inst.fmu.serializeFMUstate(inst.fmu.getFMUstate())
    for bad in (pickle.dumps(_Payload(MARKER)), good[:-10], STATE_MAGIC + b"junk", b""):
        with pytest.raises(Exception) as err:
            inst.fmu.deSerializeFMUstate(bad)
        assert "Error" in type(err.value).__name__ or "status" in str(err.value).lower() or err.value.args
        assert not MARKER.exists()
    expected = drive(reference, name, steps=10, start=20, init=False)
    assert_array_equal(drive(inst, name, steps=10, start=20, init=False), expected)


@pytest.mark.fmu
def test_a_state_of_another_fmu_is_refused_and_changes_nothing(instance):
    leader, plant, reference = instance("leader", "leader"), instance("auh_plant", "plant"), instance("auh_plant", "ref")
    for inst, name in ((leader, "leader"), (plant, "auh_plant"), (reference, "auh_plant")):
        drive(inst, name, steps=5)
    blob = leader.fmu.serializeFMUstate(leader.fmu.getFMUstate())
    with pytest.raises(Exception):
        plant.fmu.setFMUstate(plant.fmu.deSerializeFMUstate(blob))  # well-formed bytes, another structure
    assert any("fmi2SetFMUstate" in m and "does not fit" in m for _, m in plant.messages)
    assert_array_equal(drive(plant, "auh_plant", steps=5, start=5, init=False),
                       drive(reference, "auh_plant", steps=5, start=5, init=False))


@pytest.mark.parametrize("text, reported, expected", [
    ("Fatal py exception encountered: [exitInitializationMode] PyObject_CallMethod\nunknown error", True, None),
    ("Fatal py exception encountered: [exitInitializationMode] PyObject_CallMethod\nunknown error", False,
     "a Python exception ended exitInitializationMode"),
    ('Fatal py exception encountered: [DeSerializeFMUstate] PyObject_CallMethod\n"not a state"', False,
     "DeSerializeFMUstate: not a state"),
    ("step from t = 0.18 s failed: pitch angle", False, "step from t = 0.18 s failed: pitch angle"),
])
def test_pythonfmu_fatal_tail_is_stripped(text, reported, expected):
    from orchestrator.master.slave import pythonfmu_tail

    assert pythonfmu_tail(text, reported) == expected
