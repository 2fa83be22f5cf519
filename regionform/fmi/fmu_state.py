"""The FMU's serialized state: a versioned little-endian binary layout that holds data only.

``fmi2SerializeFMUstate`` hands the host bytes it may keep in a file, send to another user or
feed back into any instance later, so reading them back must never run, import or construct
anything the bytes name. The layout is fixed by this module; nothing in it is code:

    prefix   magic b"RGNFSTAT", format version (u16), reserved (u16, 0),
             body length (u64), CRC-32 of the body (u32)
    body     header: GUID and model identifier (u16 length + UTF-8 each), then
                     robots, dim, dof, parameters per robot, Real / Integer / Boolean counts
                     (u32 each), phase (u8), flags (u8), pair count (u64), pair-list member
                     count (u64), length of the failure message (u32)
             arrays: start time; the Real (f8), Integer (i4) and Boolean (u1) variable values;
                     the failure message; and with the engine flag: time, q, v, theta_hat
                     (f8, N x dof / N x p), active (u1), list builds (u8), the pair list
                     (i4, i4), its members (i4) and reference positions (f8), the host's reference
                     (t_c, x_o, x_o', x_o'') and region motion inputs when set; the reference
                     positions kept for differencing (u8 count, times, positions) when any

``state_from_bytes`` checks, in this order and each with its own message: the size of the
prefix, the magic, the format version, the body length (truncated or trailing bytes), the
checksum (bit flips), the build (GUID and model identifier), the sizes (robots, dim, ...)
and finally every value that indexes memory (pair indices, members, Boolean bytes). Arrays
are read with ``numpy.frombuffer`` at explicit offsets after all lengths are known to fit.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from ..errors import RegionformError
from ..motion.region_motion import EXTERNAL_MOTION_INPUTS

MAGIC = b"RGNFSTAT"
FORMAT_VERSION = 1
PHASES = ("instantiated", "initialization", "stepping", "terminated")
_PREFIX = struct.Struct("<8sHHQI")
_COUNTS = struct.Struct("<7IBBQQI")
_STRING_LENGTH = struct.Struct("<H")
_FLAG_ENGINE, _FLAG_STALE, _FLAG_FAILED, _FLAG_REFERENCE, _FLAG_EXTERNAL, _FLAG_MOTION, _FLAG_MEMBERS, _FLAG_SAMPLES = (
    1 << k for k in range(8))
_KNOWN_FLAGS = (1 << 8) - 1
MAX_REFERENCE_SAMPLES = 3  # the reference positions kept for reference.derivatives = 1
_MOTION_FIELDS = 1 + len(EXTERNAL_MOTION_INPUTS)  # t_c and the inputs
_VALUE_DTYPES = ("<f8", "<i4", "u1")
_INDEX = "<i4"  # robot indices (pair list, members): FMI 2.0 value references bound N far below 2**31


class FMUStateError(RegionformError):
    """A serialized FMU state that this FMU does not accept (the message names the check)."""


@dataclass(frozen=True)
class StateLayout:
    """What a state must match to be set into this build's instances."""

    guid: str
    model_identifier: str
    n_robots: int
    dim: int
    dof: int
    n_params: int
    value_counts: tuple[int, int, int]


def state_to_bytes(state: dict, layout: StateLayout) -> bytes:
    """The bytes of ``state`` (as the slave's ``_get_fmu_state`` returns it)."""
    engine = state["engine"]
    failed = b"" if state["failed"] is None else str(state["failed"]).encode("utf-8")
    flags = (_FLAG_STALE if state["stale"] else 0) | (_FLAG_FAILED if state["failed"] is not None else 0)
    arrays = [_f8(state["start_time"])]
    arrays += [np.ascontiguousarray(values, dtype=dtype).tobytes() for values, dtype in zip(state["values"], _VALUE_DTYPES)]
    arrays.append(failed)
    n_pairs = n_members = 0
    if engine is not None:
        flags |= _FLAG_ENGINE
        pairs = engine["pairs"]
        n_pairs = len(pairs["i"])
        arrays += [_f8(engine["time"]), *(_array(engine[k], "<f8") for k in ("q", "v", "theta_hat")),
                   _array(engine["active"], "u1"), struct.pack("<Q", int(pairs["builds"])),
                   _array(pairs["i"], _INDEX), _array(pairs["j"], _INDEX)]
        if pairs["members"] is not None:
            flags |= _FLAG_MEMBERS
            n_members = len(pairs["members"])
            arrays.append(_array(pairs["members"], _INDEX))
        if pairs["reference"] is not None:
            flags |= _FLAG_REFERENCE
            arrays.append(_array(pairs["reference"], "<f8"))
        if engine["external"] is not None:
            flags |= _FLAG_EXTERNAL
            tc, *vectors = engine["external"]
            arrays += [_f8(tc), *(_array(x, "<f8") for x in vectors)]
        if engine["external_motion"] is not None:
            flags |= _FLAG_MOTION
            arrays.append(_array(engine["external_motion"], "<f8"))
    samples = state.get("reference_samples") or ()
    if samples:
        flags |= _FLAG_SAMPLES
        arrays += [struct.pack("<B", len(samples)), _array([t for t, _ in samples], "<f8"),
                   _array([x for _, x in samples], "<f8")]
    header = b"".join([
        _string(layout.guid), _string(layout.model_identifier),
        _COUNTS.pack(layout.n_robots, layout.dim, layout.dof, layout.n_params, *layout.value_counts,
                     PHASES.index(state["phase"]), flags, n_pairs, n_members, len(failed)),
    ])
    body = header + b"".join(arrays)
    return _PREFIX.pack(MAGIC, FORMAT_VERSION, 0, len(body), zlib.crc32(body)) + body


def state_from_bytes(data: bytes, layout: StateLayout) -> dict:
    """The state held by ``data``, or :class:`FMUStateError` naming the check that failed."""
    data = bytes(data)
    if len(data) < _PREFIX.size:
        raise FMUStateError(f"not a regionform FMU state: {len(data)} bytes, shorter than the {_PREFIX.size}-byte prefix")
    magic, version, reserved, body_length, checksum = _PREFIX.unpack_from(data)
    if magic != MAGIC:
        raise FMUStateError(f"not a regionform FMU state: it starts with {magic!r}, not {MAGIC!r}")
    if version != FORMAT_VERSION:
        raise FMUStateError(f"FMU state format version {version}, this FMU reads version {FORMAT_VERSION} only")
    body = memoryview(data)[_PREFIX.size:]
    if len(body) < body_length:
        raise FMUStateError(f"truncated FMU state: {len(data)} bytes, its prefix announces {_PREFIX.size + body_length}")
    if len(body) > body_length:
        raise FMUStateError(f"FMU state has {len(body) - body_length} bytes after its announced end")
    if zlib.crc32(body) != checksum or reserved != 0:
        raise FMUStateError("corrupted FMU state: the CRC-32 checksum of its contents does not match")
    return _Reader(body, layout).state()


class _Reader:
    """Reads the body at a cursor that never passes its end."""

    def __init__(self, body: memoryview, layout: StateLayout):
        self.body = body
        self.at = 0
        self.layout = layout

    def take(self, n_bytes: int, what: str) -> memoryview:
        if self.at + n_bytes > len(self.body):
            raise FMUStateError(f"FMU state too short for {what}: needs {n_bytes} bytes at offset {self.at}")
        piece = self.body[self.at:self.at + n_bytes]
        self.at += n_bytes
        return piece

    def string(self, what: str) -> str:
        (length,) = _STRING_LENGTH.unpack(self.take(_STRING_LENGTH.size, what))
        try:
            return bytes(self.take(length, what)).decode("utf-8")
        except UnicodeDecodeError:
            raise FMUStateError(f"FMU state's {what} is not UTF-8 text") from None

    def array(self, dtype: str, count: int, what: str, native=None) -> np.ndarray:
        width = np.dtype(dtype).itemsize
        values = np.frombuffer(self.take(width * count, what), dtype=dtype, count=count)
        return values.astype(native or values.dtype.newbyteorder("="), copy=True)

    def flags(self, count: int, what: str) -> np.ndarray:
        raw = self.array("u1", count, what)
        if np.any(raw > 1):
            raise FMUStateError(f"FMU state's {what} holds a byte other than 0 or 1")
        return raw.astype(bool)

    def scalar(self, what: str) -> float:
        return float(self.array("<f8", 1, what)[0])

    def state(self) -> dict:
        layout = self.layout
        guid = self.string("GUID")
        identifier = self.string("model identifier")
        if (guid, identifier) != (layout.guid, layout.model_identifier):
            raise FMUStateError(
                f"FMU state from another build: model identifier {identifier!r} (GUID {guid}), "
                f"this FMU is {layout.model_identifier!r} (GUID {layout.guid})"
            )
        (n_robots, dim, dof, n_params, n_real, n_int, n_bool, phase, flags, n_pairs, n_members,
         failed_length) = _COUNTS.unpack(self.take(_COUNTS.size, "the header"))
        found = {"robots": n_robots, "dimensions": dim, "coordinates per robot": dof,
                 "parameters per robot": n_params, "Real values": n_real, "Integer values": n_int,
                 "Boolean values": n_bool}
        wanted = dict(zip(found, (layout.n_robots, layout.dim, layout.dof, layout.n_params, *layout.value_counts)))
        for name, count in found.items():
            if count != wanted[name]:
                raise FMUStateError(f"FMU state holds {count} {name}, this FMU has {wanted[name]}")
        if phase >= len(PHASES):
            raise FMUStateError(f"FMU state names an unknown phase {phase}")
        if flags & ~_KNOWN_FLAGS:
            raise FMUStateError(f"FMU state sets unknown flags {flags:#x}")
        engine_flags = _FLAG_REFERENCE | _FLAG_EXTERNAL | _FLAG_MOTION | _FLAG_MEMBERS
        if not flags & _FLAG_ENGINE and (flags & engine_flags or n_pairs or n_members):
            raise FMUStateError("FMU state has engine parts but no engine")
        if PHASES[phase] == "stepping" and not flags & _FLAG_ENGINE:
            raise FMUStateError("FMU state is in the stepping phase but holds no engine")
        state = {
            "start_time": self.scalar("the start time"),
            "values": [self.array("<f8", n_real, "Real values", np.float64),
                       self.array("<i4", n_int, "Integer values", np.int32),
                       self.flags(n_bool, "Boolean values")],
            "phase": PHASES[phase],
            "stale": bool(flags & _FLAG_STALE),
        }
        failed = bytes(self.take(failed_length, "the failure message"))
        try:
            state["failed"] = failed.decode("utf-8") if flags & _FLAG_FAILED else None
        except UnicodeDecodeError:
            raise FMUStateError("FMU state's failure message is not UTF-8 text") from None
        if not flags & _FLAG_FAILED and failed_length:
            raise FMUStateError("FMU state has a failure message but no failure flag")
        state["engine"] = self.engine(flags, n_pairs, n_members) if flags & _FLAG_ENGINE else None
        state["reference_samples"] = self.samples() if flags & _FLAG_SAMPLES else []
        if self.at != len(self.body):
            raise FMUStateError(f"FMU state has {len(self.body) - self.at} bytes its header does not account for")
        return state

    def samples(self) -> list:
        (count,) = struct.unpack("<B", self.take(1, "the reference sample count"))
        if not 1 <= count <= MAX_REFERENCE_SAMPLES:
            raise FMUStateError(f"FMU state holds {count} reference samples, at most {MAX_REFERENCE_SAMPLES} are kept")
        times = self.array("<f8", count, "the reference sample times", np.float64)
        positions = self.array("<f8", count * self.layout.dim, "the reference samples", np.float64)
        return [(float(t), tuple(x)) for t, x in zip(times, positions.reshape(count, self.layout.dim).tolist())]

    def engine(self, flags: int, n_pairs: int, n_members: int) -> dict:
        layout = self.layout
        n, dof, p = layout.n_robots, layout.dof, layout.n_params
        engine = {"time": self.scalar("the engine time")}
        for key, columns in (("q", dof), ("v", dof), ("theta_hat", p)):
            engine[key] = self.array("<f8", n * columns, key, np.float64).reshape(n, columns)
        engine["active"] = self.flags(n, "active flags")
        n_active = int(np.count_nonzero(engine["active"]))
        builds = int(self.array("<u8", 1, "the pair-list build count")[0])
        pair_i = self.array(_INDEX, n_pairs, "the pair list", np.intp)
        pair_j = self.array(_INDEX, n_pairs, "the pair list", np.intp)
        # A current pair list (with reference positions) indexes the active robots' arrays, also
        # in compiled code; a stale one (robots joined or left since) is rebuilt before any use
        # but still names robots. Either way every index must name one.
        members = reference = None
        current = bool(flags & _FLAG_REFERENCE)  # built for the robots active now
        if flags & _FLAG_MEMBERS:
            members = self.array(_INDEX, n_members, "the pair-list members", np.intp)
            bound = n_active if current else n
            if np.any(members < 0) or np.any(members >= bound):
                raise FMUStateError(f"FMU state's pair-list members lie outside 0..{bound - 1}")
        elif n_members or current:
            raise FMUStateError("FMU state has pair-list positions or a member count but no members")
        if current and n_members != n_active:
            raise FMUStateError(f"FMU state's current pair list covers {n_members} robots, {n_active} are active")
        if current:
            reference = self.array("<f8", n_members * layout.dim, "the pair-list positions", np.float64)
            reference = reference.reshape(n_members, layout.dim)
        bound = n_active if current else n
        if n_pairs and not (np.all(pair_i >= 0) and np.all(pair_i < pair_j) and np.all(pair_j < bound)):
            raise FMUStateError(f"FMU state's pair list names robots outside 0..{bound - 1} or unordered pairs")
        engine["pairs"] = {"i": pair_i, "j": pair_j, "reference": reference, "members": members, "builds": builds}
        engine["external"] = None
        if flags & _FLAG_EXTERNAL:
            tc = self.scalar("the host reference time")
            engine["external"] = (tc, *(self.array("<f8", layout.dim, "the host reference", np.float64) for _ in range(3)))
        engine["external_motion"] = None
        if flags & _FLAG_MOTION:
            engine["external_motion"] = tuple(self.array("<f8", _MOTION_FIELDS, "the host region motion").tolist())
        return engine


def _f8(value) -> bytes:
    return struct.pack("<d", float(value))


def _array(values, dtype: str) -> bytes:
    return np.ascontiguousarray(values, dtype=dtype).tobytes()


def _string(text: str) -> bytes:
    raw = text.encode("utf-8")
    return _STRING_LENGTH.pack(len(raw)) + raw
