"""The package's shape, read from its source with ast: which module imports which (imports
inside functions included), import cycles, what the engine may import, module sizes.

The engine's loop names no feature: robot models, swarm structures, frame sources and
steppers plug in through interfaces (regionform.dynamics, swarm, frames, steppers), so the
engine module must not import a feature module by name.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "regionform"

# What the engine module may import: the interfaces and the core it is built from.
ENGINE_IMPORTS = {"controller", "errors", "metrics", "neighbours", "steppers", "stepper_registry", "swarm"}
FEATURE_MODULES = {"groups", "unicycle", "unicycle_control", "unicycle_stepper", "motion", "frames", "kernels",
                   "frame_kernels", "frame_stepper", "unicycle_kernels", "vessel_kernels", "vessel_stepper", "measure_kernels", "regions", "regions3d", "shape_registry", "paths",
                   "path_registry", "dynamics", "robot_registry", "scenario"}
# The layers, in the order imports may run (a module imports from its own layer or earlier
# ones); the engine and the scenario sit side by side and never import each other.
LAYERS = {
    "base": {"errors", "version", "metrics", "package_data"},
    "geometry, motion, robots": {"regions", "regions3d", "region_geometry", "shape_registry", "paths", "paths3d",
                                 "path_registry", "motion", "frames", "dynamics", "unicycle", "robot_registry"},
    "control": {"controller", "neighbours", "swarm", "groups", "unicycle_control"},
    "engine": {"engine", "steppers", "stepper_registry", "kernels", "frame_stepper", "frame_kernels", "unicycle_stepper",
               "unicycle_kernels", "vessel_stepper", "vessel_kernels", "measure_kernels"},
    "scenario": {"scenario", "overrides", "scenario_checks", "starts", "scenario_groups", "leader"},
    "fmi": {"fmi_codes", "fmi_variables", "fmi_table", "fmi_units", "fmi_groups", "model_description", "fmu_files",
            "fmu_build", "native_build", "fmu_state", "fmu_description", "fmu_driver", "fmi_value_store"},
    "sim": {"master", "results", "result_folder", "cosim", "ssp", "leader_fmu"},
    "analysis, campaign": {"plots", "animation", "compare", "crosscheck", "campaign", "campaign_dask", "campaign_task",
                           "campaign_plots"},
    "cli": {"cli", "__main__", ""},  # "" is the package's __init__
}
SIDE_BY_SIDE = ("engine", "scenario")
MAX_LINES = 500


def _modules() -> dict[str, Path]:
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        name = ".".join(parts[:-1]) if parts[-1] == "__init__" else ".".join(parts)
        found[name] = path
    return found


def _imports(path: Path, name: str, modules) -> set[str]:
    """Package modules ``name`` imports anywhere in its source (top level and inside functions)."""
    package = name.rpartition(".")[0] if path.name != "__init__.py" else name
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[: len(base) - node.level + 1] if node.level > 1 else base
                stem = ".".join(base + ([node.module] if node.module else []))
            elif (node.module or "").startswith("regionform."):
                stem = node.module[len("regionform."):]
            elif node.module == "regionform":
                stem = ""
            else:
                continue
            for alias in node.names:
                full = f"{stem}.{alias.name}" if stem else alias.name
                target = full if full in modules else stem
                if target in modules and target != name:
                    out.add(target)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("regionform."):
                    target = alias.name[len("regionform."):]
                    if target in modules and target != name:
                        out.add(target)
    return out


def _graph():
    modules = _modules()
    return {name: _imports(path, name, modules) for name, path in modules.items()}


def _cycles(graph) -> list[frozenset]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(frozenset(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_the_import_parser_sees_imports_inside_functions():
    graph = _graph()
    assert "kernels" in graph["steppers"]  # imported inside functions only (numba is optional)
    assert {"controller", "swarm", "steppers"} <= graph["engine"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [frozenset("abc")]


def test_no_import_cycle():
    cycles = _cycles(_graph())
    assert not cycles, f"import cycles: {[sorted(c) for c in cycles]}"


def test_every_module_has_a_layer():
    placed = set().union(*LAYERS.values())
    assert set(_modules()) <= placed, sorted(set(_modules()) - placed)


def test_imports_run_one_way_through_the_layers():
    rank = {m: k for k, modules in enumerate(LAYERS.values()) for m in modules}
    layer = {m: name for name, modules in LAYERS.items() for m in modules}
    backwards = []
    for module, imported in _graph().items():
        for target in imported:
            across = {layer[module], layer[target]} == set(SIDE_BY_SIDE)
            if rank[target] > rank[module] or across:
                backwards.append(f"{module} ({layer[module]}) imports {target} ({layer[target]})")
    assert not backwards, backwards


def test_the_engine_imports_no_feature_module():
    imported = _graph()["engine"]
    assert not imported & FEATURE_MODULES, sorted(imported & FEATURE_MODULES)
    assert imported <= ENGINE_IMPORTS, sorted(imported - ENGINE_IMPORTS)


@pytest.mark.parametrize("name", sorted(_modules()))
def test_no_module_over_the_size_limit(name):
    lines = len(_modules()[name].read_text(encoding="utf-8").splitlines())
    assert lines <= MAX_LINES, f"regionform/{name}.py has {lines} lines"


# Imports inside functions are for optional heavy third-party packages only, which a command
# imports when it uses them (figures, dask, numba, fmpy, ...); everything else is imported at
# the top of the module.
LAZY_THIRD_PARTY = {"matplotlib", "mpl_toolkits", "PIL", "pandas", "dask", "distributed", "tqdm", "fmpy", "pythonfmu",
                    "numba", "scipy"}


def _imports_numba_at_the_top(path: Path) -> bool:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    outside = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
    top_level = [node for stmt in tree.body if not isinstance(stmt, outside)
                 for node in ast.walk(stmt)]
    return any(isinstance(node, ast.Import) and any(a.name == "numba" for a in node.names) for node in top_level)


# Package modules that stand for such a package: the numba kernel files (each imports numba at
# its top; the FMU loads them by path) and the C build tools under _fmu_src, which the FMU's
# own copy of the package leaves out.
NUMBA_KERNEL_MODULES = {name for name, path in _modules().items() if _imports_numba_at_the_top(path)}
LAZY_PACKAGE_MODULES = NUMBA_KERNEL_MODULES | {"_fmu_src"}


def _imports_inside_functions(source: str) -> set[tuple[int, str]]:
    """(line, what) of every import inside a function that the rule above does not allow;
    ``what`` is ``.module`` for the package's own modules, the module name otherwise."""
    found = set()
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                names = [(alias.name, False) for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("regionform")):
                module = (node.module or "").removeprefix("regionform").lstrip(".")
                names = [(module or alias.name, True) for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [(node.module, False)]
            else:
                continue
            for name, own in names:
                allowed = LAZY_PACKAGE_MODULES if own else LAZY_THIRD_PARTY
                if name.split(".")[0] not in allowed:
                    found.add((node.lineno, f".{name}" if own else name))
    return found


def test_the_function_import_check_sees_what_the_rule_forbids():
    source = ("import numpy\n"
              "def f():\n    from .scenario import load_scenario\n    import json\n    from fmpy import extract\n"
              "    from . import kernels, results\n    from ._fmu_src.native import build_native\n"
              "def g():\n    def h():\n        from regionform.master import simulate\n    import matplotlib.pyplot\n")
    assert _imports_inside_functions(source) == {(3, ".scenario"), (4, "json"), (6, ".results"), (10, ".master")}


@pytest.mark.parametrize("name", sorted(_modules()))
def test_imports_inside_functions_are_only_of_heavy_optional_packages(name):
    found = _imports_inside_functions(_modules()[name].read_text(encoding="utf-8"))
    assert not found, f"regionform/{name}.py imports inside functions: {sorted(found)} (move them to the top)"


def test_the_kernel_files_are_the_modules_that_import_numba():
    assert {"kernels", "frame_kernels", "unicycle_kernels"} <= NUMBA_KERNEL_MODULES
    assert not NUMBA_KERNEL_MODULES & {"engine", "steppers", "scenario", "master"}


# What a command imports of the heavy packages: nothing it does not use.
_IMPORTED_BY_COMMAND = """
import sys
from regionform.cli import main
status = main(sys.argv[1:])
heavy = {"fmpy", "pythonfmu", "matplotlib", "mpl_toolkits", "PIL", "pandas", "dask", "distributed", "tqdm", "numba"}
print(status, *sorted({m.split('.')[0] for m in sys.modules} & heavy))
"""


@pytest.mark.parametrize("args, expected", [
    (["scenarios"], set()),
    (["run", "ring", "--robots", "9", "--backend", "engine", "--no-figures"], {"numba"}),
    (["run", "ring", "--robots", "9", "--backend", "engine"], {"numba", "matplotlib", "mpl_toolkits", "PIL"}),
])
def test_a_command_imports_only_the_heavy_packages_it_uses(tmp_path, args, expected):
    if args[0] == "run":
        args = args + ["--quiet", "--set", "simulation.stop_time=0.05", "--out", str(tmp_path / "out")]
    env = dict(os.environ, REGIONFORM_KERNEL="numpy")  # the numpy path: no compilation in a fresh cache
    done = subprocess.run([sys.executable, "-c", _IMPORTED_BY_COMMAND, *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    status, *imported = done.stdout.split("\n")[-2].split()
    assert status == "0", done.stderr
    assert set(imported) == expected, f"regionform {' '.join(args)} imported {imported}"
