"""The NatNet command channel and data descriptions: golden bytes, OptiTrack's parsers, fuzzing, round trips.

Golden messages are packed field by field with ``struct`` here from the SDK's layouts (``NatNetTypes.h``,
``NatNetClient.py``), independent of jugglelib; OptiTrack's Python client (``natnetsdk``) parses what
jugglelib encodes, and jugglelib parses what it sends. ``HYPOTHESIS_PROFILE=soak`` runs every fuzz test with
10,000 examples.
"""

import contextlib
import io
import socket
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jugglelib.tracking import messages as msg
from jugglelib.tracking.modeldef import (
    IDENTITY,
    AssetDescription,
    CameraDescription,
    DeviceDescription,
    ForcePlateDescription,
    MarkerDescription,
    MarkerSetDescription,
    ModelDefinitions,
    RigidBodyDescription,
    RigidBodyMarker,
    SkeletonDescription,
    UnknownDescription,
    encode_model_definitions,
    parse_model_definitions,
)
from jugglelib.tracking.wire import NatNetError

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]
FUZZ = settings(max_examples=max(300, settings().max_examples), suppress_health_check=[HealthCheck.too_slow])


def official_client():
    """OptiTrack's Python client (natnetsdk), or skip where it is not installed."""
    return pytest.importorskip("natnetsdk.NatNetClient").NatNetClient()


def pk(fmt: str, *values) -> bytes:
    return struct.pack("<" + fmt, *values)


def name(text: str) -> bytes:
    return text.encode() + b"\0"


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# ----------------------------------------------------------------------------------- golden messages


def hand_server_info(app: str, app_version, natnet, clock, port, multicast, group) -> bytes:
    body = app.encode().ljust(256, b"\0") + bytes(app_version) + bytes(natnet)
    body += pk("QH?", clock, port, multicast) + bytes(int(p) for p in group.split("."))
    return pk("HH", 1, len(body)) + body


def test_server_info_golden_bytes():
    packet = hand_server_info("Motive", (3, 1, 0, 1), (4, 1, 0, 0), 10_000_000, 1511, True, "239.255.42.99")
    assert len(packet) == 4 + 279
    info = msg.parse_message(packet)
    assert info == msg.ServerInfo(
        "Motive", (3, 1, 0, 1), (4, 1, 0, 0), 10_000_000, 1511, True, "239.255.42.99"
    )
    assert info.version == (4, 1)
    assert msg.encode_message(info) == packet
    bare = msg.parse_message(packet[: 4 + 264])  # a pre-3.0 server: sSender alone
    assert bare.connection_info is False and bare.natnet_version == (4, 1, 0, 0)
    for cut in (4 + 263, 4 + 265, 4 + 278):
        with pytest.raises(NatNetError, match="server_info"):
            msg.parse_message(packet[:cut])


def test_official_client_reads_jugglelib_server_info():
    peer = official_client()
    info = msg.ServerInfo("jugglelib natnet-twin", (0, 1, 0, 0), (4, 1, 0, 0), 10_000_000, 1511, False)
    packet = msg.encode_message(info)
    with contextlib.redirect_stdout(io.StringIO()):
        used = peer._NatNetClient__unpack_server_info(packet[4:], len(packet) - 4, 0, 0)
    assert used == 264  # it reads sSender and ignores the connection tail
    assert peer.get_application_name() == info.application
    assert peer.get_server_version() == list(info.app_version)
    assert peer.get_nat_net_version_server() == list(info.natnet_version)


def sdk_request_bytes(command: int, text: str = "") -> bytes:
    """What the SDK's Python client puts on the wire for a request (its own send_request, on a socket)."""
    peer = official_client()
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
    ):
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5.0)
        with contextlib.redirect_stdout(io.StringIO()):
            peer.send_request(tx, command, text, rx.getsockname())
        return rx.recv(70_000)


def test_the_sdk_clients_requests_parse():
    """NAT_CONNECT (its 271-byte payload asking for 4.1), keep-alive, model-definition and frame requests
    (an empty payload plus the NUL it appends) and a command string, byte for byte as the SDK sends them."""
    connect = msg.parse_message(sdk_request_bytes(msg.NAT_CONNECT))
    assert connect.application == "Ping" and connect.bitstream_version == (4, 1, 0, 0)
    assert connect.subscribed_data_only is False
    for mid in (msg.NAT_KEEPALIVE, msg.NAT_REQUEST_MODELDEF, msg.NAT_REQUEST_FRAMEOFDATA):
        data = sdk_request_bytes(mid)
        assert data == pk("HH", mid, 0) + b"\0"
        assert msg.parse_message(data) == msg.Empty(mid)
    assert msg.parse_message(sdk_request_bytes(msg.NAT_REQUEST, "Bitstream,4.0")) == msg.Request(
        "Bitstream,4.0"
    )
    assert len(msg.encode_message(msg.Connect())) == len(sdk_request_bytes(msg.NAT_CONNECT))


def test_responses_numbers_and_strings():
    assert msg.parse_message(pk("HHi", 3, 4, 0)).code == 0
    assert msg.parse_message(pk("HHf", 3, 4, 360.0)).value == 360.0
    text = msg.parse_message(pk("HH", 3, 14) + name("Bitstream,4.1"))
    assert text == msg.Response(text="Bitstream,4.1") and text.code is None
    assert msg.parse_message(pk("HH", 100, 0)) == msg.Empty(msg.NAT_UNRECOGNIZED_REQUEST)
    assert msg.parse_message(pk("HH", 8, 3) + name("hi")) == msg.MessageString("hi")
    with pytest.raises(NatNetError, match="response"):
        msg.encode_message(msg.Response(text="abc"))  # 4 bytes with the NUL would read as a number
    # strings with or without their NUL, NUL padding after it (Motive's Bitstream answer has none)
    assert msg.parse_message(pk("HH", 2, 3) + b"abc") == msg.Request("abc")
    assert msg.parse_message(pk("HH", 2, 5) + b"ab\0\0\0") == msg.Request("ab")
    bare = msg.parse_message(pk("HH", 3, 13) + b"Bitstream,4.1")
    assert bare == msg.Response(text="Bitstream,4.1") and bare.nul is False
    assert (
        msg.encode_message(msg.Response(text="Bitstream,4.2", nul=False))
        == pk("HH", 3, 13) + b"Bitstream,4.2"
    )
    with pytest.raises(NatNetError, match="reads as a number"):
        msg.encode_message(msg.Response(text="abcd", nul=False))
    for bad, match in (
        (pk("HH", 2, 5) + b"ab\0cd", "after the string"),
        (pk("HH", 12, 4) + bytes(4), "echo_request"),
        (pk("HH", 13, 8) + bytes(8), "echo_response"),
        (pk("HH", 55, 0), "message id"),
        (pk("HH", 0, 10) + bytes(10), "connect"),
        (pk("HH", 7, 0), "version"),  # a frame needs the stream's version
    ):
        with pytest.raises(NatNetError, match=match):
            msg.parse_message(bad)


# ------------------------------------------------------------------------------ model definitions


def hand_rigid_body(body_name, rid, parent, offset, markers, version, rotation=(0, 0, 0, 1)) -> bytes:
    """As NatNetTypes.h's sRigidBodyDescription: the rotation offset (qx, qy, qz, qw) follows the
    position offset from NatNet 4.2 on (SDK 4.2 PacketClient.cpp reads it for 4.2+)."""
    out = name(body_name) + pk("ii", rid, parent) + pk("3f", *offset)
    if version >= (4, 2):
        out += pk("4f", *rotation)
    out += pk("i", len(markers))
    out += b"".join(pk("3f", *m[0]) for m in markers) + b"".join(pk("i", m[1]) for m in markers)
    if version >= (4, 0):
        out += b"".join(name(m[2]) for m in markers)
    return out


BALL1_ROTATION = (0.0, 0.0, 0.6, 0.8)  # a 4.2 rotation offset (compared through float32)


def hand_model_definitions(version) -> bytes:
    """Marker set, rigid body, skeleton, force plate, device, camera, asset, packed by hand."""
    sized = version >= (4, 1)
    items = [
        (0, name("ball_set") + pk("i", 2) + name("m1") + name("m2")),
        (
            1,
            hand_rigid_body(
                "ball1", 7, -1, (0.1, 0.2, 0.3), [((0.0, 0.01, 0.0), 0, "tape")], version, BALL1_ROTATION
            ),
        ),
        (
            2,
            name("skel")
            + pk("ii", 3, 2)
            + hand_rigid_body("hip", 1, -1, (0, 0, 0), [], version)
            + hand_rigid_body("leg", 2, 1, (0, -0.4, 0), [], version),
        ),
        (
            3,
            pk("i", 4)
            + name("FP-1")
            + pk("2f", 0.6, 0.4)
            + pk("3f", 1, 0, 0)
            + pk("144f", *range(144))
            + pk("12f", *range(12))
            + pk("ii", 1, 2)
            + pk("i", 2)
            + name("Fz")
            + name("Mx"),
        ),
        (4, pk("i", 5) + name("daq") + name("SN9") + pk("ii", 1, 2) + pk("i", 1) + name("ch0")),
        (5, name("cam1") + pk("3f", 1, 2, 3) + pk("4f", 0, 0, 0, 1)),
        (
            6,
            name("asset")
            + pk("ii", 2, 11)
            + pk("i", 1)
            + hand_rigid_body("part", 21, -1, (0, 0, 0), [], version)
            + pk("i", 1)
            + name("mk")
            + pk("i3ffH", 31, 0.5, 0.5, 0.5, 0.014, 0x0A),
        ),
    ]
    body = pk("i", len(items))
    for kind, data in items:
        body += pk("i", kind) + (pk("i", len(data)) if sized else b"") + data
    return pk("HH", 5, len(body)) + body


def expected_definitions(version) -> ModelDefinitions:
    names = version >= (4, 0)
    return ModelDefinitions(
        (
            MarkerSetDescription("ball_set", ("m1", "m2")),
            RigidBodyDescription(
                "ball1",
                7,
                -1,
                tuple(map(f32, (0.1, 0.2, 0.3))),
                (RigidBodyMarker((0.0, f32(0.01), 0.0), 0, "tape" if names else ""),),
                tuple(map(f32, BALL1_ROTATION)) if version >= (4, 2) else IDENTITY,
            ),
            SkeletonDescription(
                "skel",
                3,
                (
                    RigidBodyDescription("hip", 1, -1),
                    RigidBodyDescription("leg", 2, 1, (0.0, f32(-0.4), 0.0)),
                ),
            ),
            ForcePlateDescription(
                4,
                "FP-1",
                f32(0.6),
                f32(0.4),
                (1.0, 0.0, 0.0),
                tuple(map(float, range(144))),
                tuple(map(float, range(12))),
                1,
                2,
                ("Fz", "Mx"),
            ),
            DeviceDescription(5, "daq", "SN9", 1, 2, ("ch0",)),
            CameraDescription("cam1", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)),
            AssetDescription(
                "asset",
                2,
                11,
                (RigidBodyDescription("part", 21),),
                (MarkerDescription("mk", 31, (0.5, 0.5, 0.5), f32(0.014), 0x0A),),
            ),
        )
    )


@pytest.mark.parametrize("version", VERSIONS)
def test_model_definitions_golden_every_kind(version):
    packet = hand_model_definitions(version)
    defs = parse_model_definitions(packet, version)
    assert defs == expected_definitions(version)
    assert encode_model_definitions(defs, version) == packet
    assert defs.names()["RigidBody"] == ["ball1"] and defs.rigid_bodies[0].parent_id == -1


@pytest.mark.parametrize("version", [v for v in VERSIONS if v <= (4, 1)])
def test_official_client_reads_jugglelib_model_definitions(version):
    """natnetsdk 4.1.1 predates NatNet 4.2 (it reads 4.2 descriptions without the rotation offset)."""
    defs = expected_definitions(version)
    packet = encode_model_definitions(defs, version)
    with contextlib.redirect_stdout(io.StringIO()):
        used, dd = official_client()._NatNetClient__unpack_data_descriptions(
            packet[4:], len(packet) - 4, *version
        )
    assert used == len(packet) - 4
    assert [m.marker_set_name.decode() for m in dd.marker_set_list] == ["ball_set"]
    assert [m.decode() for m in dd.marker_set_list[0].marker_names_list] == ["m1", "m2"]
    (rb,) = dd.rigid_body_list
    assert (rb.sz_name.decode(), rb.id_num, rb.parent_id) == ("ball1", 7, -1)
    assert [(m.marker_name, tuple(m.pos)) for m in rb.rb_marker_list] == [
        (m.name, m.offset) for m in defs.rigid_bodies[0].markers
    ]
    (sk,) = dd.skeleton_list
    assert [(b.sz_name.decode(), b.id_num, b.parent_id) for b in sk.rigid_body_description_list] == [
        ("hip", 1, -1),
        ("leg", 2, 1),
    ]
    assert dd.force_plate_list[0].serial_number.decode() == "FP-1"
    assert [c.decode() for c in dd.force_plate_list[0].channel_list] == ["Fz", "Mx"]
    assert dd.device_list[0].name.decode() == "daq" and dd.camera_list[0].name.decode() == "cam1"
    (asset,) = dd.asset_list
    assert asset.name.decode() == "asset"


def test_model_definitions_4_1_sizes_and_unknown_types():
    packet = bytearray(hand_model_definitions((4, 1)))
    struct.pack_into("<i", packet, 12, 99)  # the first description's byte size
    with pytest.raises(NatNetError, match=r"descriptions\[0\].size"):
        parse_model_definitions(bytes(packet), (4, 1))
    unknown = pk("i", 1) + pk("ii", 42, 3) + b"abc"
    defs = parse_model_definitions(pk("HH", 5, len(unknown)) + unknown, (4, 1))
    assert defs == ModelDefinitions((UnknownDescription(42, b"abc"),))
    with pytest.raises(NatNetError, match="known description type"):
        parse_model_definitions(pk("HH", 5, 0) + pk("i", 1) + pk("i", 42) + b"abcdefgh", (4, 0))
    with pytest.raises(NatNetError, match="marker names"):
        encode_model_definitions(expected_definitions((4, 0)), (3, 1))


@pytest.mark.parametrize("version", VERSIONS)
def test_every_truncation_of_model_definitions_is_an_error(version):
    packet = hand_model_definitions(version)
    for n in range(len(packet)):
        with pytest.raises(NatNetError) as info:
            parse_model_definitions(packet[:n], version)
        assert info.value.offset is not None and info.value.offset <= n
    with pytest.raises(NatNetError, match="trailing"):
        parse_model_definitions(packet + b"\0", version)


# --------------------------------------------------------------------------------------------- fuzzing


def golden_messages(version):
    return [
        hand_model_definitions(version),
        hand_server_info("Motive", (3, 1, 0, 1), (*version, 0, 0), 10_000_000, 1511, True, "239.255.42.99"),
        msg.encode_message(msg.Connect()),
        msg.encode_message(msg.Request("Bitstream,4.1")),
        msg.encode_message(msg.Response(text="Bitstream,4.1")),
        msg.encode_message(msg.Response.of_int(0)),
        msg.encode_message(msg.MessageString("ok")),
        pk("HH", 10, 0) + b"\0",
    ]


def expect_clean(data: bytes, version):
    """Parse; the only acceptable failure is a NatNetError naming a field. Whatever parses accounts for
    every byte: it re-encodes to as many bytes (never read past the datagram, never short of it)."""
    try:
        message = msg.parse_message(data, version)
    except NatNetError as exc:
        assert exc.field and str(exc).startswith("NatNet ")
        return None
    if isinstance(message, msg.Response) and message.text is not None:
        size = len(message.text.encode("utf-8", "surrogateescape")) + message.nul
        if size == 4:  # text padded with NULs past 4 bytes: re-encoded it would read as a number
            return message
    again = msg.encode_message(message, version)
    if isinstance(message, msg.Request | msg.Response | msg.MessageString) and (
        isinstance(message, msg.Request | msg.MessageString) or message.text is not None
    ):  # with or without its NUL, NUL padding dropped: the same text
        assert again[4:].rstrip(b"\0") == bytes(data[4:]).rstrip(b"\0")
    elif isinstance(message, msg.Connect):  # its padding is read and dropped; the encoder writes the SDK's
        assert len(data) in (4, *range(4 + 269, 4 + msg.MAX_CONNECT_PAYLOAD_BYTES + 1))
    else:  # (an Empty keeps whatever payload came with it)
        assert len(again) == len(data)
    return message


versions = st.sampled_from(VERSIONS)


@FUZZ
@given(data=st.binary(max_size=700), version=versions)
def test_fuzz_command_channel_random_bytes(data, version):
    expect_clean(data, version)


@FUZZ
@given(
    mid=st.sampled_from([0, 1, 2, 3, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 100]),
    body=st.binary(max_size=400),
    version=versions,
)
def test_fuzz_command_channel_bodies(mid, body, version):
    """Random payloads behind each command-channel message id (and the model definitions')."""
    expect_clean(pk("HH", mid, len(body)) + body, version)


@FUZZ
@given(
    data=st.data(),
    version=versions,
    edits=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=8),
    cut=st.integers(0, 10_000),
    insert=st.binary(max_size=8),
)
def test_fuzz_mutated_command_messages_and_descriptions(data, version, edits, cut, insert):
    packet = bytearray(data.draw(st.sampled_from(golden_messages(version))))
    for at, value in edits:
        packet[at % len(packet)] = value
    at = cut % (len(packet) + 1)
    expect_clean(bytes(packet[:at]) + insert + bytes(packet[at:]), version)


@FUZZ
@given(version=versions, word=st.integers(-(2**31), 2**31 - 1), field=st.integers(0, 400))
def test_fuzz_description_counts_and_sizes(version, word, field):
    """Any i32 over any aligned word of the golden model definitions (counts, sizes, ids, floats)."""
    packet = bytearray(hand_model_definitions(version))
    at = 4 + 4 * (field % ((len(packet) - 4) // 4))
    struct.pack_into("<i", packet, at, word)
    expect_clean(bytes(packet), version)


# ---------------------------------------------------------------------------------------- round trips

finite32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite32, finite32, finite32)
i32 = st.integers(-(2**31), 2**31 - 1)
text = st.text(st.characters(blacklist_characters="\0", codec="utf-8"), max_size=12)
small = {"max_size": 3}


def repeated(n: int):
    """n float32 values from a few drawn ones, repeated (144 independent draws per example are slow)."""
    return st.lists(finite32, min_size=1, max_size=5).map(lambda v: tuple((v * n)[:n]))


def rigid_body_descriptions(names: bool, rotations: bool):
    marker = st.builds(RigidBodyMarker, vec3, i32, text if names else st.just(""))
    rotation = st.tuples(finite32, finite32, finite32, finite32) if rotations else st.just(IDENTITY)
    return st.builds(
        RigidBodyDescription, text, i32, i32, vec3, st.lists(marker, **small).map(tuple), rotation
    )


@st.composite
def definitions(draw, version):
    rb = rigid_body_descriptions(version >= (4, 0), version >= (4, 2))
    names = st.lists(text, **small).map(tuple)
    kinds = [
        st.builds(MarkerSetDescription, text, names),
        rb,
        st.builds(SkeletonDescription, text, i32, st.lists(rb, **small).map(tuple)),
        st.builds(
            ForcePlateDescription,
            i32,
            text,
            finite32,
            finite32,
            vec3,
            repeated(144),
            repeated(12),
            i32,
            i32,
            names,
        ),
        st.builds(DeviceDescription, i32, text, text, i32, i32, names),
        st.builds(CameraDescription, text, vec3, st.tuples(finite32, finite32, finite32, finite32)),
        st.builds(
            AssetDescription,
            text,
            i32,
            i32,
            st.lists(rb, **small).map(tuple),
            st.lists(
                st.builds(MarkerDescription, text, i32, vec3, finite32, st.integers(0, 0xFFFF)), **small
            ).map(tuple),
        ),
    ]
    if version >= (4, 1):
        kinds.append(st.builds(UnknownDescription, st.integers(7, 1000), st.binary(max_size=20)))
    return ModelDefinitions(tuple(draw(st.lists(st.one_of(kinds), max_size=5))))


@FUZZ
@given(data=st.data(), version=versions)
def test_round_trip_model_definitions(data, version):
    defs = data.draw(definitions(version))
    packet = encode_model_definitions(defs, version)
    assert parse_model_definitions(packet, version) == defs
    assert struct.unpack_from("<HH", packet) == (5, len(packet) - 4)


@FUZZ
@given(
    app=text,
    app_version=st.tuples(*[st.integers(0, 255)] * 4),
    natnet=st.tuples(st.integers(3, 255), *[st.integers(0, 255)] * 3),
    clock=st.integers(0, 2**64 - 1),
    port=st.integers(0, 65535),
    multicast=st.booleans(),
    group=st.tuples(*[st.integers(0, 255)] * 4).map(lambda g: ".".join(map(str, g))),
    command=text,
)
def test_round_trip_command_messages(app, app_version, natnet, clock, port, multicast, group, command):
    for message in (
        msg.ServerInfo(app, app_version, natnet, clock, port, multicast, group),
        msg.Connect(app, app_version, natnet, multicast, app_version),
        msg.Request(command),
        msg.MessageString(command),
    ):
        assert msg.parse_message(msg.encode_message(message)) == message
