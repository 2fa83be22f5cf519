"""Python half of the native FMI 2.0 wrapper (``fmi2_wrapper.c``).

``build_native.compile_wrapper`` embeds this file's source in the wrapper .so; the wrapper
executes it once per interpreter as a private module (it is not put in ``sys.modules``, so
two FMUs in one process never share it). Everything that is easier to get right in Python
than in C lives here: sys.path set-up, finding the slave class, instantiating it, draining
its log queue and formatting exceptions. The C side only moves values across.

It may use the standard library only: it runs before any site-packages are on sys.path.
"""

import array
import importlib
import json
import os
import re
import site
import sys
import traceback

# The same rule pythonfmu's own wrapper uses to find the slave class in its module.
SLAVE_CLASS_PATTERN = re.compile(r"^class (\w+)\(\s*Fmi2Slave\s*\)\s*:")
ENVIRONMENT_FILE = "python_env.json"
WARNING = "warning: "  # report lines that are fallbacks: the C side logs them as warnings


def read_environment(resources):
    """The build environment recorded in ``resources/python_env.json`` ({} when absent)."""
    path = os.path.join(resources, ENVIRONMENT_FILE)
    try:
        with open(path, encoding="utf-8") as stream:
            recorded = json.load(stream)
    except FileNotFoundError:
        return {}
    return recorded if isinstance(recorded, dict) else {}


def _split_path_list(text):
    return [entry for entry in (text or "").split(os.pathsep) if entry]


def prepare_sys_path(resources, override_paths, own_interpreter):
    """Make the slave's imports resolvable; return a list of lines describing what was done.

    ``override_paths`` (REGIONFORM_PYTHONPATH) go to the front of sys.path, like PYTHONPATH.
    The recorded site directories are added after the standard library with
    ``site.addsitedir`` so that their .pth files (editable installs) work. In an interpreter
    the host started, the recorded directories are only appended, and only for the same
    Python version: packages built for another version would fail to import or, worse,
    shadow the host's own.
    """
    report = []
    prepended = []
    for entry in _split_path_list(override_paths):
        if entry not in sys.path and entry not in prepended:
            prepended.append(entry)
    sys.path[0:0] = prepended
    if prepended:
        report.append(f"prepended from REGIONFORM_PYTHONPATH: {prepended}")

    recorded = read_environment(resources)
    recorded_paths = [p for p in recorded.get("paths", []) if isinstance(p, str)]
    version_now = f"{sys.version_info[0]}.{sys.version_info[1]}"
    if not recorded:
        report.append(f"{WARNING}no {ENVIRONMENT_FILE} in {resources}: recorded site directories not used")
    elif not own_interpreter and recorded.get("version") != version_now:
        report.append(
            f"{WARNING}host interpreter is Python {version_now}, the FMU was built with "
            f"{recorded.get('version')}: recorded site directories not used"
        )
    else:
        added = []
        before = list(sys.path)
        for entry in recorded_paths:
            if entry in sys.path:
                continue
            if not os.path.isdir(entry):
                report.append(f"{WARNING}recorded site directory missing: {entry} (the packages "
                              "come from whatever else is on sys.path)")
                continue
            site.addsitedir(entry)
            added.append(entry)
        if own_interpreter:
            # Ahead of the interpreter's own site-packages, as in the (virtual) environment that
            # built the FMU: its packages are the ones the build recorded. A host's interpreter
            # keeps its own packages first.
            new = [p for p in sys.path if p not in before]
            rest = [p for p in sys.path if p in before]
            at = next((i for i, p in enumerate(rest) if _is_site_folder(p)), len(rest))
            sys.path[:] = rest[:at] + new + rest[at:]
        report.append(f"site directories added from {ENVIRONMENT_FILE}: {added}")
    add_resources(resources)
    return report


def _is_site_folder(path):
    return os.path.basename(os.path.normpath(path)) in ("site-packages", "dist-packages")


def add_resources(resources):
    """Put the FMU's resources folder at the front of sys.path, once per folder."""
    if resources not in sys.path:
        sys.path.insert(0, resources)


def describe_interpreter():
    """One line per fact a user needs to see when an import fails."""
    return [
        f"Python {sys.version.split()[0]} sys.prefix={sys.prefix} sys.base_prefix={sys.base_prefix}",
        f"sys.path={sys.path}",
    ]


def expected_guid(resources):
    """(GUID, where it was read) of this FMU: python_env.json, else ../modelDescription.xml."""
    guid = read_environment(resources).get("guid")
    if isinstance(guid, str) and guid:
        return guid, os.path.join(resources, ENVIRONMENT_FILE)
    description = os.path.join(os.path.dirname(os.path.abspath(resources)), "modelDescription.xml")
    try:
        from xml.etree import ElementTree

        return ElementTree.parse(description).getroot().get("guid"), description
    except (OSError, ElementTree.ParseError):
        return None, description


def check_guid(resources, guid):
    """None when ``guid`` is this FMU's, else the message fmi2Instantiate logs (or a warning)."""
    expected, source = expected_guid(resources)
    if expected is None:
        return f"{WARNING}cannot check the GUID: neither {ENVIRONMENT_FILE} nor {source} names it"
    if guid != expected:
        return (f"GUID {guid!r} is not this FMU's ({expected!r} in {source}): the host read the "
                "modelDescription.xml of another FMU or another build of it")
    return None


def module_report(resources):
    """Lines naming where the slave's packages were imported from; a warning for each one
    that comes from outside the recorded environment while that environment was meant."""
    recorded = read_environment(resources)
    paths = [os.path.realpath(p) for p in recorded.get("paths", []) if isinstance(p, str)]
    lines = [f"Python {sys.version.split()[0]}, home (sys.base_prefix) {sys.base_prefix}",
             f"site folders on sys.path: {[p for p in sys.path if _is_site_folder(p)]}"]
    for name in recorded.get("modules", ("numpy", "scipy")):
        module = sys.modules.get(name)
        location = getattr(module, "__file__", None)
        if module is None or location is None:
            continue
        folder = os.path.dirname(os.path.dirname(os.path.realpath(location)))
        line = f"{name} {getattr(module, '__version__', '(no version)')} from {folder}"
        outside = paths and not any(folder == p or folder.startswith(p + os.sep) for p in paths)
        lines.append(f"{WARNING}{line}, not from the recorded environment {paths}" if outside else line)
    return lines


def find_slave_class(resources):
    """Import the slave module named in ``slavemodule.txt`` and return its Fmi2Slave class."""
    with open(os.path.join(resources, "slavemodule.txt"), encoding="utf-8") as stream:
        module_name = stream.readline().strip()
    module = importlib.import_module(module_name)
    source = os.path.join(resources, module_name + ".py")
    with open(source, encoding="utf-8") as stream:
        for line in stream:
            match = SLAVE_CLASS_PATTERN.search(line)
            if match:
                return getattr(module, match.group(1))
    raise LookupError(f"no 'class NAME(Fmi2Slave):' line in {source}")


def instantiate(slave_class, instance_name, resources, visible):
    """Create the slave as pythonfmu's wrapper does; return (slave, its log queue)."""
    slave = slave_class(instance_name=instance_name, resources=resources, visible=bool(visible))
    return slave, slave._get_log_queue()


def real_output_references(slave):
    """The sorted value references of the Real outputs the C wrapper may buffer.

    Only a slave that lists them (``real_output_references()``) vouches that its get_real of
    an output is a pure read between two calls that may change it; others are read each time.
    """
    listed = getattr(slave, "real_output_references", None)
    return sorted({int(vr) for vr in listed()}) if listed is not None else []


def real_output_bytes(slave):
    """Every buffered Real output (real_output_references' order) as native doubles, for the
    C wrapper to copy at once: the slave's own ``real_output_bytes()`` when it has one (no
    Python float per value), else its get_real of them packed the same way."""
    own = getattr(slave, "real_output_bytes", None)
    if own is not None:
        return own()
    return array.array("d", slave.get_real(real_output_references(slave))).tobytes()


def drain(queue):
    """Empty the slave's log queue; return [(status, category, message, debug), ...]."""
    messages = [
        (
            int(item.status),
            "" if item.category is None else str(item.category),
            str(item.msg),
            bool(getattr(item, "debug", False)),  # pythonfmu 0.7 LogMsg has no .debug
        )
        for item in queue
    ]
    del queue[:]
    return messages


def describe_exception(exc_type, exc, tb):
    """(one line 'Type: message', full traceback text) for the FMI logger."""
    name = getattr(exc_type, "__qualname__", str(exc_type))
    text = str(exc) if exc is not None else ""
    one_line = " ".join(f"{name}: {text}".split()) if text else name
    full = "".join(traceback.format_exception(exc_type, exc, tb)) if exc is not None else name
    return one_line, full


def flush_standard_streams():
    """The wrapper never finalises Python, so flush what the slave printed ourselves."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # a closed or replaced stream must not fail fmi2FreeInstance
            pass
