"""The FMU's native wrapper in a non-Python FMI 2.0 host (issue 4).

A C host (tests/native_host/host.c) dlopens the FMU's binary RTLD_NOW | RTLD_LOCAL from an
environment holding only PATH, as FMI Library based tools do. The FMU under test is a small
numpy pythonfmu slave (tests/native_host/native_oscillator.py) patched with
``install_wrapper``; the helpers in hostlib.py take any FMU, so the real one can be run the
same way once build_fmu.py exists.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("native_hostlib", HERE / "native_host" / "hostlib.py")
hostlib = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = hostlib  # dataclasses look their module up here
_spec.loader.exec_module(hostlib)

from regionform.errors import FMUError, ParameterError  # noqa: E402

build_native = hostlib.load_build_native()
_bootstrap_spec = importlib.util.spec_from_file_location("native_bootstrap", build_native.BOOTSTRAP_SOURCE)
bootstrap = importlib.util.module_from_spec(_bootstrap_spec)
_bootstrap_spec.loader.exec_module(bootstrap)

OUTPUTS = ["position", "velocity", "energy"]
VR_FAIL_AT = "fail_at"
VR_DISCARD_AT = "discard_at"
VALGRIND = "/usr/bin/valgrind"
FMI2_FUNCTIONS = [
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate",
    "fmi2FreeInstance", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset", "fmi2GetReal", "fmi2GetInteger",
    "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean",
    "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
    "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives",
    "fmi2GetRealOutputDerivatives", "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus",
    "fmi2GetRealStatus", "fmi2GetIntegerStatus", "fmi2GetBooleanStatus", "fmi2GetStringStatus",
]


# --------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="module")
def host_exe(tmp_path_factory):
    return hostlib.build_host(tmp_path_factory.mktemp("host"))


@pytest.fixture(scope="module")
def fixture_fmu(tmp_path_factory):
    return hostlib.build_fixture_fmu(tmp_path_factory.mktemp("fmu"))


@pytest.fixture(scope="module")
def fmu_dir(fixture_fmu, tmp_path_factory):
    return hostlib.extract_fmu(fixture_fmu, tmp_path_factory.mktemp("extracted") / "fmu")


@pytest.fixture(scope="module")
def info(fmu_dir):
    return hostlib.read_fmu_info(fmu_dir)


@pytest.fixture(scope="module", autouse=True)
def valgrind_run(request, tmp_path_factory):
    """Start the (slow) valgrind run in the background so it overlaps the other tests."""
    fmu = request.getfixturevalue("fmu_dir")
    host = request.getfixturevalue("host_exe")
    if not os.access(VALGRIND, os.X_OK):
        yield None
        return
    log = tmp_path_factory.mktemp("valgrind") / "valgrind.log"
    command = hostlib.host_command(fmu, 0.2, 0.1, OUTPUTS, options=["--replay"], host=host)
    environment = hostlib.clean_environment(PYTHONMALLOC="malloc", OPENBLAS_NUM_THREADS="1")
    process = subprocess.Popen(
        [VALGRIND, "--error-exitcode=99", "--num-callers=60", f"--log-file={log}", *command],
        env=environment, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    yield process, log
    if process.poll() is None:
        process.kill()
        process.communicate()


@pytest.fixture(scope="module")
def reference(fmu_dir, host_exe):
    """One clean single-instance run on the grid t = 0, 0.1, ..., 1 (time + OUTPUTS)."""
    return rows(run(fmu_dir, host_exe, 1.0, 0.1))


def run(fmu_dir, host_exe, stop, step, names=OUTPUTS, options=(), **environment):
    return hostlib.run_host_process(fmu_dir, stop, step, names, options=options,
                                    env=hostlib.clean_environment(**environment), host=host_exe)


def set_option(info, name, value):
    return ["--set", f"{info.value_references[name]}={value!r}"]


def rows(done, instance=0):
    assert done.returncode == 0, done.stderr
    return hostlib.parse_rows(done.stdout)[instance]


# --------------------------------------------------------------------------------------
# The library itself


def test_wrapper_has_no_undefined_python_symbols_and_exports_fmi2(fmu_dir, info):
    library = fmu_dir / "binaries" / "linux64" / f"{info.model_identifier}.so"
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(library)],
                               capture_output=True, text=True, check=True).stdout
    symbols = [line.split()[-1] for line in undefined.splitlines() if line.strip()]
    assert symbols, "nm listed nothing: the check would pass vacuously"
    assert not [s for s in symbols if s.startswith(("Py", "_Py"))]
    needed = subprocess.run(["readelf", "-d", str(library)], capture_output=True, text=True,
                            check=True).stdout
    assert "libpython" not in needed
    defined = subprocess.run(["nm", "-D", "--defined-only", str(library)],
                             capture_output=True, text=True, check=True).stdout
    exported = {line.split()[-1] for line in defined.splitlines() if line.strip()}
    assert set(FMI2_FUNCTIONS) <= exported
    # Internal helpers stay hidden so two FMUs in one process cannot interpose each other.
    assert not [s for s in exported if not s.startswith("fmi2") and not s.startswith("_")]


def test_recorded_environment_points_at_this_interpreter(fmu_dir):
    recorded = json.loads((fmu_dir / "resources" / "python_env.json").read_text())
    assert recorded["version"] == f"{sys.version_info[0]}.{sys.version_info[1]}"
    assert recorded["home"] == sys.base_prefix
    assert recorded["libpython"] and Path(recorded["libpython"]).is_file()
    assert Path(recorded["libpython"]).name.startswith(f"libpython{recorded['version']}")
    numpy_parent = str(Path(np.__file__).resolve().parent.parent)
    assert numpy_parent in recorded["paths"]
    assert recorded["missing_modules"] == []


def test_compile_wrapper_reports_a_missing_compiler(tmp_path):
    with pytest.raises(FMUError, match="no-such-compiler-xyz"):
        build_native.compile_wrapper(tmp_path / "w.so", cc="no-such-compiler-xyz")


def test_compile_wrapper_reports_missing_python_headers(tmp_path, monkeypatch):
    paths = dict(build_native.sysconfig.get_paths())
    paths["include"] = str(tmp_path / "no-headers-here")
    monkeypatch.setattr(build_native.sysconfig, "get_paths", lambda: paths)
    with pytest.raises(FMUError, match="Python headers"):
        build_native.compile_wrapper(tmp_path / "w.so")


def test_unknown_keyword_arguments_are_parameter_errors(tmp_path):
    with pytest.raises(ParameterError, match="did you mean 'so_path'") as caught:
        build_native.install_wrapper(tmp_path / "x.fmu", "Model", so_pth=None)
    assert caught.value.key == "so_pth"


def test_install_wrapper_rejects_bad_parameters(tmp_path, fixture_fmu):
    with pytest.raises(ParameterError) as caught:
        build_native.install_wrapper(fixture_fmu, "not an identifier")
    assert caught.value.key == "model_identifier"
    with pytest.raises(ParameterError) as caught:
        build_native.install_wrapper(fixture_fmu, "SomeOtherModel")
    assert caught.value.key == "model_identifier" and "NativeOscillator" in str(caught.value)
    with pytest.raises(ParameterError) as caught:
        build_native.install_wrapper(tmp_path / "missing.fmu", "NativeOscillator")
    assert caught.value.key == "fmu_path"


names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789", min_size=1, max_size=12)


@settings(max_examples=30, deadline=None)
@given(
    entries=st.dictionaries(st.tuples(st.sampled_from(["resources", "documentation", "sources"]), names),
                            st.binary(max_size=300), max_size=6),
    old_binary=st.binary(min_size=1, max_size=64),
)
def test_install_wrapper_replaces_only_the_binary_and_environment(tmp_path_factory, entries,
                                                                  old_binary):
    folder = tmp_path_factory.mktemp("zip")
    fmu = folder / "model.fmu"
    new_binary = folder / "wrapper.so"
    new_binary.write_bytes(b"\x7fELF-not-really" + old_binary[::-1])
    description = ('<fmiModelDescription fmiVersion="2.0" modelName="M" guid="g">'
                   '<CoSimulation modelIdentifier="Model"/></fmiModelDescription>')
    original = {f"{top}/{name}": data for (top, name), data in entries.items()}
    original["modelDescription.xml"] = description.encode()
    original["binaries/linux64/Model.so"] = old_binary
    original["binaries/win64/Model.dll"] = old_binary
    original["resources/python_env.json"] = b"stale"
    with zipfile.ZipFile(fmu, "w") as archive:
        for name, data in original.items():
            archive.writestr(name, data)
    build_native.install_wrapper(fmu, "Model", so_path=new_binary)
    with zipfile.ZipFile(fmu) as archive:
        patched = {name: archive.read(name) for name in archive.namelist()}
        mode = archive.getinfo("binaries/linux64/Model.so").external_attr >> 16
    assert len(patched) == len(set(patched))
    # pythonfmu's win64 DLL is not the wrapper: the FMU keeps only the platform built here
    assert patched.keys() == original.keys() - {"binaries/win64/Model.dll"}
    for name, data in original.items():
        if name not in ("binaries/linux64/Model.so", "resources/python_env.json", "binaries/win64/Model.dll"):
            assert patched[name] == data, name
    assert patched["binaries/linux64/Model.so"] == new_binary.read_bytes()
    recorded = json.loads(patched["resources/python_env.json"])
    assert recorded["home"] == sys.base_prefix and recorded["guid"] == "g"
    assert mode & 0o111
    assert list(folder.glob("*.partial")) == []


# --------------------------------------------------------------------------------------
# The Python half (bootstrap.py), run in this interpreter


@settings(max_examples=100, deadline=None)
@given(message=st.text(max_size=80), exception_type=st.sampled_from([ValueError, KeyError, ZeroDivisionError, RuntimeError]))
def test_exception_description_is_one_line_naming_the_type(message, exception_type):
    try:
        raise exception_type(message)
    except exception_type as caught:
        one_line, full = bootstrap.describe_exception(type(caught), caught, caught.__traceback__)
    assert "\n" not in one_line and "\r" not in one_line
    assert one_line.startswith(exception_type.__qualname__)
    assert " ".join(str(exception_type(message)).split()) in one_line
    assert full.startswith("Traceback") and exception_type.__qualname__ in full


@settings(max_examples=50, deadline=None)
@given(overrides=st.lists(st.sampled_from(["/x/a", "/x/b", "/x/c", "/x/d"]), max_size=4))
def test_sys_path_preparation_prepends_overrides_in_order_and_only_once(overrides, tmp_path_factory):
    resources = str(tmp_path_factory.mktemp("resources"))
    before = ["/std/lib", "/std/lib-dynload"]
    saved = sys.path[:]
    try:
        sys.path[:] = before
        bootstrap.prepare_sys_path(resources, os.pathsep.join(overrides), True)
        first = sys.path[:]
        bootstrap.prepare_sys_path(resources, os.pathsep.join(overrides), True)
        bootstrap.add_resources(resources)
        assert sys.path == first
    finally:
        sys.path[:] = saved
    unique = list(dict.fromkeys(overrides))
    assert first == [resources, *unique, *before]


def test_log_queue_drain_empties_the_queue_and_keeps_order():
    from pythonfmu.logmsg import LogMsg

    queue = [LogMsg(0, None, "first"), LogMsg(3, "logStatusError", "second")]
    assert bootstrap.drain(queue) == [(0, "", "first", False), (3, "logStatusError", "second", False)]
    assert queue == []


# --------------------------------------------------------------------------------------
# The C host


def test_twenty_clean_runs_all_exit_zero_with_identical_output(fmu_dir, host_exe, reference):
    with ThreadPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(lambda _: run(fmu_dir, host_exe, 1.0, 0.1), range(20)))
    codes = [done.returncode for done in runs]
    assert codes == [0] * 20, runs[next(i for i, c in enumerate(codes) if c)].stderr
    assert len({done.stdout for done in runs}) == 1
    np.testing.assert_array_equal(rows(runs[0]), reference)
    assert reference.shape == (11, 1 + len(OUTPUTS))


def test_host_output_equals_fmpy_simulate_fmu(fixture_fmu, fmu_dir, host_exe, tmp_path):
    stop, step = 5.0, 0.05
    native = rows(run(fmu_dir, host_exe, stop, step))
    saved = tmp_path / "fmpy.npy"
    code = (
        "import numpy as np, fmpy\n"
        f"r = fmpy.simulate_fmu({str(fixture_fmu)!r}, stop_time={stop!r}, output_interval={step!r}, "
        f"output={OUTPUTS!r})\n"
        f"np.save({str(saved)!r}, np.column_stack([r['time']] + [r[n] for n in {OUTPUTS!r}]))\n"
    )
    # A fresh interpreter: a Python host whose sys.modules never saw the fixture module.
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    reference = np.load(saved)
    assert native.shape == reference.shape == (101, 1 + len(OUTPUTS))
    np.testing.assert_allclose(native, reference, rtol=0, atol=1e-12)
    assert abs(native[-1, 1] - 1.0) > 0.1  # the oscillator really moved


def test_two_instances_interleaved_in_one_process(fmu_dir, host_exe, reference):
    single = reference
    done = run(fmu_dir, host_exe, 1.0, 0.1, options=["--instances", "2"])
    both = hostlib.parse_rows(done.stdout)
    assert done.returncode == 0, done.stderr
    np.testing.assert_array_equal(both[0], single)
    np.testing.assert_array_equal(both[1], single)
    # Different parameters per instance would need per-instance --set; the same slave class
    # with two live objects at once is what matters here.


def test_two_instances_in_two_host_threads(fmu_dir, host_exe, reference):
    single = reference
    done = run(fmu_dir, host_exe, 1.0, 0.1, options=["--instances", "2", "--threads"])
    both = hostlib.parse_rows(done.stdout)
    assert done.returncode == 0, done.stderr
    np.testing.assert_array_equal(both[0], single)
    np.testing.assert_array_equal(both[1], single)


def test_state_saved_serialised_and_restored_replays_bit_identically(fmu_dir, host_exe, reference):
    done = run(fmu_dir, host_exe, 1.0, 0.1, options=["--replay"])
    first, replay = rows(done, 0), rows(done, 1)
    assert first.shape == (11, 4) and replay.shape == (5, 4)
    np.testing.assert_array_equal(replay, first[-5:])
    np.testing.assert_array_equal(first, reference)


def test_python_exception_in_do_step_is_fmi2_error_with_the_message(fmu_dir, host_exe, info):
    done = run(fmu_dir, host_exe, 0.5, 0.1, options=set_option(info, VR_FAIL_AT, 0.25))
    assert done.returncode == hostlib.EXIT_STATUS_BASE + 3, done.stderr  # fmi2Error, not Fatal
    assert re.search(r"LOG status=3 category=logStatusError instance=instance0: do_step raised "
                     r"ZeroDivisionError: fixture failure requested at t = 0\.3", done.stderr)
    assert "Traceback" not in done.stderr  # only with debug logging
    assert len(hostlib.parse_rows(done.stdout)[0]) == 4  # t = 0 .. 0.3, then the failure

    debug = run(fmu_dir, host_exe, 0.5, 0.1,
                options=["--debug-logging", *set_option(info, VR_FAIL_AT, 0.25)])
    assert debug.returncode == hostlib.EXIT_STATUS_BASE + 3
    assert re.search(r"category=logAll .*Traceback \(most recent call last\)", debug.stderr)
    assert "native_oscillator.py" in debug.stderr


def test_instance_survives_an_exception_and_resets(fmu_dir, host_exe, info, reference):
    clean = reference[:6]
    done = run(fmu_dir, host_exe, 0.5, 0.1,
               options=["--reset-on-error", *set_option(info, VR_FAIL_AT, 0.25)])
    assert done.returncode == 0, done.stderr
    assert "do_step raised ZeroDivisionError" in done.stderr
    np.testing.assert_array_equal(rows(done, 1), clean)  # fmi2Reset restored start values


def test_do_step_returning_false_is_fmi2_discard(fmu_dir, host_exe, info):
    done = run(fmu_dir, host_exe, 0.5, 0.1, options=set_option(info, VR_DISCARD_AT, 0.25))
    assert done.returncode == hostlib.EXIT_STATUS_BASE + 2, done.stderr
    assert "category=logStatusDiscard instance=instance0: discarding the step at t = 0.3" in done.stderr


def test_resource_folder_with_space_percent_and_unicode(fmu_dir, host_exe, tmp_path, reference):
    odd = hostlib.copy_fmu_dir(fmu_dir, tmp_path / "an FMU 100% ü")
    np.testing.assert_array_equal(rows(run(odd, host_exe, 0.3, 0.1)), reference[:4])


def test_environment_variables_override_the_recorded_environment(fmu_dir, host_exe, tmp_path,
                                                                   reference):
    recorded = json.loads((fmu_dir / "resources" / "python_env.json").read_text())
    moved = hostlib.copy_fmu_dir(fmu_dir, tmp_path / "fmu")
    (moved / "resources" / "python_env.json").unlink()  # as if the FMU came from elsewhere
    done = run(moved, host_exe, 0.3, 0.1, REGIONFORM_LIBPYTHON=recorded["libpython"],
               REGIONFORM_PYTHONHOME=recorded["home"],
               REGIONFORM_PYTHONPATH=os.pathsep.join(recorded["paths"]))
    np.testing.assert_array_equal(rows(done), reference[:4])


# --------------------------------------------------------------------------------------
# Failing to start: a clear message through the logger, NULL, no crash


def test_missing_module_is_reported_with_what_was_tried(fmu_dir, host_exe, tmp_path):
    broken = hostlib.copy_fmu_dir(fmu_dir, tmp_path / "fmu")
    module = broken / "resources" / "native_oscillator.py"
    module.write_text("import regionform_no_such_module_for_tests\n" + module.read_text())
    recorded = json.loads((broken / "resources" / "python_env.json").read_text())
    done = run(broken, host_exe, 0.3, 0.1, REGIONFORM_PYTHONPATH="/nonexistent/extra/path")
    assert done.returncode == hostlib.EXIT_INSTANTIATE_FAILED, done.stderr
    assert done.stdout == ""
    log = done.stderr
    assert "ModuleNotFoundError: No module named 'regionform_no_such_module_for_tests'" in log
    assert "/nonexistent/extra/path" in log
    assert recorded["libpython"] in log
    for entry in recorded["paths"]:
        assert entry in log
    assert "HOST: fmi2Instantiate returned NULL" in log


def test_missing_libpython_is_reported_with_what_was_tried(fmu_dir, host_exe):
    done = run(fmu_dir, host_exe, 0.3, 0.1, REGIONFORM_LIBPYTHON="/nonexistent/libpython3.so")
    assert done.returncode == hostlib.EXIT_INSTANTIATE_FAILED, done.stderr
    assert "/nonexistent/libpython3.so (REGIONFORM_LIBPYTHON)" in done.stderr
    assert "cannot open shared object file" in done.stderr
    assert "cannot start Python" in done.stderr


def test_missing_python_home_is_reported_not_aborted(fmu_dir, host_exe):
    done = run(fmu_dir, host_exe, 0.3, 0.1, options=["--instances", "2"],
               REGIONFORM_PYTHONHOME="/nonexistent/python/home")
    assert done.returncode == hostlib.EXIT_INSTANTIATE_FAILED, done.stderr
    assert "PYTHONHOME: /nonexistent/python/home (REGIONFORM_PYTHONHOME)" in done.stderr
    assert "Py_InitializeFromConfig failed" in done.stderr


# --------------------------------------------------------------------------------------
# fmpy still accepts it


def test_fmpy_validates_the_patched_fmu(fixture_fmu):
    from fmpy.validation import validate_fmu

    problems = validate_fmu(str(fixture_fmu))
    # pythonfmu leaves ModelStructure/InitialUnknowns empty; build_fmu.py adds it for the
    # real FMU. Nothing else may be wrong.
    assert all("InitialUnknowns does not contain the expected set of variables" in p
               for p in problems), problems


# --------------------------------------------------------------------------------------
# valgrind


VALGRIND_ERROR = re.compile(r"^(Invalid (read|write|free)|Mismatched free|Source and destination overlap"
                            r"|Conditional jump|Use of uninitialised|Syscall param)")


def errors_in_library(log_text: str, library_name: str) -> list[str]:
    """valgrind error reports that involve ``library_name``.

    An invalid read/write/free with any stack frame in the library counts; any other error
    counts when its innermost frame is in the library. Python's own noise (errors raised
    inside libpython below our calls, e.g. uninitialised reads in its integer cache) does not.
    """
    found = []
    for block in re.split(r"\n==\d+== ?\n", log_text):
        lines = [re.sub(r"^==\d+== ?", "", line) for line in block.splitlines()]
        lines = [line for line in lines if line.strip()]
        if not lines or not VALGRIND_ERROR.match(lines[0]):
            continue
        frames = []
        for line in lines[1:]:
            if not re.match(r"\s+(at|by) 0x", line):
                break  # "Address ... alloc'd at": allocation frames are not the culprit
            frames.append(line)
        invalid_access = lines[0].startswith(("Invalid", "Mismatched"))
        if (invalid_access and any(library_name in f for f in frames)) or \
                (frames and library_name in frames[0]):
            found.append("\n".join(lines))
    return found


def test_errors_in_library_finds_wrapper_frames_and_ignores_python_noise():
    noise = ("==1== Conditional jump or move depends on uninitialised value(s)\n"
             "==1==    at 0x50BE4DA: maybe_small_long (longobject.c:71)\n"
             "==1==    by 0x4F22688: ensure_python (in /x/binaries/linux64/M.so)\n==1== \n")
    ours = ("==1== Invalid read of size 8\n"
            "==1==    at 0x50BE4DA: PyObject_GetAttrString (object.c:7)\n"
            "==1==    by 0x4F2127A: call_method (in /x/binaries/linux64/M.so)\n"
            "==1==  Address 0x6a54e11 is 1 bytes inside a block of size 8 alloc'd\n==1== \n")
    alloc_only = ("==1== Invalid write of size 1\n"
                  "==1==    at 0x50BE4DA: memcpy (string.c:1)\n"
                  "==1==  Address 0x1 is 0 bytes after a block of size 8 alloc'd\n"
                  "==1==    by 0x4F2127A: copy_string (in /x/binaries/linux64/M.so)\n==1== \n")
    assert errors_in_library(noise + ours + alloc_only, "M.so") == [
        "Invalid read of size 8\n   at 0x50BE4DA: PyObject_GetAttrString (object.c:7)\n"
        "   by 0x4F2127A: call_method (in /x/binaries/linux64/M.so)\n"
        " Address 0x6a54e11 is 1 bytes inside a block of size 8 alloc'd"
    ]


def test_valgrind_finds_no_invalid_access_in_the_wrapper(valgrind_run, info, reference):
    assert valgrind_run is not None, f"{VALGRIND} is missing (CI installs Debian's valgrind)"
    process, log = valgrind_run
    stdout, stderr = process.communicate(timeout=600)
    # 99 = valgrind saw errors somewhere (Python's own noise counts); the host itself is OK.
    assert process.returncode in (0, 99), stderr
    text = log.read_text()
    assert "ERROR SUMMARY" in text
    library = f"binaries/linux64/{info.model_identifier}.so"
    assert errors_in_library(text, library) == []
    replayed = hostlib.parse_rows(stdout)
    np.testing.assert_array_equal(replayed[0], reference[:3])
    np.testing.assert_array_equal(replayed[1], reference[2:3])  # middle = step 1 of 2


@pytest.mark.parametrize("own_interpreter", [True, False])
def test_recorded_site_folders_go_first_only_in_the_fmus_own_interpreter(own_interpreter, tmp_path):
    resources, recorded_site = tmp_path / "resources", tmp_path / "venv" / "site-packages"
    resources.mkdir()
    recorded_site.mkdir(parents=True)
    version = f"{sys.version_info[0]}.{sys.version_info[1]}"
    (resources / "python_env.json").write_text(json.dumps({"version": version, "paths": [str(recorded_site)]}))
    before = ["/std/lib", "/std/lib-dynload", "/base/lib/site-packages"]
    saved = sys.path[:]
    try:
        sys.path[:] = before
        report = bootstrap.prepare_sys_path(str(resources), "", own_interpreter)
        result = sys.path[:]
    finally:
        sys.path[:] = saved
    middle = [str(recorded_site), "/base/lib/site-packages"] if own_interpreter else ["/base/lib/site-packages", str(recorded_site)]
    assert result == [str(resources), "/std/lib", "/std/lib-dynload", *middle]
    assert not any(line.startswith(bootstrap.WARNING) for line in report)
