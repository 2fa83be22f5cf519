"""Campaigns through the FMU backend on either FMU runtime (``--runtime python|native``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from regionform.campaign import sweep as campaign
from regionform.cli import main
from regionform.engine.core import COMPILE_NOTICE
from regionform.errors import ParameterError

REPO = Path(__file__).resolve().parent.parent
NUMBERS = ("convergence_time", "first_convergence_time", "final_max_violation", "final_min_spacing",
           "final_n_inside", "final_n_active", "V_initial", "V_final", "lyapunov_max_relative_increase", "n_robots")


def sweep_file(tmp_path, base="ring", grid='"controller.kp" = [5.0, 10.0]') -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(f'base = "{REPO / "scenarios" / base}.toml"\n[fixed]\n"simulation.stop_time" = 0.5\n'
                    f'"robots.count" = 9\n[grid]\n{grid}\n')
    return path


def relative_deviation(a, b) -> float:
    """max |a - b| / max(|a|, |b|) per column (0 when both are 0), as tests/test_native_runtime.py measures it."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.maximum(np.abs(a).max(axis=0, keepdims=True), np.abs(b).max(axis=0, keepdims=True))
    return float((np.abs(a - b) / np.where(scale > 0, scale, 1.0)).max())


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    """The same 2-run sweep through the fmu backend on both runtimes, each on a dask worker process."""
    folder = tmp_path_factory.mktemp("runtimes")
    sweep = sweep_file(folder)
    outs = {}
    for runtime in ("python", "native"):
        outs[runtime] = folder / runtime
        status = main(["campaign", str(sweep), "--backend", "fmu", "--runtime", runtime, "--out", str(outs[runtime]),
                       "--workers", "1", "--quiet", "--no-figures"])
        assert status == 0
    return outs


def test_native_and_python_runtimes_give_the_same_summary(campaigns):
    python, native = (pd.read_csv(campaigns[r] / "summary.csv") for r in ("python", "native"))
    assert len(python) == len(native) == 2 and set(python["status"]) == set(native["status"]) == {"complete"}
    assert list(python["controller.kp"]) == list(native["controller.kp"]) == [5.0, 10.0]
    for metric in NUMBERS:
        assert list(python[metric].isna()) == list(native[metric].isna()), metric
        assert relative_deviation(python[metric].fillna(0), native[metric].fillna(0)) <= 1e-9, metric
    for rid_python, rid_native in zip(python["run_id"], native["run_id"]):
        a, b = (np.loadtxt(campaigns[r] / "runs" / rid / "result.csv", delimiter=",", skiprows=1)
                for r, rid in (("python", rid_python), ("native", rid_native)))
        assert a.shape == b.shape and relative_deviation(a, b) <= 1e-9


def test_the_runtime_is_recorded_and_each_runtime_has_its_own_runs(campaigns):
    for runtime, out in campaigns.items():
        frame = pd.read_csv(out / "summary.csv")
        assert list(frame.columns[:3]) == ["run_id", "backend", "runtime"]
        assert set(frame["backend"]) == {"fmu"} and set(frame["runtime"]) == {runtime}
        for rid in frame["run_id"]:
            summary = json.loads((out / "runs" / rid / "summary.json").read_text())
            assert summary["runtime"] == runtime and summary["backend"] == "fmu" and summary["run_id"] == rid
    sweep = campaign.load_sweep(sweep_file(campaigns["python"].parent))
    ids = {r: list(pd.read_csv(out / "summary.csv")["run_id"]) for r, out in campaigns.items()}
    assert ids["python"] == [spec.run_id("fmu") for spec in sweep.runs]  # the ids campaigns always had
    assert ids["native"] == [spec.run_id("fmu", "native") for spec in sweep.runs]
    assert set(ids["python"]).isdisjoint(ids["native"])  # a native campaign never resumes from Python runs
    # one FMU per runtime, built once by the first run and found by the second
    assert [p.name.startswith("regionform_native_") for p in (campaigns["native"] / "fmu").glob("*.fmu")] == [True]
    assert [p.name.startswith("regionform_native_") for p in (campaigns["python"] / "fmu").glob("*.fmu")] == [False]


def test_an_engine_campaign_records_no_runtime(tmp_path):
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        frame = campaign.run(sweep_file(tmp_path), client=client, out=tmp_path / "out", figures=False)
    assert set(frame["backend"]) == {"engine"} and set(frame["runtime"]) == {""}
    summary = json.loads((tmp_path / "out" / "runs" / frame["run_id"].iloc[0] / "summary.json").read_text())
    assert "runtime" not in summary


@pytest.mark.parametrize("base, grid, key", [
    ("rotating_ellipse", '"controller.kp" = [5.0, 10.0]', "region.rotation"),
    ("ring", '"robots.model" = ["point_mass", "unicycle"]', "robots.model"),  # the second run only
])
def test_a_scenario_the_native_runtime_cannot_carry_is_refused_before_anything_runs(tmp_path, capsys, base, grid,
                                                                                    key):
    sweep = sweep_file(tmp_path, base, grid)
    out = tmp_path / "out"
    status = main(["campaign", str(sweep), "--backend", "fmu", "--runtime", "native", "--out", str(out),
                   "--fmu-dir", str(tmp_path / "fmu"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert status == 2 and len(err.splitlines()) == 1 and key in err, err
    assert not out.exists() and not (tmp_path / "fmu").exists()
    if base != "ring":  # the very line `regionform run --runtime native` gives for that scenario
        run_status = main(["run", str(REPO / "scenarios" / f"{base}.toml"), "--runtime", "native", "--out",
                           str(tmp_path / "run"), "--quiet", "--no-figures"])
        assert run_status == 2 and capsys.readouterr().err.strip() == err


def test_runtime_is_an_option_of_the_fmu_backend(tmp_path, capsys):
    sweep = sweep_file(tmp_path)
    status = main(["campaign", str(sweep), "--runtime", "native", "--out", str(tmp_path / "out"), "--quiet"])
    assert status == 2 and "--runtime only applies to the fmu backend" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    with pytest.raises(ParameterError) as err:
        campaign.run(sweep, out=tmp_path / "out", runtime="native")
    assert err.value.key == "runtime"
    with pytest.raises(ParameterError) as err:
        campaign.run(sweep, out=tmp_path / "out", backend="fmu", runtime="nativ")
    assert err.value.key == "runtime" and "native" in str(err.value)
    with pytest.raises(SystemExit) as exit_:
        main(["campaign", str(sweep), "--backend", "fmu", "--runtime", "c", "--quiet"])
    assert exit_.value.code == 2 and "invalid choice: 'c'" in capsys.readouterr().err


def test_the_compile_notice_is_printed_once_when_the_kernels_compile_first(tmp_path, capsys, monkeypatch):
    from distributed import Client, LocalCluster

    asked = []

    def compiles(scenario, backend, runtime):
        asked.append((scenario.kp, backend, runtime))
        return pending

    monkeypatch.setattr(campaign, "kernels_compile_first", compiles)
    sweep = sweep_file(tmp_path, grid='"controller.kp" = [5.0, 10.0, 20.0]')
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        pending = False  # a cache in place: nothing said, and one run of the sweep's single layout asked
        campaign.run(sweep, client=client, out=tmp_path / "a", figures=False, progress=True)
        assert COMPILE_NOTICE not in capsys.readouterr().err and asked == [(5.0, "engine", "python")]
        pending = True
        campaign.run(sweep, client=client, out=tmp_path / "b", figures=False, progress=True)
        assert capsys.readouterr().err.splitlines().count(COMPILE_NOTICE) == 1
        asked.clear()
        campaign.run(sweep, client=client, out=tmp_path / "b", figures=False, progress=True)  # all done: no run
        assert COMPILE_NOTICE not in capsys.readouterr().err and asked == []
        campaign.run(sweep, client=client, out=tmp_path / "c", figures=False, progress=False)  # --quiet
        assert COMPILE_NOTICE not in capsys.readouterr().err


def test_a_scenario_the_python_fmu_cannot_carry_is_refused_before_anything_runs(tmp_path, capsys):
    """Vessels (the FMU has no vessel variables): one line, exit 2, as `regionform run --backend fmu`
    refuses them, and nothing written."""
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'base = "{REPO / "tests" / "data" / "vessel_swarm.toml"}"\n[grid]\n"controller.kp" = [5.0, 10.0]\n')
    out = tmp_path / "out"
    status = main(["campaign", str(sweep), "--backend", "fmu", "--out", str(out), "--fmu-dir", str(tmp_path / "fmu"),
                   "--quiet"])
    err = capsys.readouterr().err.strip()
    assert status == 2 and len(err.splitlines()) == 1 and "robots.model: 'vessel' is not available in the FMU" in err
    assert not out.exists() and not (tmp_path / "fmu").exists()
