"""NatNet frame-of-data parser and encoder: golden packets, malformed packets, fuzzing, round trips.

The golden packets come from ``hand_packet`` below, an encoder written field by field with ``struct.pack``
from the documented layout (NatNet SDK PacketClient.cpp / NatNetClient.py), independent of
``jugglelib.tracking.natnet``; one more packet is spelled out byte by byte as a hex literal.
``HYPOTHESIS_PROFILE=soak`` runs every fuzz test with at least 10,000 examples.
"""

import contextlib
import dataclasses
import io
import struct
import warnings

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jugglelib.tracking import natnet, wire
from jugglelib.tracking.natnet import (
    AnalogData,
    Asset,
    Frame,
    LabeledMarker,
    MarkerSet,
    NatNetError,
    RigidBody,
    Skeleton,
    encode_frame,
    parse_frame,
)
from jugglelib.tracking.wire import NatNetVersionWarning

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]
FUZZ = settings(max_examples=max(300, settings().max_examples), suppress_health_check=[HealthCheck.too_slow])


def f32(x: float) -> float:
    """x rounded to float32, as the wire carries it."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


# ----------------------------------------------------------------------------- independent hand encoder


def pk(fmt: str, *values) -> bytes:
    return struct.pack("<" + fmt, *values)


def hand_section(version, count: int, body: bytes) -> bytes:
    """i32 count, then (4.1 only) i32 byte size of the body, then the body."""
    return pk("i", count) + (pk("i", len(body)) if version >= (4, 1) else b"") + body


def hand_rigid_body(rb) -> bytes:
    rid, pos, quat, error, params = rb
    return pk("i", rid) + pk("fff", *pos) + pk("ffff", *quat) + pk("f", error) + pk("h", params)


def hand_marker(m) -> bytes:
    mid, pos, size, params, residual = m
    return pk("i", mid) + pk("fff", *pos) + pk("f", size) + pk("h", params) + pk("f", residual)


def hand_analog(items) -> bytes:
    out = b""
    for did, channels in items:
        out += pk("i", did) + pk("i", len(channels))
        for samples in channels:
            out += pk("i", len(samples)) + b"".join(pk("f", s) for s in samples)
    return out


def hand_packet(spec: dict, version) -> bytes:
    v = tuple(version)
    body = pk("i", spec["frame"])
    sets = b""
    for name, markers in spec["marker_sets"]:
        sets += name.encode() + b"\0" + pk("i", len(markers)) + b"".join(pk("fff", *m) for m in markers)
    body += hand_section(v, len(spec["marker_sets"]), sets)
    body += hand_section(v, len(spec["legacy"]), b"".join(pk("fff", *m) for m in spec["legacy"]))
    body += hand_section(v, len(spec["rigid_bodies"]), b"".join(map(hand_rigid_body, spec["rigid_bodies"])))
    skeletons = b""
    for sid, bones in spec["skeletons"]:
        skeletons += pk("i", sid) + pk("i", len(bones)) + b"".join(map(hand_rigid_body, bones))
    body += hand_section(v, len(spec["skeletons"]), skeletons)
    if v >= (4, 1):
        assets = b""
        for aid, bodies, markers in spec["assets"]:
            assets += pk("i", aid) + pk("i", len(bodies)) + b"".join(map(hand_rigid_body, bodies))
            assets += pk("i", len(markers)) + b"".join(map(hand_marker, markers))
        body += hand_section(v, len(spec["assets"]), assets)
    body += hand_section(v, len(spec["labeled"]), b"".join(map(hand_marker, spec["labeled"])))
    body += hand_section(v, len(spec["force_plates"]), hand_analog(spec["force_plates"]))
    body += hand_section(v, len(spec["devices"]), hand_analog(spec["devices"]))
    body += pk("I", spec["timecode"]) + pk("I", spec["timecode_sub"]) + pk("d", spec["timestamp"])
    body += pk("Q", spec["mid_exposure"]) + pk("Q", spec["received"]) + pk("Q", spec["transmit"])
    if v >= (4, 1):
        body += pk("I", spec["precision_secs"]) + pk("I", spec["precision_frac"])
    body += pk("h", spec["params"]) + pk("i", 0)  # frame params, end-of-data tag
    return pk("H", 7) + pk("H", len(body)) + body


SPEC = {
    "frame": 424242,
    "marker_sets": [("ball_set", [(0.1, 0.2, 0.3), (1.0, -2.0, 3.5)]), ("all", [])],
    "legacy": [(0.5, 0.25, 1.5), (-0.125, 2.0, 0.7)],
    "rigid_bodies": [
        (7, (1.1, 2.2, 3.3), (0.0, 0.0, 0.6, 0.8), 0.001, 1),
        (8, (-1.0, -2.0, -3.0), (0.1, 0.2, 0.3, 0.9), 0.0, 0),
    ],
    "skeletons": [(3, [(65537, (0.5, 0.5, 0.5), (0.0, 0.0, 0.0, 1.0), 0.002, 1)]), (4, [])],
    "assets": [
        (
            11,
            [(21, (1.0, 1.0, 1.0), (0.0, 1.0, 0.0, 0.0), 0.003, 1)],
            [(31, (2.0, 2.0, 2.0), 0.014, 0x0A, 0.0005)],
        )
    ],
    "labeled": [
        ((1 << 16) | 2, (0.9, 1.1, 1.3), 0.075, 0x12, 0.0002),
        (50001, (0.88, -0.1, 2.7), 0.075, 0x10, 0.0),
        (50002, (0.0, 0.0, 0.04), 0.01, 0x01, 0.0),
    ],
    "force_plates": [(1, [[1.0, 2.0, 3.0], [4.0]])],
    "devices": [(5, [[0.5], []]), (6, [])],
    "timecode": 0x01020304,
    "timecode_sub": 7,
    "timestamp": 12.345678,
    "mid_exposure": 1_234_567_890_123,
    "received": 1_234_567_890_456,
    "transmit": 2**64 - 1,
    "precision_secs": 1_700_000_000,
    "precision_frac": 0xDEADBEEF,
    "params": 0x0003,
}


def expected_rigid_body(rb):
    rid, pos, quat, error, params = rb
    return rid, tuple(map(f32, pos)), tuple(map(f32, quat)), f32(error), params


def check_spec(frame: Frame, spec: dict, version) -> None:
    """Every field of the parsed frame against the spec (floats as float32)."""
    v = tuple(version)
    assert frame.frame_number == spec["frame"]
    assert frame.version == v
    assert [(s.name, s.positions) for s in frame.marker_sets] == [
        (name, tuple(tuple(map(f32, m)) for m in ms)) for name, ms in spec["marker_sets"]
    ]
    assert frame.unlabeled_markers == tuple(tuple(map(f32, m)) for m in spec["legacy"])
    assert [tuple(b) for b in frame.rigid_bodies] == [expected_rigid_body(b) for b in spec["rigid_bodies"]]
    assert [b.tracking_valid for b in frame.rigid_bodies] == [bool(b[4] & 1) for b in spec["rigid_bodies"]]
    assert [(s.id, [tuple(b) for b in s.rigid_bodies]) for s in frame.skeletons] == [
        (sid, [expected_rigid_body(b) for b in bones]) for sid, bones in spec["skeletons"]
    ]
    if v >= (4, 1):
        assert len(frame.assets) == len(spec["assets"])
        for asset, (aid, bodies, markers) in zip(frame.assets, spec["assets"], strict=True):
            assert asset.id == aid
            assert [tuple(b) for b in asset.rigid_bodies] == [expected_rigid_body(b) for b in bodies]
            assert [tuple(m) for m in asset.markers] == [
                (i, tuple(map(f32, p)), f32(s), fl, f32(r)) for i, p, s, fl, r in markers
            ]
    else:
        assert frame.assets == ()
    assert len(frame.labeled_markers) == len(spec["labeled"])
    for m, (mid, pos, size, params, residual) in zip(frame.labeled_markers, spec["labeled"], strict=True):
        assert (m.id, m.position, m.size, m.params, m.residual) == (
            mid,
            tuple(map(f32, pos)),
            f32(size),
            params,
            f32(residual),
        )
        assert (m.model_id, m.member_id) == (mid >> 16, mid & 0xFFFF)
        assert m.occluded == bool(params & 1) and m.unlabeled == bool(params & 0x10)
    for got, want in ((frame.force_plates, spec["force_plates"]), (frame.devices, spec["devices"])):
        assert [(d.id, d.channels) for d in got] == [
            (did, tuple(tuple(map(f32, ch)) for ch in channels)) for did, channels in want
        ]
    assert (frame.timecode, frame.timecode_sub) == (spec["timecode"], spec["timecode_sub"])
    assert frame.timestamp == spec["timestamp"]  # f64 on the wire: exact
    assert (frame.camera_mid_exposure, frame.camera_data_received, frame.transmit) == (
        spec["mid_exposure"],
        spec["received"],
        spec["transmit"],
    )
    if v >= (4, 1):
        assert (frame.precision_timestamp_secs, frame.precision_timestamp_frac) == (
            spec["precision_secs"],
            spec["precision_frac"],
        )
    else:
        assert (frame.precision_timestamp_secs, frame.precision_timestamp_frac) == (0, 0)
    assert frame.params == spec["params"]
    assert frame.is_recording and frame.tracked_models_changed


# ---------------------------------------------------------------------------------------- golden packets


@pytest.mark.parametrize("version", VERSIONS)
def test_golden_packet_every_field(version):
    packet = hand_packet(SPEC, version)
    check_spec(parse_frame(packet, version), SPEC, version)


@pytest.mark.parametrize("version", VERSIONS)
def test_package_encoder_matches_hand_encoder_byte_for_byte(version):
    packet = hand_packet(SPEC, version)
    assert encode_frame(parse_frame(packet, version), version) == packet


def test_hand_packet_sizes_follow_the_version_table():
    """4.1 adds a byte count to each of the 8 sections, the asset section and the 8-byte precision stamp."""
    empty = {
        **SPEC,
        **{k: [] for k in ("marker_sets", "legacy", "rigid_bodies", "skeletons", "assets", "labeled")},
    }
    empty.update(force_plates=[], devices=[])
    sizes = {v: len(hand_packet(empty, v)) for v in VERSIONS}
    base = 4 + 4 + 7 * 4 + (4 + 4 + 8 + 24 + 2 + 4)  # header, frame number, 7 counts, suffix + tag
    assert sizes[(3, 0)] == sizes[(3, 1)] == sizes[(4, 0)] == base
    assert sizes[(4, 1)] == base + 7 * 4 + 8 + 8  # 7 byte counts, asset count + size, precision stamp
    for v in VERSIONS:
        frame = parse_frame(hand_packet(empty, v), v)
        assert frame.labeled_markers == frame.rigid_bodies == frame.assets == ()


# A NatNet 4.1 frame written out byte by byte (little-endian), independent of any encoder.
HEX_41 = """
07 00 c6 00
d2 04 00 00
00 00 00 00  00 00 00 00
01 00 00 00  0c 00 00 00  00 00 80 3f  00 00 00 40  00 00 00 3f
01 00 00 00  26 00 00 00
   05 00 00 00  00 00 80 3e  00 00 80 bf  00 00 c0 3f
   00 00 00 00  00 00 00 00  00 00 00 00  00 00 80 3f
   00 00 00 00  01 00
00 00 00 00  00 00 00 00
00 00 00 00  00 00 00 00
01 00 00 00  1a 00 00 00
   02 00 01 00  00 00 40 40  00 00 40 3f  00 00 00 40  00 00 00 3f  11 00  00 00 80 3e
00 00 00 00  00 00 00 00
00 00 00 00  00 00 00 00
44 33 22 11  05 00 00 00  00 00 00 00 00 00 f8 3f
e8 03 00 00 00 00 00 00  e9 03 00 00 00 00 00 00  ea 03 00 00 00 00 00 00
3c 00 00 00  00 00 00 80
02 00
00 00 00 00
"""
# header: id 7, 198 payload bytes | frame 1234 | marker sets: 0 (size 0) | legacy: 1 (12 bytes) at
# (1, 2, 0.5) | rigid bodies: 1 (38 bytes): id 5 at (0.25, -1, 1.5), q = (0, 0, 0, 1), error 0, valid |
# skeletons 0 | assets 0 | labeled: 1 (26 bytes): id 0x00010002 at (3, 0.75, 2), size 0.5, params 0x11,
# residual 0.25 | force plates 0 | devices 0 | timecode 0x11223344, sub 5, timestamp 1.5 |
# stamps 1000, 1001, 1002 | precision 60 s + 0x80000000 | params 0x0002 | end-of-data 0


def test_hex_fixture_4_1_every_field():
    packet = bytes.fromhex(HEX_41)
    assert len(packet) == 4 + 198
    frame = parse_frame(packet, (4, 1))
    assert frame.frame_number == 1234
    assert frame.marker_sets == () and frame.skeletons == () and frame.assets == ()
    assert frame.unlabeled_markers == ((1.0, 2.0, 0.5),)
    (rb,) = frame.rigid_bodies
    assert (rb.id, rb.position, rb.orientation, rb.mean_error, rb.tracking_valid) == (
        5,
        (0.25, -1.0, 1.5),
        (0.0, 0.0, 0.0, 1.0),
        0.0,
        True,
    )
    (m,) = frame.labeled_markers
    assert (m.id, m.model_id, m.member_id) == (0x00010002, 1, 2)
    assert (m.position, m.size, m.params, m.residual) == ((3.0, 0.75, 2.0), 0.5, 0x11, 0.25)
    assert m.occluded and m.unlabeled
    assert frame.force_plates == () and frame.devices == ()
    assert (frame.timecode, frame.timecode_sub, frame.timestamp) == (0x11223344, 5, 1.5)
    assert (frame.camera_mid_exposure, frame.camera_data_received, frame.transmit) == (1000, 1001, 1002)
    assert (frame.precision_timestamp_secs, frame.precision_timestamp_frac) == (60, 0x80000000)
    assert frame.params == 2 and not frame.is_recording and frame.tracked_models_changed
    assert encode_frame(frame, (4, 1)) == packet


def test_hex_fixture_matches_hand_encoder():
    spec = {
        **{k: [] for k in ("marker_sets", "skeletons", "assets", "force_plates", "devices")},
        "frame": 1234,
        "legacy": [(1.0, 2.0, 0.5)],
        "rigid_bodies": [(5, (0.25, -1.0, 1.5), (0.0, 0.0, 0.0, 1.0), 0.0, 1)],
        "labeled": [(0x00010002, (3.0, 0.75, 2.0), 0.5, 0x11, 0.25)],
        "timecode": 0x11223344,
        "timecode_sub": 5,
        "timestamp": 1.5,
        "mid_exposure": 1000,
        "received": 1001,
        "transmit": 1002,
        "precision_secs": 60,
        "precision_frac": 0x80000000,
        "params": 2,
    }
    assert hand_packet(spec, (4, 1)) == bytes.fromhex(HEX_41)


def test_precision_timestamp_shifts_the_params_in_4_1_only():
    """The same frame in 4.0 and 4.1: the params sit 8 bytes later in 4.1, and reading one layout as the
    other is refused, never misread (the bug of clients that read the 4.1 stamp for 4.0 too)."""
    spec = {**SPEC, "assets": [], "params": 0x0001}
    p40, p41 = hand_packet(spec, (4, 0)), hand_packet(spec, (4, 1))
    assert struct.unpack_from("<h", p40, len(p40) - 6)[0] == 1
    assert struct.unpack_from("<h", p41, len(p41) - 6)[0] == 1
    assert parse_frame(p40, (4, 0)).params == parse_frame(p41, (4, 1)).params == 1
    for packet, wrong in ((p40, (4, 1)), (p41, (4, 0)), (p41, (3, 0))):
        with pytest.raises(NatNetError):
            parse_frame(packet, wrong)


@pytest.mark.parametrize("newer", [(4, 3), (4, 4), (5, 0), (4, 3, 0, 0)])
def test_streams_newer_than_4_2_are_read_with_the_4_1_frame_layout_and_warned_once(newer, monkeypatch):
    """The SDK's rule: ``major == 4 && minor > 0 || major > 4`` reads the 4.1 frame layout (4.2 changed
    data descriptions only). A hand-made 4.1 packet parses identically as 4.3, 4.4 and 5.0; the warning
    comes once per version, and 3.x/4.0/4.1/4.2 (checked versions) never warn."""
    monkeypatch.setattr(wire, "_WARNED", set())
    packet = hand_packet(SPEC, (4, 1))
    with pytest.warns(NatNetVersionWarning, match=f"{newer[0]}.{newer[1]} is newer"):
        frame = parse_frame(packet, newer)
    check_spec(frame, SPEC, newer[:2])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert parse_frame(packet, newer) == frame  # once only
        assert encode_frame(frame, newer) == packet
        for version in VERSIONS:
            parse_frame(hand_packet(SPEC, version), version)


def test_official_client_reads_jugglelib_frames():
    """OptiTrack's Python client (natnetsdk 4.1.1) unpacks encode_frame's output field by field for the
    versions it reads correctly (3.0, 3.1, 4.1: its 4.0 reading is the precision-stamp bug)."""
    peer = pytest.importorskip("natnetsdk.NatNetClient").NatNetClient()
    for version in [(3, 0), (3, 1), (4, 1)]:
        frame = parse_frame(hand_packet(SPEC, version), version)
        packet = encode_frame(frame, version)
        with contextlib.redirect_stdout(io.StringIO()):
            used, data = peer._NatNetClient__unpack_mocap_data(packet[4:], len(packet) - 4, *version)
        assert used == len(packet) - 4 - 4  # all but the end-of-data tag, which it does not read
        assert data.prefix_data.frame_number == frame.frame_number
        assert [m.model_name.decode() for m in data.marker_set_data.marker_data_list] == [
            s.name for s in frame.marker_sets
        ]
        assert [(b.id_num, b.pos, b.rot, b.tracking_valid) for b in data.rigid_body_data.rigid_body_list] == [
            (b.id, b.position, b.orientation, b.tracking_valid) for b in frame.rigid_bodies
        ]
        assert [(m.id_num, m.pos, m.param) for m in data.labeled_marker_data.labeled_marker_list] == [
            (m.id, m.position, m.params) for m in frame.labeled_markers
        ]
        assert data.suffix_data.timestamp == frame.timestamp
        assert data.suffix_data.param == frame.params


def test_frame_is_immutable():
    frame = parse_frame(hand_packet(SPEC, (4, 1)), (4, 1))
    with pytest.raises(dataclasses.FrozenInstanceError):
        frame.frame_number = 1
    assert isinstance(frame.labeled_markers, tuple) and isinstance(frame.labeled_markers[0].position, tuple)
    built = Frame(frame_number=1, labeled_markers=[LabeledMarker(1, (0.0, 0.0, 1.0))])
    assert isinstance(built.labeled_markers, tuple)


# --------------------------------------------------------------------------------------- malformed input


@pytest.mark.parametrize("version", VERSIONS)
def test_every_truncation_is_a_clear_error(version):
    packet = hand_packet(SPEC, version)
    for n in range(len(packet)):
        with pytest.raises(NatNetError) as info:
            parse_frame(packet[:n], version)
        assert info.value.offset is not None and info.value.offset <= n
        assert info.value.field in str(info.value)


def test_oversized_and_trailing_bytes():
    packet = hand_packet(SPEC, (4, 1))
    with pytest.raises(NatNetError, match="trailing"):
        parse_frame(packet + b"\0", (4, 1))
    with pytest.raises(NatNetError, match="exceeds the maximum"):
        parse_frame(packet + bytes(natnet.MAX_PACKET_BYTES), (4, 1))


def test_wrong_message_id_and_tiny_packets():
    with pytest.raises(NatNetError, match="message_id.*is 5"):
        parse_frame(pk("HH", 5, 0), (4, 1))
    for data in (b"", b"\x07", b"\x07\x00\x00"):
        with pytest.raises(NatNetError, match="header"):
            parse_frame(data, (4, 1))


def offset_of_labeled_count(version) -> int:
    """Byte offset of the labeled-marker count in hand_packet(SPEC, version): the packet up to there."""
    spec = {**SPEC, "labeled": [], "force_plates": [], "devices": []}
    tail = 4 + (4 if version >= (4, 1) else 0)  # count [+ size] of the empty labeled section
    tail += 2 * (4 + (4 if version >= (4, 1) else 0))  # empty force plates and devices
    tail += 4 + 4 + 8 + 24 + (8 if version >= (4, 1) else 0) + 2 + 4
    return len(hand_packet(spec, version)) - tail


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("count", [-1, -(2**31), 2**31 - 1, natnet.MAX_ITEMS + 1, 4])
def test_impossible_counts_name_field_offset_and_limit(version, count):
    packet = bytearray(hand_packet(SPEC, version))
    at = offset_of_labeled_count(version)
    assert struct.unpack_from("<i", packet, at)[0] == len(SPEC["labeled"])
    struct.pack_into("<i", packet, at, count)
    with pytest.raises(NatNetError) as info:
        parse_frame(bytes(packet), version)
    err = info.value
    if count == 4 and version >= (4, 1):  # fits the buffer, but not the section's declared size
        assert err.field.startswith("labeled_markers")
    elif count == 4:  # fits: the extra marker eats the next section's bytes, which then fail
        assert err.offset > at
    else:
        assert err.field == "labeled_markers.count" and err.offset == at
        assert str(count) in str(err)


def test_absurd_count_is_refused_before_allocating():
    """A count of 2**31 - 1 in a tiny packet fails on the count check (no list of that size is built)."""
    packet = pk("HH", 7, 8) + pk("i", 1) + pk("i", 2**31 - 1)
    with pytest.raises(
        NatNetError, match="marker_sets.count at byte 8: count 2147483647 exceeds the maximum"
    ):
        parse_frame(packet, (4, 0))
    packet = pk("HH", 7, 8) + pk("i", 1) + pk("i", 60_000) + bytes(40)
    with pytest.raises(NatNetError, match="cannot fit"):
        parse_frame(packet, (4, 0))


def test_4_1_section_size_must_match_its_contents():
    packet = bytearray(hand_packet(SPEC, (4, 1)))
    at = offset_of_labeled_count((4, 1)) + 4
    assert struct.unpack_from("<i", packet, at)[0] == 26 * len(SPEC["labeled"])
    for size in (26 * 3 - 1, 26 * 3 + 1, -5, 10**6):
        struct.pack_into("<i", packet, at, size)
        with pytest.raises(NatNetError) as info:
            parse_frame(bytes(packet), (4, 1))
        assert info.value.field.startswith("labeled_markers")


def test_bad_names_end_of_data_and_version():
    good = hand_packet(SPEC, (3, 0))
    at = good.index(b"ball_set\0")
    latin = good[:at] + b"\xe9\xfe" + good[at + 2 :]  # a name that is not UTF-8 parses and round-trips
    assert parse_frame(latin, (3, 0)).marker_sets[0].name == "\udce9\udcfell_set"
    assert encode_frame(parse_frame(latin, (3, 0)), (3, 0)) == latin
    no_nul = pk("HH", 7, 0) + pk("i", 1) + pk("i", 1) + b"x" * 300
    with pytest.raises(NatNetError, match="no NUL terminator within 256 bytes"):
        parse_frame(no_nul, (3, 0))
    bad_tag = good[:-4] + pk("i", 99)
    with pytest.raises(NatNetError, match="end_of_data.*99"):
        parse_frame(bad_tag, (3, 0))
    for version in [(2, 11), (2, 9, 0, 0), (4,), (4, 1, 0, 0, 0), (4, 256), (4, True), "4.1", None, 4.1]:
        with pytest.raises(NatNetError, match="version"):
            parse_frame(good, version)
    assert parse_frame(good, (3, 0, 0, 0)).frame_number == SPEC["frame"]
    with pytest.raises(TypeError):
        parse_frame("not bytes", (3, 0))


def test_encoder_refuses_what_the_version_cannot_carry():
    frame = parse_frame(hand_packet(SPEC, (4, 1)), (4, 1))
    with pytest.raises(NatNetError, match="assets"):
        encode_frame(frame, (4, 0))
    no_assets = dataclasses.replace(frame, assets=())
    with pytest.raises(NatNetError, match="precision"):
        encode_frame(no_assets, (3, 1))
    with pytest.raises(NatNetError, match="rigid_bodies\\[0\\]"):
        encode_frame(Frame(1, rigid_bodies=[RigidBody(2**40, (0.0, 0.0, 0.0))]), (4, 1))
    with pytest.raises(NatNetError, match="labeled_markers\\[0\\]"):
        encode_frame(Frame(1, labeled_markers=[LabeledMarker(1, (0.0, 0.0))]), (4, 1))
    with pytest.raises(NatNetError, match="u16"):
        encode_frame(
            Frame(1, labeled_markers=[LabeledMarker(i, (0.0, 0.0, 0.0)) for i in range(3000)]), (4, 1)
        )


# --------------------------------------------------------------------------------------------- fuzzing


def expect_clean(data: bytes, version) -> Frame | None:
    """Parse; the only acceptable failure is a NatNetError naming a field."""
    try:
        return parse_frame(data, version)
    except NatNetError as exc:
        assert exc.field and str(exc).startswith("NatNet ")
        return None


versions = st.sampled_from(VERSIONS)


@FUZZ
@given(data=st.binary(max_size=600), version=versions)
def test_fuzz_random_bytes(data, version):
    expect_clean(data, version)


@FUZZ
@given(body=st.binary(max_size=400), version=versions)
def test_fuzz_random_frame_bodies(body, version):
    """Random payloads behind a valid frame header: every section's parser meets garbage."""
    expect_clean(pk("HH", 7, len(body) & 0xFFFF) + body, version)


@FUZZ
@given(
    version=versions,
    edits=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=8),
    cut=st.integers(0, 10_000),
    insert=st.binary(max_size=8),
)
def test_fuzz_mutated_golden_packets(version, edits, cut, insert):
    packet = bytearray(hand_packet(SPEC, version))
    for at, value in edits:
        packet[at % len(packet)] = value
    at = cut % (len(packet) + 1)
    mutated = bytes(packet[:at]) + insert + bytes(packet[at:])
    frame = expect_clean(mutated, version)
    if frame is not None:  # whatever parses accounts for every byte and re-encodes stably
        again = encode_frame(frame, version)  # (the header's declared size and NaN payloads may differ)
        assert len(again) == len(mutated)
        assert encode_frame(parse_frame(again, version), version) == again


@FUZZ
@given(version=versions, count=st.integers(-(2**31), 2**31 - 1), field=st.integers(0, 20))
def test_fuzz_counts(version, count, field):
    """Overwrite one 4-byte word of a golden packet with any i32 (counts and sizes included)."""
    packet = bytearray(hand_packet(SPEC, version))
    at = 4 + 4 * (field % ((len(packet) - 4) // 4))
    struct.pack_into("<i", packet, at, count)
    expect_clean(bytes(packet), version)


# ---------------------------------------------------------------------------------------- round trips

finite32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite32, finite32, finite32)
i32 = st.integers(-(2**31), 2**31 - 1)
u16 = st.integers(0, 0xFFFF)
rigid_bodies = st.builds(
    RigidBody, i32, vec3, st.tuples(finite32, finite32, finite32, finite32), finite32, u16
)
markers = st.builds(LabeledMarker, i32, vec3, finite32, u16, finite32)
analog = st.builds(
    AnalogData, i32, st.lists(st.lists(finite32, max_size=4).map(tuple), max_size=3).map(tuple)
)
names = st.text(st.characters(blacklist_characters="\0", codec="utf-8"), max_size=20)


@st.composite
def frames(draw, version):
    v41 = version >= (4, 1)
    small = {"max_size": 3}
    return Frame(
        frame_number=draw(i32),
        labeled_markers=draw(st.lists(markers, max_size=6)),
        unlabeled_markers=draw(st.lists(vec3, **small)),
        rigid_bodies=draw(st.lists(rigid_bodies, **small)),
        marker_sets=draw(st.lists(st.builds(MarkerSet, names, st.lists(vec3, **small).map(tuple)), **small)),
        skeletons=draw(
            st.lists(st.builds(Skeleton, i32, st.lists(rigid_bodies, **small).map(tuple)), **small)
        ),
        assets=draw(
            st.lists(
                st.builds(
                    Asset,
                    i32,
                    st.lists(rigid_bodies, **small).map(tuple),
                    st.lists(markers, **small).map(tuple),
                ),
                **small,
            )
        )
        if v41
        else (),
        force_plates=draw(st.lists(analog, **small)),
        devices=draw(st.lists(analog, **small)),
        timecode=draw(st.integers(0, 2**32 - 1)),
        timecode_sub=draw(st.integers(0, 2**32 - 1)),
        timestamp=draw(st.floats(allow_nan=False)),
        camera_mid_exposure=draw(st.integers(0, 2**64 - 1)),
        camera_data_received=draw(st.integers(0, 2**64 - 1)),
        transmit=draw(st.integers(0, 2**64 - 1)),
        precision_timestamp_secs=draw(st.integers(0, 2**32 - 1)) if v41 else 0,
        precision_timestamp_frac=draw(st.integers(0, 2**32 - 1)) if v41 else 0,
        params=draw(u16),
        version=version,
    )


@FUZZ
@given(data=st.data(), version=versions)
def test_round_trip_encode_parse(data, version):
    frame = data.draw(frames(version))
    packet = encode_frame(frame, version)
    parsed = parse_frame(packet, version)
    assert parsed == frame
    assert encode_frame(parsed, version) == packet
    assert struct.unpack_from("<HH", packet) == (7, len(packet) - 4)
