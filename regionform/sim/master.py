"""The co-simulation master: one loop, two backends.

The loop maps a scenario onto a driver, applies events (robots leaving and joining) at
communication points, steps with ``t = t0 + (k + 1) h`` (never by summing steps), and reads
outputs at the output interval. The ``engine`` driver advances an in-process
:class:`~regionform.engine.core.Engine`; the ``fmu`` driver advances the same engine inside the
FMU through fmpy. Both see the same communication points, so they agree to round-off.
"""

from __future__ import annotations

import math
import re
import sys
import time as wallclock
from pathlib import Path

import numpy as np

from ..engine.core import Engine
from ..errors import DivergenceError, RegionformError
from ..fmi.fmu_driver import FMUDriver
from ..metrics import METRIC_NAMES
from ..scenario.core import load_scenario
from .cosim import Coupling
from .leader_fmu import leader_system
from .results import Result

BACKENDS = ("fmu", "engine")
TIME_TOLERANCE = 1e-9  # relative to the output interval


def output_times(start: float, stop: float, interval: float) -> np.ndarray:
    """Output grid t_k = start + k * interval up to ``stop`` (``stop`` itself always included)."""
    span = (stop - start) / interval
    n = round(span)
    if abs(span - n) > TIME_TOLERANCE * max(1.0, span):
        n = math.floor(span)
    times = start + np.arange(n + 1) * interval
    if stop - times[-1] > TIME_TOLERANCE * interval:
        times = np.append(times, stop)
    else:
        times[-1] = stop if n else times[-1]
    return times


def communication_points(scenario) -> tuple[np.ndarray, np.ndarray]:
    """All communication points (outputs and events) and a mask of those that are outputs."""
    outputs = output_times(scenario.start_time, scenario.stop_time, scenario.output_interval)
    tol = TIME_TOLERANCE * scenario.output_interval
    event_times = np.asarray([e.time for e in scenario.events], dtype=float)
    extra = event_times[_distance_to_nearest(outputs, event_times) > tol]
    points = np.unique(np.concatenate([outputs, extra]))
    is_output = _distance_to_nearest(outputs, points) <= tol
    return points, is_output


def _distance_to_nearest(grid: np.ndarray, times: np.ndarray) -> np.ndarray:
    """|t - nearest grid point| for each t (``grid`` sorted), in O(n) memory: a points x
    outputs matrix would need 20 GB for a 500 s run at 0.01 s."""
    right = np.clip(np.searchsorted(grid, times), 1, len(grid) - 1) if len(grid) > 1 else np.zeros(len(times), int)
    left = np.maximum(right - 1, 0)
    return np.minimum(np.abs(times - grid[left]), np.abs(times - grid[right]))


class EngineDriver:
    """Runs the scenario on an in-process engine."""

    name = "engine"

    def __init__(self, scenario):
        self.engine = Engine(scenario)
        axes = "xyz"[: self.engine.dim]
        # the swarm FMU's reference.* inputs (fmi.table), applied at each step as its slave does
        self._reference = {"reference.use_external": False,
                           **{f"reference.{p}{a}": 0.0 for p in ("", "v", "a") for a in axes}}
        self._reference_keys = [[f"reference.{p}{a}" for a in axes] for p in ("", "v", "a")]
        self._external_on = True  # the engine's reference is switched off at the first step unless wanted

    def set_active(self, active, entry_positions) -> None:
        self.engine.apply_inputs(active, entry_positions)

    def set_values(self, values: dict) -> None:
        """Inputs set by coupled FMUs: the region reference (reference.use_external, .x, .vx, .ax ...)."""
        unknown = [name for name in values if name not in self._reference]
        if unknown:
            raise RegionformError(f"the engine backend takes only the reference inputs ({', '.join(self._reference)}),"
                                  f" not {unknown[0]}; use --backend fmu")
        self._reference.update(values)

    def get_values(self, names) -> list:
        """Outputs by FMU name: the metrics and robot[i].x, .vx, ... (1-based robots)."""
        pos, vel, metrics = self.read()
        out = []
        for name in names:
            match = re.fullmatch(r"robot\[(\d+)\]\.(v?)([xyz])", name)
            if name in metrics:
                out.append(metrics[name])
            elif match and 1 <= int(match[1]) <= len(pos) and "xyz".index(match[3]) < self.engine.dim:
                out.append((vel if match[2] else pos)[int(match[1]) - 1, "xyz".index(match[3])])
            else:
                raise RegionformError(f"the engine backend has no output '{name}'; use --backend fmu")
        return out

    def do_step(self, t: float, h: float) -> None:
        ref = self._reference
        if ref["reference.use_external"]:
            self.engine.set_external_reference(True, *([ref[key] for key in keys] for keys in self._reference_keys))
            self._external_on = True
        elif self._external_on:  # switched off once; the engine stays on its path until it is switched on again
            self.engine.set_external_reference(False)
            self._external_on = False
        self.engine.advance(t, h)

    def read_positions(self):
        return self.engine.q[:, : self.engine.dim].copy()

    def read(self):
        """(positions, velocities, metrics) now: the arrays are views of the engine's state, valid
        until the next step (as the fmu driver's, views of its output buffer until the next read)."""
        e = self.engine
        return e.q[:, : e.dim], e.v[:, : e.dim], e.measure()

    def read_headings(self):
        """Unicycle headings (rad): the stored coordinate after the point p (regionform.robots.unicycle)."""
        return self.engine.q[:, self.engine.dim].copy()

    def close(self) -> None:
        pass


def make_driver(scenario, backend: str, fmu_path=None, runtime: str = "python"):
    if backend == "engine":
        if fmu_path is not None:
            raise RegionformError("--fmu only applies to the fmu backend")
        if runtime != "python":
            raise RegionformError("--runtime only applies to the fmu backend")
        return EngineDriver(scenario)
    if backend == "fmu":
        return FMUDriver(scenario, fmu_path, runtime=runtime)
    raise RegionformError(f"unknown backend '{backend}': choose one of {', '.join(BACKENDS)}")


def simulate(scenario, backend: str = "engine", *, fmu_path=None, progress: bool = False,
             runtime: str = "python", system=None, start_values=None) -> Result:
    """Run ``scenario`` on ``backend`` ("engine" or "fmu") and return its :class:`Result`.

    ``runtime`` picks the FMU the fmu backend builds when ``fmu_path`` is None: "python"
    (pythonfmu) or "native" (self-contained C, regionform.fmi.native_build).

    ``system`` (a :class:`regionform.sim.cosim.System` whose component ``system.swarm`` is this
    scenario's FMU; by default the scenario's own, e.g. with a ``[leader]``) couples other
    FMUs to the swarm, Jacobi-style with one communication step of delay (regionform.sim.cosim);
    their outputs become the result's ``signals``. ``start_values`` are set on the swarm FMU
    after the scenario's.

    A run that diverges or is interrupted (Ctrl-C) returns the series up to the last good
    output point with ``status = "incomplete"`` and a message naming time (and robot).
    """
    if isinstance(scenario, (str,)) or hasattr(scenario, "__fspath__"):
        scenario = load_scenario(scenario)
    started = wallclock.perf_counter()
    points, is_output = communication_points(scenario)
    n_out = int(is_output.sum())
    N, dim = scenario.n_robots, scenario.model.dim
    positions = np.empty((n_out, N, dim))
    velocities = np.empty((n_out, N, dim))
    active_series = np.empty((n_out, N), dtype=bool)
    headings = np.empty((n_out, N)) if scenario.model.kinematic else None
    metrics = {m: np.empty(n_out) for m in METRIC_NAMES}
    events = list(scenario.events)
    tol = TIME_TOLERANCE * scenario.output_interval
    active = np.array(scenario.initially_active, dtype=bool)
    status, message, recorded = "complete", None, 0
    if system is None and getattr(scenario, "leader", None) is not None:
        system = leader_system(scenario, fmu_path, runtime=runtime, swarm_fmu=backend == "fmu")
    coupling = _coupling(system, backend)
    if system is not None:
        swarm = system.component(system.swarm)
        fmu_path, start_values = swarm.fmu, {**swarm.start_values, **(start_values or {})}
    if backend == "engine" and system is not None:
        driver = EngineDriver(scenario)  # the swarm in-process, coupled to the other FMUs all the same
        driver.set_values({k: v for k, v in (start_values or {}).items() if k.startswith("reference.")})
    else:
        driver = (make_driver(scenario, backend, fmu_path, runtime) if start_values is None
                  else _fmu_driver(scenario, fmu_path, runtime, start_values))
    signals = np.empty((n_out, len(coupling.signal_names))) if coupling else None
    reference_inputs = [f"reference.{a}" for a in "xyz"[:dim]]
    reference_sources = coupling.sources_of(reference_inputs) if coupling else {}
    bar = None
    try:
        if coupling:
            coupling.open(scenario.start_time)
        bar = _progress_bar(scenario, progress)  # after the FMUs: a failed build or load leaves no bar open
        # Python floats and bools: stepping through numpy scalars costs more than the loop's own work.
        # Per output point the loop does only what a point needs (the run's cost per robot grows
        # with whatever it adds here at 20-40 robots): the events' test is one comparison with the
        # next event's time, the metric columns are paired with their names once.
        times, outputs = points.tolist(), is_output.tolist()
        last = len(times) - 1
        metric_columns = list(metrics.items())
        next_event = events[0].time if events else math.inf
        read, do_step = driver.read, driver.do_step
        for k, t in enumerate(times):
            if coupling:
                coupling.exchange(driver)  # Jacobi: every input takes its source's value at t

            # Outputs first, then the events' inputs (the usual co-simulation order): the FMU
            # applies inputs in its next doStep, so a row at an event time shows the state
            # before the event on both backends.
            if outputs[k]:
                pos, vel, m = read()
                positions[recorded] = pos
                velocities[recorded] = vel
                active_series[recorded] = active
                if headings is not None:
                    headings[recorded] = driver.read_headings()
                for name, column in metric_columns:
                    column[recorded] = m[name]
                if coupling:
                    signals[recorded] = coupling.record()
                recorded += 1
                if bar is not None:
                    bar.update(t - scenario.start_time - bar.n)
            if next_event <= t + tol:  # the test of the events' own times, below
                due = [e for e in events if e.time <= t + tol]
                events = events[len(due):]
                next_event = events[0].time if events else math.inf
                entry = driver.read_positions()  # a robot rejoins where it left unless told otherwise
                for e in due:
                    active[list(e.leave)] = False
                    active[list(e.join)] = True
                    if e.join_positions is not None:
                        entry[list(e.join)] = e.join_positions
                driver.set_active(active, entry)
            if k < last:
                # Communication points come from t0 + k h (and event times), never from a running sum.
                interval = times[k + 1] - t
                do_step(t, interval)
                if coupling:
                    coupling.do_step(t, interval)
    except DivergenceError as exc:
        status, message = "incomplete", str(exc)
    except KeyboardInterrupt:
        status, message = "incomplete", f"interrupted after t = {points[is_output][max(recorded - 1, 0)]:.6g} s"
    finally:
        driver.close()
        if coupling:
            coupling.close()
        if bar is not None:
            bar.close()
    if recorded == 0:
        raise RegionformError(message or "the run produced no output")
    out_times = points[is_output][:recorded]
    series = {} if not coupling else {name: signals[:recorded, j] for j, name in enumerate(coupling.signal_names)}
    extra = {} if not coupling else _system_summary(system, reference_sources, reference_inputs)
    reference = None
    if len(reference_sources) == dim and extra.get("reference_signals"):
        reference = np.column_stack([series[reference_sources[name]] for name in reference_inputs])
    return Result(
        scenario=scenario,
        backend=driver.name,
        time=out_times,
        positions=positions[:recorded],
        velocities=velocities[:recorded],
        active=active_series[:recorded],
        metrics={name: series[:recorded] for name, series in metrics.items()},
        status=status,
        message=message,
        wall_time=wallclock.perf_counter() - started,
        headings=None if headings is None else headings[:recorded],
        signals=series,
        reference=reference,
        extra=extra,
    )


def _coupling(system, backend):
    if system is None:
        return None
    return Coupling(system, system.swarm)


def _fmu_driver(scenario, fmu_path, runtime, start_values):
    return FMUDriver(scenario, fmu_path, runtime, start_values)


def _system_summary(system, reference_sources, reference_inputs) -> dict:
    """What summary.json says about a coupled run; reference_signals drive the region when the
    swarm follows its reference.* inputs (reference.use_external)."""
    swarm = system.component(system.swarm)
    external = bool(swarm.start_values.get("reference.use_external", False)) or "reference.use_external" in {
        c.input for c in system.connections if c.target == system.swarm}
    follows = external and len(reference_sources) == len(reference_inputs)
    return {
        "system": {
            "name": system.name,
            "components": {c.name: Path(c.fmu).name if c.fmu else "(in-process engine)" for c in system.components},
            "connections": [str(c) for c in system.connections],
            "master_algorithm": "Jacobi: outputs at t_k copied to inputs, then every component steps to t_k+1",
        },
        "reference_signals": [reference_sources[name] for name in reference_inputs] if follows else None,
    }


def _progress_bar(scenario, wanted: bool):
    if not wanted or not sys.stderr.isatty():
        return None  # no bar in logs and pipes: carriage returns would litter them
    from tqdm import tqdm

    # delay: runs shorter than a few seconds show no bar at all.
    return tqdm(
        total=float(scenario.stop_time - scenario.start_time),
        unit="s",
        unit_scale=False,
        delay=3.0,
        bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s simulated [{elapsed}<{remaining}]",
        leave=False,
    )
