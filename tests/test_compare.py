"""``regionform compare``: FMI cross-check tolerance bands (fmpy's validate_signal) and the
CI reference ``tests/data/ring_reference.csv`` (made by ``tests/data/make_reference.py``)."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ring_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from regionform.cli import EXIT_MISMATCH, main
from regionform.compare import compare_results, read_result_csv
from regionform.crosscheck import reference_columns
from regionform.master import simulate
from regionform.results import write_csv

DATA = Path(__file__).resolve().parent / "data"
REFERENCE = DATA / "ring_reference.csv"
REPORT_LINE = re.compile(r"^\s+(?P<name>\S+): (?P<n>\d+) of (?P<of>\d+) samples, first at t = (?P<t>[-0-9.e+]+) s$")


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
    """Signal -> first outlier time, from the report ``regionform compare`` prints."""
    return {m["name"]: float(m["t"]) for m in map(REPORT_LINE.match, output.splitlines()) if m}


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
    assert "time" in failures(capsys.readouterr().out)
    names = [n for n in data.dtype.names if n != "V"]
    no_v = write_csv(tmp_path / "no_v.csv", names, np.column_stack([data[n] for n in names]))
    assert main(["compare", str(no_v), str(path)]) == EXIT_MISMATCH
    assert "V" in failures(capsys.readouterr().out)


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


# ------------------------------------------------------------------- the CI reference

# The tight band of the CI comparison, for the smooth signals (robot positions, V and
# max_violation; min_spacing and n_inside jump and keep the default band). Measured against
# this reference over the full 20 s: initial positions perturbed by 1e-12 m (round-off on
# another machine) move the signals by 3.5e-11 m and the numpy instead of the numba kernel
# changes nothing visible; halving the RK4 step (positions move by 4 mm) still passes at
# dy = 0.003; a 10 % change of kp, Ks, kij or theta_hat(0) fails it (max_violation), while
# the default dy = 0.1 catches those only through n_inside.
TIGHT_DY = 0.003


def _tight_signals(columns):
    return [c for c in columns if c not in ("time", "min_spacing", "n_inside", "n_active")]


def test_reference_file_is_the_cross_check_subset_of_the_ring():
    data = read_result_csv(REFERENCE)
    assert list(data.dtype.names) == reference_columns(SimpleNamespace(n_robots=100))
    scenario = ring_scenario(100)
    np.testing.assert_allclose(data["time"], np.arange(len(data)) * scenario.output_interval, rtol=0, atol=1e-9)
    assert data["time"][-1] == pytest.approx(scenario.stop_time)
    # The paper's claims hold in the reference: V never rises (eq. 22), every robot ends
    # within 2 cm of the ring, and pairs keep r - 2 cm once the swarm has settled.
    assert np.diff(data["V"]).max() <= 0
    assert data["max_violation"][-1] < 0.02
    assert data["min_spacing"][data["time"] >= 10.0].min() >= scenario.r - 0.02


def test_ring_run_matches_the_ci_reference(tmp_path, capsys):
    out = tmp_path / "ring"
    assert main(["run", "ring", "--backend", "engine", "--out", str(out), "--no-figures", "--quiet"]) == 0
    result = out / "result.csv"
    capsys.readouterr()
    assert main(["compare", str(result), str(REFERENCE)]) == 0, capsys.readouterr().out
    tight = _tight_signals(read_result_csv(REFERENCE).dtype.names)
    assert main(["compare", str(result), str(REFERENCE), "--dy", str(TIGHT_DY), "--signals", *tight]) == 0, \
        capsys.readouterr().out
    # The tight band is tighter: 2 cm more violation after 10 s passes the default band only.
    data = read_result_csv(result)
    worse = write_structured(tmp_path / "worse.csv", perturbed(data, "max_violation", 10.0, 0.02))
    assert main(["compare", str(worse), str(REFERENCE), "--signals", "max_violation"]) == 0
    assert main(["compare", str(worse), str(REFERENCE), "--dy", str(TIGHT_DY), "--signals", *tight]) == EXIT_MISMATCH
    assert "max_violation" in failures(capsys.readouterr().out)
