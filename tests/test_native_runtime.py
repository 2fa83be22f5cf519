"""The self-contained ("native") FMU: the model in C, no Python inside (regionform.fmi.native_build).

Its numbers are compared with the engine's on every shipped scenario it covers, its FMI
behaviour (states, GUID, memory callbacks, divergence, inputs) through fmpy, and the same
binary is run by the plain C host of tests/native_host in a process that cannot see any
Python at all.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import zipfile
from ctypes import byref
from pathlib import Path

import numpy as np
import pytest

from regionform.fmi import native_build
from regionform.cli import main
from regionform.errors import DivergenceError
from regionform.fmi.fmu_build import build_fmu
from regionform.sim.master import EngineDriver, simulate
from regionform.scenario.core import list_scenarios, load_scenario

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("native_hostlib_rt", HERE / "native_host" / "hostlib.py")
hostlib = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = hostlib
_spec.loader.exec_module(hostlib)

N = 100
PARITY_SECONDS = 5.0
METRICS = ("V", "max_violation", "min_spacing", "n_inside", "n_active")


@pytest.fixture(scope="session")
def native_fmu(tmp_path_factory):
    return build_fmu(N, tmp_path_factory.mktemp("native") / "ring100.fmu", runtime="native")


@pytest.fixture(scope="session")
def small_native_fmu(tmp_path_factory):
    return build_fmu(20, tmp_path_factory.mktemp("native20") / "n20.fmu", runtime="native")


class Instance:
    """One FMU instance through fmpy's FMU2Slave, initialised with the given start values."""

    def __init__(self, fmu, start=None, *, guid=None, callbacks="fmpy", setup=True):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        self.md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages = []
        self.unzip = extract(str(fmu))
        self.fmu = FMU2Slave(guid=guid or self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="t")
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        if callbacks == "fmpy":
            from fmpy.fmi2 import defaultCallbacks

            self._callbacks.allocateMemory = defaultCallbacks.allocateMemory
            self._callbacks.freeMemory = defaultCallbacks.freeMemory
        # else: allocateMemory and freeMemory stay NULL
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        if setup:
            self.fmu.setupExperiment(startTime=0.0)
            self.set(start or {})
            self.fmu.enterInitializationMode()

    def _log(self, env, instance, status, category, message):
        self.messages.append((status, message.decode()))

    def set(self, values):
        types = {v.name: v.type for v in self.md.modelVariables}
        for name, value in values.items():
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "Boolean": self.fmu.setBoolean}
            setter[types[name]]([self.vr[name]], [value])

    def real(self, *names):
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def outputs(self):
        names = [f"robot[{i}].{a}" for i in range(1, self.n + 1) for a in ("x", "y", "vx", "vy")]
        return self.real(*names, "V", "max_violation", "min_spacing")

    @property
    def n(self):
        return sum(1 for v in self.md.modelVariables if v.causality == "output" and v.name.endswith("].x"))

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def _relative_deviation(a, b) -> float:
    """max |a - b| / max(|a|, |b|) over a signal, per column scale (0 when both are 0)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.maximum(np.abs(a).max(axis=0, keepdims=True), np.abs(b).max(axis=0, keepdims=True))
    deviation = np.abs(a - b) / np.where(scale > 0, scale, 1.0)
    return float(deviation.max())


def _covered_scenarios():
    return [name for name in list_scenarios() if native_build.unsupported_key(load_scenario(name)) is None]


def test_native_covers_the_paper_scenarios():
    covered = set(_covered_scenarios())
    assert {"ring", "crescent", "ellipse", "square", "join_leave"} <= covered
    # triangle needs path.waypoint[k] parameters in the variable table
    assert ("triangle" in covered) == ("path.n_waypoints" in {v.name for v in native_build.native_variables(1)})


@pytest.mark.parametrize("name", _covered_scenarios())
def test_same_numbers_as_the_engine(native_fmu, name):
    """Every output of every robot at every output point, against the in-process engine."""
    scenario = load_scenario(name)
    stop = max(PARITY_SECONDS, max((e.time for e in scenario.events), default=0.0) + 1.0)
    scenario = load_scenario(name, overrides={"simulation.stop_time": stop})
    engine = simulate(scenario, "engine")
    native = simulate(scenario, "fmu", fmu_path=native_fmu)
    assert engine.status == native.status == "complete"
    np.testing.assert_array_equal(engine.time, native.time)
    for what in ("positions", "velocities"):
        a, b = getattr(engine, what), getattr(native, what)
        assert _relative_deviation(a.reshape(len(a), -1), b.reshape(len(b), -1)) <= 1e-9, what
    for metric in METRICS:
        assert _relative_deviation(engine.metrics[metric], native.metrics[metric]) <= 1e-9, metric


VARIANTS = {  # beyond the shipped files: the known-parameter mode, per-robot (m, d), other shapes and paths
    "known parameters": ("ring", {"controller.adapt": False, "controller.theta_hat0": "true"}),
    "damping and per-robot masses": ("ring", {"robots.damping": 0.4, "robots.mass": [1.0 + 0.01 * i for i in range(N)],
                                              "controller.adaptation_gain": [2.0, 0.5]}),
    "crescent, two k_l": ("crescent", {"controller.kl": [1.0, 2.5], "controller.Ks": [5.0, 8.0]}),
    "circle on a clockwise circle": ("ellipse", {"region": {"shape": "circle", "radius": 2.6, "center": [0.2, -0.1]},
                                                 "path.clockwise": True, "path.phase": 30.0}),
    "rectangle, static, later start": ("square", {"region": {"shape": "rectangle", "width": 5.0, "height": 4.0,
                                                             "angle": 20.0},
                                                  "path": {"kind": "static", "position": [1.0, 1.0]},
                                                  "simulation.start_time": 1.5}),
    "polygon on the paper path": ("ring", {"region": {"shape": "polygon", "vertices": [
        [-2.5, -2.0], [2.5, -2.0], [3.0, 0.5], [0.0, 2.8], [-3.0, 0.5]]}}),
}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_same_numbers_as_the_engine_beyond_the_shipped_files(native_fmu, variant):
    name, overrides = VARIANTS[variant]
    start = overrides.get("simulation.start_time", 0.0)
    scenario = load_scenario(name, overrides={**overrides, "simulation.stop_time": start + 2.0})
    engine = simulate(scenario, "engine")
    native = simulate(scenario, "fmu", fmu_path=native_fmu)
    assert engine.status == native.status == "complete"
    for a, b in ((engine.positions, native.positions), (engine.velocities, native.velocities)):
        assert _relative_deviation(a.reshape(len(a), -1), b.reshape(len(b), -1)) <= 1e-9
    for metric in METRICS:
        assert _relative_deviation(engine.metrics[metric], native.metrics[metric]) <= 1e-9, metric


def test_pairs_crossing_r_give_the_engines_floats(native_fmu):
    """The runtime sums the spacing forces over the near pairs only (within 1.25 r, taken anew once
    a member moved 0.45 of the margin): a crowd packed closer than r spreads out fast, its pairs
    leaving r (and others coming within it) all along, 500 RK4 steps per communication step,
    and every position and velocity must equal the engine's to the last bit."""
    crowd = {"kind": "grid", "spacing": 0.22, "center": [0.0, 0.0]}
    scenario = load_scenario("ring", overrides={"simulation.stop_time": 3.0, "simulation.output_interval": 0.5,
                                                "robots.initial": crowd, "controller.kij": 100.0})
    engine = simulate(scenario, "engine")
    native = simulate(scenario, "fmu", fmu_path=native_fmu)
    assert engine.status == native.status == "complete"
    np.testing.assert_array_equal(engine.positions, native.positions)
    np.testing.assert_array_equal(engine.velocities, native.velocities)
    gaps = np.linalg.norm(engine.positions[:, :, None, :] - engine.positions[:, None, :, :], axis=-1)
    within = np.triu(gaps < scenario.r, k=1)
    assert (within[1:] != within[:-1]).any(axis=(1, 2)).all()  # the set changed in every step


def test_dense_swarm_of_2000(tmp_path):
    """~90 candidate pairs per robot: the pair list grows past its first allocation."""
    n = 2000
    scenario = load_scenario("ring", overrides={
        "robots.count": n, "region.r1": 0.1, "region.r2": round(0.3 * n ** 0.5 + 1.0, 3),
        "robots.initial": {"kind": "grid", "spacing": 0.1}, "simulation.stop_time": 0.05})
    fmu = build_fmu(n, tmp_path / "n2000.fmu", runtime="native")
    engine, native = simulate(scenario, "engine"), simulate(scenario, "fmu", fmu_path=fmu)
    assert _relative_deviation(engine.positions.reshape(len(engine.time), -1),
                               native.positions.reshape(len(native.time), -1)) <= 1e-9
    for metric in METRICS:
        assert _relative_deviation(engine.metrics[metric], native.metrics[metric]) <= 1e-9, metric


def test_sparse_swarm_min_spacing_from_the_full_search(native_fmu):
    """Robots 0.6 m apart (> rN): no pair in the Verlet list, min_spacing from the cell search."""
    scenario = load_scenario("ring", overrides={"simulation.stop_time": 0.5, "robots.initial.spacing": 0.6})
    engine = simulate(scenario, "engine")
    native = simulate(scenario, "fmu", fmu_path=native_fmu)
    assert engine.metrics["min_spacing"][0] > scenario.rN
    assert _relative_deviation(engine.metrics["min_spacing"], native.metrics["min_spacing"]) <= 1e-12
    assert _relative_deviation(engine.positions[-1], native.positions[-1]) <= 1e-9


@pytest.mark.parametrize("name, key", [("rotating_ellipse", "region.rotation"), ("breathing_ring", "region.scale"),
                                       ("two_groups_crossing", "groups"), ("unicycle_ring", "robots.model"),
                                       ("sphere_shell_3d", "robots.model")])
def test_unsupported_scenario_refused_before_building(tmp_path, monkeypatch, capsys, name, key):
    monkeypatch.chdir(tmp_path)
    status = main(["run", name, "--runtime", "native", "--out", str(tmp_path / "out"), "--quiet", "--no-figures"])
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert len(err.splitlines()) == 1 and key in err, err
    assert not (tmp_path / "dist").exists() and not (tmp_path / "out").exists()


def test_runtime_is_an_option_of_the_fmu_backend(tmp_path, capsys):
    status = main(["run", "ring", "--backend", "engine", "--runtime", "native", "--out", str(tmp_path), "--quiet"])
    assert status == 2 and "--runtime only applies to the fmu backend" in capsys.readouterr().err


def test_build_command_and_run_command(tmp_path, monkeypatch, capsys):
    target = tmp_path / "x.fmu"
    done = subprocess.run([sys.executable, str(HERE.parent / "build_fmu.py"), "--robots", "3", "--runtime", "native",
                           "--output", str(target)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    with zipfile.ZipFile(target) as fmu:
        names = fmu.namelist()
    assert not [n for n in names if n.endswith(".py")]
    assert "sources/rf_model_data.c" in names
    monkeypatch.chdir(tmp_path)
    status = main(["run", "ring", "--runtime", "native", "--robots", "9", "--set", "simulation.stop_time=0.3",
                   "--out", str(tmp_path / "run"), "--quiet", "--no-figures"])
    assert status == 0, capsys.readouterr().err
    assert (tmp_path / "run" / "result.csv").is_file()
    assert len(list((tmp_path / "dist").glob("regionform_native_n9_*.fmu"))) == 1


def test_every_c_file_of_the_model_folder_is_compiled():
    """A C file split off another one must join the build (the shared library is linked with
    undefined symbols allowed, so a forgotten file fails only when the host loads it)."""
    in_folder = sorted(p.name for p in native_build.model_dir().glob("*.c"))
    assert in_folder == sorted(native_build.MODEL_SOURCES)
    assert native_build.GENERATED_SOURCE not in in_folder


def test_links_no_python_and_declares_its_sources(native_fmu, tmp_path):
    folder = hostlib.extract_fmu(native_fmu, tmp_path / "fmu")
    library = next((folder / "binaries" / "linux64").glob("*.so"))
    needed = re.findall(r"\(NEEDED\).*\[(.+)\]", subprocess.run(["readelf", "-d", str(library)],
                                                                 capture_output=True, text=True, check=True).stdout)
    assert needed and set(needed) <= {"libc.so.6", "libm.so.6"}, needed
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(library)], capture_output=True, text=True,
                               check=True).stdout
    assert "Py" not in undefined
    from fmpy import read_model_description

    md = read_model_description(str(native_fmu))
    declared = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    files, _ = native_build.c_sources(folder / "sources")
    assert sorted(declared) == sorted(f.name for f in files)
    assert md.coSimulation.canNotUseMemoryManagementFunctions


def test_fmpy_validate_finds_no_problem(native_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(native_fmu)) == []


def test_sources_compile_with_fmpy_into_the_same_numbers(native_fmu, tmp_path):
    """The declared sources alone build a working binary (fmpy's CMake project)."""
    from fmpy.build import build_platform_binary

    folder = hostlib.extract_fmu(native_fmu, tmp_path / "fmu")
    for library in (folder / "binaries" / "linux64").glob("*.so"):
        library.unlink()
    (tmp_path / "build").mkdir()
    build_platform_binary(folder, build_dir=tmp_path / "build")
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as out:
        for path in folder.rglob("*"):
            if path.is_file():
                out.write(path, path.relative_to(folder).as_posix())
    scenario = load_scenario("ring", overrides={"simulation.stop_time": 0.5})
    a, b = simulate(scenario, "fmu", fmu_path=native_fmu), simulate(scenario, "fmu", fmu_path=rebuilt)
    assert _relative_deviation(a.positions[-1], b.positions[-1]) <= 1e-12


def _hide_python_command(command):
    """``command`` in a mount namespace where no Python interpreter, library or venv exists."""
    hidden = sorted({p for p in ("/usr/lib/python3", "/usr/local/lib/python3.11", "/root/.pyenv", sys.prefix,
                                 sys.base_prefix, *map(str, Path("/usr/lib").glob("python3*")),
                                 *map(str, Path("/usr/local/lib").glob("python3*"))) if Path(p).is_dir()})
    hidden = [p for p in hidden if not any(p != q and p.startswith(q + "/") for q in hidden)]  # parents only
    libraries = [str(p) for d in ("/usr/lib/x86_64-linux-gnu", "/usr/local/lib", f"{sys.base_prefix}/lib")
                 for p in Path(d).glob("libpython3*.so*") if p.is_file() and not p.is_symlink()
                 and not any(str(p).startswith(q + "/") for q in hidden)]
    mounts = [f"mount -t tmpfs none '{d}'" for d in hidden] + [f"mount --bind /dev/null '{f}'" for f in libraries]
    proof = "! python3 -c pass 2>/dev/null && ! /usr/bin/python3 -c pass 2>/dev/null"
    script = " && ".join([*mounts, proof, "exec " + " ".join(f"'{c}'" for c in command)])
    return ["unshare", "-m", "sh", "-c", script]


def test_runs_where_python_never_was(native_fmu, tmp_path):
    """The C host drives the FMU with every Python hidden; same numbers as fmpy."""
    host = hostlib.build_host(tmp_path / "host")
    folder = hostlib.extract_fmu(native_fmu, tmp_path / "fmu")
    names = ["robot[1].x", "robot[1].y", "robot[100].vx", "V", "max_violation", "min_spacing"]
    command = hostlib.host_command(folder, 0.5, 0.01, names, options=["--replay"], host=host)
    done = subprocess.run(_hide_python_command(command), capture_output=True, text=True, env=hostlib.clean_environment(),
                          timeout=120)
    assert done.returncode == 0, done.stderr
    rows = hostlib.parse_rows(done.stdout)
    instance = Instance(native_fmu)
    instance.fmu.exitInitializationMode()
    expected = [[0.0, *instance.real(*names)]]
    for k in range(50):
        instance.fmu.doStep(k * 0.01, 0.01)
        expected.append([(k + 1) * 0.01, *instance.real(*names)])
    instance.close()
    np.testing.assert_allclose(rows[0], np.array(expected), rtol=1e-12, atol=0)
    np.testing.assert_array_equal(rows[1], rows[0][26:])  # the host's replay from a serialised state


def test_two_instances_in_two_host_threads(small_native_fmu, tmp_path):
    """As a parallel co-simulation master runs them: each thread gets one instance alone's numbers."""
    host = hostlib.build_host(tmp_path / "host")
    folder = hostlib.extract_fmu(small_native_fmu, tmp_path / "fmu")
    names = ["robot[1].x", "robot[20].vy", "V", "min_spacing"]

    def rows(options):
        done = subprocess.run(hostlib.host_command(folder, 0.3, 0.01, names, options=options, host=host),
                              capture_output=True, text=True, env=hostlib.clean_environment(), timeout=120)
        assert done.returncode == 0, done.stderr
        return hostlib.parse_rows(done.stdout)

    alone = rows([])[0]
    both = rows(["--instances", "2", "--threads"])
    np.testing.assert_array_equal(both[0], alone)
    np.testing.assert_array_equal(both[1], alone)


def test_valgrind_finds_no_memory_error(small_native_fmu, tmp_path):
    """Two instances, a state saved, serialised, restored, replayed: no invalid access, no leak."""
    host = hostlib.build_host(tmp_path / "host")
    folder = hostlib.extract_fmu(small_native_fmu, tmp_path / "fmu")
    names = ["robot[1].x", "V", "max_violation", "min_spacing"]
    for options in (["--replay"], ["--instances", "2"]):
        command = hostlib.host_command(folder, 0.1, 0.01, names, options=options, host=host)
        done = subprocess.run(["valgrind", "--error-exitcode=99", "--leak-check=full",
                               "--errors-for-leak-kinds=definite,indirect", *command],
                              capture_output=True, text=True, env=hostlib.clean_environment(), timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
        assert "ERROR SUMMARY: 0 errors" in done.stderr


def test_outputs_hold_their_values_in_initialization_mode(native_fmu):
    scenario = load_scenario("ring")
    instance = Instance(native_fmu)
    from regionform.engine.core import Engine

    expected = Engine(scenario).measure()
    x1 = instance.real("robot[1].x", "robot[1].y")
    np.testing.assert_array_equal(x1, scenario.initial_positions[0])
    assert instance.fmu.getInteger([instance.vr["n_active"]]) == [N]
    assert instance.real("V")[0] == pytest.approx(expected["V"], rel=1e-12)
    # the external reference counts already in initialisation
    instance.set({"reference.use_external": True, "reference.x": 0.3, "reference.y": -0.2})
    moved = {"kind": "static", "position": [0.3, -0.2]}
    expected = Engine(load_scenario("ring", overrides={"path": moved})).measure()
    assert instance.real("max_violation")[0] == pytest.approx(expected["max_violation"], rel=1e-12)
    instance.fmu.exitInitializationMode()
    instance.close()


def _run(instance, start, steps, h=0.01):
    rows = []
    for k in range(start, start + steps):
        instance.fmu.doStep(k * h, h)
        rows.append(instance.outputs())
    return np.array(rows)


def test_state_replay_is_bit_identical(native_fmu):
    a = Instance(native_fmu)
    a.fmu.exitInitializationMode()
    _run(a, 0, 30)
    state = a.fmu.getFMUstate()
    blob = a.fmu.serializeFMUstate(state)
    first = _run(a, 30, 30)
    a.fmu.setFMUstate(state)
    np.testing.assert_array_equal(_run(a, 30, 30), first)
    restored = a.fmu.deSerializeFMUstate(blob)
    a.fmu.setFMUstate(restored)
    np.testing.assert_array_equal(_run(a, 30, 30), first)
    a.fmu.freeFMUstate(state)
    a.fmu.freeFMUstate(restored)
    # into a new instance that was never initialised
    b = Instance(native_fmu, setup=False)
    b.fmu.setFMUstate(b.fmu.deSerializeFMUstate(blob))
    np.testing.assert_array_equal(_run(b, 30, 30), first)
    a.close()
    b.close()


def test_two_instances_in_one_process_and_reset(small_native_fmu):
    """No global state: interleaved instances with other gains run as they do alone; fmi2Reset
    gives a fresh instance's run again."""
    alone = []
    for kp in (10.0, 20.0):
        x = Instance(small_native_fmu, {"controller.kp": kp})
        x.fmu.exitInitializationMode()
        alone.append(_run(x, 0, 20))
        x.close()
    a, b = Instance(small_native_fmu, {"controller.kp": 10.0}), Instance(small_native_fmu, {"controller.kp": 20.0})
    a.fmu.exitInitializationMode()
    b.fmu.exitInitializationMode()
    rows = [[], []]
    for k in range(20):
        for x, out in zip((a, b), rows):
            out.extend(_run(x, k, 1))
    np.testing.assert_array_equal(np.array(rows[0]), alone[0])
    np.testing.assert_array_equal(np.array(rows[1]), alone[1])
    b.fmu.reset()
    b.fmu.setupExperiment(startTime=0.0)
    b.set({"controller.kp": 10.0})
    b.fmu.enterInitializationMode()
    b.fmu.exitInitializationMode()
    np.testing.assert_array_equal(_run(b, 0, 20), alone[0])
    a.close()
    b.close()


def test_foreign_truncated_and_corrupted_states_refused(native_fmu, small_native_fmu):
    from fmpy.fmi1 import FMICallException

    a = Instance(native_fmu)
    a.fmu.exitInitializationMode()
    _run(a, 0, 3)
    blob = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
    other = Instance(small_native_fmu)
    other.fmu.exitInitializationMode()
    foreign = other.fmu.serializeFMUstate(other.fmu.getFMUstate())
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 0x10
    cases = {"another build": foreign, "truncated": blob[:-9], "checksum mismatch": bytes(flipped),
             "magic": b"\x80\x04\x95pickle-like bytes" + bytes(64), "overlong": blob + b"\0"}
    for expected, data in cases.items():
        a.messages.clear()
        with pytest.raises(FMICallException):
            a.fmu.deSerializeFMUstate(data)
        assert any(expected in message for status, message in a.messages if status == 3), (expected, a.messages)
    before = a.outputs()
    a.fmu.doStep(0.03, 0.01)  # the instance is unharmed
    assert not np.array_equal(before, a.outputs())
    a.close()
    other.close()


@pytest.mark.parametrize("values, named", [
    ({"controller.kp": -1.0}, "controller.kp: expected a positive number"),
    ({"controller.rN": 0.2}, "controller.rN: must exceed r"),
    ({"robot[3].mass": 0.0}, "robot[3].mass: expected a positive number"),
    ({"region.r2": 0.5}, "region.r2"),
    ({"path.kind": 99}, "path.kind"),
    ({"simulation.step": float("nan")}, "simulation.step: expected a finite number"),
    ({"path.kind": 6, "path.n_waypoints": 2, "path.waypoint[1].t": 0.0, "path.waypoint[2].t": 5.0,
      "path.waypoint[1].x": 2e9}, "path.points: must lie within 1e+09 m of the origin"),
])
def test_invalid_parameters_refused_at_initialisation(small_native_fmu, values, named):
    from fmpy.fmi1 import FMICallException

    instance = Instance(small_native_fmu, values)
    with pytest.raises(FMICallException):
        instance.fmu.exitInitializationMode()
    errors = [m for status, m in instance.messages if status == 3]
    assert errors and named in errors[-1] and "\n" not in errors[-1], instance.messages
    instance.fmu.freeInstance()


def test_guid_mismatch_refused(native_fmu):
    with pytest.raises(Exception, match="Failed to instantiate"):
        Instance(native_fmu, guid="{00000000-0000-0000-0000-000000000000}")


def test_host_without_memory_callbacks(native_fmu):
    instance = Instance(native_fmu, callbacks=None)
    instance.fmu.exitInitializationMode()
    instance.fmu.doStep(0.0, 0.01)
    assert np.all(np.isfinite(instance.outputs()))
    instance.close()


def test_divergence_is_discard_with_the_engines_message(native_fmu):
    from fmpy.fmi1 import FMICallException

    scenario = load_scenario("ring", overrides={"simulation.max_speed": 1.5, "simulation.stop_time": 1.0})
    with pytest.raises(DivergenceError) as caught:
        engine = EngineDriver(scenario)
        for k in range(100):
            engine.do_step(k * 0.01, 0.01)
    instance = Instance(native_fmu, {"simulation.max_speed": 1.5})
    instance.fmu.exitInitializationMode()
    with pytest.raises(FMICallException) as status:
        for k in range(100):
            instance.fmu.doStep(k * 0.01, 0.01)
    assert status.value.status == 2  # fmi2Discard
    assert (2, str(caught.value)) in instance.messages
    # fmi2LastSuccessfulTime is the time of the state the outputs hold: the last good RK4 step
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

    good = instance.fmu.getRealStatus(fmi2LastSuccessfulTime)
    assert caught.value.time - scenario.step * (1 + 1e-9) <= good < caught.value.time
    assert instance.fmu.getBooleanStatus(fmi2Terminated)
    with pytest.raises(FMICallException):  # no step after a divergence
        instance.fmu.doStep(good, 0.01)
    assert "the simulation already failed" in instance.messages[-1][1]
    # the master reports it as the engine does
    result = simulate(scenario, "fmu", fmu_path=native_fmu)
    assert result.status == "incomplete" and result.message == str(caught.value)
    instance.close()


def test_join_with_a_bad_entry_position_is_an_error(native_fmu):
    from fmpy.fmi1 import FMICallException

    instance = Instance(native_fmu, {"robot[5].active": False})
    instance.fmu.exitInitializationMode()
    assert instance.fmu.getInteger([instance.vr["n_active"]]) == [N - 1]
    instance.set({"robot[5].active": True, "robot[5].x_entry": float("inf")})
    with pytest.raises(FMICallException):
        instance.fmu.doStep(0.0, 0.01)
    assert any("entry position of joining robot 5 is not finite" in m for _, m in instance.messages)
    instance.close()


def test_fixed_parameter_refused_after_initialisation(native_fmu):
    from fmpy.fmi1 import FMICallException

    fixed = next(v.name for v in native_build.native_variables(1) if v.variability == "fixed" and v.type == "Real")
    instance = Instance(native_fmu)
    instance.fmu.exitInitializationMode()
    with pytest.raises(FMICallException):
        instance.fmu.setReal([instance.vr[fixed]], [1.0])
    assert any(f"{fixed} is a fixed parameter" in m for _, m in instance.messages)
    instance.close()


def test_tunable_gain_changes_the_run_from_that_step(tmp_path, monkeypatch):
    """A parameter the table marks tunable is taken at the next step; replays keep it."""
    import dataclasses

    table = native_build.native_variables

    def with_tunable_kp(n_robots):
        return [dataclasses.replace(v, variability="tunable") if v.name == "controller.kp" else v
                for v in table(n_robots)]

    monkeypatch.setattr(native_build, "native_variables", with_tunable_kp)
    fmu = native_build.build_native_fmu(20, tmp_path / "tunable.fmu")
    a, b = Instance(fmu), Instance(fmu)
    for x in (a, b):
        x.fmu.exitInitializationMode()
        _run(x, 0, 10)
    state = b.fmu.getFMUstate()
    b.set({"controller.kp": 3.0})
    after = _run(b, 10, 10)
    same = _run(a, 10, 10)
    assert not np.array_equal(after[0], same[0])
    b.fmu.setFMUstate(state)  # the saved state has the old kp
    np.testing.assert_array_equal(_run(b, 10, 10), same)
    b.set({"controller.kp": 3.0})
    state = b.fmu.getFMUstate()
    np.testing.assert_array_equal(_run(b, 20, 5), (replay := _run_from(b, state, 20, 5)))
    assert replay.shape == (5, 20 * 4 + 3)
    a.close()
    b.close()


def _run_from(instance, state, start, steps):
    instance.fmu.setFMUstate(state)
    return _run(instance, start, steps)


@pytest.fixture(scope="session")
def small_python_fmu(tmp_path_factory):
    return build_fmu(20, tmp_path_factory.mktemp("python20") / "python20.fmu")


def test_same_variables_as_the_python_fmu(small_native_fmu, small_python_fmu):
    """Names, types, causality, variability, units, descriptions and start values; what the
    native FMU leaves out is only what its runtime does not cover."""
    from fmpy import read_model_description

    def table(fmu):
        md = read_model_description(str(fmu))
        return {v.name: (v.type, v.causality, v.variability, v.unit, v.description, v.start) for v in md.modelVariables}

    native, python = table(small_native_fmu), table(small_python_fmu)
    assert native.keys() <= python.keys()
    assert {name: python[name] for name in native} == native
    assert all(native_build._NOT_COVERED.match(name) for name in python.keys() - native.keys())


def test_external_reference_inputs_match_the_python_fmu(small_native_fmu, small_python_fmu):
    """A host steering the region (reference.* inputs) gets the Python FMU's numbers."""
    runs = []
    for fmu in (small_native_fmu, small_python_fmu):
        instance = Instance(fmu)
        instance.fmu.exitInitializationMode()
        rows = []
        for k in range(40):
            t = k * 0.02
            instance.set({"reference.use_external": True, "reference.x": np.cos(t), "reference.y": np.sin(t),
                          "reference.vx": -np.sin(t), "reference.vy": np.cos(t), "reference.ax": -np.cos(t),
                          "reference.ay": -np.sin(t)})
            instance.fmu.doStep(t, 0.02)
            rows.append(instance.outputs())
        runs.append(np.array(rows))
        instance.close()
    assert _relative_deviation(runs[0], runs[1]) <= 1e-9


def _differenced(samples):
    """x_o', x_o'' at the newest of (t, x) samples: the quadratic through the last three."""
    (t2, x2) = samples[-1]
    if len(samples) == 1:
        return np.zeros(2), np.zeros(2)
    t1, x1 = samples[-2]
    d2 = (x2 - x1) / (t2 - t1)
    if len(samples) == 2:
        return d2, np.zeros(2)
    t0, x0 = samples[-3]
    d1 = (x1 - x0) / (t1 - t0)
    dd = (d2 - d1) / (t2 - t0)
    return d2 + dd * (t2 - t1), 2.0 * dd


def test_reference_from_differenced_positions(small_native_fmu):
    """reference.derivatives = 1: a host gives positions only; x_o' and x_o'' come from the
    quadratic through the last three - as an engine fed with those derivatives computes."""
    from regionform.engine.core import Engine

    instance = Instance(small_native_fmu, {"reference.derivatives": 1})
    instance.fmu.exitInitializationMode()
    engine = Engine(load_scenario("ring", overrides={"robots.count": 20}))
    samples = []
    for k in range(30):
        t = k * 0.02
        position = np.array([np.cos(t), 0.5 * t])
        instance.set({"reference.use_external": True, "reference.x": position[0], "reference.y": position[1]})
        instance.fmu.doStep(t, 0.02)
        samples = [*samples[-2:], (t, position)]
        engine.set_external_reference(True, position, *_differenced(samples))
        engine.advance(t, 0.02)
    got = instance.real(*[f"robot[{i}].{a}" for i in range(1, 21) for a in ("x", "y")]).reshape(20, 2)
    np.testing.assert_allclose(got, engine.q[:, :2], rtol=1e-12, atol=0)
    state = instance.fmu.getFMUstate()  # the samples are part of the state
    first = _run(instance, 30, 5, h=0.02)
    instance.fmu.setFMUstate(state)
    np.testing.assert_array_equal(_run(instance, 30, 5, h=0.02), first)
    instance.close()


def test_differenced_reference_matches_the_python_fmu(small_native_fmu, small_python_fmu):
    runs = []
    for fmu in (small_native_fmu, small_python_fmu):
        instance = Instance(fmu, {"reference.derivatives": 1})
        instance.fmu.exitInitializationMode()
        rows = []
        for k in range(30):
            t = k * 0.02
            instance.set({"reference.use_external": k >= 3, "reference.x": np.cos(t), "reference.y": 0.5 * t})
            instance.fmu.doStep(t, 0.02)
            rows.append(instance.outputs())
        runs.append(np.array(rows))
        instance.close()
    assert _relative_deviation(runs[0], runs[1]) <= 1e-9
