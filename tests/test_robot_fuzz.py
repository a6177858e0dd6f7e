"""Fuzzing the live endpoints: raw frames to a real ``serve --sim --fast`` process, datagrams to a receiver.

Every frame goes over loopback with an allowed CURVE key to the main socket (or the stop socket) of one
server process, and every one must get exactly one reply, within a bound, that is a well-formed protocol
reply: ``ok``, or an error whose code is one of the documented client errors (never ``internal``) with a
message. After the fuzzing the same server still serves a normal ``get_state`` and its log holds no
traceback. The NatNet receiver gets random and mutated datagrams on a UDP socket and must count each bad
one and go on receiving. ``HYPOTHESIS_PROFILE=soak`` runs each fuzz test with 10,000 cases.
"""

import math
import socket
import struct
import uuid

import msgpack
import numpy as np
import pytest
import zmq
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jugglelib.policy import demo_pattern
from jugglelib.robot.client import Credentials
from jugglelib.robot.local import LocalServer
from jugglelib.robot.protocol import (
    ERROR_CODES,
    LEASE_OPERATIONS,
    MAX_MESSAGE_BYTES,
    OPERATIONS,
    PROTOCOL,
    PROTOCOL_VERSION,
    BadRequestError,
    decode_reply,
    encode_request,
    pack,
)
from jugglelib.tracking import NatNetReceiver
from jugglelib.tracking.natnet import Frame, LabeledMarker, NatNetError, encode_frame

POLICY = demo_pattern()
REPLY_TIMEOUT = 40.0  # s: longer than the longest reply a request may ask the server to hold (30 s)
#: what a well-formed request may be refused with; "internal" (a server bug) never
CLIENT_ERRORS = frozenset(ERROR_CODES) - {"internal"}
DTYPES = ["<f8", "<f4", "<i8", "<i4", "<i2", "|i1", "<u8", "<u4", "<u2", "|u1", "|b1"]


# ---- the server, a controlling client (for its lease) and a raw DEALER -----------------------------


@pytest.fixture(scope="module")
def server():
    with LocalServer(fast=True, args=["--lease-ttl", "5.0"]) as srv:
        yield srv


@pytest.fixture(scope="module")
def controller(server):
    """Holds the lease (with its heartbeat) so fuzzed motion requests can carry a valid lease id."""
    with server.client(name="fuzz-controller", lease_wait=7.0) as robot:
        robot.move_to(POLICY.start_position)
        yield robot


class Raw:
    """A DEALER with an allowed key that sends any frames and reads the single reply."""

    def __init__(self, context: zmq.Context, endpoint: str, credentials: Credentials):
        self._context, self._endpoint, self._credentials = context, endpoint, credentials
        self.sock = None
        self.reset()

    def reset(self) -> None:
        if self.sock is not None:
            self.sock.close(linger=0)
        self.sock = self._context.socket(zmq.DEALER)
        self.sock.linger = 0
        self._credentials.apply(self.sock)
        self.sock.connect(self._endpoint)

    def exchange(self, frames: list[bytes], timeout: float = REPLY_TIMEOUT, *, prefix: tuple = ()):
        """Send ``frames``; the reply must come within ``timeout`` s as ``prefix`` + one protocol reply."""
        self.sock.send_multipart(frames)
        assert self.sock.poll(int(timeout * 1000)), f"no reply within {timeout} s to {frames!r:.300}"
        data = self.sock.recv_multipart()
        assert tuple(data[:-1]) == prefix, f"a reply is one frame after {prefix}, got {len(data)} frames"
        return decode_reply(data[-1])  # raises if the reply is not a protocol reply


@pytest.fixture(scope="module")
def raw(server):
    context = zmq.Context()
    credentials = Credentials.from_folder(server.keys)
    main = Raw(context, server.endpoint, credentials)
    stop = Raw(context, server.stop_endpoint, credentials)
    yield main, stop
    context.destroy(linger=0)


def _check(reply, request_id: str | None = None) -> None:
    """A reply is ok, or a documented client error with a message; never a server error. It carries the
    request's id, or "" for a message that cannot be decoded (a malformed array or a map key that is no string)."""
    if request_id is not None:
        assert reply.id == request_id or (reply.id == "" and reply.error.code == "bad_request"), reply
    if not reply.ok:
        assert reply.error.code in CLIENT_ERRORS, f"{reply.error.code}: {reply.error.message}"
        assert reply.error.message.strip()


@pytest.fixture(autouse=True)
def still_serving(server, controller):
    """After every test here: the server is alive, answers get_state, and logged no traceback meanwhile."""
    start = len(server.log())
    yield
    assert server.running, f"the server died; its log:\n{server.log()[-3000:]}"
    state = controller.get_state()
    assert state.mode in ("hold", "moving", "executing", "stopped") and np.all(np.isfinite(state.q))
    logged = server.log()[start:]
    assert "Traceback" not in logged, logged[logged.find("Traceback") - 500 :][:3000]


# ---- strategies ------------------------------------------------------------------------------------

NASTY_FLOATS = st.sampled_from(
    [math.nan, math.inf, -math.inf, -0.0, 1e308, -1e308, 5e-324, 2.0**53 + 1, -1.0, 1e-9]
)
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**64 - 1),
    st.floats(),
    NASTY_FLOATS,
    st.text(max_size=30),
    st.binary(max_size=30),
)
#: the wire form of an array, with any (also impossible) dtype, shape and data
ndarray_maps = st.fixed_dictionaries(
    {
        "__ndarray__": st.one_of(st.just(1), scalars),
        "dtype": st.one_of(st.sampled_from([*DTYPES, "|O", "<c16", ">f8", "<U4", "|V8", "<M8"]), scalars),
        "shape": st.one_of(st.lists(st.integers(-3, 2**62), max_size=4), scalars),
        "data": st.one_of(st.binary(max_size=80), scalars),
    }
)
#: real arrays of every dtype the protocol carries, NaN and infinities included
arrays = hnp.arrays(
    dtype=st.sampled_from(DTYPES),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5),
)


def _nested(leaves, keys):
    return st.recursive(
        leaves,
        lambda children: st.one_of(
            st.lists(children, max_size=4), st.dictionaries(keys, children, max_size=4)
        ),
        max_leaves=12,
    )


#: anything msgpack carries: also maps with int keys and malformed arrays, which no request may hold
values = _nested(
    st.one_of(scalars, ndarray_maps, arrays), st.one_of(st.text(max_size=12), st.integers(-5, 5))
)
#: map keys a request may use: any string but the marker of an array map
map_keys = st.text(max_size=12).filter(lambda name: name != "__ndarray__")
#: what a request may hold (string keys, well-formed arrays), with values of every type and size
clean_values = _nested(st.one_of(scalars, arrays), map_keys)


def _mostly(good, bad):
    """``good`` three times in four, else a draw of ``bad``."""
    return st.integers(0, 3).flatmap(lambda i: bad if i == 0 else st.just(good))


@st.composite
def envelopes(draw):
    """A request map whose every envelope field may be missing, of the wrong type or out of range."""
    fields = {
        "protocol": _mostly(PROTOCOL, st.one_of(st.text(max_size=20), clean_values)),
        "version": _mostly(PROTOCOL_VERSION, st.one_of(st.integers(-(2**63), 2**64 - 1), clean_values)),
        "id": _mostly("request-1", st.one_of(st.text(max_size=200), clean_values)),
        "op": st.one_of(st.sampled_from(OPERATIONS), st.text(max_size=12), clean_values),
        "body": st.one_of(st.dictionaries(map_keys, clean_values, max_size=4), clean_values),
    }
    message = {name: draw(s) for name, s in fields.items() if draw(st.integers(0, 9)) > 0}
    message.update(draw(st.dictionaries(map_keys, clean_values, max_size=2)))
    return message


def _same(value, expected) -> bool:
    """``value`` is ``expected`` with its type (1.0 and True are not the version 1; arrays compare False)."""
    return type(value) is type(expected) and value == expected


def _doc_paths(node, path=()):
    yield path
    if isinstance(node, dict):
        for key, child in node.items():
            yield from _doc_paths(child, (*path, key))
    elif isinstance(node, list):
        for i, child in enumerate(node):
            yield from _doc_paths(child, (*path, i))


TRAJECTORY = {"policy": POLICY.to_dict(), "duration": 0.5}
TRAJECTORY_PATHS = [p for p in _doc_paths(TRAJECTORY) if p]
leaf_values = st.one_of(
    NASTY_FLOATS,
    st.floats(-10, 10),
    st.floats(0.0, 1e-3),
    st.integers(-3, 3),
    clean_values,
    hnp.arrays(float, 4, elements=st.floats(allow_nan=True)),
    st.lists(st.floats(), max_size=6),
)


@st.composite
def trajectories(draw):
    """The reference trajectory with one to three of its fields replaced by nonsense or deleted."""
    doc = msgpack.unpackb(msgpack.packb(TRAJECTORY))  # a deep copy
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(TRAJECTORY_PATHS))
        parent = doc
        try:
            for step in path[:-1]:
                parent = parent[step]
            if isinstance(parent, dict) and draw(st.booleans()):
                parent.pop(path[-1], None)
            else:
                parent[path[-1]] = draw(leaf_values)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier edit removed or replaced this part
    return doc


def _either(good, bad=None):
    """A well-formed value mostly, else nonsense (malformed arrays and int keys included, now and then)."""
    return _mostly(
        good, st.one_of(clean_values, values) if bad is None else st.one_of(bad, clean_values, values)
    )


rollout_keys = st.fixed_dictionaries(
    {},
    optional={
        "session": _either("fuzz", st.text(max_size=40)),
        "episode": _either(0, st.integers(-(2**63), 2**64 - 1)),
        "index": st.one_of(st.integers(0, 10**6), clean_values),
        "attempt": _either(0, st.integers(-(2**63), 2**64 - 1)),
        "trajectory_hash": _either("0" * 64, st.text(max_size=70)),
    },
)
body_fields = {
    "client": st.one_of(st.text(max_size=200), clean_values),
    "lease_id": st.one_of(st.text(max_size=70), clean_values),
    "q": st.one_of(
        hnp.arrays(float, 4, elements=st.floats(allow_nan=True)),
        st.lists(st.floats(-1.5, 1.5), min_size=4, max_size=4),  # some are valid targets: moves
        st.lists(st.floats(), max_size=6),
        ndarray_maps,
        values,
    ),
    "max_velocity": st.one_of(NASTY_FLOATS, st.floats(0.0, 2.0), clean_values),
    "wait": st.one_of(NASTY_FLOATS, st.floats(-1.0, 0.2), st.floats(29.0, 31.0), clean_values),
    "key": st.one_of(rollout_keys, values),
    "trajectory": st.one_of(trajectories(), values),
    "job_id": st.one_of(st.sampled_from(["move-1", "move-2"]), st.text(max_size=200), clean_values),
}


@st.composite
def requests(draw, lease_id: str):
    """A valid envelope around a body of the fields the operations read, each good or bad, plus others."""
    op = draw(st.sampled_from(OPERATIONS))
    chosen = draw(st.lists(st.sampled_from(sorted(body_fields)), unique=True))
    body = {name: draw(body_fields[name]) for name in chosen}
    # the real lease for the operations that need it (never for release: it would end it)
    if op in LEASE_OPERATIONS and op != "release" and draw(st.booleans()):
        body["lease_id"] = lease_id
    body.update(draw(st.dictionaries(map_keys, clean_values, max_size=2)))
    return {"protocol": PROTOCOL, "version": PROTOCOL_VERSION, "id": uuid.uuid4().hex, "op": op, "body": body}


# ---- the main socket -------------------------------------------------------------------------------


@given(data=st.binary(max_size=2048))
def test_random_bytes_are_answered(raw, data):
    main, _ = raw
    _check(main.exchange([data]))


@given(message=values)
def test_random_msgpack_values_are_refused_as_bad_requests(raw, message):
    main, _ = raw
    reply = main.exchange([pack(message)])
    if not (isinstance(message, dict) and _same(message.get("protocol"), PROTOCOL)):
        assert not reply.ok and reply.error.code == "bad_request"
    _check(reply)


@given(message=envelopes())
def test_malformed_envelopes_name_the_field_and_other_versions_are_refused(raw, controller, message):
    """... except a stop, which is obeyed whatever its envelope (docs/robot-protocol.md, section 7)."""
    main, _ = raw
    reply = main.exchange([pack(message)])
    rid = message.get("id")
    readable = isinstance(rid, str) and 0 < len(rid) <= 128
    op = message.get("op")
    stop = isinstance(op, str) and op == "stop"  # a str, or the Operation (a StrEnum) packed as one
    _check(reply, rid if isinstance(rid, str) and (readable or not stop) else "")
    version = message.get("version")
    if stop:
        assert reply.ok and {"aborted", "held"} <= set(reply.body)
        assert controller.get_state().mode == "stopped"
        controller.acknowledge_stop()
    elif not _same(message.get("protocol"), PROTOCOL):
        assert reply.error.code == "bad_request" and "field protocol" in reply.error.message
    elif not _same(version, PROTOCOL_VERSION):
        assert reply.error.code == "version_mismatch"
        assert reply.error.details["server_version"] == PROTOCOL_VERSION
        assert "client_version" in reply.error.details
    elif not (isinstance(rid, str) and 0 < len(rid) <= 128):
        assert reply.error.code == "bad_request" and "field id" in reply.error.message
    elif not (isinstance(message.get("op"), str) and message["op"] in OPERATIONS):
        assert reply.error.code == "bad_request" and "field op" in reply.error.message


@given(data=st.data())
def test_requests_with_bad_fields_get_clear_errors_and_nothing_moves_to_nonsense(raw, controller, data):
    main, _ = raw
    message = data.draw(requests(controller.lease_id))
    reply = main.exchange([pack(message)])
    _check(reply, message["id"])
    state = controller.get_state()
    assert np.all(np.isfinite(state.q)) and np.all(np.isfinite(state.qd))


@given(trajectory=trajectories())
def test_mutated_trajectories_are_validated_or_refused_as_bad_trajectories(raw, trajectory):
    main, _ = raw
    rid = uuid.uuid4().hex
    reply = main.exchange([encode_request("validate", {"trajectory": trajectory}, rid)])
    _check(reply, rid)
    assert reply.ok or reply.error.code == "bad_trajectory"
    if reply.ok:
        assert isinstance(reply.body["safe"], bool) and len(reply.body["trajectory_hash"]) == 64


def test_an_array_inside_a_policy_document_is_a_bad_trajectory_naming_the_field(raw):
    main, _ = raw
    trajectory = msgpack.unpackb(msgpack.packb(TRAJECTORY))
    trajectory["policy"]["joint_names"][1] = np.zeros(2)  # msgpack carries arrays; JSON (a policy) does not
    reply = main.exchange([encode_request("validate", {"trajectory": trajectory}, "r")])
    assert not reply.ok and reply.error.code == "bad_trajectory"
    assert "body.trajectory.policy.joint_names[1] must be a JSON value" in reply.error.message


@given(array=arrays)
def test_a_move_target_must_be_four_finite_numbers(raw, controller, array):
    """NaN arrays, other shapes: refused (naming body.q, or busy, or outside the range), never a move there."""
    main, _ = raw
    rid = uuid.uuid4().hex
    reply = main.exchange([encode_request("move_to", {"lease_id": controller.lease_id, "q": array}, rid)])
    _check(reply, rid)
    if array.shape != (4,) or not np.all(np.isfinite(array.astype(float))):
        assert not reply.ok
        assert reply.error.code != "bad_request" or "body.q" in reply.error.message


@given(array=ndarray_maps)
def test_malformed_arrays_anywhere_are_answered(raw, array):
    main, _ = raw
    rid = uuid.uuid4().hex
    reply = main.exchange([encode_request("get_state", {"nested": [{"x": array}]}, rid)])
    _check(reply, rid)


@given(frames=st.lists(st.binary(max_size=64), min_size=2, max_size=4))
def test_multipart_messages_are_refused_as_bad_requests(raw, frames):
    main, _ = raw
    reply = main.exchange(frames, prefix=(b"",) if frames[0] == b"" else ())  # a REQ's delimiter: kept
    assert not reply.ok and reply.error.code == "bad_request" and "one frame" in reply.error.message


def test_an_oversize_message_is_dropped_by_the_transport_and_the_client_refuses_to_send_one(server, raw):
    main, _ = raw
    main.sock.send(b"\x00" * (MAX_MESSAGE_BYTES + 1))
    assert not main.sock.poll(500), "an oversize message must not be answered (ZeroMQ drops it)"
    main.reset()
    rid = uuid.uuid4().hex
    assert main.exchange([encode_request("get_state", {}, rid)]).ok  # the server goes on serving
    with server.client(name="big", control=False) as robot:
        with pytest.raises(BadRequestError, match=r"more than the 1048576 bytes") as info:
            robot.request("validate", {"blob": b"x" * MAX_MESSAGE_BYTES})
        assert "nothing was sent" in str(info.value)
        assert np.all(np.isfinite(robot.get_state().q))  # and the client goes on too


# ---- the stop socket -------------------------------------------------------------------------------


@given(data=st.one_of(st.binary(max_size=512), envelopes().map(pack)))
def test_the_stop_socket_obeys_anything_as_a_stop(raw, controller, data):
    """Every message on the stop socket is a stop (docs/robot-protocol.md, section 7): answered ok, latched;
    what was malformed is listed as warnings, never a reason to ignore it."""
    _, stop = raw
    reply = stop.exchange([data])
    _check(reply)
    assert reply.ok and {"aborted", "held"} <= set(reply.body) <= {"aborted", "held", "warnings"}
    state = controller.get_state()
    assert state.mode == "stopped" and state.stop.source == "stop"
    controller.acknowledge_stop()


# ---- the NatNet receiver on a live UDP socket --------------------------------------------------------


@pytest.fixture(scope="module")
def receiver():
    with NatNetReceiver(0) as rx:
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        yield rx, sender
        sender.close()


SENTINEL = Frame(frame_number=424242, labeled_markers=(LabeledMarker(1, (0.1, 0.2, 1.5), 0.075),))
GOOD = encode_frame(Frame(frame_number=7, labeled_markers=SENTINEL.labeled_markers))


@st.composite
def datagrams(draw):
    if draw(st.booleans()):
        return draw(st.binary(max_size=1500))
    packet = bytearray(GOOD)  # a valid frame with a few bytes overwritten and maybe cut or extended
    for at, value in draw(st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=6)):
        packet[at % len(packet)] = value
    cut = draw(st.integers(0, len(packet)))
    return bytes(packet[:cut]) + draw(st.binary(max_size=16))


@given(datagram=datagrams())
def test_the_receiver_counts_bad_datagrams_and_keeps_receiving(receiver, datagram):
    rx, sender = receiver
    before = (rx.packets, rx.frames, rx.bad, rx.skipped)
    sender.sendto(datagram, ("127.0.0.1", rx.port))
    sender.sendto(encode_frame(SENTINEL), ("127.0.0.1", rx.port))
    frames = []
    while not frames or frames[-1].frame_number != SENTINEL.frame_number:
        frame = rx.recv(timeout=5.0)
        assert frame is not None, "the receiver stopped delivering frames"
        frames.append(frame)
    packets, good, bad, skipped = (
        now - was for now, was in zip((rx.packets, rx.frames, rx.bad, rx.skipped), before, strict=True)
    )
    assert packets == 2 and good == len(frames) and good + bad + skipped == 2
    if bad:
        assert isinstance(rx.last_error, NatNetError) and rx.last_error.field
    if len(datagram) >= 4 and struct.unpack_from("<H", datagram)[0] != 7:
        assert skipped == 1  # another message id: skipped, not an error
