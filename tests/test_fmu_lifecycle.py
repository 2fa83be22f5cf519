"""Misuse and life-cycle faults of the FMU through fmpy's low-level API (issue 7).

tests/test_fmu.py checks that each misuse is refused; here every refusal must also leave
the instance intact: after the failed call the same instance (or, after fmi2Reset, the
same instance re-initialised) must produce exactly what a clean run produces. The stress
tests count memory (/proc/self/statm) and temporary folders over 200 life cycles.

All tests use the 9-robot FMU: 200 full cycles (load, instantiate, initialise, one step,
terminate, free) take ~50 ms each with it, and what is measured (the life cycle) does not
depend on the robot count.
"""

from __future__ import annotations

import gc
import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import FMI_STATUS, SlaveHandle, fmu_is_native
from fmpy.fmi1 import FMICallException
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

H = 0.01  # the FMU's default communication step
STEPS = 12  # communication steps compared between a disturbed and a clean run
PAGE = os.sysconf("SC_PAGE_SIZE")

# FMU parameter -> the scenario key its error message must name (the FMU validates its
# parameters as a scenario document).
POSITIVE_PARAMETERS = {
    "controller.kp": "controller.kp",
    "controller.kij": "controller.kij",
    "controller.alpha": "controller.alpha",
    "controller.gamma": "controller.gamma",
    "controller.r": "controller.r",
    "controller.Ks[1]": "controller.Ks[1]",
    "controller.kl[1]": "controller.kl[1]",
    "controller.adaptation_gain[2]": "controller.adaptation_gain[2]",
    "simulation.step": "simulation.step",
    "simulation.max_speed": "simulation.max_speed",
    "robot[2].mass": "robots.mass[2]",
    "robot[7].mass": "robots.mass[7]",
}


@pytest.fixture(autouse=True)
def numpy_kernel(monkeypatch):
    # The FMU's engine reads REGIONFORM_KERNEL per instance. The numba path's shared on-disk
    # cache is keyed by source path only, so a cache written by another build's package fails
    # to load (ModuleNotFoundError, reported); the life cycle under test is the same either way.
    monkeypatch.setenv("REGIONFORM_KERNEL", os.environ.get("REGIONFORM_KERNEL", "numpy"))


@pytest.fixture(scope="module")
def native_fmu(fmu9):
    if not fmu_is_native(fmu9):
        # pythonfmu's own binary answers every Python exception with fmi2Fatal, after which
        # FMI allows no call at all (freeing such an instance crashes the process).
        pytest.skip("misuse recovery needs the native wrapper (REGIONFORM_FMU_NATIVE=0 builds pythonfmu's)")
    return fmu9


@pytest.fixture(scope="module")
def unzipped(native_fmu):
    from fmpy import extract

    folder = extract(str(native_fmu))  # fmpy's extract folder is ours to remove
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def slave(native_fmu, unzipped):
    """``slave(name)`` -> an instantiated :class:`SlaveHandle` of the 9-robot FMU, freed afterwards."""
    handles = []

    def factory(name="lifecycle"):
        handles.append(SlaveHandle(native_fmu, unzipped, name))
        return handles[-1]

    yield factory
    for h in reversed(handles):
        h.close()


def run(handle, k0=0, steps=STEPS) -> np.ndarray:
    """Outputs after each of ``steps`` communication steps from t = k0 h (t = t0 + k h, no sums)."""
    outs = []
    for k in range(k0, k0 + steps):
        handle.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        outs.append(handle.outputs())
    return np.array(outs)


def clean_run(factory, values=None) -> np.ndarray:
    handle = factory("clean")
    handle.initialize(values)
    return run(handle)


def expect_error(call, handle, *fragments) -> str:
    """``call()`` must fail with fmi2Error (not fatal) and log a message holding ``fragments``."""
    before = len(handle.messages)
    with pytest.raises(FMICallException) as failure:
        call()
    assert FMI_STATUS[failure.value.status] == "ERROR", failure.value
    logged = "\n".join(m for s, m in handle.messages[before:] if s == "ERROR")
    for fragment in fragments:
        assert fragment in logged, (fragment, handle.messages[before:])
    return logged


# ------------------------------------------------------------------ misuse, then recovery

bad_values = st.one_of(st.floats(max_value=0.0, allow_nan=False), st.sampled_from([math.nan, math.inf]))


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(sorted(POSITIVE_PARAMETERS)), value=bad_values)
def test_invalid_parameter_is_fmi2_error_at_exit_initialisation_and_reset_recovers(slave, name, value):
    handle = slave("bad")
    handle.set({name: value})
    handle.fmu.setupExperiment(startTime=0.0)
    handle.fmu.enterInitializationMode()
    logged = expect_error(handle.fmu.exitInitializationMode, handle, POSITIVE_PARAMETERS[name], "invalid parameters")
    assert "Traceback" not in logged.splitlines()[0]
    # After fmi2Reset the start values are back: the instance runs like a fresh one.
    handle.fmu.reset()
    handle.initialize()
    np.testing.assert_array_equal(run(handle), reference_run(slave))
    handle.close()


_REFERENCE: dict = {}


def reference_run(factory) -> np.ndarray:
    if "clean" not in _REFERENCE:
        _REFERENCE["clean"] = clean_run(factory)
    return _REFERENCE["clean"]


def test_do_step_before_initialisation_is_an_error_and_changes_nothing(slave):
    handle = slave()
    expect_error(lambda: handle.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=H), handle,
                 "fmi2DoStep", "initialis")
    handle.fmu.setupExperiment(startTime=0.0)  # still in the instantiated state
    expect_error(lambda: handle.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=H), handle,
                 "fmi2DoStep")
    handle.fmu.enterInitializationMode()
    expect_error(lambda: handle.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=H), handle,
                 "'initialization'")
    handle.fmu.exitInitializationMode()
    np.testing.assert_array_equal(run(handle), reference_run(slave))


def test_setting_a_fixed_parameter_after_initialisation_is_an_error_and_changes_nothing(slave):
    handle = slave()
    handle.initialize()
    first = run(handle, 0, 4)
    for name, value in (("controller.r", 0.2), ("robot[1].x0", 5.0), ("simulation.step", 1e-4)):
        expect_error(lambda: handle.set({name: value}), handle, name, "fixed parameter")
    assert handle.real("controller.r") == 0.3
    rest = run(handle, 4, STEPS - 4)
    np.testing.assert_array_equal(np.concatenate([first, rest]), reference_run(slave))


@pytest.mark.parametrize("step", [-H, -1e-300, -math.inf, math.nan, 0.0])
def test_non_positive_step_is_an_error_and_the_run_continues_unchanged(slave, step):
    handle = slave()
    handle.initialize()
    first = run(handle, 0, 5)
    expect_error(lambda: handle.fmu.doStep(currentCommunicationPoint=5 * H, communicationStepSize=step), handle,
                 "step size must be positive")
    rest = run(handle, 5, STEPS - 5)
    np.testing.assert_array_equal(np.concatenate([first, rest]), reference_run(slave))


def test_wrong_type_and_unknown_value_reference_are_errors(slave):
    handle = slave()
    shape = handle.vr["region.shape"]  # an Integer
    expect_error(lambda: handle.fmu.setReal([shape], [2.0]), handle, "region.shape", "Integer")
    expect_error(lambda: handle.fmu.getReal([10 ** 6]), handle, "unknown value reference")
    expect_error(lambda: handle.fmu.setReal([handle.vr["V"]], [1.0]), handle, "output")
    handle.initialize()
    np.testing.assert_array_equal(run(handle), reference_run(slave))


# ------------------------------------------------------------------ instances and reset

def test_two_interleaved_instances_each_equal_their_own_single_run(slave):
    shifted = {f"robot[{i}].x0": -1.2 + 0.4 * (i % 3) for i in range(1, 10)}
    values_a, values_b = None, {"controller.kp": 20.0, "controller.kij": 40.0, **shifted}
    alone_a, alone_b = clean_run(slave, values_a), clean_run(slave, values_b)
    assert not np.array_equal(alone_a, alone_b)  # otherwise the comparison proves nothing

    a, b = slave("a"), slave("b")
    a.initialize(values_a)
    b.initialize(values_b)
    outs_a, outs_b = [], []
    for k in range(STEPS):  # strict alternation, b one step behind a half of the time
        a.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        if k % 2:
            b.fmu.doStep(currentCommunicationPoint=(k - 1) * H, communicationStepSize=H)
            outs_b.append(b.outputs())
            b.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            outs_b.append(b.outputs())
        outs_a.append(a.outputs())
    np.testing.assert_array_equal(np.array(outs_a), alone_a)
    np.testing.assert_array_equal(np.array(outs_b), alone_b)


@pytest.mark.parametrize("before_reset", ["ran", "diverged", "failed to initialise"])
def test_reset_then_rerun_equals_a_fresh_instance(slave, before_reset):
    handle = slave("reused")
    if before_reset == "ran":
        handle.initialize({"controller.kp": 15.0})
        run(handle, 0, 7)
    elif before_reset == "diverged":
        handle.initialize({"robot[1].x0": 20.0, "robot[1].y0": 20.0})  # far robots blow up (measured)
        with pytest.raises(FMICallException) as failure:
            run(handle)
        assert FMI_STATUS[failure.value.status] in ("DISCARD", "ERROR")
        assert "diverged" in handle.errors()
    else:
        handle.set({"region.r1": 2.5})  # r1 > r2: an empty ring
        handle.fmu.setupExperiment(startTime=0.0)
        handle.fmu.enterInitializationMode()
        expect_error(handle.fmu.exitInitializationMode, handle, "region.r")
    handle.fmu.reset()
    handle.initialize()
    np.testing.assert_array_equal(run(handle), reference_run(slave))


# ------------------------------------------------------------------ stress: 200 life cycles

def _rss() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * PAGE


def _our_extract_folders(identifier: str) -> set:
    """/tmp entries that are extractions of this FMU (other sessions' files do not count)."""
    found = set()
    for entry in os.scandir("/tmp"):
        try:
            if entry.is_dir() and (Path(entry.path) / "binaries" / "linux64" / f"{identifier}.so").exists():
                found.add(entry.name)
        except OSError:
            pass
    return found


class _Cycler:
    """Full FMI life cycles the way fmpy's own simulate_fmu runs them."""

    def __init__(self, fmu_path, unzip_dir):
        from fmpy import read_model_description
        from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        md = read_model_description(str(fmu_path))
        self.md, self.unzip_dir = md, unzip_dir
        self.messages = []
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, instance, status, category, message: self.messages.append((status, message)))
        self.callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self.callbacks.freeMemory = defaultCallbacks.freeMemory
        self.identifier = md.coSimulation.modelIdentifier
        self.x1 = {v.name: v.valueReference for v in md.modelVariables}["robot[1].x"]

    def new(self, name="cycle"):
        from fmpy.fmi2 import FMU2Slave

        return FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                         modelIdentifier=self.identifier, instanceName=name)

    def cycle(self) -> float:
        fmu = self.new()  # loads the library (dlopen) ...
        fmu.instantiate(callbacks=self.callbacks, loggingOn=False)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
        x1 = fmu.getReal([self.x1])[0]
        fmu.terminate()
        fmu.freeInstance()  # ... and fmpy unloads it here (dlclose)
        return x1


def _measure(cycler, cycles, warm_up=20):
    for _ in range(warm_up):  # first imports, caches, allocator pools
        cycler.cycle()
    gc.collect()
    before = _rss()
    x1 = [cycler.cycle() for _ in range(cycles)]
    gc.collect()
    return _rss() - before, x1


def test_200_life_cycles_leak_no_memory_and_no_temporary_folders(native_fmu, unzipped, monkeypatch, tmp_path):
    # Bounds, from measurements on this machine (9-robot FMU, numpy kernel). One instance
    # that is never freed costs ~350 kB (measured), so each bound is far below one leak per
    # cycle:
    # - 200 full cycles, each loading and unloading the library as fmpy does (FMU2Slave() ...
    #   freeInstance() = dlclose): ~23 kB per cycle (4.4-4.7 MB; the wrapper starts afresh per
    #   load; pythonfmu's own binary: ~50 kB); bound 10 MB (50 kB per cycle). When an earlier
    #   test still holds the library, no reload happens and the growth is ~0.1 MB;
    # - 100 more cycles with the library held loaded (instances only): 0.07-0.8 MB; bound
    #   1.5 MB (15 kB per instance);
    # - temporary folders: none. Python's temp dir is redirected to a private folder so the
    #   count cannot pick up other processes'; /tmp is scanned for extractions of this FMU.
    private_tmp = tmp_path / "tmp"
    private_tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(private_tmp))
    monkeypatch.setattr(tempfile, "tempdir", str(private_tmp))
    cycler = _Cycler(native_fmu, unzipped)
    extracted_before = _our_extract_folders(cycler.identifier)
    tmp_count_before = len(os.listdir("/tmp"))

    growth_loading, x1 = _measure(cycler, 200, warm_up=10)
    holder = cycler.new("holder")  # keeps the library loaded: instance cycles only
    try:
        growth_instances, x1_held = _measure(cycler, 100, warm_up=5)
    finally:
        holder.freeLibrary()

    print(f"\nRSS growth: {growth_loading / 1e6:.2f} MB over 200 full cycles, "
          f"{growth_instances / 1e6:.2f} MB over 100 with the library held; /tmp entries "
          f"{tmp_count_before} -> {len(os.listdir('/tmp'))} (all processes)")
    assert len(set(x1 + x1_held)) == 1  # every cycle computed the same first step
    assert growth_loading < 10e6, growth_loading
    assert growth_instances < 1.5e6, growth_instances
    assert list(private_tmp.iterdir()) == []
    assert _our_extract_folders(cycler.identifier) == extracted_before
    assert [m for status, m in cycler.messages if status >= 3] == []


SECOND_EXTRACTION = """
import os
import sys
from fmpy import simulate_fmu
from regionform.fmi.variables import parameters_from_scenario
from regionform.scenario.core import load_scenario

fmu = sys.argv[1]
os.environ["REGIONFORM_KERNEL"] = "numpy"  # the first instance imports no compiled stepper
simulate_fmu(fmu, stop_time=0.05)  # the ring: extracted, run, and its folder deleted
del os.environ["REGIONFORM_KERNEL"]
values = parameters_from_scenario(load_scenario("rotating_ellipse", overrides={"robots.count": 9}))
result = simulate_fmu(fmu, stop_time=0.05, start_values=values, output=["V"])
print(repr(float(result["V"][-1])))
"""


def test_a_second_extraction_of_the_same_fmu_runs_after_the_first_was_deleted(fmu9, tmp_path):
    """fmpy deletes an FMU's folder after each simulate_fmu; the build's package, imported once per
    process from the first folder, must then import what it had not needed yet (the moving-region
    stepper) from the second."""
    script = tmp_path / "twice.py"
    script.write_text(SECOND_EXTRACTION)
    done = subprocess.run([sys.executable, str(script), str(fmu9)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert math.isfinite(float(done.stdout.strip().splitlines()[-1]))
