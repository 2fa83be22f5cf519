"""The compiled stage inputs (regionform.engine.steppers.StageTable, measure_kernels.stage_table)
against what they replace: stage_times, the path's own sampling and scalar calls, and
steppers.frame_rows. Bit for bit (the sign of every zero included), since the compiled
paths must give the numpy path's numbers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from regionform.engine import measure_kernels
from regionform.engine.steppers import frame_rows
from regionform.engine.steppers import StageTable, stage_times
from regionform.motion.frames import RegionFrames
from regionform.motion.path_registry import make_path
from regionform.motion.paths import PATH_CODES
from regionform.motion.region_motion import ExtrapolatedMotion, make_motion

pytestmark = pytest.mark.skipif(not measure_kernels.AVAILABLE, reason="numba is not installed")

PATHS = {
    "paper": {"kind": "paper", "start": [0.3, -1.2]},
    "static": {"kind": "static", "position": [-0.4, 2.5]},
    "line": {"kind": "line", "start": [1.0, -2.0], "velocity": [0.2, -0.35]},
    "circle": {"kind": "circle", "center": [0.5, 0.5], "radius": 2.0, "period": 7.0, "phase": 30.0},
    "clockwise circle": {"kind": "circle", "center": [-1.0, 0.0], "radius": 0.7, "period": 3.0, "clockwise": True},
}
LAWS = {
    "none": None,
    "rate": {"rotation": {"kind": "rate", "rate": 20.0, "start": 5.0}},
    "sinusoids": {"rotation": {"kind": "sinusoid", "amplitude": 40.0, "period": 3.0, "phase": 3.0, "mean": 7.0},
                  "scale": {"kind": "sinusoid", "mean": 1.0, "amplitude": 0.2, "period": 6.0, "phase": 10.0}},
    "exponential": {"scale": {"kind": "exponential", "rate": 0.3}},
    "host": "host",
}


def bits(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.int64)


def frames_of(path_name: str, host_reference: bool = False) -> RegionFrames:
    frames = RegionFrames(make_path(**PATHS[path_name]))
    if host_reference:
        frames.set_external_reference(0.7, True, [0.4, -0.1], [0.3, 1.2], [-0.25, 0.05])
    return frames


def coded(law_name: str):
    """(motion or None, its laws as StageTable takes them)."""
    if LAWS[law_name] is None:
        return None, None
    motion = (ExtrapolatedMotion(0.3, 0.3, 1.5, -0.5, 1.1, -0.2, 0.1) if law_name == "host"
              else make_motion(**LAWS[law_name]))
    parts = [part for code, coefficients in motion.law_codes
             for part in (code, np.array(coefficients, dtype=float))]
    return motion, tuple(parts)


def test_the_path_codes_are_the_kernels():
    assert PATH_CODES == {"line": measure_kernels.PATH_LINE, "paper": measure_kernels.PATH_PAPER,
                          "circle": measure_kernels.PATH_CIRCLE,
                          "extrapolated": measure_kernels.PATH_EXTRAPOLATED}
    assert make_path("waypoints", points=[[0, 0], [1, 1]], speed=1.0).law_code is None  # sampled, not coded
    assert RegionFrames(make_path("line", dim=3, start=[0, 0, 0], velocity=[1, 0, 0]), dim=3).reference_code() is None


@pytest.mark.parametrize("host_reference", [False, True], ids=["path", "host reference"])
@pytest.mark.parametrize("law", sorted(LAWS))
@pytest.mark.parametrize("path", sorted(PATHS))
def test_stage_table_is_stage_times_sampling_and_frame_rows(path, law, host_reference):
    frames = frames_of(path, host_reference)
    motion, laws = coded(law)
    table = StageTable()
    t, h, n = 3.7, 1e-3, 10
    xo, vo, ao, rows = table.stages([frames.reference_code()], laws, t, h, n)
    times = stage_times(t, h, n)
    for got, expected in zip((xo[:, :, 0], vo[:, :, 0], ao[:, :, 0]), frames.reference_samples(times)):
        np.testing.assert_array_equal(bits(got), bits(expected))
    for k, stage in np.ndindex(n, 3):  # the numpy path's own scalar calls, stage by stage
        for got, expected in zip((xo[k, stage, 0], vo[k, stage, 0], ao[k, stage, 0]), frames.reference(times[k, stage])):
            np.testing.assert_array_equal(bits(got), bits(expected))
    if motion is None:
        assert rows.shape == (n, 3, 0)
    else:
        np.testing.assert_array_equal(bits(rows), bits(frame_rows(motion, times)))
    # one group's rows, for the kernels that take (K, 3, 2): the same floats
    rows_only = table.stages([frames.reference_code()], laws, t, h, n, rows=True)
    assert rows_only[0].shape == (n, 3, 2)
    np.testing.assert_array_equal(bits(rows_only[0]), bits(xo[:, :, 0]))


@pytest.mark.parametrize("law", sorted(LAWS))
@pytest.mark.parametrize("path", sorted(PATHS))
def test_the_instant_is_the_scalar_reference_and_frame_row(path, law):
    frames = frames_of(path)
    motion, laws = coded(law)
    for t in (0.0, 0.01, 12.345, 1e4 / 3):
        xo, vo, ao, row = StageTable().instant([frames.reference_code()], laws, t)
        for got, expected in zip((xo[0], vo[0], ao[0]), frames.reference(t)):
            np.testing.assert_array_equal(bits(got), bits(expected))
        expected_row = np.empty(0) if motion is None else frame_rows(motion, t)
        np.testing.assert_array_equal(bits(row), bits(expected_row))


@settings(max_examples=60, deadline=None)
@given(t=st.floats(0.0, 1e4), h=st.floats(1e-6, 0.1), n=st.integers(1, 40), path=st.sampled_from(sorted(PATHS)),
       other=st.sampled_from(sorted(PATHS)))
def test_several_groups_and_any_step(t, h, n, path, other):
    """G paths side by side (the groups' kernel), any time, step and step count: each group's
    column is its own path's sampling, and one table serves calls of any length in turn."""
    first, second = frames_of(path), frames_of(other)
    table = StageTable()
    for count in (n, 1, n):
        xo, vo, ao, rows = table.stages([first.reference_code(), second.reference_code()], None, t, h, count)
        assert xo.shape == (count, 3, 2, 2) and rows.shape == (count, 3, 0)
        times = stage_times(t, h, count)
        for g, frames in enumerate((first, second)):
            for got, expected in zip((xo[:, :, g], vo[:, :, g], ao[:, :, g]), frames.reference_samples(times)):
                np.testing.assert_array_equal(bits(got), bits(expected))


def test_a_new_host_reference_is_taken_at_once():
    """The table keeps its code arrays only while the references are the same values."""
    frames = frames_of("line", host_reference=True)
    table = StageTable()
    before = table.instant([frames.reference_code()], None, 1.0)[0].copy()
    frames.set_external_reference(0.9, True, [5.0, 5.0], [0.0, 0.0], [0.0, 0.0])
    after = table.instant([frames.reference_code()], None, 1.0)[0]
    assert not np.array_equal(before, after)
    np.testing.assert_array_equal(after[0], [5.0, 5.0])


def test_sources_follow_the_frames_and_refuse_what_has_no_closed_form():
    """StageTable.sources: the path's code, then the host's reference once one is set, a spline
    path or law refused (None: the stepper samples those itself), a motion's laws coded."""
    table = StageTable()
    frames = frames_of("paper")
    assert table.sources(frames) == ([frames.path.law_code], None)
    frames.set_external_reference(2.0, True, [1.0, 2.0], [0.5, 0.0], [0.0, 0.1])
    (reference,), laws = table.sources(frames)
    assert reference == (PATH_CODES["extrapolated"], (2.0, 1.0, 2.0, 0.5, 0.0, 0.0, 0.1)) and laws is None
    frames.set_external_reference(2.0, False)
    assert table.sources(frames) == ([frames.path.law_code], None)
    assert table.sources(RegionFrames(make_path("waypoints", points=[[0, 0], [1, 1]], speed=1.0))) is None
    turning = RegionFrames(make_path(**PATHS["line"]), make_motion(**LAWS["rate"]))
    (_,), laws = table.sources(turning)
    assert laws[0] == 1 and list(laws[1]) == [np.radians(5.0), np.radians(20.0)]
    spline = make_motion(rotation={"kind": "waypoints", "times": [0.0, 5.0], "values": [0.0, 30.0]})
    assert table.sources(RegionFrames(make_path(**PATHS["line"]), spline)) is None


def test_splines_are_sampled_by_the_path_and_the_motion_themselves():
    """StageTable.of_step / instant_of: a spline path or law has no closed form here, so the
    table hands back the path's and the motion's own sampling (the steppers' one call)."""
    from regionform.engine.steppers import sampled_stage_inputs

    spline_path = make_path("waypoints", points=[[0, 0], [1, 2], [3, 1]], speed=0.5)
    spline_law = make_motion(rotation={"kind": "waypoints", "times": [0.0, 5.0], "values": [0.0, 30.0]})
    for frames in (RegionFrames(spline_path), RegionFrames(spline_path, make_motion(**LAWS["rate"])),
                   RegionFrames(make_path(**PATHS["line"]), spline_law)):
        table = StageTable()
        got = table.of_step(frames, 1.3, 1e-3, 7)
        for a, b in zip(got, sampled_stage_inputs(frames, stage_times(1.3, 1e-3, 7))):
            np.testing.assert_array_equal(bits(a), bits(b))
        xo, vo, ao, row = table.instant_of(frames, 2.2)
        for a, b in zip((xo, vo, ao), frames.reference(2.2)):
            np.testing.assert_array_equal(bits(a), bits(b))
        expected_row = np.empty(0) if frames.motion is None else frame_rows(frames.motion, 2.2)
        np.testing.assert_array_equal(bits(row), bits(expected_row))
    coded = RegionFrames(make_path(**PATHS["paper"]), make_motion(**LAWS["rate"]))  # closed forms: the table
    for a, b in zip(StageTable().of_step(coded, 1.3, 1e-3, 7), sampled_stage_inputs(coded, stage_times(1.3, 1e-3, 7))):
        np.testing.assert_array_equal(bits(np.reshape(a, np.shape(b))), bits(b))
