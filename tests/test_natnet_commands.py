"""The twin's command channel against what OptiTrack's own clients send, and against fuzzed messages.

The requests here are written from the layouts of the NatNet SDK header ([natnet-sdk, ``NatNetTypes.h``]:
``sSender`` is char[256] + u8[4] + u8[4] = 264 bytes, ``sConnectionOptions`` bool + u8[4] = 5 bytes, ids
0 to 14 and 100), with the payload sizes OptiTrack's clients were seen to send (``docs/natnet.md``,
"OptiTrack's clients against the twin"): ``libNatNet`` 4.1.0 sends its keep-alive with its 264-byte
sSender, its model-definition request with 4 bytes (0xFFFFFFFF), a u64 timestamp in its echo requests
(about four a second) and NUL-terminated command strings; PacketClient sends ``Bitstream,M.m.r``; the SDK's
Python client reads a ``Bitstream,M.m`` answer only without a NUL.
"""

from __future__ import annotations

import socket
import struct
import threading

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jugglelib.tracking import messages as msg
from jugglelib.tracking.modeldef import (
    MarkerSetDescription,
    ModelDefinitions,
    RigidBodyDescription,
    RigidBodyMarker,
    parse_model_definitions,
)
from jugglelib.tracking.natnet import Frame
from jugglelib.tracking.server import (
    MODE_EDIT,
    TICKS_PER_SECOND,
    NatNetServer,
    Player,
)
from jugglelib.tracking.wire import CHECKED_VERSIONS, MAX_NAME_BYTES

RATE = 240.0
DEFS = ModelDefinitions(
    (
        MarkerSetDescription("all", ("ball1_marker",)),
        RigidBodyDescription(
            "ball1", 1, -1, (0.0, 0.0, 0.0), (RigidBodyMarker((0.0, 0.0, 0.0), 0, "ball1_marker"),)
        ),
    )
)
# what libNatNet 4.1.0 was seen to send (docs/natnet.md), in the header's layouts
SENDER = b"NatNetLib".ljust(MAX_NAME_BYTES, b"\0") + bytes((4, 1, 0, 0)) + bytes((4, 1, 0, 0))  # sSender
LIBNATNET_KEEPALIVE = struct.pack("<HH", msg.NAT_KEEPALIVE, len(SENDER)) + SENDER
LIBNATNET_MODELDEF = struct.pack("<HHI", msg.NAT_REQUEST_MODELDEF, 4, 0xFFFFFFFF)
LIBNATNET_CONNECT = struct.pack("<HH", msg.NAT_CONNECT, 269) + SENDER + struct.pack("<?4B", False, 0, 0, 0, 0)


def echo_request(timestamp: int) -> bytes:
    return struct.pack("<HHQ", msg.NAT_ECHOREQUEST, 8, timestamp)


def command(text: str, nul: bool = True) -> bytes:
    raw = text.encode() + (b"\0" if nul else b"")
    return struct.pack("<HH", msg.NAT_REQUEST, len(raw)) + raw


class Peer:
    """A raw UDP client of a server: sends datagrams, reads the replies."""

    def __init__(self, server: NatNetServer):
        self.server = server
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, ("127.0.0.1", self.server.command_port))

    def reply(self, data: bytes | None = None, skip_frames: bool = True) -> bytes:
        if data is not None:
            self.send(data)
        while True:
            got = self.sock.recv(70_000)
            if not (skip_frames and got[:2] == b"\x07\x00"):
                return got

    def ask(self, text: str, nul: bool = True):
        return msg.parse_message(self.reply(command(text, nul)))

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def served():
    server = NatNetServer(
        command_port=0, data_port=0, model_definitions=DEFS, rate=RATE, max_requests_per_second=100_000
    )
    peer = Peer(server)
    yield server, peer
    peer.close()
    server.close()


def test_libnatnet_requests_parse_with_their_payloads():
    """Keep-alive with a 264-byte sSender, model-definition request with 4 bytes, a 269-byte connect
    (sSender + sConnectionOptions, no padding) and an 8-byte echo request: each parses, its bytes kept."""
    keepalive = msg.parse_message(LIBNATNET_KEEPALIVE)
    assert keepalive == msg.Empty(msg.NAT_KEEPALIVE) and keepalive.payload == SENDER
    modeldef = msg.parse_message(LIBNATNET_MODELDEF)
    assert modeldef == msg.Empty(msg.NAT_REQUEST_MODELDEF) and modeldef.payload == b"\xff" * 4
    connect = msg.parse_message(LIBNATNET_CONNECT)
    assert connect.application == "NatNetLib" and connect.natnet_version == (4, 1, 0, 0)
    assert msg.parse_message(echo_request(2**63 + 5)) == msg.EchoRequest(2**63 + 5)
    for mid in (msg.NAT_DISCONNECTBYTIMEOUT, msg.NAT_DISCOVERY):  # ids 11 and 14 of NatNetTypes.h
        assert msg.parse_message(struct.pack("<HH", mid, 3) + b"abc") == msg.Empty(mid)


def test_the_twin_serves_libnatnets_requests(served):
    server, peer = served
    info = msg.parse_message(peer.reply(LIBNATNET_CONNECT))
    assert isinstance(info, msg.ServerInfo) and server.clients == [peer.sock.getsockname()]
    defs = parse_model_definitions(peer.reply(LIBNATNET_MODELDEF), server.version)
    assert defs == DEFS
    peer.send(LIBNATNET_KEEPALIVE)
    assert peer.ask("FrameRate").value == RATE  # the keep-alive was read (and not answered)
    assert server.stats.by_message["Empty(10)"] == 1 and server.stats.bad_requests == 0


def test_echo_requests_are_answered_in_the_frames_clock(served):
    """NAT_ECHORESPONSE: the request's u64 echoed, then the server's clock in the ticks of the frames'
    transmit stamps (TICKS_PER_SECOND), so that a client's latency sums come out in the frames' clock."""
    server, peer = served
    transmit = 1_000 * TICKS_PER_SECOND  # a frame sent "at" 1000 s of the frames' clock
    server.send_frame(Frame(1, transmit=transmit))
    data = peer.reply(echo_request(123456789))
    assert struct.unpack_from("<HH", data) == (msg.NAT_ECHORESPONSE, 16)
    answer = msg.parse_message(data)
    assert answer.request_timestamp == 123456789
    assert answer.received_timestamp >= transmit  # at or after the last frame went out, same clock
    assert answer.received_timestamp - transmit < 3600 * TICKS_PER_SECOND


@pytest.mark.parametrize(
    "text, code",
    [
        ("Bitstream,3.1.0", 0),  # PacketClient's SetBitstreamVersion: "%d.%d.%d"
        ("Bitstream,4.0.0", 0),
        ("Bitstream,4.2.0.0", 0),
        ("Bitstream,3.0", 0),
        ("Bitstream,4.3", 1),  # versions the twin does not speak are refused
        ("Bitstream,9.9", 1),
        ("Bitstream,2.9", 1),
        ("Bitstream,4", 1),
        ("Bitstream,4.x", 1),
    ],
)
def test_bitstream_requests(served, text, code):
    server, peer = served
    before = server.version
    for nul in (True, False):  # strings are read with or without their NUL
        server.set_version(before)
        assert peer.ask(text, nul).code == code
        expected = tuple(int(p) for p in text.partition(",")[2].split(".")[:2]) if code == 0 else before
        assert server.version == expected


def test_the_bitstream_answer_has_no_nul(served):
    """The SDK's Python client splits the answer on "," and ".", then int()s the parts, so a trailing NUL
    fails in its command thread; Motive's answer therefore has none."""
    server, peer = served
    for version in CHECKED_VERSIONS:
        server.set_version(version)
        data = peer.reply(command("Bitstream"))
        text = f"Bitstream,{version[0]}.{version[1]}".encode()
        assert data == struct.pack("<HH", msg.NAT_RESPONSE, len(text)) + text


def test_motives_commands(served):
    """Motive's documented commands [natnet-docs, Remote Requests/Commands]: UnitsToMillimeters and
    FrameRate a float, CurrentMode an int (0 live, 1 edit), LiveMode/EditMode, the timeline, looping
    enabled by "SetPlaybackLooping" and disabled by "SetPlaybackLooping, 0", properties by node name or
    by a rigid body's streaming id, "Master Rate" the frame rate."""
    server, peer = served
    assert peer.ask("UnitsToMillimeters").value == 1000.0
    assert peer.ask("FrameRate").value == RATE
    assert peer.ask("CurrentMode").code == 0  # live
    assert peer.ask("EditMode").code == 0 and peer.ask("CurrentMode").code == 1
    assert peer.ask("LiveMode").code == 0 and peer.ask("CurrentMode").code == 0
    assert peer.ask("GetProperty,,Master Rate").text == f"{RATE:g}"
    assert peer.ask("SetProperty,,Master Rate,100").code == 1  # read-only here
    assert peer.ask("GetProperty,1,Name").text == "ball1"
    assert peer.ask("SetPlaybackLooping").code == 0 and server.timeline.looping is True
    assert peer.ask("SetPlaybackLooping, 0").code == 0 and server.timeline.looping is False
    assert peer.ask("SetProperty,ball1,Smoothing,0.5").code == 0  # SampleClient's example, for a body
    assert peer.ask("GetProperty,ball1,Smoothing").text == "0.5"
    assert peer.ask("SetProperty,nobody,Smoothing,0.5").code == 1
    assert peer.ask("SetProperty,ball1,x,abc").code == 0
    abc = peer.reply(command("GetProperty,ball1,x"))
    assert abc == struct.pack("<HH", msg.NAT_RESPONSE, 3) + b"abc"  # 4 bytes would read as a number
    for text in (
        "TimelineStop",
        "SetPlaybackStartFrame,0",
        "SetPlaybackStopFrame,10",
        "SetPlaybackLooping,0",
    ):
        assert peer.ask(text).code == 0
    assert peer.ask("SetPlaybackLooping,2").code == peer.ask("SetPlaybackCurrentFrame,-1").code == 1
    assert server.timeline.playing is False and server.timeline.stop_frame == 10
    assert peer.ask("TimelinePlay").code == 0 and server.timeline.playing
    assert peer.ask("StartRecording") == msg.Empty(msg.NAT_UNRECOGNIZED_REQUEST)  # as Motive: unknown
    peer.reply(LIBNATNET_CONNECT)
    assert server.clients and peer.ask("Disconnect").code == 0 and server.clients == []
    with NatNetServer(command_port=0, data_port=0, mode=MODE_EDIT) as edit:
        other = Peer(edit)
        try:
            assert other.ask("CurrentMode").code == MODE_EDIT
        finally:
            other.close()


@pytest.mark.parametrize("version", [(3, 0), (3, 1)])
def test_3x_model_definitions_leave_out_marker_names_and_keep_serving(served, version):
    """NatNet 3.x rigid bodies have no marker names: the twin sends them without, after a Bitstream
    switch too, and goes on answering (the encoder refuses names it cannot send)."""
    server, peer = served
    assert peer.ask(f"Bitstream,{version[0]}.{version[1]}").code == 0
    defs = parse_model_definitions(
        peer.reply(msg.encode_message(msg.Empty(msg.NAT_REQUEST_MODELDEF))), version
    )
    assert [m.name for m in defs.rigid_bodies[0].markers] == [""]
    assert defs == DEFS.as_streamed(version) and peer.ask("FrameRate").value == RATE
    assert server.stats.errors == 0


def test_the_server_info_comes_before_the_first_frame(served):
    """A unicast client's first datagram is the server info, even with frames streaming meanwhile."""
    server, _ = served
    stop = threading.Event()

    def stream():
        while not stop.is_set():
            server.send_frame(Frame(1))

    streamer = threading.Thread(target=stream)
    streamer.start()
    try:
        for _ in range(20):
            peer = Peer(server)  # a fresh address each time
            try:
                first = peer.reply(LIBNATNET_CONNECT, skip_frames=False)
                assert first[:2] == b"\x01\x00", f"message {first[:2]!r} came before the server info"
                peer.send(msg.encode_message(msg.Empty(msg.NAT_DISCONNECT)))
            finally:
                peer.close()
    finally:
        stop.set()
        streamer.join()


def test_an_exception_while_answering_is_logged_answered_and_survived(served, monkeypatch, caplog):
    server, peer = served

    def broken(text):
        raise RuntimeError("a bug")

    monkeypatch.setattr(server, "command_response", broken)
    assert peer.ask("FrameRate") == msg.Empty(msg.NAT_UNRECOGNIZED_REQUEST)
    assert server.stats.errors == 1 and "still serving" in caplog.text
    monkeypatch.undo()
    assert peer.ask("FrameRate").value == RATE and server._thread.is_alive()


def test_the_player_follows_the_timeline():
    """TimelineStop pauses the rollout, SetPlaybackCurrentFrame jumps, a stop frame without looping
    rewinds to the start frame and pauses (as a take ends in Motive)."""
    server = NatNetServer(command_port=0, data_port=0, rate=360.0)
    seen: list[int] = []
    cond = threading.Condition()

    def frame_at(k):
        with cond:
            seen.append(k)
            cond.notify_all()
        return None

    def wait_for(predicate):
        with cond:
            assert cond.wait_for(predicate, 10.0)

    with server:
        player = Player(server, frame_at, 1_000_000)
        wait_for(lambda: len(seen) >= 3)
        server.command_response("TimelineStop")
        server.command_response("SetPlaybackCurrentFrame,100000")  # far beyond where it could be
        server.command_response("TimelinePlay")
        wait_for(lambda: 100_000 in seen)
        assert seen[seen.index(100_000) - 1] < 100_000  # a jump, not a run up to it
        server.command_response("SetPlaybackStartFrame,7")
        server.command_response("SetPlaybackLooping,0")
        server.command_response(f"SetPlaybackStopFrame,{max(seen) + 5}")
        wait_for(lambda: not server.timeline.playing)  # the end of the take: rewound and paused
        with cond:
            n = len(seen)
        server.command_response("TimelinePlay")
        wait_for(lambda: len(seen) > n)
        assert seen[n] == 7 and player.playing
        player.stop()


# ----------------------------------------------------------------------------------------------- fuzzing

LIVE_FUZZ = settings(
    max_examples=max(10_000, 4 * settings().max_examples),  # 10,000 in CI; 40,000 in the soak profile
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
COMMANDS = (
    "Bitstream",
    "FrameRate",
    "UnitsToMillimeters",
    "CurrentMode",
    "TimelinePlay",
    "TimelineStop",
    "SetPlaybackStartFrame",
    "SetPlaybackStopFrame",
    "SetPlaybackCurrentFrame",
    "SetPlaybackLooping",
    "GetProperty",
    "SetProperty",
    "Disconnect",
)
GOLDEN = (
    LIBNATNET_CONNECT,
    LIBNATNET_KEEPALIVE,
    LIBNATNET_MODELDEF,
    echo_request(1),
    command("Bitstream,4.2"),
    command("SetProperty,ball1,Smoothing,0.5"),
)
_fuzz_server: list = []


def _fuzz_peer() -> Peer:
    if not _fuzz_server:
        server = NatNetServer(
            command_port=0, data_port=0, model_definitions=DEFS, rate=RATE, max_requests_per_second=10**9
        )
        _fuzz_server.append((server, Peer(server)))
    return _fuzz_server[0][1]


@pytest.fixture(scope="module", autouse=True)
def _close_fuzz_server():
    yield
    for server, peer in _fuzz_server:
        peer.close()
        server.close()


def _mutated(data, golden: bytes) -> bytes:
    packet = bytearray(golden)
    for at, value in data.draw(st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=6)):
        packet[at % len(packet)] = value
    cut = data.draw(st.integers(0, len(packet)))
    return bytes(packet[:cut]) + data.draw(st.binary(max_size=8)) + bytes(packet[cut:])


@LIVE_FUZZ
@given(data=st.data(), kind=st.integers(0, 3))
def test_fuzz_the_live_command_thread(data, kind):
    """Random datagrams, random payloads behind every message id, mutated client requests, and Motive's
    commands with random arguments: after each, the command thread still answers, and no exception was
    raised while reading or answering (ServerStats.errors)."""
    peer = _fuzz_peer()
    if kind == 0:
        datagram = data.draw(st.binary(max_size=600))
    elif kind == 1:
        mid = data.draw(st.sampled_from([*range(15), 100, 0xFFFF]))
        body = data.draw(st.binary(max_size=400))
        datagram = struct.pack("<HH", mid, len(body)) + body
    elif kind == 2:
        datagram = _mutated(data, data.draw(st.sampled_from(GOLDEN)))
    else:
        name = data.draw(st.sampled_from(COMMANDS))
        args = data.draw(st.lists(st.text(max_size=12) | st.integers().map(str), max_size=3))
        datagram = command(",".join([name, *args]), data.draw(st.booleans()))
    peer.send(datagram)
    probe = struct.pack("<HH", msg.NAT_REQUEST, 10) + b"FrameRate\0"
    while True:  # replies to the fuzzed datagram come first; then the probe's
        reply = peer.reply(probe if probe else None)
        probe = None
        if reply == struct.pack("<HHf", msg.NAT_RESPONSE, 4, RATE):
            break
    assert peer.server.stats.errors == 0


def test_frames_flag_edit_mode_and_a_bitstream_change():
    """sFrameOfMocapData.params [natnet-sdk, NatNetTypes.h]: b2 Live/Edit mode (1 = edit), b3 bitstream
    version changed. PacketClient skips every frame after its own Bitstream request until one says so."""
    from jugglelib.tracking.natnet import parse_frame

    with NatNetServer(command_port=0, data_port=0, rate=RATE, mode=MODE_EDIT) as server:
        peer = Peer(server)
        try:
            peer.reply(LIBNATNET_CONNECT)
            server.send_frame(Frame(1))
            assert parse_frame(peer.sock.recv(70_000), server.version).params == 0x04
            assert peer.ask("Bitstream,3.1.0").code == 0
            server.send_frame(Frame(2, params=0x01))
            assert parse_frame(peer.sock.recv(70_000), (3, 1)).params == 0x01 | 0x04 | 0x08
        finally:
            peer.close()
