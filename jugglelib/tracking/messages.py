"""The NatNet command channel (UDP, Motive's port 1510): its messages, parsed and encoded.

A client sends requests to the server's command port from one socket and gets the replies on it. Message
ids and payloads ([natnet-sdk, ``NatNetTypes.h``: ``sSender``, ``sSender_Server`` and
``sConnectionOptions``, all ``#pragma pack(1)``]; [natnetsdk, ``NatNetClient.py`` ``send_request`` and
``__process_message``])::

    0   NAT_CONNECT               sSender (char[256] name, u8[4] app version, u8[4] NatNet version)
                                  + sConnectionOptions (bool subscribed data only, u8[4] bitstream version
                                  wanted, 0.0.0.0: the server's own) + padding; an empty payload (older
                                  clients) means the same as all zeros
    1   NAT_SERVERINFO            sSender, then (NatNet 3.0+ servers) u64 high-resolution clock frequency
                                  [ticks/s], u16 data port, bool multicast, u8[4] multicast group: 279 bytes
    2   NAT_REQUEST               a command string ("Bitstream", "FrameRate", ...)
    3   NAT_RESPONSE              4 bytes: a number (i32, or f32 for some commands); else a string
                                  ("Bitstream,4.1": Motive sends it without a NUL, see below)
    4   NAT_REQUEST_MODELDEF      no payload needed -> NAT_MODELDEF (:mod:`jugglelib.tracking.modeldef`)
    6   NAT_REQUEST_FRAMEOFDATA   no payload needed -> NAT_FRAMEOFDATA (:mod:`jugglelib.tracking.natnet`)
    8   NAT_MESSAGESTRING         a string from the server
    9   NAT_DISCONNECT            no payload needed
    10  NAT_KEEPALIVE             no payload needed; a unicast client sends it so the server keeps sending
                                  it frames
    11  NAT_DISCONNECTBYTIMEOUT   no payload needed
    12  NAT_ECHOREQUEST           u64 the client's timestamp       -> NAT_ECHORESPONSE
    13  NAT_ECHORESPONSE          u64 the request's timestamp, echoed; u64 the server's clock when the
                                  request arrived [python-natnet, ``EchoRequestMessage.py``,
                                  ``EchoResponseMessage.py``]
    14  NAT_DISCOVERY             kept as its bytes
    100 NAT_UNRECOGNIZED_REQUEST  no payload; the server's answer to a request it does not know

Ids 11 to 14 are those of [natnet-sdk, ``NatNetTypes.h``]. Messages without a payload of their own
(:class:`Empty`) keep whatever payload a client sends: the SDK's Python client appends one NUL to every
request, and OptiTrack's ``libNatNet`` sends its 264-byte ``sSender`` with NAT_KEEPALIVE and 4 bytes
(0xFFFFFFFF) with NAT_REQUEST_MODELDEF (seen on the wire from ``libNatNet`` 4.1.0, see ``docs/natnet.md``).
Strings are read with or without their NUL (NUL bytes after the text are padding); the SDK's Python
client cannot read a ``Bitstream,M.m`` answer that has one (``int("1\0")`` fails in its command thread),
so a server answers it without. The header's declared payload size is not trusted (the datagram's length
is); every byte must be accounted for.
:func:`parse_message` reads any of these, a frame or a model definition message (the last two need the
stream's version), and raises :class:`~jugglelib.tracking.wire.NatNetError` for anything else.
"""

from __future__ import annotations

import ipaddress
import struct
from dataclasses import dataclass, field

from jugglelib import validate
from jugglelib.tracking import wire
from jugglelib.tracking.modeldef import (
    NAT_MODELDEF,
    ModelDefinitions,
    encode_model_definitions,
    parse_model_definitions,
)
from jugglelib.tracking.natnet import NAT_FRAMEOFDATA, Frame, encode_frame, parse_frame
from jugglelib.tracking.wire import MAX_NAME_BYTES, NatNetError, Reader

__all__ = [
    "NAT_CONNECT",
    "NAT_DISCONNECT",
    "NAT_DISCONNECTBYTIMEOUT",
    "NAT_DISCOVERY",
    "NAT_ECHOREQUEST",
    "NAT_ECHORESPONSE",
    "NAT_KEEPALIVE",
    "NAT_MESSAGESTRING",
    "NAT_REQUEST",
    "NAT_REQUEST_FRAMEOFDATA",
    "NAT_REQUEST_MODELDEF",
    "NAT_RESPONSE",
    "NAT_SERVERINFO",
    "NAT_UNRECOGNIZED_REQUEST",
    "Connect",
    "EchoRequest",
    "EchoResponse",
    "Empty",
    "MessageString",
    "Request",
    "Response",
    "ServerInfo",
    "encode_message",
    "parse_message",
]

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_REQUEST_FRAMEOFDATA = 6
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_DISCONNECTBYTIMEOUT = 11
NAT_ECHOREQUEST = 12
NAT_ECHORESPONSE = 13
NAT_DISCOVERY = 14
NAT_UNRECOGNIZED_REQUEST = 100
EMPTY_MESSAGES = (
    NAT_REQUEST_MODELDEF,
    NAT_REQUEST_FRAMEOFDATA,
    NAT_DISCONNECT,
    NAT_KEEPALIVE,
    NAT_DISCONNECTBYTIMEOUT,
    NAT_DISCOVERY,
    NAT_UNRECOGNIZED_REQUEST,
)
_U64 = struct.Struct("<Q")
_ECHO_RESPONSE = struct.Struct("<QQ")

_SENDER = struct.Struct(f"<{MAX_NAME_BYTES}s4B4B")  # 264 bytes
_SERVER_TAIL = struct.Struct("<QH?4B")  # 15 bytes
_OPTIONS = struct.Struct("<?4B")  # 5 bytes
CONNECT_PAYLOAD_BYTES = (
    271  # what the SDK's Python client sends [natnetsdk, send_request]: sSender, options, 2 zeros
)
MAX_CONNECT_PAYLOAD_BYTES = 512  # room for longer connection options (this project's choice)
Version4 = tuple[int, int, int, int]


def _version4(value, name: str) -> Version4:
    parts = tuple(value)
    if len(parts) != 4 or any(not validate.is_a(p, int) or not 0 <= p <= 255 for p in parts):
        raise NatNetError(name, None, f"{value!r} must be 4 ints in 0..255 (major, minor, build, revision)")
    return parts  # type: ignore[return-value]


def _sender_name(raw: bytes, name: str, offset: int) -> str:
    nul = raw.find(b"\0")
    if nul < 0:
        raise NatNetError(name, offset, f"no NUL terminator within {MAX_NAME_BYTES} bytes")
    return raw[:nul].decode("utf-8", "surrogateescape")


def _sender_bytes(application: str, app_version, natnet_version, name: str) -> bytes:
    raw = wire.name_bytes(application, f"{name}.application")
    return wire.pack(
        _SENDER,
        name,
        raw,
        *_version4(app_version, f"{name}.app_version"),
        *_version4(natnet_version, f"{name}.natnet_version"),
    )


@dataclass(frozen=True)
class Connect:
    """NAT_CONNECT. ``bitstream_version`` (0, 0, 0, 0): stream the server's own version."""

    application: str = "jugglelib"
    app_version: Version4 = (0, 0, 0, 0)
    natnet_version: Version4 = (4, 1, 0, 0)
    subscribed_data_only: bool = False
    bitstream_version: Version4 = (0, 0, 0, 0)


@dataclass(frozen=True)
class ServerInfo:
    """NAT_SERVERINFO: who the server is, its NatNet version, and where it streams frames."""

    application: str
    app_version: Version4
    natnet_version: Version4
    clock_frequency: int = 0  # ticks/s of the host clock behind the frames' camera timestamps
    data_port: int = 0
    multicast: bool = False
    multicast_group: str = "0.0.0.0"
    connection_info: bool = True  # False: a pre-3.0 server sent the bare 264-byte sSender

    @property
    def version(self) -> tuple[int, int]:
        """The stream's (major, minor): the layout of its frames and model definitions."""
        return self.natnet_version[0], self.natnet_version[1]


@dataclass(frozen=True)
class Request:
    """NAT_REQUEST: a command string."""

    text: str


@dataclass(frozen=True)
class Response:
    """NAT_RESPONSE: ``raw`` is the 4-byte number, or None and ``text`` holds the string; ``nul``: the
    string is sent with its NUL (parsed: whether it came with one; not compared)."""

    text: str | None = None
    raw: bytes | None = None
    nul: bool = field(default=True, compare=False)

    @property
    def code(self) -> int | None:
        """The number as an i32 (0 is success for most commands)."""
        return None if self.raw is None else struct.unpack("<i", self.raw)[0]

    @property
    def value(self) -> float | None:
        """The number read as an f32 (e.g. the answer to "FrameRate")."""
        return None if self.raw is None else struct.unpack("<f", self.raw)[0]

    @classmethod
    def of_int(cls, code: int) -> Response:
        return cls(raw=wire.pack("<i", "response", code))

    @classmethod
    def of_float(cls, value: float) -> Response:
        return cls(raw=wire.pack("<f", "response", value))


@dataclass(frozen=True)
class MessageString:
    """NAT_MESSAGESTRING: a message from the server."""

    text: str


@dataclass(frozen=True)
class Empty:
    """A message without a payload of its own: ``message_id`` one of :data:`EMPTY_MESSAGES`; ``payload``
    the bytes a sender put there anyway (kept, not interpreted)."""

    message_id: int
    payload: bytes = field(default=b"", compare=False)


@dataclass(frozen=True)
class EchoRequest:
    """NAT_ECHOREQUEST: ``timestamp``, the client's clock (u64, the client's own units)."""

    timestamp: int


@dataclass(frozen=True)
class EchoResponse:
    """NAT_ECHORESPONSE: the request's ``request_timestamp`` echoed, and ``received_timestamp``, the
    server's clock (ticks of its NAT_SERVERINFO clock frequency) when the request arrived."""

    request_timestamp: int
    received_timestamp: int


# ------------------------------------------------------------------------------------------------ parsing


def _connect(r: Reader) -> Connect:
    size = r.left()
    if size == 0:
        return Connect(application="", natnet_version=(0, 0, 0, 0))
    if size < _SENDER.size + _OPTIONS.size or size > MAX_CONNECT_PAYLOAD_BYTES:
        raise NatNetError(
            "connect",
            r.pos,
            f"payload of {size} bytes; must be 0 or {_SENDER.size + _OPTIONS.size} to {MAX_CONNECT_PAYLOAD_BYTES}",
        )
    at = r.pos
    raw, *versions = r.unpack(_SENDER, "connect.sender")
    subscribed, *bitstream = r.unpack(_OPTIONS, "connect.options")
    r.take(r.left(), "connect.padding")
    return Connect(
        _sender_name(raw, "connect.application", at),
        tuple(versions[:4]),
        tuple(versions[4:]),
        subscribed,
        tuple(bitstream),
    )


def _server_info(r: Reader) -> ServerInfo:
    at = r.pos
    if r.left() not in (_SENDER.size, _SENDER.size + _SERVER_TAIL.size):
        raise NatNetError(
            "server_info",
            at,
            f"payload of {r.left()} bytes; must be {_SENDER.size} or {_SENDER.size + _SERVER_TAIL.size}",
        )
    raw, *versions = r.unpack(_SENDER, "server_info.sender")
    name = _sender_name(raw, "server_info.application", at)
    if not r.left():
        return ServerInfo(name, tuple(versions[:4]), tuple(versions[4:]), connection_info=False)
    clock, port, multicast, *group = r.unpack(_SERVER_TAIL, "server_info.connection")
    return ServerInfo(
        name, tuple(versions[:4]), tuple(versions[4:]), clock, port, multicast, ".".join(map(str, group))
    )


def _terminated_string(r: Reader, name: str) -> tuple[str, bool]:
    """The rest of the payload as a string, with or without its NUL; NUL bytes after it are padding."""
    start = r.take(r.left(), name)
    raw = bytes(r.buf[start : r.pos])
    nul = raw.find(b"\0")
    if nul < 0:
        return raw.decode("utf-8", "surrogateescape"), False
    if raw[nul:].strip(b"\0"):
        raise NatNetError(name, start + nul, f"{len(raw) - nul - 1} bytes after the string's NUL terminator")
    return raw[:nul].decode("utf-8", "surrogateescape"), True


def _string(r: Reader, name: str) -> str:
    return _terminated_string(r, name)[0]


def _response(r: Reader) -> Response:
    if r.left() == 4:
        return Response(raw=bytes(r.buf[r.take(4, "response") : r.pos]))
    text, nul = _terminated_string(r, "response.text")
    return Response(text=text, nul=nul)


def _empty(r: Reader, mid: int) -> Empty:
    start = r.take(r.left(), "payload")
    return Empty(mid, bytes(r.buf[start : r.pos]))


def _fixed(r: Reader, st: struct.Struct, name: str) -> tuple:
    if r.left() != st.size:
        raise NatNetError(name, r.pos, f"payload of {r.left()} bytes; must be {st.size}")
    return r.unpack(st, name)


def parse_message(data: bytes | bytearray | memoryview, version=None):
    """Any NatNet datagram as its message: :class:`Connect`, :class:`ServerInfo`, :class:`Request`,
    :class:`Response`, :class:`MessageString`, :class:`EchoRequest`, :class:`EchoResponse`,
    :class:`Empty`, or (with the stream's ``version``) a
    :class:`~jugglelib.tracking.natnet.Frame` or :class:`~jugglelib.tracking.modeldef.ModelDefinitions`."""
    buf = wire.as_buffer(data)
    mid = wire.message_id(buf)
    if mid in (NAT_FRAMEOFDATA, NAT_MODELDEF):
        if version is None:
            raise NatNetError("header.message_id", 0, f"message {mid} needs the stream's version to be read")
        return parse_frame(buf, version) if mid == NAT_FRAMEOFDATA else parse_model_definitions(buf, version)
    r = Reader(buf)
    if mid == NAT_CONNECT:
        message = _connect(r)
    elif mid == NAT_SERVERINFO:
        message = _server_info(r)
    elif mid == NAT_REQUEST:
        message = Request(_string(r, "request.text"))
    elif mid == NAT_RESPONSE:
        message = _response(r)
    elif mid == NAT_MESSAGESTRING:
        message = MessageString(_string(r, "message_string.text"))
    elif mid == NAT_ECHOREQUEST:
        message = EchoRequest(*_fixed(r, _U64, "echo_request"))
    elif mid == NAT_ECHORESPONSE:
        message = EchoResponse(*_fixed(r, _ECHO_RESPONSE, "echo_response"))
    elif mid in EMPTY_MESSAGES:
        message = _empty(r, mid)
    else:
        raise NatNetError("header.message_id", 0, f"{mid} is not a NatNet message id")
    r.finish("message")
    return message


# ----------------------------------------------------------------------------------------------- encoding


def _text(text: str, name: str) -> bytes:
    return wire.name_bytes(text, name, limit=0xFFFF)


def encode_message(message, version=None) -> bytes:
    """The datagram of a message (header included); frames and model definitions need ``version``."""
    if isinstance(message, Frame | ModelDefinitions):
        if version is None:
            raise NatNetError("version", None, f"a {type(message).__name__} needs the stream's version")
        return (
            encode_frame(message, version)
            if isinstance(message, Frame)
            else encode_model_definitions(message, version)
        )
    if isinstance(message, Connect):
        head = _sender_bytes(message.application, message.app_version, message.natnet_version, "connect")
        tail = wire.pack(
            _OPTIONS,
            "connect.options",
            bool(message.subscribed_data_only),
            *_version4(message.bitstream_version, "connect.bitstream_version"),
        )
        payload = head + tail
        return wire.packet(NAT_CONNECT, payload + bytes(CONNECT_PAYLOAD_BYTES - len(payload)))
    if isinstance(message, ServerInfo):
        payload = _sender_bytes(
            message.application, message.app_version, message.natnet_version, "server_info"
        )
        if message.connection_info:
            try:
                group = ipaddress.IPv4Address(message.multicast_group).packed
            except ipaddress.AddressValueError as exc:
                raise NatNetError("server_info.multicast_group", None, str(exc)) from None
            payload += wire.pack(
                _SERVER_TAIL,
                "server_info.connection",
                message.clock_frequency,
                message.data_port,
                bool(message.multicast),
                *group,
            )
        return wire.packet(NAT_SERVERINFO, payload)
    if isinstance(message, Request):
        return wire.packet(NAT_REQUEST, _text(message.text, "request.text"))
    if isinstance(message, Response):
        if message.raw is not None:
            if len(message.raw) != 4:
                raise NatNetError("response", None, f"a numeric response has 4 bytes, got {len(message.raw)}")
            return wire.packet(NAT_RESPONSE, bytes(message.raw))
        payload = _text(message.text or "", "response.text")
        if not message.nul:
            payload = payload[:-1]
        if len(payload) == 4:
            raise NatNetError(
                "response.text", None, f"{message.text!r}: a 4-byte string response reads as a number"
            )
        return wire.packet(NAT_RESPONSE, payload)
    if isinstance(message, MessageString):
        return wire.packet(NAT_MESSAGESTRING, _text(message.text, "message_string.text"))
    if isinstance(message, EchoRequest):
        return wire.packet(NAT_ECHOREQUEST, wire.pack(_U64, "echo_request", message.timestamp))
    if isinstance(message, EchoResponse):
        return wire.packet(
            NAT_ECHORESPONSE,
            wire.pack(_ECHO_RESPONSE, "echo_response", message.request_timestamp, message.received_timestamp),
        )
    if isinstance(message, Empty):
        if message.message_id not in EMPTY_MESSAGES:
            raise NatNetError("message_id", None, f"{message.message_id} is not a message without payload")
        return wire.packet(message.message_id, bytes(message.payload))
    raise NatNetError("message", None, f"{type(message).__name__} is not a NatNet message")
