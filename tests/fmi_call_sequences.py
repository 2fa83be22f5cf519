"""Random FMI 2.0 call sequences against any co-simulation FMU, each in a child process.

A seeded generator plays a careless or hostile host: illegal call orders, unknown value
references and wrong types, NaN / inf / 1e300 values, zero, negative, NaN and huge step
sizes, wrong communication points, corrupted, truncated, foreign and pickled state blobs,
reset, terminate and calls after terminate. Each sequence runs in its own child process
driving the FMU through fmpy's low-level ``FMU2Slave``; next to every call the child writes
what the FMI 2.0 state machine allows (``ok``, ``error``, or ``any`` where the outcome depends
on values the host chose) and what the FMU answered, with the messages it logged. After the
sequence the child resets the instance and runs three steps from the start values.

The parent (:func:`check_sequence`) then requires: the child exited by itself (no crash) in
time (no hang); every illegal call returned fmi2Error or fmi2Discard with a logged message;
every legal call returned fmi2OK; any failure logged a message; no call ever returned
fmi2Fatal; and the run after fmi2Reset equals a fresh instance's bit for bit.

Longer runs than the test suite's (any FMU):

    python tests/fmi_call_sequences.py FMU [--seeds 500] [--first 0] [--calls 80]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import pickle
import random
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

if str(Path(__file__).resolve().parent) not in sys.path:  # run as a script: tests/ holds native_host
    sys.path.insert(0, str(Path(__file__).resolve().parent))
from native_host import hostlib  # noqa: E402

OK, WARNING, DISCARD, ERROR, FATAL = range(5)
STATUS_NAMES = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")
WEIRD_REALS = (math.nan, math.inf, -math.inf, 1e300, -1e300, -1.0, 0.0, 5e-324)
WEIRD_INTEGERS = (-(2**31), 2**31 - 1, -1, 0, 99)
BAD_STEPS = (0.0, -0.01, math.nan, math.inf, -math.inf, 1e300)
FINAL_STEPS = 3
STEP = 0.01


# ------------------------------------------------------------------------------- the FMU's variables


@dataclass(frozen=True)
class Variable:
    vr: int
    name: str
    type: str
    causality: str
    start: object
    variability: str = "fixed"


def read_variables(fmu_dir: Path) -> tuple[dict, list[Variable]]:
    from fmpy import read_model_description

    md = read_model_description(str(fmu_dir))
    variables = [Variable(v.valueReference, v.name, v.type, v.causality, _start(v.type, v.start), v.variability)
                 for v in md.modelVariables]
    return {"guid": md.guid, "model_identifier": md.coSimulation.modelIdentifier}, variables


def _start(kind: str, text):
    if text is None:
        return None
    if kind == "Boolean":
        return str(text).lower() in ("true", "1")
    return int(text) if kind == "Integer" else float(text)


# ------------------------------------------------------------------------------- what FMI 2.0 allows


@dataclass
class HostView:
    """What a host may rely on about the instance (FMI 2.0 co-simulation state machine)."""

    phase: str = "instantiated"  # instantiated, initialization, stepping, terminated
    time: float = 0.0
    start_time: float = 0.0
    failed: bool = False  # a step returned fmi2Discard: no further step
    unsure: bool = False  # a value the host set may make initialisation or a step fail
    states: list = field(default_factory=list)  # (fmpy state, HostView at get) per live state
    blobs: list = field(default_factory=list)  # (bytes, HostView at serialisation)

    def snapshot(self) -> "HostView":
        return replace(self, states=[], blobs=[])

    def restore(self, other: "HostView") -> None:
        self.phase, self.time, self.start_time = other.phase, other.time, other.start_time
        self.failed, self.unsure = other.failed, other.unsure


class Sequence:
    """Chooses the next call from the host's view and applies the FMU's answer to that view."""

    def __init__(self, seed: int, variables: list[Variable], fmu):
        self.rng = random.Random(seed)
        self.fmu = fmu
        self.view = HostView()
        self.variables = variables
        self.by_type = {t: [v for v in variables if v.type == t] for t in ("Real", "Integer", "Boolean")}
        self.n_refs = max(v.vr for v in variables) + 1
        self.other_blob = None  # a state blob of another FMU, when the parent passes one

    # ---- the calls -------------------------------------------------------------------
    def next_call(self):
        """(description, expected, function, update) for one random call."""
        r = self.rng
        phase = self.view.phase
        # Mostly what a host would call next, so that every phase is reached and stepped in.
        kinds = [("get", 6), ("set", 8), ("setup", 4 if phase == "instantiated" else 1),
                 ("enter", 6 if phase == "instantiated" else 1), ("exit", 8 if phase == "initialization" else 1),
                 ("step", 14 if phase == "stepping" else 2), ("bad_step", 3), ("terminate", 1), ("reset", 4 if phase == "terminated" else 1),
                 ("get_state", 2), ("set_state", 2), ("free_state", 1), ("serialize", 2), ("deserialize", 2),
                 ("bad_blob", 2)]
        kind = r.choices([k for k, _ in kinds], [w for _, w in kinds])[0]
        return getattr(self, f"_{kind}")()

    def _get(self):
        r, v = self.rng, self.view
        kind = r.choice([t for t in self.by_type if self.by_type[t]])
        refs = [x.vr for x in r.sample(self.by_type[kind], min(len(self.by_type[kind]), r.randint(1, 6)))]
        # FMI 2.0 allows no get before initialisation mode (an FMU may answer start values), and
        # in initialisation mode outputs come from the parameters the host set.
        early = v.phase == "instantiated" or (v.phase == "initialization" and v.unsure)
        expected = "any" if early else "ok"
        if r.random() < 0.25:
            expected = "error"
            wrong = [x for x in self.variables if x.type != kind]
            refs.insert(r.randrange(len(refs) + 1),
                        r.choice([self.n_refs, self.n_refs + 7, 2**32 - 1] + [x.vr for x in wrong[:50]]))
        getter = getattr(self.fmu, f"get{kind}")
        return f"get{kind}({refs})", expected, lambda: getter(refs), None

    def _set(self):
        r, v = self.rng, self.view
        kind = r.choice([t for t in self.by_type if self.by_type[t]])
        pool = self.by_type[kind]
        chosen = r.sample(pool, min(len(pool), r.randint(1, 4)))
        values = [self._value(x) for x in chosen]
        weird = any(not (value == x.start or value != value and x.start != x.start)  # NaN starts stay NaN
                    for value, x in zip(values, chosen))
        refs = [x.vr for x in chosen]
        causalities = {x.causality for x in chosen}
        fixed = any(x.causality == "parameter" and x.variability != "tunable" for x in chosen)
        if v.phase == "terminated" or "output" in causalities or (v.phase == "stepping" and fixed):
            expected = "error"
        else:
            expected = "ok"
        if r.random() < 0.1:
            refs[r.randrange(len(refs))] = r.choice([self.n_refs, 2**32 - 1])
            expected = "error"
        setter = getattr(self.fmu, f"set{kind}")

        def update(status):
            if status <= WARNING and weird:
                self.view.unsure = True

        return f"set{kind}({refs}, {values})", expected, lambda: setter(refs, values), update

    def _value(self, variable: Variable):
        r = self.rng
        start = variable.start
        if variable.type == "Boolean":
            return r.random() < 0.5 if r.random() < 0.3 else bool(start)
        integer = variable.type == "Integer"
        if r.random() < 0.6 and start is not None:
            return start
        if integer:
            return r.choice(WEIRD_INTEGERS)
        return r.choice(WEIRD_REALS + (r.uniform(-2.0, 2.0),))

    def _setup(self):
        v = self.view
        start = 0.0 if self.rng.random() < 0.8 else self.rng.choice([0.5, math.nan, -1e300])
        expected = "ok" if v.phase == "instantiated" and math.isfinite(start) else "error"

        def update(status):
            if status <= WARNING:
                self.view.start_time = start
                if abs(start) > 1e6:
                    self.view.unsure = True

        return f"setupExperiment(startTime={start})", expected, lambda: self.fmu.setupExperiment(startTime=start), update

    def _enter(self):
        expected = "ok" if self.view.phase == "instantiated" else "error"

        def update(status):
            if status <= WARNING:
                self.view.phase = "initialization"

        return "enterInitializationMode()", expected, self.fmu.enterInitializationMode, update

    def _exit(self):
        v = self.view
        expected = ("any" if v.unsure else "ok") if v.phase == "initialization" else "error"

        def update(status):
            if status <= WARNING:
                self.view.phase, self.view.time = "stepping", self.view.start_time

        return "exitInitializationMode()", expected, self.fmu.exitInitializationMode, update

    def _step(self, h=None, t=None):
        v = self.view
        h = h if h is not None else self.rng.choice([STEP, STEP, 0.005, 0.02, self.rng.uniform(1e-4, 0.05)])
        t = v.time if t is None else t
        legal = v.phase == "stepping" and not v.failed and t == v.time and 0 < h < 10 and math.isfinite(t)
        expected = ("any" if v.unsure else "ok") if legal else "error"

        def update(status):
            if status <= WARNING:
                self.view.time = t + h
            elif status == DISCARD:
                self.view.failed = True

        return (f"doStep({t!r}, {h!r})", expected,
                lambda: self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h), update)

    def _bad_step(self):
        r, v = self.rng, self.view
        if r.random() < 0.6:
            return self._step(h=r.choice(BAD_STEPS))
        return self._step(t=r.choice([v.time + 0.5, v.time - STEP, math.nan, math.inf]))

    def _terminate(self):
        expected = "ok" if self.view.phase == "stepping" else "error"

        def update(status):
            if status <= WARNING:
                self.view.phase = "terminated"

        return "terminate()", expected, self.fmu.terminate, update

    def _reset(self):
        def update(status):
            if status <= WARNING:
                self.view.restore(HostView())

        return "reset()", "ok", self.fmu.reset, update

    def _get_state(self):
        holder = {}

        def call():
            holder["state"] = self.fmu.getFMUstate()

        def update(status):
            if status <= WARNING:
                self.view.states.append((holder["state"], self.view.snapshot()))

        return "getFMUstate()", "ok", call, update

    def _set_state(self):
        if not self.view.states:
            return self._get_state()
        state, saved = self.rng.choice(self.view.states)

        def update(status):
            if status <= WARNING:
                self.view.restore(saved)

        return "setFMUstate(saved)", "ok", lambda: self.fmu.setFMUstate(state), update

    def _free_state(self):
        if not self.view.states:
            return self._get_state()
        entry = self.view.states.pop(self.rng.randrange(len(self.view.states)))
        return "freeFMUstate(saved)", "ok", lambda: self.fmu.freeFMUstate(entry[0]), None

    def _serialize(self):
        if not self.view.states:
            return self._get_state()
        state, saved = self.rng.choice(self.view.states)
        holder = {}

        def call():
            holder["blob"] = self.fmu.serializeFMUstate(state)

        def update(status):
            if status <= WARNING:
                self.view.blobs.append((holder["blob"], saved))

        return "serializeFMUstate(saved)", "ok", call, update

    def _deserialize(self):
        if not self.view.blobs:
            return self._serialize()
        blob, saved = self.rng.choice(self.view.blobs)
        holder = {}

        def call():
            holder["state"] = self.fmu.deSerializeFMUstate(blob)

        def update(status):
            if status <= WARNING:
                self.view.states.append((holder["state"], saved))

        return f"deSerializeFMUstate({len(blob)} bytes)", "ok", call, update

    def _bad_blob(self):
        r = self.rng
        blob = r.choice(self.view.blobs)[0] if self.view.blobs else b""
        choices = ["empty", "random", "pickle"]
        if blob:
            choices += ["truncated", "flipped", "extended"]
        if self.other_blob:
            choices.append("foreign")
        what = r.choice(choices)
        if what == "empty":
            bad = b""
        elif what == "random":
            bad = bytes(r.getrandbits(8) for _ in range(r.randint(1, 300)))
        elif what == "pickle":
            bad = pickle.dumps({"phase": "stepping", "values": [1.0, 2.0]})
        elif what == "truncated":
            bad = blob[:r.randrange(len(blob))]
        elif what == "flipped":
            at = r.randrange(8 * len(blob))
            bad = bytearray(blob)
            bad[at // 8] ^= 1 << (at % 8)
            bad = bytes(bad)
        elif what == "extended":
            bad = blob + bytes(r.randint(1, 16))
        else:
            bad = self.other_blob
        return f"deSerializeFMUstate({what}, {len(bad)} bytes)", "error", lambda: self.fmu.deSerializeFMUstate(bad), None


# ------------------------------------------------------------------------------- the child


def child_main(fmu_dir: Path, seed: int, n_calls: int, other_blob_path: str | None) -> None:
    """Run one sequence on the extracted FMU in ``fmu_dir``; JSON lines on stdout."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    from fmpy.logging import addLoggerProxy

    fmu_dir = Path(fmu_dir).resolve()
    info, variables = read_variables(fmu_dir)
    messages = []

    def log(component, instance, status, category, message):
        messages.append((STATUS_NAMES[status] if 0 <= status < 6 else str(status), message.decode("utf-8", "replace")))

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(log)
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory
    addLoggerProxy(ctypes.byref(callbacks))
    fmu = FMU2Slave(guid=info["guid"], unzipDirectory=str(fmu_dir), modelIdentifier=info["model_identifier"],
                    instanceName=f"sequence{seed}")
    fmu.instantiate(callbacks=callbacks, loggingOn=False)
    sequence = Sequence(seed, variables, fmu)
    if other_blob_path:
        sequence.other_blob = Path(other_blob_path).read_bytes()

    def emit(record):
        sys.stdout.write(json.dumps(record) + "\n")
        sys.stdout.flush()

    for k in range(n_calls):
        description, expected, call, update = sequence.next_call()
        emit({"k": k, "call": description, "expected": expected, "started": True})
        before = len(messages)
        try:
            call()
            status = OK
        except FMICallException as exc:
            status = exc.status
        if update is not None:
            update(status)
        emit({"k": k, "call": description, "expected": expected, "status": status, "messages": messages[before:]})

    # The instance must be usable after fmi2Reset: the start values' run, bit for bit.
    before = len(messages)
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    outputs = [v.vr for v in variables if v.causality == "output" and v.type == "Real"]
    final = []
    for k in range(FINAL_STEPS):
        fmu.doStep(currentCommunicationPoint=k * STEP, communicationStepSize=STEP)
        final.append(list(fmu.getReal(outputs)))
    fmu.terminate()
    for state, _ in sequence.view.states:
        fmu.freeFMUstate(state)
    fmu.freeInstance()
    emit({"final": final, "messages": messages[before:]})


# ------------------------------------------------------------------------------- the parent


@dataclass
class Outcome:
    seed: int
    records: list
    final: list | None
    returncode: int | None
    stderr: str
    timed_out: bool


def run_sequence(fmu_dir: Path, seed: int, n_calls: int = 80, *, timeout: float = 120.0,
                 other_blob: Path | None = None) -> Outcome:
    """Run sequence ``seed`` in a child process; the child's records, whatever happened."""
    command = [sys.executable, str(Path(__file__).resolve()), "--child", str(fmu_dir), "--first", str(seed),
               "--calls", str(n_calls)]
    if other_blob is not None:
        command += ["--other-blob", str(other_blob)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
        stdout, returncode, stderr, timed_out = done.stdout, done.returncode, done.stderr, False
    except subprocess.TimeoutExpired as exc:
        stdout = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        stderr = exc.stderr.decode() if isinstance(exc.stderr, bytes) else (exc.stderr or "")
        returncode, timed_out = None, True
    records, final = [], None
    for line in stdout.splitlines():
        record = json.loads(line)
        if "final" in record:
            final = record["final"]
        else:
            records.append(record)  # a call started, and (with "status") finished
    return Outcome(seed, records, final, returncode, stderr, timed_out)


def check_sequence(outcome: Outcome, reference_final) -> list[str]:
    """Every way the sequence broke the calling rules; [] when it did not."""
    problems = []
    where = f"seed {outcome.seed}"
    unfinished = [r for r in outcome.records if "status" not in r]
    finished = {r["k"] for r in outcome.records if "status" in r}
    hanging = [r for r in unfinished if r["k"] not in finished]
    if outcome.timed_out:
        problems.append(f"{where}: no answer within the time limit, last call {hanging[-1]['call'] if hanging else '?'}")
    elif outcome.returncode != 0:
        last = hanging[-1]["call"] if hanging else "after the sequence"
        problems.append(f"{where}: child exited with {outcome.returncode} at {last}:\n{outcome.stderr[-2000:]}")
    for r in outcome.records:
        if "status" not in r:
            continue
        status, expected, logged = r["status"], r["expected"], [m for s, m in r["messages"] if s != "OK"]
        call = f"{where} call {r['k']} {r['call']}"
        if status == FATAL:
            problems.append(f"{call}: fmi2Fatal")
        elif expected == "ok" and status > WARNING:
            problems.append(f"{call}: legal call answered {STATUS_NAMES[status]}: {logged}")
        elif expected == "error" and status not in (DISCARD, ERROR):
            problems.append(f"{call}: illegal call answered {STATUS_NAMES[status]}")
        elif status in (DISCARD, ERROR) and not logged:
            problems.append(f"{call}: {STATUS_NAMES[status]} without a logged message")
    if not outcome.timed_out and outcome.returncode == 0 and outcome.final != reference_final:
        problems.append(f"{where}: the run after fmi2Reset differs from a fresh instance's")
    return problems


def run_many(fmu_dir: Path, seeds, n_calls: int = 80, *, other_blob: Path | None = None, workers: int = 1):
    """(problems, outcomes) for the sequences ``seeds`` on the extracted FMU ``fmu_dir``."""
    from concurrent.futures import ThreadPoolExecutor

    reference = run_sequence(fmu_dir, -1, 0)
    if reference.final is None:
        return [f"a fresh instance did not run: {reference.stderr[-2000:]}"], []
    with ThreadPoolExecutor(max_workers=workers) as pool:
        outcomes = list(pool.map(lambda s: run_sequence(fmu_dir, s, n_calls, other_blob=other_blob), seeds))
    problems = [p for outcome in outcomes for p in check_sequence(outcome, reference.final)]
    return problems, outcomes


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("fmu", help=".fmu file (or, with --child, an extracted FMU folder)")
    parser.add_argument("--seeds", type=int, default=200, help="number of sequences (default 200)")
    parser.add_argument("--first", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--calls", type=int, default=80, help="calls per sequence (default 80)")
    parser.add_argument("--workers", type=int, default=2, help="child processes at once (default 2)")
    parser.add_argument("--other-blob", help="a serialized state of another FMU, offered as a foreign blob")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child_main(Path(args.fmu), args.first, args.calls, args.other_blob)
        return 0
    fmu = Path(args.fmu)
    if not fmu.is_file():
        print(f"error: {fmu}: no such FMU file", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="fmi_sequences_") as scratch:
        problems, outcomes = run_many(hostlib.extract_fmu(fmu, Path(scratch)), range(args.first, args.first + args.seeds),
                                      args.calls, other_blob=Path(args.other_blob) if args.other_blob else None,
                                      workers=args.workers)
    calls = sum(1 for o in outcomes for r in o.records if "status" in r)
    illegal = sum(1 for o in outcomes for r in o.records if r.get("expected") == "error" and "status" in r)
    print(f"{len(outcomes)} sequences, {calls} calls ({illegal} illegal): {len(problems)} problems")
    for problem in problems:
        print(problem)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
