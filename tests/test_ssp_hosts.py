"""Our SSP archives in third-party co-simulation engines: Vico's ecos command line and OSP's
libcosim give the numbers ``regionform run`` gives (the master's run of the archive too)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmi_hosts import ecos_available, host_unavailable, libcosim_available, run_ecos, run_libcosim

from regionform.cli import main
from regionform.fmi.fmu_build import default_fmu_path
from regionform.fmi.native_build import is_native
from regionform.sim.results import load_result

STEP = 0.01
EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "libcosim_ssp.py"


def _names(n_robots: int, leader: bool) -> list[str]:
    names = ["swarm::V"] + [f"swarm::robot[{i}].{a}" for i in range(1, n_robots + 1) for a in ("x", "y")]
    return names + (["leader::x", "leader::y"] if leader else [])


def _series(result, name: str) -> np.ndarray:
    component, variable = name.split("::")
    if component == "leader":
        return result.signals[f"leader.{variable}"]
    if variable == "V":
        return result.metrics["V"]
    robot, axis = int(variable[len("robot["):variable.index("]")]), "xy".index(variable[-1])
    return result.positions[:, robot - 1, axis]


@pytest.fixture
def ring_folder(tmp_path, monkeypatch, fmu100):
    target = default_fmu_path(100, dist=tmp_path / "dist")
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(fmu100, target)  # the session's ring FMU, where `regionform ssp` looks for it
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("scenario, n_robots, stop, runtime", [("ring", 100, 0.2, "python"),
                                                             ("leader_follow", 100, 0.2, "python"),
                                                             ("leader_follow", 100, 0.2, "native")])
def test_ecos_libcosim_and_the_master_give_regionform_runs_numbers(ring_folder, scenario, n_robots, stop, runtime):
    if ecos_available() is not None:
        host_unavailable(f"ecos: {ecos_available()}")
    if not libcosim_available():
        host_unavailable("libcosimpy is not installed")
    overrides = ["--set", f"simulation.stop_time={stop}", "--runtime", runtime]
    assert main(["ssp", scenario, "--out", "system.ssp", *overrides]) == 0
    assert main(["run", scenario, *overrides, "--out", "direct", "--no-figures", "--quiet"]) == 0
    assert main(["run", "system.ssp", "--out", "master", "--no-figures", "--quiet"]) == 0
    with zipfile.ZipFile("system.ssp") as archive:
        archive.extract("resources/swarm.fmu")
    assert is_native(read_model_description("resources/swarm.fmu")) == (runtime == "native")
    direct, master = load_result("direct"), load_result("master")
    assert direct.n_robots == n_robots and len(direct.time) == round(stop / STEP) + 1
    assert np.array_equal(direct.table(), master.table())

    names = _names(n_robots, scenario == "leader_follow")
    ecos = run_ecos(Path("system.ssp"), stop, STEP, names, parameter_set="scenario")
    assert np.allclose(ecos.time, direct.time, rtol=0, atol=1e-9)
    assert ecos.resolution == 5e-7  # six decimals
    for name in names:
        expected = _series(direct, name)
        worst = np.abs(ecos[name] - expected).max()
        assert worst <= ecos.resolution * (1 + 1e-6) + 1e-12 * np.abs(expected).max(), (name, worst)

    cosim = run_libcosim(Path("system.ssp"), stop, STEP, names)
    assert np.allclose(cosim.time, direct.time[1:], rtol=0, atol=1e-9)  # its observer starts after step 1
    for name in names:
        assert np.abs(cosim[name] - _series(direct, name)[1:]).max() < 1e-9, name
    # the README's libcosim example prints the same final V
    done = subprocess.run([sys.executable, str(EXAMPLE), "system.ssp", str(stop)], capture_output=True, text=True,
                          timeout=600, check=True)
    printed = re.fullmatch(r"t = (\S+) s: V = (\S+)\n", done.stdout)
    assert printed and float(printed[1]) == pytest.approx(stop)
    assert abs(float(printed[2]) - direct.metrics["V"][-1]) < 1e-9
    if scenario == "leader_follow":  # the leader moved, and the region with it
        assert direct.signals["leader.x"][-1] > 0.0 and direct.reference is not None
