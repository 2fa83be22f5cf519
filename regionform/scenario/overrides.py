"""The dotted-key grammar of scenario overrides, in one place: ``--set controller.kp=20``,
``load_scenario(..., overrides=...)`` and the keys a campaign sweeps all read it here.

A key is ``section.key`` (``controller.kp``), deeper where a value is a table
(``robots.initial.spacing``, ``region.rotation.rate``), or ``events[k].key`` for the k-th
``[[events]]`` table, 1-based like every list position in regionform's messages.
"""

from __future__ import annotations

import copy
import re
from typing import Any, Mapping

from ..errors import ScenarioError, did_you_mean

_EVENT = re.compile(r"events\[(\d+)\]")


def event_number(part: str) -> int | None:
    """k of ``events[k]``, or None when ``part`` names no event."""
    match = _EVENT.fullmatch(part)
    return int(match.group(1)) if match else None


def lookup(document, dotted: str):
    """The value at a dotted key of a scenario document, or None where there is none."""
    node = document
    for part in dotted.split("."):
        k = event_number(part)
        if k is not None:
            node = node.get("events") if isinstance(node, dict) else None
            node = node[k - 1] if isinstance(node, list) and 1 <= k <= len(node) else None
        else:
            node = node.get(part) if isinstance(node, dict) else None
        if node is None:
            return None
    return node


def apply_overrides(document: dict, overrides: Mapping[str, Any], allowed: Mapping[tuple, Any],
                    event_keys) -> dict:
    """A copy of ``document`` with dotted keys set (``{"controller.kp": 20.0}``).

    ``allowed`` maps a key prefix (a tuple of parts) to the keys allowed below it, or None where
    any key is (a region's or a path's keys: the shape or kind checks them later); ``event_keys``
    are the keys of an ``[[events]]`` table. Values are checked later, by the scenario's parser.
    """
    result = copy.deepcopy(dict(document))
    for dotted, value in overrides.items():
        parts = str(dotted).split(".")
        k = event_number(parts[0])
        if k is not None:
            events = result.get("events")
            if not isinstance(events, list) or not 1 <= k <= len(events) or not isinstance(events[k - 1], dict):
                raise ScenarioError(f"there is no event {k} to override", key=dotted)
            keys = {(): ("@",), ("@",): event_keys}
            parts, container = ["@"] + parts[1:], {"@": events[k - 1]}
        else:
            keys, container = allowed, result
        for depth in range(len(parts)):
            prefix = tuple(parts[:depth])
            if prefix not in keys:
                raise ScenarioError("not a valid override key (too deep)", key=dotted)
            if keys[prefix] is not None and parts[depth] not in keys[prefix]:
                raise ScenarioError(f"unknown override key{did_you_mean(parts[depth], keys[prefix])}", key=dotted)
        table = container
        for part in parts[:-1]:
            inner = table.get(part, {})
            if not isinstance(inner, dict):
                raise ScenarioError("cannot override inside a value that is not a table", key=dotted)
            table[part] = table = dict(inner)
        table[parts[-1]] = copy.deepcopy(value)
        if k is not None:
            result["events"][k - 1] = container["@"]
    return result
