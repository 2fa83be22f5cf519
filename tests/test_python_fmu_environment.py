"""The Python FMU says what it runs on and refuses what it cannot honour, in a plain C host
(tests/native_host/host.c from a clean environment): memory callbacks, the GUID, the
libpython / home / site folders / kernel it uses and every fallback, whole messages, its
platforms and its requirements."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from packaging.requirements import Requirement

from fmi_hosts import host_unavailable
from native_host import hostlib

OUTPUTS = ["robot[1].x", "V"]
DEBIAN_LIBPYTHON = Path(f"/usr/lib/x86_64-linux-gnu/libpython{sys.version_info[0]}.{sys.version_info[1]}.so.1.0")


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    return hostlib.build_host(tmp_path_factory.mktemp("host"))


@pytest.fixture(scope="module")
def fmu_dir(fmu9, tmp_path_factory):
    return hostlib.extract_fmu(fmu9, tmp_path_factory.mktemp("fmu9") / "fmu")


def run(fmu_dir, host, options=(), guid=None, **environment):
    command = hostlib.host_command(fmu_dir, 0.05, 0.01, OUTPUTS, options=options, host=host)
    if guid is not None:
        command[-4] = guid  # ... FMU_DIR MODEL_ID GUID STOP STEP VRS
    return subprocess.run(command, env=hostlib.clean_environment(**environment), capture_output=True,
                          text=True, timeout=300)


def logged(done, status=None):
    """The FMU's messages as (status, category, text); a message may span lines."""
    messages = re.findall(r"^LOG status=(\d) category=(\S+) instance=\S+: (.*?)(?=^LOG |^HOST: |\Z)",
                          done.stderr, flags=re.M | re.S)
    found = [(int(s), c, t.strip()) for s, c, t in messages]
    return [m for m in found if status is None or m[0] == status]


def changed_environment(fmu_dir, tmp_path, **changes):
    """A copy of the extracted FMU whose resources/python_env.json has ``changes``."""
    copy = hostlib.copy_fmu_dir(fmu_dir, tmp_path / "fmu")
    path = copy / "resources" / "python_env.json"
    recorded = json.loads(path.read_text())
    recorded.update(changes)
    path.write_text(json.dumps(recorded))
    return copy


@pytest.fixture(scope="module")
def reference(fmu_dir, host):
    done = run(fmu_dir, host)
    assert done.returncode == 0, done.stderr
    return hostlib.parse_rows(done.stdout)[0]


# ---------------------------------------------------------------------------------- memory


def test_a_host_without_memory_callbacks_is_accepted(fmu_dir, host, reference):
    done = run(fmu_dir, host, ["--memory", "none"])
    assert done.returncode == 0, done.stderr
    np.testing.assert_array_equal(hostlib.parse_rows(done.stdout)[0], reference)
    description = (fmu_dir / "modelDescription.xml").read_text()
    assert 'canNotUseMemoryManagementFunctions="true"' in description


def test_half_a_pair_of_memory_callbacks_is_refused_with_a_message(fmu_dir, host):
    done = run(fmu_dir, host, ["--memory", "allocate-only"])
    assert done.returncode == hostlib.EXIT_INSTANTIATE_FAILED
    assert "only one of allocateMemory and freeMemory" in done.stderr


# ---------------------------------------------------------------------------------- GUID


def test_a_wrong_guid_is_refused_with_both_guids_named(fmu_dir, host, tmp_path):
    info = hostlib.read_fmu_info(fmu_dir)
    done = run(fmu_dir, host, guid="{00000000-0000-0000-0000-000000000000}")
    assert done.returncode == hostlib.EXIT_INSTANTIATE_FAILED, done.stderr
    [(status, _, text)] = logged(done, 3)
    assert "GUID '{00000000-0000-0000-0000-000000000000}' is not this FMU's" in text
    assert info.guid in text and "python_env.json" in text
    # without the record the modelDescription.xml next to resources/ decides
    unrecorded = changed_environment(fmu_dir, tmp_path, guid=None)
    done = run(unrecorded, host, guid="another")
    assert done.returncode == hostlib.EXIT_INSTANTIATE_FAILED
    assert f"({info.guid!r} in {unrecorded / 'modelDescription.xml'})" in done.stderr
    assert run(unrecorded, host).returncode == 0


# ---------------------------------------------------------------------------------- what it runs on


def test_debug_logging_names_libpython_home_site_folders_packages_and_kernel(fmu_dir, host):
    recorded = json.loads((fmu_dir / "resources" / "python_env.json").read_text())
    quiet = run(fmu_dir, host)
    assert quiet.returncode == 0 and logged(quiet) == []  # nothing to warn about, no debug logging
    done = run(fmu_dir, host, ["--debug-logging"])
    assert done.returncode == 0, done.stderr
    text = "\n".join(t for _, _, t in logged(done, 0))
    assert f"libpython in use: {recorded['libpython']}" in text
    assert f"PYTHONHOME: {recorded['home']} (python_env.json)" in text
    assert f"site directories added from python_env.json: ['{recorded['paths'][0]}'" in text
    numpy_folder = str(Path(np.__file__).resolve().parent.parent)
    assert f"numpy {np.__version__} from {numpy_folder}" in text
    assert re.search(r"kernel: numba [\d.]+ ", text)
    assert "the swarm steps on the numba path" in text
    assert logged(done, 1) == []


def test_a_missing_recorded_environment_is_a_warning_naming_what_is_used(fmu_dir, host, tmp_path):
    recorded = json.loads((fmu_dir / "resources" / "python_env.json").read_text())
    moved = changed_environment(fmu_dir, tmp_path, paths=["/nonexistent/venv/site-packages"])
    done = run(moved, host, REGIONFORM_PYTHONPATH=":".join(recorded["paths"]))
    assert done.returncode == 0, done.stderr
    warnings = [t for _, c, t in logged(done, 1)]
    assert all(c == "logStatusWarning" for _, c, _ in logged(done, 1))
    assert any("recorded site directory missing: /nonexistent/venv/site-packages" in w for w in warnings)
    assert any(w.startswith("numpy ") and "not from the recorded environment" in w for w in warnings)


def test_no_numba_is_a_warning(fmu_dir, host, tmp_path):
    blocker = tmp_path / "no_numba"
    blocker.mkdir()
    (blocker / "numba.py").write_text("raise ImportError('numba hidden for this test')\n")
    done = run(fmu_dir, host, REGIONFORM_PYTHONPATH=str(blocker))
    assert done.returncode == 0, done.stderr
    assert any("numba is not importable" in t for _, _, t in logged(done, 1)), done.stderr


def test_the_recorded_home_is_used_only_with_the_recorded_libpython(fmu_dir, host, tmp_path):
    if not DEBIAN_LIBPYTHON.is_file():  # the fallback this test needs besides the recorded one
        host_unavailable(f"{DEBIAN_LIBPYTHON} is missing (Debian's libpython{sys.version_info[0]}.{sys.version_info[1]})")
    recorded = json.loads((fmu_dir / "resources" / "python_env.json").read_text())
    moved = changed_environment(fmu_dir, tmp_path, libpython="/nonexistent/libpython.so.1.0")
    done = run(moved, host)
    warnings = "\n".join(t for _, _, t in logged(done, 1))
    assert "recorded libpython /nonexistent/libpython.so.1.0 cannot be loaded" in warnings, done.stderr
    assert f"recorded Python home {recorded['home']} not used: it belongs to the recorded libpython" in warnings
    assert "init_fs_encoding" not in done.stderr
    # a home that is gone is not passed on either
    gone = changed_environment(fmu_dir, tmp_path / "gone", home="/nonexistent/python/home")
    done = run(gone, host)
    assert done.returncode == 0, done.stderr
    assert any("recorded Python home /nonexistent/python/home is missing" in t for _, _, t in logged(done, 1))


# ---------------------------------------------------------------------------------- whole messages


def fake_libpython(folder: Path, version: str) -> Path:
    """A shared library with every symbol the wrapper resolves; Py_GetVersion says ``version``."""
    header = (hostlib.REPO / "fmu_src" / "native" / "python_runtime.h").read_text()
    names = sorted(set(re.findall(r"X\((\w+)\)", header[header.index("#define PYTHON_API"):])))
    source = folder / "fake.c"
    stubs = [f"void {name}(void) {{}}" for name in names if name != "Py_GetVersion"]
    source.write_text("\n".join(stubs) + f"\nconst char *Py_GetVersion(void) {{ return {json.dumps(version)}; }}\n"
                      "char _Py_NoneStruct[64];\n")
    library = folder / "libpython-fake.so"
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(library), str(source)], check=True)
    return library


def test_a_wrong_libpython_version_is_reported_in_full(fmu_dir, host, tmp_path):
    version = "3.99.1 (main, May  9 2031, 12:00:00) [GCC 99.1.0 with a description far longer than twenty characters]"
    done = run(fmu_dir, host, REGIONFORM_LIBPYTHON=str(fake_libpython(tmp_path, version)))
    assert done.returncode == hostlib.EXIT_INSTANTIATE_FAILED
    assert f"libpython is Python {version} but the wrapper was compiled for" in done.stderr


def test_long_messages_are_not_cut(fmu_dir, host, tmp_path):
    long_folder = "/nonexistent/" + "/".join(["a-long-folder-name"] * 400)  # ~7.6 kB
    broken = hostlib.copy_fmu_dir(fmu_dir, tmp_path / "fmu")
    (broken / "resources" / "slavemodule.txt").write_text("regionform_no_such_slave_module\n")
    done = run(broken, host, REGIONFORM_PYTHONPATH=long_folder + ":" + long_folder + "2")
    assert done.returncode == hostlib.EXIT_INSTANTIATE_FAILED
    assert long_folder + "2" in done.stderr  # the report ends with sys.path, after both
    assert "No module named 'regionform_no_such_slave_module'" in done.stderr


# ---------------------------------------------------------------------------------- platforms, requirements


def test_only_platforms_with_a_project_built_binary(fmu9):
    with zipfile.ZipFile(fmu9) as archive:
        names = archive.namelist()
        recorded = json.loads(archive.read("resources/python_env.json"))
    binaries = sorted(n for n in names if n.startswith("binaries/") and not n.endswith("/"))
    assert recorded["guid"]  # the wrapper was installed
    assert len(binaries) == 1 and re.fullmatch(r"binaries/linux64/regionform_n9_\w+\.so", binaries[0]), binaries
    assert not any("win64" in n or n.endswith(".dll") for n in names)
    from fmpy import supported_platforms

    assert supported_platforms(str(fmu9)) == ["linux64"]


def test_requirements_are_ranges_that_the_installed_versions_satisfy(fmu9):
    from importlib import metadata

    with zipfile.ZipFile(fmu9) as archive:
        text = archive.read("resources/requirements.txt").decode()
    requirements = [Requirement(line.split("#")[0]) for line in text.splitlines() if line.split("#")[0].strip()]
    assert {r.name for r in requirements} == {"numpy", "scipy", "numba"}
    for requirement in requirements:
        installed = metadata.version(requirement.name)
        operators = {s.operator for s in requirement.specifier}
        assert operators == {">=", "<"}, requirement  # a range, not a pin
        assert requirement.specifier.contains(installed), (requirement, installed)
        lower = next(s.version for s in requirement.specifier if s.operator == ">=")
        assert lower != installed  # the project's declared floor, not this machine's version
