"""System test of the paper's two simulations (Cheah, Hou and Slotine, sec. IV) on the engine.

Runs ``scenarios/ring.toml`` (20 s) and ``scenarios/crescent.toml`` (45 s) as shipped and
checks the paper's claims: the swarm converges (every robot within 2 cm of the region and
every pair at least r - 2 cm = 0.28 m apart, from some time to the end of the run), and V
(eq. 22) never rises by more than 1e-3 relative between output points.

Two convergence times are reported: the *first* time the test holds and the
*settled* time after which it holds to the end; the project's convergence time is the
settled one. The paper gives 7 s (ring) and 10 s (crescent) without saying which.
"""

from __future__ import annotations

import time as wallclock

import numpy as np
import pytest

from regionform.sim.master import simulate
from regionform.metrics import converged_mask, convergence_times, lyapunov_increase
from regionform.scenario.core import load_scenario

_RUNS: dict = {}


def _run(name):
    """One run per scenario per session (each is a few seconds to a minute)."""
    if name not in _RUNS:
        scenario = load_scenario(name)
        started = wallclock.perf_counter()
        result = simulate(scenario, "engine")
        _RUNS[name] = (scenario, result, wallclock.perf_counter() - started)
    return _RUNS[name]


def _report(name, scenario, result, wall):
    mask = converged_mask(result.metrics["max_violation"], result.metrics["min_spacing"], scenario.r,
                          scenario.region_tolerance, scenario.spacing_tolerance)
    first, settled = convergence_times(result.time, mask)
    # shown with -s / -rA: the numbers the report compares with the paper
    print(f"\n{name}: first {first} s, settled {settled} s, final max_violation "
          f"{result.metrics['max_violation'][-1]:.4f} m, final min_spacing {result.metrics['min_spacing'][-1]:.4f} m, "
          f"wall {wall:.1f} s")
    return first, settled


def _check_common(scenario, result):
    assert result.status == "complete", result.message
    assert result.time[-1] == pytest.approx(scenario.stop_time)
    V = result.metrics["V"]
    assert np.all(np.isfinite(V))
    _, relative_rise = lyapunov_increase(result.time, V)
    assert relative_rise < 1e-3
    assert V[-1] < 0.1 * V[0]
    assert result.metrics["min_spacing"][-1] >= 0.28
    assert np.all(result.metrics["n_active"] == scenario.n_robots)


def test_ring_converges_as_in_the_paper():
    scenario, result, wall = _run("ring")
    _check_common(scenario, result)
    first, settled = _report("ring", scenario, result, wall)
    assert settled is not None
    assert result.metrics["max_violation"][-1] <= 0.02
    assert result.summary()["converged"] is True
    assert result.summary()["convergence_time"] == settled
    # Same order as the paper's 7 s: the ring first passes the 2 cm test after a few
    # seconds and holds it for good once the path's bend is behind it.
    assert 2.0 <= first <= 10.0 and first <= settled <= 18.0


def test_crescent_keeps_spacing_and_v_falls():
    scenario, result, wall = _run("crescent")
    _check_common(scenario, result)
    _report("crescent", scenario, result, wall)
    violation = result.metrics["max_violation"]
    t = result.time
    assert violation[-1] < 0.1 and violation[-1] < 0.2 * violation[np.argmin(np.abs(t - 5.0))]


def test_crescent_converges():
    # Measured: first within the 2 cm test at ~30.5 s, for good from ~40.1 s (5 cm: from 26.0 s).
    # The paper's 10 s is not reproduced: 100 robots at 0.3 m barely fit the 7.07 m^2 crescent and
    # the last ones are squeezed slowly into its horns (see scenarios/crescent.toml).
    scenario, result, wall = _run("crescent")
    first, settled = _report("crescent", scenario, result, wall)
    assert settled is not None and 25.0 <= first <= settled <= 44.0
    assert result.metrics["max_violation"][-1] <= 0.02
    assert result.metrics["min_spacing"][-1] >= 0.28
