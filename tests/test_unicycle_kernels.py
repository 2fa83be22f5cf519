"""The compiled unicycle path (regionform.engine.unicycle_kernels) against the numpy stepper
(regionform.robots.unicycle): the same scenario run with REGIONFORM_KERNEL=numpy and =numba.

The stage formulas are written in the numpy path's order, so positions, velocities, wheel
speeds and metrics agree bit for bit (asserted exactly): the compiled commands at the end of
a step (the outputs p' = lambda p'_cmd) and the compiled terms of V (eq. 22) included.
"""

from __future__ import annotations

import numpy as np
import pytest

import regionform
from regionform.engine import kernels
from regionform.engine.core import Engine
from regionform.errors import ParameterError
from regionform.scenario.core import load_scenario
from regionform.engine.unicycle_stepper import UnicycleCompiledStepper
from kernel_parity import divergence_messages, numpy_and_numba_engines

needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")

CASES = {
    "unicycle_ring": ("unicycle_ring", {"simulation.stop_time": 1.0}),
    "unicycle_tight": ("unicycle_tight", {"simulation.stop_time": 1.0}),
    # a turning, breathing ellipse: the carrier is the region's field w(p, t)
    "turning_region": ("unicycle_ring", {"simulation.stop_time": 1.0, "region": {
        "shape": "ellipse", "a": 2.0, "b": 1.2, "angle": 10.0,
        "rotation": {"kind": "rate", "rate": 30.0},
        "scale": {"kind": "sinusoid", "mean": 1.0, "amplitude": 0.2, "period": 2.0}}}),
    # a translating region without a compiled distance: measure() keeps Region.distance
    "still_ellipse": ("unicycle_ring", {"simulation.stop_time": 1.0, "region": {
        "shape": "ellipse", "a": 1.0, "b": 0.6, "angle": 0.0}}),
    # a translating crescent: measure()'s compiled distance of its arcs and crossings
    "still_crescent": ("unicycle_ring", {"simulation.stop_time": 1.0, "region": {
        "shape": "crescent", "r1": 0.8, "r2": 0.45, "offset": [0.5, 0.2]}}),
    # some robots take no part: the commands, metrics and wheel speeds of the active ones
    "some_inactive": ("unicycle_tight", {"simulation.stop_time": 1.0, "robots.inactive": [2, 9, 17]}),
}


def _engines(scenario, monkeypatch):
    return numpy_and_numba_engines(scenario, monkeypatch, compiled=UnicycleCompiledStepper)


@needs_numba
@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_unicycles_equal_the_numpy_stepper(case, monkeypatch):
    name, overrides = CASES[case]
    scenario = load_scenario(name, overrides=overrides)
    runs = {}
    for kernel in ("numpy", "numba"):
        monkeypatch.setenv(kernels.KERNEL_ENV, kernel)
        runs[kernel] = regionform.simulate(scenario, "engine")
    slow, fast = runs["numpy"], runs["numba"]
    assert slow.status == fast.status == "complete"
    np.testing.assert_array_equal(fast.positions, slow.positions)
    np.testing.assert_array_equal(fast.velocities, slow.velocities)
    for name in ("V", "max_violation", "min_spacing", "n_inside", "n_active"):
        np.testing.assert_array_equal(fast.metrics[name], slow.metrics[name], err_msg=name)
    assert np.max(np.abs(fast.positions[-1] - fast.positions[0])) > 1e-2  # they drove
    if case != "turning_region":  # robots start outside the region (its wide ellipse holds them all)
        assert np.max(fast.metrics["max_violation"]) > 0.0


@needs_numba
def test_wheel_speeds_and_stage_maxima_are_recorded_alike(monkeypatch):
    slow, fast = _engines(load_scenario("unicycle_tight"), monkeypatch)
    for engine in (slow, fast):
        for k in range(20):
            engine.advance(0.01 * k, 0.01)
    for name in ("q", "v", "theta_hat", "wheel_speeds", "stage_wheel_speeds"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
    assert fast.pairs.builds == slow.pairs.builds
    assert np.max(fast.stage_wheel_speeds[:, 0]) > 0.0


@needs_numba
def test_unicycle_divergence_is_reported_alike(monkeypatch):
    """max_speed below what the wheels reach: the guard stops both at the same step and robot."""
    scenario = load_scenario("unicycle_ring", overrides={"simulation.max_speed": 0.05})
    slow, fast = _engines(scenario, monkeypatch)
    errors = divergence_messages((slow, fast), 100)
    assert errors[0] == errors[1] and "exceeds max_speed" in errors[0]
    np.testing.assert_array_equal(fast.q, slow.q)
    np.testing.assert_array_equal(fast.v, slow.v)


def test_without_numba_the_unicycles_run_on_numpy_and_numba_is_refused(monkeypatch):
    from regionform.control.unicycle_control import UnicycleStepper

    monkeypatch.setattr(kernels, "AVAILABLE", False)
    scenario = load_scenario("unicycle_ring")
    monkeypatch.delenv(kernels.KERNEL_ENV, raising=False)
    assert type(Engine(scenario).stepper) is UnicycleStepper
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    with pytest.raises(ParameterError, match="numba was asked for, but numba is not installed"):
        Engine(scenario)


@needs_numba
def test_compiled_speed_limit_is_the_numpy_one():
    """The pair list's margin 1.5 |p'|_max h: the same float from both, so the same rebuilds."""
    from regionform.control.unicycle_control import speed_limit
    from regionform.engine import unicycle_kernels

    rng = np.random.default_rng(7)
    for n in (1, 2, 30, 257):
        theta = rng.uniform(0.01, 3.0, size=(n, 3))
        assert unicycle_kernels.speed_limit(theta) == speed_limit(theta)
    assert unicycle_kernels.speed_limit(np.empty((0, 3))) == speed_limit(np.empty((0, 3))) == 0.0
