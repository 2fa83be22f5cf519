"""Tests of regionform.engine.core: energy balance (eq. 30), agreement with the naive all-pairs
baseline, independence of r_N and of the Verlet skin, heterogeneous swarms, robots joining
and leaving, and the divergence guard.

The sharpest test is the energy balance: along a run, V (eq. 22) must fall by exactly
int sum_i [s_i^T (K_s + D_i) s_i + k_p |alpha dxi_i + gamma drho_i|^2] dt (eq. 30); every sign
and factor of eqs. 8-20 and of the adaptation law shows up in it. The dissipation is
recomputed here from the engine's state with all pairs (no neighbour list).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import simpson

from regionform.engine import kernels
from regionform.engine.core import Engine
from regionform.errors import DivergenceError, RegionformError
from regionform.sim.master import simulate
from regionform.metrics import lyapunov_increase
from regionform.scenario.core import load_scenario, parse_scenario

_NAIVE_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "naive.py"

# The engine advances point-mass swarms in compiled numba code when it can, else in numpy;
# both paths must pass the same tests.
KERNELS = ["numpy"] + (["numba"] if kernels.AVAILABLE else [])


@pytest.fixture(params=KERNELS)
def kernel(request, monkeypatch):
    monkeypatch.setenv(kernels.KERNEL_ENV, request.param)
    return request.param


def _load_naive():
    # benchmarks/ is a folder of scripts, not a package: load the file itself.
    spec = importlib.util.spec_from_file_location("naive_baseline_for_engine_tests", _NAIVE_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _scenario(*, count=36, spacing=0.35, center=(0.0, 0.0), robots=None, controller=None, stop_time=1.0,
              region=None, positions=None, events=None, simulation=None):
    """A paper-ring scenario (sec. IV-A gains) with the pieces a test needs changed."""
    initial = ({"kind": "list", "positions": np.asarray(positions, float).tolist()} if positions is not None
               else {"kind": "grid", "spacing": spacing, "center": list(center)})
    document = {
        "simulation": {"stop_time": stop_time, "step": 1e-3, "output_interval": 0.01, **(simulation or {})},
        "robots": {"count": count, "initial": initial, **(robots or {})},
        "controller": {"Ks": 10.0, "kp": 10.0, "kij": 25.0, "kl": 1.0, "r": 0.3, "rN": 0.5,
                       "theta_hat0": [0.5, 0.0], **(controller or {})},
        "region": region or {"shape": "ring", "r1": 0.8, "r2": 1.7},
        "path": {"kind": "paper"},
    }
    if events is not None:
        document["events"] = events
    return parse_scenario(document, source="<test>")


# ----------------------------------------------------------------------------- eq. 30

def _dissipation(engine) -> float:
    """sum_i s_i^T (K_s + D_i(q, q')) s_i + k_p |alpha dxi_i + gamma drho_i|^2 over active robots,
    from the engine's state: eqs. 8, 13 with all pairs, eq. 14, 16, D from the model's matrix."""
    sc, m = engine.scenario, np.flatnonzero(engine.active)
    q, v, theta = engine.q[m], engine.v[m], engine.theta[m]
    pos = q[:, :2]
    xo, vo, _ = engine.reference(engine.time)
    f, grad, _ = sc.region.evaluate(pos, xo)
    dxi = np.einsum("nm,nmk->nk", sc.kl * np.maximum(f, 0.0), grad)
    diff = pos[:, None, :] - pos[None, :, :]
    g = sc.r**2 - np.sum(diff * diff, axis=-1)
    np.fill_diagonal(g, 0.0)
    drho = np.einsum("ij,ijk->ik", sc.kij * np.maximum(g, 0.0), -2.0 * diff)
    combined = sc.alpha * dxi + sc.gamma * drho
    xr_dot = np.zeros_like(v)
    xr_dot[:, :2] = vo - combined
    s = v - xr_dot
    damping = np.einsum("nk,nkl,nl->", s, sc.model.damping_matrix(q, v, theta), s)
    return float(np.sum(sc.Ks * s * s) + damping + sc.kp * np.sum(combined * combined))


def _energy_balance(scenario, duration):
    """(V(0) - V(T), integral of the dissipation, V(0)), sampled at every RK4 step."""
    engine = Engine(scenario)
    h = scenario.step
    V, P = [engine.measure()["V"]], [_dissipation(engine)]
    for _ in range(round(duration / h)):
        engine.advance(engine.time, h)
        V.append(engine.measure()["V"])
        P.append(_dissipation(engine))
    V, P = np.array(V), np.array(P)
    assert np.all(np.isfinite(V))
    # Simpson's rule: the dissipation is smooth between switching points, so the quadrature
    # error stays far below what a wrong term in the control law leaves behind
    return V[0] - V[-1], float(simpson(P, dx=h)), V[0]


_RNG = np.random.default_rng(2024)
_BALANCE_CASES = {
    "paper_ring": dict(),
    # per-robot masses and dampings: every robot has its own theta and its own estimate error
    "heterogeneous": dict(robots={"mass": _RNG.uniform(0.5, 2.0, 36).tolist(),
                                  "damping": _RNG.uniform(0.0, 1.5, 36).tolist()}),
    # known parameters, no adaptation: the estimate term of V is constant
    "no_adaptation": dict(controller={"adapt": False, "theta_hat0": "true"}),
    # a crescent: two objectives with different centres
    "crescent": dict(region={"shape": "crescent", "r1": 1.8, "r2": 1.1, "offset": [-0.8, -0.8]},
                     controller={"Ks": 5.0, "kp": 5.0, "kij": 50.0}),
}
# Fossen's vessel: dof 3, M(q) turning with the heading, C != 0, D(q') nonlinear, on both
# paths (the compiled one is regionform.engine.vessel_kernels). Its estimate term (the masses are tens of kg) dominates V(0), hence
# the balance is judged against the energy that moved, not against V(0).
_VESSEL = dict(robots={"model": "vessel", "heading": 30.0},
               controller={"Ks": [10.0, 10.0, 5.0], "theta_hat0": [13, 17, 1.4, 0.4, 0.4, 1, 0.7, 18, 0.4]})


def _check_balance(scenario):
    """V(0) - V(T) = int_0^T dissipation dt over 0.2 s at step 1e-3. Measured: mismatch at most
    1.3e-5 of the energy dissipated for the correct engine (quadrature and RK4 error at the
    switching points); a sign flip in eqs. 15, 19, 20 or 31-34, or a dropped term of them,
    leaves far more."""
    dropped, dissipated, V0 = _energy_balance(scenario, 0.2)
    assert dropped > 0.005 * V0  # the run does something: the grid starts far from the ring
    assert abs(dropped - dissipated) < 2e-4 * dropped, (dropped, dissipated, V0)


@pytest.mark.parametrize("case", sorted(_BALANCE_CASES))
def test_energy_balance_eq_30(case, kernel):
    scenario = _scenario(**_BALANCE_CASES[case])
    assert Engine(scenario).kernel_name == kernel
    _check_balance(scenario)


def test_energy_balance_eq_30_vessel(kernel):
    scenario = _scenario(**_VESSEL)
    assert scenario.model.dof == 3 and Engine(scenario).kernel_name == kernel
    _check_balance(scenario)


# ----------------------------------------------------------------------------- engine vs naive

@pytest.fixture(scope="module")
def naive_ring():
    """The baseline's paper ring, 100 robots, 0.5 s (computed once: it is the slow part)."""
    naive = _load_naive()
    start = naive.paper_ring_grid(100)
    return start, naive.simulate_naive(start, stop_time=0.5, step=1e-3, output_interval=0.01)


def test_engine_matches_the_naive_all_pairs_baseline_on_the_paper_ring(kernel, naive_ring):
    start, expected = naive_ring
    ring = load_scenario("ring")
    # the scenario file's grid is the paper grid of the baseline, robot for robot
    np.testing.assert_array_equal(ring.initial_positions, start)
    scenario = load_scenario("ring", overrides={"simulation.stop_time": 0.5})
    assert Engine(scenario).kernel_name == kernel
    result = simulate(scenario, "engine")
    np.testing.assert_allclose(result.time, expected["time"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.positions, expected["positions"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.velocities, expected["velocities"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.metrics["V"], expected["V"], rtol=1e-9, atol=0)
    assert np.abs(result.positions[-1] - start).max() > 0.1  # the robots did move


# ----------------------------------------------------------------------------- r_N and the Verlet skin

def _run(scenario, duration, skin=None):
    engine = Engine(scenario, skin=skin)
    positions = []
    for _ in range(round(duration / 0.05)):
        engine.advance(engine.time, 0.05)
        positions.append(engine.q.copy())
    return engine, np.array(positions)


def test_results_do_not_depend_on_the_neighbourhood_radius(kernel):
    # max(0, g_ij) = 0 whenever |x_i - x_j| >= r, and r_N > r: a neighbour between r and r_N
    # adds no force and no V, so r_N only bounds whom a robot must ask. The close pairs
    # are summed in the same sorted (i, j) order whatever else the list holds, so the positions
    # come out identical, not just close.
    base = load_scenario("ring")
    wide = load_scenario("ring", overrides={"controller.rN": 0.9})
    engine_base, x_base = _run(base, 0.3)
    engine_wide, x_wide = _run(wide, 0.3)
    assert len(engine_wide.pairs.i) > 2 * len(engine_base.pairs.i)  # the lists really differ
    np.testing.assert_allclose(x_wide, x_base, rtol=0, atol=1e-12)
    assert engine_wide.measure()["V"] == pytest.approx(engine_base.measure()["V"], rel=1e-12)


def test_results_do_not_depend_on_the_verlet_skin(kernel):
    scenario = load_scenario("ring")
    runs = {skin: _run(scenario, 0.3, skin=skin) for skin in (0.0, None, 1.0)}
    builds = {skin: engine.pairs.builds for skin, (engine, _) in runs.items()}
    assert len(set(builds.values())) == 3, builds  # three different rebuild schedules
    reference_engine, reference = runs[None]
    for skin, (engine, positions) in runs.items():
        np.testing.assert_array_equal(positions, reference, err_msg=f"skin {skin}")
        np.testing.assert_array_equal(engine.v, reference_engine.v)
        np.testing.assert_array_equal(engine.theta_hat, reference_engine.theta_hat)


# ----------------------------------------------------------------------------- heterogeneous swarm

def test_swarm_with_per_robot_masses_runs_and_v_does_not_rise():
    masses = np.random.default_rng(11).uniform(0.5, 2.5, 100)
    scenario = load_scenario("ring", overrides={"simulation.stop_time": 1.5, "robots.mass": masses.tolist()})
    np.testing.assert_array_equal(scenario.theta[:, 0], masses)
    result = simulate(scenario, "engine")
    assert result.status == "complete"
    V = result.metrics["V"]
    _, relative_rise = lyapunov_increase(result.time, V)
    assert relative_rise < 1e-3
    assert V[-1] < 0.5 * V[0]
    uniform = simulate(load_scenario("ring", overrides={"simulation.stop_time": 0.2}), "engine")
    assert np.abs(uniform.positions[-1] - result.positions[20]).max() > 1e-3  # the masses matter


# ----------------------------------------------------------------------------- joining and leaving

def _with_ghosts():
    """20 active robots on a grid plus two inactive ones: robot 21 almost on top of robot 1
    (1 cm), robot 22 ten metres outside the region. Also the same swarm without the ghosts."""
    grid = _scenario(count=20).initial_positions
    ghosts = np.array([grid[0] + [0.01, 0.0], [10.0, 10.0]])
    with_ghosts = _scenario(count=22, positions=np.vstack([grid, ghosts]), robots={"inactive": [21, 22]})
    alone = _scenario(count=20, positions=grid)
    return with_ghosts, alone


def test_inactive_robots_are_frozen_and_exert_no_force(kernel):
    with_ghosts, alone = _with_ghosts()
    a, b = Engine(with_ghosts), Engine(alone)
    before = a.q[20:].copy(), a.v[20:].copy(), a.theta_hat[20:].copy()
    for _ in range(6):
        a.advance(a.time, 0.05)
        b.advance(b.time, 0.05)
    np.testing.assert_array_equal(a.q[20:], before[0])
    np.testing.assert_array_equal(a.v[20:], before[1])
    np.testing.assert_array_equal(a.theta_hat[20:], before[2])
    # robot 21 sits 1 cm from robot 1 (g = r^2 - 1e-4 > 0 if it counted): it must change nothing
    np.testing.assert_array_equal(a.q[:20], b.q)
    np.testing.assert_array_equal(a.v[:20], b.v)
    assert not np.isin([20, 21], np.concatenate([a.pairs.i, a.pairs.j])).any()


def test_metrics_count_only_active_robots(kernel):
    with_ghosts, alone = _with_ghosts()
    a, b = Engine(with_ghosts).measure(), Engine(alone).measure()
    assert a["n_active"] == 20
    # the ghost 1 cm from robot 1 would make min_spacing 0.01, the far one max_violation ~ 12 m
    for key in ("V", "max_violation", "min_spacing", "n_inside", "n_active"):
        assert a[key] == b[key], key
    assert a["min_spacing"] > 0.3 and a["max_violation"] < 2.0


def test_joining_robot_starts_at_rest_at_its_entry_position_and_leaving_robot_freezes(kernel):
    with_ghosts, _ = _with_ghosts()
    engine = Engine(with_ghosts)
    engine.advance(0.0, 0.2)
    moving = engine.v[:20].copy()
    assert np.abs(moving).max() > 0.1
    active = engine.active.copy()
    active[21] = True  # robot 22 joins next to the ring ...
    active[4] = False  # ... and robot 5 leaves
    entry = np.full((22, 2), np.nan)  # only the joining robot's row is read
    entry[21] = [0.1, 1.9]
    engine.v[21] = 5.0  # a stale velocity must not survive the join
    engine.apply_inputs(active, entry)
    np.testing.assert_array_equal(engine.q[21], [0.1, 1.9])
    np.testing.assert_array_equal(engine.v[21], [0.0, 0.0])
    np.testing.assert_array_equal(engine.v[4], [0.0, 0.0])  # the leaver is at rest ...
    stayed = np.arange(20) != 4
    np.testing.assert_array_equal(engine.v[:20][stayed], moving[stayed])  # ... nobody else is touched
    left = engine.q[4].copy(), engine.v[4].copy()
    assert engine.measure()["n_active"] == 20
    engine.advance(engine.time, 0.1)
    assert np.abs(engine.q[21] - [0.1, 1.9]).max() > 1e-3  # the newcomer moves ...
    np.testing.assert_array_equal(engine.q[4], left[0])  # ... the leaver does not
    np.testing.assert_array_equal(engine.v[4], left[1])
    np.testing.assert_array_equal(engine.q[20], with_ghosts.initial_positions[20])  # still inactive


def test_join_leave_scenario_keeps_numbering_and_v_falls_between_events():
    # The file's events are at 4 s (robots 91-100 join) and 8 s (robots 1-15 leave); 9 s covers both.
    scenario = load_scenario("join_leave", overrides={"simulation.stop_time": 9.0})
    join, leave = scenario.events
    result = simulate(scenario, "engine")
    assert result.status == "complete"
    t, tol = result.time, 1e-9
    # The row at an event time itself may show the state before or after the event (the
    # master's co-simulation order decides); every other row is unambiguous.
    before_join, after_join = t < join.time - tol, t > join.time + tol
    before_leave, after_leave = t < leave.time - tol, t > leave.time + tol
    n_active = result.metrics["n_active"]
    assert set(n_active[before_join]) == {90}
    assert set(n_active[after_join & before_leave]) == {100}
    assert set(n_active[after_leave]) == {85}
    # the robots by number: joiners inactive and untouched, then moving off from their entry points
    assert not result.active[before_join, 90:].any() and result.active[after_join, 90:].all()
    np.testing.assert_array_equal(result.positions[before_join, 90:],
                                  np.broadcast_to(scenario.initial_positions[90:], (before_join.sum(), 10, 2)))
    first_in = int(np.argmax(result.active[:, 90:].all(axis=1)))
    assert t[first_in] - join.time <= scenario.output_interval + tol
    assert np.abs(result.positions[first_in, 90:] - join.join_positions).max() < 0.02  # at most one interval on
    # leavers: active until the event, then frozen where they were
    assert result.active[before_leave, :15].all() and not result.active[after_leave, :15].any()
    first_out = int(np.argmax(~result.active[:, :15].any(axis=1)))
    np.testing.assert_array_equal(result.positions[first_out:, :15],
                                  np.broadcast_to(result.positions[first_out, :15], (len(t) - first_out, 15, 2)))
    np.testing.assert_array_equal(result.velocities[first_out:, :15],
                                  np.broadcast_to(result.velocities[first_out, :15], (len(t) - first_out, 15, 2)))
    assert np.abs(result.positions[-1, 15:] - result.positions[first_out, 15:]).max() > 0.1  # the rest go on
    _, relative_rise = lyapunov_increase(t, result.metrics["V"], breaks=[e.time for e in scenario.events])
    assert relative_rise < 1e-3
    assert np.all(np.isfinite(result.metrics["V"]))


# ----------------------------------------------------------------------------- divergence guard

def _far_start():
    """The paper ring with one robot 20 m from the region (measured: 5 m already blows up with
    adaptation on); the scenario warns about the demand but loads."""
    grid = _scenario(count=9).initial_positions.copy()
    grid[4] = [20.0, 0.0]
    return _scenario(count=9, positions=grid, controller={"adapt": True})


def test_far_start_raises_divergence_error_naming_time_and_robot(kernel):
    scenario = _far_start()
    assert scenario.warnings  # the loader flags the huge demand
    engine = Engine(scenario)
    with pytest.raises(DivergenceError) as caught:
        engine.advance(0.0, 0.5)
    error = caught.value
    assert error.robot == 5
    assert 0.0 < error.time <= 0.5
    assert "robot 5" in str(error) and f"t = {error.time:.6g} s" in str(error)
    state = engine.get_state()
    for key in ("q", "v", "theta_hat"):
        assert np.all(np.isfinite(state[key])), key
    assert np.all(np.isfinite(list(engine.measure().values())))


def test_simulate_reports_a_diverged_run_as_incomplete_without_nan(kernel):
    result = simulate(_far_start(), "engine")
    assert result.status == "incomplete"
    assert "diverged" in result.message and "robot 5" in result.message
    assert result.time[-1] < result.scenario.stop_time
    assert len(result.time) >= 1
    assert np.all(np.isfinite(result.table()))
    summary = result.summary()
    assert summary["converged"] is False and summary["status"] == "incomplete"


def test_rk4_step_counts_follow_the_step_and_refuse_too_many(monkeypatch):
    """Each communication step runs ceil(interval / step) RK4 steps (within the tolerance) of
    the engine's step as it is now, however often a length recurs; one needing more than
    MAX_SUBSTEPS is refused every time, before any step."""
    engine = Engine(load_scenario("ring", overrides={"simulation.stop_time": 1.0}))
    counts = []
    original = engine.stepper.advance
    monkeypatch.setattr(engine.stepper, "advance", lambda e, t, h, n: (counts.append((h, n)), original(e, t, h, n)))
    for _ in range(2):
        with pytest.raises(RegionformError, match="at most"):
            engine.advance(0.0, 1e300)
    assert counts == [] and engine.time == 0.0
    engine.advance(0.0, 0.010000000000000009)  # fmpy's 0.01
    engine.advance(engine.time, 0.01)
    engine.step = 5e-4
    engine.advance(engine.time, 0.01)
    engine.step = 1e-3
    engine.advance(engine.time, 0.01)
    assert [n for _, n in counts] == [10, 10, 20, 10]
    assert counts[2][0] == 0.01 / 20
