"""The ``regionform`` command line end to end, and the README's fmpy example (issue 3).

Every command runs in a temporary working folder whose ``dist/`` already holds the
session's 100-robot FMU, so ``regionform run`` finds it where it would build it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ring_scenario

from regionform.cli import EXIT_INPUT, main
from regionform.fmi.fmu_build import default_fmu_path

REPO = Path(__file__).resolve().parent.parent
RING = REPO / "scenarios" / "ring.toml"
SUMMARY_KEYS = {"converged", "convergence_time", "final_max_violation", "final_min_spacing",
                "lyapunov_max_increase", "scenario", "versions"}
FIGURES = ("snapshots.png", "metrics.png")


def _prepare(folder: Path, fmu100: Path) -> Path:
    target = default_fmu_path(100, dist=folder / "dist")
    target.parent.mkdir(parents=True, exist_ok=True)
    if not target.exists():
        shutil.copyfile(fmu100, target)  # the same build, unless the sources changed since
    return folder


@pytest.fixture
def workdir(tmp_path, monkeypatch, fmu100):
    monkeypatch.chdir(_prepare(tmp_path, fmu100))
    return tmp_path


@pytest.fixture(scope="module")
def ring_run(tmp_path_factory, fmu100):
    """``regionform run scenarios/ring.toml --out DIR --set simulation.stop_time=2``, in-process."""
    folder = _prepare(tmp_path_factory.mktemp("cli"), fmu100)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(folder)
        code = main(["run", str(RING), "--out", "out", "--set", "simulation.stop_time=2"])
    return code, folder / "out"


def _subprocess(args, cwd, timeout=300):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
                          check=False)


def _check_run_folder(out: Path, stop_time: float, n_robots: int = 100):
    for name in ("result.csv", "summary.json", *FIGURES):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for figure in FIGURES:
        assert (out / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", figure
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["status"] == "complete" and summary["backend"] == "fmu"
    assert summary["scenario"]["simulation"]["stop_time"] == stop_time
    assert summary["scenario"]["name"] == "ring"
    assert {"python", "numpy", "scipy", "fmpy", "pythonfmu"} <= set(summary["versions"])
    header = (out / "result.csv").read_text().splitlines()[0]
    assert header.startswith('"time",') and f'"robot[{n_robots}].x"' in header
    table = np.loadtxt(out / "result.csv", delimiter=",", skiprows=1)
    assert table[-1, 0] == pytest.approx(stop_time) and len(table) == round(stop_time / 0.01) + 1
    return summary, table


def test_run_in_process_leaves_csv_summary_and_figures(ring_run):
    code, out = ring_run
    assert code == 0
    summary, table = _check_run_folder(out, 2.0)
    assert summary["final_max_violation"] == table[-1, -4]
    assert summary["lyapunov_max_increase"] == 0.0  # V never rose over the first 2 s


def test_run_as_a_subprocess_gives_the_same_csv(ring_run, tmp_path, fmu100):
    _, in_process = ring_run
    _prepare(tmp_path, fmu100)
    done = _subprocess(["-m", "regionform.cli", "run", str(RING), "--out", "out", "--set", "simulation.stop_time=2"],
                       cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    _check_run_folder(tmp_path / "out", 2.0)
    assert (tmp_path / "out" / "result.csv").read_bytes() == (in_process / "result.csv").read_bytes()


def test_animate_writes_a_gif(tmp_path, capsys):
    from PIL import Image

    # A short run of its own: matplotlib draws ~0.1-0.3 s per frame here, and the 2 s run
    # would make 201 frames.
    out = tmp_path / "short"
    assert main(["run", "ring", "--backend", "engine", "--robots", "9", "--out", str(out), "--no-figures", "--quiet",
                 "--set", "simulation.stop_time=0.3"]) == 0
    capsys.readouterr()
    assert main(["animate", str(out), "--fps", "25"]) == 0
    gif = out / "animation.gif"
    assert capsys.readouterr().out.strip() == str(gif)
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == 9  # every 1/25 s of 0.3 s at 1x, and the end


BAD_INPUT = {
    "negative gain": (["--set", "controller.kp=-1"], r"controller\.kp"),
    "misspelt key": (["--set", "controller.kpp=1"], r"controller\.kpp.*did you mean"),
    "no such scenario": (None, r"no_such_scenario"),
    "bad backend": (["--backend", "gpu"], r"--backend"),
    "bad robot count": (["--robots", "0"], r"robots"),
    "not KEY=VALUE": (["--set", "controller.kp"], r"KEY=VALUE"),
}


@pytest.mark.parametrize("case", list(BAD_INPUT))
def test_bad_input_exits_2_with_one_line_and_no_output(workdir, capsys, case):
    extra, pattern = BAD_INPUT[case]
    scenario = "no_such_scenario.toml" if extra is None else str(RING)
    argv = ["run", scenario, "--out", "out", *(extra or [])]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == EXIT_INPUT
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err and re.search(pattern, err, re.IGNORECASE), err
    assert not (workdir / "out").exists()


@pytest.mark.parametrize("argv", [["compare", "missing.csv", "also_missing.csv"], ["info", "missing.fmu"],
                                  ["animate", "missing_folder"]])
def test_other_commands_reject_missing_files(workdir, capsys, argv):
    assert main(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "missing" in err


def test_bad_input_in_a_real_process_has_no_traceback(tmp_path):
    done = _subprocess(["-m", "regionform.cli", "run", str(RING), "--out", "out", "--set", "region.r1=2.0"],
                       cwd=tmp_path, timeout=120)
    assert done.returncode == EXIT_INPUT
    assert len(done.stderr.strip().splitlines()) == 1 and "region.r" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "out").exists()


def test_robots_option_builds_and_uses_a_16_robot_fmu(workdir):
    from fmpy import read_model_description

    assert not default_fmu_path(16, dist=workdir / "dist").exists()
    code = main(["run", str(RING), "--robots", "16", "--out", "out16", "--set", "simulation.stop_time=0.2",
                 "--no-figures", "--quiet"])
    assert code == 0
    built = default_fmu_path(16, dist=workdir / "dist")
    assert built.is_file()
    outputs = [v.name for v in read_model_description(str(built)).modelVariables if v.causality == "output"]
    assert "robot[16].x" in outputs and "robot[17].x" not in outputs
    summary = json.loads((workdir / "out16" / "summary.json").read_text())
    assert summary["n_robots"] == 16 and summary["backend"] == "fmu"
    header = (workdir / "out16" / "result.csv").read_text().splitlines()[0]
    assert '"robot[16].x"' in header and '"robot[17].x"' not in header


def test_readme_fmpy_example_runs(tmp_path, fmu100):
    from regionform.sim.master import simulate

    script = REPO / "examples" / "fmpy_script.py"
    assert len(script.read_text().splitlines()) <= 15
    _prepare(tmp_path, fmu100)
    done = _subprocess([str(script), "0.5"], cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    match = re.search(r"t = 0\.5 s: V = (\S+), min_spacing = (\S+)", done.stdout)
    assert match, done.stdout
    # The same two parameters on the in-process engine: an independent run of the same thing.
    expected = simulate(ring_scenario(100, **{"simulation.stop_time": 0.5, "controller.kp": 12.0,
                                              "controller.kij": 30.0}), "engine")
    assert float(match[1]) == pytest.approx(expected.metrics["V"][-1], rel=1e-9)
    assert float(match[2]) == pytest.approx(expected.metrics["min_spacing"][-1], rel=1e-9)
    assert float(match[1]) != pytest.approx(simulate(ring_scenario(100, **{"simulation.stop_time": 0.5}),
                                                     "engine").metrics["V"][-1], rel=1e-6)
