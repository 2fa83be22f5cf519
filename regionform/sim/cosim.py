"""Systems of connected FMUs: the swarm FMU plus other components, run by the master.

A :class:`System` is what a scenario with a ``[leader]`` and an SSP archive
(:mod:`regionform.sim.ssp`) both describe: named FMU components with start values, and
connections from an output of one component to an input of another.

The master couples them the way fixed-step co-simulation engines do (Jacobi, as OSP's
libcosim and Vico's ecos run them): at every communication point t_k it first copies every
connected output, as it stands at t_k, into its input, then records the outputs and steps
*every* component from t_k to t_k+1 with its inputs held. An input therefore sees its
source one communication step late: over [t_k, t_k+1] the swarm's region reference is the
leader's position, velocity and acceleration at t_k, which the swarm FMU extrapolates as
x_o(t) = p + v dt + a dt^2/2. Before the first step the outputs after initialisation are
copied the same way, so the first step already sees the leader's start. (The swarm FMU's
outputs at t_0 itself - V, the region violation - are computed at initialisation, before
any input arrives, from its own ``path.*``: a scenario with a ``[leader]`` sets that to a
static path at the leader's start.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import FMUError, RegionformError, did_you_mean
from ..fmi.fmu_driver import FMUInstance, read_fmu_description

SWARM_OUTPUTS = ("robot[1].x", "V", "n_active")  # what makes a component a regionform swarm FMU


@dataclass(frozen=True)
class Connection:
    """``source.output`` drives ``target.input``."""

    source: str
    output: str
    target: str
    input: str

    def __str__(self) -> str:
        return f"{self.source}.{self.output} -> {self.target}.{self.input}"


@dataclass
class Component:
    """One FMU instance of a system; ``start_values`` are set before initialisation."""

    name: str
    fmu: Path | None  # None: the swarm run in-process by the engine backend
    start_values: dict = field(default_factory=dict)


@dataclass
class System:
    """Components, connections and the default experiment (communication ``step`` in s)."""

    name: str
    components: list
    connections: list
    start_time: float = 0.0
    stop_time: float | None = None
    step: float | None = None
    description: str = ""
    swarm: str = "swarm"  # the component that is the regionform swarm FMU

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise RegionformError(f"no component '{name}'{did_you_mean(name, [c.name for c in self.components])}")


def is_swarm(model_description) -> bool:
    """True for a regionform swarm FMU (robot positions and the metrics as outputs)."""
    outputs = {v.name for v in model_description.modelVariables if v.causality == "output"}
    return all(name in outputs for name in SWARM_OUTPUTS)


def check_connections(system: System, descriptions: dict, unchecked=()) -> None:
    """Every connection joins an existing output to an existing input of the same type, and
    no input is driven twice; ``descriptions`` maps component names to model descriptions
    (components in ``unchecked`` have none)."""
    driven: dict[tuple[str, str], Connection] = {}
    for c in system.connections:
        if (c.target, c.input) in driven:
            raise RegionformError(f"connection {c}: {c.target}.{c.input} is already driven by "
                                  f"{driven[(c.target, c.input)]}")
        driven[(c.target, c.input)] = c
        if c.source in unchecked or c.target in unchecked:
            continue
        ends = []
        for comp, var, causality in ((c.source, c.output, "output"), (c.target, c.input, "input")):
            if comp not in descriptions:
                raise RegionformError(f"connection {c}: no component '{comp}'{did_you_mean(comp, descriptions)}")
            variables = {v.name: v for v in descriptions[comp].modelVariables}
            if var not in variables:
                raise RegionformError(f"connection {c}: {comp} has no variable '{var}'{did_you_mean(var, variables)}")
            if variables[var].causality != causality:
                raise RegionformError(f"connection {c}: {comp}.{var} has causality {variables[var].causality}, "
                                      f"not {causality}")
            ends.append(variables[var])
        if ends[0].type != ends[1].type:
            raise RegionformError(f"connection {c}: connects {ends[0].type} to {ends[1].type}")


class Coupling:
    """The components around the swarm and their connections, exchanged and stepped
    Jacobi-style (module docstring). ``swarm`` names the component the master's swarm
    driver stands for; its values go through that driver's get_values / set_values."""

    def __init__(self, system: System, swarm: str):
        self.system, self.swarm = system, swarm
        self.others = [c for c in system.components if c.name != swarm]
        # a swarm without an FMU runs in-process (engine backend): its driver checks its own names
        self.descriptions = {c.name: read_fmu_description(c.fmu) for c in system.components if c.fmu is not None}
        check_connections(system, self.descriptions, unchecked={c.name for c in system.components if c.fmu is None})
        self.instances: dict = {}
        # the other components' outputs, recorded at every output point as "component.variable"
        self.signal_names = [f"{c.name}.{v.name}" for c in self.others
                             for v in self.descriptions[c.name].modelVariables
                             if v.causality == "output" and v.type in ("Real", "Integer", "Boolean")]
        self._outputs = {c.name: [v.name for v in self.descriptions[c.name].modelVariables
                                  if v.causality == "output" and v.type in ("Real", "Integer", "Boolean")]
                         for c in self.others}

    def open(self, start_time: float) -> None:
        for c in self.others:
            try:
                self.instances[c.name] = FMUInstance(c.fmu, c.start_values, start_time, c.name,
                                                     self.descriptions[c.name])
            except FMUError as exc:
                raise FMUError(f"component {c.name}: {exc}") from None

    def _endpoint(self, name: str, swarm_driver):
        return swarm_driver if name == self.swarm else self.instances[name]

    def exchange(self, swarm_driver) -> None:
        """Copy every connected output, as it is now, into its input (all reads before any write)."""
        reads: dict[str, list[Connection]] = {}
        for c in self.system.connections:
            reads.setdefault(c.source, []).append(c)
        writes: dict[str, dict] = {}
        for source, conns in reads.items():
            values = self._endpoint(source, swarm_driver).get_values([c.output for c in conns])
            for c, value in zip(conns, values):
                writes.setdefault(c.target, {})[c.input] = value
        for target, values in writes.items():
            self._endpoint(target, swarm_driver).set_values(values)

    def record(self) -> list:
        row = []
        for c in self.others:
            row += [float(v) for v in self.instances[c.name].get_values(self._outputs[c.name])]
        return row

    def do_step(self, t: float, h: float) -> None:
        for c in self.others:
            try:
                self.instances[c.name].do_step(t, h)
            except RegionformError as exc:
                raise FMUError(f"component {c.name}: {exc}") from None

    def close(self) -> None:
        for instance in self.instances.values():
            instance.close()
        self.instances = {}

    def sources_of(self, inputs) -> dict:
        """input name of the swarm -> the "component.output" that drives it."""
        return {c.input: f"{c.source}.{c.output}" for c in self.system.connections
                if c.target == self.swarm and c.input in inputs}
