"""The FMU in the third-party FMI hosts users run it in: OSP libcosim, Vico's ecos, and a
win64 C host under wine, each started from a clean environment (tests/fmi_hosts.py).

Every host's numbers are compared with fmpy's for the same FMU and the same steps. The hosts
are installed by .ci/run; locally a missing one skips, in CI it fails.
"""

from __future__ import annotations

import re
import subprocess
import zipfile

import numpy as np
import pytest

import fmi_hosts
from native_host import hostlib
from regionform.fmi import native_build
from regionform.fmi.fmu_build import build_fmu

OUTPUTS = ["robot[1].x", "robot[1].y", "robot[9].vx", "V", "max_violation", "min_spacing"]
STEP = 0.01
FMUS = ["fmu9", "native_fmu9"]  # the Python runtime's FMU and the native runtime's


@pytest.fixture(scope="session")
def native_fmu9(tmp_path_factory):
    return build_fmu(9, tmp_path_factory.mktemp("native9") / "native9.fmu", runtime="native")


@pytest.fixture(scope="session")
def native_fmu9_dir(native_fmu9, tmp_path_factory):
    return hostlib.extract_fmu(native_fmu9, tmp_path_factory.mktemp("native9_unzipped") / "fmu")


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
# Both runtimes' FMUs in libcosim and ecos


@pytest.mark.parametrize("fmu_fixture", FMUS)
def test_fmu_in_libcosim_equals_fmpy(fmu_fixture, request, libcosim_ready):
    fmu = request.getfixturevalue(fmu_fixture)
    start = {"controller.kp": 12.0, "controller.kij": 30.0}
    cosim = fmi_hosts.run_libcosim(fmu, 1.0, STEP, [*OUTPUTS, "n_inside"], start_values=start)
    reference = fmi_hosts.run_fmpy(fmu, 1.0, STEP, [*OUTPUTS, "n_inside"], start_values=start)
    np.testing.assert_allclose(cosim.time, reference.time[1:], rtol=0, atol=1e-12)
    for name in [*OUTPUTS, "n_inside"]:
        np.testing.assert_allclose(cosim[name], reference[name][1:], rtol=1e-9, atol=1e-9, err_msg=name)
    assert_moved(cosim)
    # The start values reached the FMU: the default gains give another trajectory.
    default = fmi_hosts.run_fmpy(fmu, 1.0, STEP, ["V"])
    assert abs(default.last("V") - cosim.last("V")) > 1e-6


@pytest.mark.parametrize("fmu_fixture", FMUS)
def test_fmu_in_ecos_equals_fmpy_to_its_printed_digits(fmu_fixture, request, ecos_ready):
    fmu = request.getfixturevalue(fmu_fixture)
    ecos = fmi_hosts.run_ecos(fmu, 0.5, STEP, OUTPUTS)
    reference = fmi_hosts.run_fmpy(fmu, 0.5, STEP, OUTPUTS)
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


def test_a_missing_host_skips_locally_and_fails_in_ci(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="no such host"):
        fmi_hosts.host_unavailable("no such host")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="no such host"):
        fmi_hosts.host_unavailable("no such host")


# --------------------------------------------------------------------------------------
# The native FMU's win64 DLL


def test_native_win64_dll_under_wine_equals_the_linux64_library(native_fmu9_dir, wine, win64_host):
    start = {"controller.kp": 12.0, "region.r2": 1.6}
    windows = fmi_hosts.run_win64_host(wine, win64_host, native_fmu9_dir, 1.0, STEP, OUTPUTS, start)
    info = hostlib.read_fmu_info(native_fmu9_dir)
    settings = [part for name, value in start.items() for part in ("--set", f"{info.value_references[name]}={value!r}")]
    linux = hostlib.run_host(native_fmu9_dir, 1.0, STEP, OUTPUTS, options=settings)
    assert windows.time.shape == (101,)
    np.testing.assert_allclose(np.column_stack([windows.time, *(windows[n] for n in OUTPUTS)]), linux,
                               rtol=1e-12, atol=1e-12)
    assert_moved(windows)
    assert not re.search(r"status=[1-4]", windows.log), windows.log


def test_native_win64_dll_needs_only_windows_system_libraries(native_fmu9_dir):
    dll = next((native_fmu9_dir / "binaries" / "win64").glob("*.dll"))
    assert dll.stem == hostlib.read_fmu_info(native_fmu9_dir).model_identifier
    objdump = fmi_hosts.MINGW_GCC.replace("-gcc", "-objdump")
    dump = subprocess.run([objdump, "-p", str(dll)], capture_output=True, text=True, check=True).stdout
    imported = set(re.findall(r"DLL Name: (\S+)", dump))
    assert imported and imported <= {"KERNEL32.dll", "msvcrt.dll"}, imported  # no libgcc or winpthread DLL
    exported = set(re.findall(r"^\s+\[\s*\d+\] (\w+)$", dump, flags=re.M))
    assert "fmi2DoStep" in exported and all(name.startswith("fmi2") for name in exported), exported
    assert "<code>binaries/win64</code> only KERNEL32" in (native_fmu9_dir / "documentation" / "index.html").read_text()


@pytest.mark.parametrize("name, value", [("region.r2", 0.5), ("simulation.step", -1e-7)])
def test_native_win64_dll_reports_bad_parameters_like_linux64(native_fmu9_dir, wine, win64_host, name, value):
    """Same status and the same one-line message, whose number reads back as the value set
    (msvcrt's own printf would write a three-digit exponent: -1.0000000000000000e-007)."""
    windows = wine.run(fmi_hosts.win64_host_command(win64_host, native_fmu9_dir, 0.1, STEP, ["V"], {name: value}))
    reference = hostlib.read_fmu_info(native_fmu9_dir).value_references[name]
    linux = hostlib.run_host_process(native_fmu9_dir, 0.1, STEP, ["V"], options=["--set", f"{reference}={value!r}"])

    def messages(stderr):
        return [line.split(": ", 1)[1] for line in stderr.splitlines() if line.startswith("LOG status=3")]

    assert windows.returncode == linux.returncode == hostlib.EXIT_STATUS_BASE + 3, (windows.stderr, linux.stderr)
    assert messages(windows.stderr) == messages(linux.stderr) != []
    message = messages(windows.stderr)[0]
    printed = re.search(r"got (\S+?)\)?$", message)
    assert f"{name}: " in message and printed and float(printed[1]) == value, message


def test_build_without_the_cross_compiler_gives_linux64_and_says_what_it_left_out(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(native_build, "WIN64_CC", "no-such-x86_64-w64-mingw32-gcc")
    fmu = build_fmu(2, tmp_path / "n2.fmu", runtime="native")
    said = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(said) == 1 and "no-such-x86_64-w64-mingw32-gcc" in said[0] and "binaries/win64" in said[0], said
    with zipfile.ZipFile(fmu) as archive:
        names = archive.namelist()
        assert "this build has no win64 binary" in archive.read("documentation/index.html").decode()
    binaries = [n for n in names if n.startswith("binaries/")]
    assert len(binaries) == 1 and re.fullmatch(r"binaries/linux64/\w+\.so", binaries[0]), binaries
    assert any(n.startswith("sources/") for n in names)
    assert fmi_hosts.run_fmpy(fmu, 0.1, STEP, ["V"]).last("V") > 0

