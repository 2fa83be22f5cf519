"""A regular install is complete: the wheel holds every shipped scenario, sweep and FMU-build
file, and the installed package finds them with no repository around it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
TIMEOUT = 600  # a safety net for a hung build, never a measurement
# The repository folder -> where the wheel must hold it, and which files of it.
SHIPPED = {"scenarios": ("regionform/_scenarios", ("*.toml",)),
           "sweeps": ("regionform/_sweeps", ("*.toml",)),
           "fmu_src": ("regionform/_fmu_src", ("*.py", "*.c", "*.h"))}


def shipped_files() -> list[str]:
    """Every file the wheel must contain, by its name inside the wheel, from the repository's folders."""
    names = []
    for folder, (inside, patterns) in SHIPPED.items():
        for pattern in patterns:
            for path in (REPO / folder).rglob(pattern):
                if "__pycache__" not in path.parts:
                    names.append(f"{inside}/{path.relative_to(REPO / folder).as_posix()}")
    return sorted(names)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel ``python -m build`` makes from a copy of this source tree (the tree stays clean)."""
    root = tmp_path_factory.mktemp("wheel")
    source = root / "source"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "dist", "build", "results", "campaigns", "*.egg-info", "__pycache__", ".hypothesis",
        ".pytest_cache"))
    proc = subprocess.run([sys.executable, "-m", "build", "--wheel", "--outdir", str(root / "dist"), str(source)],
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (path,) = (root / "dist").glob("regionform-*.whl")
    return path


def test_the_expected_list_is_not_empty():
    files = shipped_files()
    assert "regionform/_scenarios/ring.toml" in files and "regionform/_sweeps/ring_gains.toml" in files
    assert "regionform/_fmu_src/slave_template.py" in files and "regionform/_fmu_src/native/fmi2_wrapper.c" in files


def test_the_wheel_holds_every_shipped_file_unchanged(wheel):
    with zipfile.ZipFile(wheel) as archive:
        inside = set(archive.namelist())
        missing = [name for name in shipped_files() if name not in inside]
        assert not missing, f"missing from {wheel.name}: {missing}"
        for name in shipped_files():
            folder = next(f for f, (prefix, _) in SHIPPED.items() if name.startswith(prefix + "/"))
            original = REPO / folder / name[len(SHIPPED[folder][0]) + 1:]
            assert archive.read(name) == original.read_bytes(), name


def test_the_installed_package_finds_them_from_anywhere(wheel, tmp_path):
    """Installed from the wheel (files only, the dependencies are this environment's), run outside the repository."""
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--disable-pip-version-check",
                    "--target", str(target), str(wheel)], check=True, capture_output=True, timeout=TIMEOUT)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target)}
    probe = """
import json, regionform, regionform.fmi.fmu_build as fb
from regionform.campaign.sweep import load_sweep
from regionform.scenario.core import list_scenarios, load_scenario
print(json.dumps({"module": regionform.__file__, "scenarios": list_scenarios(),
                  "ring": load_scenario("ring").n_robots, "sweep": len(load_sweep("ring_gains").runs),
                  "fmu_src": str(fb._fmu_src_dir()), "template": (fb._fmu_src_dir() / "slave_template.py").is_file()}))
"""
    proc = subprocess.run([sys.executable, "-c", probe], cwd=outside, env=env, capture_output=True, text=True,
                          timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout)
    assert Path(found["module"]).is_relative_to(target)  # the installed copy, not this tree
    assert found["scenarios"] == sorted(p.stem for p in (REPO / "scenarios").glob("*.toml"))
    from regionform.campaign.sweep import load_sweep
    from regionform.scenario.core import load_scenario

    assert found["ring"] == load_scenario(REPO / "scenarios" / "ring.toml").n_robots
    assert found["sweep"] == len(load_sweep(REPO / "sweeps" / "ring_gains.toml").runs)
    assert Path(found["fmu_src"]).is_relative_to(target) and found["template"]


def test_the_version_has_one_source(wheel, capsys):
    """regionform.__version__ is what --version prints, what the installed metadata and the wheel say."""
    from importlib import metadata

    import regionform
    from regionform.cli import main

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out == f"regionform {regionform.__version__}\n"
    assert metadata.version("regionform") == regionform.__version__
    assert wheel.name.startswith(f"regionform-{regionform.__version__}-")
    with zipfile.ZipFile(wheel) as archive:
        info = archive.read(f"regionform-{regionform.__version__}.dist-info/METADATA").decode()
    assert f"\nVersion: {regionform.__version__}\n" in info
    for field in ("License-Expression: MIT", "Requires-Python: >=3.11",
                  "Classifier: Programming Language :: Python :: 3.11"):
        assert f"\n{field}\n" in info, field
