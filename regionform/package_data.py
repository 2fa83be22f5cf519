"""Files shipped inside the package - scenarios, sweeps, the FMU's sources - found through
``importlib.resources``, so an installed wheel works like the repository: nothing here
depends on the repository's layout or on the working directory.

Named files (``load_scenario("ring")``, ``regionform campaign ring_gains``) are looked up in
the working directory's ``scenarios/`` (or ``sweeps/``) first, so a user's own files can be
run by name, then in the shipped ones.
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

from .errors import RegionformError, ScenarioError, did_you_mean

SCENARIOS, SWEEPS, FMU_SOURCES = "regionform._scenarios", "regionform._sweeps", "regionform._fmu_src"
_LOCAL_FOLDER = {SCENARIOS: "scenarios", SWEEPS: "sweeps"}
_WHAT = {SCENARIOS: "scenario", SWEEPS: "sweep"}


def shipped_folder(package: str) -> Path:
    """The folder holding ``package``'s files (``regionform._scenarios``, ...)."""
    folder = resources.files(package)
    if not isinstance(folder, Path):  # e.g. a zip import: the FMU build and the loaders need real files
        raise RegionformError(f"{package} is not a folder on disk ({folder}): install regionform as files "
                              f"(pip install regionform-*.whl), not as a zip archive")
    return folder


def is_name(source) -> bool:
    """A bare word without suffix or slash (``"ring"``) names a shipped file; anything else is a path."""
    return isinstance(source, str) and bool(source) and not Path(source).suffix and not re.search(r"[\\/]", source)


def _folders(package: str) -> list[Path]:
    here, shipped = Path.cwd() / _LOCAL_FOLDER[package], shipped_folder(package)
    return [shipped] if here.resolve() == shipped.resolve() else [here, shipped]


def names(package: str) -> list[str]:
    """Names reachable by :func:`named_file`: the working directory's and the shipped ones."""
    return sorted({p.stem for d in _folders(package) if d.is_dir() for p in d.glob("*.toml") if p.is_file()})


def named_file(package: str, name: str) -> Path:
    """The file behind a name; the working directory's folder wins over the shipped one."""
    for folder in _folders(package):
        if (folder / f"{name}.toml").is_file():
            return folder / f"{name}.toml"
    known = names(package)
    raise ScenarioError(f"unknown {_WHAT[package]}{did_you_mean(name, known)} (available: {', '.join(known) or 'none'})",
                        source=str(name))


def shipped_file(package: str, name: str) -> Path:
    """A shipped file by name, whatever the working directory holds (the FMU's start values)."""
    path = shipped_folder(package) / f"{name}.toml"
    if not path.is_file():
        raise RegionformError(f"{path}: missing from the installed package (reinstall regionform)")
    return path
