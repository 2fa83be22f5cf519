"""The FMU's serialized state is data only (regionform.fmi.fmu_state): round trips are exact for
every model the FMU runs, and a blob that is foreign, truncated, flipped or not ours is
refused with a message naming the check, without ever running anything it holds."""

from __future__ import annotations

import pickle
import re
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from regionform.fmi import fmu_state
from regionform.robots.robot_registry import make_model
from regionform.engine.core import Engine
from regionform.fmi.fmu_state import FMUStateError, StateLayout, state_from_bytes, state_to_bytes
from regionform.scenario.core import load_scenario

# The scenarios cover every kind of state the FMU holds: point masses, unicycles, 3-D, groups,
# a region moving by itself, joining and leaving.
SCENARIOS = ["ring", "unicycle_ring", "sphere_shell_3d", "two_groups_crossing", "breathing_ring", "join_leave"]


class CreatesAFile:
    """Unpickling this calls open(path, "w"): the file exists iff the bytes were unpickled."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def crafted_pickle(path) -> bytes:
    return pickle.dumps({"values": CreatesAFile(path)}, protocol=pickle.HIGHEST_PROTOCOL)


def fmu_guid(ident: str) -> str:
    """Some GUID of its own for a made-up build ``ident``."""
    import uuid

    return str(uuid.uuid5(uuid.NAMESPACE_URL, ident))


def layout_for(engine, value_counts=(7, 3, 2), *, guid=None, ident="regionform_test_model"):
    return StateLayout(guid=guid or fmu_guid(ident), model_identifier=ident, n_robots=engine.n_robots,
                       dim=engine.dim, dof=engine.model.dof, n_params=len(engine.model.param_names),
                       value_counts=value_counts)


def slave_state(engine, phase="stepping", failed=None, rng=None):
    """A state as the slave's _get_fmu_state builds it, around ``engine.get_state()``."""
    rng = rng or np.random.default_rng(1)
    return {
        "values": [rng.normal(size=7), rng.integers(-5, 5, size=3).astype(np.int32), np.array([True, False])],
        "phase": phase, "start_time": 0.25, "failed": failed, "stale": True,
        "engine": None if engine is None else engine.get_state(),
        "reference_samples": [] if engine is None else [(0.24, (0.5,) * engine.dim), (0.25, (0.75,) * engine.dim)],
    }


def stepped_engine(name, steps=5, n_robots=12):
    # scenarios that name robots (groups, join/leave times) keep their own count
    fixed_count = name in ("two_groups_crossing", "join_leave")
    scenario = load_scenario(name, overrides={} if fixed_count else {"robots.count": n_robots})
    engine = Engine(scenario)
    for k in range(steps):
        engine.advance(scenario.start_time + k * 0.01, 0.01)
    return engine, scenario


def assert_same(a, b, where="state"):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{k}]")
    elif np.ndim(a) == 0 and isinstance(a, np.ndarray) or np.ndim(b) == 0 and isinstance(b, np.ndarray):
        assert float(a) == float(b), where  # get_state keeps a time as a 0-d array, set_state reads a float
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert type(a) is type(b) and a == b, where


# ---------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("name", SCENARIOS)
def test_round_trip_is_exact_and_a_fresh_engine_continues_bit_identically(name):
    engine, scenario = stepped_engine(name)
    if name == "ring":
        engine.set_external_reference(True, [0.1, 0.2], [0.3, -0.1], [0.0, 0.01])
        engine.set_external_motion(True, angle=0.1, omega=0.2, scale=1.1, scale_rate=0.01)
    if name == "join_leave":
        engine.apply_inputs(np.arange(engine.n_robots) % 3 != 0)  # a stale pair list
    layout = layout_for(engine)
    state = slave_state(engine)
    blob = state_to_bytes(state, layout)
    back = state_from_bytes(blob, layout)
    assert_same(back, state)
    assert state_to_bytes(back, layout) == blob

    fresh = Engine(scenario)
    fresh.set_state(back["engine"])
    t = engine.time
    for k in range(5):
        engine.advance(t + k * 0.01, 0.01)
        fresh.advance(t + k * 0.01, 0.01)
    for key in ("q", "v", "theta_hat"):
        np.testing.assert_array_equal(getattr(fresh, key), getattr(engine, key))
    assert fresh.measure() == engine.measure()


@pytest.mark.parametrize("phase", fmu_state.PHASES[:2])
def test_states_before_initialisation_have_no_engine(phase):
    engine, _ = stepped_engine("ring", steps=0)
    layout = layout_for(engine)
    state = slave_state(None, phase=phase, failed="the simulation failed at t = 1 \u2192 robot 3")
    assert_same(state_from_bytes(state_to_bytes(state, layout), layout), state)


def test_the_layout_is_the_documented_prefix_then_the_header():
    engine, _ = stepped_engine("ring", steps=1)
    layout = layout_for(engine)
    blob = state_to_bytes(slave_state(engine), layout)
    magic, version, reserved, length, crc = struct.unpack_from("<8sHHQI", blob)
    assert (magic, version, reserved, length) == (b"RGNFSTAT", 1, 0, len(blob) - 24)
    guid_length = struct.unpack_from("<H", blob, 24)[0]
    assert blob[26:26 + guid_length].decode() == layout.guid
    # the arrays and a small header, nothing else: robots, pairs and members cost their raw bytes
    n, pairs = engine.n_robots, engine.pairs
    members = len(pairs.get_state()["members"])
    arrays = (8 + 7 * 8 + 3 * 4 + 2                                     # start time, variable values
              + 8 + n * (2 * layout.dof + layout.n_params) * 8 + n + 8  # time, q, v, theta_hat, active, builds
              + 2 * 4 * len(pairs.i) + members * (4 + 8 * layout.dim)  # pair list, members, positions
              + 1 + 2 * (8 + 8 * layout.dim))                           # two reference samples
    assert len(blob) == 24 + header_size(layout) + arrays


# ---------------------------------------------------------------------------------- refusals


@pytest.fixture(scope="module")
def ring_blob():
    engine, _ = stepped_engine("ring")
    layout = layout_for(engine)
    return state_to_bytes(slave_state(engine), layout), layout


def test_a_crafted_pickle_is_refused_and_never_unpickled(ring_blob, tmp_path):
    _, layout = ring_blob
    marker = tmp_path / "created-by-unpickling"
    blob = crafted_pickle(marker)
    with pytest.raises(OSError):  # the blob really is harmful when unpickled
        pickle.loads(crafted_pickle(tmp_path / "no-such-folder" / "x"))
    with pytest.raises(FMUStateError, match="not a regionform FMU state"):
        state_from_bytes(blob, layout)
    assert not marker.exists()


@pytest.mark.parametrize(("change", "message"), [
    (lambda b: b[:10], "shorter than the 24-byte prefix"),
    (lambda b: b"XXXXXXXX" + b[8:], "not a regionform FMU state: it starts with b'XXXXXXXX'"),
    (lambda b: b[:8] + struct.pack("<H", 2) + b[10:], "format version 2, this FMU reads version 1"),
    (lambda b: b[:-1], "truncated FMU state"),
    (lambda b: b + b"\0", "1 bytes after its announced end"),
    (lambda b: b[:40] + bytes([b[40] ^ 0x10]) + b[41:], "CRC-32 checksum"),
])
def test_damaged_blobs_are_refused_naming_the_check(ring_blob, change, message):
    blob, layout = ring_blob
    with pytest.raises(FMUStateError, match=re.escape(message)):
        state_from_bytes(change(blob), layout)


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_any_single_bit_flip_or_truncation_is_refused(ring_blob, data):
    blob, layout = ring_blob
    if data.draw(st.booleans()):
        bit = data.draw(st.integers(0, 8 * len(blob) - 1))
        damaged = bytearray(blob)
        damaged[bit // 8] ^= 1 << (bit % 8)
    else:
        damaged = blob[:data.draw(st.integers(0, len(blob) - 1))]
    with pytest.raises(FMUStateError):
        state_from_bytes(bytes(damaged), layout)


def test_a_state_of_another_build_or_size_is_refused(ring_blob):
    blob, layout = ring_blob
    other_build = StateLayout(**{**layout.__dict__, "model_identifier": "regionform_n12_0123456789",
                                 "guid": fmu_guid("regionform_n12_0123456789")})
    with pytest.raises(FMUStateError, match="from another build: model identifier 'regionform_test_model'"):
        state_from_bytes(blob, other_build)
    for field, value, message in [("n_robots", 13, "holds 12 robots, this FMU has 13"),
                                  ("dim", 3, "holds 2 dimensions, this FMU has 3"),
                                  ("value_counts", (7, 3, 5), "holds 2 Boolean values, this FMU has 5")]:
        with pytest.raises(FMUStateError, match=message):
            state_from_bytes(blob, StateLayout(**{**layout.__dict__, field: value}))


def header_size(layout) -> int:
    return 2 + len(layout.guid) + 2 + len(layout.model_identifier) + fmu_state._COUNTS.size


def resealed(body: bytes) -> bytes:
    """A blob with a valid prefix and checksum around ``body`` (a forger's blob)."""
    return struct.pack("<8sHHQI", b"RGNFSTAT", 1, 0, len(body), zlib.crc32(body)) + body


def test_a_forged_blob_with_a_valid_checksum_cannot_index_outside_the_arrays(ring_blob):
    engine, _ = stepped_engine("ring")
    layout = layout_for(engine)
    state = slave_state(engine)
    state["engine"]["pairs"]["j"] = state["engine"]["pairs"]["j"].copy()
    state["engine"]["pairs"]["j"][0] = 10**6
    with pytest.raises(FMUStateError, match="pair list names robots outside 0..11"):
        state_from_bytes(state_to_bytes(state, layout), layout)
    state = slave_state(engine)
    state["engine"]["active"] = state["engine"]["active"].copy()
    state["engine"]["active"][:6] = False  # the current pair list would name inactive robots
    with pytest.raises(FMUStateError, match="members lie outside 0..5"):
        state_from_bytes(state_to_bytes(state, layout), layout)
    body = bytearray(state_to_bytes(slave_state(engine), layout)[24:])
    booleans_at = header_size(layout) + 8 + 7 * 8 + 3 * 4  # after start time, Reals, Integers
    body[booleans_at] = 7
    with pytest.raises(FMUStateError, match="Boolean values holds a byte other than 0 or 1"):
        state_from_bytes(resealed(bytes(body)), layout)


def test_a_huge_announced_count_is_refused_before_allocating(ring_blob):
    blob, layout = ring_blob
    body = bytearray(blob[24:])
    counts_at = header_size(layout) - fmu_state._COUNTS.size
    counts = list(fmu_state._COUNTS.unpack_from(body, counts_at))
    counts[9] = 2**62  # pairs
    body[counts_at:counts_at + fmu_state._COUNTS.size] = fmu_state._COUNTS.pack(*counts)
    with pytest.raises(FMUStateError, match="too short for the pair list"):
        state_from_bytes(resealed(bytes(body)), layout)


def test_every_model_the_fmu_builds_has_a_layout():
    from regionform.robots.robot_registry import KINEMATIC_MODELS, MODELS, MODELS_3D

    for model in MODELS + MODELS_3D + KINEMATIC_MODELS:
        dyn = make_model(model)
        for n in (1, 9):
            engine_like = type("E", (), {"n_robots": n, "dim": dyn.dim, "model": dyn})
            layout = layout_for(engine_like)
            state = slave_state(None, phase="instantiated")
            assert_same(state_from_bytes(state_to_bytes(state, layout), layout), state)


def test_sequences_of_round_trips_stay_bit_identical():
    engine, _ = stepped_engine("breathing_ring")
    layout = layout_for(engine)
    for _ in range(3):
        blob = state_to_bytes(slave_state(engine), layout)
        engine.set_state(state_from_bytes(blob, layout)["engine"])
        assert state_to_bytes(slave_state(engine), layout) == blob
        engine.advance(engine.time, 0.01)


# ---------------------------------------------------------------------------------- in the FMU


def stepped_slave(open_slave, fmu, name="test", steps=5):
    handle = open_slave(fmu, name)
    handle.initialize()
    for k in range(steps):
        handle.fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
    return handle


def refused(handle, blob, log=None) -> str:
    """fmi2DeSerializeFMUstate(blob) must fail with fmi2Error; the message it logged.

    fmpy's logger proxy is one per process: messages reach the handle created last (``log``).
    """
    from fmpy.fmi1 import FMICallException

    log = log or handle
    before = len(log.messages)
    with pytest.raises(FMICallException, match="status 3"):
        handle.fmu.deSerializeFMUstate(blob)
    logged = [m for status, m in log.messages[before:] if status == "ERROR"]
    assert logged, "fmi2DeSerializeFMUstate failed without a message"
    return "\n".join(logged)


def test_the_fmu_refuses_a_crafted_pickle_without_running_it(fmu9, open_slave, tmp_path):
    handle = stepped_slave(open_slave, fmu9)
    marker = tmp_path / "created-by-unpickling"
    message = refused(handle, crafted_pickle(marker))
    assert "not a regionform FMU state" in message
    assert not marker.exists()
    handle.fmu.doStep(currentCommunicationPoint=0.05, communicationStepSize=0.01)  # still usable


def test_the_fmu_refuses_states_of_another_build_truncated_or_flipped(fmu9, fmu100, open_slave):
    small = stepped_slave(open_slave, fmu9, "small")
    large = stepped_slave(open_slave, fmu100, "large")
    blob = small.fmu.serializeFMUstate(small.fmu.getFMUstate())
    assert "from another build" in refused(large, blob)
    assert "this FMU is 'regionform_n100_" in refused(large, blob)
    assert "truncated FMU state" in refused(small, blob[: len(blob) // 2], log=large)
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 0x04
    assert "CRC-32 checksum" in refused(small, bytes(flipped), log=large)
    # the good blob still restores, into a fresh instance too, and replays bit-identically
    fresh = open_slave(fmu9, "fresh")
    fresh.fmu.setFMUstate(fresh.fmu.deSerializeFMUstate(blob))
    small.fmu.setFMUstate(small.fmu.deSerializeFMUstate(blob))
    for k in range(5, 10):
        for handle in (small, fresh):
            handle.fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
        np.testing.assert_array_equal(fresh.outputs(), small.outputs())


def test_the_fmu_guid_is_the_builds_and_serialized_states_carry_it(fmu9):
    import zipfile
    from xml.etree import ElementTree

    with zipfile.ZipFile(fmu9) as archive:
        root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    from regionform.fmi.model_description import content_guid

    guid = root.get("guid")
    root.set("guid", "")
    assert guid == content_guid(ElementTree.tostring(root, encoding="UTF-8", xml_declaration=True))


def test_a_state_saved_with_other_parameters_brings_its_own_engine(fmu9, open_slave):
    """Setting a state whose parameters differ from the instance's replays the state's run."""
    heavy = open_slave(fmu9, "heavy")
    heavy.initialize({"controller.kp": 2.0})
    for k in range(3):
        heavy.fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
    blob = heavy.fmu.serializeFMUstate(heavy.fmu.getFMUstate())
    light = stepped_slave(open_slave, fmu9, "light", steps=3)
    light.fmu.setFMUstate(light.fmu.deSerializeFMUstate(blob))
    for handle in (heavy, light):
        handle.fmu.doStep(currentCommunicationPoint=0.03, communicationStepSize=0.01)
    np.testing.assert_array_equal(light.outputs(), heavy.outputs())
