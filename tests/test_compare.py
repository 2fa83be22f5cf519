"""``regionform compare``: the FMI cross-check band at the reference's own samples, per-sample
tolerances, the report, and the CI reference ``tests/data/ring_reference.csv`` (made by
``tests/data/make_reference.py``)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ring_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from regionform.cli import EXIT_MISMATCH, main
from regionform.analysis.compare import compare_results, read_result_csv
from regionform.analysis.crosscheck import reference_columns
from regionform.sim.master import simulate
from regionform.sim.results import write_csv

DATA = Path(__file__).resolve().parent / "data"
REFERENCE = DATA / "ring_reference.csv"
NUMBER = r"[-0-9.e+infa]+"
REPORT_LINE = re.compile(rf"^\s+(?P<name>\S+): (?P<n>\d+) of (?P<of>\d+) samples, largest deviation (?P<dev>{NUMBER}) "
                         rf"at t = (?P<worst>{NUMBER}) s \(bound (?P<bound>{NUMBER})\), first at t = (?P<t>{NUMBER}) s$")
NOTE_LINE = re.compile(r"^\s+(?P<name>\S+): (?P<note>\D.*)$")


@pytest.fixture(scope="module")
def ring9(tmp_path_factory):
    """A real result with every column: the ring with 9 robots, 1 s, on the engine."""
    result = simulate(ring_scenario(9, **{"simulation.stop_time": 1.0}), "engine")
    return result, result.write_csv(tmp_path_factory.mktemp("compare") / "result.csv")


def perturbed(data, name, after, offset):
    """A copy of the structured array ``data`` with ``offset`` added to ``name`` for t > ``after``."""
    out = data.copy()
    out[name] = np.where(out["time"] > after, out[name] + offset, out[name])
    return out


def write_structured(path, data):
    return write_csv(path, list(data.dtype.names), np.column_stack([data[n] for n in data.dtype.names]))


def failures(output: str) -> dict:
    """Signal -> first outlier time (None for a signal that could not be compared), in the
    order of the report ``regionform compare`` prints."""
    found = {}
    for line in output.splitlines():
        m = REPORT_LINE.match(line)
        if m:
            found[m["name"]] = float(m["t"])
        elif (n := NOTE_LINE.match(line)) and not line.startswith("  ... "):
            found[n["name"]] = None
    return found


def worst_lines(output: str) -> list[dict]:
    return [m.groupdict() for m in map(REPORT_LINE.match, output.splitlines()) if m]


def test_identical_files_pass(ring9, capsys):
    _, path = ring9
    assert main(["compare", str(path), str(path)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"all \d+ signals within the tolerance band", out)


def test_a_perturbed_signal_fails_naming_the_signal_and_the_time(ring9, tmp_path, capsys):
    _, path = ring9
    data = read_result_csv(path)
    bad = write_structured(tmp_path / "bad.csv", perturbed(data, "robot[7].x", 0.5, 0.5))
    assert main(["compare", str(bad), str(path)]) == EXIT_MISMATCH
    failed = failures(capsys.readouterr().out)
    assert list(failed) == ["robot[7].x"]
    assert failed["robot[7].x"] == pytest.approx(0.51)  # the first sample after t = 0.5 s


def test_a_missing_signal_or_a_short_run_fails(ring9, tmp_path, capsys):
    _, path = ring9
    data = read_result_csv(path)
    short = write_structured(tmp_path / "short.csv", data[data["time"] <= 0.5])
    assert main(["compare", str(short), str(path)]) == EXIT_MISMATCH
    out = capsys.readouterr().out
    assert "time" in failures(out) and "the result covers t = 0 .. 0.5 s, the reference 0 .. 1 s" in out
    names = [n for n in data.dtype.names if n != "V"]
    no_v = write_csv(tmp_path / "no_v.csv", names, np.column_stack([data[n] for n in names]))
    assert main(["compare", str(no_v), str(path)]) == EXIT_MISMATCH
    out = capsys.readouterr().out
    assert failures(out) == {"V": None} and "V: missing from the result" in out


def _smooth_signals(data):
    return [n for n in data.dtype.names if re.fullmatch(r"robot\[\d+\]\.(x|y|vx|vy)", n)]


@settings(max_examples=60, deadline=None)
@given(pick=st.integers(0, 10**6), after=st.floats(0.05, 0.9), sign=st.sampled_from([-1.0, 1.0]),
       noise_seed=st.integers(0, 2**32 - 1))
def test_bands_catch_any_large_offset_and_pass_small_noise(ring9, pick, after, sign, noise_seed):
    _, path = ring9
    data = read_result_csv(path)
    signals = _smooth_signals(data)
    name = signals[pick % len(signals)]
    dy = 0.1
    width = np.ptp(data[name]) * dy  # fmpy's band: dy times the reference's range
    # Beyond the reference's range plus twice the band width: outside the band whatever the
    # local shape, from the first sample after ``after`` on.
    offset = sign * (np.ptp(data[name]) + 2 * width + 1e-6)
    reports = {r.name: r for r in compare_results(perturbed(data, name, after, offset), data, dy=dy)}
    assert [n for n, r in reports.items() if not r.passed] == [name]
    first = data["time"][data["time"] > after][0]
    assert reports[name].first_time == pytest.approx(first, abs=1e-12)
    # Noise well inside the band (a fifth of its width) on every smooth signal passes.
    rng = np.random.default_rng(noise_seed)
    noisy = data.copy()
    for n in signals:
        noisy[n] = noisy[n] + rng.uniform(-0.2, 0.2, len(noisy)) * np.ptp(data[n]) * dy
    assert all(r.passed for r in compare_results(noisy, data, dy=dy, signals=signals))


# ------------------------------------------------------- self and cross-backend comparisons

def _structured(t, columns: dict):
    data = np.empty(len(t), dtype=[("time", float)] + [(n, float) for n in columns])
    data["time"] = t
    for n, y in columns.items():
        data[n] = y
    return data


@settings(max_examples=80, deadline=None)
@given(n=st.integers(2, 4000), seed=st.integers(0, 2**32 - 1), interval=st.sampled_from([1e-3, 0.01, 0.05, 1.0]))
def test_any_result_compared_with_itself_passes_in_both_modes(n, seed, interval):
    """Spikes, steps, counts, constants and infinities of any length: a file always equals itself.
    (fmpy's validate_signal fails this: it builds the band from the reference resampled onto
    1,000 points, which cuts the tips off single-sample spikes.)"""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * interval
    spiky = rng.normal(size=n) * (rng.random(n) < 0.05) * 10
    inf_spacing = np.where(rng.random(n) < 0.2, np.inf, rng.random(n))
    data = _structured(t, {"spiky": spiky, "steps": np.cumsum(rng.random(n) < 0.01), "count": rng.integers(0, 100, n),
                           "constant": np.full(n, 3.25), "zero": np.zeros(n), "min_spacing": inf_spacing,
                           "smooth": np.sin(t)})
    assert all(r.passed for r in compare_results(data, data)), [r for r in compare_results(data, data) if not r.passed]
    assert all(r.passed for r in compare_results(data, data, atol=0.0))


def test_fmpy_resampled_band_fails_a_spiky_file_against_itself():
    """Why the band is built at the reference's samples: the same data through fmpy fails."""
    from fmpy.util import validate_signal

    t = np.arange(2001) * 0.01
    y = np.where(np.arange(2001) == 3, 1.0, 0.0)  # a velocity spike at t = 0.03 s
    *_, out = validate_signal(t=t, y=y, t_ref=t.copy(), y_ref=y)
    assert out.any()
    assert all(r.passed for r in compare_results(_structured(t, {"v": y}), _structured(t, {"v": y})))


def test_the_ring_on_both_backends_compares_equal_in_both_modes(fmu9, tmp_path, capsys):
    runs = {}
    for backend in ("engine", "fmu"):
        out = tmp_path / backend
        args = ["run", "ring", "--robots", "9", "--set", "simulation.stop_time=2", "--backend", backend,
                "--out", str(out), "--no-figures", "--quiet"] + (["--fmu", str(fmu9)] if backend == "fmu" else [])
        assert main(args) == 0
        runs[backend] = str(out / "result.csv")
    for a, b in ((runs["engine"], runs["fmu"]), (runs["fmu"], runs["engine"])):
        assert main(["compare", a, b]) == 0
        assert main(["compare", a, b, "--atol", "1e-9", "--rtol", "1e-9"]) == 0
    assert re.search(r"all \d+ signals within the per-sample tolerance", capsys.readouterr().out)


# ------------------------------------------------------------- per-sample tolerance mode

def test_tolerance_mode_catches_one_changed_sample(ring9, tmp_path, capsys):
    _, path = ring9
    data = read_result_csv(path)
    bad = data.copy()
    k = 37
    bad["robot[4].x"][k] += 0.05  # 5 cm, one robot, one sample
    bad_path = write_structured(tmp_path / "bad.csv", bad)
    assert main(["compare", str(bad_path), str(path), "--atol", "1e-6"]) == EXIT_MISMATCH
    out = capsys.readouterr().out
    (line,) = worst_lines(out)
    assert line["name"] == "robot[4].x" and line["n"] == "1"
    assert float(line["worst"]) == pytest.approx(data["time"][k]) == float(line["t"])
    assert float(line["dev"]) == pytest.approx(0.05) and float(line["bound"]) == pytest.approx(1e-6)
    # rtol scales with |y_ref|: the bound is atol + rtol |y_ref|
    x_ref = abs(data["robot[4].x"][k])
    assert main(["compare", str(bad_path), str(path), "--rtol", str(0.06 / x_ref)]) == 0
    capsys.readouterr()
    assert main(["compare", str(bad_path), str(path), "--rtol", str(0.04 / x_ref), "--atol", "0.005"]) == EXIT_MISMATCH
    (line,) = worst_lines(capsys.readouterr().out)
    assert float(line["bound"]) == pytest.approx(0.045, rel=1e-3)


def test_tolerance_mode_needs_the_references_time_points(ring9, tmp_path, capsys):
    _, path = ring9
    data = read_result_csv(path)
    thinned = write_structured(tmp_path / "thin.csv", data[::2])
    assert main(["compare", str(thinned), str(path), "--atol", "1"]) == EXIT_MISMATCH
    out = capsys.readouterr().out
    assert "time: the result has no sample at t = 0.01 s" in out
    assert main(["compare", str(path), str(thinned), "--atol", "0"]) == 0  # the other way round: every time is there


def test_report_lists_every_failing_signal_worst_first_with_deviation_time_and_bound(ring9, tmp_path, capsys):
    _, path = ring9
    data = read_result_csv(path)
    bad = data.copy()
    offsets = {"robot[2].y": (20, 0.01), "V": (50, 5.0), "robot[8].vx": (70, 0.3)}
    for name, (k, d) in offsets.items():
        bad[name][k] += d
    bad_path = write_structured(tmp_path / "bad.csv", bad)
    assert main(["compare", str(bad_path), str(path), "--atol", "1e-3"]) == EXIT_MISMATCH
    lines = worst_lines(capsys.readouterr().out)
    assert [m["name"] for m in lines] == ["V", "robot[8].vx", "robot[2].y"]  # 5000, 300 and 10 times the bound
    for m in lines:
        k, d = offsets[m["name"]]
        assert float(m["dev"]) == pytest.approx(d, rel=1e-6) and float(m["worst"]) == pytest.approx(data["time"][k])


def test_bad_tolerances_are_one_line_errors(ring9, capsys):
    _, path = ring9
    assert main(["compare", str(path), str(path), "--atol", "-1"]) == 2
    assert "--atol must be a finite number >= 0, got -1.0" in capsys.readouterr().err
    assert main(["compare", str(path), str(path), "--dx", "0"]) == 2


def test_piping_into_head_gives_no_traceback(ring9, tmp_path):
    """A reader that has gone (``| head``): exit quietly, no BrokenPipeError traceback."""
    _, path = ring9
    data = read_result_csv(path)
    bad = data.copy()
    for name in data.dtype.names[1:]:
        bad[name] = bad[name] + 1.0
    bad_path = write_structured(tmp_path / "bad.csv", bad)
    read_end, write_end = os.pipe()
    os.close(read_end)  # every write now fails with EPIPE, as after `head` has exited
    try:
        proc = subprocess.run([sys.executable, "-m", "regionform.cli", "compare", str(bad_path), str(path)],
                              stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert proc.returncode == 141
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr and "Exception ignored" not in proc.stderr


# ------------------------------------------------------------------- the CI reference

CI_ATOL, CI_RTOL = 1e-6, 1e-9  # per sample; measured spread in tests/data/README.md


def test_reference_file_is_the_ring_with_velocities_and_metrics():
    from data.make_reference import COLUMNS

    data = read_result_csv(REFERENCE)
    assert list(data.dtype.names) == COLUMNS
    assert {"robot[50].vx", "robot[50].vy", "V", "max_violation", "min_spacing", "n_inside", "n_active"} <= set(COLUMNS)
    scenario = ring_scenario(100)
    np.testing.assert_allclose(data["time"], np.arange(len(data)) * scenario.output_interval, rtol=0, atol=1e-9)
    assert data["time"][-1] == pytest.approx(scenario.stop_time)
    # The paper's claims hold in the reference: V never rises (eq. 22), every robot ends
    # within 2 cm of the ring, and pairs keep r - 2 cm once the swarm has settled.
    assert np.diff(data["V"]).max() <= 0
    assert data["max_violation"][-1] < 0.02
    assert data["min_spacing"][data["time"] >= 10.0].min() >= scenario.r - 0.02
    # velocities are the derivative of the positions (central differences, to the step's accuracy)
    h = scenario.output_interval
    dx_dt = (data["robot[50].x"][2:] - data["robot[50].x"][:-2]) / (2 * h)
    assert np.abs(dx_dt - data["robot[50].vx"][1:-1])[data["time"][1:-1] > 1.0].max() < 0.01


def test_ring_run_matches_the_ci_reference_and_a_5cm_jump_fails(tmp_path, capsys):
    out = tmp_path / "ring"
    assert main(["run", "ring", "--backend", "engine", "--out", str(out), "--no-figures", "--quiet"]) == 0
    result = out / "result.csv"
    tolerances = ["--atol", str(CI_ATOL), "--rtol", str(CI_RTOL)]
    capsys.readouterr()
    assert main(["compare", str(result), str(REFERENCE)]) == 0, capsys.readouterr().out
    assert main(["compare", str(result), str(REFERENCE), *tolerances]) == 0, capsys.readouterr().out
    data = read_result_csv(result)
    for name in ("robot[50].x", "robot[100].vy", "max_violation"):
        jumped = data.copy()
        jumped[name][1234] += 0.05
        bad = write_structured(tmp_path / "jump.csv", jumped)
        if name == "robot[50].x":  # 5 cm is well inside 10 % of its 20 s range: the band cannot see it
            assert main(["compare", str(bad), str(REFERENCE)]) == 0
        capsys.readouterr()
        assert main(["compare", str(bad), str(REFERENCE), *tolerances]) == EXIT_MISMATCH
        (line,) = worst_lines(capsys.readouterr().out)
        assert line["name"] == name and float(line["worst"]) == pytest.approx(12.34)
