"""The physical robot behind a protocol: client, reference server (with the MuJoCo twin), keys.

==============================================  =====================================================
:class:`~jugglelib.robot.client.RobotClient`    typed calls with timeouts, lease heartbeat, state stream
:mod:`jugglelib.robot.protocol`                 messages, msgpack codec, version, errors, idempotency key
:mod:`jugglelib.robot.server`                   ``python -m jugglelib serve``: lease, CURVE, safety
:class:`~jugglelib.robot.backend.RobotBackend`  what a lab implements next to its real-time controller
:mod:`jugglelib.robot.sim_backend`              the MuJoCo twin (``serve --sim``)
:mod:`jugglelib.robot.keys`                     ``python -m jugglelib keys``: CURVE key files
:mod:`jugglelib.robot.local`                    start a local server process (tests, notebooks)
==============================================  =====================================================

The protocol is specified in docs/robot-protocol.md. Nothing here imports MuJoCo except the twin.
"""

from jugglelib.robot.client import Credentials, RobotClient, StateStream, StreamStats
from jugglelib.robot.protocol import (
    PROTOCOL_VERSION,
    AuthenticationError,
    BadRequestError,
    BadTrajectoryError,
    IdempotencyConflictError,
    JobResult,
    LeaseHeldError,
    LeaseLostError,
    NotAtStartError,
    ProtocolVersionError,
    ResultGoneError,
    RobotBusyError,
    RobotError,
    RobotFaultedError,
    RobotState,
    RobotTimeoutError,
    RolloutKey,
    ServerError,
    ServerInfo,
    UnknownJobError,
    UnsafeTrajectoryRefused,
    ValidationReport,
)

__all__ = [
    "PROTOCOL_VERSION",
    "AuthenticationError",
    "BadRequestError",
    "BadTrajectoryError",
    "Credentials",
    "IdempotencyConflictError",
    "JobResult",
    "LeaseHeldError",
    "LeaseLostError",
    "NotAtStartError",
    "ProtocolVersionError",
    "ResultGoneError",
    "RobotBusyError",
    "RobotClient",
    "RobotError",
    "RobotFaultedError",
    "RobotState",
    "RobotTimeoutError",
    "RolloutKey",
    "ServerError",
    "ServerInfo",
    "StateStream",
    "StreamStats",
    "UnknownJobError",
    "UnsafeTrajectoryRefused",
    "ValidationReport",
]
