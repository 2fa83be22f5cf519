"""Size of a serialized FMU state and the time to save, serialize, restore it, N = 100 and 10,000.

    python benchmarks/fmu_state.py               # both runtimes, N = 100 and 10,000
    python benchmarks/fmu_state.py --json out.json

Each FMU (built first, into a temporary folder) runs the start of the scenario of
benchmarks/native_fmu.py (the paper's ring at N = 100, a 0.1 m grid in a wide ring at
N = 10,000) for 20 steps of 0.01 s through fmpy's FMU2Slave, then, best of ``--repeat``:
fmi2GetFMUstate; fmi2SerializedFMUstateSize + fmi2SerializeFMUstate; fmi2DeSerializeFMUstate;
fmi2SetFMUstate in the same instance; deserialize + set into a fresh instance. One
fmi2DoStep of 0.01 s is timed alongside, so each figure also reads as a fraction of a step.
For the Python runtime the same state is also encoded in-process by regionform.fmi.fmu_state and
by pickle (the format it replaces): bytes and time, ratio in this run.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from native_fmu import scenario_for  # noqa: E402

from regionform.fmi import variables as fv  # noqa: E402
from regionform.fmi.fmu_build import build_fmu  # noqa: E402

SIZES = (100, 10_000)
STEPS = 20
H = 0.01


def best(function, repeat: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeat):
        began = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - began)
    return min(times), result


class Instance:
    def __init__(self, fmu: Path, folder: Path, name: str):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.md = read_model_description(str(fmu))
        self.folder = folder if folder.exists() else Path(extract(str(fmu), str(folder)))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(self.folder),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()
        self.vr = {v.name: v for v in self.md.modelVariables}

    def initialise(self, parameters: dict) -> None:
        for name, value in parameters.items():
            variable = self.vr.get(name)
            if variable is None or variable.causality != "parameter":
                continue
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "Boolean": self.fmu.setBoolean}
            setter[variable.type]([variable.valueReference], [value])
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def measure(runtime: str, n: int, work: Path, repeat: int) -> dict:
    fmu = build_fmu(n, work / f"{runtime}_{n}.fmu", runtime=runtime)
    parameters = fv.parameters_from_scenario(scenario_for(n, 1.0))
    first = Instance(fmu, work / f"{runtime}_{n}", "first")
    first.initialise(parameters)
    for k in range(STEPS):
        first.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
    t = STEPS * H

    def one_step():
        nonlocal t
        first.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
        t = t + H

    step_time, _ = best(one_step, repeat)
    get_time, state = best(first.fmu.getFMUstate, repeat)
    serialize_time, blob = best(lambda: first.fmu.serializeFMUstate(state), repeat)
    deserialize_time, restored = best(lambda: first.fmu.deSerializeFMUstate(blob), repeat)
    set_time, _ = best(lambda: first.fmu.setFMUstate(restored), repeat)
    fresh = Instance(fmu, work / f"{runtime}_{n}", "fresh")
    fresh.initialise(parameters)
    fresh_time, _ = best(lambda: fresh.fmu.setFMUstate(fresh.fmu.deSerializeFMUstate(blob)), repeat)
    row = {"runtime": runtime, "robots": n, "state_bytes": len(blob), "bytes_per_robot": len(blob) / n,
           "do_step_s": step_time, "get_s": get_time, "serialize_s": serialize_time,
           "deserialize_s": deserialize_time, "set_s": set_time, "restore_fresh_s": fresh_time}
    if runtime == "python":
        row.update(_against_pickle(first, n, repeat))
    fresh.close()
    first.close()
    return row


def _against_pickle(instance: Instance, n: int, repeat: int) -> dict:
    """The same state dict encoded in-process by regionform.fmi.fmu_state and by pickle."""
    import numpy as np

    from regionform.engine.core import Engine
    from regionform.fmi.fmu_state import StateLayout, state_from_bytes, state_to_bytes

    engine = Engine(scenario_for(n, 1.0))
    for k in range(STEPS):
        engine.advance(k * H, H)
    state = {"values": [np.zeros(7 * n), np.zeros(2, dtype=np.int32), np.ones(n, dtype=bool)],
             "phase": "stepping", "start_time": 0.0, "failed": None, "stale": False, "engine": engine.get_state()}
    layout = StateLayout(guid="benchmark", model_identifier="benchmark", n_robots=n, dim=2, dof=2, n_params=2,
                         value_counts=(7 * n, 2, n))
    encode_time, data = best(lambda: state_to_bytes(state, layout), repeat)
    decode_time, _ = best(lambda: state_from_bytes(data, layout), repeat)
    pickle_time, pickled = best(lambda: pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL), repeat)
    unpickle_time, _ = best(lambda: pickle.loads(pickled), repeat)
    return {"layout_vs_pickle_bytes": len(data) / len(pickled),
            "layout_vs_pickle_encode": encode_time / pickle_time,
            "layout_vs_pickle_decode": decode_time / unpickle_time}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=5, help="best of this many (default 5)")
    parser.add_argument("--runtimes", default="python,native", help="comma-separated (default python,native)")
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="regionform_state_bench_") as work:
        for runtime in args.runtimes.split(","):
            for n in SIZES:
                rows.append(measure(runtime, n, Path(work), args.repeat))
    print(f"{'runtime':8} {'N':>6} {'bytes':>9} {'B/robot':>8} {'doStep':>9} {'get':>9} {'serialize':>10} "
          f"{'deserial.':>10} {'set':>9} {'fresh':>9}  (ms; best of {args.repeat})")
    for r in rows:
        ms = {k: 1e3 * r[k] for k in ("do_step_s", "get_s", "serialize_s", "deserialize_s", "set_s", "restore_fresh_s")}
        print(f"{r['runtime']:8} {r['robots']:>6} {r['state_bytes']:>9} {r['bytes_per_robot']:>8.1f} "
              f"{ms['do_step_s']:>9.3f} {ms['get_s']:>9.3f} {ms['serialize_s']:>10.3f} {ms['deserialize_s']:>10.3f} "
              f"{ms['set_s']:>9.3f} {ms['restore_fresh_s']:>9.3f}")
    for r in rows:
        if "layout_vs_pickle_bytes" in r:
            print(f"python N = {r['robots']}: binary layout / pickle: bytes {r['layout_vs_pickle_bytes']:.3f}, "
                  f"encode time {r['layout_vs_pickle_encode']:.2f}, decode time {r['layout_vs_pickle_decode']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
