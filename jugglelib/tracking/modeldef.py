"""NatNet data descriptions (NAT_MODELDEF, message id 5): what Motive streams, by name. Parser and encoder.

A client asks for them with NAT_REQUEST_MODELDEF (id 4, empty payload); the server answers on the command
channel with one NAT_MODELDEF datagram. Frames carry ids only: the names of rigid bodies, marker sets,
skeletons and assets are here. Layout (little-endian; ``name`` is NUL-terminated, at most 256 bytes with
the NUL, like every string of the SDK; ``i32`` signed, ``f32`` float)::

    i32 count of descriptions, then for each:
        i32 type   [NatNet 4.1 and newer: i32 byte size of the description]   description

    0 marker set   name;  i32 n;  n x name (the markers' names)
    1 rigid body   name;  i32 id;  i32 parent id (-1: none);  3 f32 offset from the parent [m];
                   [NatNet 4.2 and newer: 4 f32 rotation offset from the parent (qx, qy, qz, qw)]
                   i32 n;  n x 3 f32 marker offsets [m];  n x i32 active labels;
                   [NatNet 4.0 and newer: n x name (the markers' names)]
    2 skeleton     name;  i32 id;  i32 n;  n x rigid body description (the bones)
    3 force plate  i32 id;  name (serial number);  f32 width;  f32 length [m];  3 f32 origin [m];
                   144 f32 calibration matrix (12 x 12, row-major);  12 f32 corners (4 x 3) [m];
                   i32 plate type;  i32 channel data type;  i32 n;  n x name (channel names)
    4 device       i32 id;  name;  name (serial number);  i32 device type;  i32 channel data type;
                   i32 n;  n x name (channel names)
    5 camera       name;  3 f32 position [m];  4 f32 orientation (qx, qy, qz, qw)
    6 asset        name;  i32 asset type;  i32 id;  i32 n;  n x rigid body description;
                   i32 m;  m x (name;  i32 id;  3 f32 position [m];  f32 size [m];  u16 params)

Sources: [natnetsdk] (NatNet SDK 4.1's Python sample ``NatNetClient.py``: ``__unpack_data_descriptions`` reads the byte
size for ``major == 4 and minor >= 1 or major > 4``; ``__unpack_rigid_body_description`` reads the marker
names for ``major >= 4``; SDK 4.3's ``NatNetClient.py`` reads the rotation offset for ``major == 4 and
minor >= 2``, as does SDK 4.2's ``PacketClient.cpp`` ``UnpackRigidBodyDescription`` for ``major > 4 ||
major == 4 && minor >= 2``; ``__unpack_force_plate_description``, ``__unpack_device_description``,
``__unpack_camera_description``, ``__unpack_asset_description``, ``__unpack_marker_description``), and
[natnet-sdk, ``NatNetTypes.h``: ``MAX_NAMELENGTH`` 256).

Checks are those of frames (:class:`jugglelib.tracking.wire.Reader`): bounds, counts, NUL terminators, and
in 4.1 each description's declared size must equal what its contents take; every byte must be accounted
for. A 4.1 description of an unknown type is kept whole as :class:`UnknownDescription` (its size says how
far to skip), so a newer Motive's new kinds do not hide the rest; before 4.1 an unknown type has no size
to skip by and is an error.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from jugglelib.tracking import wire
from jugglelib.tracking.wire import I32, QUAT, VEC3, NatNetError, Reader

__all__ = [
    "NAT_MODELDEF",
    "AssetDescription",
    "CameraDescription",
    "DeviceDescription",
    "ForcePlateDescription",
    "MarkerDescription",
    "MarkerSetDescription",
    "ModelDefinitions",
    "RigidBodyDescription",
    "RigidBodyMarker",
    "SkeletonDescription",
    "UnknownDescription",
    "encode_model_definitions",
    "parse_model_definitions",
]

NAT_MODELDEF = 5
MARKER_SET, RIGID_BODY, SKELETON, FORCE_PLATE, DEVICE, CAMERA, ASSET = range(7)
_CALIBRATION = struct.Struct("<144f")
_CORNERS = struct.Struct("<12f")
_MARKER_TAIL = struct.Struct("<i3ffH")  # marker description after its name: id, position, size, params

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)


class MarkerSetDescription(NamedTuple):
    name: str
    marker_names: tuple[str, ...] = ()


class RigidBodyMarker(NamedTuple):
    """A marker of a rigid body: ``offset`` (m, body frame), ``active_label`` (0: passive), ``name``."""

    offset: Vec3
    active_label: int = 0
    name: str = ""


class RigidBodyDescription(NamedTuple):
    """A rigid body (or a skeleton's bone, an asset's body): ``parent_id`` -1 for none, ``offset`` (m),
    ``rotation_offset`` (qx, qy, qz, qw) from the parent (NatNet 4.2+; the identity before)."""

    name: str
    id: int
    parent_id: int = -1
    offset: Vec3 = (0.0, 0.0, 0.0)
    markers: tuple[RigidBodyMarker, ...] = ()
    rotation_offset: Quat = IDENTITY


class SkeletonDescription(NamedTuple):
    name: str
    id: int
    bones: tuple[RigidBodyDescription, ...] = ()


class ForcePlateDescription(NamedTuple):
    """``calibration`` 144 floats (12 x 12, row-major), ``corners`` 12 floats (4 x 3, m)."""

    id: int
    serial: str
    width: float = 0.0
    length: float = 0.0
    origin: Vec3 = (0.0, 0.0, 0.0)
    calibration: tuple[float, ...] = (0.0,) * 144
    corners: tuple[float, ...] = (0.0,) * 12
    plate_type: int = 0
    channel_data_type: int = 0
    channel_names: tuple[str, ...] = ()


class DeviceDescription(NamedTuple):
    id: int
    name: str
    serial: str = ""
    device_type: int = 0
    channel_data_type: int = 0
    channel_names: tuple[str, ...] = ()


class CameraDescription(NamedTuple):
    name: str
    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


class MarkerDescription(NamedTuple):
    """A marker of an asset: ``position`` (m), ``size`` (m), ``params`` flags."""

    name: str
    id: int
    position: Vec3 = (0.0, 0.0, 0.0)
    size: float = 0.0
    params: int = 0


class AssetDescription(NamedTuple):
    name: str
    asset_type: int
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...] = ()
    markers: tuple[MarkerDescription, ...] = ()


class UnknownDescription(NamedTuple):
    """A NatNet 4.1+ description of a type this module does not know, kept as its raw bytes."""

    type: int
    data: bytes


_TYPES = {
    MarkerSetDescription: MARKER_SET,
    RigidBodyDescription: RIGID_BODY,
    SkeletonDescription: SKELETON,
    ForcePlateDescription: FORCE_PLATE,
    DeviceDescription: DEVICE,
    CameraDescription: CAMERA,
    AssetDescription: ASSET,
}


class ModelDefinitions(NamedTuple):
    """The data descriptions of a NAT_MODELDEF message, in the order the server sent them."""

    descriptions: tuple = ()

    def of(self, kind: type) -> tuple:
        """The descriptions of one kind, e.g. ``defs.of(RigidBodyDescription)``."""
        return tuple(d for d in self.descriptions if type(d) is kind)

    @property
    def marker_sets(self) -> tuple[MarkerSetDescription, ...]:
        return self.of(MarkerSetDescription)

    @property
    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        return self.of(RigidBodyDescription)

    @property
    def skeletons(self) -> tuple[SkeletonDescription, ...]:
        return self.of(SkeletonDescription)

    @property
    def assets(self) -> tuple[AssetDescription, ...]:
        return self.of(AssetDescription)

    def as_streamed(self, version) -> ModelDefinitions:
        """These descriptions as a server streaming NatNet ``version`` can send them: what the version's
        layout has no field for is left out (marker names before 4.0, rotation offsets before 4.2), as
        Motive leaves it out of an older bitstream. Descriptions of unknown type need 4.1's byte sizes and
        are left out before 4.1."""
        layout = wire.layout(version)
        if layout.marker_names and layout.rotation_offsets:
            return self
        return ModelDefinitions(
            tuple(
                _as_streamed(d, layout)
                for d in self.descriptions
                if layout.v41 or not isinstance(d, UnknownDescription)
            )
        )

    def names(self) -> dict[str, list[str]]:
        """The named descriptions by kind (for messages: what the server has)."""
        out: dict[str, list[str]] = {}
        for d in self.descriptions:
            if hasattr(d, "name"):
                out.setdefault(type(d).__name__.removesuffix("Description"), []).append(d.name)
        return out


def _body_as_streamed(d: RigidBodyDescription, layout) -> RigidBodyDescription:
    if not layout.marker_names:
        d = d._replace(markers=tuple(m._replace(name="") for m in d.markers))
    return d if layout.rotation_offsets else d._replace(rotation_offset=IDENTITY)


def _as_streamed(d, layout):
    if isinstance(d, RigidBodyDescription):
        return _body_as_streamed(d, layout)
    if isinstance(d, SkeletonDescription):
        return d._replace(bones=tuple(_body_as_streamed(b, layout) for b in d.bones))
    if isinstance(d, AssetDescription):
        return d._replace(rigid_bodies=tuple(_body_as_streamed(b, layout) for b in d.rigid_bodies))
    return d


# ------------------------------------------------------------------------------------------------ parsing


def _names(r: Reader, name: str) -> tuple[str, ...]:
    n = r.count(f"{name}.count", 1)
    return tuple(r.name(f"{name}[{i}]") for i in range(n))


def _vec3(r: Reader, name: str) -> Vec3:
    return r.unpack(VEC3, name)


def _marker_set(r: Reader, layout, name: str) -> MarkerSetDescription:
    return MarkerSetDescription(r.name(f"{name}.name"), _names(r, f"{name}.marker_names"))


def _rigid_body(r: Reader, layout, name: str) -> RigidBodyDescription:
    body_name = r.name(f"{name}.name")
    rid, parent = r.unpack(struct.Struct("<ii"), f"{name}.id")
    offset = _vec3(r, f"{name}.offset")
    rotation = r.unpack(QUAT, f"{name}.rotation_offset") if layout.rotation_offsets else IDENTITY
    n = r.count(f"{name}.markers.count", 16 + (1 if layout.marker_names else 0))
    offsets = tuple(r.records(VEC3, n, f"{name}.markers.offsets"))
    labels = tuple(v for (v,) in r.records(I32, n, f"{name}.markers.active_labels"))
    names = tuple(r.name(f"{name}.markers[{i}].name") for i in range(n)) if layout.marker_names else ("",) * n
    markers = tuple(RigidBodyMarker(*m) for m in zip(offsets, labels, names, strict=True))
    return RigidBodyDescription(body_name, rid, parent, offset, markers, rotation)


_RB_MIN_BYTES = 1 + 4 + 4 + 12 + 4  # (a 4.2 body has 16 more: this bound holds for every version)


def _rigid_bodies(r: Reader, layout, name: str) -> tuple[RigidBodyDescription, ...]:
    n = r.count(f"{name}.count", _RB_MIN_BYTES)
    return tuple(_rigid_body(r, layout, f"{name}[{i}]") for i in range(n))


def _skeleton(r: Reader, layout, name: str) -> SkeletonDescription:
    skeleton_name = r.name(f"{name}.name")
    sid = r.i32(f"{name}.id")
    return SkeletonDescription(skeleton_name, sid, _rigid_bodies(r, layout, f"{name}.bones"))


def _force_plate(r: Reader, layout, name: str) -> ForcePlateDescription:
    pid = r.i32(f"{name}.id")
    serial = r.name(f"{name}.serial")
    width, length = r.floats(2, f"{name}.dimensions")
    origin = _vec3(r, f"{name}.origin")
    calibration = r.unpack(_CALIBRATION, f"{name}.calibration")
    corners = r.unpack(_CORNERS, f"{name}.corners")
    plate_type, data_type = r.unpack(struct.Struct("<ii"), f"{name}.plate_type")
    channels = _names(r, f"{name}.channel_names")
    return ForcePlateDescription(
        pid, serial, width, length, origin, calibration, corners, plate_type, data_type, channels
    )


def _device(r: Reader, layout, name: str) -> DeviceDescription:
    did = r.i32(f"{name}.id")
    device_name = r.name(f"{name}.name")
    serial = r.name(f"{name}.serial")
    device_type, data_type = r.unpack(struct.Struct("<ii"), f"{name}.device_type")
    return DeviceDescription(
        did, device_name, serial, device_type, data_type, _names(r, f"{name}.channel_names")
    )


def _camera(r: Reader, layout, name: str) -> CameraDescription:
    camera_name = r.name(f"{name}.name")
    return CameraDescription(camera_name, _vec3(r, f"{name}.position"), r.unpack(QUAT, f"{name}.orientation"))


def _asset(r: Reader, layout, name: str) -> AssetDescription:
    asset_name = r.name(f"{name}.name")
    asset_type, aid = r.unpack(struct.Struct("<ii"), f"{name}.type")
    bodies = _rigid_bodies(r, layout, f"{name}.rigid_bodies")
    n = r.count(f"{name}.markers.count", 1 + _MARKER_TAIL.size)
    markers = []
    for i in range(n):
        marker_name = r.name(f"{name}.markers[{i}].name")
        mid, x, y, z, size, params = r.unpack(_MARKER_TAIL, f"{name}.markers[{i}]")
        markers.append(MarkerDescription(marker_name, mid, (x, y, z), size, params))
    return AssetDescription(asset_name, asset_type, aid, bodies, tuple(markers))


_PARSERS = {
    MARKER_SET: _marker_set,
    RIGID_BODY: _rigid_body,
    SKELETON: _skeleton,
    FORCE_PLATE: _force_plate,
    DEVICE: _device,
    CAMERA: _camera,
    ASSET: _asset,
}


def _rest(r: Reader, name: str) -> bytes:
    start = r.take(r.left(), name)
    return bytes(r.buf[start : r.pos])


def _description(r: Reader, layout, i: int):
    name = f"descriptions[{i}]"
    type_at = r.pos
    kind = r.i32(f"{name}.type")
    parse = _PARSERS.get(kind)
    if layout.v41:
        if parse is None:
            return UnknownDescription(kind, r.sized(name, _rest, r, name))
        return r.sized(name, parse, r, layout, name)
    if parse is None:
        raise NatNetError(f"{name}.type", type_at, f"is {kind}, not a known description type (0 to 6)")
    return parse(r, layout, name)


def parse_model_definitions(data: bytes | bytearray | memoryview, version) -> ModelDefinitions:
    """Parse one NAT_MODELDEF datagram (header included) laid out as NatNet ``version``.

    NatNetError for anything that is not exactly one well-formed message (see the module docstring).
    """
    layout = wire.layout(version)
    buf = wire.as_buffer(data)
    mid = wire.message_id(buf)
    if mid != NAT_MODELDEF:
        raise NatNetError("header.message_id", 0, f"is {mid}, not {NAT_MODELDEF} (model definitions)")
    r = Reader(buf)
    n = r.count("descriptions.count", 8 if layout.v41 else 4 + 5)  # type [+ size] + the smallest body
    descriptions = tuple(_description(r, layout, i) for i in range(n))
    r.finish("model definitions")
    return ModelDefinitions(descriptions)


# ----------------------------------------------------------------------------------------------- encoding


def _enc_names(names, name: str) -> bytes:
    names = tuple(names)
    return wire.count(len(names), f"{name}.count") + b"".join(
        wire.name_bytes(t, f"{name}[{i}]") for i, t in enumerate(names)
    )


def _enc_rigid_body(d: RigidBodyDescription, layout, name: str) -> bytes:
    markers = tuple(d.markers)
    out = [
        wire.name_bytes(d.name, f"{name}.name"),
        wire.pack("<ii", f"{name}.id", d.id, d.parent_id),
        wire.pack(VEC3, f"{name}.offset", *d.offset),
    ]
    if layout.rotation_offsets:
        out.append(wire.pack(QUAT, f"{name}.rotation_offset", *d.rotation_offset))
    elif tuple(d.rotation_offset) != IDENTITY:
        raise NatNetError(
            f"{name}.rotation_offset",
            None,
            f"{tuple(d.rotation_offset)}: NatNet {layout.version[0]}.{layout.version[1]} has no rotation "
            "offsets (4.2+); ModelDefinitions.as_streamed leaves them out",
        )
    out.append(wire.count(len(markers), f"{name}.markers.count"))
    out += [wire.pack(VEC3, f"{name}.markers[{i}].offset", *m.offset) for i, m in enumerate(markers)]
    out += [
        wire.pack(I32, f"{name}.markers[{i}].active_label", m.active_label) for i, m in enumerate(markers)
    ]
    if layout.marker_names:
        out += [wire.name_bytes(m.name, f"{name}.markers[{i}].name") for i, m in enumerate(markers)]
    elif any(m.name for m in markers):
        raise NatNetError(
            f"{name}.markers",
            None,
            f"NatNet {layout.version[0]}.{layout.version[1]} has no marker names (4.0+); "
            "ModelDefinitions.as_streamed leaves them out",
        )
    return b"".join(out)


def _enc_rigid_bodies(bodies, layout, name: str) -> bytes:
    bodies = tuple(bodies)
    return wire.count(len(bodies), f"{name}.count") + b"".join(
        _enc_rigid_body(b, layout, f"{name}[{i}]") for i, b in enumerate(bodies)
    )


def _encode(d, layout, name: str) -> bytes:
    if isinstance(d, MarkerSetDescription):
        return wire.name_bytes(d.name, f"{name}.name") + _enc_names(d.marker_names, f"{name}.marker_names")
    if isinstance(d, RigidBodyDescription):
        return _enc_rigid_body(d, layout, name)
    if isinstance(d, SkeletonDescription):
        head = wire.name_bytes(d.name, f"{name}.name") + wire.pack(I32, f"{name}.id", d.id)
        return head + _enc_rigid_bodies(d.bones, layout, f"{name}.bones")
    if isinstance(d, ForcePlateDescription):
        return b"".join(
            [
                wire.pack(I32, f"{name}.id", d.id),
                wire.name_bytes(d.serial, f"{name}.serial"),
                wire.pack("<2f", f"{name}.dimensions", d.width, d.length),
                wire.pack(VEC3, f"{name}.origin", *d.origin),
                wire.pack(_CALIBRATION, f"{name}.calibration", *d.calibration),
                wire.pack(_CORNERS, f"{name}.corners", *d.corners),
                wire.pack("<ii", f"{name}.plate_type", d.plate_type, d.channel_data_type),
                _enc_names(d.channel_names, f"{name}.channel_names"),
            ]
        )
    if isinstance(d, DeviceDescription):
        return b"".join(
            [
                wire.pack(I32, f"{name}.id", d.id),
                wire.name_bytes(d.name, f"{name}.name"),
                wire.name_bytes(d.serial, f"{name}.serial"),
                wire.pack("<ii", f"{name}.device_type", d.device_type, d.channel_data_type),
                _enc_names(d.channel_names, f"{name}.channel_names"),
            ]
        )
    if isinstance(d, CameraDescription):
        return (
            wire.name_bytes(d.name, f"{name}.name")
            + wire.pack(VEC3, f"{name}.position", *d.position)
            + wire.pack(QUAT, f"{name}.orientation", *d.orientation)
        )
    if isinstance(d, AssetDescription):
        markers = tuple(d.markers)
        out = [
            wire.name_bytes(d.name, f"{name}.name"),
            wire.pack("<ii", f"{name}.type", d.asset_type, d.id),
            _enc_rigid_bodies(d.rigid_bodies, layout, f"{name}.rigid_bodies"),
            wire.count(len(markers), f"{name}.markers.count"),
        ]
        for i, m in enumerate(markers):
            out.append(wire.name_bytes(m.name, f"{name}.markers[{i}].name"))
            out.append(wire.pack(_MARKER_TAIL, f"{name}.markers[{i}]", m.id, *m.position, m.size, m.params))
        return b"".join(out)
    if isinstance(d, UnknownDescription):
        if not layout.v41:
            raise NatNetError(name, None, "a description of unknown type needs NatNet 4.1+ (its byte size)")
        return bytes(d.data)
    raise NatNetError(name, None, f"{type(d).__name__} is not a data description")


def encode_model_definitions(definitions: ModelDefinitions, version) -> bytes:
    """The NAT_MODELDEF datagram (header included) carrying ``definitions`` laid out as NatNet ``version``.

    The inverse of :func:`parse_model_definitions` for float32 values. NatNetError for values out of their
    wire range, names too long, marker names before 4.0, or a message over the u16 payload size.
    """
    layout = wire.layout(version)
    items = tuple(definitions.descriptions)
    parts = [wire.count(len(items), "descriptions.count")]
    for i, d in enumerate(items):
        name = f"descriptions[{i}]"
        kind = d.type if isinstance(d, UnknownDescription) else _TYPES.get(type(d))
        body = _encode(d, layout, name)
        parts.append(wire.pack(I32, f"{name}.type", kind) + (wire.sized(body) if layout.v41 else body))
    return wire.packet(NAT_MODELDEF, b"".join(parts))
