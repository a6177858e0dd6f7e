"""The NatNet twin as a server on loopback, read by jugglelib's client and by OptiTrack's own Python client.

Every socket is on 127.0.0.1 (or in a network namespace the test makes itself); waits are on replies and
frames, bounded by timeouts, never fixed sleeps; every server, client and thread is closed before a test
ends.
"""

import dataclasses
import os
import shutil
import socket
import struct
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest
from natnet_peer import OfficialPeer

from jugglelib.tracking import messages as msg
from jugglelib.tracking.balls import BallModel, BallModelError, tracks_from_named_frames
from jugglelib.tracking.client import RESTART_FRAMES, NatNetClient, NatNetTimeout
from jugglelib.tracking.modeldef import MarkerSetDescription, ModelDefinitions
from jugglelib.tracking.natnet import Frame, encode_frame
from jugglelib.tracking.server import NatNetServer, Player
from jugglelib.tracking.twin import Dropouts, NatNetTwin

RATE = 240.0


def scene(n=240):
    """Ball 1 resting at 1 m, ball 2 falling from 2.7 m, as (n, 2, 3) m."""
    t = np.arange(n) / RATE
    balls = np.zeros((n, 2, 3))
    balls[:, 0] = (0.0, 0.0, 1.0)
    balls[:, 1] = np.stack([0.3 + 0 * t, 0 * t, np.maximum(2.7 - 0.5 * 9.81 * t**2, 1.2)], axis=1)
    return balls


def make_twin(**options):
    hidden = np.zeros((240, 2), dtype=bool)
    hidden[100:120, 0] = True  # ball 1 unseen for 20 frames
    return NatNetTwin(scene(), RATE, hidden=hidden, **options)


def serve(twin, **options):
    options.setdefault("command_port", 0)
    options.setdefault("data_port", 0)
    options.setdefault("version", twin.version)
    return NatNetServer(model_definitions=twin.model_definitions(), rate=twin.rate, **options)


def collect(client, n, timeout=5.0):
    frames = []
    while len(frames) < n and (frame := client.recv(timeout)) is not None:
        frames.append(frame)
    return frames


def expected(twin, frames):
    """The twin's frames with the numbers received (parsed from its own encoding: float32 on the wire)."""
    from jugglelib.tracking.natnet import parse_frame

    return [
        parse_frame(
            encode_frame(twin.frame_at(f.frame_number - twin.first_frame), twin.version), twin.version
        )
        for f in frames
    ]


# -------------------------------------------------------------------------------------- jugglelib's client


@pytest.mark.parametrize("multicast", [False, True])
def test_client_negotiates_reads_model_definitions_and_frames(multicast):
    twin = make_twin()
    group = "239.255.42.99" if multicast else None
    with (
        serve(twin, multicast_group=group) as server,
        NatNetClient(command_port=server.command_port) as client,
    ):
        info = client.connect()
        assert info.application == "jugglelib natnet-twin" and info.multicast is multicast
        assert client.version == (4, 1) and info.data_port == server.data_port
        assert (info.multicast_group == group) if multicast else True
        balls = client.watch_balls()
        assert balls == BallModel.resolve(twin.model_definitions())
        assert client.definitions.names() == {"MarkerSet": ["all"], "RigidBody": ["ball1", "ball2"]}
        player = Player(server, twin.frame_at, len(twin))
        frames = collect(client, len(twin))
        player.wait()
        if multicast and not frames:
            pytest.skip("this host's loopback interface does not carry multicast")
        assert [f.frame_number for f in frames] == list(range(1, len(twin) + 1))
        assert frames == expected(twin, frames)
        tracks = tracks_from_named_frames(frames, balls)
        seen = twin.visible
        assert np.array_equal(tracks.observed, seen)
        assert np.allclose(tracks.positions[seen], twin.truth[seen], atol=1e-6)
        assert client.stats.bad == client.stats.duplicates == client.stats.dropped == 0
        if not multicast:
            assert server.clients == [client.address]
    assert threading.active_count() == 1 or not any(
        t.name.startswith("natnet") for t in threading.enumerate()
    )


def test_marker_set_balls_and_keepalive_and_commands():
    twin = make_twin(ball_kind="marker_set", ball_names=("red", "blue"), version=(3, 1))
    with (
        serve(twin) as server,
        NatNetClient(command_port=server.command_port, keepalive_interval=0.05) as client,
    ):
        client.connect()
        assert client.version == (3, 1)  # NatNet 3: no Bitstream question asked
        balls = client.watch_balls(("red", "blue"))
        assert [a.kind for a in balls.assets] == ["marker_set", "marker_set"]
        assert client.command("FrameRate").value == RATE
        assert client.command("Bitstream").text == "Bitstream,3.1"
        assert client.command("TimelinePlay").code == 0  # Motive's command; the twin plays already
        assert client.command("StartRecording") == msg.Empty(msg.NAT_UNRECOGNIZED_REQUEST)
        player = Player(server, twin.frame_at, len(twin))
        frames = collect(client, len(twin))
        player.wait()
        tracks = tracks_from_named_frames(frames, balls)
        assert np.array_equal(tracks.observed, twin.visible)
        assert client.stats.keepalives >= 1 and server.stats.by_message["Empty(10)"] >= 1
        client.request_frame()  # the latest frame again: a duplicate of the last one received, dropped
        for _ in range(100):
            if client.stats.duplicates:
                break
            client.recv(0.05)
        assert client.stats.duplicates == 1
    assert server.stats.by_message.get("Empty(6)") == 1


def test_set_bitstream_version_and_a_version_change_nobody_announced():
    twin = make_twin()
    with serve(twin) as server, NatNetClient(command_port=server.command_port) as client:
        client.connect()
        client.set_bitstream_version((4, 0))
        assert server.version == client.version == (4, 0)
        server.send_frame(twin.frame(0))
        assert client.recv(5.0).version == (4, 0)
        server.set_version((4, 1))  # e.g. another client asked for it: 4.1 frames do not parse as 4.0
        frames = []
        for k in range(1, 200):
            server.send_frame(twin.frame(k))
            frame = client.recv(0.05)
            frames += [frame] if frame is not None else []
            if frames and frames[-1].version == (4, 1):
                break
        assert client.version == (4, 1) and client.stats.renegotiations >= 1
        assert frames[-1].version == (4, 1) and client.stats.version_changes >= 2
        assert client.command("Bitstream,2.9").code == 1  # the server refuses what it cannot stream
        assert server.version == (4, 1)


def test_connect_to_a_silent_server_times_out_naming_host_and_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))  # receives NAT_CONNECT, never answers
        port = silent.getsockname()[1]
        with NatNetClient(command_port=port, timeout=0.3) as client:
            with pytest.raises(NatNetTimeout, match=f"127.0.0.1:{port} within 0.3 s"):
                client.connect()
            with pytest.raises(Exception, match="connect"):
                client.model_definitions()


def test_malformed_replies_are_counted_not_believed():
    """A fake server answers NAT_CONNECT with a truncated NAT_SERVERINFO, then garbage, then a real one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fake:
        fake.bind(("127.0.0.1", 0))
        fake.settimeout(5.0)
        info = msg.encode_message(msg.ServerInfo("fake", (1, 0, 0, 0), (4, 1, 0, 0)))

        def answer():
            _, address = fake.recvfrom(1000)
            for reply in (info[:100], b"\x05\x00", bytes(range(256)) * 3):
                fake.sendto(reply, address)
            _, address = fake.recvfrom(1000)
            fake.sendto(info, address)

        helper = threading.Thread(target=answer)
        helper.start()
        with NatNetClient(command_port=fake.getsockname()[1], timeout=3.0) as client:
            assert client.connect().application == "fake"
            assert (
                client.stats.bad >= 2
                and "server_info" in str(client.stats.last_error)
                or client.stats.bad >= 2
            )
        helper.join()


def test_renamed_ball_and_model_change_mid_session():
    twin = make_twin(ball_names=("left", "right"))
    with serve(twin) as server, NatNetClient(command_port=server.command_port) as client:
        client.connect()
        with pytest.raises(BallModelError, match=r"'ball1'.*rigid bodies \['left', 'right'\]"):
            client.watch_balls()
        client.watch_balls(("left", "right"))
        server.send_frame(twin.frame(0))
        assert client.recv(5.0) is not None
        server.model_definitions = ModelDefinitions(
            (MarkerSetDescription("all"), twin.model_definitions().rigid_bodies[0])
        )
        server.send_frame(dataclasses.replace(twin.frame(1), params=0x02))  # "tracked models changed"
        with pytest.raises(BallModelError, match="changed mid-session.*'right'"):
            for _ in range(50):
                client.recv(5.0)
        assert client.stats.model_changes == 1


def inject(client, packets):
    """Send datagrams to the client's command socket from 127.0.0.1 (the server's address)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for packet in packets:
            tx.sendto(packet, client.address)


def test_duplicated_out_of_order_and_restarted_streams():
    twin = make_twin()
    with serve(twin) as server, NatNetClient(command_port=server.command_port) as client:
        client.connect()
        frame = twin.frame
        numbers = [10, 10, 12, 11, 12, 13]
        inject(client, [encode_frame(dataclasses.replace(frame(n), frame_number=n)) for n in numbers])
        got = [f.frame_number for f in collect(client, 4)]
        assert got == [10, 12, 11, 13]
        assert (client.stats.duplicates, client.stats.out_of_order) == (2, 1)
        # the server restarts: its frame numbers start again at 1
        restart = [
            encode_frame(dataclasses.replace(frame(n), frame_number=n + RESTART_FRAMES + 100))
            for n in range(3)
        ]
        inject(client, restart + [encode_frame(frame(1))])
        collect(client, 4)
        assert client.stats.restarts == 1


def test_server_restart_on_the_same_port_is_survived_in_unicast():
    twin = make_twin()
    first = serve(twin)
    port = first.command_port
    with NatNetClient(command_port=port, reconnect_after=0.1) as client:
        client.connect()
        first.send_frame(twin.frame(5))
        assert client.recv(5.0).frame_number == 6
        first.close()
        with serve(twin, command_port=port, version=(3, 1)) as second:  # a fresh Motive: no clients yet
            got = None
            for _ in range(100):  # the client reconnects when unicast frames stop; frames then flow
                second.send_frame(twin.frame(0))
                got = client.recv(0.1)
                if got is not None and got.version == (3, 1):
                    break
            assert got is not None and got.frame_number == 1 and client.stats.reconnects >= 1
            assert client.version == (3, 1)


def test_floods_do_not_stop_client_or_server():
    twin = make_twin()
    with (
        serve(twin, max_requests_per_second=100) as server,
        NatNetClient(command_port=server.command_port, queue_frames=100) as client,
    ):
        client.connect()
        rng = np.random.default_rng(0)
        junk = [rng.integers(0, 256, rng.integers(0, 300)).astype(np.uint8).tobytes() for _ in range(3000)]
        inject(client, junk + [encode_frame(twin.frame_at(k)) for k in range(500)])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for _ in range(3000):
                tx.sendto(
                    msg.encode_message(msg.Empty(msg.NAT_REQUEST_MODELDEF)),
                    ("127.0.0.1", server.command_port),
                )
        frames = collect(client, 100, timeout=2.0)
        assert 0 < len(frames) <= 100 and client.stats.dropped > 0
        assert server.stats.flooded > 0
        with NatNetClient(command_port=server.command_port) as other:  # still answers
            assert other.connect().application == "jugglelib natnet-twin"
            assert other.model_definitions() == twin.model_definitions()


def test_unicast_clients_that_stop_keeping_alive_are_dropped():
    twin = make_twin()
    with serve(twin, client_timeout=0.2) as server, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.bind(("127.0.0.1", 0))
        raw.settimeout(5.0)
        raw.sendto(msg.encode_message(msg.Connect()), ("127.0.0.1", server.command_port))
        assert isinstance(msg.parse_message(raw.recv(1000)), msg.ServerInfo)
        assert server.clients == [raw.getsockname()]
        raw.recv  # noqa: B018 - no keep-alive is sent from here on
        deadline_frames = [server.send_frame(twin.frame(k)) for k in range(3)]
        assert deadline_frames[0] == 1
        with NatNetClient(command_port=server.command_port, keepalive_interval=0.05) as client:
            client.connect()
            # the silent raw client expires; the keeping-alive one stays
            for _ in range(200):
                if server.clients == [client.address]:
                    break
                client.recv(0.02)
            assert server.clients == [client.address] and server.stats.clients_dropped >= 1


# ------------------------------------------------------------------------------- OptiTrack's client


@pytest.mark.parametrize("version", [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)])
def test_official_client_reads_the_twin_in_unicast(version):
    """OptiTrack's Python client, unmodified, connects to the twin in unicast, keeps it alive and reads its
    frames and model definitions: frame numbers, markers, rigid bodies and names as the twin sent them.
    Every version, except where natnetsdk 4.1.1 itself cannot: NatNet 4.0 frames (it reads the 4.1
    precision timestamp for any 4.x: test_official_client_cannot_read_4_0_frames) and 4.2 descriptions
    (it predates 4.2's rotation offset, and its command thread dies on them)."""
    twin = make_twin(dropouts=Dropouts(packet_loss=0.05, spurious=0.3), seed=3, version=version)
    with serve(twin) as server:
        peer = OfficialPeer(server.command_port)
        peer.start()
        try:
            assert peer.poll(lambda: server.clients and peer.client.connected())
            assert peer.client.get_application_name() == "jugglelib natnet-twin"
            assert peer.client.get_nat_net_version_server() == [*version, 0, 0]
            if version == (4, 2):
                peer.definitions.append(None)  # not asked: see the docstring
            else:
                peer.request_model_definitions()
            assert peer.wait(lambda: peer.definitions)
            if version == (4, 0):
                assert peer.definitions[0].rigid_body_list[0].sz_name.decode() == "ball1"
                return
            player = Player(server, twin.frame_at, len(twin))
            assert peer.wait(lambda: len(peer.frames) >= int(twin.sent.sum()), 20.0)
            player.wait()
        finally:
            peer.stop()
    (dd,) = peer.definitions
    if dd is not None:
        assert [r.sz_name.decode() for r in dd.rigid_body_list] == ["ball1", "ball2"]
        assert [(r.id_num, r.parent_id) for r in dd.rigid_body_list] == [(1, -1), (2, -1)]
        assert [m.marker_set_name.decode() for m in dd.marker_set_list] == ["all"]
        names = [[m.marker_name for m in r.rb_marker_list] for r in dd.rigid_body_list]
        assert names == ([["ball1_marker"], ["ball2_marker"]] if version >= (4, 0) else [[""], [""]])
    sent = [k for k in range(len(twin)) if twin.sent[k]]
    assert [f.prefix_data.frame_number for f in peer.frames] == [twin.first_frame + k for k in sent]
    for data, k in zip(peer.frames, sent, strict=True):
        want = expected(twin, [twin.frame(k)])[0]
        assert [(b.id_num, b.pos, b.tracking_valid) for b in data.rigid_body_data.rigid_body_list] == [
            (b.id, b.position, b.tracking_valid) for b in want.rigid_bodies
        ]
        assert [(m.id_num, m.pos) for m in data.labeled_marker_data.labeled_marker_list] == [
            (m.id, m.position) for m in want.labeled_markers
        ]
        assert [s.model_name.decode() for s in data.marker_set_data.marker_data_list] == ["all"]
        assert data.suffix_data.timestamp == want.timestamp
    assert server.stats.by_message.get("Empty(10)", 0) >= 1  # it kept the subscription alive


NETNS_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    from natnet_peer import OfficialPeer
    from jugglelib.tracking.server import NatNetServer, Player
    from jugglelib.tracking.twin import NatNetTwin
    balls = np.zeros((120, 2, 3)); balls[:, 0, 2] = 1.0; balls[:, 1, 2] = np.linspace(2.7, 1.2, 120)
    twin = NatNetTwin(balls, 240.0)
    with NatNetServer(command_port=0, data_port=15111, multicast_group="239.255.42.99",
                      model_definitions=twin.model_definitions(), rate=240.0) as server:
        peer = OfficialPeer(server.command_port, multicast=True, local="0.0.0.0")
        peer.start(data_port=15111)
        try:
            assert peer.poll(peer.client.connected)
            player = Player(server, twin.frame_at, len(twin))
            peer.wait(lambda: len(peer.frames) >= len(twin), 10.0)
            player.wait()
        finally:
            peer.stop()
    print(json.dumps([f.prefix_data.frame_number for f in peer.frames]))
    """
)


def test_official_client_reads_the_twin_in_multicast_in_a_network_namespace(tmp_path):
    """Multicast for OptiTrack's client needs its data socket bound to 0.0.0.0 and a multicast route on the
    loopback interface: a network namespace of the test's own gives both."""
    ip = shutil.which("ip")
    if ip is None or os.geteuid() != 0:
        pytest.skip("needs root and iproute2 to make a network namespace")
    name = f"jl-natnet-{os.getpid()}"
    made = subprocess.run([ip, "netns", "add", name], capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"network namespaces are not permitted here: {made.stderr.strip()}")
    try:
        for command in (
            ["link", "set", "lo", "up"],
            ["link", "set", "lo", "multicast", "on"],
            ["route", "add", "224.0.0.0/4", "dev", "lo"],
        ):
            subprocess.run([ip, "netns", "exec", name, ip, *command], check=True, capture_output=True)
        script = tmp_path / "peer.py"
        script.write_text(NETNS_SCRIPT)
        tests = os.path.dirname(__file__)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.environ.get("PYTHONPATH", ""), tests])}
        run = subprocess.run(
            [ip, "netns", "exec", name, sys.executable, str(script), tests],
            capture_output=True,
            text=True,
            timeout=120,
            env=env,
        )
        assert run.returncode == 0, run.stderr[-3000:]
        numbers = __import__("json").loads(run.stdout.strip().splitlines()[-1])
        assert numbers == list(range(1, 121))
    finally:
        subprocess.run([ip, "netns", "del", name], capture_output=True)


def test_official_client_cannot_read_4_0_frames():
    """The known bug of natnetsdk 4.1.1: it reads the 4.1 precision timestamp for any major >= 4, so a 4.0
    frame's params are read past its end (jugglelib reads 4.0 correctly)."""
    natnetsdk = pytest.importorskip("natnetsdk.NatNetClient")
    packet = encode_frame(Frame(3, timestamp=1.0, params=1), (4, 0))
    with pytest.raises(struct.error):
        natnetsdk.NatNetClient()._NatNetClient__unpack_mocap_data(packet[4:], len(packet) - 4, 4, 0)


def test_official_client_reads_the_bitstream_answer_and_keeps_reading():
    """natnetsdk splits the answer to "Bitstream" on "," and "." and int()s the parts (its
    ``__unpack_bitstream_info``): the twin's answer, without a NUL, sets its stream version, and its
    command thread (which also reads the unicast frames) goes on. With a NUL, int("1\\0") would kill it."""
    twin = make_twin()
    with serve(twin) as server:
        peer = OfficialPeer(server.command_port)
        peer.start()
        try:
            assert peer.poll(lambda: server.clients and peer.client.connected())
            server.set_version((3, 1))  # as after another client's Bitstream,3.1
            peer.client.send_command("Bitstream")
            assert peer.poll(lambda: peer.client.get_nat_net_version_server()[:2] == [3, 1])
            assert peer.client.command_thread.is_alive()
            server.set_version((4, 1))  # what it reads frames in: the version it connected with
            player = Player(server, twin.frame_at, 20)
            assert peer.wait(lambda: len(peer.frames) >= 5)
            player.wait()
        finally:
            peer.stop()


def test_the_client_follows_a_bitstream_answer_without_nul():
    """jugglelib's client reads Motive's Bitstream answer with or without its NUL (the twin sends none)."""
    twin = make_twin(version=(4, 2))
    with serve(twin, version=(4, 1)) as server, NatNetClient(command_port=server.command_port) as client:
        server.set_version((4, 2))  # NAT_SERVERINFO says so too; the answer must agree
        assert client.connect().natnet_version[:2] == (4, 2) and client.version == (4, 2)
        assert client.command("Bitstream") == msg.Response(text="Bitstream,4.2")
        assert client.command("Bitstream").nul is False
        server.set_version((4, 0))
        client._follow_bitstream(2.0)
        assert client.version == (4, 0)
