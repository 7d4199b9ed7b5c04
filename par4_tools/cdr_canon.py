"""Canonical CDR without building message objects: the recorder's hot path (issue 9).

`bag.canonical` re-encodes a sample through rosbags (deserialise to objects, serialise again) so
that equal messages are equal bytes: Fast DDS leaves stale bytes in the alignment padding. That
was half of the recorder's CPU time (48 % of it in a lockstep run, 4.4 s of a 40 s run's 20).

The result of that round trip is the sample itself with its alignment padding zeroed, its
encapsulation header 00 01 00 00 and at most 3 trailing bytes cut. So for a type whose every
field survives a round trip bit for bit (no bool, which rosbags normalises to 0/1) this module
walks the CDR with rosbags' own alignment rules, mirrored from `rosbags.serde.cdr`'s generated
deserialiser, zeroes the padding it steps over, and raises where that deserialiser raises (string
bounds and terminator, UTF-8, sequence counts, reads past the end, a size mismatch). Any other
type, and big-endian input, takes the round trip (`walker` returns None). test_cdr_canon holds
the two equal on every recorded type and on cut and garbled samples.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from functools import cache

from rosbags.interfaces import Nodetype
from rosbags.serde import SerdeError
from rosbags.serde.utils import SIZEMAP, align, align_after, check_sequence
from rosbags.typesys.store import Typestore

HEADER = b"\x00\x01\x00\x00"  # CDR little-endian, options 0: what rosbags writes here
_U32 = struct.Struct("<I").unpack_from
_F64 = struct.Struct("<d").unpack_from
_ZEROS = bytes(8)  # the longest padding: 7 bytes before a float64
# Round trips that are not the identity, or field kinds this walker does not mirror.
_UNSUPPORTED = frozenset({"bool", "float128"})

Walk = Callable[[memoryview, int, list, int], int]


class Unsupported(Exception):
    pass


def _gen(typename: str, store: Typestore, funcs: dict[str, str], out: list[str]) -> str:
    """Emit `walk_<i>(body, pos, pads, n) -> pos` (n = len(body)) for typename (and its nested types) into out."""
    if typename in funcs:
        return funcs[typename]
    name = f"walk_{len(funcs)}"
    funcs[typename] = name
    fields = store.get_msgdef(typename).fields
    lines = [f"def {name}(body, pos, pads, n):"]

    def pad_to(a: int, indent: str = "  ") -> None:
        lines.append(f"{indent}new = (pos + {a - 1}) & -{a}")
        lines.append(f"{indent}if new != pos:")
        lines.append(f"{indent}  pads.append((pos, new))")
        lines.append(f"{indent}  pos = new")

    def string(indent: str = "  ") -> None:  # rosbags' check_string, inlined
        lines.append(f"{indent}length = u32(body, pos)[0]")
        lines.append(f"{indent}end = pos + 4 + length")
        lines.append(f"{indent}if length < 1 or end > n or body[end - 1]:")
        lines.append(f"{indent}  raise SerdeError(f'Invalid string of length {{length}} at offset {{pos}}.')")
        lines.append(f"{indent}str(body[pos + 4:end - 1], 'utf-8')")
        lines.append(f"{indent}pos = end")

    aligned = 8
    for i, (_, desc) in enumerate(fields):
        nxt = fields[i + 1][1] if i + 1 < len(fields) else None
        kind = desc[0]
        if kind == Nodetype.NAME:
            sub = _gen(desc[1], store, funcs, out)
            lines.append(f"  pos = {sub}(body, pos, pads, n)")
            aligned = align_after(desc, store)
        elif kind == Nodetype.BASE:
            base = desc[1][0]
            if base == "string":
                string()
                aligned = 1
            elif base in _UNSUPPORTED:
                raise Unsupported(base)
            else:
                size = SIZEMAP[base]
                lines.append(f"  if pos + {size} > n:")
                lines.append("    raise SerdeError('read past the end')")
                lines.append(f"  pos += {size}")
                aligned = size
        elif kind == Nodetype.SEQUENCE:
            sub = desc[1][0]
            lines.append("  size = u32(body, pos)[0]")
            lines.append("  pos += 4")
            aligned = 4
            if sub[0] == Nodetype.BASE and sub[1][0] == "string":
                lines.append(f"  check_sequence(body, pos, size, 5, {store.max_sequence_length})")
                lines.append("  for _ in range(size):")
                pad_to(4, "    ")
                string("    ")
                aligned = 1
            elif sub[0] == Nodetype.BASE:
                base = sub[1][0]
                if base in _UNSUPPORTED:
                    raise Unsupported(base)
                size = SIZEMAP[base]
                lines.append(f"  check_sequence(body, pos, size, {size}, {store.max_sequence_length})")
                if aligned < (before := align(sub, store)):
                    lines.append("  if size:")
                    pad_to(before, "    ")
                lines.append(f"  if pos > n or pos + size * {size} > n:")
                lines.append("    raise SerdeError('sequence past the end')")
                lines.append(f"  pos += size * {size}")
                aligned = before
            elif sub[0] == Nodetype.NAME:
                before = align(sub, store)
                walk = _gen(sub[1], store, funcs, out)
                lines.append(f"  check_sequence(body, pos, size, 1, {store.max_sequence_length})")
                lines.append("  for _ in range(size):")
                pad_to(before, "    ")
                lines.append(f"    pos = {walk}(body, pos, pads, n)")
                aligned = align_after(sub, store)
            else:
                raise Unsupported(f"sequence of {sub[0]}")
            aligned = min(4, aligned)
        else:
            raise Unsupported(str(kind))  # fixed arrays: not on any hot topic
        if nxt is not None and aligned < (before := align(nxt, store)):
            pad_to(before)
            aligned = before
    lines.append("  return pos")
    out.extend(lines)
    return name


@cache
def _walker(typename: str, store: Typestore) -> Walk | None:
    out: list[str] = []
    try:
        top = _gen(typename, store, {}, out)
    except Unsupported:
        return None
    scope = {"u32": _U32, "check_sequence": check_sequence, "SerdeError": SerdeError}
    exec(compile("\n".join(out), f"<cdr_canon {typename}>", "exec"), scope)  # noqa: S102
    return scope[top]


def walker(typename: str, store: Typestore) -> Walk | None:
    """The padding walker for typename, or None where only the round trip is exact."""
    return _walker(typename, store)


def canonical(data: bytes | memoryview, typename: str, store: Typestore) -> bytes | None:
    """`bag.canonical`'s bytes for data, or None where this module does not apply (the caller
    then takes the round trip). Raises SerdeError where the round trip would."""
    walk = _walker(typename, store)
    raw = bytes(data)
    if walk is None or len(raw) < 4 or raw[:2] != b"\x00\x01":
        return None  # not ours, or not little-endian CDR: the round trip decides
    body = memoryview(raw)[4:]
    pads: list[tuple[int, int]] = []
    try:
        pos = walk(body, 0, pads, len(body))
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise SerdeError(f"Could not deserialize {typename!r}: {exc}") from exc
    if pos + 4 + 3 < len(raw):
        raise SerdeError(f"CDR message size mismatch for {typename!r}.")
    if not pads and raw[2:4] == b"\x00\x00" and pos + 4 == len(raw):
        return raw
    parts, last = [HEADER], 4  # joined slices: 2x cheaper than assigning into a bytearray
    for a, b in pads:
        parts.append(raw[last:4 + a])
        parts.append(_ZEROS[:b - a])
        last = 4 + b
    parts.append(raw[last:4 + pos])
    return b"".join(parts)


def first_of_float64_array(data: bytes | memoryview, store: Typestore) -> float:
    """data[0] of a little-endian std_msgs/Float64MultiArray, read in place (the recorder's sim
    time of a controller state). Raises IndexError when data is empty, SerdeError or
    struct.error when the layout is cut or garbled; big-endian input goes through the typestore."""
    raw = bytes(data)
    if raw[:2] != b"\x00\x01":
        return float(store.deserialize_cdr(raw, "std_msgs/msg/Float64MultiArray").data[0])
    body = memoryview(raw)[4:]
    walk = _walker("std_msgs/msg/MultiArrayLayout", store)
    assert walk is not None
    pos = walk(body, 0, [], len(body))
    if not _U32(body, pos)[0]:
        raise IndexError("empty data")
    return _F64(body, (pos + 4 + 7) & -8)[0]
