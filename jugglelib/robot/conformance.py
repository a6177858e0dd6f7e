"""A conformance suite for any robot server: docs/robot-protocol.md checked against a running server.

``python -m jugglelib conformance ENDPOINT --keys DIR`` (or :func:`run`) talks to the server over raw
ZeroMQ sockets, so it depends on nothing of jugglelib's server, and prints one row per rule with the
section of the protocol document it checks (section 13 there describes the suite).

* By default nothing moves: no ``move_to`` and no ``execute`` is sent. The suite needs the lease (the
  robot must be free) and leaves the server unlatched.
* ``motion=True`` adds the rules that need the arm to move: slow moves to the start pose of the public
  reference pattern and short rollouts of it.

Every request has a deadline (``timeout``), so a server that does not answer fails a rule instead of
hanging the suite. A rule whose precondition is not met (a server without CURVE has no authentication to
check) is skipped with the reason.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Literal

import numpy as np
import zmq

from jugglelib import validate
from jugglelib.policy import JugglingPolicy, demo_pattern
from jugglelib.robot.client import Credentials
from jugglelib.robot.protocol import (
    MAX_MESSAGE_BYTES,
    MAX_WAIT,
    MODES,
    PROTOCOL,
    PROTOCOL_VERSION,
    RESULTS_KEPT,
    STATE_TOPIC,
    ErrorCode,
    Operation,
    RolloutKey,
    ServerInfo,
    encode_request,
    pack,
    trajectory_document,
    unpack,
)

Outcome = Literal["pass", "fail", "skip"]
SILENCE = 1.0  # s: how long a refused client is listened to for a reply that must not come
LATCH_HOLD = 8.0  # s: how long a latched stop is watched, through lease changes, for clearing by itself
STOP_REPLY = 1.0  # s: a stop's reply bound: it waits up to 0.5 s for the job to confirm (section 7), + slack
AT_REST = 0.05  # rad/s: the arm is at rest (the start check's velocity tolerance in the reference server)
REST_WITHIN = 2.0  # s after a stop's reply by which the arm must be at rest (the PD settles in ~0.3 s)
RATE_BAND = (0.8, 1.25)  # the state stream's measured rate against state_rate
#: versions a server of version 2 must refuse: the neighbours, extremes, other types, none at all
_MISSING = object()
WRONG_VERSIONS = (0, 1, PROTOCOL_VERSION + 1, 255, -1, 2**40, True, False, float(PROTOCOL_VERSION))
WRONG_VERSIONS += (str(PROTOCOL_VERSION), None, _MISSING)
#: ServerInfo fields (section 4) every hello reply must carry
_INFO_FIELDS = tuple(ServerInfo.__dataclass_fields__)
_STATE_FIELDS = ("time", "q", "qd", "mode", "job", "fault", "executions", "lease_holder", "seq", "wall_time")
_STATE_FIELDS += ("stop", "needs_move")


@dataclass(frozen=True)
class Check:
    """One row of the table: a rule, the section of the document, and what happened."""

    rule: str
    section: str
    outcome: Outcome
    note: str = ""


class Failed(AssertionError):
    """A rule is broken; the message says how."""


class Skipped(Exception):
    """A rule cannot be checked here; the message says why."""


def _expect(condition: bool, message: str) -> None:
    if not condition:
        raise Failed(message)


# --------------------------------------------------------------------------------------------------
# Raw sockets with deadlines
# --------------------------------------------------------------------------------------------------


class Peer:
    """A DEALER to one endpoint, with or without CURVE credentials; every exchange has a deadline."""

    def __init__(self, context: zmq.Context, endpoint: str, credentials: Credentials | None, timeout: float):
        self.sock = context.socket(zmq.DEALER)
        self.sock.linger = 0
        if credentials is not None:
            credentials.apply(self.sock)
        self.sock.connect(endpoint)
        self.timeout = timeout

    def send(self, *frames: bytes) -> None:
        self.sock.send_multipart(list(frames))

    def receive(self, timeout: float | None = None) -> list[bytes] | None:
        """The next message, or None if nothing arrives within ``timeout`` s."""
        if not self.sock.poll(int(1000 * (self.timeout if timeout is None else timeout))):
            return None
        return self.sock.recv_multipart()

    def exchange(self, data: bytes, *, timeout: float | None = None, what: str = "the request") -> dict:
        """Send one frame and return the decoded reply map; Failed if none comes in time."""
        self.send(data)
        frames = self.receive(timeout)
        _expect(
            frames is not None,
            f"no reply to {what} within {self.timeout if timeout is None else timeout:g} s",
        )
        _expect(len(frames) == 1, f"a reply is one frame, got {len(frames)} to {what}")
        try:
            reply = unpack(frames[0])
        except Exception as exc:
            raise Failed(f"the reply to {what} is not msgpack: {exc}") from None
        _expect(isinstance(reply, dict), f"the reply to {what} is not a map: {reply!r:.100}")
        return reply

    def call(
        self, op: str, body: dict, *, version: int = PROTOCOL_VERSION, timeout: float | None = None
    ) -> dict:
        rid = uuid.uuid4().hex
        reply = self.exchange(encode_request(op, body, rid, version=version), timeout=timeout, what=op)
        _expect(
            reply.get("id") == rid, f"the reply to {op} carries id {reply.get('id')!r}, not the request's"
        )
        return reply

    def ok(self, op: str, body: dict, **options) -> dict:
        """The body of a successful reply; Failed naming the error otherwise."""
        reply = self.call(op, body, **options)
        if reply.get("ok") is not True:
            error = reply.get("error") or {}
            raise Failed(f"{op} was refused: {error.get('code')}: {error.get('message')}")
        body = reply.get("body")
        _expect(isinstance(body, dict), f"the reply body of {op} is not a map")
        return body

    def refused(self, op: str, body: dict, code: str, **options) -> dict:
        """The error map of a reply that must be refused with ``code``."""
        reply = self.call(op, body, **options)
        error = reply.get("error") if reply.get("ok") is False else None
        _expect(error is not None, f"{op} must be refused with {code}, but it was answered ok")
        _expect(
            error.get("code") == code,
            f"{op} must be refused with {code}, got {error.get('code')}: {error.get('message')}",
        )
        _expect(
            isinstance(error.get("message"), str) and error["message"], f"the {code} error has no message"
        )
        _expect(isinstance(error.get("details"), dict), f"the {code} error's details are not a map")
        return error

    def close(self) -> None:
        self.sock.close(linger=0)


# --------------------------------------------------------------------------------------------------
# The suite
# --------------------------------------------------------------------------------------------------

_RULES: list[tuple[str, str, bool, Callable]] = []


def rule(name: str, section: str, *, motion: bool = False) -> Callable:
    """Register a rule (in the order of definition); ``motion``: only with motion allowed."""

    def register(function: Callable) -> Callable:
        _RULES.append((name, section, motion, function))
        return function

    return register


class Suite:
    """The state one run of the rules shares: sockets, the server's hello, the lease, the patterns."""

    def __init__(self, endpoint: str, credentials: Credentials | None, *, timeout: float, name: str):
        self.endpoint, self.credentials, self.timeout, self.name = endpoint, credentials, timeout, name
        self.context = zmq.Context()
        self.main = self.peer()
        self.info: dict = {}
        self.lease: str | None = None
        self.policy = demo_pattern()
        self.session = "conformance-" + uuid.uuid4().hex[:8]
        self._index = 0

    def peer(self, endpoint: str | None = None, credentials: Credentials | None | bool = True) -> Peer:
        """A DEALER to ``endpoint`` (the main one) with this suite's keys (``credentials=True``)."""
        keys = self.credentials if credentials is True else credentials or None
        return Peer(self.context, endpoint or self.endpoint, keys, self.timeout)

    def close(self) -> None:
        self.release()
        self.context.destroy(linger=0)

    # ---- helpers ------------------------------------------------------------------------------------

    def state(self) -> dict:
        return self.main.ok("get_state", {})

    def acquire(self) -> str:
        """The suite's lease, renewed every lease_ttl / 4 by a thread with its own socket while held."""
        if self.lease is None:
            self.lease = self.main.ok("acquire", {"client": self.name})["lease_id"]
            self._beating = threading.Event()
            self._beat = threading.Thread(
                target=self._heartbeat,
                args=(self.lease, self._beating),
                name="conformance-heartbeat",
                daemon=True,
            )
            self._beat.start()
        return self.lease

    def release(self) -> None:
        if self.lease is None:
            return
        self._beating.set()
        self._beat.join(timeout=2 * self.timeout)
        try:
            self.main.call("release", {"lease_id": self.lease})
        except Failed:
            pass
        self.lease = None

    def _heartbeat(self, lease: str, stop: threading.Event) -> None:
        peer = self.peer()
        try:
            while not stop.wait(float(self.info["lease_ttl"]) / 4):
                try:
                    peer.call("heartbeat", {"lease_id": lease})
                except Failed:
                    peer.close()  # a missed beat: the next one goes on a fresh socket
                    peer = self.peer()
        finally:
            peer.close()

    def abandon(self) -> str | None:
        """Stop renewing the lease without releasing it, so that it lapses; returns its id."""
        lease, self.lease = self.lease, None
        if lease is not None:
            self._beating.set()
            self._beat.join(timeout=2 * self.timeout)
        return lease

    def wait_for(self, condition: Callable[[dict], bool], timeout: float, what: str) -> dict:
        """Poll get_state until ``condition(state)``; Failed naming ``what`` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not condition(state := self.state()):
            _expect(time.monotonic() < deadline, f"{what} did not happen within {timeout:g} s")
            time.sleep(0.01)
        return state

    def lapse(self, lease: str) -> float:
        """Wait until ``lease`` (no longer renewed) has lapsed; returns the s it took after now."""
        start, ttl = time.monotonic(), float(self.info["lease_ttl"])
        self.wait_for(lambda state: state["lease_holder"] is None, ttl + 2.0, "the lease's lapse")
        return time.monotonic() - start

    @property
    def paced(self) -> bool:
        """The robot runs in real time (a robot, a paced twin): motion lasts as long as it says."""
        return self.info.get("speed") is not None

    def long_duration(self) -> float:
        """s of a rollout that is still running when the next requests arrive: 3 s paced, 30 s unpaced."""
        return min(3.0 if self.paced else 30.0, float(self.info["max_duration"]))

    def stop(self, peer: Peer | None = None) -> dict:
        return (peer or self.main).ok("stop", {"client": self.name})

    def acknowledge(self) -> dict:
        return self.main.ok("acknowledge", {"lease_id": self.acquire()})

    def key(self, duration: float, policy: JugglingPolicy | None = None) -> RolloutKey:
        self._index += 1
        return RolloutKey.of(policy or self.policy, duration, 0, self._index, session=self.session)

    def execute_body(self, key: RolloutKey, duration: float, *, policy=None, wait: float = MAX_WAIT) -> dict:
        trajectory = trajectory_document(policy or self.policy, duration)
        return {"lease_id": self.acquire(), "key": key.to_wire(), "trajectory": trajectory, "wait": wait}

    def finish(self, job: dict) -> dict:
        """Follow a job with result(wait) until it ends (each call bounded)."""
        deadline = time.monotonic() + 4 * MAX_WAIT
        while job.get("status") not in ("done", "aborted"):
            _expect(
                time.monotonic() < deadline,
                f"job {job.get('job_id')} did not finish within {4 * MAX_WAIT:g} s",
            )
            job = self.main.ok(
                "result", {"job_id": job["job_id"], "wait": min(5.0, MAX_WAIT)}, timeout=5.0 + self.timeout
            )
        return job

    def move_to(self, q) -> dict:
        body = {"lease_id": self.acquire(), "q": np.asarray(q, dtype=float), "wait": MAX_WAIT}
        job = self.finish(self.main.ok("move_to", body, timeout=MAX_WAIT + self.timeout))
        _expect(job["status"] == "done", f"move_to ended {job['status']}: {job.get('reason')}")
        return job

    def at_start(self) -> None:
        self.move_to(self.policy.start_position)

    def execute(self, duration: float, key: RolloutKey | None = None, policy=None) -> dict:
        key = key or self.key(duration, policy)
        body = self.execute_body(key, duration, policy=policy)
        return self.finish(self.main.ok("execute", body, timeout=MAX_WAIT + self.timeout))

    def start_job(self, op: str, body: dict) -> str:
        """Send a motion request with wait 0; returns its job id (Failed if refused)."""
        return self.main.ok(op, {**body, "lease_id": self.acquire(), "wait": 0.0})["job_id"]

    def messages(self, seconds: float) -> list[tuple[float, dict]]:
        """The state stream for ``seconds`` s: (local time.monotonic() of receipt, RobotState map)."""
        received = []
        with self.subscription() as sub:
            _expect(sub.poll(int(1000 * (seconds + 2.0))), "no state message arrived")
            end = time.monotonic() + seconds
            while (remaining := end - time.monotonic()) > 0 and sub.poll(int(1000 * remaining)):
                frames = sub.recv_multipart()
                _expect(
                    len(frames) == 2 and frames[0] == STATE_TOPIC, "a state message is [b'state', RobotState]"
                )
                received.append((time.monotonic(), unpack(frames[1])))
        return received

    def executions(self) -> int:
        return int(self.state()["executions"])

    @contextmanager
    def subscription(self, credentials: Credentials | None | bool = True) -> Iterator[zmq.Socket]:
        sock = self.context.socket(zmq.SUB)
        sock.linger = 0
        keys = self.credentials if credentials is True else credentials or None
        if keys is not None:
            keys.apply(sock)
        sock.setsockopt(zmq.SUBSCRIBE, STATE_TOPIC)
        sock.connect(self.info["state_endpoint"])
        try:
            yield sock
        finally:
            sock.close(linger=0)


# ---- the suite's patterns ----------------------------------------------------------------------------------


def _stroke(policy: JugglingPolicy, first, durations, second=None, velocities=None) -> JugglingPolicy:
    """``policy`` with its first stroke via point at ``first`` (the second at ``second``, default the
    start) and the stroke's durations ``durations`` (s): the rest of the pattern unchanged."""
    positions = np.array(policy.stroke_positions, dtype=float)
    positions[0] = first
    positions[1] = policy.start_position if second is None else second
    return dataclasses.replace(
        policy,
        stroke_positions=positions,
        stroke_velocities=np.zeros_like(positions) if velocities is None else velocities,
        stroke_durations=durations,
    )


def too_fast(policy: JugglingPolicy) -> JugglingPolicy:
    """The cycle twice as fast: four times the acceleration, outside the joint boxes."""
    theta = policy.to_vector()
    theta[15:17] *= 0.5
    return policy.from_vector(theta)


def too_strong(policy: JugglingPolicy) -> JugglingPolicy:
    """Inside the joint boxes, but too strong: shoulder pitch and elbow 0.399 rad out and back in 0.1 s
    each (under 6 rad/s and 300 rad/s^2); the PD command on the shoulder pitch peaks near 167 N m against
    its 125 N m (the reference server's model of the arm)."""
    first = policy.start_position + np.array([0.0, 0.399, 0.0, 0.399])
    return _stroke(policy, first, [0.1, 0.1, 0.4, 0.1])


def too_close(policy: JugglingPolicy) -> JugglingPolicy:
    """Inside the joint boxes, but the funnel goes through the table: a stroke via point with the
    shoulder pitch at 1.95 rad and the elbow at 3.0 rad (0.11 m inside the table in the reference model)."""
    first = np.array([policy.start_position[0], 1.95, 0.0, 3.0])
    return _stroke(policy, first, [0.8, 0.8, 0.4, 0.1])


def returning(policy: JugglingPolicy) -> JugglingPolicy:
    """Out and back to the start in 0.4 s (shoulder pitch 0.05 rad, 0.2 s each way): run for 0.5 s, it
    ends with the PD arm within 5 mm-rad of the start but still moving (0.4 rad/s in the reference model)."""
    return _stroke(policy, policy.start_position + np.array([0.0, 0.05, 0.0, 0.0]), [0.2, 0.2, 0.4, 0.1])


def lagging(policy: JugglingPolicy) -> Iterator[JugglingPolicy]:
    """Safe patterns that make the PD arm lag more and more behind its reference: the shoulder yaw speeds
    up to v rad/s in 0.1 s, cruises 0.1 s, reverses to -v in 0.04 s (295 rad/s^2 at v = 5.9) and comes to
    rest at the cycle's first via point. The arm, still moving on, lags up to 0.29 rad at v = 3 and
    0.58 rad at v = 5.9 in the reference model, within its joint boxes, torques and clearance."""
    start, throw = np.asarray(policy.start_position), np.asarray(policy.cycle_positions[0])
    yaw = np.array([1.0, 0.0, 0.0, 0.0])
    for v in (2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 5.9):
        speeding = start + yaw * v * 0.1 / 2
        reversing = speeding + yaw * v * 0.1
        settle = 2 * abs(throw[0] - reversing[0]) / v
        yield dataclasses.replace(
            policy,
            stroke_positions=np.array([speeding, reversing, reversing]),
            stroke_velocities=np.array([v * yaw, v * yaw, -v * yaw]),
            stroke_durations=[0.1, 0.1, 0.04, settle],
        )


# ---- hello, envelope, version ----------------------------------------------------------------------


@rule("hello answers ServerInfo of this version", "4")
def _hello(s: Suite) -> str:
    s.info = s.main.ok("hello", {"client": s.name})
    missing = [f for f in _INFO_FIELDS if f not in s.info]
    _expect(not missing, f"hello lacks {missing}")
    _expect(
        s.info["protocol_version"] == PROTOCOL_VERSION, f"protocol_version {s.info['protocol_version']!r}"
    )
    _expect(len(s.info["joint_names"]) == 4, f"joint_names {s.info['joint_names']!r}")
    return f"{s.info['robot_id']} ({s.info['backend']}), lease_ttl {s.info['lease_ttl']} s"


@rule("replies echo protocol, version and id", "2")
def _envelope(s: Suite) -> None:
    rid = "conformance-" + "x" * 100
    reply = s.main.exchange(encode_request("get_state", {}, rid), what="get_state")
    _expect(reply.get("protocol") == PROTOCOL, f"reply protocol {reply.get('protocol')!r}")
    _expect(reply.get("version") == PROTOCOL_VERSION and type(reply.get("version")) is int, "reply version")
    _expect(reply.get("id") == rid and reply.get("ok") is True, "reply id or ok")


def _versioned(op: str, version) -> bytes:
    message = {"protocol": PROTOCOL, "version": version, "id": f"v-{op}", "op": op, "body": {}}
    if version is _MISSING:
        del message["version"]
    return pack(message)


@rule("every other version is refused with version_mismatch, by every operation", "2")
def _version(s: Suite) -> str:
    leases = []
    try:
        for op in (o.value for o in Operation if o != Operation.STOP):  # stop: obeyed whatever its version
            for version in WRONG_VERSIONS:
                shown = "no version" if version is _MISSING else f"version {version!r}"
                reply = s.main.exchange(_versioned(op, version), what=f"{op} of {shown}")
                if reply.get("ok") is True and op == "acquire":
                    leases.append((reply.get("body") or {}).get("lease_id"))
                error = reply.get("error") if reply.get("ok") is False else None
                _expect(
                    error is not None and error.get("code") == ErrorCode.VERSION_MISMATCH,
                    f"{op} of {shown} must be refused with version_mismatch, got "
                    f"{'ok' if error is None else error.get('code')}",
                )
                details = error.get("details") or {}
                _expect(
                    details.get("server_version") == PROTOCOL_VERSION, f"details.server_version ({shown})"
                )
                _expect("client_version" in details, f"details.client_version missing ({shown})")
    finally:
        for lease in leases:
            s.main.call("release", {"lease_id": lease})
    count = sum(1 for o in Operation if o != Operation.STOP) * len(WRONG_VERSIONS)
    return f"{count} requests"


@rule("malformed requests get bad_request", "2, 8")
def _malformed(s: Suite) -> None:
    def request(**fields) -> bytes:
        message = {
            "protocol": PROTOCOL,
            "version": PROTOCOL_VERSION,
            "id": "m",
            "op": "get_state",
            "body": {},
        }
        message.update(fields)
        return pack(message)

    for what, data in (
        ("an unknown op", request(op="dance")),
        ("an empty id", request(id="")),
        ("an id of 129 characters", request(id="x" * 129)),
        ("a body that is no map", request(body=[1])),
        ("another protocol", request(protocol="other")),
    ):
        reply = s.main.exchange(data, what=what)
        error = reply.get("error") or {}
        _expect(
            reply.get("ok") is False and error.get("code") == ErrorCode.BAD_REQUEST, f"{what}: {reply!r:.200}"
        )
    reply = s.main.exchange(b"\xc1 not msgpack", what="garbage")
    _expect(
        (reply.get("error") or {}).get("code") == ErrorCode.BAD_REQUEST and reply.get("id") == "", "garbage"
    )
    s.main.send(encode_request("get_state", {}, "two"), b"frames")
    frames = s.main.receive()
    _expect(frames is not None, "no reply to a request of two frames")
    _expect(len(frames) == 1, f"the reply to a DEALER is one frame, got {len(frames)}")
    _expect((unpack(frames[-1]).get("error") or {}).get("code") == ErrorCode.BAD_REQUEST, "two frames")
    req = s.context.socket(zmq.REQ)  # REQ is not supported but answered, in REQ framing, with bad_request
    req.linger = 0
    if s.credentials is not None:
        s.credentials.apply(req)
    req.connect(s.endpoint)
    try:
        req.send(encode_request("get_state", {}, "req"))
        _expect(req.poll(int(1000 * s.timeout)), "a REQ socket's request was not answered in REQ framing")
        reply = unpack(req.recv_multipart()[-1])
    finally:
        req.close(linger=0)
    _expect((reply.get("error") or {}).get("code") == ErrorCode.BAD_REQUEST, f"a REQ request: {reply!r:.120}")


@rule("a request over 1 MiB is dropped unanswered", "1")
def _size(s: Suite) -> None:
    big = s.peer()
    try:
        big.send(b"\x00" * (MAX_MESSAGE_BYTES + 1))
        _expect(big.receive(SILENCE) is None, "an oversize request was answered")
    finally:
        big.close()
    s.main.ok("get_state", {})  # and the server goes on serving


@rule("get_state answers a RobotState", "4")
def _get_state(s: Suite) -> str:
    state = s.state()
    missing = [f for f in _STATE_FIELDS if f not in state]
    _expect(not missing, f"get_state lacks {missing}")
    _expect(state["mode"] in MODES, f"mode {state['mode']!r} is none of {list(MODES)}")
    _expect(np.shape(state["q"]) == (4,) and np.shape(state["qd"]) == (4,), "q and qd must be 4 numbers")
    _expect(
        state["mode"] == "hold" and state["lease_holder"] is None,
        f"the suite needs a free robot at rest: mode {state['mode']!r}, lease holder {state['lease_holder']!r}",
    )
    _expect(state["seq"] == 0, f"get_state's seq must be 0 (only the stream numbers), got {state['seq']!r}")
    return f"mode {state['mode']}"


def _figures_say_unsafe(figures: dict) -> list[str]:
    """What a ValidationReport's own figures say is broken: torque over its limit, clearance under its margin."""
    broken = []
    if np.any(np.abs(np.asarray(figures["torque_peak"])) > np.asarray(figures["torque_limit"])):
        broken.append("torque")
    if figures["clearance"] < figures["clearance_margin"]:
        broken.append("clearance")
    return broken


@rule("validate checks without moving: joint boxes, torque and clearance", "4")
def _validate(s: Suite) -> str:
    before = s.state()
    body = s.main.ok("validate", {"trajectory": trajectory_document(s.policy, 1.0)})
    for name in ("safe", "violations", "at_start", "start_error", "end_time", "trajectory_hash"):
        _expect(name in body, f"validate lacks {name}")
    _expect(body["safe"] is True, f"the reference pattern is refused: {body['violations'][:2]}")
    expected = RolloutKey.of(s.policy, 1.0, 0, 0).trajectory_hash
    _expect(
        body["trajectory_hash"] == expected, "trajectory_hash differs from the canonical hash (section 3)"
    )
    unsafe = s.main.ok("validate", {"trajectory": trajectory_document(too_fast(s.policy), 1.0)})
    _expect(
        unsafe["safe"] is False and unsafe["violations"], "a pattern at four times the acceleration is safe"
    )
    for duration in (-1.0, float(s.info["max_duration"]) + 1.0):
        s.main.refused(
            "validate",
            {"trajectory": {"policy": s.policy.to_dict(), "duration": duration}},
            ErrorCode.BAD_TRAJECTORY,
        )
    figures = body.get("feasibility")
    notes = []
    if figures:  # the figures of section 4, each of its shape
        for name in ("torque_peak", "torque_time", "torque_limit"):
            _expect(np.shape(figures.get(name)) == (4,), f"feasibility.{name} is not 4 numbers")
        exact = (figures.get("exact_torque_peak"), figures.get("exact_torque_time"))
        _expect(
            all(x is None for x in exact) or all(np.shape(x) == (4,) for x in exact),
            "feasibility.exact_torque_peak and exact_torque_time must be 4 numbers each, or both nil",
        )
        for name in ("tracking_error", "clearance", "clearance_time", "clearance_margin"):
            _expect(isinstance(figures.get(name), float | int), f"feasibility.{name} is not a number")
        _expect(len(figures.get("clearance_bodies") or ()) == 2, "feasibility.clearance_bodies is not a pair")
        for what, pattern in (("torque", too_strong(s.policy)), ("clearance", too_close(s.policy))):
            report = s.main.ok("validate", {"trajectory": trajectory_document(pattern, 1.5)})
            broken = _figures_say_unsafe(report.get("feasibility") or figures)
            if what not in broken:  # this server's limits or model let it pass: nothing to compare
                notes.append(f"its {what} pattern passes this server's figures")
                continue
            _expect(
                report["safe"] is False and any(what in v for v in report["violations"]),
                f"validate calls a pattern safe whose own figures break the {what} limit: {report['violations'][:2]}",
            )
    _expect(s.state()["executions"] == before["executions"], "validate ran something")
    if figures:
        j = int(np.argmax(np.asarray(figures["torque_peak"]) / np.asarray(figures["torque_limit"])))
        notes.insert(
            0, f"peak torque {figures['torque_peak'][j]:.0f} N m, clearance {figures['clearance']:.3f} m"
        )
        return "; ".join(notes)
    return "no torque or clearance figures (the server has no model): joint boxes only"


@rule("result of an unknown job is unknown_job; wait is bounded", "1, 4")
def _unknown(s: Suite) -> None:
    s.main.refused("result", {"job_id": "no-such-job-" + uuid.uuid4().hex}, ErrorCode.UNKNOWN_JOB)
    here = np.asarray(s.state()["q"], dtype=float)
    for wait in (MAX_WAIT + 1, -1.0):
        s.main.refused("result", {"job_id": "x", "wait": wait}, ErrorCode.BAD_REQUEST)
        # wait is checked before the lease (section 4): no lease here, so a server that skipped it says so
        s.main.refused("move_to", {"lease_id": "none", "q": here, "wait": wait}, ErrorCode.BAD_REQUEST)
        s.main.refused("execute", {"lease_id": "none", "wait": wait}, ErrorCode.BAD_REQUEST)


# ---- the lease --------------------------------------------------------------------------------------


def _stranger_requests(s: Suite, lease: str) -> list[tuple[str, dict]]:
    """Every request that needs the lease, from someone with another ``lease`` id: none can move the arm
    on a server that refuses them, and none of the motion ones can on a server that checks the lease
    before the body (section 4): move_to goes where the arm is, execute carries no key."""
    here = np.asarray(s.state()["q"], dtype=float)
    return [
        ("heartbeat", {"lease_id": lease}),
        ("release", {"lease_id": lease}),
        ("hold", {"lease_id": lease}),
        ("acknowledge", {"lease_id": lease}),
        ("move_to", {"lease_id": lease, "q": here}),
        ("execute", {"lease_id": lease}),
    ]


@rule("acquire, heartbeat, release; every lease operation from a stranger is lease_held", "5")
def _lease(s: Suite) -> None:
    lease = s.acquire()
    _expect(isinstance(lease, str) and lease, "acquire gave no lease_id")
    other = s.peer()
    try:
        renewed = time.monotonic()
        s.main.ok("heartbeat", {"lease_id": lease})
        error = other.refused("acquire", {"client": "second"}, ErrorCode.LEASE_HELD)
        _expect("holder" in error["details"] and "expires_in" in error["details"], "lease_held details")
        expires, ttl = error["details"]["expires_in"], float(s.info["lease_ttl"])
        least = ttl - (time.monotonic() - renewed)  # renewed no earlier than the heartbeat was sent
        _expect(
            least - 0.01 <= expires <= ttl + 0.01,
            f"lease_held says the lease expires in {expires!r} s; renewed just now, it has {least:.3f}-{ttl:g} s",
        )
        for op, body in _stranger_requests(s, "not-the-lease"):
            renewed = time.monotonic()
            s.main.ok("heartbeat", {"lease_id": lease})
            details = other.refused(op, body, ErrorCode.LEASE_HELD)["details"]
            least = ttl - (time.monotonic() - renewed)
            _expect(
                least - 0.01 <= details.get("expires_in", -1) <= ttl + 0.01,
                f"{op}'s lease_held says the lease expires in {details.get('expires_in')!r} s; renewed just "
                f"now, it has {least:.3f}-{ttl:g} s",
            )
    finally:
        other.close()
    _expect(s.main.ok("heartbeat", {"lease_id": lease}).get("ttl") == s.info["lease_ttl"], "heartbeat ttl")
    _expect(s.state()["lease_holder"], "get_state shows no lease holder: a stranger's release took it")
    s.release()
    s.main.refused("heartbeat", {"lease_id": lease}, ErrorCode.LEASE_LOST)
    _expect(s.state()["lease_holder"] is None, "the released lease is still shown")
    own = s.main.ok("acquire", {"client": s.name})["lease_id"]
    again = s.main.ok("acquire", {"client": s.name, "lease_id": own})["lease_id"]  # re-acquire one's own
    s.main.ok("release", {"lease_id": again})


@rule("with no lease held, every lease operation is lease_lost", "5")
def _no_lease(s: Suite) -> None:
    s.release()
    for op, body in _stranger_requests(s, "made-up-" + uuid.uuid4().hex[:8]):
        s.main.refused(op, body, ErrorCode.LEASE_LOST)
    _expect(s.state()["lease_holder"] is None, "a request with a made-up lease took the lease")


@rule("a lease lasts lease_ttl after its last renewal, and no longer", "5")
def _lapse(s: Suite) -> str:
    ttl = float(s.info["lease_ttl"])
    if ttl > 30:
        raise Skipped(f"lease_ttl {ttl:g} s: too long to wait for")
    s.release()

    def held_until(since: float, what: str) -> None:
        """Granted or renewed by the server no earlier than ``since`` (when the request was sent): every
        state it answers before 0.99 ttl has passed since then must show the lease held."""
        while True:
            state = s.state()
            elapsed = time.monotonic() - since  # the server answered at most this long after its renewal
            if elapsed >= 0.99 * ttl:
                return
            _expect(
                state["lease_holder"] is not None,
                f"the lease lapsed within {elapsed:.2f} s of {what}, before lease_ttl {ttl:g} s",
            )
            time.sleep(min(0.01, ttl / 100))

    sent = time.monotonic()
    lease = s.main.ok("acquire", {"client": s.name})["lease_id"]
    held_until(sent, "acquire")
    s.lapse(lease)
    s.main.refused("heartbeat", {"lease_id": lease}, ErrorCode.LEASE_LOST)
    lease = s.main.ok("acquire", {"client": s.name})["lease_id"]  # again, renewed half-way by a heartbeat
    time.sleep(0.5 * ttl)
    sent = time.monotonic()
    s.main.ok("heartbeat", {"lease_id": lease})
    renewed = time.monotonic()
    held_until(sent, "a heartbeat")
    s.lapse(lease)
    lapsed = time.monotonic() - renewed
    s.main.refused("heartbeat", {"lease_id": lease}, ErrorCode.LEASE_LOST)
    return f"held 0.99 ttl after acquire and after a heartbeat; gone {lapsed:.2f} s after the heartbeat"


# ---- stop and the latch -------------------------------------------------------------------------------


def _odd_stops(s: Suite) -> Iterator[tuple[str, int, bytes]]:
    """Stops a server must obey whatever they carry: (what, socket type, message)."""

    def stop(**fields) -> bytes:
        message = {"protocol": PROTOCOL, "version": PROTOCOL_VERSION, "id": "odd", "op": "stop"}
        message["body"] = {"client": s.name}
        message.update(fields)
        return pack({k: v for k, v in message.items() if v is not _MISSING})

    yield "a well-formed stop", zmq.DEALER, stop()
    yield f"version {PROTOCOL_VERSION + 7}", zmq.DEALER, stop(version=PROTOCOL_VERSION + 7)
    yield f"version {PROTOCOL_VERSION - 1}", zmq.DEALER, stop(version=PROTOCOL_VERSION - 1)
    yield "no version and no id", zmq.DEALER, stop(version=_MISSING, id=_MISSING)
    yield "a number as client", zmq.DEALER, stop(body={"client": 7})
    yield "a client of 200 characters", zmq.DEALER, stop(body={"client": "c" * 200})
    yield "no body", zmq.DEALER, stop(body=_MISSING)
    yield "a body that is no map", zmq.DEALER, stop(body=[1])
    yield "a REQ socket", zmq.REQ, stop()


def _stop_socket_only(s: Suite) -> Iterator[tuple[str, int, bytes]]:
    """What the stop socket obeys as a stop too: every message from an allowed key (section 7)."""
    yield "another op", zmq.DEALER, encode_request("get_state", {}, "other-op")
    yield "bytes that are not msgpack", zmq.DEALER, b"\xc1 stop!"


def _id_of(data: bytes) -> str | None:
    """The string id of a msgpack map, or None."""
    try:
        message = unpack(data)
    except Exception:
        return None
    rid = message.get("id") if isinstance(message, dict) else None
    return rid if isinstance(rid, str) and rid else None


def _obeyed(s: Suite, endpoint: str, what: str, kind: int, data: bytes) -> None:
    """Send a stop from a socket of ``kind``; it must be answered, latch, and be acknowledged."""
    sock = s.context.socket(kind)
    sock.linger = 0
    if s.credentials is not None:
        s.credentials.apply(sock)
    sock.connect(endpoint)
    try:
        sock.send(data)
        _expect(sock.poll(int(1000 * s.timeout)), f"a stop with {what} was not answered")
        answer = sock.recv_multipart()
    finally:
        sock.close(linger=0)
    rid, echoed = _id_of(data), _id_of(answer[-1])
    if rid:  # an id that can be read is echoed (section 2)
        _expect(echoed == rid, f"the reply to a stop with {what} carries id {echoed!r}, not {rid!r}")
    state = s.state()
    _expect(state["mode"] == "stopped", f"a stop with {what} was not obeyed: the mode is {state['mode']!r}")
    s.acknowledge()


@rule("a stop is obeyed whatever its version, body or socket type", "7")
def _stop_socket(s: Suite) -> str:
    s.acquire()
    count = 0
    for what, kind, data in _odd_stops(s):
        _obeyed(s, s.info["stop_endpoint"], f"{what} on the stop socket", kind, data)
        _obeyed(s, s.endpoint, f"{what} on the main socket", kind, data)
        count += 2
    for what, kind, data in _stop_socket_only(s):
        _obeyed(s, s.info["stop_endpoint"], f"{what} on the stop socket", kind, data)
        count += 1
    stop = s.peer(s.info["stop_endpoint"])
    try:
        body = stop.ok("stop", {"client": s.name})
        _expect(set(body) >= {"aborted", "held"}, f"stop reply {body!r}")
        _expect(body["held"] is True, "stop did not confirm the hold")
    finally:
        stop.close()
    s.acknowledge()
    return f"{count} odd stops, each latched"


@rule("a stop latches until the lease holder acknowledges", "7")
def _latch(s: Suite) -> str:
    s.acquire()
    stop = s.peer(s.info["stop_endpoint"])
    try:
        stop.ok("stop", {"client": s.name})
    finally:
        stop.close()
    state = s.state()
    _expect(
        state["mode"] == "stopped",
        f"after a stop the mode is {state['mode']!r}, not 'stopped': a stop must latch",
    )
    record = state.get("stop") or {}
    for name in ("source", "reason", "time", "wall_time"):
        _expect(name in record, f"the state's stop record lacks {name}")
    _expect(record["source"] == "stop", f"stop.source {record.get('source')!r}")
    with s.subscription() as sub:
        _expect(sub.poll(int(1000 * max(2.0, 5.0 / s.info["state_rate"]))), "no state message arrived")
        streamed = unpack(sub.recv_multipart()[1])
    _expect(
        streamed["mode"] == "stopped" and streamed.get("stop") == record, "the stream does not show the stop"
    )
    other = s.peer()
    try:
        other.refused("acknowledge", {"lease_id": "not-the-lease"}, ErrorCode.LEASE_HELD)
    finally:
        other.close()
    _expect(s.state()["mode"] == "stopped", "a stranger's acknowledgement cleared the stop")
    body = s.acknowledge()
    _expect(body.get("cleared") == record, "acknowledge did not return the stop it cleared")
    after = s.state()
    _expect(
        after["mode"] == "hold" and after["stop"] is None, f"after acknowledge the mode is {after['mode']!r}"
    )
    _expect(after["needs_move"] is True, "after acknowledge needs_move must be true")
    _expect(s.acknowledge().get("cleared") is None, "a second acknowledge must clear nothing")
    s.stop()  # the same on the main socket
    _expect(s.state()["mode"] == "stopped", "stop on the main socket did not latch")
    s.acknowledge()
    return record["reason"]


@rule("the latch outlives every lease change and time; only the holder's acknowledge clears it", "5, 7")
def _latch_across_leases(s: Suite) -> str:
    s.release()
    other = s.peer()
    try:
        other.ok("stop", {"client": "bystander"})  # from a client that holds no lease, on the main socket
        stopped_at = time.monotonic()
        record = s.state().get("stop")
        _expect(record is not None and s.state()["mode"] == "stopped", "a stop without a lease did not latch")

        def still(what: str) -> None:
            state = s.state()
            _expect(
                state["mode"] == "stopped" and state["stop"] == record,
                f"the latch was cleared by {what}: mode {state['mode']!r}",
            )

        other.refused("acknowledge", {"lease_id": "made-up"}, ErrorCode.LEASE_LOST)
        still("an acknowledge while no lease is held")
        second = other.ok("acquire", {"client": "second"})["lease_id"]
        still("a new lease of another client")
        other.ok("release", {"lease_id": second})
        still("a released lease")
        lease = s.main.ok("acquire", {"client": s.name})["lease_id"]  # not renewed: it lapses
        still("a new lease")
        s.lapse(lease)
        still("a lapsed lease")
        s.acquire()
        still("re-acquiring while stopped")
        s.stop(other)
        still("a second stop (the first stop is kept)")
        while (waited := time.monotonic() - stopped_at) < LATCH_HOLD:
            time.sleep(0.05)
        still(f"time ({waited:.1f} s)")
    finally:
        other.close()
    body = s.acknowledge()
    _expect(body.get("cleared") == record, "acknowledge did not return the first stop")
    return f"held {LATCH_HOLD:g} s through 5 lease changes and a second stop"


@rule("hold by the lease holder does not latch", "4, 7")
def _hold(s: Suite) -> None:
    body = s.main.ok("hold", {"lease_id": s.acquire()})
    _expect(set(body) >= {"aborted", "held"}, f"hold reply {body!r}")
    _expect(s.state()["mode"] == "hold", "hold latched the server")


# ---- the state stream and authentication --------------------------------------------------------------


@rule("the state stream runs at state_rate, numbered, timed, and agrees with get_state", "6")
def _stream(s: Suite) -> str:
    rate = float(s.info["state_rate"])
    listen = max(2.0, 40.0 / rate)
    received = s.messages(listen)
    state = s.state()
    _expect(len(received) >= 2, f"{len(received)} state messages in {listen:g} s")
    local = np.array([t for t, _ in received])
    messages = [m for _, m in received]
    _expect(all(m["mode"] in MODES for m in messages), "a streamed mode is none of the modes")
    seqs = np.array([int(m["seq"]) for m in messages])
    _expect(bool(np.all(np.diff(seqs) > 0)), "seq must increase")
    measured = (len(local) - 1) / (local[-1] - local[0])
    low, high = RATE_BAND
    _expect(
        low * rate <= measured <= high * rate,
        f"the stream runs at {measured:.1f} Hz, state_rate is {rate:g} Hz",
    )
    lost = int(seqs[-1] - seqs[0] + 1 - len(seqs))
    _expect(lost <= 0.05 * len(seqs), f"{lost} of {seqs[-1] - seqs[0] + 1} messages lost on loopback")
    wall = np.array([float(m["wall_time"]) for m in messages])
    span = local[-1] - local[0]
    _expect(bool(np.all(np.diff(wall) > 0)), "wall_time does not advance: a frozen stream")
    _expect(
        abs((wall[-1] - wall[0]) - span) <= 0.1 * span + 0.05,
        f"wall_time advanced {wall[-1] - wall[0]:.2f} s while {span:.2f} s passed",
    )
    robot = np.array([float(m["time"]) for m in messages])
    _expect(bool(np.all(np.diff(robot) >= 0)), "the robot clock runs backwards")
    if s.paced:
        speed = float(s.info["speed"])
        _expect(
            abs((robot[-1] - robot[0]) - speed * span) <= 0.2 * speed * span + 0.05,
            f"the robot clock advanced {robot[-1] - robot[0]:.2f} s in {span:.2f} s at speed {speed:g}",
        )
    last = messages[-1]
    for name in ("mode", "job", "lease_holder", "stop", "needs_move", "executions", "fault"):
        _expect(
            last.get(name) == state.get(name),
            f"the stream's {name} {last.get(name)!r:.60} is not get_state's",
        )
    error = float(np.max(np.abs(np.asarray(last["q"], dtype=float) - np.asarray(state["q"], dtype=float))))
    _expect(error <= 1e-3, f"the stream's q is {error:.4f} rad from get_state's, at rest")
    return f"{len(seqs)} messages in {span:.1f} s ({measured:.1f} Hz of {rate:g}), {lost} lost"


def _silent(s: Suite, credentials: Credentials | None, who: str) -> None:
    for endpoint in (s.endpoint, s.info["stop_endpoint"]):
        peer = s.peer(endpoint, credentials=credentials)
        try:
            peer.send(encode_request("stop" if endpoint != s.endpoint else "get_state", {"client": who}, "x"))
            _expect(
                peer.receive(SILENCE) is None,
                f"{who} got a reply from {endpoint}: the server answers strangers",
            )
        finally:
            peer.close()
    with s.subscription(credentials) as sub:
        _expect(not sub.poll(int(1000 * SILENCE)), f"{who} received the state stream")
    _expect(s.state()["mode"] == "hold", f"{who}'s stop was obeyed")


@rule("a client without CURVE gets nothing", "1")
def _plain(s: Suite) -> None:
    if s.credentials is None:
        raise Skipped("the server runs without CURVE (--insecure)")
    _silent(s, None, "a client without CURVE")


@rule("a client with an unknown CURVE key gets nothing", "1")
def _stranger(s: Suite) -> None:
    if s.credentials is None:
        raise Skipped("the server runs without CURVE (--insecure)")
    public, secret = zmq.curve_keypair()
    _silent(s, Credentials(s.credentials.server_public, public, secret), "a client with an unknown key")


@rule("robot_fault and internal are answered as documented", "8")
def _untestable(s: Suite) -> None:
    raise Skipped(
        "cannot be provoked through the protocol: a backend fault (robot_fault, a fault latch) and a server "
        "bug (internal) need the robot side"
    )


# ---- motion -------------------------------------------------------------------------------------------


def _speeds(log: dict, dt: float) -> tuple[float, float]:
    """The largest |dq_ref/dt| (from the commanded positions) and |qd| (measured) of a job's log, rad/s."""
    q_ref = np.asarray(log["q_ref"], dtype=float)
    commanded = float(np.max(np.abs(np.diff(q_ref, axis=0)))) / dt if len(q_ref) > 1 else 0.0
    return commanded, float(np.max(np.abs(np.asarray(log["qd"], dtype=float)))) if len(q_ref) else 0.0


@rule("move_to moves to the start pose; its reply is held", "1, 4", motion=True)
def _move(s: Suite) -> str:
    start = time.monotonic()
    body = {"lease_id": s.acquire(), "q": s.policy.start_position, "wait": MAX_WAIT}
    job = s.main.ok("move_to", body, timeout=MAX_WAIT + s.timeout)
    _expect(
        job["status"] == "done",
        f"a move_to with wait {MAX_WAIT:g} s was answered {job['status']!r}: its reply must be held until it ends",
    )
    _expect(job["kind"] == "move", f"kind {job['kind']!r}")
    report = s.main.ok("validate", {"trajectory": trajectory_document(s.policy, 1.0)})
    _expect(report["at_start"] is True, "validate says the arm is not at the start it was just moved to")
    error = float(np.max(np.abs(np.asarray(s.state()["q"]) - s.policy.start_position)))
    _expect(error <= s.info["start_tolerance"], f"the arm is {error:.4f} rad from the target")
    _expect(s.state()["needs_move"] is False, "needs_move stays true after a move_to")
    return f"{time.monotonic() - start:.2f} s"


@rule("move_to keeps to move_velocity, and to a slower max_velocity", "4", motion=True)
def _move_speed(s: Suite) -> str:
    s.at_start()
    limit, dt = float(s.info["move_velocity"]), float(s.info["control_dt"])
    # far enough that the velocity bound binds, not the acceleration bound: a minimum-jerk move of D rad
    # peaks at 1.875 D / T rad/s and 5.774 D / T^2 rad/s^2 (twice the distance where the two meet)
    reach = 2 * 5.774 * limit**2 / (1.875**2 * float(s.info["move_acceleration"]))
    away = s.policy.start_position + np.array([min(1.0, reach), 0.0, 0.0, 0.0])
    notes = []
    for target, velocity in ((away, None), (s.policy.start_position, 0.5 * limit)):
        body = {"lease_id": s.acquire(), "q": target, "wait": MAX_WAIT}
        if velocity is not None:
            body["max_velocity"] = velocity
        job = s.finish(s.main.ok("move_to", body, timeout=MAX_WAIT + s.timeout))
        _expect(job["status"] == "done", f"move_to ended {job['status']}: {job.get('reason')}")
        bound = limit if velocity is None else velocity
        commanded, measured = _speeds(job["log"], dt)
        _expect(
            commanded <= bound * (1 + 1e-6) + 1e-9, f"move_to commanded {commanded:.4f} rad/s, over {bound:g}"
        )
        _expect(measured <= 1.25 * bound, f"the arm moved at {measured:.4f} rad/s in a move_to of {bound:g}")
        notes.append(f"{commanded:.3f} of {bound:g} rad/s")
    here = np.asarray(s.state()["q"], dtype=float)  # where the arm is: harmless on a server that accepts it
    s.main.refused(
        "move_to", {"lease_id": s.acquire(), "q": here, "max_velocity": 1.5 * limit}, ErrorCode.BAD_REQUEST
    )
    return "; ".join(notes)


@rule("move_to refuses a target outside the joint range less its margin", "4", motion=True)
def _move_range(s: Suite) -> str:
    s.at_start()
    limits = s.info["limits"]
    margin = float(limits["position_margin"])
    before = s.state()
    for side, bound in (("upper", +1), ("lower", -1)):
        edge = float(limits[f"position_{side}"][0]) - bound * margin  # the shoulder yaw's safe bound
        target = np.asarray(s.policy.start_position, dtype=float).copy()
        target[0] = edge + bound * margin / 2  # inside the joint's range, outside the safe range
        s.main.refused("move_to", {"lease_id": s.acquire(), "q": target}, ErrorCode.UNSAFE_TRAJECTORY)
    after = s.state()
    _expect(after["job"] is None and after["mode"] == "hold", "a refused move_to started a job")
    moved = float(np.max(np.abs(np.asarray(after["q"]) - np.asarray(before["q"]))))
    _expect(moved <= 1e-3, f"the arm moved {moved:.4f} rad after a refused move_to")
    return f"shoulder yaw {margin / 2:g} rad beyond each safe bound refused"


def _observe_job(s: Suite, job_id: str, mode: str) -> int:
    """Poll get_state until ``job_id`` ends; every state naming it must be in ``mode``. Returns how many did."""
    seen = 0
    deadline = time.monotonic() + 4 * MAX_WAIT
    while (state := s.state())["job"] == job_id:
        _expect(state["mode"] == mode, f"the mode is {state['mode']!r} while job {job_id} runs, not {mode!r}")
        seen += 1
        _expect(time.monotonic() < deadline, f"job {job_id} did not end")
        time.sleep(0.01)
    return seen


@rule(
    "the mode is moving during a move_to and executing during a rollout, in get_state and the stream",
    "6, 7",
    motion=True,
)
def _modes(s: Suite) -> str:
    s.at_start()
    # unpaced, a move lasts milliseconds of wall time: make it long enough to be seen (1 rad, 4 s of robot time)
    away = s.policy.start_position + np.array([0.2 if s.paced else 1.0, 0.0, 0.0, 0.0])
    notes = []
    for op, body, mode in (
        ("move_to", {"q": away}, "moving"),
        ("move_to", {"q": s.policy.start_position}, "moving"),
        ("execute", None, "executing"),
    ):
        if body is None:
            duration = s.long_duration()
            body = {k: v for k, v in s.execute_body(s.key(duration), duration).items() if k != "wait"}
        with s.subscription() as sub:
            job_id = s.start_job(op, body)
            seen = _observe_job(s, job_id, mode)
            streamed = []
            while sub.poll(0):
                message = unpack(sub.recv_multipart()[1])
                if message.get("job") == job_id:
                    _expect(
                        message["mode"] == mode, f"the stream says {message['mode']!r} while {job_id} runs"
                    )
                    streamed.append(np.asarray(message["q"], dtype=float))
        if op == "move_to" and s.paced and len(streamed) > 10:  # the stream follows the 0.2 rad move
            span = float(np.ptp(np.array(streamed)[:, 0]))
            _expect(
                span >= 0.1, f"the stream's q moved {span:.3f} rad during a 0.2 rad move: a frozen stream"
            )
        finished = s.finish({"job_id": job_id, "status": "running"})
        _expect(
            finished["status"] == "done", f"{job_id} ended {finished['status']}: {finished.get('reason')}"
        )
        _expect(seen > 0 or not s.paced, f"{job_id} was never seen running on a paced robot")
        notes.append(f"{op} seen {seen} times")
    return "; ".join(notes)


@rule("execute runs a rollout and returns its 500 Hz log", "4", motion=True)
def _execute(s: Suite) -> None:
    s.at_start()
    before = s.executions()
    job = s.execute(0.6)
    _expect(
        job["status"] == "done" and job["kind"] == "rollout",
        f"rollout ended {job['status']}: {job.get('reason')}",
    )
    log = job.get("log") or {}
    t = np.asarray(log.get("t", []))
    _expect(len(t) > 1 and np.allclose(np.diff(t), s.info["control_dt"]), "log.t is not every control step")
    _expect(np.shape(log["q"]) == (len(t), 4) and np.shape(log["q_ref"]) == (len(t), 4), "log shapes")
    _expect(s.executions() == before + 1, "executions did not count the rollout")
    if s.info["backend"] == "sim":  # the twin observes the balls of every rollout (section 12)
        balls = job.get("balls") or {}
        _expect(
            np.shape(balls.get("position")) == (len(balls.get("t", [])), 2, 3)
            and len(balls.get("t", [])) > 0,
            "the twin's rollout carries no ball observations",
        )


@rule("a replayed key never moves the robot twice", "4", motion=True)
def _idempotent(s: Suite) -> str:
    s.at_start()
    key = s.key(0.5)
    data = encode_request("execute", s.execute_body(key, 0.5), "replay-" + key.rollout_id)
    first = s.main.exchange(data, timeout=MAX_WAIT + s.timeout, what="execute")
    _expect(first.get("ok") is True, f"the first execute was refused: {first.get('error')}")
    first = s.finish(first["body"])
    s.at_start()  # where a second run could start: a server that re-ran the key would move now
    executions = s.executions()
    for where in ("at the start pose", "again", "away from the start pose"):
        if where.startswith("away"):
            s.execute(0.5)  # another rollout: the arm ends away from the start, and a re-run would be refused
            executions += 1
        reply = s.main.exchange(data, timeout=MAX_WAIT + s.timeout, what="the replayed execute")
        _expect(s.executions() == executions, f"a replayed key ({where}) ran again: the robot moved twice")
        _expect(
            reply.get("ok") is True,
            f"a replayed key ({where}) must get the first run's result, it was refused: {reply.get('error')}",
        )
        body = reply["body"]
        _expect(body.get("replayed") is True, f"a replayed key ({where}) was not answered as replayed")
        _expect(body.get("job_id") == first["job_id"], "the replay names another job")
        _expect(
            np.array_equal(np.asarray(body["log"]["q"]), np.asarray(first["log"]["q"])),
            "the replay's log differs",
        )
    return "3 replays answered from the first run, none ran"


@rule("a key replayed while it runs is answered from that run, not busy", "4", motion=True)
def _replay_running(s: Suite) -> str:
    s.at_start()
    duration = s.long_duration()
    key = s.key(duration)
    body = s.execute_body(key, duration, wait=0.0)
    before = s.executions()
    s.main.ok("execute", body)
    reply = s.main.call("execute", body)  # at once: the first run is under way
    _expect(
        reply.get("ok") is True,
        f"a key replayed during its run must be answered from that run, got {(reply.get('error') or {}).get('code')}",
    )
    _expect(reply["body"].get("replayed") is True, "the replay during the run was not answered as replayed")
    _expect(reply["body"].get("job_id") == key.rollout_id, "the replay names another job")
    s.finish(reply["body"])
    _expect(s.executions() == before + 1, "a key replayed during its run ran twice")
    return f"during a {duration:g} s rollout"


@rule("a key that ran before a lapsed lease is never run again", "4, 5", motion=True)
def _replay_after_lapse(s: Suite) -> str:
    s.at_start()
    key = s.key(0.5)
    s.execute(0.5, key)
    s.at_start()
    took = s.lapse(s.abandon())
    before = s.executions()
    reply = s.main.call("execute", s.execute_body(key, 0.5))  # a fresh lease, the same key
    _expect(s.executions() == before, "a key run under a lapsed lease ran again under the next one")
    _expect(
        reply.get("ok") is True and reply["body"].get("replayed") is True,
        f"the key of a lapsed lease must be answered from its run, got {reply.get('error') or reply['body'].get('replayed')}",
    )
    return f"lapsed after {took:.2f} s"


@rule(
    "a lapsed lease lets the running job finish and keeps its result (or aborts and latches)",
    "5, 7",
    motion=True,
)
def _lapse_during_run(s: Suite) -> str:
    ttl = float(s.info["lease_ttl"])
    if ttl > 30:
        raise Skipped(f"lease_ttl {ttl:g} s: too long to wait for")
    s.at_start()
    duration = min(float(s.info["max_duration"]), ttl + 1.5 if s.paced else float(s.info["max_duration"]))
    key = s.key(duration)
    s.start_job("execute", {k: v for k, v in s.execute_body(key, duration).items() if k != "wait"})
    lease = s.abandon()
    s.lapse(lease)
    running = s.state()["job"] == key.rollout_id
    job = s.finish({"job_id": key.rollout_id, "status": "running"})  # result() needs no lease
    if not running:
        return "the rollout ended before the lease lapsed; its result was kept"
    if s.info["abort_on_client_loss"]:
        state = s.state()
        _expect(job["status"] == "aborted", f"abort_on_client_loss, yet the run ended {job['status']}")
        _expect(
            state["mode"] == "stopped" and (state["stop"] or {}).get("source") == "client_lost",
            f"an abort on client loss must latch (source client_lost), mode {state['mode']!r}",
        )
        s.acknowledge()
        return "aborted and latched (abort_on_client_loss)"
    _expect(job["status"] == "done", f"the run of a lapsed lease ended {job['status']}: {job.get('reason')}")
    return "finished after the lapse; its result kept"


@rule("conflicting keys and hashes are refused", "4", motion=True)
def _conflict(s: Suite) -> None:
    key = s.key(0.5)
    s.at_start()
    s.execute(0.5, key)
    other = RolloutKey(
        key.episode, key.index, key.attempt, RolloutKey.of(s.policy, 0.6, 0, 0).trajectory_hash, key.session
    )
    s.main.refused("execute", s.execute_body(other, 0.6), ErrorCode.IDEMPOTENCY_CONFLICT)
    body = s.execute_body(s.key(0.5), 0.5)
    body["trajectory"] = trajectory_document(s.policy, 0.6)
    s.main.refused("execute", body, ErrorCode.BAD_REQUEST)


@rule(
    "execute refuses away from the start; and every unsafe pattern: joint boxes, torque, clearance",
    "4",
    motion=True,
)
def _refusals(s: Suite) -> str:
    s.at_start()
    # at rest 0.1 rad from the start (a move_to settles): only the position can refuse it
    s.move_to(s.policy.start_position + np.array([0.1, 0.0, 0.0, 0.0]))
    before = s.executions()
    report = s.main.ok("validate", {"trajectory": trajectory_document(s.policy, 0.5)})
    _expect(report["at_start"] is False, "validate says the arm is at the start while it is 0.1 rad away")
    s.main.refused("execute", s.execute_body(s.key(0.5), 0.5), ErrorCode.NOT_AT_START)
    s.at_start()
    s.execute(0.5)  # the arm ends at a via point away from the start, maybe still moving
    before = s.executions()
    s.main.refused("execute", s.execute_body(s.key(0.5), 0.5), ErrorCode.NOT_AT_START)
    s.at_start()
    s.execute(0.5, policy=returning(s.policy))  # back at the start, still moving
    state = s.state()
    error = float(np.max(np.abs(np.asarray(state["q"]) - s.policy.start_position)))
    moving = float(np.max(np.abs(state["qd"])))
    notes = []
    if error <= 0.5 * float(s.info["start_tolerance"]) and moving > 4 * AT_REST:
        s.main.refused("execute", s.execute_body(s.key(0.5), 0.5), ErrorCode.NOT_AT_START)
        notes.append(f"refused at the start moving at {moving:.2f} rad/s")
    before = s.executions()
    # Sent away from the start: the documented order checks safety first, so a server that skipped a check
    # answers not_at_start (or runs nothing) rather than moving
    checked = []
    for what, pattern in (
        ("joint boxes", too_fast(s.policy)),
        ("torque", too_strong(s.policy)),
        ("clearance", too_close(s.policy)),
    ):
        report = s.main.ok("validate", {"trajectory": trajectory_document(pattern, 1.5)})
        if report["safe"]:
            continue  # this server's limits allow it (its figures were compared in the validate rule)
        error = s.main.refused(
            "execute", s.execute_body(s.key(1.5, pattern), 1.5, policy=pattern), ErrorCode.UNSAFE_TRAJECTORY
        )
        _expect(error["details"].get("violations"), "unsafe_trajectory without details.violations")
        checked.append(what)
    _expect(s.executions() == before, "a refused execute ran")
    _expect("joint boxes" in checked, "a pattern at four times the acceleration passed validate")
    return "; ".join(notes + ["unsafe refused: " + ", ".join(checked)])


@rule("motion during a job is busy; a stop aborts it", "4, 7", motion=True)
def _busy(s: Suite) -> None:
    s.at_start()
    duration = min(30.0, float(s.info["max_duration"]))
    key = s.key(duration)
    s.main.send(encode_request("execute", s.execute_body(key, duration, wait=0.0), "long"))
    s.main.send(encode_request("move_to", {"lease_id": s.acquire(), "q": s.policy.start_position}, "during"))
    replies = {}
    for _ in range(2):
        frames = s.main.receive()
        _expect(frames is not None, "no reply to a pipelined request")
        reply = unpack(frames[0])
        replies[reply.get("id")] = reply
    _expect(replies.get("long", {}).get("ok") is True, f"the long rollout was refused: {replies.get('long')}")
    during = replies.get("during", {})
    _expect(
        (during.get("error") or {}).get("code") == ErrorCode.BUSY,
        f"move_to during a rollout: {during!r:.200}",
    )
    stopped = s.stop()
    _expect(stopped.get("aborted") == key.rollout_id, f"stop aborted {stopped.get('aborted')!r}")
    job = s.finish(s.main.ok("result", {"job_id": key.rollout_id}))
    _expect(job["status"] == "aborted", f"the stopped rollout ended {job['status']}")
    s.acknowledge()


@rule("hold by the lease holder aborts a running job without latching", "4, 7", motion=True)
def _hold_running(s: Suite) -> None:
    s.at_start()
    duration = s.long_duration()
    key = s.key(duration)
    s.start_job("execute", {k: v for k, v in s.execute_body(key, duration).items() if k != "wait"})
    body = s.main.ok("hold", {"lease_id": s.acquire()})
    job = s.finish({"job_id": key.rollout_id, "status": "running"})
    _expect(job["status"] == "aborted", f"hold during a rollout: it ended {job['status']}")
    _expect(body.get("aborted") == key.rollout_id, f"hold aborted {body.get('aborted')!r}")
    state = s.state()
    _expect(state["mode"] == "hold" and state["stop"] is None, f"hold latched the server: {state['mode']!r}")


def _stop_now(s: Suite) -> str:
    """Stop on the stop socket: answered within STOP_REPLY, the hold confirmed, and by the reply the server
    is latched with no job running."""
    stop = s.peer(s.info["stop_endpoint"])
    try:
        asked = time.monotonic()
        reply = stop.ok("stop", {"client": s.name})
        answered = time.monotonic()
    finally:
        stop.close()
    _expect(answered - asked <= STOP_REPLY, f"the stop was answered after {answered - asked:.2f} s")
    _expect(reply.get("held") is True, f"the stop did not confirm the hold: {reply!r:.120}")
    state = s.state()
    _expect(state["mode"] == "stopped", f"after the stop's reply the mode is {state['mode']!r}")
    _expect(state["job"] is None, f"after the stop's reply job {state['job']} still runs")
    return f"answered in {1000 * (answered - asked):.0f} ms"


@rule("a stop on the stop socket aborts a running job at once, latched, and the arm rests", "7", motion=True)
def _stop_during_job(s: Suite) -> str:
    notes = []
    for op in ("execute", "move_to") if s.paced else ("execute",):  # unpaced, a move ends before a stop
        s.at_start()
        if op == "execute":
            duration = s.long_duration()
            body = {k: v for k, v in s.execute_body(s.key(duration), duration).items() if k != "wait"}
        else:
            body = {"q": s.policy.start_position + np.array([0.3, 0.0, 0.0, 0.0])}
        sent = time.monotonic()
        job_id = s.start_job(op, body)
        time.sleep(0.3 if s.paced else 0.0)  # under way
        note = _stop_now(s)
        stopped = time.monotonic()
        job = s.finish({"job_id": job_id, "status": "running"})
        _expect(job["status"] == "aborted", f"the stopped {op} ended {job['status']}")
        record = s.state()["stop"] or {}
        _expect(record.get("job") == job_id, f"the stop record names job {record.get('job')!r}, not {job_id}")
        t = np.asarray(job["log"]["t"], dtype=float)
        ran = float(t[-1]) if t.size else 0.0
        if s.paced:
            speed = float(s.info["speed"])
            _expect(
                ran <= speed * (stopped - sent) + 0.05,
                f"the stopped {op} ran {ran:.2f} s of robot time in {stopped - sent:.2f} s: it went on after the stop",
            )
        if s.paced:  # unpaced, time (and the arm) stands still between jobs
            rest = s.wait_for(
                lambda state: float(np.max(np.abs(state["qd"]))) <= AT_REST,
                REST_WITHIN,
                f"the arm's rest after the stopped {op}",
            )
            _expect(rest["mode"] == "stopped", "the latch did not hold while the arm came to rest")
        s.acknowledge()
        notes.append(f"{op}: {note}")
    return "; ".join(notes)


@rule("a stop during execute's checks is not lost", "7", motion=True)
def _stop_race(s: Suite) -> str:
    duration = s.long_duration()
    outcomes = {"refused": 0, "aborted": 0}
    racer = s.peer()  # its own socket: its reply must not come between the suite's get_state and its reply
    try:
        for offset in np.arange(0.0, 0.06, 0.005):
            _race_once(s, racer, duration, float(offset), outcomes)
    finally:
        racer.close()
    return f"stops 0-55 ms after execute: {outcomes['refused']} refused, {outcomes['aborted']} aborted"


def _race_once(s: Suite, racer: Peer, duration: float, offset: float, outcomes: dict) -> None:
    """One execute raced by a stop ``offset`` s after it was sent: refused (stopped) or aborted."""
    s.at_start()
    key = s.key(duration)
    racer.send(encode_request("execute", s.execute_body(key, duration, wait=0.0), f"race-{offset:.3f}"))
    sent = time.monotonic()
    while time.monotonic() - sent < offset:
        pass
    _stop_now(s)
    frames = racer.receive()
    _expect(frames is not None, "no reply to an execute raced by a stop")
    reply = unpack(frames[0])
    if reply.get("ok") is True:
        job = s.finish({"job_id": key.rollout_id, "status": "running"})
        _expect(
            job["status"] == "aborted",
            f"a stop {1000 * offset:.0f} ms after an execute was lost: the rollout ran to its end",
        )
        outcomes["aborted"] += 1
    else:
        code = (reply.get("error") or {}).get("code")
        _expect(code == ErrorCode.STOPPED, f"an execute raced by a stop was refused with {code}")
        outcomes["refused"] += 1
    s.acknowledge()


@rule("motion is refused while stopped; execute needs a move_to after acknowledge", "7", motion=True)
def _latched_motion(s: Suite) -> None:
    s.at_start()
    s.stop()
    here = np.asarray(s.state()["q"], dtype=float)
    error = s.main.refused("move_to", {"lease_id": s.acquire(), "q": here}, ErrorCode.STOPPED)
    _expect("source" in error["details"], "the stopped error's details hold no stop record")
    s.main.refused("execute", s.execute_body(s.key(0.5), 0.5), ErrorCode.STOPPED)
    s.acknowledge()
    s.main.refused("execute", s.execute_body(s.key(0.5), 0.5), ErrorCode.NOT_AT_START)
    if s.paced:  # a move_to that is held before it ends is not the move the acknowledgement asks for
        s.start_job("move_to", {"q": s.policy.start_position + np.array([0.3, 0.0, 0.0, 0.0])})
        time.sleep(0.1)
        s.main.ok("hold", {"lease_id": s.acquire()})
        _expect(s.state()["needs_move"] is True, "a move_to aborted by hold cleared needs_move")
    s.at_start()
    job = s.execute(0.5)
    _expect(job["status"] == "done", f"after acknowledge and move_to the rollout ended {job['status']}")


@rule("a tracking-error abort latches", "7, 11", motion=True)
def _tracking(s: Suite) -> str:
    if s.info["backend"] != "sim":
        raise Skipped("a tracking-error abort is not provoked on a real arm")
    limit = float(s.info["tracking_limit"])
    largest = 0.0
    for pattern in lagging(s.policy):
        report = s.main.ok("validate", {"trajectory": trajectory_document(pattern, 0.8)})
        lag = float((report.get("feasibility") or {}).get("tracking_error") or 0.0)
        largest = max(largest, lag)
        if report["safe"] and lag >= 1.15 * limit:
            break
    else:
        raise Skipped(
            f"no safe pattern of the suite lags more than tracking_limit {limit:g} rad (largest predicted "
            f"{largest:.3f} rad): serve with a smaller tracking limit to check it"
        )
    s.at_start()
    job = s.execute(0.8, policy=pattern)
    state = s.state()
    _expect(
        job["status"] == "aborted",
        f"a run predicted to lag {lag:.3f} rad (limit {limit:g}) ended {job['status']}",
    )
    _expect(
        state["mode"] == "stopped" and (state["stop"] or {}).get("source") == "tracking",
        f"a tracking-error abort must latch (source tracking): mode {state['mode']!r}, stop {state['stop']!r:.80}",
    )
    s.main.refused("move_to", {"lease_id": s.acquire(), "q": s.policy.start_position}, ErrorCode.STOPPED)
    s.acknowledge()
    return f"predicted lag {lag:.3f} rad, limit {limit:g} rad: {job.get('reason')}"


@rule(f"exactly the last {RESULTS_KEPT} jobs are kept; an older key is result_gone", "4", motion=True)
def _gone(s: Suite) -> str:
    s.at_start()
    key = s.key(0.5)
    s.execute(0.5, key)
    for _ in range(RESULTS_KEPT - 1):
        s.move_to(s.policy.start_position)
    kept = s.main.call("result", {"job_id": key.rollout_id})
    _expect(
        kept.get("ok") is True,
        f"a rollout among the last {RESULTS_KEPT} jobs was forgotten: {(kept.get('error') or {}).get('code')}",
    )
    s.move_to(s.policy.start_position)
    s.main.refused("result", {"job_id": key.rollout_id}, ErrorCode.RESULT_GONE)
    before = s.executions()
    s.main.refused("execute", s.execute_body(key, 0.5), ErrorCode.RESULT_GONE)
    _expect(s.executions() == before, "an evicted key ran again")
    return f"kept among {RESULTS_KEPT}, gone after {RESULTS_KEPT} newer jobs"


# --------------------------------------------------------------------------------------------------
# Running it
# --------------------------------------------------------------------------------------------------


def run(
    endpoint: str,
    credentials: Credentials | None,
    *,
    motion: bool = False,
    timeout: float = 5.0,
    name: str = "conformance",
    select: Callable[[str], bool] | None = None,
    fail_fast: bool = False,
) -> list[Check]:
    """Run every rule (the motion rules only with ``motion``) against the server at ``endpoint``.

    ``credentials``: this client's CURVE keys (None: a server started ``--insecure``). Rules after a
    failed ``hello`` or a busy server are skipped: nothing can be checked without them. ``select(rule)``
    picks the rules to run (hello always runs; the others are left out of the results). ``fail_fast``:
    the rules after the first failure are skipped.
    """
    timeout = validate.positive(timeout, "timeout", unit="s")
    suite = Suite(endpoint, credentials, timeout=timeout, name=name)
    results: list[Check] = []
    blocked: str | None = None
    try:
        for title, section, needs_motion, function in _RULES:
            if select is not None and function is not _hello and not select(title):
                continue
            if needs_motion and not motion:
                results.append(Check(title, section, "skip", "moves the arm: run with --motion"))
                continue
            if blocked is not None:
                results.append(Check(title, section, "skip", blocked))
                continue
            try:
                note = function(suite) or ""
                results.append(Check(title, section, "pass", note))
            except Skipped as exc:
                results.append(Check(title, section, "skip", str(exc)))
            except (Failed, zmq.ZMQError, KeyError, TypeError, ValueError) as exc:
                results.append(
                    Check(
                        title,
                        section,
                        "fail",
                        f"{type(exc).__name__}: {exc}" if not isinstance(exc, Failed) else str(exc),
                    )
                )
                if function in (_hello, _get_state) or fail_fast:
                    blocked = f"not checked: {title} failed"
    finally:
        suite.close()
    return results


def table(results: list[Check]) -> str:
    """The results as a text table, with a summary line."""
    width = max(len(c.rule) for c in results)
    lines = [f"{'rule':<{width}}  section  result  note", f"{'-' * width}  -------  ------  ----"]
    lines += [f"{c.rule:<{width}}  {c.section:<7}  {c.outcome:<6}  {c.note}" for c in results]
    counts = {k: sum(c.outcome == k for c in results) for k in ("pass", "fail", "skip")}
    lines.append(f"{counts['pass']} passed, {counts['fail']} failed, {counts['skip']} skipped")
    return "\n".join(lines)


def passed(results: list[Check]) -> bool:
    return all(c.outcome != "fail" for c in results)
