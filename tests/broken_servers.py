"""Robot servers that each break one promise of docs/robot-protocol.md: the conformance suite must fail
every one of them, naming the broken rule (tests/test_robot_conformance.py).

Each is a small subclass of the reference :class:`RobotServer` that keeps everything else as it is. A
class's ``rule`` names the rule that must fail and ``message`` a part of its failure; ``motion`` says
whether that rule moves the arm; ``paced`` runs it against the twin in real time.
"""

from __future__ import annotations

import dataclasses
import time

import zmq.auth

from jugglelib.robot.jobs import JobStore
from jugglelib.robot.protocol import PROTOCOL_VERSION, Mode, RobotBusyError, pack, unpack
from jugglelib.robot.server import RobotServer
from jugglelib.robot.transport import ZAP_DOMAIN, Transport


class Broken(RobotServer):
    rule: str
    message: str
    motion = False
    paced = False
    settings: dict = {}  # ServerConfig fields the break needs


# ---- the latch ------------------------------------------------------------------------------------


class DoesNotLatch(Broken):
    """Aborts and holds on a stop, but motion may follow at once (protocol version 1's stop)."""

    rule, message = "a stop latches until the lease holder acknowledges", "a stop must latch"

    def __init__(self, backend, config):
        super().__init__(backend, config)
        self.latch.trip = lambda *args, **kwargs: False


class NewLeaseClears(Broken):
    """A new lease clears the latch, as if a new operator had acknowledged it."""

    rule = "the latch outlives every lease change and time; only the holder's acknowledge clears it"
    message = "the latch was cleared by a new lease"

    def _op_acquire(self, body, peer):
        reply = super()._op_acquire(body, peer)
        self.latch.acknowledge("a new lease")
        return reply


class LatchTimesOut(Broken):
    """The latch clears itself 2 s after the stop."""

    rule = "the latch outlives every lease change and time; only the holder's acknowledge clears it"
    message = "the latch was cleared by"

    def _check_fault(self):
        super()._check_fault()
        stop = self.latch.stop
        if stop is not None and time.time() - stop.wall_time > 2.0:
            self.latch.acknowledge("the timeout")


class AcknowledgedByAnyoneWhileFree(Broken):
    """While no lease is held, anyone's acknowledge clears the latch."""

    rule = "the latch outlives every lease change and time; only the holder's acknowledge clears it"
    message = "acknowledge must be refused with lease_lost"

    def _op_acknowledge(self, body, peer):
        if self._lease is None:
            cleared = self.latch.acknowledge(peer)
            return {"cleared": None if cleared is None else cleared.to_wire(), "needs_move": True}
        return super()._op_acknowledge(body, peer)


class StopLetsTheRunGoOn(Broken):
    """A stop latches and says it held, but the running rollout goes on to its end."""

    rule, message = (
        "a stop on the stop socket aborts a running job at once, latched, and the arm rests",
        "still runs",
    )
    motion = True

    def _latch_and_abort(self, source, reason):
        active = self.worker.active
        self.latch.trip(source, reason, self.backend.state().time, None if active is None else active.id)

    def _stop_motion(self, reason, wait=0.5):
        return {"aborted": None, "held": True}


class StopActsLate(Broken):
    """A stop is obeyed 3 s after it arrives."""

    rule, message = (
        "a stop on the stop socket aborts a running job at once, latched, and the arm rests",
        "answered after",
    )
    motion = True
    paced = True

    def _stop_request(self, body, peer, warnings=()):
        time.sleep(3.0)
        return super()._stop_request(body, peer, warnings)


class ChecksThenSubmits(Broken):
    """The server of the race: checks the latch before the feasibility checks, submits without re-checking."""

    rule, message = "a stop during execute's checks is not lost", "still runs"
    motion = True
    paced = True

    def _submit(self, job):
        self.jobs.add(job)
        self.worker.submit(job)


class TrackingAbortDoesNotLatch(Broken):
    """A run's tracking-error abort holds the arm but does not latch."""

    rule, message = "a tracking-error abort latches", "must latch (source tracking)"
    motion = True

    def _job_finished(self, job):
        if not job.self_aborted:
            super()._job_finished(job)


class MalformedStopRefused(Broken):
    """A stop whose client field is malformed is answered bad_request and not obeyed (the old reading)."""

    rule, message = "a stop is obeyed whatever its version, body or socket type", "was not obeyed"

    def _stop_request(self, body, peer, warnings=()):
        name = body.get("client") if isinstance(body, dict) else None
        if warnings or (name is not None and not (isinstance(name, str) and len(name) <= 128)):
            return {"refused": "bad_request", "aborted": None, "held": False}
        return super()._stop_request(body, peer, warnings)


# ---- the lease --------------------------------------------------------------------------------------


class MovesForStrangers(Broken):
    """move_to needs no lease."""

    rule = "acquire, heartbeat, release; every lease operation from a stranger is lease_held"
    message = "move_to must be refused with lease_held"

    def _require_lease(self, body):
        if "q" in body and "key" not in body:
            return self._lease
        return super()._require_lease(body)


class ReleasedByAnyone(Broken):
    """Anyone may release the lease."""

    rule = "acquire, heartbeat, release; every lease operation from a stranger is lease_held"
    message = "release must be refused with lease_held"

    def _op_release(self, body, peer):
        self._lease = None
        return {}


class LapsesEarly(Broken):
    """The lease lapses after half the lease_ttl it reports."""

    rule, message = "a lease lasts lease_ttl after its last renewal, and no longer", "before lease_ttl"

    def _require_lease(self, body):
        lease = super()._require_lease(body)
        lease.expires -= self.config.lease_ttl / 2
        return lease

    def _op_acquire(self, body, peer):
        reply = super()._op_acquire(body, peer)
        self._lease.expires -= self.config.lease_ttl / 2
        return reply


class NeverLapses(Broken):
    """A lease is renewed by anyone's get_state, so a lost client keeps it."""

    rule, message = "a lease lasts lease_ttl after its last renewal, and no longer", "did not happen within"

    def _op_get_state(self, body, peer):
        if self._lease is not None:
            self._lease.expires = time.monotonic() + self.config.lease_ttl
        return super()._op_get_state(body, peer)


class ForgetsOnLapse(Broken):
    """Forgets every job when a lease lapses, so a key that ran runs again."""

    rule, message = "a key that ran before a lapsed lease is never run again", "ran again"
    motion = True

    def _check_lease(self):
        lease = self._lease
        super()._check_lease()
        if lease is not None and self._lease is None:
            self.jobs = JobStore(self.config.results_kept)


# ---- versions, jobs, modes, the stream ----------------------------------------------------------------


class SpeaksVersion1(Broken):
    """Accepts version-1 requests as its own."""

    rule, message = "every other version is refused with version_mismatch, by every operation", "version 1"

    def _dispatch(self, frames):
        try:
            message = unpack(frames[-1].bytes)
        except Exception:
            message = None
        if isinstance(message, dict) and message.get("version") == 1:
            frames = [frames[0], zmq.Frame(pack({**message, "version": PROTOCOL_VERSION}))]
        super()._dispatch(frames)


class IgnoresKeys(Broken):
    """Runs every execute, even a key it already ran."""

    rule, message = "a replayed key never moves the robot twice", "ran again: the robot moved twice"
    motion = True

    def __init__(self, backend, config):
        super().__init__(backend, config)
        self.jobs.replay_of = lambda key: None


class BusyOnReplay(Broken):
    """Answers a replay that comes while its run goes on with busy."""

    rule, message = "a key replayed while it runs is answered from that run, not busy", "got busy"
    motion = True

    def _op_execute(self, body, peer):
        active = self.worker.active
        if active is not None:
            raise RobotBusyError(f"the robot is running job {active.id}", details={"job": active.id})
        return super()._op_execute(body, peer)


class KeepsSixteen(Broken):
    """Keeps the logs of its last 16 jobs, not the 32 the protocol promises."""

    rule, message = "exactly the last 32 jobs are kept; an older key is result_gone", "was forgotten"
    motion = True

    def __init__(self, backend, config):
        super().__init__(backend, config)
        self.jobs = JobStore(16)


class HoldWhileMoving(Broken):
    """Says ``hold`` while a move_to runs."""

    rule = "the mode is moving during a move_to and executing during a rollout, in get_state and the stream"
    message = "the mode is 'hold' while job move-"
    motion = True
    paced = True

    def mode(self):
        mode = super().mode()
        return Mode.HOLD if mode == Mode.MOVING else mode


class FrozenStream(Broken):
    """Streams the first state it sampled, over and over (numbered as if new)."""

    rule, message = (
        "the state stream runs at state_rate, numbered, timed, and agrees with get_state",
        "frozen",
    )

    def state(self, seq=0):
        if seq == 0:
            return super().state(seq)
        self._first = getattr(self, "_first", None) or super().state(seq)
        return dataclasses.replace(self._first, seq=seq)


class FrozenJoints(Broken):
    """Streams fresh clocks and modes, but the joint angles it first sampled, over and over."""

    rule = "the mode is moving during a move_to and executing during a rollout, in get_state and the stream"
    message = "a frozen stream"
    motion = True
    paced = True

    def state(self, seq=0):
        state = super().state(seq)
        if seq == 0:
            return state
        self._q = getattr(self, "_q", None)
        if self._q is None:
            self._q = state.q
        return dataclasses.replace(state, q=self._q)


class SlowStream(Broken):
    """Streams at a third of the state_rate it reports."""

    rule, message = (
        "the state stream runs at state_rate, numbered, timed, and agrees with get_state",
        "Hz, state_rate is",
    )

    def __init__(self, backend, config):
        super().__init__(backend, config)
        self.transport.config = dataclasses.replace(config, state_rate=config.state_rate / 3)


class JointBoxesOnly(Broken):
    """execute checks the joint boxes only: a pattern whose funnel goes through the table runs."""

    rule = "execute refuses away from the start; and every unsafe pattern: joint boxes, torque, clearance"
    message = "must be refused with unsafe_trajectory"
    motion = True

    def _op_execute(self, body, peer):
        self._boxes_only = True
        try:
            return super()._op_execute(body, peer)
        finally:
            self._boxes_only = False

    def _checks(self, policy, duration):
        violations, dynamics = super()._checks(policy, duration)
        if getattr(self, "_boxes_only", False):
            violations = [v for v in violations if "torque" not in v and "clearance" not in v]
        return violations, dynamics


class FastMoves(Broken):
    """move_to runs at twice move_velocity."""

    rule, message = "move_to keeps to move_velocity, and to a slower max_velocity", "over"
    motion = True

    def __init__(self, backend, config):
        super().__init__(backend, config)
        self.config = dataclasses.replace(config, move_velocity=2 * config.move_velocity)

    def info(self):
        info = super().info()
        return dataclasses.replace(info, move_velocity=info.move_velocity / 2)


class MovesPastTheMargin(Broken):
    """move_to checks its target against the joint range itself, not the range less the margin it reports."""

    rule, message = "move_to refuses a target outside the joint range less its margin", "unsafe_trajectory"
    motion = True

    def __init__(self, backend, config):
        super().__init__(backend, config)
        self._reported = config
        self.config = dataclasses.replace(
            config, limits=dataclasses.replace(config.limits, position_margin=0.0)
        )

    def info(self):
        return dataclasses.replace(super().info(), limits=self._reported.limits)


class AnswersStrangers(Broken):
    """Encrypts, but lets any CURVE key in: its allow-list is ignored."""

    rule, message = "a client with an unknown CURVE key gets nothing", "the server answers strangers"

    class _Transport(Transport):
        def _authenticate(self):
            secret = super()._authenticate()
            self._auth.configure_curve(domain=ZAP_DOMAIN.decode(), location=zmq.auth.CURVE_ALLOW_ANY)
            return secret

    def __init__(self, backend, config):
        super().__init__(backend, config)
        self.transport = self._Transport(config)


# ---- breaks no issue listed ------------------------------------------------------------------------------


class NoMoveAfterAcknowledge(Broken):
    """After an acknowledged stop, execute may start from wherever the stop left the arm."""

    rule, message = "a stop latches until the lease holder acknowledges", "needs_move must be true"

    def __init__(self, backend, config):
        super().__init__(backend, config)
        acknowledge = self.latch.acknowledge
        self.latch.acknowledge = lambda holder: (acknowledge(holder), self.latch.moved())[0]


class ExecutesAnywhere(Broken):
    """execute does not check that the arm is at the trajectory's start."""

    rule = "execute refuses away from the start; and every unsafe pattern: joint boxes, torque, clearance"
    message = "at the start while it is 0.1 rad away"  # validate shares the start check: it fails first
    motion = True

    def _start_error(self, start):
        return 0.0, 0.0


class SecondStopReplacesTheFirst(Broken):
    """Each stop replaces the latched record, so the first stop's reason and time are lost."""

    rule = "the latch outlives every lease change and time; only the holder's acknowledge clears it"
    message = "a second stop"

    def _latch_and_abort(self, source, reason):
        self.latch.acknowledge("the next stop")
        super()._latch_and_abort(source, reason)


class ReleaseClears(Broken):
    """Releasing the lease clears the latch."""

    rule = "the latch outlives every lease change and time; only the holder's acknowledge clears it"
    message = "the latch was cleared by a released lease"

    def _op_release(self, body, peer):
        reply = super()._op_release(body, peer)
        self.latch.acknowledge("the release")
        return reply


BROKEN = Broken.__subclasses__()
