"""`regionform crosscheck`: the FMI cross-check layout, written by a command."""

from pathlib import Path

import numpy as np
from fmpy.util import read_csv, read_ref_opt_file

from regionform.cli import main
from regionform.analysis.compare import compare_files

SMALL = """
name = "tiny_ring"
[simulation]
stop_time = 0.5
[robots]
count = 9
initial = { kind = "grid", spacing = 0.35 }
[region]
shape = "ring"
r1 = 0.3
r2 = 0.9
[path]
kind = "paper"
"""


def test_crosscheck_writes_the_vendor_tree_that_fmpys_validator_accepts(tmp_path):
    from fmpy import simulate_fmu
    from fmpy.cross_check import validate_result
    from fmpy.cross_check.validate_vendor_repo import validate_repo

    from regionform import __version__
    from regionform.analysis.crosscheck import platform

    scenario = tmp_path / "tiny_ring.toml"
    scenario.write_text(SMALL)
    out = tmp_path / "xc"
    assert main(["crosscheck", "--out", str(out), str(scenario)]) == 0
    folder = out / "fmus" / "2.0" / "cs" / platform() / "regionform" / __version__ / "regionform_tiny_ring"
    assert sorted(p.name for p in folder.iterdir()) == [
        "ReadMe.md", "regionform_tiny_ring.fmu", "regionform_tiny_ring_ref.csv", "regionform_tiny_ring_ref.opt"]
    fmu_count, result_count, problems = validate_repo(str(out))
    assert (fmu_count, problems) == (1, [])
    opts = read_ref_opt_file(str(folder / "regionform_tiny_ring_ref.opt"))
    assert (opts["StartTime"], opts["StopTime"], opts["StepSize"]) == (0.0, 0.5, 0.01)
    ref = read_csv(str(folder / "regionform_tiny_ring_ref.csv"))
    assert ref.dtype.names[0] == "time" and "robot[1].x" in ref.dtype.names and "V" in ref.dtype.names
    assert len(ref) == 51 and np.all(np.isfinite(ref["V"]))
    assert "regionform_tiny_ring" in (out / "README.md").read_text()
    assert "tiny_ring.toml" in (folder / "ReadMe.md").read_text()
    # what an importing tool does: simulate the FMU with nothing but the .opt file, compare
    result = simulate_fmu(str(folder / "regionform_tiny_ring.fmu"), start_time=opts["StartTime"],
                          stop_time=opts["StopTime"], output_interval=opts["StepSize"],
                          output=list(ref.dtype.names[1:]))
    assert validate_result(result, ref, opts["StartTime"], opts["StopTime"]) is None
    np.testing.assert_allclose(result["V"], ref["V"], rtol=1e-12)
    # and a fresh engine run of the same scenario lies inside the reference's bands
    run = tmp_path / "run"
    assert main(["run", str(scenario), "--backend", "engine", "--out", str(run), "--no-figures", "--quiet"]) == 0
    assert all(r.passed for r in compare_files(run / "result.csv", folder / "regionform_tiny_ring_ref.csv"))


def test_a_reference_over_the_size_limit_is_thinned_keeping_both_ends(tmp_path):
    from regionform.analysis.crosscheck import MAX_FILE_BYTES, _write_reference

    table = np.column_stack([np.arange(30001) * 0.01, np.random.default_rng(3).normal(size=(30001, 4))])
    path, stride = _write_reference(tmp_path / "big_ref.csv", ["time", "a", "b", "c", "d"], table)
    assert stride > 1 and path.stat().st_size <= MAX_FILE_BYTES
    back = read_csv(str(path))
    assert back["time"][0] == 0.0 and back["time"][-1] == 300.0
    np.testing.assert_array_equal(back["a"][:3], table[[0, stride, 2 * stride], 1])


def test_crosscheck_refuses_a_scenario_with_events(tmp_path, capsys):
    assert main(["crosscheck", "--out", str(tmp_path / "xc"), "join_leave"]) == 2
    assert "events" in capsys.readouterr().err


def test_crosscheck_refuses_a_swarm_the_fmu_cannot_carry_before_making_any_folder(tmp_path, capsys):
    vessels = Path(__file__).resolve().parent / "data" / "vessel_swarm.toml"
    assert main(["crosscheck", "--out", str(tmp_path / "xc"), str(vessels)]) == 2
    err = capsys.readouterr().err
    assert str(vessels) in err and "robots.model: 'vessel'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "xc").exists()


def test_shipped_cross_check_files_match_the_paper_scenarios():
    from regionform import __version__

    root = Path(__file__).resolve().parent.parent / "crosscheck" / "fmus" / "2.0" / "cs" / "linux64" / "regionform"
    for model, stop in (("regionform_ring", 20.0), ("regionform_crescent", 45.0)):
        folder = root / __version__ / model
        opts = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
        assert opts["StopTime"] == stop
        assert (folder / f"{model}_ref.csv").stat().st_size <= 1_000_000  # the rules' limit
        ref = read_csv(str(folder / f"{model}_ref.csv"))
        assert ref["time"][-1] == stop and ref["n_active"][-1] == 100
        assert (folder / "ReadMe.md").is_file()
