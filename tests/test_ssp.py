"""SSP archives: written by ``regionform ssp``, valid SSP 1.0, run by the master with the
same numbers as ``regionform run``; a user's SSP with an FMU we did not build runs too."""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from regionform.cli import EXIT_INPUT, main
from regionform.sim.results import load_result

SHORT = "simulation.stop_time=0.3"


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _ssp(name, *args):
    assert main(["ssp", name, "--out", f"{name}.ssp", *args]) == 0
    return Path(f"{name}.ssp")


def test_ring_archive_validates_and_holds_the_scenario(workdir):
    from fmpy import read_model_description
    from fmpy.ssp.ssd import read_ssd

    from regionform.fmi.variables import parameters_from_scenario
    from regionform.scenario.core import load_scenario

    path = _ssp("ring", "--robots", "9", "--set", SHORT)
    ssd = read_ssd(str(path), validate=True)  # the SSD and its SSV parameter set, against the SSP 1.0 schemas
    (swarm,) = ssd.system.elements
    assert swarm.name == "swarm" and swarm.source == "resources/swarm.fmu"
    with zipfile.ZipFile(path) as z:
        z.extract("resources/swarm.fmu", workdir)
        ssd_text = z.read("SystemStructure.ssd").decode()
    md = read_model_description(str(workdir / "resources" / "swarm.fmu"))
    io = {(v.name, v.causality) for v in md.modelVariables if v.causality in ("input", "output")}
    assert {(c.name, c.kind) for c in swarm.connectors} == io
    (parameters,) = swarm.parameterBindings[0].parameterValues
    assert parameters.name == "scenario"
    bound = {p.name: p.value for p in parameters.parameters}
    expected = parameters_from_scenario(load_scenario("ring", overrides={"robots.count": 9, "simulation.stop_time": 0.3}))
    # the entry inputs start NaN ("rejoin where it left"), the FMU's own start value: left out,
    # since SSV reals are finite numbers
    unbound = {k for k, v in expected.items() if isinstance(v, float) and np.isnan(v)}
    assert unbound == {f"robot[{i}].{a}_entry" for i in range(1, 10) for a in "xy"}
    assert all(str(v.start).lower() == "nan" for v in md.modelVariables if v.name in unbound)
    assert set(bound) == set(expected) - unbound
    assert all(float(bound[k]) == float(v) for k, v in expected.items() if k in bound and not isinstance(v, bool))
    assert 'stopTime="0.3"' in ssd_text and 'baseStepSize="0.01"' in ssd_text


def test_leader_follow_archive_has_two_components_and_the_reference_connections(workdir):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(_ssp("leader_follow", "--robots", "9", "--set", SHORT)), validate=True)
    assert [e.name for e in ssd.system.elements] == ["swarm", "leader"]
    links = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections}
    assert links == {("leader", a, "swarm", f"reference.{a}") for a in ("x", "y", "vx", "vy", "ax", "ay")}
    swarm_values = {p.name: p.value for p in ssd.system.elements[0].parameterBindings[0].parameterValues[0].parameters}
    assert swarm_values["reference.use_external"] == "true"


@pytest.mark.parametrize("scenario, runtime", [("ring", "python"), ("leader_follow", "python"),
                                               ("leader_follow", "native")])
def test_master_runs_the_archive_exactly_as_the_scenario(workdir, scenario, runtime):
    from fmpy.ssp.ssd import read_ssd

    from regionform.fmi.native_build import is_native

    path = _ssp(scenario, "--robots", "9", "--set", SHORT, "--runtime", runtime)
    read_ssd(str(path), validate=True)
    with zipfile.ZipFile(path) as z:
        z.extract("resources/swarm.fmu", workdir)
    from fmpy import read_model_description

    assert is_native(read_model_description(str(workdir / "resources" / "swarm.fmu"))) == (runtime == "native")
    assert main(["run", scenario, "--robots", "9", "--set", SHORT, "--out", "direct", "--no-figures", "--quiet",
                 "--runtime", runtime]) == 0
    assert main(["run", str(path), "--out", "from_ssp", "--quiet"]) == 0
    direct, from_ssp = (np.loadtxt(f"{d}/result.csv", delimiter=",", skiprows=1) for d in ("direct", "from_ssp"))
    assert direct.shape == from_ssp.shape == (31, from_ssp.shape[1])
    assert np.array_equal(direct, from_ssp)
    summary = json.loads(Path("from_ssp/summary.json").read_text())
    assert summary["status"] == "complete" and summary["scenario"]["robots"]["count"] == 9
    assert Path("from_ssp/snapshots.png").is_file()
    if scenario == "leader_follow":
        result = load_result("from_ssp")
        assert summary["reference_signals"] == ["leader.x", "leader.y"]
        assert np.array_equal(result.reference, np.column_stack([result.signals["leader.x"], result.signals["leader.y"]]))
        assert result.signals["leader.x"][-1] > 0.01  # the leader moved, and the swarm's region with it


CONSTANT_VELOCITY = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class ConstantVelocity(Fmi2Slave):
    """A point moving at constant velocity: x = x0 + u t, y = y0 + w t."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x0 = self.y0 = self.u = self.w = 0.0
        self.x = self.y = self.vx = self.vy = self.ax = self.ay = 0.0
        for name in ("x0", "y0", "u", "w"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability="fixed"))
        for name in ("x", "y", "vx", "vy", "ax", "ay"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.x, self.y, self.vx, self.vy = self.x0, self.y0, self.u, self.w

    def do_step(self, current_time, step_size):
        t = current_time + step_size
        self.x, self.y = self.x0 + self.u * t, self.y0 + self.w * t
        return True
'''


def _user_ssd(cv_params: str) -> str:
    links = "".join(f'<ssd:Connection startElement="cv" startConnector="{a}" endElement="rf" endConnector="reference.{b}"/>'
                    for a, b in (("x", "x"), ("y", "y"), ("vx", "vx"), ("vy", "vy"), ("ax", "ax"), ("ay", "ay")))
    inputs = "".join(f'<ssd:Connector name="reference.{a}" kind="input"><ssc:Real/></ssd:Connector>'
                     for a in ("x", "y", "vx", "vy", "ax", "ay"))
    outputs = "".join(f'<ssd:Connector name="{a}" kind="output"><ssc:Real/></ssd:Connector>'
                      for a in ("x", "y", "vx", "vy", "ax", "ay"))
    return f'''<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="user_system">
  <ssd:System name="user_system">
    <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
      <ssv:ParameterSet version="1.0" name="values"><ssv:Parameters>
        <ssv:Parameter name="rf.reference.use_external"><ssv:Boolean value="true"/></ssv:Parameter>
      </ssv:Parameters></ssv:ParameterSet>
    </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
    <ssd:Elements>
      <ssd:Component name="rf" source="resources/swarm.fmu">
        <ssd:Connectors>{inputs}<ssd:Connector name="V" kind="output"><ssc:Real/></ssd:Connector></ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding source="resources/rf.ssv"/></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="cv" source="resources/cv.fmu">
        <ssd:Connectors>{outputs}</ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>{cv_params}</ssd:ParameterValues>
        </ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>{links}</ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="0.5"/>
</ssd:SystemStructureDescription>'''


def test_user_ssp_with_a_foreign_leader_runs_like_a_line_path(workdir, fmu9):
    """A hand-written SSP: our 9-robot FMU named "rf" and a constant-velocity point built here
    with pythonfmu steer it. Its region then moves like the line path x_o = start + v t, which
    the scenario alone runs: both agree to round-off."""
    from pythonfmu import FmuBuilder

    from regionform.fmi.variables import parameters_from_scenario
    from regionform.scenario.core import load_scenario
    from regionform.sim.ssp import parameter_set

    (workdir / "cv.py").write_text(CONSTANT_VELOCITY)
    cv = FmuBuilder.build_FMU(workdir / "cv.py", dest=workdir)
    start, velocity = [0.5, -0.2], [0.4, 0.3]
    ring = {"robots.count": 9, "simulation.stop_time": 0.5}
    line = load_scenario("ring", overrides={**ring, "path": {"kind": "line", "start": start, "velocity": velocity},
                                            "robots.initial.center": start})
    static = load_scenario("ring", overrides={**ring, "path": {"kind": "static", "position": start},
                                              "robots.initial.center": start})
    from fmpy import read_model_description

    types = {v.name: v.type for v in read_model_description(str(fmu9)).modelVariables}
    cv_params = ('<ssv:ParameterSet version="1.0" name="cv"><ssv:Parameters>'
                 + "".join(f'<ssv:Parameter name="{n}"><ssv:Real value="{v!r}"/></ssv:Parameter>'
                           for n, v in zip(("x0", "y0", "u", "w"), start + velocity))
                 + "</ssv:Parameters></ssv:ParameterSet>")
    with zipfile.ZipFile("user.ssp", "w") as z:
        z.writestr("SystemStructure.ssd", _user_ssd(cv_params))
        values = {k: v for k, v in parameters_from_scenario(static).items() if not k.endswith("_entry")}  # NaN
        z.writestr("resources/rf.ssv", parameter_set(values, types))
        z.write(fmu9, "resources/swarm.fmu")
        z.write(cv, "resources/cv.fmu")
    assert main(["run", "user.ssp", "--step", "0.01", "--out", "user", "--quiet"]) == 0
    assert main(["run", "--fmu", str(fmu9), "ring", "--robots", "9", "--set", "simulation.stop_time=0.5",
                 "--set", f"path={{kind = 'line', start = {start}, velocity = {velocity}}}",
                 "--set", f"robots.initial.center={start}", "--out", "line", "--no-figures", "--quiet"]) == 0
    user, by_path = load_result("user"), load_result("line")
    assert np.allclose(user.reference, np.array(start) + np.outer(user.time, velocity), atol=1e-12)
    assert np.abs(user.positions - by_path.positions).max() < 1e-9
    # also at t0: the swarm FMU is still in Initialization Mode when the master passes it the
    # leader's start values, and its V (eq. 22) there uses them (s = v - x_r' with the leader's v_o)
    assert np.abs(user.metrics["V"] - by_path.metrics["V"]).max() < 1e-9
    assert line.raw["path"]["kind"] == "line"


@pytest.mark.parametrize("argv, text", [
    (["ssp", "ring", "--out", "ring.zip"], "must end in .ssp"),
    (["ssp", "join_leave", "--out", "j.ssp"], "events: robots joining or leaving have no SSP form"),
    (["run", "x.ssp", "--runtime", "native"], "--runtime native does not apply to an SSP archive"),
    (["ssp", "ring", "--out", "r.ssp", "--set", "leader.waypoints=[[1, 1]]", "--set", "leader.step=-1"],
     "leader.step: expected a positive number"),
    (["run", "missing.ssp"], "missing.ssp: no such file"),
    (["run", "ring", "--step", "0.1"], "--step applies to SSP archives"),
])
def test_bad_ssp_input_is_one_line_and_exit_2(workdir, capsys, argv, text):
    assert main(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not list(workdir.glob("*.ssp"))


def test_a_swarm_the_fmu_cannot_carry_is_refused_before_any_build(workdir, capsys):
    vessels = Path(__file__).parent / "data" / "vessel_swarm.toml"  # no vessel variables in the FMU
    assert main(["ssp", str(vessels), "--out", "v.ssp"]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert "robots.model: 'vessel' is not available in the FMU yet" in err and len(err.strip().splitlines()) == 1
    assert not list(workdir.glob("*.ssp"))


def test_an_archive_that_is_not_ssp_is_refused(workdir, capsys):
    Path("bad.ssp").write_bytes(b"not a zip")
    with zipfile.ZipFile("empty.ssp", "w") as z:
        z.writestr("readme.txt", "no SystemStructure.ssd")
    assert main(["run", "bad.ssp"]) == EXIT_INPUT
    assert "not an SSP archive" in capsys.readouterr().err
    assert main(["run", "empty.ssp"]) == EXIT_INPUT
    assert "no SystemStructure.ssd" in capsys.readouterr().err


@pytest.mark.parametrize("connection, text", [
    (("leader", "xx", "swarm", "reference.x"), "leader has no variable 'xx'; did you mean 'x'?"),
    (("leader", "x", "swarm", "V"), "swarm.V has causality output, not input"),
    (("leader", "waypoint", "swarm", "reference.x"), "connects Integer to Real"),
    (("leader", "y", "swarm", "reference.y"), "swarm.reference.y is already driven by leader.y -> swarm.reference.y"),
    (("lead", "x", "swarm", "reference.x"), "no component 'lead'; did you mean 'leader'?"),
])
def test_bad_connections_are_refused_naming_them(tmp_path, fmu9, connection, text):
    from regionform.sim.cosim import Component, Connection, System
    from regionform.errors import RegionformError
    from regionform.sim.leader_fmu import build_leader_fmu
    from regionform.sim.ssp import write_ssp

    links = [Connection("leader", "y", "swarm", "reference.y"), Connection(*connection)]
    system = System("bad", [Component("swarm", fmu9, {}), Component("leader", build_leader_fmu(tmp_path), {})], links)
    with pytest.raises(RegionformError, match=re.escape(text)):
        write_ssp(system, tmp_path / "bad.ssp")
    assert not (tmp_path / "bad.ssp").exists()
