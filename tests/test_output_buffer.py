"""The Python FMU's C wrapper serves Real outputs from a buffer filled by one get_real call.

Every check reads the outputs three ways and wants them equal bit for bit: one fmi2GetReal
call per output (served from the buffer), one call for all outputs (also the buffer), and one
call that also asks for a parameter, which the wrapper cannot buffer and so forwards to the
slave: the slave's own values. Each scenario first fills the buffer, then makes a call that
changes the outputs, and asserts the outputs did change, so a buffer that a call forgot to
invalidate would serve the old values and fail the check.
"""

from __future__ import annotations

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

H = 0.01


def read_three_ways(handle) -> np.ndarray:
    outputs = handle._output_vr
    single = np.array([handle.fmu.getReal([vr])[0] for vr in outputs])
    vector = np.array(handle.fmu.getReal(outputs))
    from_slave = np.array(handle.fmu.getReal(outputs + [handle.vr["controller.kp"]])[:-1])
    np.testing.assert_array_equal(single, from_slave)
    np.testing.assert_array_equal(vector, from_slave)
    backwards = np.array(handle.fmu.getReal(outputs[::-1] + outputs[:1]))
    np.testing.assert_array_equal(backwards, np.concatenate([from_slave[::-1], from_slave[:1]]))
    return from_slave


def step(handle, k):
    handle.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)


def assert_changed(before, after):
    assert not np.array_equal(before, after)


def test_single_reads_follow_every_step(fmu9, open_slave):
    handle = open_slave(fmu9)
    handle.initialize()
    previous = read_three_ways(handle)
    for k in range(5):
        step(handle, k)
        current = read_three_ways(handle)
        assert_changed(previous, current)
        previous = current


def test_single_reads_follow_sets_in_initialization_mode(fmu9, open_slave):
    handle = open_slave(fmu9)
    x = handle._output_vr[0]  # robot[1].x
    read_three_ways(handle)
    handle.set({"robot[1].x0": 0.9})
    read_three_ways(handle)
    handle.fmu.setupExperiment(startTime=0.0)
    handle.fmu.enterInitializationMode()
    entered = read_three_ways(handle)
    assert entered[0] == 0.9
    handle.set({"robot[1].x0": -0.7})
    moved = read_three_ways(handle)
    assert handle.fmu.getReal([x])[0] == -0.7
    assert_changed(entered, moved)
    handle.fmu.exitInitializationMode()
    read_three_ways(handle)
    step(handle, 0)
    assert_changed(moved, read_three_ways(handle))


def test_single_reads_follow_set_and_deserialized_states(fmu9, open_slave):
    handle = open_slave(fmu9)
    handle.initialize()
    for k in range(3):
        step(handle, k)
    saved = read_three_ways(handle)
    state = handle.fmu.getFMUState()
    blob = handle.fmu.serializeFMUstate(state)
    np.testing.assert_array_equal(read_three_ways(handle), saved)  # getting a state changes nothing
    for k in range(3, 6):
        step(handle, k)
    later = read_three_ways(handle)
    assert_changed(saved, later)
    handle.fmu.setFMUState(state)
    np.testing.assert_array_equal(read_three_ways(handle), saved)
    step(handle, 3)
    read_three_ways(handle)
    restored = handle.fmu.deSerializeFMUstate(blob)
    handle.fmu.setFMUState(restored)
    np.testing.assert_array_equal(read_three_ways(handle), saved)
    handle.fmu.freeFMUState(restored)
    handle.fmu.freeFMUState(state)


def test_single_reads_follow_a_reset(fmu9, open_slave):
    fresh = read_three_ways(open_slave(fmu9, "fresh"))
    handle = open_slave(fmu9)
    handle.initialize({"controller.kp": 15.0})
    for k in range(4):
        step(handle, k)
    stepped = read_three_ways(handle)
    assert_changed(fresh, stepped)
    handle.fmu.reset()
    np.testing.assert_array_equal(read_three_ways(handle), fresh)


def test_single_reads_after_a_discarded_step(fmu9, open_slave):
    handle = open_slave(fmu9)
    handle.initialize({"robot[1].x0": 20.0, "robot[1].y0": 20.0})  # far robots blow up (measured)
    with pytest.raises(FMICallException):
        for k in range(1000):
            read_three_ways(handle)
            step(handle, k)
    assert "diverged" in handle.errors()
    assert np.isfinite(read_three_ways(handle)).all()


def test_a_failed_read_leaves_no_buffer_behind(fmu9, open_slave):
    """A request naming an unknown reference fails; the outputs read next are still the slave's."""
    handle = open_slave(fmu9)
    handle.initialize()
    with pytest.raises(FMICallException):
        handle.fmu.getReal([handle._output_vr[0], 10**6])
    step(handle, 0)
    read_three_ways(handle)
