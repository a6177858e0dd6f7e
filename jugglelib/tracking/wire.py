"""What every NatNet message shares: the header, the version rule, and a bounds-checked reader and writer.

Every NatNet datagram starts with ``u16 message id, u16 payload bytes`` (little-endian) and carries one
message. The layouts of frames and data descriptions depend on the NatNet version of the stream, which the
server announces in its NAT_SERVERINFO reply. The SDK's own decoders ([natnet-sdk, ``PacketClient.cpp``
``UnpackDataSize``/``UnpackFrameData``]; [natnetsdk, ``NatNetClient.py``]) switch on two tests only:

* ``major >= 3``: the layouts this package reads (2.x streams differ in many places and are refused);
* ``major == 4 and minor > 0 or major > 4``: the NatNet 4.1 layout (byte sizes after each frame section,
  assets, the precision timestamp, a byte size per data description);
* ``major == 4 and minor >= 2 or major > 4``: rigid body descriptions carry a rotation offset (4 f32) after
  the position offset ([natnet-sdk, ``NatNetTypes.h`` ``sRigidBodyDescription`` ``offsetqx..offsetqw``;
  SDK 4.2 ``PacketClient.cpp`` ``UnpackRigidBodyDescription``]). Frames are laid out as in 4.1.

Supported range: NatNet 3.0 and newer. Checked here against independent encoders and OptiTrack's own
clients: 3.0, 3.1, 4.0, 4.1, 4.2 (:data:`CHECKED_VERSIONS`). A stream newer than 4.2 is read with the 4.2
layout, as the SDK reads it, and :func:`check_version` warns once per version
(:class:`NatNetVersionWarning`) that its layout was not checked.

:class:`Reader` never reads past the datagram (or past a declared sub-region such as a 4.1 section), checks
every count against :data:`MAX_ITEMS` and against the bytes left before anything is allocated from it, and
raises :class:`NatNetError` naming the field, the byte offset and the limit.
"""

from __future__ import annotations

import struct
import warnings
from typing import NamedTuple

from jugglelib import validate
from jugglelib.validate import InputError

__all__ = [
    "CHECKED_VERSIONS",
    "HEADER_BYTES",
    "MAX_ITEMS",
    "MAX_NAME_BYTES",
    "MAX_PACKET_BYTES",
    "NEWEST_CHECKED",
    "OLDEST_SUPPORTED",
    "Layout",
    "NatNetError",
    "NatNetVersionWarning",
    "Reader",
    "check_version",
    "layout",
    "message_id",
]

OLDEST_SUPPORTED = (3, 0)
CHECKED_VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2))
NEWEST_CHECKED = CHECKED_VERSIONS[-1]
HEADER_BYTES = 4
MAX_PACKET_BYTES = HEADER_BYTES + 0xFFFF  # the header's u16 payload size; UDP itself caps at 65507
MAX_ITEMS = 65_536  # absolute cap on any count, on top of the cap from the bytes left (this project's choice)
MAX_NAME_BYTES = 256  # MAX_NAMELENGTH in the SDK, the NUL included [natnet-sdk, NatNetTypes.h]

I32 = struct.Struct("<i")
HEADER = struct.Struct("<HH")
VEC3 = struct.Struct("<3f")
QUAT = struct.Struct("<4f")


class NatNetError(InputError):
    """A NatNet message (or a value to encode) that breaks the layout.

    ``field`` names the field (e.g. ``"labeled_markers.count"``), ``offset`` the byte offset in the
    datagram where it starts (None when encoding), and the message gives the value and the limit.
    """

    def __init__(self, field: str, offset: int | None, message: str):
        self.field = field
        self.offset = offset
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"NatNet {field}{where}: {message}")


class NatNetVersionWarning(UserWarning):
    """A stream newer than the newest NatNet version checked here (read with the newest checked layout)."""


class Layout(NamedTuple):
    """What a version's layouts carry (see the module docstring for the rule)."""

    version: tuple[int, int]
    v41: bool  # 4.1 or newer: section sizes, assets, precision timestamp, description sizes
    marker_names: bool  # 4.0 or newer: rigid body descriptions name their markers
    rotation_offsets: bool  # 4.2 or newer: rigid body descriptions carry a rotation offset


_WARNED: set[tuple[int, int]] = set()


def check_version(version) -> tuple[int, int]:
    """``(major, minor)`` of a supported version given as (major, minor[, build, revision]).

    NatNetError for anything else (2.x, non-integers, bytes out of 0..255). Warns once per process and
    version (:class:`NatNetVersionWarning`) for a version newer than :data:`NEWEST_CHECKED`.
    """
    try:
        parts = tuple(version)
    except TypeError:
        raise NatNetError("version", None, f"{version!r} is not a (major, minor) pair") from None
    if (
        isinstance(version, str | bytes)
        or not 2 <= len(parts) <= 4
        or any(not validate.is_a(p, int) or not 0 <= p <= 255 for p in parts)
    ):
        raise NatNetError(
            "version", None, f"{version!r} is not (major, minor[, build, revision]) of ints in 0..255"
        )
    major, minor = parts[0], parts[1]
    if (major, minor) < OLDEST_SUPPORTED:
        raise NatNetError(
            "version", None, f"{major}.{minor} is not supported (NatNet 3.0 and newer; 2.x layouts differ)"
        )
    if (major, minor) > NEWEST_CHECKED and (major, minor) not in _WARNED:
        _WARNED.add((major, minor))
        warnings.warn(
            f"NatNet {major}.{minor} is newer than the newest version checked here "
            f"({NEWEST_CHECKED[0]}.{NEWEST_CHECKED[1]}): it is read with the "
            f"{NEWEST_CHECKED[0]}.{NEWEST_CHECKED[1]} layout, as the NatNet SDK does",
            NatNetVersionWarning,
            stacklevel=4,
        )
    return major, minor


_LAYOUTS: dict[tuple, Layout] = {}  # checked versions already seen, as exact int tuples (parsing is hot)


def layout(version) -> Layout:
    """The :class:`Layout` of a version (checked by :func:`check_version`)."""
    if type(version) is tuple and all(type(p) is int for p in version):
        known = _LAYOUTS.get(version)
        if known is not None:
            return known
    major, minor = check_version(version)
    result = Layout(
        (major, minor),
        major == 4 and minor > 0 or major > 4,
        major >= 4,
        major == 4 and minor >= 2 or major > 4,
    )
    if (major, minor) <= NEWEST_CHECKED and type(version) is tuple:  # newer ones warn: not cached
        _LAYOUTS[version] = result
    return result


def as_buffer(data) -> memoryview:
    """A byte view of a datagram; TypeError for a non-bytes argument, NatNetError for an oversized one."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"a NatNet packet must be bytes, bytearray or memoryview, not {type(data).__name__}")
    buf = memoryview(data).cast("B")
    if len(buf) > MAX_PACKET_BYTES:
        raise NatNetError("packet", 0, f"{len(buf)} bytes exceeds the maximum of {MAX_PACKET_BYTES}")
    return buf


def message_id(data: bytes | bytearray | memoryview) -> int:
    """The message id of a NatNet datagram; NatNetError if it has no header."""
    if len(data) < HEADER_BYTES:
        raise NatNetError("header", 0, f"needs {HEADER_BYTES} bytes but the packet has {len(data)}")
    return HEADER.unpack_from(data, 0)[0]


def packet(mid: int, payload: bytes) -> bytes:
    """Header + payload; NatNetError when the payload does not fit the header's u16 size."""
    if len(payload) > 0xFFFF:
        raise NatNetError("packet", None, f"payload of {len(payload)} bytes exceeds the u16 maximum of 65535")
    return HEADER.pack(mid, len(payload)) + payload


class Reader:
    """Bounds-checked cursor over a memoryview; ``end`` shrinks to a declared sub-region (:meth:`sized`)."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: memoryview, pos: int = HEADER_BYTES, end: int | None = None):
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def left(self) -> int:
        return self.end - self.pos

    def take(self, n: int, name: str) -> int:
        start = self.pos
        if n > self.end - start:
            raise NatNetError(
                name,
                start,
                f"needs {n} bytes but only {self.end - start} are left (data ends at byte {self.end})",
            )
        self.pos = start + n
        return start

    def unpack(self, st: struct.Struct, name: str) -> tuple:
        return st.unpack_from(self.buf, self.take(st.size, name))

    def i32(self, name: str) -> int:
        return self.unpack(I32, name)[0]

    def count(self, name: str, min_item_bytes: int) -> int:
        """An i32 count: non-negative, at most MAX_ITEMS, and small enough for the bytes left."""
        start = self.pos
        n = self.i32(name)
        if n < 0:
            raise NatNetError(name, start, f"count {n} is negative")
        if n > MAX_ITEMS:
            raise NatNetError(name, start, f"count {n} exceeds the maximum of {MAX_ITEMS}")
        room = (self.end - self.pos) // min_item_bytes
        if n > room:
            raise NatNetError(
                name,
                start,
                f"count {n} cannot fit: the {self.end - self.pos} bytes left hold at most {room} items "
                f"of {min_item_bytes} or more bytes",
            )
        return n

    def records(self, st: struct.Struct, n: int, name: str):
        start = self.take(st.size * n, name)
        return st.iter_unpack(self.buf[start : self.pos])

    def floats(self, n: int, name: str) -> tuple[float, ...]:
        start = self.take(4 * n, name)
        return struct.unpack_from(f"<{n}f", self.buf, start)

    def name(self, name: str) -> str:
        """A NUL-terminated string of at most MAX_NAME_BYTES with the NUL; bytes that are not UTF-8
        become surrogate escapes (and encode back unchanged)."""
        return self.text(name, MAX_NAME_BYTES)

    def text(self, name: str, limit: int) -> str:
        start = self.pos
        window = bytes(self.buf[start : min(self.end, start + limit)])
        nul = window.find(b"\0")
        if nul < 0:
            within = "the data ends" if len(window) < limit else f"{limit} bytes"
            raise NatNetError(name, start, f"no NUL terminator within {within}")
        self.pos = start + nul + 1
        return window[:nul].decode("utf-8", "surrogateescape")

    def sized(self, name: str, items, *args):
        """Read an i32 byte size, then ``items(*args)`` within exactly that many bytes."""
        size_at = self.pos
        if self.end - size_at < 4:
            self.take(4, f"{name}.size")  # raises, naming the field
        (size,) = I32.unpack_from(self.buf, size_at)
        self.pos = start = size_at + 4
        if size < 0 or size > self.end - start:
            raise NatNetError(
                f"{name}.size",
                size_at,
                f"declares {size} bytes; must be between 0 and the {self.left()} left",
            )
        outer_end, self.end = self.end, start + size
        result = items(*args)
        if self.pos != self.end:
            raise NatNetError(
                f"{name}.size", size_at, f"declares {size} bytes but its contents take {self.pos - start}"
            )
        self.end = outer_end
        return result

    def finish(self, name: str = "packet") -> None:
        """Every byte of the datagram must be accounted for."""
        if self.pos != len(self.buf):
            raise NatNetError(name, self.pos, f"{len(self.buf) - self.pos} trailing bytes after the {name}")


# ----------------------------------------------------------------------------------------------- writing


def pack(st: struct.Struct | str, name: str, *values) -> bytes:
    try:
        return st.pack(*values) if isinstance(st, struct.Struct) else struct.pack(st, *values)
    except (struct.error, TypeError) as exc:
        raise NatNetError(name, None, f"cannot encode {values!r}: {exc}") from None


def count(n: int, name: str) -> bytes:
    if n > MAX_ITEMS:
        raise NatNetError(name, None, f"{n} items exceed the maximum of {MAX_ITEMS}")
    return I32.pack(n)


def name_bytes(text: str, name: str, limit: int = MAX_NAME_BYTES) -> bytes:
    """``text`` as UTF-8 (surrogate escapes back to their bytes) with its NUL; at most ``limit`` bytes."""
    try:
        raw = str(text).encode("utf-8", "surrogateescape")
    except UnicodeEncodeError as exc:
        raise NatNetError(name, None, f"{text!r} cannot be encoded: {exc.reason}") from None
    if b"\0" in raw or len(raw) + 1 > limit:
        raise NatNetError(name, None, f"{text!r} must be at most {limit - 1} UTF-8 bytes without NUL")
    return raw + b"\0"


def sized(body: bytes) -> bytes:
    """An i32 byte size, then ``body``."""
    return I32.pack(len(body)) + body
