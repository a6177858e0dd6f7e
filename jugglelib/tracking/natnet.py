"""NatNet "frame of data" packets (message id 7), NatNet 3.0 and newer: parser and encoder.

OptiTrack Motive streams one UDP datagram per camera frame. Everything is little-endian; ``i32`` is a
signed 32-bit integer, ``u16``/``u32``/``u64`` unsigned, ``f32``/``f64`` IEEE floats. Positions are metres
in Motive's streaming frame (Y-up unless "Up Axis: Z" is chosen in Motive), orientations are quaternions
(qx, qy, qz, qw).

Wire layout (what :func:`parse_frame` reads and :func:`encode_frame` writes)::

    header      u16 message id (7)  u16 payload bytes (declared; informational, see below)
    1 prefix    i32 frame number
    2 marker sets         i32 count [4.1: i32 bytes]  count x (name: NUL-terminated, <= 256 bytes with
                          the NUL;  i32 n;  n x 3 f32)
    3 legacy unlabeled    i32 count [4.1: i32 bytes]  count x 3 f32            ("other" markers)
    4 rigid bodies        i32 count [4.1: i32 bytes]  count x RB
    5 skeletons           i32 count [4.1: i32 bytes]  count x (i32 id;  i32 n;  n x RB)
    6 assets      [4.1]   i32 count  i32 bytes        count x (i32 id;  i32 n;  n x RB;  i32 m;  m x LM)
    7 labeled markers     i32 count [4.1: i32 bytes]  count x LM
    8 force plates        i32 count [4.1: i32 bytes]  count x (i32 id;  i32 channels;
                          channels x (i32 n;  n x f32))
    9 devices             same layout as force plates
    10 suffix             u32 timecode  u32 timecode sub-frame  f64 timestamp [s]
                          u64 camera mid-exposure  u64 camera data received  u64 transmit  [host ticks]
                          [4.1: u32 precision timestamp seconds  u32 precision timestamp fraction]
                          u16 frame params  i32 end-of-data tag (0)

    RB (38 bytes) = i32 id  3 f32 position  4 f32 (qx, qy, qz, qw)  f32 mean marker error [m]
                    u16 params (0x01 tracking valid)
    LM (26 bytes) = i32 id (asset id << 16 | member id, or a point-cloud id)  3 f32 position
                    f32 size [m]  u16 params  f32 residual [m]
                    params: 0x01 occluded, 0x02 point-cloud solved, 0x04 model solved,
                            0x08 has model, 0x10 unlabeled, 0x20 active marker
    frame params: 0x01 Motive is recording, 0x02 tracked model list changed, 0x04 edit mode (0: live),
                  0x08 bitstream version changed [natnet-sdk, NatNetTypes.h sFrameOfMocapData.params]

Version table (the layouts of 3.0 = 3.1 = 4.0 agree except as noted; "4.1" stands for every version with
``major == 4 and minor > 0 or major > 4``, whose frames the SDK reads with the 4.1 layout (4.2 changed
the data descriptions only): see :mod:`jugglelib.tracking.wire` for the rule, the supported range and the
warning for versions newer than 4.2):

==========================================  ====  ====  ====  ====
field                                        3.0   3.1   4.0   4.1
==========================================  ====  ====  ====  ====
frame number, marker sets                    yes   yes   yes   yes
legacy unlabeled ("other") markers           yes   yes   yes   yes  (deprecated; Motive 3 sends
                                                                     unlabeled markers as labeled
                                                                     markers with flag 0x10)
rigid bodies: id, pose, mean error, params   yes   yes   yes   yes
rigid bodies: per-body marker lists          no    no    no    no   (< 3.0 only; in 3.0+ they moved
                                                                     to the model description)
skeletons (bones are RB records)             yes   yes   yes   yes
assets (rigid bodies + markers)              no    no    no    yes
labeled markers with params and residual     yes   yes   yes   yes
force plates, devices                        yes   yes   yes   yes
software latency f32 before the timecode     no    no    no    no   (< 3.0 only)
timecode, timecode sub, f64 timestamp        yes   yes   yes   yes
mid-exposure/received/transmit u64 stamps    yes   yes   yes   yes
precision timestamp secs + fraction          no    no    no    yes  (shifts the params 8 bytes)
i32 byte count after each section count      no    no    no    yes  (sections 2 to 9)
frame params u16, end-of-data tag i32        yes   yes   yes   yes
==========================================  ====  ====  ====  ====

Sources ([natnet-sdk] in docs/references.md): OptiTrack NatNet SDK 4.x ``PacketClient.cpp`` (``UnpackDataSize`` reads the byte count only for
``major == 4 && minor > 0 || major > 4``; ``UnpackFrameData`` reads assets for 4.1+; the suffix reads the
precision timestamp for ``major == 4 && minor > 0 || major > 4``, then params and the end-of-data tag; the
frame-params lookup at ``nBytes - 6`` confirms the 4-byte tag after the params); the SDK's Python sample
``NatNetClient.py`` (``__unpack_mocap_data``, ``__unpack_rigid_body``, ``__unpack_labeled_marker_data``,
``__unpack_asset``/``__unpack_asset_marker_data``, ``__unpack_frame_suffix_data``); the Rust ``natnet``
crate 0.1.0 (docs.rs, ``version.rs``: layouts Legacy3 = 3.0/3.1, Legacy4 = 4.0, V4_1 with section sizes,
assets and precision timestamp). Two pitfalls seen in public copies of the SDK's Python sample: one
reads the precision timestamp for any ``major >= 4`` (so 4.0 params are read 8 bytes too far), another
(2025) tests ``major >= 3`` before its 4.1 branch (so 4.1 params are read from the precision timestamp). The declared
payload size in the header is not trusted (a UDP datagram's length is exact; the Rust crate treats the
field as telemetry too), but every byte of the datagram must be accounted for.

Robustness (:class:`jugglelib.tracking.wire.Reader`): every read is bounds-checked against the datagram
(and, in 4.1, against the enclosing section's declared size); every count is checked to be non-negative, at most :data:`MAX_ITEMS` and small enough to fit
in the bytes left; a violation raises :class:`NatNetError` naming the field, the byte offset and the limit.
Nothing is allocated from a count before that check.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import NamedTuple

from jugglelib.tracking import wire
from jugglelib.tracking.wire import (
    CHECKED_VERSIONS,
    HEADER_BYTES,
    I32,
    MAX_ITEMS,
    MAX_NAME_BYTES,
    MAX_PACKET_BYTES,
    VEC3,
    NatNetError,
    Reader,
    check_version,
    message_id,
)

__all__ = [
    "CHECKED_VERSIONS",
    "HEADER_BYTES",
    "MAX_ITEMS",
    "MAX_NAME_BYTES",
    "MAX_PACKET_BYTES",
    "NAT_FRAMEOFDATA",
    "AnalogData",
    "Asset",
    "Frame",
    "LabeledMarker",
    "MarkerSet",
    "NatNetError",
    "RigidBody",
    "Skeleton",
    "check_version",
    "encode_frame",
    "message_id",
    "parse_frame",
]

NAT_FRAMEOFDATA = 7

_RB = struct.Struct("<i3f4ffH")  # 38 bytes
_LM = struct.Struct("<i3ffHf")  # 26 bytes
_SUFFIX_3 = struct.Struct("<IIdQQQH")  # 3.0, 3.1, 4.0
_SUFFIX_41 = struct.Struct("<IIdQQQIIH")  # 4.1: precision timestamp before the params
_ID_COUNT = struct.Struct("<ii")


class LabeledMarker(NamedTuple):
    """A labeled (or point-cloud) marker: ``id``, ``position`` (m), ``size`` (m), ``params`` flags, ``residual`` (m)."""

    id: int
    position: tuple[float, float, float]
    size: float = 0.0
    params: int = 0
    residual: float = 0.0

    @property
    def model_id(self) -> int:
        return self.id >> 16

    @property
    def member_id(self) -> int:
        return self.id & 0xFFFF

    @property
    def occluded(self) -> bool:
        """Not seen in this frame (the position is a fill, not a measurement)."""
        return bool(self.params & 0x01)

    @property
    def unlabeled(self) -> bool:
        return bool(self.params & 0x10)


class RigidBody(NamedTuple):
    """A rigid body (or skeleton bone, or asset body): ``id``, ``position`` (m), ``orientation`` (qx, qy, qz, qw)."""

    id: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    mean_error: float = 0.0
    params: int = 0x01

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


class MarkerSet(NamedTuple):
    """A named marker set. Name bytes that are not UTF-8 decode to surrogate escapes (and encode back)."""

    name: str
    positions: tuple[tuple[float, float, float], ...] = ()


class Skeleton(NamedTuple):
    id: int
    rigid_bodies: tuple[RigidBody, ...] = ()


class Asset(NamedTuple):
    """A NatNet 4.1 asset: its rigid bodies and its markers (same records as rigid bodies / labeled markers)."""

    id: int
    rigid_bodies: tuple[RigidBody, ...] = ()
    markers: tuple[LabeledMarker, ...] = ()


class AnalogData(NamedTuple):
    """A force plate or device: ``channels[c]`` holds that channel's samples in this frame."""

    id: int
    channels: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class Frame:
    """One frame of mocap data. Immutable: every sequence is a tuple.

    ``timestamp`` is Motive's software time (s); the camera mid-exposure, data-received and transmit stamps
    are host high-resolution clock ticks; the precision timestamp (4.1) is seconds plus a fraction.
    """

    frame_number: int
    labeled_markers: tuple[LabeledMarker, ...] = ()
    unlabeled_markers: tuple[tuple[float, float, float], ...] = ()
    rigid_bodies: tuple[RigidBody, ...] = ()
    marker_sets: tuple[MarkerSet, ...] = ()
    skeletons: tuple[Skeleton, ...] = ()
    assets: tuple[Asset, ...] = ()
    force_plates: tuple[AnalogData, ...] = ()
    devices: tuple[AnalogData, ...] = ()
    timecode: int = 0
    timecode_sub: int = 0
    timestamp: float = 0.0
    camera_mid_exposure: int = 0
    camera_data_received: int = 0
    transmit: int = 0
    precision_timestamp_secs: int = 0
    precision_timestamp_frac: int = 0
    params: int = 0
    version: tuple[int, int] = field(default=(4, 1), compare=False)

    def __post_init__(self):
        for name in (
            "labeled_markers",
            "unlabeled_markers",
            "rigid_bodies",
            "marker_sets",
            "skeletons",
            "assets",
            "force_plates",
            "devices",
        ):
            value = getattr(self, name)
            if not isinstance(value, tuple):
                object.__setattr__(self, name, tuple(value))

    @property
    def is_recording(self) -> bool:
        return bool(self.params & 0x01)

    @property
    def tracked_models_changed(self) -> bool:
        return bool(self.params & 0x02)


# ------------------------------------------------------------------------------------------------ parsing


def _rigid_body(rec) -> RigidBody:
    return RigidBody(rec[0], rec[1:4], rec[4:8], rec[8], rec[9])


def _labeled_marker(rec) -> LabeledMarker:
    return LabeledMarker(rec[0], rec[1:4], rec[4], rec[5], rec[6])


def _section(r: Reader, layout: wire.Layout, name: str, min_item_bytes: int, items):
    """Read ``count`` [and the 4.1 byte size], then ``items(r, count, name)``; check the size matches."""
    n = r.count(f"{name}.count", min_item_bytes)
    if not layout.v41:
        return items(r, n, name)
    return r.sized(name, items, r, n, name)


def _marker_sets(r: Reader, n: int, name: str):
    out = []
    for i in range(n):
        set_name = r.name(f"{name}[{i}].name")
        m = r.count(f"{name}[{i}].markers.count", VEC3.size)
        out.append(MarkerSet(set_name, tuple(r.records(VEC3, m, f"{name}[{i}].markers"))))
    return tuple(out)


def _positions(r: Reader, n: int, name: str):
    return tuple(r.records(VEC3, n, name))


def _rigid_bodies(r: Reader, n: int, name: str):
    return tuple(map(_rigid_body, r.records(_RB, n, name)))


def _labeled_markers(r: Reader, n: int, name: str):
    return tuple(map(_labeled_marker, r.records(_LM, n, name)))


def _skeletons(r: Reader, n: int, name: str):
    out = []
    for i in range(n):
        (sid,) = r.unpack(I32, f"{name}[{i}].id")
        nb = r.count(f"{name}[{i}].rigid_bodies.count", _RB.size)
        out.append(Skeleton(sid, _rigid_bodies(r, nb, f"{name}[{i}].rigid_bodies")))
    return tuple(out)


def _assets(r: Reader, n: int, name: str):
    out = []
    for i in range(n):
        (aid,) = r.unpack(I32, f"{name}[{i}].id")
        nb = r.count(f"{name}[{i}].rigid_bodies.count", _RB.size)
        bodies = _rigid_bodies(r, nb, f"{name}[{i}].rigid_bodies")
        nm = r.count(f"{name}[{i}].markers.count", _LM.size)
        out.append(Asset(aid, bodies, _labeled_markers(r, nm, f"{name}[{i}].markers")))
    return tuple(out)


def _analog(r: Reader, n: int, name: str):
    out = []
    for i in range(n):
        (did,) = r.unpack(I32, f"{name}[{i}].id")
        nc = r.count(f"{name}[{i}].channels.count", 4)
        channels = []
        for c in range(nc):
            nf = r.count(f"{name}[{i}].channels[{c}].count", 4)
            channels.append(r.floats(nf, f"{name}[{i}].channels[{c}]"))
        out.append(AnalogData(did, tuple(channels)))
    return tuple(out)


def parse_frame(data: bytes | bytearray | memoryview, version=(4, 1)) -> Frame:
    """Parse one NatNet frame-of-data datagram (header included) laid out as NatNet ``version``.

    Raises NatNetError (a ValueError) for anything that is not exactly one well-formed frame: a wrong
    message id, a truncated or oversized packet, a negative or impossible count, a 4.1 section whose
    declared size disagrees with its contents, a name without its NUL, a non-zero end-of-data tag, or
    trailing bytes.
    """
    layout = wire.layout(version)
    buf = wire.as_buffer(data)
    mid = message_id(buf)
    if mid != NAT_FRAMEOFDATA:
        raise NatNetError("header.message_id", 0, f"is {mid}, not {NAT_FRAMEOFDATA} (frame of data)")
    r = Reader(buf)
    (frame_number,) = r.unpack(I32, "frame_number")
    marker_sets = _section(r, layout, "marker_sets", 5, _marker_sets)
    unlabeled = _section(r, layout, "unlabeled_markers", VEC3.size, _positions)
    rigid_bodies = _section(r, layout, "rigid_bodies", _RB.size, _rigid_bodies)
    skeletons = _section(r, layout, "skeletons", _ID_COUNT.size, _skeletons)
    assets = _section(r, layout, "assets", 12, _assets) if layout.v41 else ()
    labeled = _section(r, layout, "labeled_markers", _LM.size, _labeled_markers)
    force_plates = _section(r, layout, "force_plates", _ID_COUNT.size, _analog)
    devices = _section(r, layout, "devices", _ID_COUNT.size, _analog)
    if layout.v41:
        tc, tc_sub, stamp, mid_exp, received, transmit, p_secs, p_frac, params = r.unpack(
            _SUFFIX_41, "suffix"
        )
    else:
        tc, tc_sub, stamp, mid_exp, received, transmit, params = r.unpack(_SUFFIX_3, "suffix")
        p_secs = p_frac = 0
    eod_at = r.pos
    (eod,) = r.unpack(I32, "end_of_data")
    if eod != 0:
        raise NatNetError("end_of_data", eod_at, f"tag is {eod}, not 0")
    r.finish("end-of-data tag")
    return Frame(
        frame_number=frame_number,
        labeled_markers=labeled,
        unlabeled_markers=unlabeled,
        rigid_bodies=rigid_bodies,
        marker_sets=marker_sets,
        skeletons=skeletons,
        assets=assets,
        force_plates=force_plates,
        devices=devices,
        timecode=tc,
        timecode_sub=tc_sub,
        timestamp=stamp,
        camera_mid_exposure=mid_exp,
        camera_data_received=received,
        transmit=transmit,
        precision_timestamp_secs=p_secs,
        precision_timestamp_frac=p_frac,
        params=params,
        version=layout.version,
    )


# ----------------------------------------------------------------------------------------------- encoding


def _enc_rigid_bodies(bodies: Iterable[RigidBody], name: str) -> bytes:
    return b"".join(
        wire.pack(_RB, f"{name}[{i}]", b.id, *b.position, *b.orientation, b.mean_error, b.params)
        for i, b in enumerate(bodies)
    )


def _enc_markers(markers: Iterable[LabeledMarker], name: str) -> bytes:
    return b"".join(
        wire.pack(_LM, f"{name}[{i}]", m.id, *m.position, m.size, m.params, m.residual)
        for i, m in enumerate(markers)
    )


def _enc_analog(items: Iterable[AnalogData], name: str) -> bytes:
    out = []
    for i, d in enumerate(items):
        out.append(wire.pack(_ID_COUNT, f"{name}[{i}]", d.id, len(d.channels)))
        for c, samples in enumerate(d.channels):
            out.append(wire.count(len(samples), f"{name}[{i}].channels[{c}]"))
            out.append(wire.pack(f"<{len(samples)}f", f"{name}[{i}].channels[{c}]", *samples))
    return b"".join(out)


def encode_frame(frame: Frame, version=(4, 1)) -> bytes:
    """The NatNet datagram (header included) that carries ``frame`` in the layout of ``version``.

    The inverse of :func:`parse_frame` for frames whose floats are float32 values. Raises NatNetError for a
    frame the version cannot carry (assets or a precision timestamp before 4.1), values out of their wire
    range, or a packet over the u16 payload size.
    """
    layout = wire.layout(version)
    if not layout.v41 and frame.assets:
        raise NatNetError(
            "assets", None, f"NatNet {layout.version[0]}.{layout.version[1]} has no assets (4.1+)"
        )
    if not layout.v41 and (frame.precision_timestamp_secs or frame.precision_timestamp_frac):
        raise NatNetError(
            "precision_timestamp", None, f"NatNet {layout.version[0]}.{layout.version[1]} has none (4.1+)"
        )

    def section(name: str, n: int, body: bytes) -> bytes:
        head = wire.count(n, f"{name}.count")
        return head + (I32.pack(len(body)) if layout.v41 else b"") + body

    sets = b"".join(
        wire.name_bytes(s.name, f"marker_sets[{i}].name")
        + wire.count(len(s.positions), f"marker_sets[{i}].markers.count")
        + b"".join(wire.pack(VEC3, f"marker_sets[{i}].markers", *p) for p in s.positions)
        for i, s in enumerate(frame.marker_sets)
    )
    skeletons = b"".join(
        wire.pack(_ID_COUNT, f"skeletons[{i}]", s.id, len(s.rigid_bodies))
        + _enc_rigid_bodies(s.rigid_bodies, f"skeletons[{i}].rigid_bodies")
        for i, s in enumerate(frame.skeletons)
    )
    parts = [
        wire.pack(I32, "frame_number", frame.frame_number),
        section("marker_sets", len(frame.marker_sets), sets),
        section(
            "unlabeled_markers",
            len(frame.unlabeled_markers),
            b"".join(wire.pack(VEC3, "unlabeled_markers", *p) for p in frame.unlabeled_markers),
        ),
        section(
            "rigid_bodies", len(frame.rigid_bodies), _enc_rigid_bodies(frame.rigid_bodies, "rigid_bodies")
        ),
        section("skeletons", len(frame.skeletons), skeletons),
    ]
    if layout.v41:
        assets = b"".join(
            wire.pack(_ID_COUNT, f"assets[{i}]", a.id, len(a.rigid_bodies))
            + _enc_rigid_bodies(a.rigid_bodies, f"assets[{i}].rigid_bodies")
            + wire.count(len(a.markers), f"assets[{i}].markers.count")
            + _enc_markers(a.markers, f"assets[{i}].markers")
            for i, a in enumerate(frame.assets)
        )
        parts.append(section("assets", len(frame.assets), assets))
    parts += [
        section(
            "labeled_markers",
            len(frame.labeled_markers),
            _enc_markers(frame.labeled_markers, "labeled_markers"),
        ),
        section("force_plates", len(frame.force_plates), _enc_analog(frame.force_plates, "force_plates")),
        section("devices", len(frame.devices), _enc_analog(frame.devices, "devices")),
    ]
    stamps = (frame.timecode, frame.timecode_sub, frame.timestamp, frame.camera_mid_exposure)
    stamps += (frame.camera_data_received, frame.transmit)
    if layout.v41:
        suffix = (*stamps, frame.precision_timestamp_secs, frame.precision_timestamp_frac, frame.params)
        parts.append(wire.pack(_SUFFIX_41, "suffix", *suffix))
    else:
        parts.append(wire.pack(_SUFFIX_3, "suffix", *stamps, frame.params))
    parts.append(I32.pack(0))
    return wire.packet(NAT_FRAMEOFDATA, b"".join(parts))
