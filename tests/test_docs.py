"""The README documents every region shape and path kind, with examples that build, and the
project's docs and messages point at nothing outside the project."""

from __future__ import annotations

import re
import subprocess
import tomllib
from pathlib import Path

import pytest

from regionform.motion.path_registry import PATHS, PATHS_3D, make_path
from regionform.geometry.shape_registry import SHAPES, SHAPES_3D, make_region

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text(encoding="utf-8")


def _table_rows(first_header: str) -> dict[str, list[str]]:
    """Rows of the README table whose first header cell is ``first_header``: name -> cells."""
    lines = README.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_header} |"))
    rows = {}
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
        name = re.match(r"`(\w+)`", cells[0]).group(1)
        rows[name] = cells
    return rows


def _example(cell: str) -> dict:
    """``shape = "ring"`, `r1 = 0.8`` -> the TOML table it spells."""
    return tomllib.loads("\n".join(re.findall(r"`([^`]+)`", cell)))


def test_readme_lists_every_region_shape_with_an_example_that_builds():
    rows = _table_rows("`[region] shape`")
    assert set(rows) == set(SHAPES + SHAPES_3D)
    for name, cells in rows.items():
        params = _example(cells[-1])
        assert params.pop("shape") == name
        region = make_region(name, **params)
        for key in re.findall(r"`(\w+)`", cells[1]):  # every required key is named and used
            assert key in region.params, (name, key)


def test_readme_lists_every_path_kind_with_an_example_that_builds():
    rows = _table_rows("`[path] kind`")
    assert set(rows) == set(PATHS + PATHS_3D)
    for name, cells in rows.items():
        params = _example(cells[-1])
        assert params.pop("kind") == name
        make_path(name, dim=3 if name in PATHS_3D else 2, **params)


def test_readme_says_angles_are_degrees_and_keys_are_relative_to_x_o():
    assert "angles are degrees" in README
    assert "relative to the path's current point x_o(t)" in README


def _tracked_files():
    return subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()


def test_no_file_points_at_developer_notes_and_no_description_at_issue_numbers():
    """The project stands alone: no pointer to a notes file it does not ship; outside the
    tests (whose history may cite the tracker), no issue numbers."""
    offenders = []
    for name in _tracked_files():
        path = REPO / name
        if name == "tests/test_docs.py" or path.suffix not in (".py", ".md", ".toml", ".c", ".h", ".txt", "") \
                or not path.is_file():
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        for n, line in enumerate(text.splitlines(), 1):
            if "NOTES" in line or (not name.startswith("tests/") and re.search(r"issue \d", line, re.IGNORECASE)):
                offenders.append(f"{name}:{n}: {line.strip()}")
    assert not offenders, "\n".join(offenders)
