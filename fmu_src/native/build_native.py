"""Build the native FMI 2.0 wrapper and put it into a pythonfmu FMU.

pythonfmu 0.7's ``binaries/linux64/<id>.so`` only works inside a Python host and crashes at
exit; ``fmi2_wrapper.c`` replaces it (see that file for the design). This module

* compiles the wrapper with the machine's C compiler against the building interpreter's
  Python headers (include only: the .so links no libpython) and fmpy's FMI 2.0 headers,
* records where the building Python lives in ``resources/python_env.json``, which the
  wrapper reads on the target machine (``REGIONFORM_LIBPYTHON``, ``REGIONFORM_PYTHONHOME``
  and ``REGIONFORM_PYTHONPATH`` override it there),
* rewrites an FMU zip in place with both.

What a target machine needs: Linux x86-64, a shared CPython of the same major.minor version
as the build (``libpython3.X.so.1.0``) and the packages the slave imports (numpy, scipy...).
By default the FMU uses the interpreter and site-packages that built it; point it elsewhere
with the three environment variables above.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
import time
import warnings
import zipfile
from pathlib import Path
from typing import Sequence
from xml.etree import ElementTree

try:
    from ...errors import FMUError, ParameterError, closest_match
except ImportError:  # loaded by file path (tests, build scripts) rather than as regionform._fmu_src
    from regionform.errors import FMUError, ParameterError, closest_match

HERE = Path(__file__).resolve().parent
WRAPPER_SOURCES = (HERE / "fmi2_wrapper.c", HERE / "fmi2_calls.c", HERE / "python_runtime.c")
WRAPPER_HEADERS = (HERE / "component.h", HERE / "python_runtime.h")
BOOTSTRAP_SOURCE = HERE / "bootstrap.py"
ENVIRONMENT_ENTRY = "resources/python_env.json"
ENVIRONMENT_VARIABLES = {
    "libpython": "REGIONFORM_LIBPYTHON",
    "home": "REGIONFORM_PYTHONHOME",
    "paths": "REGIONFORM_PYTHONPATH",
}
MODEL_IDENTIFIER_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _reject_unknown(function: str, unknown: dict, known: Sequence[str]) -> None:
    for key in unknown:
        close = closest_match(key, known)
        hint = f" (did you mean {close!r}?)" if close is not None else ""
        raise ParameterError(key, f"unknown keyword argument of {function}{hint}")


# --------------------------------------------------------------------------------------
# Compiling


def _find_compiler(cc: str | None) -> str:
    if cc is not None:  # an explicit choice is not silently replaced by another compiler
        if not shutil.which(cc):
            raise FMUError(f"C compiler {cc!r} not found (not an executable, not on PATH)")
        return shutil.which(cc)
    for candidate in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if candidate and shutil.which(candidate):
            return shutil.which(candidate)
    raise FMUError(
        "no C compiler found (tried $CC, cc, gcc, clang): the native FMI wrapper must be "
        "compiled on this machine; install gcc (Debian: apt-get install gcc)"
    )


def _python_include_dir() -> Path:
    include = Path(sysconfig.get_paths()["include"])
    if not (include / "Python.h").is_file():
        version = f"{sys.version_info[0]}.{sys.version_info[1]}"
        raise FMUError(
            f"no Python headers: {include / 'Python.h'} does not exist; install the development "
            f"files of this interpreter (Debian: apt-get install python{version}-dev)"
        )
    return include


def _fmi2_include_dir() -> Path:
    spec = importlib.util.find_spec("fmpy")
    if spec is None or spec.origin is None:
        raise FMUError("fmpy is not installed: its c-code folder provides the FMI 2.0 headers")
    include = Path(spec.origin).parent / "c-code"
    if not (include / "fmi2Functions.h").is_file():
        raise FMUError(f"fmpy's FMI 2.0 headers are missing: no {include / 'fmi2Functions.h'}")
    return include


def _bootstrap_header(source: bytes) -> str:
    # A byte array rather than a string literal: no escaping rules, no literal length limits.
    rows = [
        ", ".join(str(byte) for byte in source[start:start + 24])
        for start in range(0, len(source), 24)
    ]
    body = ",\n    ".join(rows)
    return f"static const char BOOTSTRAP_SOURCE[] = {{\n    {body},\n    0}};\n"


def _compile_command(compiler: str, output: Path, header_dir: Path) -> list[str]:
    return [
        compiler, "-shared", "-fPIC", "-O2", "-std=gnu11", "-Wall", "-Wextra",
        "-fvisibility=hidden",
        f"-I{_python_include_dir()}", f"-I{_fmi2_include_dir()}", f"-I{header_dir}", f"-I{HERE}",
        *map(str, WRAPPER_SOURCES), "-o", str(output),
        # Any Python symbol left undefined would be a link error, not a load-time failure
        # in the user's host.
        "-Wl,-z,defs", "-ldl", "-pthread",
    ]


def compile_wrapper(output_so: Path, *, cc: str | None = None, **unknown) -> Path:
    """Compile the wrapper (``fmi2_wrapper.c`` and friends) into ``output_so``.

    gcc -shared -fPIC -O2, Python headers from sysconfig (include only: no -lpython).

    Raises FMUError when no C compiler, Python headers or FMI headers are found, or when
    the compiler fails (its output is in the message).
    """
    _reject_unknown("compile_wrapper", unknown, ["output_so", "cc"])
    output_so = Path(output_so)
    compiler = _find_compiler(cc)
    output_so.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="regionform_native_") as build_dir:
        header_dir = Path(build_dir)
        (header_dir / "bootstrap_source.h").write_text(
            _bootstrap_header(BOOTSTRAP_SOURCE.read_bytes()), encoding="ascii"
        )
        # Compile next to the target, then rename: a reader never sees half a library.
        partial = header_dir / output_so.name
        command = _compile_command(compiler, partial, header_dir)
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise FMUError(
                f"compiling the native FMI wrapper failed (exit {done.returncode}):\n"
                f"{' '.join(command)}\n{done.stderr.strip()}"
            )
        staged = output_so.with_name(output_so.name + ".partial")
        shutil.copyfile(partial, staged)
        os.chmod(staged, 0o755)
        os.replace(staged, output_so)
    return output_so


def _source_fingerprint(compiler: str) -> str:
    digest = hashlib.sha256()
    sources = [path.read_bytes() for path in (*WRAPPER_SOURCES, *WRAPPER_HEADERS, BOOTSTRAP_SOURCE)]
    for part in (*sources,
                 str(_python_include_dir()).encode(), sys.version.encode(), compiler.encode(),
                 (_fmi2_include_dir() / "fmi2Functions.h").read_bytes()):
        digest.update(hashlib.sha256(part).digest())
    return digest.hexdigest()[:20]


def _cache_dir() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "regionform"
    try:
        base.mkdir(parents=True, exist_ok=True)
        if os.access(base, os.W_OK):
            return base
    except OSError:
        pass
    fallback = Path(tempfile.gettempdir()) / f"regionform-cache-{os.getuid()}"
    fallback.mkdir(parents=True, exist_ok=True)
    return fallback


def cached_wrapper(*, cc: str | None = None, **unknown) -> Path:
    """The compiled wrapper for the current sources, compiled once per source hash."""
    _reject_unknown("cached_wrapper", unknown, ["cc"])
    compiler = _find_compiler(cc)
    target = _cache_dir() / f"fmi2_wrapper-{_source_fingerprint(compiler)}.so"
    if not target.is_file():
        compile_wrapper(target, cc=compiler)
    return target


# --------------------------------------------------------------------------------------
# Recording the Python environment


def _find_libpython() -> tuple[str | None, str]:
    """(path of the shared libpython, how it was found or why there is none)."""
    config = sysconfig.get_config_var
    names = [name for name in (config("INSTSONAME"), config("LDLIBRARY"))
             if name and ".so" in name]
    folders = [folder for folder in (config("LIBDIR"), config("LIBPL"), sys.base_prefix + "/lib")
               if folder]
    if config("LIBDIR") and config("MULTIARCH"):
        folders.insert(1, os.path.join(config("LIBDIR"), config("MULTIARCH")))
    for folder in folders:
        for name in names:
            candidate = os.path.join(folder, name)
            if os.path.isfile(candidate):
                return candidate, f"sysconfig LIBDIR/INSTSONAME ({candidate})"
    shared = config("Py_ENABLE_SHARED")
    return None, (
        f"no shared libpython found (Py_ENABLE_SHARED={shared}, looked for {names} in "
        f"{folders}): this interpreter is statically linked, so the FMU can run only inside a "
        f"Python host such as fmpy; on the target set REGIONFORM_LIBPYTHON to a "
        f"libpython{sys.version_info[0]}.{sys.version_info[1]}.so"
    )


def _module_root(name: str) -> str | None:
    spec = importlib.util.find_spec(name)
    if spec is None:
        return None
    if spec.submodule_search_locations:
        return str(Path(next(iter(spec.submodule_search_locations))).resolve().parent)
    return str(Path(spec.origin).resolve().parent) if spec.origin else None


def python_environment(*, required_modules: Sequence[str] = ("numpy", "scipy"),
                       **unknown) -> dict:
    """What goes into ``resources/python_env.json`` for the current interpreter.

    ``paths`` are the site directories of this environment (venv or not), the entries of
    PYTHONPATH, and the folder holding each of ``required_modules`` if it is in none of
    those; the standard library is found from ``home``.
    """
    _reject_unknown("python_environment", unknown, ["required_modules"])
    if isinstance(required_modules, str):
        raise ParameterError("required_modules", "expected a sequence of module names, not a str")
    libpython, libpython_note = _find_libpython()
    paths: list[str] = []

    def add(entry: str | None) -> None:
        if entry and os.path.isdir(entry) and entry not in paths:
            paths.append(entry)

    for entry in site.getsitepackages():
        add(entry)
    if site.ENABLE_USER_SITE:
        add(site.getusersitepackages())
    for entry in os.environ.get("PYTHONPATH", "").split(os.pathsep):
        add(os.path.abspath(entry) if entry else None)
    missing = []
    for name in required_modules:
        root = _module_root(name)
        if root is None:
            missing.append(name)
        else:
            add(root)
    return {
        "version": f"{sys.version_info[0]}.{sys.version_info[1]}",
        "implementation": sys.implementation.name,
        "executable": sys.executable,
        "libpython": libpython,
        "libpython_note": libpython_note,
        "home": sys.base_prefix,
        "paths": paths,
        "missing_modules": missing,
        "modules": list(required_modules),
        "overrides": ENVIRONMENT_VARIABLES,
    }


# --------------------------------------------------------------------------------------
# Patching the FMU


def _declared(fmu: zipfile.ZipFile) -> tuple[str | None, str | None]:
    """(modelIdentifier, guid) of the FMU's modelDescription.xml (None for what it lacks), read
    from its first elements: a description of 130,000 variables is not parsed to the end."""
    guid = identifier = None
    try:
        with fmu.open("modelDescription.xml") as stream:
            for _, element in ElementTree.iterparse(stream, events=("start",)):
                if element.tag == "fmiModelDescription":
                    guid = element.get("guid")
                elif element.tag == "CoSimulation":
                    identifier = element.get("modelIdentifier")
                    break
                elif element.tag == "ModelVariables":
                    break
    except (KeyError, ElementTree.ParseError):
        pass
    return identifier, guid


def install_wrapper(fmu_path: Path, model_identifier: str, so_path: Path | None = None,
                    **unknown) -> None:
    """Rewrite the FMU at ``fmu_path`` in place with the native wrapper.

    ``binaries/linux64/<model_identifier>.so`` becomes the wrapper (``so_path``, or the
    cached build of the current sources), binaries of other platforms are dropped (the
    wrapper is built for linux64 only) and ``resources/python_env.json`` records this
    interpreter and the FMU's GUID; every other entry is copied unchanged. The new zip is written next to the
    old one and renamed over it, so a failure leaves the original intact.
    """
    _reject_unknown("install_wrapper", unknown, ["fmu_path", "model_identifier", "so_path"])
    fmu_path = Path(fmu_path)
    if not isinstance(model_identifier, str) or not MODEL_IDENTIFIER_PATTERN.fullmatch(model_identifier):
        raise ParameterError("model_identifier",
                             f"{model_identifier!r} is not a C identifier as FMI 2.0 requires")
    if not fmu_path.is_file() or not zipfile.is_zipfile(fmu_path):
        raise ParameterError("fmu_path", f"{fmu_path} is not an FMU (zip) file")
    if so_path is not None and not Path(so_path).is_file():
        raise ParameterError("so_path", f"{so_path} does not exist")
    binary_entry = f"binaries/linux64/{model_identifier}.so"
    with zipfile.ZipFile(fmu_path) as original:
        declared, guid = _declared(original)
        if declared is not None and declared != model_identifier:
            raise ParameterError(
                "model_identifier",
                f"{model_identifier!r} differs from the FMU's modelIdentifier {declared!r}",
            )
    replaced = {binary_entry, ENVIRONMENT_ENTRY}
    entries = wrapper_entries(model_identifier, guid, so_path)
    handle, staging = tempfile.mkstemp(prefix=fmu_path.name + ".", suffix=".partial",
                                       dir=fmu_path.parent)
    os.close(handle)
    try:
        with zipfile.ZipFile(fmu_path) as original, \
                zipfile.ZipFile(staging, "w", zipfile.ZIP_DEFLATED) as patched:
            for info in original.infolist():
                # pythonfmu's binaries for other platforms (its stock win64 DLL) are not this
                # wrapper and were never built or tested here: the FMU claims linux64 only.
                foreign_binary = info.filename.startswith("binaries/") and not info.filename.startswith("binaries/linux64/")
                if info.filename not in replaced and not foreign_binary:
                    patched.writestr(info, original.read(info), compress_type=info.compress_type)
            for info, data in entries:
                patched.writestr(info, data)
        os.replace(staging, fmu_path)
    except BaseException:
        Path(staging).unlink(missing_ok=True)
        raise


def wrapper_entries(model_identifier: str, guid: str | None, so_path: Path | None = None,
                    stacklevel: int = 3) -> list[tuple[zipfile.ZipInfo, bytes]]:
    """The zip entries the wrapper brings into an FMU: ``binaries/linux64/<model_identifier>.so``
    (``so_path``, or the cached build of the current sources) and ``resources/python_env.json``
    (this interpreter and the FMU's ``guid``), for a build that writes its FMU itself."""
    environment = python_environment()
    environment["guid"] = guid  # fmi2Instantiate refuses a host that passes another one
    if environment["libpython"] is None:
        warnings.warn(f"native FMI wrapper: {environment['libpython_note']}", stacklevel=stacklevel)
    library = Path(so_path) if so_path is not None else cached_wrapper()
    binary_info = zipfile.ZipInfo(f"binaries/linux64/{model_identifier}.so", date_time=_zip_now())
    binary_info.external_attr = (0o755 & 0xFFFF) << 16
    binary_info.compress_type = zipfile.ZIP_DEFLATED
    env_info = zipfile.ZipInfo(ENVIRONMENT_ENTRY, date_time=_zip_now())
    env_info.external_attr = (0o644 & 0xFFFF) << 16
    env_info.compress_type = zipfile.ZIP_DEFLATED
    return [(binary_info, library.read_bytes()),
            (env_info, (json.dumps(environment, indent=2, ensure_ascii=False) + "\n").encode("utf-8"))]


def _zip_now() -> tuple[int, int, int, int, int, int]:
    return time.localtime()[:6]
