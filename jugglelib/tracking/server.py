"""A NatNet server over UDP, the way Motive serves: a command channel, and frames in unicast or multicast.

The server binds its command socket on ``interface:command_port`` (Motive: 1510) and answers, to the
address each request came from:

* NAT_CONNECT with NAT_SERVERINFO (application name and version, the NatNet version it streams, the host
  clock frequency of the frames' camera stamps, the data port, and multicast or unicast with the group).
  In unicast the sender becomes a client: frames go to that address (the client's command socket, where
  the SDK's clients read them: its Python client's unicast data socket is bound to an ephemeral port it
  never announces, and its command thread unpacks frames);
* NAT_KEEPALIVE: the client stays subscribed. A unicast client not heard from for ``client_timeout``
  seconds is dropped, as Motive drops clients that stop sending keep-alives; NAT_DISCONNECT drops it now;
  The reply goes out before the client is subscribed, so a client's first frame never arrives before
  the server info that says how to read it;
* NAT_REQUEST_MODELDEF with NAT_MODELDEF (what the stream's version can carry:
  :meth:`~jugglelib.tracking.modeldef.ModelDefinitions.as_streamed`); NAT_REQUEST_FRAMEOFDATA with the
  latest frame; whatever payload the client put on these or on NAT_KEEPALIVE is ignored (``libNatNet``
  sends some);
* NAT_ECHOREQUEST with NAT_ECHORESPONSE: the client's timestamp echoed and the server's clock when the
  request arrived, in the clock of the frames' camera and transmit stamps (:data:`TICKS_PER_SECOND`; the
  last frame's transmit stamp is taken as the time it was sent), so that a client's clock sync
  (``libNatNet`` sends one about four times a second) gives its latencies in the frames' clock;
* NAT_REQUEST strings (:meth:`NatNetServer.command_response`, Motive's commands where the twin has the
  state): ``Bitstream`` (answered ``Bitstream,M.m`` without a NUL), ``Bitstream,M.m[.r[.b]]`` (switch the
  stream version: frames, model definitions and NAT_SERVERINFO follow it; answered 0, or 1 for a version
  not in :data:`~jugglelib.tracking.wire.CHECKED_VERSIONS`), ``FrameRate`` (f32 Hz),
  ``UnitsToMillimeters`` (f32 1000: the twin's units are metres), ``CurrentMode`` (i32, :data:`MODE_LIVE`
  or :data:`MODE_EDIT`), ``LiveMode`` and ``EditMode`` (switch it; 0), ``TimelinePlay``, ``TimelineStop``,
  ``SetPlaybackStartFrame,N``, ``SetPlaybackStopFrame,N``, ``SetPlaybackCurrentFrame,N``,
  ``SetPlaybackLooping[,0|1]`` (no argument: on; the :class:`Timeline` a :class:`Player` follows; answered
  0, or 1 for a bad argument), ``GetProperty,node,name`` (a string) and ``SetProperty,node,name,value`` (0,
  or 1 for a property the twin does not hold or cannot set; :meth:`NatNetServer.properties`), ``Disconnect`` (as
  NAT_DISCONNECT; answered 0). Anything else, and any message a server does not take, gets
  NAT_UNRECOGNIZED_REQUEST, as Motive answers an unknown command.

Frames carry the frame-params bits of the server's state: 0x04 in edit mode, and 0x08 "bitstream version
changed" for :data:`BITSTREAM_CHANGED_SECONDS` of frames after a version switch. Frames
(:meth:`NatNetServer.send_frame`) go from the data socket to every live unicast client, or in
multicast to ``multicast_group:data_port`` on ``interface`` (TTL 1, looped back to this host). Malformed
requests are counted and otherwise ignored, and each address is held to ``max_requests_per_second``
(a flood of requests costs the server nothing but the reading). An exception while answering a request
never stops the command thread: it is logged and counted (:attr:`ServerStats.errors`), the request is
answered with NAT_UNRECOGNIZED_REQUEST where it was read, and the thread goes on.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import logging
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from jugglelib import validate
from jugglelib.tracking import messages as msg
from jugglelib.tracking.modeldef import ModelDefinitions
from jugglelib.tracking.natnet import Frame
from jugglelib.tracking.wire import CHECKED_VERSIONS, MAX_PACKET_BYTES, NatNetError, check_version

log = logging.getLogger(__name__)

DEFAULT_COMMAND_PORT = 1510  # Motive's defaults [natnet-docs, NatNet 4.1]
DEFAULT_DATA_PORT = 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"
TICKS_PER_SECOND = 10_000_000  # the twin's stand-in for the host high-resolution clock
MODE_LIVE, MODE_EDIT = 0, 1  # "CurrentMode" answers [natnet-docs, Remote Requests/Commands]
UNITS_TO_MILLIMETERS = 1000.0  # the twin's positions are in metres
MAX_PROPERTIES = 256  # SetProperty entries held (this project's choice: bounded memory)
FRAME_EDIT_MODE = 0x04  # frame params bits [natnet-sdk, NatNetTypes.h sFrameOfMocapData.params]
FRAME_BITSTREAM_CHANGED = 0x08
BITSTREAM_CHANGED_SECONDS = 1.0  # frames flagged after a version switch (this project's choice: Motive's
# count is not documented; PacketClient skips every frame after its Bitstream request until one is flagged)


def _ticks(seconds: float) -> int:
    return int(seconds * TICKS_PER_SECOND)


class ServerError(validate.InputError):
    """Bad settings for a NatNet server."""


def ipv4(value, name: str, *, error=validate.InputError, multicast: bool | None = None) -> str:
    """``value`` as a dotted IPv4 address; ``multicast`` True/False requires it to be (not to be) one."""
    try:
        address = ipaddress.IPv4Address(value)
    except (ipaddress.AddressValueError, ValueError) as exc:
        raise error(f"{name} must be an IPv4 address, got {value!r}: {exc}") from None
    if multicast is not None and address.is_multicast != multicast:
        kind = "a multicast address (224.0.0.0/4)" if multicast else "a unicast address"
        raise error(f"{name} must be {kind}, got {value}")
    return str(address)


def free_port(interface: str) -> int:
    """A UDP port free on ``interface`` now (for a multicast group port asked as 0, e.g. in tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((interface, 0))
        return probe.getsockname()[1]


@dataclass
class ServerStats:
    """What the server has done (counters only grow)."""

    requests: int = 0
    bad_requests: int = 0
    flooded: int = 0  # requests ignored: over an address's rate
    connects: int = 0
    frames_sent: int = 0
    send_errors: int = 0
    clients_dropped: int = 0
    unrecognized: int = 0
    errors: int = 0  # exceptions while answering a request (logged; the command thread goes on)
    by_message: dict = field(default_factory=dict)


@dataclass
class Timeline:
    """Motive's playback controls as the twin holds them (``TimelinePlay``/``TimelineStop``,
    ``SetPlayback*``); a :class:`Player` follows them. ``stop_frame``/``looping`` None: the Player's own
    count and loop setting; ``seek``: a ``SetPlaybackCurrentFrame`` not yet taken up by the Player."""

    playing: bool = True
    start_frame: int = 0
    stop_frame: int | None = None
    looping: bool | None = None
    seek: int | None = None


class NatNetServer:
    """Serve the NatNet command channel and send frames (see the module docstring).

    ``port=0`` for either port binds an ephemeral one (see :attr:`command_port`, :attr:`data_port`). Use as a
    context manager or call :meth:`close`.
    """

    def __init__(
        self,
        *,
        interface: str = "127.0.0.1",
        command_port: int = DEFAULT_COMMAND_PORT,
        data_port: int = DEFAULT_DATA_PORT,
        multicast_group: str | None = None,
        version=(4, 1),
        model_definitions: ModelDefinitions | None = None,
        rate: float = 240.0,
        application: str = "jugglelib natnet-twin",
        app_version=(0, 1, 0, 0),
        client_timeout: float = 5.0,
        max_clients: int = 32,
        max_requests_per_second: int = 2000,
        mode: int = MODE_LIVE,
    ):
        self.interface = ipv4(interface, "interface", error=ServerError, multicast=False)
        self.multicast_group = (
            None
            if multicast_group is None
            else ipv4(multicast_group, "multicast_group", error=ServerError, multicast=True)
        )
        for name, port in (("command_port", command_port), ("data_port", data_port)):
            validate.integer(port, name, minimum=0, maximum=65535, error=ServerError)
        self.version = check_version(version)
        self.model_definitions = model_definitions or ModelDefinitions()
        self.rate = validate.positive(rate, "rate", unit="Hz", error=ServerError)
        self.application = str(application)
        self.app_version = tuple(app_version)
        self.client_timeout = validate.positive(client_timeout, "client_timeout", unit="s", error=ServerError)
        self.max_clients = validate.integer(max_clients, "max_clients", minimum=1, error=ServerError)
        self.max_requests = validate.integer(
            max_requests_per_second, "max_requests_per_second", minimum=1, error=ServerError
        )
        self.mode = validate.integer(mode, "mode", minimum=MODE_LIVE, maximum=MODE_EDIT, error=ServerError)
        self.timeline = Timeline()
        self._properties: dict[tuple[str, str], str] = {}
        self.stats = ServerStats()
        self._lock = threading.Lock()
        self._clients: dict[tuple[str, int], float] = {}  # address -> last heard (monotonic s)
        self._window: dict[tuple[str, int], tuple[int, int]] = {}  # address -> (second, requests)
        self._last_frame: Frame | None = None
        self._clock_offset = 0  # frames' clock minus the monotonic clock, in ticks (send_frame)
        self._flag_frames = 0  # frames still to flag FRAME_BITSTREAM_CHANGED
        self._sockets: list[socket.socket] = []
        try:
            self._command = self._udp((self.interface, command_port))
            # unicast: frames leave from the data port; multicast: the data port is the group's
            self._data = self._udp((self.interface, data_port if self.multicast_group is None else 0))
            if self.multicast_group is not None:
                self._data.setsockopt(
                    socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.interface)
                )
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            self._wake_r, self._wake_w = socket.socketpair()
            self._sockets += [self._wake_r, self._wake_w]
        except OSError:
            self.close()
            raise
        self._group_port = data_port or (free_port(self.interface) if self.multicast_group else 0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="natnet-server", daemon=True)
        self._thread.start()

    def _udp(self, address) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        self._sockets.append(sock)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        return sock

    # ---- properties ---------------------------------------------------------------------------------

    @property
    def command_port(self) -> int:
        return self._command.getsockname()[1]

    @property
    def data_port(self) -> int:
        """The port frames go to in multicast, the port they leave from in unicast."""
        return self._group_port if self.multicast_group is not None else self._data.getsockname()[1]

    @property
    def clients(self) -> list[tuple[str, int]]:
        """The unicast clients that frames go to now."""
        with self._lock:
            self._expire(time.monotonic())
            return list(self._clients)

    def server_info(self) -> msg.ServerInfo:
        return msg.ServerInfo(
            self.application,
            (*self.app_version, 0, 0, 0, 0)[:4],
            (*self.version, 0, 0),
            TICKS_PER_SECOND,
            self.data_port,
            self.multicast_group is not None,
            self.multicast_group or "0.0.0.0",
        )

    # ---- frames -------------------------------------------------------------------------------------

    def send_frame(self, frame: Frame) -> int:
        """Send one frame to the subscribers (encoded in the current stream version); returns to how many."""
        flags = (FRAME_EDIT_MODE if self.mode == MODE_EDIT else 0) | (
            FRAME_BITSTREAM_CHANGED if self._flag_frames > 0 else 0
        )
        if flags & ~frame.params:
            frame = dataclasses.replace(frame, params=frame.params | flags)
        with self._lock:
            self._flag_frames -= self._flag_frames > 0
            self._last_frame = frame
            if frame.transmit:  # the frames' clock, for echo answers: their transmit stamp is "now"
                self._clock_offset = frame.transmit - _ticks(time.monotonic())
            version = self.version
            if self.multicast_group is not None:
                targets = [(self.multicast_group, self._group_port)]
            else:
                self._expire(time.monotonic())
                targets = list(self._clients)
        data = msg.encode_message(frame, version)
        sent = 0
        for address in targets:
            try:
                self._data.sendto(data, address)
                sent += 1
            except OSError:
                self.stats.send_errors += 1
        self.stats.frames_sent += sent > 0
        return sent

    def _expire(self, now: float) -> None:
        for address, heard in list(self._clients.items()):
            if now - heard > self.client_timeout:
                del self._clients[address]
                self.stats.clients_dropped += 1

    # ---- the command channel ------------------------------------------------------------------------

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._command, self._wake_r], [], [])
            except (OSError, ValueError):
                return  # closed
            if self._wake_r in ready:
                return
            try:
                data, address = self._command.recvfrom(MAX_PACKET_BYTES)
            except OSError:
                continue  # e.g. ICMP port unreachable from a client that went away
            self._handle(data, address)

    def _allowed(self, address, now: float) -> bool:
        second = int(now)
        start, n = self._window.get(address, (second, 0))
        if start != second:
            start, n = second, 0
        if len(self._window) > 4 * self.max_clients and address not in self._window:
            self._window.clear()  # bounded memory under a flood from many addresses
        self._window[address] = (start, n + 1)
        return n < self.max_requests

    def _handle(self, data: bytes, address) -> None:
        now = time.monotonic()
        self.stats.requests += 1
        if not self._allowed(address, now):
            self.stats.flooded += 1
            return
        try:
            request = msg.parse_message(data, self.version)
        except NatNetError:
            self.stats.bad_requests += 1
            return
        except Exception:  # a bug in a reader: never let it stop the command thread
            self._error("reading", data, address)
            return
        name = (
            type(request).__name__ if not isinstance(request, msg.Empty) else f"Empty({request.message_id})"
        )
        self.stats.by_message[name] = self.stats.by_message.get(name, 0) + 1
        try:
            reply = self._reply(request, address, now)
        except Exception:
            self._error("answering", data, address)
            reply = msg.encode_message(msg.Empty(msg.NAT_UNRECOGNIZED_REQUEST))
        if not isinstance(request, msg.Connect):
            self._send_reply(reply, address)
            return
        with self._lock:  # send_frame waits for the lock: no frame overtakes the server info
            self._send_reply(reply, address)
            self._expire(now)
            if address in self._clients or len(self._clients) < self.max_clients:
                self._clients[address] = now

    def _send_reply(self, reply: bytes | None, address) -> None:
        if reply is not None:
            try:
                self._command.sendto(reply, address)
            except (OSError, NatNetError):
                self.stats.send_errors += 1

    def _error(self, doing: str, data: bytes, address) -> None:
        self.stats.errors += 1
        log.exception(
            "NatNet server: error %s a %d-byte request from %s:%d (first bytes %s); still serving",
            doing,
            len(data),
            *address,
            bytes(data[:16]).hex(),
        )

    def _reply(self, request, address, now: float) -> bytes | None:
        if isinstance(request, msg.Connect):
            self.stats.connects += 1
            return msg.encode_message(self.server_info())
        if isinstance(request, msg.EchoRequest):
            ticks = (_ticks(now) + self._clock_offset) & 0xFFFF_FFFF_FFFF_FFFF
            return msg.encode_message(msg.EchoResponse(request.timestamp, ticks))
        with self._lock:
            if address in self._clients:
                self._clients[address] = now
            version = self.version
        if isinstance(request, msg.Empty):
            if request.message_id == msg.NAT_KEEPALIVE:
                return None
            if request.message_id == msg.NAT_DISCONNECT:
                with self._lock:
                    self._clients.pop(address, None)
                return None
            if request.message_id == msg.NAT_REQUEST_MODELDEF:
                return msg.encode_message(self.model_definitions.as_streamed(version), version)
            if request.message_id == msg.NAT_REQUEST_FRAMEOFDATA:
                return msg.encode_message(self._last_frame or Frame(0), version)
        if isinstance(request, msg.Request):
            if request.text == "Disconnect":
                with self._lock:
                    self._clients.pop(address, None)
                return msg.encode_message(msg.Response.of_int(0))
            response = self.command_response(request.text)
            if response is not None:
                return msg.encode_message(response)
        self.stats.unrecognized += 1
        return msg.encode_message(msg.Empty(msg.NAT_UNRECOGNIZED_REQUEST))

    def command_response(self, text: str) -> msg.Response | None:
        """The answer to a NAT_REQUEST command string (see the module docstring); None: unrecognized."""
        command, _, argument = text.partition(",")
        if command == "Bitstream":
            return self._bitstream(argument)
        if command == "FrameRate" and not argument:
            return msg.Response.of_float(self.rate)
        if command == "UnitsToMillimeters" and not argument:
            return msg.Response.of_float(UNITS_TO_MILLIMETERS)
        if command == "CurrentMode" and not argument:
            return msg.Response.of_int(self.mode)
        if command in ("LiveMode", "EditMode") and not argument:
            with self._lock:
                self.mode = MODE_LIVE if command == "LiveMode" else MODE_EDIT
            return msg.Response.of_int(0)
        if command in ("TimelinePlay", "TimelineStop") and not argument:
            with self._lock:
                self.timeline.playing = command == "TimelinePlay"
            return msg.Response.of_int(0)
        if command in _PLAYBACK:
            return msg.Response.of_int(0 if self._playback(command, argument) else 1)
        if command == "GetProperty":
            value = self.properties().get(tuple(argument.split(",")))
            if value is None:
                return None
            # with its NUL, unless that makes the 4 bytes of a number (then without: 3 bytes)
            return msg.Response(text=value, nul=len(value.encode("utf-8", "surrogateescape")) != 3)
        if command == "SetProperty":
            node, _, rest = argument.partition(",")
            prop, _, value = rest.partition(",")
            return msg.Response.of_int(0 if self._set_property(node, prop, value) else 1)
        return None

    def _bitstream(self, argument: str) -> msg.Response:
        if not argument:
            return msg.Response(text=f"Bitstream,{self.version[0]}.{self.version[1]}", nul=False)
        try:
            parts = tuple(int(p) for p in argument.split("."))
            if tuple(parts[:2]) not in CHECKED_VERSIONS:  # a version the twin does not speak
                return msg.Response.of_int(1)
            version = check_version(parts)
        except (ValueError, NatNetError):
            return msg.Response.of_int(1)
        self.set_version(version)
        return msg.Response.of_int(0)

    def _playback(self, command: str, argument: str) -> bool:
        if command == "SetPlaybackLooping" and not argument:
            argument = "1"  # "SetPlaybackLooping" enables, "SetPlaybackLooping, 0" disables [natnet-docs]
        try:
            value = int(argument)
        except ValueError:
            return False
        if value < 0 or (command == "SetPlaybackLooping" and value not in (0, 1)):
            return False
        with self._lock:
            if command == "SetPlaybackLooping":
                self.timeline.looping = bool(value)
            else:
                setattr(self.timeline, _PLAYBACK[command], value)
        return True

    def properties(self) -> dict[tuple[str, str], str]:
        """What ``GetProperty,node,name`` answers: the frame rate (node ``""``, ``Master Rate``, Motive's name
        for it; read-only here), each rigid body's ``Name`` by its streaming id (``GetProperty,3,Name``, as
        Motive takes a streaming id for the node [natnet-docs, Remote Requests/Commands]), and what
        ``SetProperty`` stored (at most :data:`MAX_PROPERTIES`, for nodes the model definitions name)."""
        with self._lock:
            names = {(str(b.id), "Name"): b.name for b in self.model_definitions.rigid_bodies}
            return {("", "Master Rate"): f"{self.rate:g}", **names, **self._properties}

    def _set_property(self, node: str, prop: str, value: str) -> bool:
        names = {n for kind in self.model_definitions.names().values() for n in kind}
        if not prop or node not in names:
            return False
        with self._lock:
            if (node, prop) not in self._properties and len(self._properties) >= MAX_PROPERTIES:
                return False
            self._properties[(node, prop)] = value
        return True

    def timeline_state(self) -> Timeline:
        """A copy of the :class:`Timeline`, with its pending seek taken (for the Player)."""
        with self._lock:
            state = Timeline(**vars(self.timeline))
            self.timeline.seek = None
        return state

    def set_version(self, version) -> None:
        """Stream in another NatNet version from now on (as after a ``Bitstream,M.m`` command)."""
        version = check_version(version)
        with self._lock:
            if version != self.version:  # frames say so, as Motive's do [natnet-sdk, sFrameOfMocapData]
                self._flag_frames = max(1, round(BITSTREAM_CHANGED_SECONDS * self.rate))
            self.version = version

    # ---- lifetime -----------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop answering and close the sockets (idempotent)."""
        stop = getattr(self, "_stop", None)
        if stop is not None and not stop.is_set():
            stop.set()
            try:
                self._wake_w.send(b"x")
            except OSError:
                pass
            self._thread.join()
        for sock in self._sockets:
            sock.close()

    def __enter__(self) -> NatNetServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_PLAYBACK = {
    "SetPlaybackStartFrame": "start_frame",
    "SetPlaybackStopFrame": "stop_frame",
    "SetPlaybackCurrentFrame": "seek",
    "SetPlaybackLooping": "looping",
}


class Player:
    """Send ``frame_at(k)`` for k = 0, 1, ... through a server at ``rate`` Hz from a thread.

    ``frame_at`` returns the frame or None (a datagram lost on the way: nothing is sent); ``count`` frames,
    then stop, or with ``loop`` go on (``frame_at`` sees the running k). The server's :class:`Timeline`
    steers it as Motive's timeline steers a take: ``TimelineStop`` pauses it, ``TimelinePlay`` resumes,
    ``SetPlaybackCurrentFrame`` jumps to that k, and once a stop frame or ``SetPlaybackLooping`` is set the
    run ends at ``min(count, stop frame + 1)``: it starts again at the start frame, and without looping
    pauses there (as after ``TimelineStop``) until ``TimelinePlay``. :meth:`wait` waits for
    the end, :meth:`stop` ends it.
    """

    def __init__(
        self, server: NatNetServer, frame_at: Callable[[int], Frame | None], count: int, *, loop: bool = False
    ):
        self.server = server
        self.frame_at = frame_at
        self.count = validate.integer(count, "count", minimum=1, error=ServerError)
        self.loop = bool(loop)
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, name="natnet-player", daemon=True)
        self._thread.start()

    def _play(self) -> None:
        period = 1.0 / self.server.rate
        start = time.perf_counter()
        k = 0
        while not self._stop.is_set():
            timeline = self.server.timeline_state()
            if timeline.seek is not None or not timeline.playing:
                if timeline.seek is not None:
                    k = timeline.seek if self.loop else min(timeline.seek, self.count - 1)
                if not timeline.playing:
                    if self._stop.wait(period):
                        break
                    start = time.perf_counter() - k * period  # resume from here, no burst
                    continue
                start = time.perf_counter() - k * period
            steered = timeline.stop_frame is not None or timeline.looping is not None
            end = self.count if timeline.stop_frame is None else min(self.count, timeline.stop_frame + 1)
            if (steered or not self.loop) and k >= end:
                if not steered:
                    break  # count frames sent: done
                k = min(timeline.start_frame, end - 1)
                start = time.perf_counter() - k * period
                if not (self.loop if timeline.looping is None else timeline.looping):
                    self.server.command_response("TimelineStop")  # the take ends: rewound and paused
                    continue
            delay = start + k * period - time.perf_counter()
            if delay > 0 and self._stop.wait(delay):
                break
            frame = self.frame_at(k)
            if frame is not None:
                self.server.send_frame(frame)
                self.sent += 1
            k += 1

    @property
    def playing(self) -> bool:
        return self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self.playing

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
