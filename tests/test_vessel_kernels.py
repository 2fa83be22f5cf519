"""The compiled vessel path (regionform.engine.vessel_kernels) against the numpy engine: the same
vessel swarm run with REGIONFORM_KERNEL=numpy and =numba.

The stage formulas follow the numpy path's order (regionform.control.controller, VesselModel), so the
two agree bit for bit on the machine this was written on; the assertions allow 1e-12 relative
(cos / sin and BLAS round-off may differ elsewhere), far below what any wrong term leaves.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import regionform
from regionform.engine import kernels, vessel_kernels
from regionform.engine.core import Engine
from regionform.errors import ParameterError
from regionform.scenario.core import load_scenario, parse_scenario
from regionform.engine.steppers import RK4Stepper
from regionform.engine.vessel_stepper import VesselCompiledStepper
from kernel_parity import (advance_both_from, crossing_calls, divergence_messages, host_turns_the_region,
                           numpy_and_numba_engines)

REPO = Path(__file__).resolve().parent.parent
RTOL = 1e-12

needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")

ESTIMATES = [13.0, 17.0, 1.4, 0.4, 0.4, 1.0, 0.7, 18.0, 0.4]  # about half of CyberShip II's parameters


def vessel_scenario(stop_time=0.3, count=100, adapt=True, vessel=None, events=None, **sections):
    """The paper's ring run by 100 CyberShip II vessels heading 30 degrees."""
    doc = load_scenario("ring").raw
    for key in ("mass", "damping"):
        doc["robots"].pop(key)
    doc["robots"].update(model="vessel", heading=30.0, count=count, vessel=vessel or {})
    doc["controller"].update(Ks=[10.0, 10.0, 5.0], adapt=adapt, theta_hat0=ESTIMATES if adapt else "true")
    doc["simulation"]["stop_time"] = stop_time
    if events is not None:
        doc["events"] = events
    for name, table in sections.items():  # a new shape replaces the region, other tables add keys
        doc[name] = table if "shape" in table else {**doc.get(name, {}), **table}
    return parse_scenario(doc, source="<test>")


def _engines(scenario, monkeypatch):
    return numpy_and_numba_engines(scenario, monkeypatch, compiled=VesselCompiledStepper)


def _close(fast, slow, name=""):
    np.testing.assert_allclose(fast, slow, rtol=RTOL, atol=RTOL, err_msg=name)


CASES = {
    "adaptation": {},
    # known, per-robot parameters (theta differs robot by robot), no adaptation
    "known_parameters": dict(adapt=False, vessel={"m11": list(np.linspace(20.0, 30.0, 100)),
                                                  "d22q": list(np.linspace(0.0, 40.0, 100)), "d33": 0.0}),
    # two objectives with different centres
    "crescent": dict(region={"shape": "crescent", "r1": 1.8, "r2": 1.1, "offset": [-0.8, -0.8]}),
    # 3 vessels leave at 0.1 s, 2 of them come back at 0.2 s where they left
    "join_leave": dict(events=[{"time": 0.1, "leave": [1, 2, 3]}, {"time": 0.2, "join": [1, 2]}]),
    # a turning, breathing ellipse: objectives in the region's frame, the carrier w(x, t) in eqs. 14-15
    "turning_breathing": dict(region={"shape": "ellipse", "a": 2.2, "b": 1.4, "angle": 10.0,
                                      "rotation": {"kind": "rate", "rate": 40.0},
                                      "scale": {"kind": "sinusoid", "mean": 1.0, "amplitude": 0.2, "period": 1.0}}),
}


@needs_numba
@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_vessels_equal_the_numpy_path(case, monkeypatch):
    scenario = vessel_scenario(**CASES[case])
    runs = {}
    for kernel in ("numpy", "numba"):
        monkeypatch.setenv(kernels.KERNEL_ENV, kernel)
        assert Engine(scenario).kernel_name == kernel
        runs[kernel] = regionform.simulate(scenario, "engine")
    slow, fast = runs["numpy"], runs["numba"]
    assert slow.status == fast.status == "complete"
    np.testing.assert_array_equal(fast.time, slow.time)
    _close(fast.positions, slow.positions, "positions")
    _close(fast.velocities, slow.velocities, "velocities")
    for name in ("V", "max_violation", "min_spacing"):
        _close(np.asarray(fast.metrics[name], float), np.asarray(slow.metrics[name], float), name)
    for name in ("n_inside", "n_active"):
        np.testing.assert_array_equal(fast.metrics[name], slow.metrics[name], err_msg=name)
    assert np.max(np.abs(fast.positions[-1] - fast.positions[0])) > 1e-2  # they moved
    if case == "join_leave":
        assert set(np.unique(fast.metrics["n_active"])) == {100, 97, 99}


@needs_numba
def test_heading_estimates_and_pair_schedule_agree_step_by_step(monkeypatch):
    """The whole state (heading and yaw rate, all 9 estimates) after every communication step,
    and the same number of pair-list rebuilds."""
    slow, fast = _engines(vessel_scenario(), monkeypatch)
    for k in range(30):
        for engine in (slow, fast):
            engine.advance(0.01 * k, 0.01)
        for name in ("q", "v", "theta_hat"):
            _close(getattr(fast, name), getattr(slow, name), name)
        ms, mf = slow.measure(), fast.measure()
        assert mf == pytest.approx(ms, rel=RTOL, abs=RTOL)
    assert fast.pairs.builds == slow.pairs.builds > 1
    assert np.ptp(fast.q[:, 2]) > 1e-3  # the headings turned
    # the surge and sway estimates adapted; the yaw ones (m33, d33, d33q) stay: x_r' = x_r'' = 0 in the heading
    surge_sway = [0, 1, 3, 4, 6, 7]
    assert np.all(fast.theta_hat[:, surge_sway] != np.asarray(ESTIMATES)[surge_sway])


@needs_numba
@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 20), seed=st.integers(0, 2**31 - 1), spread=st.floats(0.2, 2.5), adapt=st.booleans())
def test_random_vessel_swarms_agree_over_one_communication_step(n, seed, spread, adapt):
    """Random poses, velocities (yaw rates included), estimates and parameters: 20 RK4 steps."""
    with pytest.MonkeyPatch.context() as monkeypatch:
        slow, fast = _engines(vessel_scenario(count=n, adapt=adapt), monkeypatch)
    rng = np.random.default_rng(seed)
    q = np.column_stack([rng.uniform(-spread, spread, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    v = rng.normal(0.0, 0.5, (n, 3))
    th = rng.uniform(0.5, 1.5, (n, 9)) * np.asarray(ESTIMATES)
    theta = rng.uniform(0.5, 2.0, (n, 9)) * np.asarray(ESTIMATES)
    failures = advance_both_from((slow, fast), q, v, th, theta)  # a violent random start: both fail alike
    assert failures[0] == failures[1]
    for name in ("q", "v", "theta_hat"):
        _close(getattr(fast, name), getattr(slow, name), name)
    if failures[0] is None:
        assert fast.measure() == pytest.approx(slow.measure(), rel=RTOL, abs=RTOL)


@needs_numba
def test_pairs_crossing_r_give_the_numpy_paths_numbers(monkeypatch):
    """The kernel sums the spacing forces over the near pairs only (within 1.25 r, retaken when a
    vessel moved 0.45 of the margin: two vessels closing in head-on then close at most 0.9 margin
    between retakes, so no pair beyond 1.25 r reaches r unseen). Pairs closing in head-on at the
    same speed from gaps of 1.3 r to 3.3 r, one call per 0.1 s, must give the numpy path's state:
    a pair skipped while within r would leave far more than round-off (a retake at 0.6 of the
    margin, or none, fails here)."""
    rng = np.random.default_rng(7)
    n_pairs = 32  # along the ring's band (no region force), each pair radial, closing in at 2 m/s
    angle = 2.0 * np.pi * np.arange(n_pairs) / n_pairs
    radial = np.column_stack([np.cos(angle), np.sin(angle)])
    gaps = np.linspace(0.39, 1.0, n_pairs)[:, None]  # within r at different times
    positions = np.concatenate([(1.25 + 0.5 * gaps) * radial, (1.25 - 0.5 * gaps) * radial])
    n = len(positions)
    q = np.column_stack([positions, rng.uniform(-np.pi, np.pi, n)])
    v = np.column_stack([np.concatenate([-radial, radial]), rng.normal(0.0, 0.5, n)])
    th = rng.uniform(0.5, 1.5, (n, 9)) * np.asarray(ESTIMATES)
    theta = rng.uniform(0.5, 2.0, (n, 9)) * np.asarray(ESTIMATES)
    # a wide skin: the pair list outlives many retakes of the near pairs
    slow, fast = numpy_and_numba_engines(vessel_scenario(count=n), monkeypatch, compiled=VesselCompiledStepper,
                                         skin=1.5)

    def same_state(slow, fast):
        for name in ("q", "v", "theta_hat"):
            _close(getattr(fast, name), getattr(slow, name), name)

    seen = crossing_calls((slow, fast), q, v, th, theta, same_state)
    assert fast.pairs.builds == slow.pairs.builds
    assert all(a != b for a, b in zip(seen, seen[1:]))  # pairs came within r and left in every call
    assert len({pair for pair in set().union(*seen) if pair[1] - pair[0] == n_pairs}) >= 10  # head-on ones


@needs_numba
def test_vessel_divergence_is_reported_alike(monkeypatch):
    """max_speed below what the vessels reach: both stop at the same step and robot."""
    scenario = vessel_scenario(simulation={"max_speed": 0.3})
    slow, fast = _engines(scenario, monkeypatch)
    errors = divergence_messages((slow, fast), 100)
    assert errors[0] == errors[1] and "exceeds max_speed" in errors[0]
    _close(fast.q, slow.q, "q")


# ----------------------------------------------------------------------------- choosing a path

def test_the_registry_picks_the_vessel_kernel_as_it_does_for_other_models(monkeypatch):
    scenario = vessel_scenario(count=4)
    monkeypatch.delenv(kernels.KERNEL_ENV, raising=False)
    assert type(Engine(scenario).stepper) is (VesselCompiledStepper if kernels.AVAILABLE else RK4Stepper)
    monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
    assert type(Engine(scenario).stepper) is RK4Stepper
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    monkeypatch.delenv(kernels.KERNEL_ENV)
    assert type(Engine(scenario).stepper) is RK4Stepper
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    with pytest.raises(ParameterError, match="numba was asked for, but numba is not installed"):
        Engine(scenario)


@needs_numba
def test_a_host_turned_region_agrees(monkeypatch):
    """A host turns and shrinks the region from t = 0.02 s on (Engine.set_external_motion): the
    compiled vessels keep running, with the numpy path's numbers."""
    slow, fast = _engines(vessel_scenario(), monkeypatch)
    host_turns_the_region((slow, fast), 10)
    for name in ("q", "v", "theta_hat"):
        _close(getattr(fast, name), getattr(slow, name), name)
    assert fast.measure() == pytest.approx(slow.measure(), rel=RTOL, abs=RTOL)


def test_a_vessel_run_on_the_fmu_is_refused_in_one_line_before_any_compile_notice(tmp_path, monkeypatch, capsys):
    """The FMU has no vessel model: the refusal comes first, not after "compiling the numba kernels"
    (which a vessel scenario now triggers, its kernel not yet in the FMU's empty cache)."""
    from regionform.cli import EXIT_INPUT, main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(kernels.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.delenv(kernels.KERNEL_ENV, raising=False)
    args = ["run", "triangle", "--set", 'robots.model="vessel"', "--out", "out", "--no-figures"]
    assert type(Engine(load_scenario("triangle", overrides={"robots.model": "vessel"})).stepper) is (
        VesselCompiledStepper if kernels.AVAILABLE else RK4Stepper)
    assert main(args) == EXIT_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "robots.model" in err[0] and "--backend engine" in err[0], err
    assert not (tmp_path / "out").exists() and not (tmp_path / "dist").exists()


# ----------------------------------------------------------------------------- the FMU's stable copy

_CACHE_PROBE = """
import sys
sys.path.insert(0, {repo!r})
sys.path.insert(0, {tests!r})
import regionform
from regionform.engine import kernels
kernels.use_stable_copy("regionform.engine")
module = sys.modules["regionform.engine.vessel_kernels"]
from regionform.engine.core import Engine
from test_vessel_kernels import vessel_scenario
e = Engine(vessel_scenario(count=9))
e.advance(0.0, 0.01); e.measure()
stats = module._advance.stats
print(type(e.stepper).__name__, module.__file__, sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
"""


@needs_numba
def test_fmu_start_loads_the_vessel_kernel_from_its_stable_copy(tmp_path):
    """What a Python FMU's start does (kernels.use_stable_copy): vessel_kernels.py is loaded from
    its stable copy by path, and a second fresh process hits numba's cache."""
    env = {k: v for k, v in os.environ.items() if k != kernels.KERNEL_ENV}
    env[kernels.CACHE_ENV] = str(tmp_path / "cache")
    probe = _CACHE_PROBE.format(repo=str(REPO), tests=str(REPO / "tests"))
    lines = []
    for _ in range(2):
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, cwd=tmp_path,
                              timeout=600)
        assert done.returncode == 0, done.stderr
        lines.append(done.stdout.split())
    stepper, path, hits, misses = lines[1]
    assert stepper == "VesselCompiledStepper"
    assert Path(path) == kernels.stable_source_path(tmp_path / "cache", Path(vessel_kernels.__file__))
    assert Path(path).read_bytes() == Path(vessel_kernels.__file__).read_bytes()
    assert int(hits) >= 1 and int(misses) == 0


def test_the_vessel_kernel_repeats_the_status_codes():
    assert (vessel_kernels.STATUS_DONE, vessel_kernels.STATUS_REBUILD, vessel_kernels.STATUS_NOT_FINITE,
            vessel_kernels.STATUS_TOO_FAST) == (kernels.STATUS_DONE, kernels.STATUS_REBUILD,
                                                kernels.STATUS_NOT_FINITE, kernels.STATUS_TOO_FAST)
