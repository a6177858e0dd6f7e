"""The robot server: the protocol of docs/robot-protocol.md in front of a :class:`RobotBackend`.

The server is the authority on safety: every trajectory is rebuilt from its via points and checked
before anything moves, against the server's joint boxes (:func:`jugglelib.safety.check`) and the model's
torque and clearance (:func:`jugglelib.sim.feasibility.check`), and it must start where the arm is.

Its parts, each a module: the settings (:mod:`~jugglelib.robot.config`), the sockets, CURVE and held
replies (:mod:`~jugglelib.robot.transport`), the jobs, the idempotency store and the worker thread
(:mod:`~jugglelib.robot.jobs`) and the latched stop (:mod:`~jugglelib.robot.latch`). This module holds the
operations, the lease and the mode. Threads: the main loop (:meth:`RobotServer.serve`: requests, lease,
held replies), the worker, the stop socket's and the publisher.

Modes (:class:`~jugglelib.robot.protocol.Mode`) and their transitions are section 7 of the protocol.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from dataclasses import dataclass

import numpy as np
import zmq

import jugglelib
from jugglelib import safety
from jugglelib.robot.backend import RobotBackend, end_time, move_reference, policy_reference
from jugglelib.robot.config import DEFAULT_BIND, ServerConfig, is_loopback
from jugglelib.robot.jobs import Job, JobStore, Worker
from jugglelib.robot.latch import Latch
from jugglelib.robot.protocol import (
    MAX_WAIT,
    PROTOCOL_VERSION,
    BadRequestError,
    BadTrajectoryError,
    JobKind,
    JobResult,
    JobStatus,
    LeaseHeldError,
    LeaseLostError,
    Mode,
    NotAtStartError,
    ResultGoneError,
    RobotBusyError,
    RobotError,
    RobotFaultedError,
    RobotState,
    RolloutKey,
    ServerError,
    ServerInfo,
    StopSource,
    UnknownJobError,
    UnsafeTrajectoryRefused,
    ValidationReport,
    decode_request,
    encode_reply,
    is_value,
    parse_trajectory,
    read_float,
    read_joint_vector,
    read_stop,
    read_str,
    request_id_of,
    stop_client,
    trajectory_hash,
)
from jugglelib.robot.transport import HeldReply, Transport
from jugglelib.sim import feasibility
from jugglelib.wam import JOINT_NAMES

__all__ = ["DEFAULT_BIND", "RobotServer", "ServerConfig", "is_loopback"]

log = logging.getLogger("jugglelib.robot.server")


@dataclass
class Lease:
    id: str
    holder: str
    expires: float  # time.monotonic()


class RobotServer:
    """The protocol server around one backend. ``start()`` binds; ``serve(stop)`` runs the main loop in the
    calling thread until ``stop`` is set; ``close()`` holds the arm and releases everything."""

    def __init__(self, backend: RobotBackend, config: ServerConfig):
        if not isinstance(backend, RobotBackend):
            raise TypeError(
                f"backend must be a jugglelib.robot.backend.RobotBackend, got {type(backend).__name__}"
            )
        if not isinstance(config, ServerConfig):
            raise TypeError(
                f"config must be a jugglelib.robot.config.ServerConfig, got {type(config).__name__}"
            )
        self.backend, self.config = backend, config
        self.transport = Transport(config)
        self.jobs = JobStore(config.results_kept)
        self.latch = Latch()
        self.worker = Worker(backend, config.tracking_limit, self._job_finished)
        self._lease: Lease | None = None
        # Orders every stop against every submission: a stop latches and aborts the active job under it,
        # and a job is submitted under it only after the latch is checked once more (_submit).
        self._motion = threading.Lock()
        self._moves = 0
        self._shutdown = threading.Event()
        self._threads: list[threading.Thread] = []

    @property
    def endpoints(self) -> dict[str, str]:
        return self.transport.endpoints

    @property
    def public_key(self) -> str | None:
        return self.transport.public_key

    # ---- set-up -------------------------------------------------------------------------------------

    def start(self) -> dict[str, str]:
        """Bind the three sockets and start the threads; returns the bound endpoints."""
        endpoints = self.transport.bind()
        self.worker.start()
        for target, args, name in (
            (self.transport.publish, (lambda seq: self.state(seq).to_wire(), self._shutdown), "state"),
            (self.transport.serve_stops, (self._stop_request, self.backend.hold, self._shutdown), "stop"),
        ):
            thread = threading.Thread(target=target, args=args, name=f"robot-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("robot server %s (%s) listening on %s", self.backend.robot_id, self.backend.kind, endpoints)
        return endpoints

    def info(self) -> ServerInfo:
        cfg = self.config
        return ServerInfo(
            protocol_version=PROTOCOL_VERSION,
            server_version=jugglelib.__version__,
            robot_id=self.backend.robot_id,
            backend=self.backend.kind,
            joint_names=JOINT_NAMES,
            control_dt=self.backend.control_dt,
            limits=cfg.limits,
            start_tolerance=cfg.start_tolerance,
            tracking_limit=cfg.tracking_limit,
            move_velocity=cfg.move_velocity,
            move_acceleration=cfg.move_acceleration,
            max_duration=cfg.max_duration,
            lease_ttl=cfg.lease_ttl,
            speed=self.backend.speed,
            state_endpoint=self.endpoints.get("state_endpoint", ""),
            stop_endpoint=self.endpoints.get("stop_endpoint", ""),
            state_rate=cfg.state_rate,
            abort_on_client_loss=cfg.abort_on_client_loss,
            torque_limit=tuple(cfg.feasibility.torque.tolist()),
            clearance_margin=cfg.feasibility.clearance_margin,
        )

    # ---- main loop ----------------------------------------------------------------------------------

    def serve(self, stop: threading.Event) -> None:
        poller = zmq.Poller()
        poller.register(self.transport.router, zmq.POLLIN)
        while not stop.is_set() and not self._shutdown.is_set():
            for frames in self.transport.receive(poller):
                self._dispatch(frames)
            self._check_lease()
            self._check_fault()
            self.transport.flush_held()

    def _dispatch(self, frames: list[zmq.Frame]) -> None:
        send = self.transport.send
        stop = read_stop(frames[-1].bytes)
        if stop is not None:  # obeyed first, whatever its envelope, body or socket type (DEALER or REQ)
            reply = self._stop_request(stop.body, self.transport.peer_name(frames[-1]), stop.warnings)
            send(frames[0].bytes, *[f.bytes for f in frames[1:-1]], encode_reply(stop.id, reply))
            return
        if len(frames) != 2:  # [identity, several frames]: not one request (a REQ socket adds an empty one)
            error = BadRequestError(
                f"a request is one frame (one send on a DEALER socket), got {len(frames) - 1} frames; "
                "REQ sockets are not supported"
            )
            delimiter = [] if frames[1].bytes else [b""]  # a REQ's empty frame first: so that it reads it
            send(frames[0].bytes, *delimiter, encode_reply("", error=error))
            return
        identity, payload = frames[0].bytes, frames[1]
        data = payload.bytes
        try:
            request = decode_request(data)
            outcome = getattr(self, f"_op_{request.op.value}")(
                request.body, self.transport.peer_name(payload)
            )
        except RobotError as exc:
            send(identity, encode_reply(request_id_of(data), error=exc))
            if not isinstance(exc, (LeaseHeldError, RobotBusyError)):
                log.info("refused request: %s", exc.message)
            return
        except Exception as exc:  # a bug: answer it and keep serving
            log.exception("error while handling a request")
            send(identity, encode_reply(request_id_of(data), error=ServerError(f"server error: {exc!r}")))
            return
        if isinstance(outcome, HeldReply):
            outcome.identity, outcome.request_id = identity, request.id
            self.transport.hold(outcome)
        else:
            send(identity, encode_reply(request.id, outcome))

    @staticmethod
    def _wait(body: dict) -> float:
        """The request's ``wait`` (s): how long its reply may be held for the job to finish."""
        return read_float(body, "wait", minimum=0.0, maximum=MAX_WAIT, default=0.0, unit="s")

    def _held(self, job: Job, wait: float, replayed: bool = False) -> HeldReply:
        """The reply to a job request: held up to ``wait`` (s) for the job to finish."""
        return HeldReply(
            b"",
            "",
            lambda: job.finished,
            lambda: self._job_result(job, replayed).to_wire(),
            time.monotonic() + wait,
        )

    # ---- lease, faults, the latch -------------------------------------------------------------------

    def _check_lease(self) -> None:
        lease = self._lease
        if lease is None or time.monotonic() < lease.expires:
            return
        self._lease = None
        active = self.worker.active
        lost = (
            f"the controlling client {lease.holder!r} was lost (no heartbeat for {self.config.lease_ttl:g} s)"
        )
        if active is not None and self.config.abort_on_client_loss:
            self._latch_and_abort(StopSource.CLIENT_LOST, lost)
        if active is None or self.config.abort_on_client_loss:
            self.backend.hold()
        log.warning(
            "lease of %r lapsed (no heartbeat for %g s); the robot %s",
            lease.holder,
            self.config.lease_ttl,
            "finishes its job, then holds"
            if active is not None and not self.config.abort_on_client_loss
            else "holds",
        )

    def _check_fault(self) -> None:
        fault = self.backend.fault
        if fault is not None and self.latch.stop is None:
            self.latch.trip(StopSource.FAULT, f"robot fault: {fault}", self.backend.state().time)

    def _job_finished(self, job: Job) -> None:
        """Called by the worker after each job: latch on the backend's own aborts and on faults."""
        robot_time = self.backend.state().time
        if job.fault:
            self.latch.trip(StopSource.FAULT, job.reason, robot_time, job.id)
        elif job.self_aborted:  # the tracking-error abort (or another abort of the backend's own)
            self.latch.trip(StopSource.TRACKING, job.reason, robot_time, job.id)
        elif job.kind == JobKind.MOVE and job.status == JobStatus.DONE:
            self.latch.moved()

    def _require_lease(self, body: dict) -> Lease:
        lease_id = read_str(body, "lease_id", max_length=64)
        lease = self._lease
        if lease is not None and lease.id == lease_id:
            lease.expires = time.monotonic() + self.config.lease_ttl
            return lease
        if lease is not None:
            raise LeaseHeldError(
                f"the robot is controlled by {lease.holder!r}",
                details={"holder": lease.holder, "expires_in": lease.expires - time.monotonic()},
            )
        raise LeaseLostError("this client holds no lease (it lapsed or was released); the robot holds")

    def _require_operational(self) -> None:
        """Refuse motion while faulted, latched or busy (in that order)."""
        fault = self.backend.fault
        if fault is not None:
            raise RobotFaultedError(f"the robot is faulted: {fault}", details={"fault": fault})
        self.latch.require_clear()
        active = self.worker.active
        if active is not None:
            raise RobotBusyError(f"the robot is running job {active.id}", details={"job": active.id})

    def mode(self) -> Mode:
        if self.backend.fault is not None:
            return Mode.FAULT
        if self.latch.stop is not None:
            return Mode.STOPPED
        active = self.worker.active
        if active is None:
            return Mode.HOLD
        return Mode.MOVING if active.kind == JobKind.MOVE else Mode.EXECUTING

    def state(self, seq: int = 0) -> RobotState:
        joints = self.backend.state()
        active, lease = self.worker.active, self._lease
        return RobotState(
            time=joints.time,
            q=joints.q,
            qd=joints.qd,
            mode=self.mode(),
            job=None if active is None else active.id,
            fault=self.backend.fault,
            executions=self.worker.executions,
            lease_holder=None if lease is None else lease.holder,
            seq=seq,
            wall_time=time.time(),
            stop=self.latch.stop,
            needs_move=self.latch.needs_move,
        )

    # ---- operations without motion ------------------------------------------------------------------

    def _op_hello(self, body: dict, peer: str) -> dict:
        log.info("hello from %s (%s)", read_str(body, "client", default="client", max_length=128), peer)
        return self.info().to_wire()

    def _op_acquire(self, body: dict, peer: str) -> dict:
        name = read_str(body, "client", default=peer, max_length=128)
        lease = self._lease
        if lease is not None and not is_value(body.get("lease_id"), lease.id):
            remaining = lease.expires - time.monotonic()
            raise LeaseHeldError(
                f"the robot is controlled by {lease.holder!r}; its lease lapses {remaining:.1f} s after its last heartbeat",
                details={"holder": lease.holder, "expires_in": remaining},
            )
        self._lease = Lease(
            secrets.token_hex(16), f"{name} ({peer})", time.monotonic() + self.config.lease_ttl
        )
        log.info("lease granted to %s", self._lease.holder)
        return {"lease_id": self._lease.id, "ttl": self.config.lease_ttl}

    def _op_heartbeat(self, body: dict, peer: str) -> dict:
        self._require_lease(body)
        return {"ttl": self.config.lease_ttl}

    def _op_release(self, body: dict, peer: str) -> dict:
        lease = self._require_lease(body)
        self._lease = None
        log.info("lease released by %s", lease.holder)
        return {}

    def _op_get_state(self, body: dict, peer: str) -> dict:
        return self.state().to_wire()

    def _checks(self, policy, duration: float) -> tuple[list[str], feasibility.FeasibilityReport]:
        """Every violation of the joint boxes, the torque and the clearance (sentences), and the figures;
        torque and clearance over the ``duration`` s that will run (never past the stroke and one cycle)."""
        try:
            report = safety.check(policy, self.config.limits, raise_on_violation=False)
        except ValueError as exc:  # finite numbers so large that the spline overflows: nothing to check
            raise BadTrajectoryError(f"field body.trajectory.policy cannot be checked: {exc}") from exc
        dynamics = feasibility.check(policy, self.config.feasibility, until=duration)
        return [v.describe() for v in report.violations] + [
            v.describe() for v in dynamics.violations
        ], dynamics

    def _start_error(self, start: np.ndarray) -> tuple[float, float]:
        state = self.backend.state()
        return float(np.max(np.abs(state.q - start))), float(np.max(np.abs(state.qd)))

    def _op_validate(self, body: dict, peer: str) -> dict:
        policy, duration = parse_trajectory(body.get("trajectory"), max_duration=self.config.max_duration)
        violations, dynamics = self._checks(policy, duration)
        error, speed = self._start_error(policy.start_position)
        return ValidationReport(
            safe=not violations,
            violations=tuple(violations),
            at_start=error <= self.config.start_tolerance and speed <= self.config.start_velocity_tolerance,
            start_error=error,
            end_time=end_time(policy, duration),
            trajectory_hash=trajectory_hash(policy, duration),
            feasibility=_figures(dynamics),
        ).to_wire()

    def _op_result(self, body: dict, peer: str) -> HeldReply:
        wait = self._wait(body)
        job_id = read_str(body, "job_id", max_length=128)
        job = self.jobs.get(job_id)
        if job is not None:
            return self._held(job, wait)
        if self.jobs.gone(job_id):
            raise ResultGoneError(f"job {job_id} finished, but its log was dropped", details={"job": job_id})
        raise UnknownJobError(f"no job {job_id!r} on this server", details={"job": job_id})

    # ---- motion -------------------------------------------------------------------------------------

    def _submit(self, job: Job) -> None:
        """Submit ``job``, checking the robot once more under the motion lock: a stop that came during the
        checks before (they take tens of ms) refuses it here, and one that comes after finds it active."""
        with self._motion:
            self._require_operational()
            self.jobs.add(job)
            self.worker.submit(job)

    def _op_move_to(self, body: dict, peer: str) -> HeldReply:
        wait = self._wait(body)
        self._require_lease(body)
        self._require_operational()
        target = read_joint_vector(body, "q")
        limits = self.config.limits
        outside = np.flatnonzero((target < limits.safe_lower) | (target > limits.safe_upper))
        if outside.size:
            j = int(outside[0])
            raise UnsafeTrajectoryRefused(
                f"move_to target {JOINT_NAMES[j]} = {target[j]:.6g} rad is outside the safe range "
                f"[{limits.safe_lower[j]:.6g}, {limits.safe_upper[j]:.6g}] rad (joint range less the margin)",
                details={"violations": [f"target {JOINT_NAMES[j]} outside the safe range"]},
            )
        velocity = read_float(
            body,
            "max_velocity",
            minimum=1e-3,
            maximum=self.config.move_velocity,
            default=self.config.move_velocity,
            unit="rad/s",
        )
        cfg = self.config
        reference = move_reference(
            self.backend.state().q,
            target,
            velocity,
            cfg.move_acceleration,
            self.backend.control_dt,
            cfg.move_settle,
        )
        self._moves += 1
        job = Job(f"move-{self._moves}", JobKind.MOVE, reference)
        self._submit(job)
        log.info("move %s to %s (%.2f s)", job.id, np.round(target, 4).tolist(), reference.duration)
        return self._held(job, wait)

    def _op_execute(self, body: dict, peer: str) -> HeldReply:
        wait = self._wait(body)
        self._require_lease(body)
        key = RolloutKey.from_wire(body.get("key"))
        policy, duration = parse_trajectory(body.get("trajectory"), max_duration=self.config.max_duration)
        digest = trajectory_hash(policy, duration)
        if digest != key.trajectory_hash:
            raise BadRequestError(
                f"key.trajectory_hash {key.trajectory_hash[:12]}... does not match the trajectory sent "
                f"({digest[:12]}...): the key must be made from the same policy and duration"
            )
        earlier = self.jobs.replay_of(key)
        if earlier is not None:  # a repeated request: never move twice
            return self._held(earlier, wait, replayed=True)
        self._require_operational()
        violations, _ = self._checks(policy, duration)
        if violations:
            raise UnsafeTrajectoryRefused(
                f"unsafe trajectory: {'; '.join(violations[:3])}", details={"violations": violations}
            )
        self.latch.require_moved()
        error, speed = self._start_error(policy.start_position)
        if error > self.config.start_tolerance or speed > self.config.start_velocity_tolerance:
            state = self.backend.state()
            raise NotAtStartError(
                f"the trajectory starts {error:.4f} rad from where the arm is (tolerance "
                f"{self.config.start_tolerance:g} rad), arm speed {speed:.3f} rad/s (tolerance "
                f"{self.config.start_velocity_tolerance:g} rad/s)",
                details={"q": state.q.tolist(), "start": policy.start_position.tolist(), "error": error},
            )
        reference = policy_reference(policy, duration, self.backend.control_dt)
        job = Job(key.rollout_id, JobKind.ROLLOUT, reference, key=key)
        self._submit(job)
        log.info("execute %s (%.2f s)", job.id, reference.duration)
        return self._held(job, wait)

    def _op_hold(self, body: dict, peer: str) -> dict:
        lease = self._require_lease(body)
        return self._stop_motion(f"hold requested by {lease.holder}")

    def _op_acknowledge(self, body: dict, peer: str) -> dict:
        lease = self._require_lease(body)
        fault = self.backend.fault
        if fault is not None:
            raise RobotFaultedError(
                f"the robot is still faulted ({fault}): clear the fault at the robot before acknowledging",
                details={"fault": fault},
            )
        active = self.worker.active
        if active is not None:
            raise RobotBusyError(
                f"job {active.id} is still stopping; acknowledge once it has ended",
                details={"job": active.id},
            )
        cleared = self.latch.acknowledge(lease.holder)
        return {
            "cleared": None if cleared is None else cleared.to_wire(),
            "needs_move": self.latch.needs_move,
        }

    def _op_stop(self, body: dict, peer: str) -> dict:
        return self._stop_request(body, peer)

    def _stop_request(self, body: object, peer: str, warnings: tuple[str, ...] = ()) -> dict:
        """A stop from any allowed client (main or stop socket): latch, abort and hold first, whatever the
        body holds; a malformed ``client`` name is replaced by the peer's and answered with a warning."""
        name, warning = stop_client(body, peer)
        reason = f"stop requested by {name} ({peer})"
        self._latch_and_abort(StopSource.STOP, reason)
        reply = self._stop_motion(reason)
        warnings = (*warnings, *([warning] if warning else []))
        if warnings:
            reply["warnings"] = list(warnings)
            log.warning("stop obeyed; its request was malformed: %s", "; ".join(warnings))
        return reply

    def _latch_and_abort(self, source: StopSource, reason: str) -> None:
        """Latch, then abort the active job, under the motion lock: no job can be submitted in between."""
        with self._motion:
            active = self.worker.active
            self.latch.trip(source, reason, self.backend.state().time, None if active is None else active.id)
            if active is not None:
                active.abort.abort(reason)

    def _stop_motion(self, reason: str, wait: float = 0.5) -> dict:
        active = self.worker.active
        if active is not None:
            active.abort.abort(reason)
        self.backend.hold()
        held = active is None or active.done.wait(wait)
        log.warning("%s: %s", reason, f"job {active.id} aborted" if active is not None else "holding")
        return {"aborted": None if active is None else active.id, "held": bool(held)}

    # ---- results ------------------------------------------------------------------------------------

    def _job_result(self, job: Job, replayed: bool = False) -> JobResult:
        run = job.log if job.finished else None
        log_body = balls = None
        if run is not None:
            log_body = {"t": run.t, "q": run.q, "qd": run.qd, "q_ref": run.q_ref, "qd_ref": run.qd_ref}
            if run.ball_t is not None:
                balls = {"t": run.ball_t, "position": run.ball_position, "release_time": run.release_time}
        return JobResult(
            job_id=job.id,
            kind=job.kind,
            status=job.status,
            reason=job.reason,
            key=job.key,
            planned_duration=job.reference.duration,
            speed=self.backend.speed,
            log=log_body,
            balls=balls,
            replayed=replayed,
            tracking_error=None if run is None else run.tracking_error,
        )

    # ---- shutdown -----------------------------------------------------------------------------------

    def close(self) -> None:
        """Abort any job, hold, stop the threads and close the sockets (idempotent)."""
        if self._shutdown.is_set() and self.transport.context.closed:
            return
        self._shutdown.set()
        self.worker.close()
        for thread in self._threads:
            thread.join(timeout=5.0)
        self._threads = []
        try:
            self.backend.hold()
            self.backend.close()
        finally:
            self.transport.close()


def _figures(report: feasibility.FeasibilityReport) -> dict:
    """The wire map of a feasibility report's figures (ValidationReport.feasibility)."""
    return {
        "torque_peak": report.command_peak.tolist(),
        "torque_time": report.command_time.tolist(),
        "torque_limit": report.limits.torque.tolist(),
        "exact_torque_peak": None if report.exact_peak is None else report.exact_peak.tolist(),
        "exact_torque_time": None if report.exact_time is None else report.exact_time.tolist(),
        "tracking_error": report.tracking_error,
        "clearance": report.clearance,
        "clearance_time": report.clearance_time,
        "clearance_bodies": list(report.clearance_bodies),
        "clearance_margin": report.limits.clearance_margin,
    }
