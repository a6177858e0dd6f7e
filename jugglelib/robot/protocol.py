"""The robot protocol: message schema, msgpack codec, versioning and errors (spec: docs/robot-protocol.md).

Every message is one ZeroMQ frame holding one msgpack map. A request is
``{"protocol": "jugglelib.robot", "version": 1, "id": <str>, "op": <str>, "body": <map>}``; its reply
echoes ``protocol``, ``version`` and ``id`` and carries either ``"ok": true, "body": <map>`` or
``"ok": false, "error": {"code": <str>, "message": <str>, "details": <map>}``. Numpy arrays travel as
``{"__ndarray__": 1, "dtype": "<f8", "shape": [n, 4], "data": <raw bytes, C order>}``. Units are SI
(s, rad, rad/s, m); joint order is :data:`jugglelib.wam.JOINT_NAMES`.

This module is pure (no sockets): the server, the client and the tests share it, so the schema is
written once.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, ClassVar

import msgpack
import numpy as np

from jugglelib import validate
from jugglelib.policy import JugglingPolicy, PolicyError
from jugglelib.safety import Limits
from jugglelib.validate import JugglelibError
from jugglelib.wam import N_JOINTS

PROTOCOL = "jugglelib.robot"
#: Bumped on every incompatible change; fields may be added within a version (receivers ignore unknown ones).
#: 2: a stop latches the server until the lease holder acknowledges it (mode "stopped", op "acknowledge",
#: error "stopped"); validate and execute also check the joint torques and the clearance.
PROTOCOL_VERSION = 2


class Operation(StrEnum):
    """The operations of the main socket (docs/robot-protocol.md, section 4)."""

    HELLO = "hello"
    ACQUIRE = "acquire"
    HEARTBEAT = "heartbeat"
    RELEASE = "release"
    GET_STATE = "get_state"
    VALIDATE = "validate"
    MOVE_TO = "move_to"
    EXECUTE = "execute"
    RESULT = "result"
    HOLD = "hold"
    ACKNOWLEDGE = "acknowledge"
    STOP = "stop"


OPERATIONS = tuple(Operation)
#: Operations whose body must carry the lease (section 5).
LEASE_OPERATIONS = (
    Operation.HEARTBEAT,
    Operation.RELEASE,
    Operation.MOVE_TO,
    Operation.EXECUTE,
    Operation.HOLD,
    Operation.ACKNOWLEDGE,
)


class Mode(StrEnum):
    """The server's modes (the ``mode`` of RobotState; the state machine of section 7)."""

    HOLD = "hold"  # at rest, holding; motion may be commanded
    MOVING = "moving"  # a move_to runs
    EXECUTING = "executing"  # a rollout runs
    STOPPED = "stopped"  # latched by a stop: motion is refused until the lease holder acknowledges
    FAULT = "fault"  # the backend reports a fault


class StopSource(StrEnum):
    """What latched the server into ``stopped``."""

    STOP = "stop"  # a stop request, on the stop socket or the main socket
    TRACKING = "tracking"  # a run aborted on its tracking error (or another abort of the backend's own)
    CLIENT_LOST = "client_lost"  # the lease lapsed and the server aborted the job (abort_on_client_loss)
    FAULT = "fault"  # the backend faulted


class JobKind(StrEnum):
    MOVE = "move"
    ROLLOUT = "rollout"


class JobStatus(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    ABORTED = "aborted"


class ErrorCode(StrEnum):
    """The error codes of replies (section 8); each has one exception class below."""

    BAD_REQUEST = "bad_request"
    VERSION_MISMATCH = "version_mismatch"
    BAD_TRAJECTORY = "bad_trajectory"
    UNSAFE_TRAJECTORY = "unsafe_trajectory"
    NOT_AT_START = "not_at_start"
    LEASE_HELD = "lease_held"
    LEASE_LOST = "lease_lost"
    BUSY = "busy"
    STOPPED = "stopped"
    ROBOT_FAULT = "robot_fault"
    IDEMPOTENCY_CONFLICT = "idempotency_conflict"
    UNKNOWN_JOB = "unknown_job"
    RESULT_GONE = "result_gone"
    INTERNAL = "internal"


MODES = tuple(Mode)
STATE_TOPIC = b"state"
MAX_WAIT = 30.0  # s, the longest a request may ask the server to hold its reply
#: bytes: the largest request a server accepts; the transport drops a larger one unread
MAX_MESSAGE_BYTES = 1 << 20
#: finished jobs whose logs a server keeps for result() and replays (section 4, "Memory")
RESULTS_KEPT = 32

_ND = "__ndarray__"
_DTYPES = frozenset({"<f8", "<f4", "<i8", "<i4", "<i2", "|i1", "<u8", "<u4", "<u2", "|u1", "|b1"})
_HASH = re.compile(r"^[0-9a-f]{64}$")
_SESSION = re.compile(r"^[A-Za-z0-9_-]{0,32}$")


# --------------------------------------------------------------------------------------------------
# Errors: one class per wire code; the message says what happened, ``what_next`` what to do about it
# --------------------------------------------------------------------------------------------------


class RobotError(JugglelibError):
    """An error of the robot protocol. ``code`` is its wire code, ``details`` a map with the figures."""

    code: ClassVar[str] = ErrorCode.INTERNAL
    what_next: ClassVar[str] = "this is a bug in the robot server; see its log"

    def __init__(self, message: str, *, details: dict | None = None):
        self.message = message
        self.details = dict(details or {})
        super().__init__(message)

    def __str__(self) -> str:
        return f"{self.message} -- {self.what_next}" if self.what_next else self.message

    def to_wire(self) -> dict:
        return {"code": self.code, "message": self.message, "details": self.details}


class ServerError(RobotError):
    """The server failed while handling a request (a bug or an unexpected backend exception)."""


class BadRequestError(RobotError, ValueError):
    code = ErrorCode.BAD_REQUEST
    what_next = "fix the named field (client and server may disagree on the protocol: compare hello versions)"


class ProtocolVersionError(RobotError):
    code = ErrorCode.VERSION_MISMATCH
    what_next = "install a jugglelib whose robot protocol version matches the server's (hello reports both)"


class BadTrajectoryError(RobotError, ValueError):
    code = ErrorCode.BAD_TRAJECTORY
    what_next = "nothing moved; the policy document or the duration is malformed (see the message)"


class UnsafeTrajectoryRefused(RobotError, ValueError):
    code = ErrorCode.UNSAFE_TRAJECTORY
    what_next = (
        "nothing moved; the server's safety check refused it: change the parameters named in the violations "
        "(a sampled rollout is labelled unsafe by the session)"
    )

    @property
    def violations(self) -> list[str]:
        return list(self.details.get("violations", []))


class NotAtStartError(RobotError):
    code = ErrorCode.NOT_AT_START
    what_next = "nothing moved; call move_to(policy.start_position) first and execute again"


class LeaseHeldError(RobotError):
    code = ErrorCode.LEASE_HELD
    what_next = (
        "another client controls the robot: wait until it releases or its lease expires (if it was your "
        "own crashed kernel, retry after lease_ttl seconds)"
    )


class LeaseLostError(RobotError):
    code = ErrorCode.LEASE_LOST
    what_next = (
        "this client no longer controls the robot (it is holding); call acquire() to take control again"
    )


class RobotBusyError(RobotError):
    code = ErrorCode.BUSY
    what_next = "wait for the running job (result(job_id)) or call hold() to abort it"


class RobotFaultedError(RobotError):
    code = ErrorCode.ROBOT_FAULT
    what_next = (
        "the robot is faulted and holds; clear the fault at the robot (operator), then restart the server"
    )


class RobotStoppedError(RobotError):
    """The server is latched in ``stopped``: ``details`` hold the stop (source, reason, time, wall_time)."""

    code = ErrorCode.STOPPED
    what_next = (
        "nothing moved; the robot was stopped and holds: once it is safe, the lease holder acknowledges the "
        "stop (RobotClient.acknowledge_stop()), then moves to the start pose (move_to) before execute"
    )


class IdempotencyConflictError(RobotError, ValueError):
    code = ErrorCode.IDEMPOTENCY_CONFLICT
    what_next = "this (episode, index, attempt) already ran another trajectory; use a new attempt number"


class UnknownJobError(RobotError, LookupError):
    code = ErrorCode.UNKNOWN_JOB
    what_next = (
        "the server does not know this id (it may have restarted): re-issue the request with the same key"
    )


class ResultGoneError(RobotError, LookupError):
    code = ErrorCode.RESULT_GONE
    what_next = (
        "this rollout ran, but the server no longer keeps its log; nothing moved now (it is never re-run)"
    )


class RobotTimeoutError(RobotError, TimeoutError):
    """Raised by the client: no reply in time. The socket is reset; every request is safe to repeat."""

    code = "timeout"
    what_next = (
        "check that the server runs and the endpoint is right; repeating is safe (execute is idempotent "
        "by its key; session.resume() re-issues an unfinished rollout)"
    )


class AuthenticationError(RobotError, PermissionError):
    """Raised by the client: the server refused the CURVE handshake (unknown client key or wrong server key)."""

    code = "auth_failed"
    what_next = (
        "put this client's public key file into the server's allow-list folder (--allow DIR, see "
        "`python -m jugglelib keys`), restart the server, and check that the server public key is the right one"
    )


_ERRORS: dict[str, type[RobotError]] = {
    cls.code: cls
    for cls in (
        ServerError,
        BadRequestError,
        ProtocolVersionError,
        BadTrajectoryError,
        UnsafeTrajectoryRefused,
        NotAtStartError,
        LeaseHeldError,
        LeaseLostError,
        RobotBusyError,
        RobotStoppedError,
        RobotFaultedError,
        IdempotencyConflictError,
        UnknownJobError,
        ResultGoneError,
    )
}
if set(_ERRORS) != set(ErrorCode):  # one exception per wire code
    raise AssertionError(f"error classes and ErrorCode differ: {sorted(set(_ERRORS) ^ set(ErrorCode))}")
ERROR_CODES = tuple(ErrorCode)


def error_from_wire(error: Any) -> RobotError:
    """The exception of an error map from a reply (an unknown code becomes :class:`ServerError`)."""
    if not isinstance(error, dict):
        return ServerError(f"malformed error in reply: {error!r}")
    cls = _ERRORS.get(error.get("code"), ServerError)
    details = error.get("details") if isinstance(error.get("details"), dict) else {}
    return cls(str(error.get("message", "")), details=details)


# --------------------------------------------------------------------------------------------------
# Codec: msgpack with numpy arrays as raw bytes plus dtype and shape
# --------------------------------------------------------------------------------------------------


def _encode_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "fiub":
            raise TypeError(f"arrays of dtype {obj.dtype} cannot be sent (numbers and booleans only)")
        array = np.asarray(obj, dtype=obj.dtype.newbyteorder("<"), order="C")  # keeps 0-d shapes
        return {_ND: 1, "dtype": array.dtype.str, "shape": list(array.shape), "data": array.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"object of type {type(obj).__name__} cannot be sent")


def _decode_hook(obj: dict) -> Any:
    if _ND not in obj:
        return obj
    dtype, shape, data = obj.get("dtype"), obj.get("shape"), obj.get("data")
    if dtype not in _DTYPES:
        raise BadRequestError(f"array dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
    if not (isinstance(shape, list) and all(isinstance(n, int) and n >= 0 for n in shape)):
        raise BadRequestError(f"array shape must be a list of non-negative ints, got {shape!r}")
    if not isinstance(data, bytes):
        raise BadRequestError(f"array data must be raw bytes, got {type(data).__name__}")
    expected = math.prod(shape) * np.dtype(dtype).itemsize
    if len(data) != expected:
        raise BadRequestError(
            f"array of dtype {dtype} and shape {shape} needs {expected} bytes, got {len(data)}"
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def pack(obj: Any) -> bytes:
    """msgpack bytes of ``obj`` (maps, lists, str, bytes, numbers, None, numpy arrays and scalars)."""
    return msgpack.packb(obj, default=_encode_default, use_bin_type=True)


def unpack(data: bytes) -> Any:
    """The object of :func:`pack` bytes; malformed input raises :class:`BadRequestError`."""
    try:
        return msgpack.unpackb(data, object_hook=_decode_hook, raw=False, strict_map_key=True)
    except RobotError:
        raise
    except Exception as exc:  # msgpack raises a handful of unrelated types for garbage
        raise BadRequestError(f"message is not valid msgpack: {exc}") from exc


# --------------------------------------------------------------------------------------------------
# Envelopes
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Request:
    op: Operation
    id: str
    body: dict


@dataclass(frozen=True)
class Reply:
    id: str
    ok: bool
    body: dict
    error: RobotError | None = None


def encode_request(op: str, body: dict, request_id: str, *, version: int = PROTOCOL_VERSION) -> bytes:
    return pack({"protocol": PROTOCOL, "version": version, "id": request_id, "op": op, "body": body})


def _check_envelope(message: Any, what: str) -> dict:
    if not isinstance(message, dict):
        raise BadRequestError(f"{what} must be a msgpack map, got {type(message).__name__}")
    if not is_value(message.get("protocol"), PROTOCOL):
        raise BadRequestError(f"field protocol must be {PROTOCOL!r}, got {message.get('protocol')!r}")
    return message


def is_value(value: Any, expected: str | int) -> bool:
    """``value`` equals ``expected`` and has its type (True is not 1; an array is not compared element-wise)."""
    return type(value) is type(expected) and value == expected


def request_id_of(data: bytes) -> str:
    """The id of a request, if one can be read at all ('' otherwise): errors are answered under it."""
    try:
        message = unpack(data)
    except RobotError:
        return ""
    rid = message.get("id") if isinstance(message, dict) else None
    return rid if isinstance(rid, str) else ""


def decode_request(data: bytes, *, operations: tuple[str, ...] = OPERATIONS) -> Request:
    """Parse and check a request; raises BadRequestError or ProtocolVersionError naming the field."""
    message = _check_envelope(unpack(data), "request")
    version = message.get("version")
    if not is_value(version, PROTOCOL_VERSION):
        raise ProtocolVersionError(
            f"request speaks robot protocol version {version!r}, this server speaks {PROTOCOL_VERSION}",
            details={"server_version": PROTOCOL_VERSION, "client_version": version},
        )
    rid = message.get("id")
    if not isinstance(rid, str) or not 0 < len(rid) <= 128:
        raise BadRequestError(f"field id must be a non-empty string of at most 128 characters, got {rid!r}")
    op = message.get("op")
    if not isinstance(op, str) or op not in operations:
        raise BadRequestError(f"field op must be one of {list(operations)}, got {op!r}")
    body = message.get("body", {})
    if not isinstance(body, dict):
        raise BadRequestError(f"field body must be a map, got {type(body).__name__}")
    return Request(Operation(op), rid, body)


@dataclass(frozen=True)
class StopRequest:
    """A stop read leniently (:func:`read_stop`): it is obeyed first, and what was malformed is only warned
    about (docs/robot-protocol.md, section 7)."""

    id: str
    body: Any
    warnings: tuple[str, ...]


def read_stop(data: bytes, *, anything: bool = False) -> StopRequest | None:
    """``data`` as a stop, whatever its envelope: its id ('' if unreadable), body and the warnings about
    its protocol, version, id and body. None if it is not a map whose op is 'stop', unless ``anything``
    (the stop socket, where every message from an allowed key is a stop)."""
    try:
        message = unpack(data)
    except RobotError:
        message = None
    if not isinstance(message, dict) or not is_value(message.get("op"), Operation.STOP.value):
        if not anything:
            return None
        op = message.get("op") if isinstance(message, dict) else None
        what = "not a msgpack map" if not isinstance(message, dict) else f"op {op!r:.40}, not 'stop'"
        return StopRequest(
            request_id_of(data),
            {},
            (f"the message was {what}: the stop socket obeys every message as a stop",),
        )
    warnings = []
    if not is_value(message.get("protocol"), PROTOCOL):
        warnings.append(f"field protocol must be {PROTOCOL!r}, got {message.get('protocol')!r:.40}")
    if not is_value(message.get("version"), PROTOCOL_VERSION):
        warnings.append(f"version {message.get('version')!r:.40}, this server speaks {PROTOCOL_VERSION}")
    rid = message.get("id")
    if not isinstance(rid, str) or not 0 < len(rid) <= 128:
        warnings.append(f"field id must be a non-empty string of at most 128 characters, got {rid!r:.40}")
        rid = ""
    body = message.get("body", {})
    if not isinstance(body, dict):
        warnings.append(f"field body must be a map, got {type(body).__name__}")
    return StopRequest(rid, body, tuple(warnings))


def stop_client(body: Any, peer: str) -> tuple[str, str | None]:
    """The name a stop gives in ``body.client`` (1-128 characters), or ``peer`` and a warning why not."""
    name = body.get("client") if isinstance(body, dict) else None
    if name is None:
        return peer, None
    if isinstance(name, str) and 0 < len(name) <= 128:
        return name, None
    return peer, f"field body.client must be a string of 1-128 characters, got {name!r:.40}"


def encode_reply(request_id: str, body: dict | None = None, error: RobotError | None = None) -> bytes:
    message: dict[str, Any] = {"protocol": PROTOCOL, "version": PROTOCOL_VERSION, "id": request_id}
    if error is None:
        message.update(ok=True, body=body or {})
    else:
        message.update(ok=False, error=error.to_wire())
    return pack(message)


def decode_reply(data: bytes) -> Reply:
    message = _check_envelope(unpack(data), "reply")
    rid = message.get("id")
    if not isinstance(rid, str):
        raise BadRequestError(f"reply field id must be a string, got {rid!r}")
    if message.get("ok") is True:
        body = message.get("body", {})
        return Reply(rid, True, body if isinstance(body, dict) else {})
    return Reply(rid, False, {}, error_from_wire(message.get("error")))


# --------------------------------------------------------------------------------------------------
# Field readers (errors name the field)
# --------------------------------------------------------------------------------------------------


def _field(body: dict, name: str, where: str = "body") -> Any:
    if not isinstance(body, dict):
        raise BadRequestError(f"{where} must be a map, got {type(body).__name__}")
    if name not in body:
        raise BadRequestError(f"missing field {where}.{name}")
    return body[name]


def read_int(body: dict, name: str, where: str = "body", *, minimum: int = 0) -> int:
    """An integer field >= ``minimum`` (a bool is no integer); BadRequestError naming the field."""
    return validate.integer(
        _field(body, name, where), f"field {where}.{name}", minimum=minimum, error=BadRequestError
    )


def read_float(
    body: dict,
    name: str,
    where: str = "body",
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    default: float | None = None,
    unit: str = "",
) -> float:
    """A finite number field within [minimum, maximum] (``default`` when absent or nil)."""
    if default is not None and (not isinstance(body, dict) or body.get(name) is None):
        return default
    return validate.number(
        _field(body, name, where),
        f"field {where}.{name}",
        minimum=minimum,
        maximum=maximum,
        unit=unit,
        error=BadRequestError,
    )


def read_str(
    body: dict, name: str, where: str = "body", *, default: str | None = None, max_length: int = 256
) -> str:
    if default is not None and (not isinstance(body, dict) or body.get(name) is None):
        return default
    value = _field(body, name, where)
    if not isinstance(value, str) or len(value) > max_length:
        raise BadRequestError(
            f"field {where}.{name} must be a string of at most {max_length} characters, got {value!r}"
        )
    return value


def read_joint_vector(body: dict, name: str, where: str = "body", unit: str = "rad") -> np.ndarray:
    """A joint vector field: N_JOINTS finite numbers (``unit``)."""
    return validate.float_array(
        _field(body, name, where),
        f"field {where}.{name} ({N_JOINTS} numbers in {unit})",
        shape=(N_JOINTS,),
        error=BadRequestError,
    )


# --------------------------------------------------------------------------------------------------
# Trajectories and idempotency keys
# --------------------------------------------------------------------------------------------------


def trajectory_document(policy: JugglingPolicy, duration: float) -> dict:
    """The wire form of one rollout's trajectory: the policy's via points (no Gaussian) and its duration (s)."""
    if not isinstance(policy, JugglingPolicy):
        raise TypeError(f"policy must be a JugglingPolicy, got {type(policy).__name__}")
    duration = validate.positive(duration, "duration", unit="s")
    if policy.mean is not None:
        policy = policy.with_gaussian(None, None)
    return {"policy": policy.to_dict(), "duration": duration}


def _check_json(value: Any, where: str) -> None:
    """A policy document holds only what JSON holds (maps, lists, str, numbers, bool, nil): not the arrays
    or bytes msgpack may carry. Raises BadTrajectoryError naming the first field that breaks this."""
    if isinstance(value, dict):
        for key, item in value.items():
            _check_json(item, f"{where}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_json(item, f"{where}[{i}]")
    elif value is not None and not isinstance(value, (str, int, float)):  # bool is an int
        raise BadTrajectoryError(
            f"field {where} must be a JSON value (map, list, string, number, bool or nil), "
            f"got {type(value).__name__}"
        )


def parse_trajectory(doc: Any, *, max_duration: float) -> tuple[JugglingPolicy, float]:
    """The policy and duration (s) of a wire trajectory; raises BadTrajectoryError naming the field."""
    if not isinstance(doc, dict):
        raise BadTrajectoryError(f"field body.trajectory must be a map, got {type(doc).__name__}")
    _check_json(doc.get("policy"), "body.trajectory.policy")
    try:
        policy = JugglingPolicy.from_dict(doc.get("policy"))
    except PolicyError as exc:
        raise BadTrajectoryError(f"field body.trajectory.policy: {exc}") from exc
    duration = validate.number(
        doc.get("duration"),
        "field body.trajectory.duration",
        above=0,
        maximum=max_duration,
        unit="s",
        error=BadTrajectoryError,
    )
    if policy.mean is not None:
        policy = policy.with_gaussian(None, None)
    return policy, duration


def trajectory_hash(policy: JugglingPolicy, duration: float) -> str:
    """SHA-256 (hex) of the canonical JSON of :func:`trajectory_document` (sorted keys, exact float repr).

    Client and server both compute it from a parsed policy, so a trajectory that crossed the wire
    (msgpack keeps float64 exactly) hashes the same on both sides.
    """
    text = json.dumps(
        trajectory_document(policy, duration), sort_keys=True, separators=(",", ":"), allow_nan=False
    )
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class RolloutKey:
    """The idempotency key of ``execute``: one rollout attempt of one sampled parameter vector.

    ``episode`` and ``index`` (0-based) name the sample, ``attempt`` counts repeats of a corrupted rollout
    (same parameters), ``trajectory_hash`` is :func:`trajectory_hash` of what is executed, ``session``
    (up to 32 letters, digits, '_' or '-'; may be empty) names the learning session, so that two sessions
    on one server never share a key. A server runs a key at most once; a repeated request gets the first
    run's result.
    """

    episode: int
    index: int
    attempt: int
    trajectory_hash: str
    session: str = ""

    def __post_init__(self) -> None:
        for name in ("episode", "index", "attempt"):
            object.__setattr__(self, name, validate.integer(getattr(self, name), f"key.{name}", minimum=0))
        if not isinstance(self.trajectory_hash, str) or not _HASH.match(self.trajectory_hash):
            raise validate.InputError(
                f"key.trajectory_hash must be 64 lowercase hex digits, got {self.trajectory_hash!r}"
            )
        if not isinstance(self.session, str) or not _SESSION.match(self.session):
            raise validate.InputError(
                f"key.session must be at most 32 letters, digits, '_' or '-', got {self.session!r}"
            )

    @classmethod
    def of(
        cls,
        policy: JugglingPolicy,
        duration: float,
        episode: int,
        index: int,
        attempt: int = 0,
        session: str = "",
    ) -> RolloutKey:
        return cls(episode, index, attempt, trajectory_hash(policy, duration), session)

    @property
    def sample(self) -> tuple[str, int, int, int]:
        """(session, episode, index, attempt): at most one trajectory may ever run under these."""
        return self.session, self.episode, self.index, self.attempt

    @property
    def rollout_id(self) -> str:
        """The job id on the server: ``[<session>-]e<episode>-r<index>-a<attempt>-<hash[:12]>``."""
        prefix = f"{self.session}-" if self.session else ""
        return f"{prefix}e{self.episode}-r{self.index}-a{self.attempt}-{self.trajectory_hash[:12]}"

    def to_wire(self) -> dict:
        return {
            "session": self.session,
            "episode": self.episode,
            "index": self.index,
            "attempt": self.attempt,
            "trajectory_hash": self.trajectory_hash,
        }

    @classmethod
    def from_wire(cls, body: Any, where: str = "body.key") -> RolloutKey:
        values = [read_int(body, name, where) for name in ("episode", "index", "attempt")]
        digest = read_str(body, "trajectory_hash", where, max_length=64)
        session = read_str(body, "session", where, default="", max_length=32)
        try:
            return cls(*values, digest, session)
        except ValueError as exc:
            raise BadRequestError(f"field {where}: {exc}") from exc


# --------------------------------------------------------------------------------------------------
# Reply bodies
# --------------------------------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    return value.tolist() if isinstance(value, np.ndarray) else value


@dataclass(frozen=True)
class ServerInfo:
    """The body of ``hello``: who the robot is, its limits, and how the server runs it."""

    protocol_version: int
    server_version: str
    robot_id: str
    backend: str
    joint_names: tuple[str, ...]
    control_dt: float  # s, the real-time loop period (0.002 at 500 Hz)
    limits: Limits  # the server's safety limits (the server is the authority)
    start_tolerance: float  # rad, max |q - start| per joint for execute to start
    tracking_limit: float  # rad, max |q - q_ref| before a run aborts to hold
    move_velocity: float  # rad/s, the fastest move_to allowed (and its default)
    move_acceleration: float  # rad/s^2, of move_to
    max_duration: float  # s, the longest trajectory execute accepts
    lease_ttl: float  # s, a lease lapses this long after its last heartbeat
    speed: float  # simulated-time seconds per wall-clock second (1 = paced to the wall clock; inf = unpaced)
    state_endpoint: str
    stop_endpoint: str
    state_rate: float  # Hz of the state stream
    abort_on_client_loss: bool  # True: a lapsed lease aborts a running job to hold (and latches a stop)
    torque_limit: tuple[float, ...]  # (4,) N m, what the commanded joint torques are checked against
    clearance_margin: float  # m, the clearance kept between the arm and its surroundings

    def to_wire(self) -> dict:
        body = {k: _plain(getattr(self, k)) for k in self.__dataclass_fields__}
        body["joint_names"] = list(self.joint_names)
        body["torque_limit"] = list(self.torque_limit)
        body["limits"] = self.limits.to_dict()
        body["speed"] = self.speed if math.isfinite(self.speed) else None
        return body

    @classmethod
    def from_wire(cls, body: dict) -> ServerInfo:
        values = dict(body)
        try:
            values["limits"] = Limits.from_dict(body["limits"])
            values["joint_names"] = tuple(body["joint_names"])
            values["torque_limit"] = tuple(float(x) for x in body["torque_limit"])
            values["speed"] = math.inf if body.get("speed") is None else float(body["speed"])
            return cls(**{k: values[k] for k in cls.__dataclass_fields__})
        except (KeyError, TypeError, ValueError) as exc:
            raise BadRequestError(f"hello reply is malformed: {exc!r}") from exc


@dataclass(frozen=True)
class StopRecord:
    """Why and when the server latched into ``stopped`` (the ``stop`` of RobotState, the details of the
    ``stopped`` error)."""

    source: StopSource
    reason: str
    time: float  # s, robot clock
    wall_time: float  # s, server time.time()
    job: str | None = None  # the job the stop aborted

    def describe(self) -> str:
        when = datetime.fromtimestamp(self.wall_time, UTC).isoformat(timespec="milliseconds")
        return f"stopped at {when} (robot time {self.time:.3f} s) by {self.source.value}: {self.reason}"

    def to_wire(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_wire(cls, body: Any) -> StopRecord | None:
        if body is None:
            return None
        try:
            return cls(
                StopSource(body["source"]),
                str(body["reason"]),
                float(body["time"]),
                float(body["wall_time"]),
                body.get("job"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise BadRequestError(f"stop record is malformed: {exc!r}") from exc


@dataclass(frozen=True)
class RobotState:
    """The body of ``get_state`` and of each state-stream message."""

    time: float  # s, robot clock (since the server started)
    q: np.ndarray  # (4,) rad
    qd: np.ndarray  # (4,) rad/s
    mode: Mode
    job: str | None  # id of the running job
    fault: str | None  # why the robot is faulted (mode "fault")
    executions: int  # rollouts this server has executed (a replayed key does not count)
    lease_holder: str | None  # name of the client holding the lease
    seq: int = 0  # state-stream sequence number (0 in get_state replies)
    wall_time: float = 0.0  # s, server wall clock (time.time()) when the sample was taken
    stop: StopRecord | None = None  # the latched stop (mode "stopped"), until acknowledged
    needs_move: bool = False  # after an acknowledged stop: execute needs a finished move_to first

    def to_wire(self) -> dict:
        body = {k: getattr(self, k) for k in self.__dataclass_fields__}
        body["stop"] = None if self.stop is None else self.stop.to_wire()
        return body

    @classmethod
    def from_wire(cls, body: dict) -> RobotState:
        try:
            values = {k: body[k] for k in cls.__dataclass_fields__ if k in body}
            values["mode"] = Mode(body["mode"])
            values["stop"] = StopRecord.from_wire(body.get("stop"))
            return cls(**values)
        except (KeyError, TypeError, ValueError) as exc:
            raise BadRequestError(f"state message is malformed: {exc!r}") from exc


@dataclass(frozen=True)
class ValidationReport:
    """The body of ``validate`` (a dry run: nothing moves).

    ``safe`` covers every check the server makes before motion: the joint boxes of
    :func:`jugglelib.safety.check` and the torque and clearance of :mod:`jugglelib.sim.feasibility`.
    ``feasibility`` holds the latter's figures: ``torque_peak``, ``torque_time`` (4,) N m and s (the PD
    command along the arm's response), ``torque_limit`` (4,) N m, ``exact_torque_peak``,
    ``exact_torque_time`` (4,) (the inverse dynamics of the reference, reported only), ``tracking_error``
    rad, ``clearance`` m, ``clearance_time`` s, ``clearance_bodies`` [moving part, obstacle],
    ``clearance_margin`` m.
    """

    safe: bool
    violations: tuple[str, ...]
    at_start: bool  # the arm is within start_tolerance of the start pose, at rest
    start_error: float  # rad, max over joints of |q - start|
    end_time: float  # s, where the run ends: the first via point at or after the duration
    trajectory_hash: str
    feasibility: dict | None = None

    @property
    def ready(self) -> bool:
        """Safe and the arm at the start: execute would run it."""
        return self.safe and self.at_start

    def to_wire(self) -> dict:
        body = {k: getattr(self, k) for k in self.__dataclass_fields__}
        body["violations"] = list(self.violations)
        return body

    @classmethod
    def from_wire(cls, body: dict) -> ValidationReport:
        values = dict(body)
        values["violations"] = tuple(body.get("violations", ()))
        values.setdefault("feasibility", None)
        try:
            return cls(**{k: values[k] for k in cls.__dataclass_fields__})
        except KeyError as exc:
            raise BadRequestError(f"validate reply is malformed: missing {exc}") from exc


@dataclass(frozen=True)
class JobResult:
    """The body of ``move_to``, ``execute`` and ``result``: a motion job's status and, when finished, its log.

    ``log`` (finished jobs) maps ``t`` (n,) s, ``q``, ``qd`` (n, 4) measured, ``q_ref``, ``qd_ref`` (n, 4)
    commanded, every control step. ``balls`` (rollouts, when the backend observes them) maps ``t`` (m,) s
    and ``position`` (m, 2, 3) m, NaN where a ball was not seen. ``replayed`` is true when a repeated
    ``execute`` got the stored result of an earlier run of the same key.
    """

    job_id: str
    kind: JobKind
    status: JobStatus
    reason: str | None = None  # why it aborted
    key: RolloutKey | None = None
    planned_duration: float = 0.0  # s of robot time the job takes when not aborted
    speed: float = math.inf  # robot seconds per wall second
    log: dict | None = None
    balls: dict | None = None
    replayed: bool = False
    tracking_error: float | None = None  # rad, the largest |q - q_ref| of the run
    extra: dict = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        return self.status in (JobStatus.DONE, JobStatus.ABORTED)

    @property
    def ok(self) -> bool:
        return self.status == JobStatus.DONE

    def to_wire(self) -> dict:
        body = {k: getattr(self, k) for k in self.__dataclass_fields__}
        body["key"] = None if self.key is None else self.key.to_wire()
        body["speed"] = self.speed if math.isfinite(self.speed) else None
        return body

    @classmethod
    def from_wire(cls, body: dict) -> JobResult:
        values = {k: body[k] for k in cls.__dataclass_fields__ if k in body}
        try:
            values["key"] = None if body.get("key") is None else RolloutKey.from_wire(body["key"])
            values["speed"] = math.inf if body.get("speed") is None else float(body["speed"])
            values["kind"], values["status"] = JobKind(body["kind"]), JobStatus(body["status"])
            return cls(**values)
        except (KeyError, TypeError, ValueError) as exc:
            raise BadRequestError(f"job reply is malformed: {exc!r}") from exc
