"""The robot server's networking: three ZeroMQ sockets behind CURVE, held replies, the stop socket's thread
and the state publisher (docs/robot-protocol.md, sections 1, 6 and 7).

* **main** (ROUTER): requests and replies; a reply may be held until its job finishes (:class:`HeldReplies`).
* **stop** (ROUTER): served by a thread of its own (:meth:`Transport.serve_stops`), so a stop is answered
  whatever the main loop is doing.
* **state** (PUB): the robot state at ``state_rate`` Hz with a sequence number (:meth:`Transport.publish`).

Authentication is ZeroMQ's ZAP with CURVE keys: only clients whose public key file is in the allow-list
folder complete the handshake; the others get nothing at all.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import zmq
from zmq.auth.thread import ThreadAuthenticator

from jugglelib.robot import keys
from jugglelib.robot.config import ServerConfig, bind_address
from jugglelib.robot.protocol import (
    MAX_MESSAGE_BYTES,
    STATE_TOPIC,
    ServerError,
    encode_reply,
    pack,
    read_stop,
)

log = logging.getLogger("jugglelib.robot.server")
ZAP_DOMAIN = b"jugglelib"
_POLL_MS = 10
_STOP_POLL_MS = 50


@dataclass
class HeldReply:
    """A reply the server sends once ``ready()`` or at ``deadline`` (time.monotonic()), whichever is first."""

    identity: bytes
    request_id: str
    ready: Callable[[], bool]
    render: Callable[[], dict]  # the reply body, made when it is sent
    deadline: float


class Transport:
    """The three sockets of one server; :meth:`bind` first, :meth:`close` last."""

    def __init__(self, config: ServerConfig):
        self.config = config
        self.context = zmq.Context()
        self._auth: ThreadAuthenticator | None = None
        self._key_names: dict[bytes, str] = {}
        self._held: list[HeldReply] = []
        self.public_key: str | None = None
        self.endpoints: dict[str, str] = {}
        self.router = self.pub = self.stop_socket = None

    # ---- set-up -------------------------------------------------------------------------------------

    def _authenticate(self) -> tuple[bytes, bytes] | None:
        """Start ZAP with the allow-list; returns the server's keypair (None when insecure)."""
        cfg = self.config
        if cfg.insecure:
            return None
        secret = keys.load_secret(cfg.server_secret)
        for file in keys.check_allow_list(cfg.allowed_keys):
            self._key_names[keys.load_public(file)] = file.stem
        self._auth = ThreadAuthenticator(self.context, log=logging.getLogger("jugglelib.robot.auth"))
        self._auth.start()
        self._auth.configure_curve(domain=ZAP_DOMAIN.decode(), location=str(cfg.allowed_keys))
        self.public_key = secret[0].decode("ascii")
        return secret

    def _socket(self, kind: int, endpoint: str, secret: tuple[bytes, bytes] | None) -> zmq.Socket:
        sock = self.context.socket(kind)
        sock.linger = 0
        if secret is not None:
            sock.curve_publickey, sock.curve_secretkey = secret
            sock.curve_server = True
            sock.zap_domain = ZAP_DOMAIN
        if kind == zmq.ROUTER:
            sock.maxmsgsize = MAX_MESSAGE_BYTES  # requests are small; refuse anything absurd before parsing
        try:
            sock.bind(bind_address(endpoint))
        except zmq.ZMQError:
            sock.close(linger=0)
            raise
        return sock

    def bind(self) -> dict[str, str]:
        """Authenticate and bind the three sockets; returns the bound endpoints."""
        secret = self._authenticate()
        main, state, stop = self.config.endpoints()
        try:
            self.router = self._socket(zmq.ROUTER, main, secret)
            self.pub = self._socket(zmq.PUB, state, secret)
            self.stop_socket = self._socket(zmq.ROUTER, stop, secret)
        except zmq.ZMQError as exc:
            self.close()
            raise OSError(f"cannot bind the robot server's sockets ({main}, {state}, {stop}): {exc}") from exc
        self.endpoints = {
            "endpoint": self.router.last_endpoint.decode(),
            "state_endpoint": self.pub.last_endpoint.decode(),
            "stop_endpoint": self.stop_socket.last_endpoint.decode(),
        }
        return dict(self.endpoints)

    def peer_name(self, frame: zmq.Frame) -> str:
        """The allow-list name of the key that sent ``frame`` ("anonymous" without CURVE)."""
        try:
            user = frame.get("User-Id")
        except (zmq.ZMQError, KeyError):
            return "anonymous"
        if not user:
            return "anonymous"
        return self._key_names.get(user.encode("ascii"), f"key {user[:8]}...")

    # ---- main socket --------------------------------------------------------------------------------

    def receive(self, poller: zmq.Poller) -> Iterator[list[zmq.Frame]]:
        """The messages waiting on the main socket (up to 100 per call, after a short poll)."""
        if not poller.poll(_POLL_MS):
            return
        for _ in range(100):
            try:
                yield self.router.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return

    def send(self, identity: bytes, *data: bytes) -> None:
        try:
            self.router.send_multipart([identity, *data], zmq.NOBLOCK)
        except zmq.ZMQError as exc:  # the peer went away: nothing to answer
            log.debug("reply dropped: %s", exc)

    def hold(self, reply: HeldReply) -> None:
        self._held.append(reply)
        self.flush_held()

    def flush_held(self) -> None:
        """Send every held reply whose job finished or whose wait ran out."""
        if not self._held:
            return
        now = time.monotonic()
        keep = []
        for held in self._held:
            if held.ready() or now >= held.deadline:
                self.send(held.identity, encode_reply(held.request_id, held.render()))
            else:
                keep.append(held)
        self._held = keep

    # ---- stop socket and state stream (each in its own thread) --------------------------------------

    def serve_stops(
        self,
        stop: Callable[[object, str, tuple[str, ...]], dict],
        hold: Callable[[], None],
        shutdown: threading.Event,
    ) -> None:
        """Obey every message on the stop socket as a stop (DEALER or REQ framing, any version, any body:
        :func:`~jugglelib.robot.protocol.read_stop`) until ``shutdown``; the reply lists what was malformed."""
        poller = zmq.Poller()
        poller.register(self.stop_socket, zmq.POLLIN)
        while not shutdown.is_set():
            if not poller.poll(_STOP_POLL_MS):
                continue
            try:
                frames = self.stop_socket.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                continue
            request = read_stop(frames[-1].bytes, anything=True)
            try:
                reply = encode_reply(
                    request.id, stop(request.body, self.peer_name(frames[-1]), request.warnings)
                )
            except Exception as exc:
                log.exception("error on the stop socket")
                hold()
                reply = encode_reply(
                    request.id, error=ServerError(f"stop: {exc!r} (the arm was told to hold)")
                )
            try:  # a REQ's empty delimiter frame (and any other envelope) goes back before the reply
                self.stop_socket.send_multipart([f.bytes for f in frames[:-1]] + [reply], zmq.NOBLOCK)
            except zmq.ZMQError:
                pass

    def publish(self, state: Callable[[int], dict], shutdown: threading.Event) -> None:
        """Publish ``state(seq)`` at the configured rate until ``shutdown``; a slow subscriber loses messages."""
        period = 1.0 / self.config.state_rate
        seq = 0
        tick = time.monotonic()
        while not shutdown.is_set():
            seq += 1
            try:
                self.pub.send_multipart([STATE_TOPIC, pack(state(seq))], zmq.NOBLOCK)
            except zmq.ZMQError:
                pass  # no subscriber can keep up: the stream drops, the sequence numbers show it
            tick += period
            delay = tick - time.monotonic()
            if delay > 0:
                shutdown.wait(delay)
            elif delay < -0.25:
                tick = time.monotonic()  # far behind (a stalled machine): resynchronise rather than burst

    # ---- shutdown -----------------------------------------------------------------------------------

    def close(self) -> None:
        """Close the sockets, stop ZAP and the context (idempotent)."""
        if self.context.closed:
            return
        for sock in (self.router, self.pub, self.stop_socket):
            if sock is not None and not sock.closed:
                sock.close(linger=0)
        if self._auth is not None:
            self._auth.stop()
            self._auth = None
        self.context.destroy(linger=0)
