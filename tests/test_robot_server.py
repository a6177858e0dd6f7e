"""The robot server end to end: real ``python -m jugglelib serve --sim`` processes on loopback."""

import dataclasses
import signal
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest
import zmq
from robot_helpers import wait_for_state

from jugglelib import safety
from jugglelib.policy import demo_pattern
from jugglelib.robot import (
    AuthenticationError,
    BadRequestError,
    IdempotencyConflictError,
    LeaseHeldError,
    NotAtStartError,
    ProtocolVersionError,
    RobotClient,
    RobotFaultedError,
    RolloutKey,
    UnknownJobError,
    UnsafeTrajectoryRefused,
    keys,
)
from jugglelib.robot.backend import JointState, RobotBackend, RobotFault
from jugglelib.robot.local import LocalServer
from jugglelib.robot.protocol import PROTOCOL_VERSION, decode_reply
from jugglelib.robot.server import RobotServer, ServerConfig
from jugglelib.safety import Limits

POLICY = demo_pattern()


@pytest.fixture(scope="module")
def server():
    with LocalServer(fast=True, args=["--lease-ttl", "1.0"]) as srv:
        yield srv


@pytest.fixture(scope="module")
def paced():
    with LocalServer(fast=False, args=["--lease-ttl", "1.0", "--no-noise"]) as srv:
        yield srv


@pytest.fixture
def robot(server):
    with server.client(name="test", lease_wait=3.0) as client:
        yield client


def _unsafe_policy():
    theta = POLICY.to_vector()
    theta[15:17] *= 0.5  # cycle durations halved: four times the acceleration
    policy = POLICY.from_vector(theta)
    assert not safety.check(policy, raise_on_violation=False).ok
    return policy


def _at_start(robot, policy=POLICY):
    robot.move_to(policy.start_position)


def _wait_for_mode(client, mode, timeout=10.0):
    return wait_for_state(client, lambda s: s.mode == mode, timeout, f"mode {mode!r}")


# ---- connection, limits, authentication --------------------------------------------------------------


def test_hello_reports_version_limits_and_endpoints(robot, server):
    info = robot.info
    assert info.protocol_version == PROTOCOL_VERSION and info.backend == "sim"
    assert info.limits == Limits.default() and info.control_dt == 0.002
    assert info.state_endpoint == server.state_endpoint and info.stop_endpoint == server.stop_endpoint
    assert all(e.startswith("tcp://127.0.0.1:") for e in (info.state_endpoint, info.stop_endpoint))
    assert robot.has_lease and "test" in robot.get_state().lease_holder


def test_a_client_without_keys_is_refused(server):
    with pytest.raises(AuthenticationError, match="handshake failed") as info:
        RobotClient(server.endpoint, timeout=3.0)
    assert "allow-list" in str(info.value)


def test_a_client_whose_key_is_not_allowed_is_refused(server, tmp_path):
    stranger = keys.generate(tmp_path, "stranger")
    with pytest.raises(AuthenticationError, match="refused this client's key"):
        RobotClient(
            server.endpoint, server_key=server.keys / "server.key", client_key=stranger.secret, timeout=3.0
        )
    keys.generate(tmp_path, "fake_server")  # a client that trusts the wrong server key fails too
    with pytest.raises(AuthenticationError):
        RobotClient(
            server.endpoint,
            server_key=tmp_path / "fake_server.key",
            client_key=server.keys / "client.key_secret",
        )


def test_a_second_client_is_refused_while_a_lease_is_held(robot, server):
    with pytest.raises(LeaseHeldError, match="controlled by 'test"):
        server.client(name="second", lease_wait=0.0)
    with server.client(name="observer", control=False) as observer:
        assert observer.get_state().lease_holder.startswith("test")  # reading needs no lease
        with pytest.raises(LeaseHeldError):
            observer.move_to(POLICY.start_position)
        robot.release()
        observer.acquire()
        assert observer.get_state().lease_holder.startswith("observer")


def test_a_different_protocol_version_is_refused_with_advice(robot):
    with pytest.raises(ProtocolVersionError) as info:
        robot.request("get_state", {}, version=PROTOCOL_VERSION + 1)
    assert info.value.details["server_version"] == PROTOCOL_VERSION
    assert "matches the server" in str(info.value)


# ---- what the server refuses -------------------------------------------------------------------------


def test_an_unsafe_trajectory_is_refused_with_its_violations(robot):
    _at_start(robot)
    unsafe = _unsafe_policy()
    before = robot.get_state()
    report = robot.validate(unsafe, 1.0)
    assert not report.safe and not report.ready and any("acceleration" in v for v in report.violations)
    key = RolloutKey.of(unsafe, 1.0, episode=90, index=0)
    with pytest.raises(UnsafeTrajectoryRefused, match="acceleration") as info:
        robot.execute(unsafe, 1.0, key)
    assert info.value.violations == list(report.violations)
    after = robot.get_state()
    assert after.executions == before.executions
    np.testing.assert_array_equal(after.q, before.q)  # nothing moved


def test_a_move_outside_the_joint_range_is_refused(robot):
    target = POLICY.start_position.copy()
    target[3] = 3.5
    with pytest.raises(UnsafeTrajectoryRefused, match="elbow = 3.5 rad is outside the safe range"):
        robot.move_to(target)


def test_a_trajectory_that_does_not_start_where_the_arm_is_is_refused(robot):
    _at_start(robot)
    moved = POLICY.from_vector(POLICY.to_vector())
    shifted = dataclasses.replace(POLICY, start_position=POLICY.start_position + [0.1, 0, 0, 0])
    assert safety.check(shifted, raise_on_violation=False).ok
    report = robot.validate(shifted, 1.0)
    assert report.safe and not report.at_start and report.start_error == pytest.approx(0.1, abs=0.01)
    before = robot.get_state().executions
    with pytest.raises(NotAtStartError, match=r"starts 0\.\d+ rad from where the arm is") as info:
        robot.execute(shifted, 1.0, RolloutKey.of(shifted, 1.0, episode=91, index=0))
    assert "move_to" in str(info.value)
    assert robot.get_state().executions == before
    assert robot.validate(moved, 1.0).ready


def test_malformed_requests_and_unknown_jobs_get_clear_errors(robot, server):
    with pytest.raises(BadRequestError, match="body.q"):
        robot.request("move_to", {"lease_id": robot.lease_id, "q": [0.0, 1.0]})
    with pytest.raises(BadRequestError, match="body.wait"):
        robot.request("result", {"job_id": "x", "wait": -1})
    with pytest.raises(UnknownJobError, match="no job 'nope'"):
        robot.result("nope")
    context = zmq.Context.instance()
    sock = context.socket(zmq.DEALER)
    sock.linger = 0
    robot._credentials.apply(sock)
    sock.connect(server.endpoint)
    try:
        sock.send(b"\xc1 not msgpack")
        assert sock.poll(5000), "the server did not answer garbage"
        reply = decode_reply(sock.recv())
        assert not reply.ok and isinstance(reply.error, BadRequestError)
    finally:
        sock.close()


# ---- execution ---------------------------------------------------------------------------------------


def test_a_rollout_returns_the_500_hz_joint_log_and_the_ball_observations(robot):
    _at_start(robot)
    key = RolloutKey.of(POLICY, 0.6, episode=92, index=0)
    result = robot.execute(POLICY, 0.6, key)
    assert result.ok and result.kind == "rollout" and result.key == key and not result.replayed
    t = result.log["t"]
    np.testing.assert_allclose(np.diff(t), robot.info.control_dt)
    assert t[-1] == pytest.approx(0.6)  # 0.6 s is the end of a via-point segment of this pattern
    np.testing.assert_array_equal(result.log["q_ref"], POLICY.reference(t)[0])
    assert result.log["q"].shape == (len(t), 4) and result.tracking_error < robot.info.tracking_limit
    assert (
        result.balls["position"].shape == (len(result.balls["t"]), 2, 3)
        and abs(result.balls["release_time"]) <= POLICY.hold
    )


def test_execute_is_idempotent_by_its_key(robot):
    _at_start(robot)
    key = RolloutKey.of(POLICY, 0.5, episode=93, index=0)
    first = robot.execute(POLICY, 0.5, key)
    executions = robot.get_state().executions
    again = robot.execute(
        POLICY, 0.5, key
    )  # the arm is not at the start any more: it would be refused if run
    assert again.replayed and not first.replayed
    np.testing.assert_array_equal(again.log["q"], first.log["q"])
    assert robot.get_state().executions == executions
    other = POLICY.from_vector(POLICY.to_vector() + 1e-3)
    clash = RolloutKey.of(other, 0.5, episode=93, index=0)
    with pytest.raises(IdempotencyConflictError, match="episode 93, index 0, attempt 0 already ran"):
        robot.execute(other, 0.5, clash)
    body = {
        "lease_id": robot.lease_id,
        "key": RolloutKey.of(other, 0.5, episode=94, index=0).to_wire(),
        "trajectory": {"policy": POLICY.to_dict(), "duration": 0.5},
    }
    with pytest.raises(BadRequestError, match="does not match the trajectory sent"):
        robot.request("execute", body)
    with pytest.raises(ValueError, match="does not match this policy"):
        robot.execute(POLICY, 0.5, clash)  # caught before sending
    assert robot.get_state().executions == executions


def test_the_state_stream_numbers_its_messages(robot):
    with robot.state_stream() as stream:
        stats = stream.collect(0.5)
    assert stats.received > 5
    seqs = [s.seq for s in stats.samples]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert stats.received + stats.lost == seqs[-1] - seqs[0] + 1
    assert all(s.mode in ("hold", "moving", "executing") and np.all(np.isfinite(s.q)) for s in stats.samples)


# ---- a paced twin: stop, interrupted calls, lost clients -----------------------------------------------


def test_stop_is_answered_during_a_rollout_and_aborts_it(paced):
    with (
        paced.client(name="operator", lease_wait=3.0) as robot,
        paced.client(name="bystander", control=False) as other,
    ):
        _at_start(robot)
        key = RolloutKey.of(POLICY, 5.0, episode=0, index=0)
        outcome = {}
        runner = threading.Thread(target=lambda: outcome.update(result=robot.execute(POLICY, 5.0, key)))
        runner.start()
        _wait_for_mode(other, "executing")
        reply = other.stop()  # the stop socket needs no lease
        runner.join(timeout=10)
        assert reply == {"aborted": key.rollout_id, "held": True}
        result = outcome["result"]
        assert result.status == "aborted" and "stop requested by bystander" in result.reason
        assert len(result.log["t"]) == 0 or result.log["t"][-1] < 4.0  # empty: stopped before its first step
        state = other.get_state()  # the stop latches: the robot holds until the lease holder acknowledges
        assert state.mode == "stopped" and state.stop.source == "stop" and state.stop.job == key.rollout_id
        assert robot.acknowledge_stop() == state.stop
        assert other.get_state().mode == "hold" and other.get_state().needs_move


def test_an_interrupted_call_does_not_wedge_the_client(paced):
    with paced.client(name="notebook", lease_wait=3.0) as robot:
        _at_start(robot)
        key = RolloutKey.of(POLICY, 2.0, episode=1, index=0)
        job = robot.request(
            "execute",
            {"lease_id": robot.lease_id, "key": key.to_wire(), "trajectory": _doc(POLICY, 2.0), "wait": 0.0},
        )
        previous = signal.signal(signal.SIGALRM, _interrupt)
        signal.setitimer(signal.ITIMER_REAL, 0.2)
        try:
            with pytest.raises(KeyboardInterrupt):
                robot.result(job["job_id"], wait=5.0)  # Ctrl-C while the server holds the reply
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
        state = robot.get_state()  # the next call works and gets its own reply
        assert state.mode == "executing" and state.job == key.rollout_id
        result = robot.wait(robot.result(key.rollout_id))
        assert result.ok and result.key == key


def _interrupt(*_):
    raise KeyboardInterrupt


@pytest.mark.slow
def test_a_lost_client_sends_the_robot_to_hold_when_asked_to(tmp_path):
    with LocalServer(fast=False, args=["--lease-ttl", "0.5", "--abort-on-client-loss", "--no-noise"]) as srv:
        script = textwrap.dedent(
            f"""
            from jugglelib.policy import demo_pattern
            from jugglelib.robot import RobotClient, RolloutKey
            policy = demo_pattern()
            robot = RobotClient({srv.endpoint!r}, keys={str(srv.keys)!r}, name="doomed")
            robot.move_to(policy.start_position)
            robot.execute(policy, 8.0, RolloutKey.of(policy, 8.0, 0, 0))
            """
        )
        doomed = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE)
        try:
            with srv.client(name="watcher", control=False) as watcher:
                state = _wait_for_mode(watcher, "executing", timeout=30)
                doomed.kill()
                result = watcher.wait(watcher.result(state.job), timeout=10)
                assert (
                    result.status == "aborted" and "'doomed" in result.reason and "was lost" in result.reason
                )
                assert result.log["t"][-1] < 7.0
                state = watcher.get_state()
                assert state.lease_holder is None and state.mode == "stopped"
                assert state.stop.source == "client_lost" and state.stop.job == result.job_id
                watcher.acquire()
                assert watcher.acknowledge_stop().source == "client_lost"
        finally:
            doomed.kill()
            doomed.wait(timeout=10)


def test_the_server_shuts_down_cleanly_on_sigterm():
    with LocalServer(fast=True) as srv:
        assert srv.stop() == 0
        assert "robot server stopped" in srv.log()


# ---- a faulted robot (in-process server, a backend that faults) ------------------------------------


class FaultingBackend(RobotBackend):
    """Faults on the first motion, like an arm whose motor driver trips."""

    kind = "test"

    def __init__(self):
        self._fault = None

    def state(self):
        return JointState(0.0, POLICY.start_position.copy(), np.zeros(4))

    def run(self, reference, *, abort, tracking_limit, rollout=None):
        self._fault = "motor driver of the elbow tripped"
        raise RobotFault(self._fault)

    def hold(self):
        pass

    @property
    def fault(self):
        return self._fault


def test_a_faulted_robot_refuses_motion_with_advice():
    server = RobotServer(FaultingBackend(), ServerConfig(bind="tcp://127.0.0.1:0", insecure=True))
    server.start()
    stop = threading.Event()
    loop = threading.Thread(target=server.serve, args=(stop,))
    loop.start()
    try:
        with RobotClient(server.endpoints["endpoint"], timeout=5.0) as robot:
            result = robot.move_to(POLICY.start_position + 0.01)
            assert result.status == "aborted" and "robot fault: motor driver" in result.reason
            assert robot.get_state().mode == "fault"
            with pytest.raises(RobotFaultedError, match="elbow tripped") as info:
                robot.move_to(POLICY.start_position)
            assert "operator" in str(info.value)
    finally:
        stop.set()
        loop.join(timeout=10)
        server.close()


def test_settings_are_checked():
    with pytest.raises(ValueError, match="lease_ttl"):
        ServerConfig(insecure=True, lease_ttl=0)
    with pytest.raises(ValueError, match="loopback"):
        ServerConfig(bind="tcp://0.0.0.0:5555", insecure=True)
    with pytest.raises(ValueError, match="CURVE keys"):
        ServerConfig()


def _doc(policy, duration):
    from jugglelib.robot.protocol import trajectory_document

    return trajectory_document(policy, duration)
