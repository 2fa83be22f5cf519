"""Regression tests for defects found in review: each failed before its fix."""

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from regionform.cli import main
from regionform.analysis.compare import compare_results
from regionform.errors import FMUError, RegionformError
from regionform.scenario.core import load_scenario, parse_scenario

TINY = """
name = "tiny"
[simulation]
stop_time = 0.2
[robots]
count = 4
initial = {init}
[region]
shape = "circle"
radius = 1.0
"""


def test_a_file_start_is_recorded_by_value(tmp_path):
    (tmp_path / "init.csv").write_text("x,y\n0,0\n0.4,0\n0,0.4\n0.4,0.4\n")
    (tmp_path / "tiny.toml").write_text(TINY.format(init='{ kind = "file", path = "init.csv" }'))
    scenario = load_scenario(tmp_path / "tiny.toml")
    elsewhere = parse_scenario(json.loads(json.dumps(scenario.raw)), source="summary.json")  # no base_dir
    assert np.array_equal(elsewhere.initial_positions, scenario.initial_positions)
    assert scenario.raw["robots"]["initial"]["kind"] == "list"


def test_animate_reads_back_a_result_of_a_file_start_from_another_folder(tmp_path, monkeypatch):
    (tmp_path / "init.csv").write_text("x,y\n0,0\n0.4,0\n0,0.4\n0.4,0.4\n")
    (tmp_path / "tiny.toml").write_text(TINY.format(init='{ kind = "file", path = "init.csv" }'))
    out = tmp_path / "out"
    assert main(["run", str(tmp_path / "tiny.toml"), "--backend", "engine", "--out", str(out), "--quiet", "--no-figures"]) == 0
    other = tmp_path / "other"
    other.mkdir()
    monkeypatch.chdir(other)
    from regionform.sim.results import load_result

    assert load_result(out).positions.shape == (21, 4, 2)


def test_an_unloadable_fmu_binary_is_a_one_line_fmu_error(tmp_path, fmu9):
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(fmu9) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            data = b"not a shared library" if item.filename.endswith(".so") else zin.read(item.filename)
            zout.writestr(item, data)
    from regionform.fmi.fmu_driver import FMUDriver

    scenario = load_scenario("ring", overrides={"robots.count": 9, "simulation.stop_time": 0.1})
    with pytest.raises(FMUError, match="load"):
        FMUDriver(scenario, broken)


def test_crosscheck_refuses_a_diverged_run_as_reference(tmp_path):
    (tmp_path / "far.toml").write_text(TINY.format(init='{ kind = "grid", spacing = 0.5, center = [20.0, 20.0] }'))
    with pytest.raises(RegionformError, match="not a reference"):
        from regionform.analysis.crosscheck import write_cross_check

        write_cross_check(tmp_path / "xc", [str(tmp_path / "far.toml")], backend="engine")
    assert not (tmp_path / "xc").exists() or not list((tmp_path / "xc").rglob("*_ref.csv"))


def test_no_figures_does_not_claim_old_figures(tmp_path, capsys):
    (tmp_path / "tiny.toml").write_text(TINY.format(init='{ kind = "grid", spacing = 0.4 }'))
    out = tmp_path / "out"
    out.mkdir()
    (out / "snapshots.png").write_bytes(b"old")
    assert main(["run", str(tmp_path / "tiny.toml"), "--backend", "engine", "--out", str(out), "--no-figures"]) == 0
    assert "snapshots.png" not in capsys.readouterr().out


def test_nan_in_a_result_is_an_outlier():
    t = np.linspace(0, 1, 101)
    dtype = [("time", float), ("V", float)]
    ref = np.array(list(zip(t, np.zeros_like(t))), dtype=dtype)  # a NaN read as 0 would pass here
    res = ref.copy()
    res["V"][50] = np.nan
    (report,) = compare_results(res, ref)
    assert report.outliers == 1 and report.first_time == pytest.approx(0.5)


def test_figures_draw_a_moving_region_where_it_is():
    from regionform.analysis.plots import region_outline

    sc = load_scenario("rotating_ellipse")
    t = 4.0
    frame = sc.motion.frame(t)
    xo = sc.path(t)[0]
    for line in region_outline(sc, t):
        moved = sc.region.distance(line, xo, frame.rotation, frame.scale)
        static = sc.region.distance(line, xo)
        assert moved.max() < 1e-6 and static.max() > 0.1  # on the rotated boundary, not the static one
