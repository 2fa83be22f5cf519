"""Several groups in one swarm (issue 8, item 2; regionform.control.groups, docs/groups.md).

Checked against second computations: the per-pair spacing force against the plain one and
against finite differences of its potential, a one-group scenario against the ungrouped engine
(bit for bit), two far-apart groups against two separate runs, V's change against the rate
derived in docs/groups.md, the crossing scenario's spacing against all-pairs distances, and the
FMU against the in-process engine.
"""

import copy
import itertools

import numpy as np
import pytest
from conftest import assert_fmu_equals_engine_and_replays
from hypothesis import given, settings
from hypothesis import strategies as st

from regionform.fmi import variables as fv
from regionform.control.controller import spacing_terms
from regionform.robots.robot_registry import make_model
from regionform.engine.core import Engine
from regionform.errors import ParameterError, RegionformError, ScenarioError
from regionform.control.groups import pair_spacing_terms, separation
from regionform.scenario.core import load_scenario, parse_scenario

CROSSING = "two_groups_crossing"


def _doc(**changes):
    """The crossing scenario's document (as validated) with top-level sections replaced."""
    doc = copy.deepcopy(load_scenario(CROSSING).raw)
    doc.update(changes)
    return doc


def _groups(*tables):
    return [dict(t) for t in tables]


G1 = {"name": "a", "count": 12, "region": {"shape": "circle", "radius": 1.0},
      "path": {"kind": "line", "start": [-2.5, 0.5], "velocity": [0.5, 0.0]}, "initial": {"kind": "grid"}}
G2 = {"name": "b", "count": 12, "region": {"shape": "circle", "radius": 1.0},
      "path": {"kind": "line", "start": [2.5, -0.5], "velocity": [-0.5, 0.0]}, "initial": {"kind": "grid"}}


# ----------------------------------------------------------------------------- scenario files

def test_crossing_scenario_loads_and_round_trips():
    sc = load_scenario(CROSSING)
    g = sc.groups
    assert g.names == ("eastbound", "westbound") and np.array_equal(np.bincount(g.group_of), [12, 12])
    assert (g.inter_r, g.inter_kij, tuple(g.r)) == (0.45, 100.0, (0.3, 0.3))
    assert sc.raw["groups"][1]["robots"] == "13-24" and sc.raw["controller"]["inter_group_r"] == 0.45
    # each group starts on its own path's start, and the top-level region/path default to group 1's
    np.testing.assert_allclose(sc.initial_positions[g.group_of == 1].mean(axis=0), [2.5, -0.5])
    assert sc.raw["path"] == sc.raw["groups"][0]["path"]
    again = parse_scenario(copy.deepcopy(sc.raw))
    assert again.raw == sc.raw and np.array_equal(again.initial_positions, sc.initial_positions)
    assert load_scenario("ring").groups is None and "inter_group_r" not in load_scenario("ring").raw["controller"]


def test_membership_by_list_and_range_and_per_group_gains():
    a = {**G1, "robots": "1-10"}
    b = {**G2, "robots": [11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24],
         "region": {"shape": "ellipse", "a": 1.3, "b": 0.8},
         "controller": {"r": 0.35, "kij": 40.0, "kp": 5.0, "gamma": 2.0, "kl": 2.0, "Ks": [4.0, 6.0]}}
    del a["count"], b["count"]
    g = parse_scenario(_doc(groups=[a, b])).groups
    assert np.array_equal(np.bincount(g.group_of), [10, 14])
    assert tuple(g.r) == (0.3, 0.35) and tuple(g.kij) == (25.0, 40.0) and tuple(g.kp) == (10.0, 5.0)
    assert np.array_equal(g.Ks, [[10.0, 10.0], [4.0, 6.0]]) and np.array_equal(g.kl, [[1.0], [2.0]])


@pytest.mark.parametrize("change, key", [
    ({"groups": [{**G1, "count": 11}, G2]}, "groups[2].count"),
    ({"groups": [{**G1, "robots": "1-12", "count": 12}, G2]}, "groups[1].count"),
    ({"groups": [{**{k: v for k, v in G1.items() if k != "count"}, "robots": "1-13"},
                 {**{k: v for k, v in G2.items() if k != "count"}, "robots": "13-24"}]}, "groups[2].robots"),
    ({"groups": [{**{k: v for k, v in G1.items() if k != "count"}, "robots": "1-11"},
                 {**{k: v for k, v in G2.items() if k != "count"}, "robots": "13-24"}]}, "groups"),
    ({"groups": [{**G1, "region": {"shape": "circle", "radius": -1.0}}, G2]}, "groups[1].region.radius"),
    ({"groups": [G1, {**G2, "path": {"kind": "lin"}}]}, "groups[2].path.kind"),
    ({"groups": [G1, {**G2, "controler": {}}]}, "groups[2].controler"),
    ({"groups": [G1, {**G2, "controller": {"kp": 20.0}}]}, "groups[2].controller.gamma"),
    ({"groups": [G1, {**G2, "controller": {"r": 0.7}}]}, "controller.rN"),
    ({"groups": [G1, {**G2, "name": "a"}]}, "groups[2].name"),
    ({"groups": [G1, {**G2, "initial": {"kind": "grid", "spacing": -1.0}}]}, "groups[2].initial.spacing"),
    ({"groups": [G1, {**G2, "region": {"shape": "circle", "radius": 1.0, "rotation": {"kind": "rate", "rate": 1}}}]},
     "groups[2].region.rotation"),
    ({"groups": []}, "groups"),
])
def test_bad_groups_name_the_key(change, key):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_doc(**change))
    assert info.value.key == key, str(info.value)


def test_did_you_mean_and_inter_group_keys_need_groups():
    with pytest.raises(ScenarioError, match="did you mean 'region'"):
        parse_scenario(_doc(groups=[G1, {**G2, "regoin": {}}]))
    with pytest.raises(ScenarioError) as info:
        load_scenario("ring", overrides={"controller.inter_group_r": 0.4})
    assert info.value.key == "controller.inter_group_r"


# ----------------------------------------------------------------------------- the controller

@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 12))
def test_per_pair_spacing_matches_the_plain_force_and_its_potential(seed, n):
    rng = np.random.default_rng(seed)
    pos, vel = rng.uniform(-0.5, 0.5, (n, 2)), rng.normal(size=(n, 2))
    pi, pj = (a.astype(np.intp) for a in np.triu_indices(n, 1))
    # uniform constants: exactly the ungrouped force (eqs. 9, 13, 33-34)
    plain = spacing_terms(pos, vel, pi, pj, 0.3, 25.0, n)
    same = pair_spacing_terms(pos, vel, pi, pj, np.full(len(pi), 0.3), np.full(len(pi), 25.0), n)
    for a, b in zip(plain, same):
        np.testing.assert_array_equal(a, b)
    # per-pair constants: drho_i = d/dx_i of P = 1/2 sum_pairs k_ij max(0, r_ij^2 - |dx|^2)^2,
    # and drho' = d/dt drho along x' = vel
    r, k = rng.uniform(0.2, 0.6, len(pi)), rng.uniform(5.0, 50.0, len(pi))

    def potential(x):
        dx = x[pi] - x[pj]
        return 0.5 * np.sum(k * np.maximum(r * r - np.einsum("pk,pk->p", dx, dx), 0.0) ** 2)

    drho, drho_dot = pair_spacing_terms(pos, vel, pi, pj, r, k, n)
    h = 1e-6
    grad = np.zeros_like(pos)
    for i, c in itertools.product(range(n), range(2)):  # finite differences, a test-only loop
        e = np.zeros_like(pos)
        e[i, c] = h
        grad[i, c] = (potential(pos + e) - potential(pos - e)) / (2 * h)
    np.testing.assert_allclose(drho, grad, rtol=1e-5, atol=1e-6)
    ahead = pair_spacing_terms(pos + h * vel, vel, pi, pj, r, k, n)[0]
    behind = pair_spacing_terms(pos - h * vel, vel, pi, pj, r, k, n)[0]
    np.testing.assert_allclose(drho_dot, (ahead - behind) / (2 * h), rtol=1e-4, atol=1e-4)
    assert np.allclose(drho.sum(axis=0), 0.0, atol=1e-9)  # opposite and equal (eq. 11)


def _run(scenario, stop, h=0.01):
    engine = Engine(scenario)
    for k in range(round(stop / h)):
        engine.advance(k * h, h)
    return engine


def test_one_group_is_the_ungrouped_swarm_bit_for_bit(monkeypatch):
    monkeypatch.setenv("REGIONFORM_KERNEL", "numpy")
    plain = load_scenario("ring", overrides={"robots.count": 16, "simulation.stop_time": 0.3})
    doc = copy.deepcopy(plain.raw)
    doc["groups"] = [{"name": "all", "robots": "1-16", "region": doc["region"], "path": doc["path"]}]
    grouped = parse_scenario(doc)
    a, b = _run(plain, 0.3), _run(grouped, 0.3)
    for key in ("q", "v", "theta_hat"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    ma, mb = a.measure(), b.measure()
    assert mb.pop("inter_group_rate") == 0.0 and ma == mb
    assert not np.array_equal(a.q, plain.initial_positions)


def test_groups_far_apart_are_two_independent_swarms(monkeypatch):
    monkeypatch.setenv("REGIONFORM_KERNEL", "numpy")
    base = dict(G1, count=6, initial={"kind": "grid", "spacing": 0.35})
    far = dict(G2, count=6, initial={"kind": "grid", "spacing": 0.35},
               path={"kind": "line", "start": [40.0, -0.5], "velocity": [-0.5, 0.0]},
               controller={"Ks": 6.0, "alpha": 2.0, "r": 0.35})
    both = parse_scenario(_doc(robots={"count": 12}, groups=[base, far]))
    alone = [parse_scenario(_doc(robots={"count": 6}, groups=[dict(g, count=6)])) for g in (base, far)]
    e_both, e_alone = _run(both, 0.5), [_run(s, 0.5) for s in alone]
    for g, engine in enumerate(e_alone):
        rows = both.groups.group_of == g
        np.testing.assert_allclose(e_both.q[rows], engine.q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(e_both.theta_hat[rows], engine.theta_hat, rtol=0, atol=1e-12)
    v_sum = sum(e.measure()["V"] for e in e_alone)
    assert e_both.measure()["V"] == pytest.approx(v_sum, rel=1e-12)


def test_groups_run_compiled_and_refuse_an_external_reference(monkeypatch):
    from regionform.engine import kernels

    monkeypatch.delenv("REGIONFORM_KERNEL", raising=False)
    engine = Engine(load_scenario(CROSSING))
    # the compiled groups path when numba is there (its numbers: test_frame_kernels.py)
    assert engine.kernel_name == ("numba" if kernels.AVAILABLE else "numpy")
    with pytest.raises(RegionformError, match="groups"):
        engine.set_external_reference(True, [0, 0], [0, 0], [0, 0])
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    monkeypatch.setenv("REGIONFORM_KERNEL", "numba")
    with pytest.raises(ParameterError, match="numba is not installed"):
        Engine(load_scenario(CROSSING))


# ----------------------------------------------------------------------------- the crossing

def _exact_rate(engine):
    """dV/dt from docs/groups.md: -sum s^T(Ks + D)s - sum kp_i |alpha_i dxi + gamma_i drho|^2 + E."""
    q, v, th, theta = engine.active_state()
    engine.pairs.update(q[:, :2], np.arange(len(q)))
    d = engine.details(engine.time, q, v, th, theta)
    g = d["gains"]
    s = d["s"]
    dissipation = np.sum(g.Ks * s * s) + np.sum(engine.model.dissipation(q, v, s, theta))
    forces = np.sum(g.kp * (g.alpha * d["dxi"] + g.gamma * d["drho"]) ** 2)
    return -dissipation - forces


@pytest.fixture(scope="module")
def crossing():
    """The shipped scenario, run to its end on the engine: positions, V, E and dV/dt per output."""
    sc = load_scenario(CROSSING)
    engine, h = Engine(sc), sc.output_interval
    n = round((sc.stop_time - sc.start_time) / h)
    positions, V, E, rate = [], [], [], []
    for k in range(n + 1):
        m = engine.measure()
        positions.append(engine.q.copy()), V.append(m["V"]), E.append(m["inter_group_rate"])
        rate.append(_exact_rate(engine) + m["inter_group_rate"])
        last = m
        if k < n:
            engine.advance(k * h, h)
    return sc, np.array(positions), np.array(V), np.array(E), np.array(rate), last, h


def test_crossing_groups_end_in_their_regions_and_keep_their_distances(crossing):
    sc, positions, _, _, _, last, _ = crossing
    g = sc.groups
    assert last["n_inside"] == sc.n_robots and last["max_violation"] <= sc.region_tolerance
    for k, (region, path) in enumerate(zip(g.regions, g.paths)):  # independent of measure(): contains()
        assert region.contains(positions[-1][g.group_of == k], path(sc.stop_time)[0]).all()
    spacing = np.array([separation(p, g.group_of) for p in positions])
    assert spacing[:, 1].min() >= g.inter_r - 0.02, spacing[:, 1].min()
    assert spacing[:, 0].min() >= g.r.min() - 0.02, spacing[:, 0].min()
    assert spacing[:, 1].min() < g.inter_r  # the groups did meet: inter-group pairs were in conflict
    # the paths really cross: group 1 starts west of group 2 and ends east of it
    ends = [positions[[0, -1]][:, g.group_of == k, 0].mean(axis=1) for k in range(2)]
    assert ends[0][0] < ends[1][0] - 4 and ends[0][1] > ends[1][1] + 4


def test_v_rises_only_by_the_inter_group_term(crossing):
    """Between output points V's change is the integral of the derived rate; V rises by no more
    than the integral of max(0, E), and where no inter-group pair is in conflict (E = 0 on both
    ends) it does not rise at all (eq. 30). Margin 1e-3 V as in the other V tests (RK4 is first
    order across constraint switches)."""
    _, _, V, E, rate, _, h = crossing
    trapz = lambda y: 0.5 * h * (y[1:] + y[:-1])  # noqa: E731
    rise, margin = np.diff(V), 1e-3 * V[:-1]
    assert np.all(rise <= trapz(np.maximum(E, 0.0)) + margin), np.max(rise - trapz(np.maximum(E, 0.0)))
    quiet = (E[1:] == 0.0) & (E[:-1] == 0.0)
    assert quiet.sum() > 0.5 * len(quiet) and np.all(rise[quiet] <= margin[quiet])
    err = np.abs(rise - trapz(rate))[5:]  # the derivation: dV/dt is exactly these terms
    assert err.max() < 1e-3 * V.max(), err.max()
    assert np.abs(E).max() > 0.0  # the crossing does switch the term on
    assert V[-1] < V[0]


# ----------------------------------------------------------------------------- the FMU

def _nine():
    return parse_scenario(_doc(
        robots={"count": 9}, simulation={"stop_time": 1.0, "step": 1e-3},
        groups=[dict(G1, count=5, path={"kind": "line", "start": [-0.9, 0.3], "velocity": [0.5, 0.0]}),
                dict(G2, count=4, path={"kind": "line", "start": [0.9, -0.3], "velocity": [-0.5, 0.0]},
                     region={"shape": "ellipse", "a": 1.2, "b": 0.8}, controller={"r": 0.32, "Ks": 8.0})]))


def test_fmu_parameters_round_trip():
    sc = _nine()
    values = fv.parameters_from_scenario(sc)
    variables = fv.fmu_variables(sc.n_robots, sc.model, groups=True)
    assert set(values) <= {v.name for v in variables}
    defaults = {v.name: v.start for v in variables if v.start is not None}
    doc = fv.document_from_parameters({**defaults, **values}, 9, make_model("point_mass"), start_time=0.0,
                                      stop_time=1.0)
    again = parse_scenario(doc).groups
    for key in ("group_of", "Ks", "kp", "kij", "alpha", "gamma", "r", "kl", "adaptation_gain"):
        assert np.array_equal(getattr(again, key), getattr(sc.groups, key)), key
    assert (again.inter_r, again.inter_kij) == (sc.groups.inter_r, sc.groups.inter_kij)
    assert [p.params for p in again.paths] == [p.params for p in sc.groups.paths]
    assert not any("group" in name for name in fv.parameters_from_scenario(load_scenario("ring")))
    with pytest.raises(RegionformError, match=r"robot\[2\].group"):
        fv.document_from_parameters({**defaults, **values, "robot[2].group": 3}, 9, make_model("point_mass"),
                                    start_time=0.0, stop_time=1.0)


@pytest.fixture(scope="module")
def fmu9_groups(fmu_folder):
    from regionform.fmi.fmu_build import build_fmu

    return build_fmu(9, fmu_folder / "groups", groups=True)


def test_fmu_equals_the_engine_and_replays_bit_identically(fmu9_groups, open_slave):
    sc = _nine()
    assert_fmu_equals_engine_and_replays(open_slave(fmu9_groups), sc)


def test_group_parameters_exist_only_in_fmus_built_with_groups(fmu9, fmu9_groups):
    from fmpy import read_model_description

    plain = {v.name for v in read_model_description(str(fmu9)).modelVariables}
    grouped = {v.name for v in read_model_description(str(fmu9_groups)).modelVariables}
    extra = grouped - plain
    assert "groups.count" in extra and "robot[9].group" in extra and "group[4].controller.kp" in extra
    assert not any("group" in name for name in plain) and plain < grouped
