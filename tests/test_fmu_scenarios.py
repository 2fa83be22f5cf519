"""Every shipped scenario through the FMU (waypoint paths as FMU parameters), and the check
that a scenario fits the FMU before anything is built."""

from __future__ import annotations

import re

import numpy as np
import pytest

from regionform.fmi import variables as fv
from regionform.cli import EXIT_INPUT, main
from regionform.errors import RegionformError
from regionform.sim.master import simulate
from regionform.scenario.core import list_scenarios, load_scenario, parse_scenario



@pytest.fixture(scope="module")
def fmu_for(fmu_folder):
    """``fmu_for(scenario)`` -> an FMU of the scenario's size and model, built once per module."""
    from regionform.fmi.fmu_build import build_fmu

    built = {}

    def get(scenario):
        key = (scenario.n_robots, scenario.model.name, getattr(scenario, "groups", None) is not None)
        if key not in built:
            built[key] = build_fmu(scenario.n_robots, fmu_folder / "scenarios", model=scenario.model.name,
                                   groups=key[2])
        return built[key]

    return get


def shortened(name: str, stop_time: float = 0.1):
    """Scenario ``name`` run for ``stop_time`` s past its last event (robots joining, leaving)."""
    doc = load_scenario(name).raw
    last_event = max((event["time"] for event in doc.get("events", [])), default=0.0)
    doc["simulation"]["stop_time"] = last_event + stop_time
    return parse_scenario(doc, source=f"{name}.toml")


@pytest.mark.parametrize("name", list_scenarios())
def test_every_shipped_scenario_runs_through_the_fmu_with_the_engines_numbers(name, fmu_for):
    scenario = shortened(name)
    engine = simulate(scenario, "engine")
    fmu = simulate(scenario, "fmu", fmu_path=fmu_for(scenario))
    assert engine.status == fmu.status == "complete"
    assert fmu.columns() == engine.columns()
    np.testing.assert_allclose(fmu.table(), engine.table(), rtol=1e-9, atol=1e-12)
    assert np.ptp(engine.table()[:, 1]) > 1e-5  # robot 1 moved


def _triangle(**path):
    doc = load_scenario("triangle").raw
    doc["path"] = {"kind": "waypoints", **path}
    doc["simulation"]["stop_time"] = 0.3
    return parse_scenario(doc, source="test")


def test_waypoint_speed_becomes_knot_times_and_the_fmu_follows_the_same_spline(fmu_for):
    scenario = _triangle(points=[[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]], speed=0.5)
    values = fv.parameters_from_scenario(scenario)
    assert values["path.kind"] == 6 and values["path.n_waypoints"] == 3
    # chords 1 and 2 m at 0.5 m/s: knots at 0, 2 and 6 s
    assert [values[f"path.waypoint[{k}].t"] for k in (1, 2, 3)] == [0.0, 2.0, 6.0]
    assert (values["path.waypoint[3].x"], values["path.waypoint[3].y"]) == (1.0, 2.0)
    engine = simulate(scenario, "engine")
    fmu = simulate(scenario, "fmu", fmu_path=fmu_for(scenario))
    np.testing.assert_allclose(fmu.table(), engine.table(), rtol=1e-9, atol=1e-12)


def test_waypoint_parameters_describe_the_same_path():
    scenario = _triangle(points=[[0.0, 0.0], [3.0, 2.0], [6.0, 0.0]], times=[0.0, 4.0, 9.0])
    values = fv.parameters_from_scenario(scenario)
    region, path = fv.region_and_path(values)
    assert path == {"kind": "waypoints", "points": [[0.0, 0.0], [3.0, 2.0], [6.0, 0.0]], "times": [0.0, 4.0, 9.0]}
    for t in (0.0, 1.3, 4.0, 8.7, 12.0):
        rebuilt = parse_scenario({**scenario.raw, "path": path}, source="test").path(t)
        for a, b in zip(rebuilt, scenario.path(t)):
            np.testing.assert_array_equal(a, b)


def test_a_bad_waypoint_count_in_the_fmu_names_the_parameter():
    values = fv.parameters_from_scenario(_triangle(points=[[0.0, 0.0], [1.0, 1.0]], times=[0.0, 1.0]))
    values["path.n_waypoints"] = 17
    with pytest.raises(RegionformError, match=r"^path\.n_waypoints: 17 is not in 2\.\.16"):
        fv.region_and_path(values)


def test_more_waypoints_than_the_fmu_holds_are_refused_naming_the_key():
    points = [[float(k), 0.0] for k in range(fv.MAX_WAYPOINTS + 1)]
    with pytest.raises(RegionformError, match=r"^path\.points: the FMU holds at most 16 waypoints"):
        fv.parameters_from_scenario(_triangle(points=points, speed=1.0))


@pytest.mark.parametrize("override, key", [
    ({"path.points": [[float(k), 0.0] for k in range(17)], "path.times": [float(k) for k in range(17)]},
     r"path\.points"),
    ({"robots.model": "vessel"}, r"robots\.model"),
])
def test_run_checks_the_scenario_fits_the_fmu_before_building(tmp_path, monkeypatch, capsys, override, key):
    monkeypatch.chdir(tmp_path)
    import regionform.fmi.fmu_build as fmu_build

    def no_build(*args, **kwargs):
        raise AssertionError("an FMU was built for a scenario that does not fit one")

    monkeypatch.setattr(fmu_build, "build_fmu", no_build)
    args = ["run", "triangle", "--out", "out", "--quiet", "--no-figures"]
    for k, v in override.items():
        args += ["--set", f"{k}={v!r}".replace("'", '"')]
    code = main(args)
    err = capsys.readouterr().err
    assert code == EXIT_INPUT
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert re.search(r"triangle\.toml: " + key, err), err
    assert not (tmp_path / "dist").exists() and not (tmp_path / "out").exists()


def test_triangle_runs_on_the_default_backend_from_the_command_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "triangle", "--out", "out", "--quiet", "--no-figures", "--set", "simulation.stop_time=0.2"]) == 0
    from regionform.sim.results import load_result

    result = load_result(tmp_path / "out")
    engine = simulate(load_scenario("triangle", overrides={"simulation.stop_time": 0.2}), "engine")
    assert result.status == "complete" and list((tmp_path / "dist").glob("regionform_n100_*.fmu"))
    np.testing.assert_allclose(result.positions, engine.positions, rtol=1e-9, atol=1e-12)
