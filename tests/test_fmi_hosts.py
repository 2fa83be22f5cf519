"""The FMU in the third-party FMI hosts users run it in: OSP libcosim, Vico's ecos, and a
win64 C host under wine, each started from a clean environment (tests/fmi_hosts.py).

Every host's numbers are compared with fmpy's for the same FMU and the same steps. The hosts
are installed by .ci/run; locally a missing one skips, in CI it fails.
"""

from __future__ import annotations

import numpy as np
import pytest

import fmi_hosts

OUTPUTS = ["robot[1].x", "robot[1].y", "robot[9].vx", "V", "max_violation", "min_spacing"]
STEP = 0.01


@pytest.fixture(scope="session")
def wine(tmp_path_factory):
    """One wine prefix for the session: its first start (~5 s) is paid once."""
    missing = fmi_hosts.win64_unavailable()
    if missing:
        fmi_hosts.host_unavailable(missing)
    session = fmi_hosts.Wine(tmp_path_factory.mktemp("wineprefix"))
    yield session
    session.close()


@pytest.fixture(scope="session")
def win64_host(wine, tmp_path_factory):
    return fmi_hosts.build_win64_host(tmp_path_factory.mktemp("win64_host"))


@pytest.fixture(scope="session")
def ecos_ready():
    reason = fmi_hosts.ecos_available()
    if reason:
        fmi_hosts.host_unavailable(reason)


@pytest.fixture(scope="session")
def libcosim_ready():
    if not fmi_hosts.libcosim_available():
        fmi_hosts.host_unavailable("libcosimpy is not installed")


def assert_moved(run: fmi_hosts.HostRun) -> None:
    """The comparison is not between two frozen swarms."""
    assert np.ptp(run["robot[1].x"]) > 1e-2 and np.ptp(run["V"]) > 1e-3


# --------------------------------------------------------------------------------------
# The Python FMU


def test_python_fmu_in_libcosim_equals_fmpy(fmu9, libcosim_ready):
    start = {"controller.kp": 12.0, "controller.kij": 30.0}
    cosim = fmi_hosts.run_libcosim(fmu9, 1.0, STEP, [*OUTPUTS, "n_inside"], start_values=start)
    reference = fmi_hosts.run_fmpy(fmu9, 1.0, STEP, [*OUTPUTS, "n_inside"], start_values=start)
    np.testing.assert_allclose(cosim.time, reference.time[1:], rtol=0, atol=1e-12)
    for name in [*OUTPUTS, "n_inside"]:
        np.testing.assert_allclose(cosim[name], reference[name][1:], rtol=1e-9, atol=1e-9, err_msg=name)
    assert_moved(cosim)
    # The start values reached the FMU: the default gains give another trajectory.
    default = fmi_hosts.run_fmpy(fmu9, 1.0, STEP, ["V"])
    assert abs(default.last("V") - cosim.last("V")) > 1e-6


def test_python_fmu_in_ecos_equals_fmpy_to_its_printed_digits(fmu9, ecos_ready):
    ecos = fmi_hosts.run_ecos(fmu9, 0.5, STEP, OUTPUTS)
    reference = fmi_hosts.run_fmpy(fmu9, 0.5, STEP, OUTPUTS)
    assert 0 < ecos.resolution <= 5e-7  # six decimals: a coarser CSV would make the check loose
    np.testing.assert_allclose(ecos.time, reference.time, rtol=0, atol=1e-9)
    for name in OUTPUTS:
        np.testing.assert_allclose(ecos[name], reference[name], rtol=0, atol=ecos.resolution * (1 + 1e-9),
                                   err_msg=name)
    assert_moved(ecos)


def test_ecos_csv_reader_names_columns_with_and_without_instance(tmp_path):
    csv_file = tmp_path / "model.csv"
    csv_file.write_text("iterations, time, swarm::V[REAL], swarm::n_inside[INT]\n"
                        "0, 0, 1.250000, 3\n1, 0.01, 1.125000, 4\n")
    run = fmi_hosts.read_ecos_csv(csv_file)
    np.testing.assert_array_equal(run["swarm::V"], run["V"])
    np.testing.assert_array_equal(run["V"], [1.25, 1.125])
    np.testing.assert_array_equal(run["n_inside"], [3, 4])
    np.testing.assert_array_equal(run.time, [0, 0.01])
    assert run.resolution == pytest.approx(5e-7)
    with pytest.raises(KeyError, match="nothing"):
        fmi_hosts.read_ecos_csv(csv_file, ["nothing"])


# --------------------------------------------------------------------------------------
# The win64 host itself


def test_win64_host_runs_under_wine_and_reports_a_missing_dll(wine, win64_host, tmp_path):
    (tmp_path / "binaries" / "win64").mkdir(parents=True)
    done = wine.run([str(win64_host), fmi_hosts.windows_path(tmp_path), "absent_model", "{guid}", "1.0", "0.1", "0"])
    assert done.returncode == 3, (done.returncode, done.stderr)
    assert "absent_model.dll" in done.stderr


def test_a_missing_host_skips_locally_and_fails_in_ci(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="no such host"):
        fmi_hosts.host_unavailable("no such host")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="no such host"):
        fmi_hosts.host_unavailable("no such host")
