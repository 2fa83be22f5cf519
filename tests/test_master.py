"""System tests of the master: engine and FMU backends, events, CSV files, divergence (issue 3)."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import ring_scenario
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from regionform.sim.master import simulate
from regionform.sim.results import write_csv
from regionform.scenario.core import load_scenario

REPO = Path(__file__).resolve().parent.parent
ENGINE_VS_FMU = 1e-9


def read_table(path):
    """A result CSV read back independently of regionform: header names and a float table."""
    with open(path, encoding="utf-8") as fh:
        header = fh.readline().rstrip("\n").split(",")
    return [h.strip('"') for h in header], np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def assert_same_csv(result_a, result_b, tmp_path):
    a, b = result_a.write_csv(tmp_path / "a.csv"), result_b.write_csv(tmp_path / "b.csv")
    (cols_a, table_a), (cols_b, table_b) = read_table(a), read_table(b)
    assert cols_a == cols_b
    assert table_a.shape == table_b.shape
    np.testing.assert_allclose(table_a, table_b, rtol=0, atol=ENGINE_VS_FMU)


def paper_path(t):
    return np.array([t / 2, 2 * math.sin(t / 2)])


def join_leave_early():
    """The join_leave scenario with its two events moved to 0.3 s and 0.6 s (the file's are
    at 4 s and 8 s, too long for a test); the newcomers arrive at the same place relative to
    the region as in the file, so the run stays what the scenario describes."""
    doc = tomllib.loads((REPO / "scenarios" / "join_leave.toml").read_text())
    join_at = np.array(doc["events"][0]["at"]) - paper_path(4.0) + paper_path(0.3)
    return load_scenario("join_leave", overrides={
        "simulation.stop_time": 1.0, "events[1].time": 0.3, "events[1].at": join_at.tolist(), "events[2].time": 0.6,
    })


# ------------------------------------------------------------------- engine vs FMU

def test_ring_engine_and_fmu_give_the_same_csv(fmu100, ring_engine_1s, tmp_path):
    fmu_result = simulate(ring_engine_1s.scenario, "fmu", fmu_path=fmu100)
    assert fmu_result.backend == "fmu" and fmu_result.status == "complete"
    assert len(fmu_result.time) == 101
    assert_same_csv(ring_engine_1s, fmu_result, tmp_path)


def test_join_leave_engine_and_fmu_agree_across_the_events(fmu100, tmp_path):
    scenario = join_leave_early()
    engine, fmu = simulate(scenario, "engine"), simulate(scenario, "fmu", fmu_path=fmu100)
    n_active = fmu.metrics["n_active"]
    t = fmu.time
    # 90 robots, 10 join at 0.3 s, 15 leave at 0.6 s: the events really happened.
    assert set(n_active[t < 0.3 - 1e-9]) == {90}
    assert set(n_active[(t > 0.3 + 1e-9) & (t < 0.6 - 1e-9)]) == {100}
    assert set(n_active[t > 0.6 + 1e-9]) == {85}
    assert not fmu.active[-1, :15].any() and fmu.active[-1, 15:].all()
    assert_same_csv(engine, fmu, tmp_path)


@pytest.mark.parametrize("name", ["square", "ellipse"])
def test_other_regions_and_paths_engine_and_fmu_agree(fmu100, tmp_path, name):
    scenario = load_scenario(name, overrides={"simulation.stop_time": 0.5})
    assert_same_csv(simulate(scenario, "engine"), simulate(scenario, "fmu", fmu_path=fmu100), tmp_path)


def test_fmu_backend_refuses_a_scenario_of_another_size(fmu9):
    from regionform.errors import RegionformError

    with pytest.raises(RegionformError, match=r"robots\.count.*100 robots.*holds 9"):
        simulate(ring_scenario(100, **{"simulation.stop_time": 0.1}), "fmu", fmu_path=fmu9)


def test_runs_of_one_fmu_in_one_process_share_one_unpacked_copy(fmu9, tmp_path, monkeypatch):
    """A second run of the same FMU file reuses its unpacked copy and gives the same numbers; a
    rebuilt file (another time stamp) is unpacked afresh, its stale copy removed once no
    instance uses it; every copy goes at exit."""
    import os
    import shutil

    import fmpy

    from regionform.fmi import fmu_driver

    scenario = ring_scenario(9, **{"simulation.stop_time": 0.05})
    copy = tmp_path / "swarm.fmu"
    shutil.copyfile(fmu9, copy)
    unpacked, extract = [], fmpy.extract
    monkeypatch.setattr(fmpy, "extract", lambda path: unpacked.append(path) or extract(path))
    first, second = (simulate(scenario, "fmu", fmu_path=copy) for _ in range(2))
    np.testing.assert_array_equal(first.positions, second.positions)
    assert len(unpacked) == 1

    extractions = fmu_driver._Extractions()  # its own, to watch the folders come and go
    old = extractions.acquire(copy)
    assert extractions.acquire(copy) == old and os.path.isdir(old)
    extractions.release(old)
    stamp = os.stat(copy).st_mtime_ns + 10**9
    os.utime(copy, ns=(stamp, stamp))  # rebuilt in place
    fresh = extractions.acquire(copy)
    assert fresh != old and os.path.isdir(old)  # one instance still uses the old copy
    extractions.release(old)
    assert not os.path.exists(old) and os.path.isdir(fresh)
    extractions.release(fresh)
    assert os.path.isdir(fresh)  # kept for the next run
    extractions.remove_all()
    assert not os.path.exists(fresh)


# ------------------------------------------------------------------- CSV

@pytest.fixture(scope="module")
def short_ring(tmp_path_factory):
    result = simulate(ring_scenario(9, **{"simulation.stop_time": 0.3}), "engine")
    return result, result.write_csv(tmp_path_factory.mktemp("csv") / "result.csv")


def test_csv_layout_is_fmpys(short_ring):
    result, path = short_ring
    lines = Path(path).read_text().splitlines()
    header = lines[0].split(",")
    assert all(h.startswith('"') and h.endswith('"') for h in header)
    assert header[0] == '"time"'
    assert [h.strip('"') for h in header] == result.columns()
    assert len(lines) == 1 + len(result.time)
    assert "nan" not in Path(path).read_text().lower()
    assert '"' not in "".join(lines[1:])  # values unquoted


def test_csv_round_trip_through_fmpy_and_pandas_is_exact(short_ring):
    import pandas as pd
    from fmpy.util import read_csv

    result, path = short_ring
    table = result.table()
    data = read_csv(str(path))
    assert list(data.dtype.names) == result.columns()
    np.testing.assert_array_equal(np.column_stack([data[n] for n in data.dtype.names]), table)
    frame = pd.read_csv(path)  # pandas >= 3 parses with round-trip precision by default
    assert list(frame.columns) == result.columns()
    np.testing.assert_array_equal(frame.to_numpy(dtype=float), table)
    assert not frame.isna().any().any()


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=100, deadline=None)
@given(values=arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 5)), elements=finite))
def test_any_finite_table_survives_the_csv_exactly(tmp_path_factory, values):
    import pandas as pd
    from fmpy.util import read_csv

    columns = ["time"] + [f"robot[{k}].x" for k in range(1, values.shape[1])]
    path = write_csv(tmp_path_factory.mktemp("rt") / "t.csv", columns, values)
    data = read_csv(str(path))
    back = np.column_stack([np.atleast_1d(data[n]) for n in columns])
    np.testing.assert_array_equal(back, values)
    frame = pd.read_csv(path)  # pandas >= 3 parses with round-trip precision by default
    np.testing.assert_array_equal(frame.to_numpy(dtype=float), values)


def test_nan_is_never_written(tmp_path):
    from regionform.errors import RegionformError

    with pytest.raises(RegionformError, match="NaN"):
        write_csv(tmp_path / "bad.csv", ["time", "V"], np.array([[0.0, 1.0], [0.1, np.nan]]))
    assert not list(tmp_path.iterdir())  # not even a partial file


# ------------------------------------------------------------------- divergence

FAR_NEWCOMERS = ["--set", "simulation.stop_time=1.0", "--set", "events[1].time=0.3", "--set", "events[2].time=0.6",
                 "--set", "events[1].at=[" + ",".join(f"[20.0,{20.0 + k}]" for k in range(10)) + "]"]


@pytest.mark.parametrize("backend", ["engine", "fmu"])
def test_diverging_run_keeps_the_csv_to_the_last_good_point(fmu100, tmp_path, capsys, backend):
    """Ten robots join 20 m from the region at 0.3 s: the run blows up in the next step."""
    from regionform.cli import EXIT_INCOMPLETE, main

    out = tmp_path / backend
    extra = ["--fmu", str(fmu100)] if backend == "fmu" else []
    code = main(["run", "join_leave", "--out", str(out), "--backend", backend, "--no-figures", "--quiet",
                 *FAR_NEWCOMERS, *extra])
    stderr = capsys.readouterr().err
    assert code == EXIT_INCOMPLETE, stderr
    assert "diverged" in stderr and "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["converged"] is False
    t_diverged = float(summary["message"].split("diverged at t = ")[1].split()[0])
    columns, table = read_table(out / "result.csv")
    assert np.isfinite(table).all()
    times = table[:, 0]
    np.testing.assert_allclose(times, np.arange(len(times)) * 0.01, rtol=0, atol=1e-12)
    assert times[-1] < t_diverged <= times[-1] + 0.01 + 1e-12  # the last good output point
    assert summary["final_time"] == times[-1]
    # The last row is t = 0.3 s, taken before the join (outputs are read before the events'
    # inputs are applied); it is one of the newcomers that blew up.
    assert times[-1] == pytest.approx(0.3) and table[-1, columns.index("n_active")] == 90
    assert int(summary["message"].split("(robot ")[1].split(")")[0]) > 90


def test_divergence_at_the_start_keeps_the_initial_row(tmp_path, capsys):
    from regionform.cli import EXIT_INCOMPLETE, main

    code = main(["run", "ring", "--out", str(tmp_path), "--backend", "engine", "--no-figures", "--quiet",
                 "--set", "robots.initial.center=[20.0,20.0]"])
    assert code == EXIT_INCOMPLETE
    assert "diverged" in capsys.readouterr().err
    _, table = read_table(tmp_path / "result.csv")
    assert table.shape[0] == 1 and table[0, 0] == 0.0
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "incomplete"
