"""Tests of the scenario loader (regionform/scenario/core.py) and the shipped scenarios/ files."""

from __future__ import annotations

import copy
import json
import math
import re
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from regionform.errors import ScenarioError
from regionform.scenario.overrides import lookup
from regionform.scenario.core import (Event, Scenario, apply_overrides, list_scenarios, load_scenario,
                                 parse_scenario, read_toml_file, scenario_path)

REPO = Path(__file__).resolve().parent.parent
SCENARIO_FILES = sorted((REPO / "scenarios").glob("*.toml"))
RING = REPO / "scenarios" / "ring.toml"
ARRAYS = ("theta", "initial_positions", "initial_velocities", "initially_active", "Ks", "kl",
          "adaptation_gain", "theta_hat0")


# ----------------------------------------------------------------------------- helpers

def to_toml(document: dict) -> str:
    """A tiny TOML writer (scalars, arrays, inline tables, [section]s, [[events]])."""
    def key(k):
        return k if re.fullmatch(r"[A-Za-z0-9_-]+", str(k)) else json.dumps(str(k))

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{key(k)} = {value(x)}" for k, x in v.items()) + " }"
        return "[" + ", ".join(value(x) for x in v) + "]"

    plain = {k: v for k, v in document.items() if not isinstance(v, dict)
             and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
    lines = [f"{key(k)} = {value(v)}" for k, v in plain.items()]
    for k, v in document.items():
        if isinstance(v, dict):
            lines += [f"[{key(k)}]"] + [f"{key(a)} = {value(b)}" for a, b in v.items()]
        elif k not in plain:
            for table in v:
                lines += [f"[[{key(k)}]]"] + [f"{key(a)} = {value(b)}" for a, b in table.items()]
    return "\n".join(lines) + "\n"


def ring_document() -> dict:
    return tomllib.loads(RING.read_text())


def set_key(document: dict, dotted: str, new) -> dict:
    """A copy with ``dotted`` set (``new is DELETE`` removes it); ``events[1].time`` style too."""
    doc = copy.deepcopy(document)
    *parents, last = re.split(r"\.", dotted)
    table = doc
    for part in parents:
        m = re.fullmatch(r"(\w+)\[(\d+)\]", part)
        table = table[m.group(1)][int(m.group(2)) - 1] if m else table.setdefault(part, {})
    if new is DELETE:
        del table[last]
    else:
        table[last] = new
    return doc


DELETE = object()


def assert_scenario_equal(a: Scenario, b: Scenario):
    assert a.raw == b.raw
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.events == b.events
    for name in ("start_time", "stop_time", "step", "output_interval", "kp", "kij", "alpha", "gamma", "r", "rN"):
        assert getattr(a, name) == getattr(b, name), name


def pairwise_min(x: np.ndarray) -> float:
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    d[np.diag_indices(len(x))] = np.inf
    return float(d.min())


# ----------------------------------------------------------------------------- shipped files

def test_the_expected_scenarios_are_shipped():
    assert {"ring", "crescent", "ellipse", "square", "triangle", "join_leave"} <= set(list_scenarios())


@pytest.mark.parametrize("file", SCENARIO_FILES, ids=[f.stem for f in SCENARIO_FILES])
def test_every_shipped_scenario_loads_cleanly(file):
    scenario = load_scenario(file)
    assert scenario.name == file.stem and scenario.source == str(file)
    assert scenario.warnings == ()
    json.dumps(scenario.raw)  # it goes to summary.json as is
    # raw is the validated document: parsing it again gives the same scenario
    assert_scenario_equal(parse_scenario(scenario.raw, source=str(file), base_dir=file.parent), scenario)
    n, dof = scenario.n_robots, scenario.model.dof
    assert scenario.initial_positions.shape == (n, dof) and scenario.theta.shape[0] == n
    assert scenario.kl.shape == (scenario.region.n_objectives,) and scenario.Ks.shape == (dof,)
    active = scenario.initial_positions[scenario.initially_active, : scenario.model.dim]
    assert pairwise_min(active) >= 0.15 - 1e-12  # nobody starts in a pile
    assert [e.time for e in scenario.events] == sorted(e.time for e in scenario.events)


@pytest.mark.parametrize("name", ["ellipse", "square", "triangle"])
def test_extra_shapes_have_room_for_the_swarm(name):
    scenario = load_scenario(name)
    # at least ~2 r^2 per robot (hexagonal packing needs 0.87 r^2, plus the boundary layer)
    assert scenario.region.area() >= 1.9 * scenario.n_robots * scenario.r ** 2
    assert 15.0 <= scenario.stop_time <= 20.0


@pytest.mark.parametrize("file", SCENARIO_FILES, ids=[f.stem for f in SCENARIO_FILES])
def test_load_by_name_equals_load_by_path(file):
    assert_scenario_equal(load_scenario(file.stem), load_scenario(file))
    assert_scenario_equal(load_scenario(str(file)), load_scenario(file))
    assert scenario_path(file.stem) == file or scenario_path(file.stem).resolve() == file.resolve()


def test_ring_has_exactly_the_papers_numbers():
    s = load_scenario("ring")
    assert (s.n_robots, s.start_time, s.stop_time, s.output_interval, s.step) == (100, 0.0, 20.0, 0.01, 1e-3)
    assert s.model.dof == 2 and tuple(s.model.param_names) == ("mass", "damping")
    np.testing.assert_array_equal(s.theta, np.tile([1.0, 0.0], (100, 1)))  # m = 1 kg, no damping
    np.testing.assert_array_equal(s.theta_hat0, np.tile([0.5, 0.0], (100, 1)))
    np.testing.assert_array_equal(s.Ks, [10.0, 10.0])
    assert (s.kp, s.kij, s.alpha, s.gamma, s.r, s.rN) == (10.0, 25.0, 1.0, 1.0, 0.3, 0.5)
    np.testing.assert_array_equal(s.kl, [1.0, 1.0])
    assert s.adapt and {"shape": "ring", "r1": 0.8, "r2": 1.7}.items() <= s.raw["region"].items()
    assert s.raw["path"]["kind"] == "paper" and s.events == () and s.initially_active.all()
    assert (s.region_tolerance, s.spacing_tolerance) == (0.02, 0.02)
    for t in (0.0, 1.3, 7.0):  # x_o = (t/2, 2 sin(t/2))
        np.testing.assert_allclose(np.ravel(s.path(t)[0]), [t / 2, 2 * math.sin(t / 2)], atol=1e-12)
    # 10 x 10 grid of 0.35 m centred on (0, 0): both coordinates take the values -1.575 + 0.35 k
    xy = s.initial_positions
    for column in (0, 1):
        values, counts = np.unique(np.round(xy[:, column], 9), return_counts=True)
        np.testing.assert_allclose(values, -1.575 + 0.35 * np.arange(10), atol=1e-9)
        assert (counts == 10).all()
    assert pairwise_min(xy) == pytest.approx(0.35)


def test_crescent_has_the_papers_numbers():
    s = load_scenario("crescent")
    assert {"shape": "crescent", "r1": 1.8, "r2": 1.1, "offset": [-0.8, -0.8]}.items() <= s.raw["region"].items()
    np.testing.assert_array_equal(s.Ks, [5.0, 5.0])
    assert (s.kp, s.kij, s.stop_time, s.n_robots) == (5.0, 50.0, 45.0, 100)


def test_join_leave_events():
    s = load_scenario("join_leave")
    assert s.initially_active.sum() == 90 and not s.initially_active[90:].any()
    join, leave = s.events
    assert (join.time, join.join, join.leave) == (4.0, tuple(range(90, 100)), ())
    assert join.join_positions.shape == (10, 2) and leave.join_positions is None
    assert (leave.time, leave.leave, leave.join) == (8.0, tuple(range(15)), ())
    centre = np.ravel(s.path(4.0)[0])  # the newcomers arrive 2 m from the ring's centre, 1.2 m apart
    np.testing.assert_allclose(np.linalg.norm(join.join_positions - centre, axis=1), 2.0, atol=2e-3)
    assert pairwise_min(join.join_positions) > 1.0


def test_arrays_are_read_only():
    s = load_scenario("ring")
    with pytest.raises(ValueError):
        s.initial_positions[0, 0] = 5.0


# ----------------------------------------------------------------------------- names and overrides

def test_current_directory_scenarios_win(tmp_path, monkeypatch):
    (tmp_path / "scenarios").mkdir()
    doc = set_key(ring_document(), "robots.count", 4)
    (tmp_path / "scenarios" / "ring.toml").write_text(to_toml(doc))
    (tmp_path / "scenarios" / "mine.toml").write_text(to_toml(doc))
    monkeypatch.chdir(tmp_path)
    assert load_scenario("ring").n_robots == 4 and load_scenario("mine").n_robots == 4
    assert "mine" in list_scenarios() and "crescent" in list_scenarios()
    assert load_scenario("crescent").n_robots == 100  # falls back to the shipped folder


def test_unknown_name_lists_the_available_ones():
    with pytest.raises(ScenarioError) as info:
        load_scenario("rign")
    assert "did you mean 'ring'" in str(info.value) and "crescent" in str(info.value)


def test_overrides_apply_before_validation():
    s = load_scenario("ring", {"robots.count": 49, "controller.kp": 20.0, "region.r2": 2.0,
                               "robots.initial.spacing": 0.4})
    assert (s.n_robots, s.kp, s.raw["region"]["r2"]) == (49, 20.0, 2.0)
    assert pairwise_min(s.initial_positions) == pytest.approx(0.4)
    assert load_scenario("ring").kp == 10.0  # the file is untouched
    s = load_scenario("join_leave", {"events[2].time": 9.5})
    assert s.events[1].time == 9.5
    with pytest.raises(ScenarioError, match="controller.kp"):  # values are still validated
        load_scenario("ring", {"controller.kp": -1.0})


def test_overrides_accept_numpy_values():
    s = load_scenario("ring", {"robots.count": np.int64(9), "controller.kp": np.float64(3.5),
                               "robots.mass": np.linspace(1.0, 2.0, 9), "region.r2": np.float64(2.5)})
    assert (s.n_robots, s.kp) == (9, 3.5) and type(s.raw["robots"]["count"]) is int
    np.testing.assert_allclose(s.theta[:, 0], np.linspace(1.0, 2.0, 9))
    json.dumps(s.raw)


def test_apply_overrides_creates_missing_sections():
    doc = tomllib.loads((REPO / "scenarios" / "crescent.toml").read_text())
    assert "metrics" not in doc
    out = apply_overrides(doc, {"metrics.region_tolerance": 0.05})
    assert out["metrics"] == {"region_tolerance": 0.05} and "metrics" not in doc
    assert parse_scenario(out).region_tolerance == 0.05


def test_apply_overrides_is_pure():
    doc = ring_document()
    before = copy.deepcopy(doc)
    out = apply_overrides(doc, {"controller.kp": 3.0, "metrics.region_tolerance": 0.05, "name": "x"})
    assert doc == before and out["controller"]["kp"] == 3.0 and out["name"] == "x"
    assert out["metrics"]["region_tolerance"] == 0.05


@pytest.mark.parametrize("key, hint", [("controller.kpp", "'kp'"), ("controler.kp", "'controller'"),
                                       ("robots.initial.spaceing", "'spacing'"), ("events[3].time", "event 3"),
                                       ("events[1].tim", "'time'"), ("simulation.stop_time.x", "not a valid"),
                                       ("name.first", "not a valid")])
def test_unknown_override_keys_fail(key, hint):
    with pytest.raises(ScenarioError) as info:
        load_scenario("join_leave", {key: 1.0})
    message = str(info.value)
    assert key in message and hint in message and "join_leave.toml" in message


# ----------------------------------------------------------------------------- bad input, one by one

CSV_GOOD = "x,y\n" + "".join(f"{i * 0.5},{0.1 * (i % 3)}\n" for i in range(4))
FOUR = {"robots.count": 4, "robots.initial": {"kind": "file", "path": "init.csv"}}
BAD = [  # (id, changes, csv text or None, key expected in the message)
    ("no simulation", {"simulation": DELETE}, None, "simulation"),
    ("no stop_time", {"simulation.stop_time": DELETE}, None, "simulation.stop_time"),
    ("stop before start", {"simulation.stop_time": -1.0}, None, "simulation.stop_time"),
    ("zero step", {"simulation.step": 0.0}, None, "simulation.step"),
    ("negative step", {"simulation.step": -1e-3}, None, "simulation.step"),
    ("string step", {"simulation.step": "abc"}, None, "simulation.step"),
    ("bool step", {"simulation.step": True}, None, "simulation.step"),
    ("nan start", {"simulation.start_time": math.nan}, None, "simulation.start_time"),
    ("inf stop", {"simulation.stop_time": math.inf}, None, "simulation.stop_time"),
    ("output below step", {"simulation.output_interval": 1e-4}, None, "simulation.output_interval"),
    ("zero max_speed", {"simulation.max_speed": 0.0}, None, "simulation.max_speed"),
    ("unknown key", {"simulation.stpo_time": 5.0}, None, "simulation.stpo_time"),
    ("unknown section", {"controler": {"kp": 1.0}}, None, "controler"),
    ("no robots", {"robots": DELETE}, None, "robots"),
    ("zero robots", {"robots.count": 0}, None, "robots.count"),
    ("fractional count", {"robots.count": 2.5}, None, "robots.count"),
    ("string count", {"robots.count": "100"}, None, "robots.count"),
    ("absurd count", {"robots.count": 10 ** 12}, None, "robots.count"),
    ("unknown model", {"robots.model": "pointmass"}, None, "robots.model"),
    ("zero mass", {"robots.mass": 0.0}, None, "robots.mass"),
    ("negative damping", {"robots.damping": -0.1}, None, "robots.damping"),
    ("mass list too short", {"robots.mass": [1.0, 2.0]}, None, "robots.mass"),
    ("nan mass in list", {"robots.mass": [1.0] * 2 + [math.nan] + [1.0] * 97}, None, "robots.mass[3]"),
    ("heading for point mass", {"robots.heading": 10.0}, None, "robots.heading"),
    ("vessel table for point mass", {"robots.vessel": {"m11": 1.0}}, None, "robots.vessel"),
    ("mass for vessel", {"robots.model": "vessel"}, None, "robots.mass"),
    ("negative seed", {"robots.seed": -1}, None, "robots.seed"),
    ("inactive robot 0", {"robots.inactive": [0]}, None, "robots.inactive[1]"),
    ("inactive robot 101", {"robots.inactive": [5, 101]}, None, "robots.inactive[2]"),
    ("inactive twice", {"robots.inactive": [5, 5]}, None, "robots.inactive"),
    ("no initial", {"robots.initial": DELETE}, None, "robots.initial"),
    ("unknown initial kind", {"robots.initial.kind": "hex"}, None, "robots.initial.kind"),
    ("zero spacing", {"robots.initial.spacing": 0.0}, None, "robots.initial.spacing"),
    ("piled grid", {"robots.initial.spacing": 1e-4}, None, "on top of each other"),
    ("unknown initial key", {"robots.initial.spcing": 0.3}, None, "robots.initial.spcing"),
    ("short center", {"robots.initial.center": [0.0]}, None, "robots.initial.center"),
    ("random without radius", {"robots.initial": {"kind": "random"}}, None, "robots.initial.radius"),
    ("random cannot fit", {"robots.initial": {"kind": "random", "radius": 0.5, "min_distance": 0.3}}, None,
     "robots.initial"),
    ("list too short", {"robots.initial": {"kind": "list", "positions": [[0.0, 0.0]]}}, None,
     "robots.initial.positions"),
    ("list piled", {"robots.count": 3, "robots.initial": {"kind": "list", "positions": [[0, 0], [1, 1], [0, 0]]}},
     None, "robots 1 and 3 are on top of each other"),
    ("csv missing", FOUR, None, "robots.initial.path"),
    ("csv wrong columns", FOUR, "a,b\n1,2\n3,4\n5,6\n7,8\n", "robots.initial.path"),
    ("csv too few rows", FOUR, "x,y\n0,0\n1,1\n", "robots.initial.path"),
    ("csv too many rows", FOUR, CSV_GOOD + "9,9\n", "robots.initial.path"),
    ("csv nan", FOUR, CSV_GOOD.replace("1.0,0.2", "nan,0.2"), "robots.initial"),
    ("csv garbage", FOUR, CSV_GOOD.replace("1.0,0.2", "one,0.2"), "robots.initial.path"),
    ("csv piled", FOUR, "x,y\n0,0\n1,1\n2,2\n1.0001,1\n", "robots 2 and 4 are on top of each other"),
    ("csv empty", FOUR, "", "robots.initial.path"),
    ("zero kp", {"controller.kp": 0.0}, None, "controller.kp"),
    ("negative kij", {"controller.kij": -25.0}, None, "controller.kij"),
    ("string kp", {"controller.kp": "abc"}, None, "controller.kp"),
    ("bool alpha", {"controller.alpha": True}, None, "controller.alpha"),
    ("nan gamma", {"controller.gamma": math.nan}, None, "controller.gamma"),
    ("inf kp", {"controller.kp": math.inf}, None, "controller.kp"),
    ("Ks wrong length", {"controller.Ks": [1.0, 2.0, 3.0]}, None, "controller.Ks"),
    ("negative Ks entry", {"controller.Ks": [1.0, -2.0]}, None, "controller.Ks[2]"),
    ("kl wrong length", {"controller.kl": [1.0]}, None, "controller.kl"),
    ("zero kl", {"controller.kl": 0.0}, None, "controller.kl"),
    ("zero r", {"controller.r": 0.0}, None, "controller.r"),
    ("rN equal r", {"controller.rN": 0.3}, None, "controller.rN"),
    ("adapt string", {"controller.adapt": "yes"}, None, "controller.adapt"),
    ("zero adaptation gain", {"controller.adaptation_gain": 0.0}, None, "controller.adaptation_gain"),
    ("theta_hat0 too short", {"controller.theta_hat0": [1.0]}, None, "controller.theta_hat0"),
    ("theta_hat0 word", {"controller.theta_hat0": "false"}, None, "controller.theta_hat0"),
    ("theta_hat0 nan", {"controller.theta_hat0": [math.nan, 0.0]}, None, "controller.theta_hat0"),
    ("theta_hat0 per robot short", {"controller.theta_hat0": [[1.0, 0.0]]}, None, "controller.theta_hat0"),
    ("unknown controller key", {"controller.Kp": 1.0}, None, "controller.Kp"),
    ("no region", {"region": DELETE}, None, "region"),
    ("no shape", {"region.shape": DELETE}, None, "region.shape"),
    ("unknown shape", {"region.shape": "rign"}, None, "region.shape"),
    ("empty ring", {"region.r2": 0.5}, None, "region.r"),
    ("nan radius", {"region.r1": math.nan}, None, "region.r1"),
    ("unknown region key", {"region.radius3": 1.0}, None, "region.radius3"),
    ("unknown path", {"path.kind": "sine"}, None, "path.kind"),
    ("bad path key", {"path.start": [0.0]}, None, "path.start"),
    ("event before start", {"events": [{"time": -1.0, "leave": [1]}]}, None, "events[1].time"),
    ("event robot missing", {"events": [{"time": 1.0, "leave": [101]}]}, None, "events[1].leave"),
    ("event empty", {"events": [{"time": 1.0}]}, None, "events[1].leave"),
    ("event at wrong length", {"robots.inactive": [1, 2],
                               "events": [{"time": 1.0, "join": [1, 2], "at": [[0.0, 0.0]]}]}, None, "events[1].at"),
    ("event at nan", {"robots.inactive": [1], "events": [{"time": 1.0, "join": [1], "at": [[math.nan, 0.0]]}]},
     None, "events[1].at"),
    ("leave inactive", {"events": [{"time": 1.0, "leave": [1]}, {"time": 2.0, "leave": [2, 1]}]}, None,
     "events[2].leave"),
    ("join active", {"events": [{"time": 1.0, "join": [3]}]}, None, "events[1].join"),
    ("unknown event key", {"events": [{"tme": 1.0, "leave": [1]}]}, None, "events[1].tme"),
    ("negative tolerance", {"metrics.region_tolerance": -0.1}, None, "metrics.region_tolerance"),
    ("numeric name", {"name": 5}, None, "name"),
    ("list description", {"description": [1]}, None, "description"),
]


@pytest.mark.parametrize("changes, csv_text, expected", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_names_file_and_key(tmp_path, changes, csv_text, expected):
    doc = ring_document()
    for dotted, new in changes.items():
        doc = set_key(doc, dotted, new)
    if csv_text is not None:
        (tmp_path / "init.csv").write_text(csv_text)
    file = tmp_path / "bad.toml"
    file.write_text(to_toml(doc))
    with pytest.raises(ScenarioError) as info:
        load_scenario(file)
    message = str(info.value)
    assert message.startswith(f"{file}: ") and expected in message, message
    assert "\n" not in message


def test_messages_explain():
    cases = [({"controller.kp": "abc"}, "expected a positive number, got 'abc'"),
             ({"controller.rN": 0.2}, "r_N > r"),
             ({"simulation.stpo_time": 1.0}, "did you mean 'stop_time'"),
             ({"controler": {}}, "unknown section [controler]; did you mean [controller]?"),
             ({"robots.count": True}, "got true"),
             ({"region.shape": DELETE}, "region.shape: missing required key"),
             ({"robots.initial": {"kind": "list", "positions": [[0, 0]] * 100}}, "robots 1 and 2 are on top")]
    for changes, text in cases:
        doc = ring_document()
        for dotted, new in changes.items():
            doc = set_key(doc, dotted, new)
        with pytest.raises(ScenarioError, match=re.escape(text)):
            parse_scenario(doc)


@pytest.mark.parametrize("content, expected", [
    (None, "no such file"), ("DIR", "directory"), (b"", "empty"), (b"# only a comment\n", "empty"),
    (b"\x7fELF\x00\x01\x02", "binary"), ("name = 'caf\xe9'\n".encode("latin-1"), "not UTF-8"),
    (b"[simulation]\nstop_time = = 3\n", "line 2, column 13"), (b"[robots\ncount = 3\n", "line 1"),
])
def test_unreadable_files(tmp_path, content, expected):
    file = tmp_path / "s.toml"
    if content == "DIR":
        file.mkdir()
    elif content is not None:
        file.write_bytes(content)
    with pytest.raises(ScenarioError) as info:
        load_scenario(file)
    assert str(info.value).startswith(str(file)) and expected in str(info.value)


# ----------------------------------------------------------------------------- starts

@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 400), spacing=st.floats(0.01, 2.0), cx=st.floats(-50, 50), cy=st.floats(-50, 50))
def test_grid_is_centred_row_by_row(n, spacing, cx, cy):
    doc = set_key(ring_document(), "robots.count", n)
    doc = set_key(doc, "robots.initial", {"kind": "grid", "spacing": spacing, "center": [cx, cy]})
    xy = parse_scenario(doc).initial_positions
    cols = math.ceil(math.sqrt(n))
    np.testing.assert_allclose((xy.max(0) + xy.min(0)) / 2, [cx, cy], atol=1e-9 * (1 + abs(cx) + abs(cy)))
    lattice = (xy - xy.min(0)) / spacing  # whole numbers: a lattice of the given spacing
    np.testing.assert_allclose(lattice, np.round(lattice), atol=1e-6)
    rows = np.round(lattice[:, 1]).astype(int)
    assert np.bincount(rows).max() == min(cols, n) and np.all(np.diff(rows) >= 0)
    if n > 1:
        assert pairwise_min(xy) == pytest.approx(spacing)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 120), radius=st.floats(1.0, 5.0), seed=st.integers(0, 2 ** 40), md=st.floats(0.0, 0.2))
def test_random_start_is_seeded_and_spaced(n, radius, seed, md):
    assume(n * (md / 2) ** 2 <= 0.3 * (radius + md / 2) ** 2)  # well below jamming (~0.55)
    doc = set_key(ring_document(), "robots.count", n)
    doc = set_key(doc, "robots.seed", seed)
    doc = set_key(doc, "robots.initial", {"kind": "random", "radius": radius, "min_distance": md, "center": [3, 4]})
    a, b = parse_scenario(doc).initial_positions, parse_scenario(doc).initial_positions
    np.testing.assert_array_equal(a, b)
    assert np.all(np.linalg.norm(a - [3, 4], axis=1) <= radius + 1e-12)
    if n > 1:
        assert pairwise_min(a) >= max(md, 1e-3) - 1e-12
        other = parse_scenario(set_key(doc, "robots.seed", seed + 1)).initial_positions
        assert not np.array_equal(a, other)


def test_grid_centre_defaults_to_the_path_start():
    doc = set_key(ring_document(), "robots.initial", {"kind": "grid"})
    doc = set_key(doc, "path", {"kind": "line", "start": [5.0, -2.0], "velocity": [1.0, 0.0]})
    doc = set_key(doc, "simulation.start_time", 1.0)
    s = parse_scenario(doc)
    np.testing.assert_allclose(s.initial_positions.mean(0), [6.0, -2.0], atol=1e-12)  # x_o(1)
    assert s.raw["robots"]["initial"] == {"kind": "grid", "center": [6.0, -2.0], "spacing": 0.35}


def test_file_start_relative_to_the_scenario(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "init.csv").write_text(" X , y \n0,0\n0.5,0\n\n0,0.5\n0.5,0.5\n")
    doc = set_key(ring_document(), "robots.count", 4)
    doc = set_key(doc, "robots.initial", {"kind": "file", "path": "init.csv"})
    (tmp_path / "sub" / "s.toml").write_text(to_toml(doc))
    s = load_scenario(tmp_path / "sub" / "s.toml")
    np.testing.assert_array_equal(s.initial_positions, [[0, 0], [0.5, 0], [0, 0.5], [0.5, 0.5]])


def test_huge_initial_demand_warns_with_the_right_robot_and_value():
    doc = set_key(ring_document(), "robots.initial.center", [6.0, 1.0])
    s = parse_scenario(doc)
    # a second computation: dxi is the gradient of P = sum_l k_l/2 max(0, f_l)^2 (eqs. 5-8)
    x = s.initial_positions
    def potential(y):
        f = s.region.evaluate(y, np.ravel(s.path(0.0)[0]))[0]
        return 0.5 * (s.kl * np.maximum(0.0, f) ** 2).sum(axis=1)
    h = 1e-6
    grad = np.stack([(potential(x + h * e) - potential(x - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
    demand = s.alpha * np.linalg.norm(grad, axis=1)
    worst = int(np.argmax(demand))
    assert demand[worst] > 50 and len(s.warnings) == 1
    assert f"robot {worst + 1} " in s.warnings[0]
    value = float(re.search(r"= ([0-9.e+]+) m/s", s.warnings[0]).group(1))
    assert value == pytest.approx(demand[worst], rel=2e-3)
    assert f"worst of {(demand > 50).sum()}" in s.warnings[0]
    assert parse_scenario(ring_document()).warnings == ()


def test_theta_hat0_forms_and_heterogeneous_masses():
    doc = set_key(ring_document(), "robots.count", 3)
    doc = set_key(doc, "robots.mass", [1.0, 2.0, 4.0])
    doc = set_key(doc, "robots.initial", {"kind": "list", "positions": [[0, 0], [1, 0], [0, 1]]})
    doc = set_key(doc, "controller.theta_hat0", DELETE)
    s = parse_scenario(doc)
    np.testing.assert_array_equal(s.theta, [[1, 0], [2, 0], [4, 0]])
    np.testing.assert_array_equal(s.theta_hat0, 0.5 * s.theta)
    assert_scenario_equal(parse_scenario(s.raw), s)  # per-robot defaults survive the round trip
    np.testing.assert_array_equal(parse_scenario(set_key(doc, "controller.theta_hat0", "true")).theta_hat0, s.theta)
    per_robot = [[1, 0.1], [2, 0.2], [3, 0.3]]
    np.testing.assert_array_equal(parse_scenario(set_key(doc, "controller.theta_hat0", per_robot)).theta_hat0,
                                  per_robot)


def test_vessel_model():
    doc = set_key(ring_document(), "robots.model", "vessel")
    for key in ("mass", "damping", "controller.theta_hat0"):
        doc = set_key(doc, key if "." in key else f"robots.{key}", DELETE)
    doc = set_key(doc, "robots.heading", 90.0)
    doc = set_key(doc, "robots.vessel", {"m11": 2.0})
    s = parse_scenario(doc)
    assert s.initial_positions.shape == (100, 3) and s.Ks.shape == (3,)
    np.testing.assert_allclose(s.initial_positions[:, 2], math.pi / 2)
    assert s.theta.shape == (100, len(s.model.param_names)) and (s.theta[:, 0] == 2.0).all()
    assert_scenario_equal(parse_scenario(s.raw), s)
    assert s.raw["robots"]["vessel"]["m11"] == 2.0 and len(s.raw["robots"]["vessel"]) == len(s.model.param_names)
    with pytest.raises(ScenarioError, match=r"robots\.vessel\.m12"):
        parse_scenario(set_key(doc, "robots.vessel", {"m12": 2.0}))


def test_step_checks_tolerate_rounding_and_warn_on_coarse_steps():
    doc = set_key(ring_document(), "simulation.step", 0.01)
    doc = set_key(doc, "simulation.output_interval", 0.009999999999999)  # fmpy-style rounding
    s = parse_scenario(doc)
    assert s.output_interval < s.step and any("diverged at 1e-2" in w for w in s.warnings)
    doc = set_key(ring_document(), "simulation.output_interval", 0.0125)
    assert any("whole number of steps" in w for w in parse_scenario(doc).warnings)


def test_events_are_sorted_and_zero_based():
    doc = set_key(ring_document(), "robots.inactive", [7])
    doc = set_key(doc, "events", [{"time": 5.0, "leave": [3]}, {"time": 2.0, "join": [7], "at": [[1.0, 1.0]]},
                                  {"time": 5.0, "join": [3]}])
    s = parse_scenario(doc)
    assert [e.time for e in s.events] == [2.0, 5.0, 5.0]
    assert s.events[0] == Event(2.0, (), (6,), np.array([[1.0, 1.0]]))
    assert s.events[1].leave == (2,) and s.events[2].join == (2,)  # file order kept within a time
    assert not s.initially_active[6] and s.initially_active.sum() == 99


# ----------------------------------------------------------------------------- fuzzing

KEYS = st.sampled_from(["simulation", "robots", "controller", "region", "path", "events", "metrics", "count",
                        "stop_time", "kind", "shape", "r1", "r2", "initial", "kp", "time", "leave", "x", "name"])
SCALARS = st.one_of(st.booleans(), st.integers(-10 ** 20, 10 ** 20), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=8), st.sampled_from(["ring", "grid", "paper", "true", "point_mass"]))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(KEYS, inner, max_size=4)), max_leaves=12)
WEIRD = st.one_of(st.just(DELETE), SCALARS, st.just(math.nan), st.just(-math.inf), st.just(-1.0), st.just(0),
                  st.just(1e300), st.just(10 ** 30), st.just([]), st.just({}), st.lists(SCALARS, max_size=3),
                  st.floats(-1e3, 1e3))
SHIPPED = {f.stem: tomllib.loads(f.read_text()) for f in SCENARIO_FILES}


def leaf_paths(node, prefix=()):
    if isinstance(node, dict):
        items = node.items()
    elif isinstance(node, list):
        items = enumerate(node)
    else:
        return [prefix]
    return [prefix] + [p for k, v in items for p in leaf_paths(v, prefix + (k,))]


def mutate(document, path, new):
    doc = copy.deepcopy(document)
    if not path:
        return doc
    parent = doc
    for part in path[:-1]:
        parent = parent[part]
    if new is DELETE:
        del parent[path[-1]]
    else:
        parent[path[-1]] = copy.deepcopy(new)
    return doc


@st.composite
def mutated_shipped(draw):
    name = draw(st.sampled_from(sorted(SHIPPED)))
    doc = SHIPPED[name]
    for _ in range(draw(st.integers(1, 3))):
        doc = mutate(doc, draw(st.sampled_from(leaf_paths(doc))), draw(WEIRD))
    return name, doc


def valid_or_scenario_error(run):
    try:
        result = run()
    except ScenarioError as exc:
        assert str(exc) and "\n" not in str(exc)
        return None
    assert isinstance(result, Scenario)
    json.dumps(result.raw)
    return result


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(KEYS, VALUES, max_size=6))
def test_fuzz_random_documents(document):
    valid_or_scenario_error(lambda: parse_scenario(document))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_shipped())
def test_fuzz_mutated_shipped_scenarios(case):
    name, doc = case
    valid_or_scenario_error(lambda: parse_scenario(doc, source=name, base_dir=REPO / "scenarios"))


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_shipped(), st.integers(0, 40))
def test_fuzz_mutated_files(case, cut):
    name, doc = case
    text = to_toml(doc)
    with tempfile.TemporaryDirectory() as folder:
        file = Path(folder) / f"{name}.toml"
        file.write_text(text[: len(text) - cut])  # sometimes cut short: syntax errors too
        valid_or_scenario_error(lambda: load_scenario(file))


def test_override_grammar_reads_back_what_it_sets():
    """One grammar: what apply_overrides sets at a dotted key, overrides.lookup finds there."""
    doc = read_toml_file(scenario_path("join_leave"))
    keys = {"controller.kp": 3.0, "robots.initial.spacing": 0.4, "events[2].time": 7.5, "region.r2": 1.7}
    out = apply_overrides(doc, keys)
    assert {k: lookup(out, k) for k in keys} == keys
    assert lookup(out, "events[99].time") is None and lookup(out, "controller.nothing") is None
    assert lookup(doc, "events[2].time") != 7.5  # the original document is untouched
