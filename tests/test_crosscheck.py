"""`regionform crosscheck`: the FMI cross-check layout, written by a command."""

from pathlib import Path

import numpy as np
from fmpy.util import read_csv, read_ref_opt_file

from regionform.cli import main
from regionform.compare import compare_files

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


def test_crosscheck_writes_ref_csv_opt_and_readme(tmp_path):
    scenario = tmp_path / "tiny_ring.toml"
    scenario.write_text(SMALL)
    out = tmp_path / "xc"
    assert main(["crosscheck", "--out", str(out), "--backend", "engine", str(scenario)]) == 0
    folder = out / "regionform_tiny_ring"
    opts = read_ref_opt_file(str(folder / "regionform_tiny_ring_ref.opt"))
    assert (opts["StartTime"], opts["StopTime"], opts["StepSize"]) == (0.0, 0.5, 0.01)
    ref = read_csv(str(folder / "regionform_tiny_ring_ref.csv"))
    assert ref.dtype.names[0] == "time" and "robot[1].x" in ref.dtype.names and "V" in ref.dtype.names
    assert len(ref) == 51 and np.all(np.isfinite(ref["V"]))
    assert "regionform_tiny_ring" in (out / "README.md").read_text()
    # a fresh run of the same scenario lies inside the reference's bands
    result = tmp_path / "run"
    assert main(["run", str(scenario), "--backend", "engine", "--out", str(result), "--no-figures", "--quiet"]) == 0
    assert all(r.passed for r in compare_files(result / "result.csv", folder / "regionform_tiny_ring_ref.csv"))


def test_shipped_cross_check_files_match_the_paper_scenarios():
    root = Path(__file__).resolve().parent.parent / "crosscheck"
    for model, stop in (("regionform_ring", 20.0), ("regionform_crescent", 45.0)):
        opts = read_ref_opt_file(str(root / model / f"{model}_ref.opt"))
        assert opts["StopTime"] == stop
        ref = read_csv(str(root / model / f"{model}_ref.csv"))
        assert ref["time"][-1] == stop and ref["n_active"][-1] == 100
