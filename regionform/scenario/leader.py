"""A scenario's ``[leader]``: a vehicle FMU whose motion steers the swarm's region.

Keys (default in brackets)::

    [leader]  waypoints (required): [[x, y], ...], 1..16 points the leader drives to in turn
              start [[0, 0]] (m)   heading [0] (deg, 0 = along +x)   speed [0] (m/s, at start)
              cruise_speed [0.5] (m/s, >= 0)   speed_time_constant [1] (s, > 0)
              turn_gain [2] (1/s, > 0)   max_turn_rate [1] (rad/s, > 0)
              acceptance_radius [0.3] (m, > 0)   loop [true]: start over after the last waypoint
              step [1e-3] (s, > 0): the leader's internal RK4 step

The leader is the C FMU of :mod:`regionform.sim.leader_fmu` (a unicycle), which also builds the
two-FMU system (``leader_system``). Its outputs x, y, vx,
vy, ax, ay drive the swarm FMU's ``reference.*`` inputs (with ``reference.use_external``
on), so the region's reference point x_o is the leader: the paper's eqs. 14-15 take x_o' and
x_o'' from its velocity and acceleration. Such a scenario has no ``[path]``: the region
starts at ``leader.start`` (and a grid or random start is centred there).
"""

from __future__ import annotations

from dataclasses import dataclass

MAX_WAYPOINTS = 16  # waypoint slots of the leader FMU (regionform.sim.leader_fmu)

LEADER_KEYS = ("waypoints", "start", "heading", "speed", "cruise_speed", "speed_time_constant", "turn_gain",
               "max_turn_rate", "acceptance_radius", "loop", "step")
_NUMBERS = {  # key: (default, FMU parameter, check)
    "heading": (0.0, "heading0", None),
    "speed": (0.0, "speed0", "nonnegative"),
    "cruise_speed": (0.5, "cruise_speed", "nonnegative"),
    "speed_time_constant": (1.0, "speed_time_constant", "positive"),
    "turn_gain": (2.0, "turn_gain", "positive"),
    "max_turn_rate": (1.0, "max_turn_rate", "positive"),
    "acceptance_radius": (0.3, "acceptance_radius", "positive"),
    "step": (1e-3, "step", "positive"),
}


@dataclass(frozen=True)
class Leader:
    """A validated [leader] section: ``raw`` with defaults filled in, ``start_values`` for the FMU."""

    raw: dict
    start_values: dict
    start: tuple


def parse_leader(chk, doc):
    """(Leader or None, doc): with a [leader], [path] defaults to a static path at its start."""
    if "leader" not in doc:
        return None, doc
    table = chk.table(doc["leader"], "leader", LEADER_KEYS)
    if "waypoints" not in table:
        chk.fail("leader.waypoints", "missing required key")
    waypoints = table["waypoints"]
    count = len(waypoints) if isinstance(waypoints, (list, tuple)) else 0
    if not 1 <= count <= MAX_WAYPOINTS:
        chk.fail("leader.waypoints", f"expected 1..{MAX_WAYPOINTS} positions [[x, y], ...], got "
                                     f"{count if count else repr(waypoints)}")
    points = chk.points(waypoints, "leader.waypoints", count, 2)
    start = chk.points([table.get("start", [0.0, 0.0])], "leader.start", 1, 2)[0]
    loop = table.get("loop", True)
    if not isinstance(loop, bool):
        chk.fail("leader.loop", f"expected true or false, got {loop!r}")
    raw = {"waypoints": points.tolist(), "start": start.tolist(), "loop": loop}
    values = {"x0": float(start[0]), "y0": float(start[1]), "loop": loop, "n_waypoints": count}
    for key, (default, parameter, check) in _NUMBERS.items():
        raw[key] = values[parameter] = chk.number(table, key, "leader", default, positive=check == "positive",
                                                  nonnegative=check == "nonnegative")
    for k, (x, y) in enumerate(points, start=1):
        values[f"waypoint[{k}].x"], values[f"waypoint[{k}].y"] = float(x), float(y)
    own_path = {"kind": "static", "position": raw["start"]}
    if "path" in doc and doc["path"] != own_path:  # the validated document repeats the leader's own
        chk.fail("path", "a scenario with a [leader] follows the leader: leave [path] out (the region starts at "
                         "leader.start)")
    return Leader(raw, values, tuple(raw["start"])), {**doc, "path": own_path}


def check_leader_fits(chk, leader, dim: int, groups) -> None:
    if leader is None:
        return
    if dim != 2:
        chk.fail("leader", f"the leader drives in the plane; these robots move in {dim}-D")
    if groups is not None:
        chk.fail("leader", "a leader steers one region; [[groups]] each follow their own path")
