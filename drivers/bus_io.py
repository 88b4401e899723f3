"""Per-frame send and receive on a python-can bus, with lean paths for three interfaces.

:func:`message_sender` and :func:`message_receiver` return callables equivalent to
``bus.send(msg)`` and ``bus.recv(timeout_s)``. For every interface they *are* those bound
methods, except three, which :func:`fast_path` names:

* python-can's in-process ``virtual`` bus (:class:`can.interfaces.virtual.VirtualBus`),
  where the lockstep emulation spent most of its time in ``copy.deepcopy`` of every frame
  and in ``BusABC.recv``'s generic loop. The sender delivers what ``VirtualBus.send``
  delivers: to every other queue on the channel (and its own, if
  ``receive_own_messages``), a fresh :class:`can.Message` with its own copy of the
  payload, the send time (or the message's timestamp with ``preserve_timestamps``), the
  channel id and ``is_rx``, in the same order; a closed bus raises
  :class:`can.CanOperationError` as python-can does. It builds the copy with the
  constructor instead of ``deepcopy``. The receiver takes the next message from the bus's
  own queue when the bus has no receive filters. This path reads attributes that python-can
  does not document (the channel's queue list, ``_open``); ``tests/test_drivers_bus_io.py``
  fails if a python-can upgrade takes them away (the path would then fall back silently).
* SocketCAN (:class:`can.interfaces.socketcan.SocketcanBus`) bound to one interface, for
  classical CAN frames and no receive filters: the frames go through the raw ``AF_CAN``
  socket the bus already holds (its ``socket`` attribute), packed into a preallocated
  ``struct can_frame`` buffer: one ``send`` per frame, and per received frame one
  ``recvmsg`` (a poll, timeout 0), or a ``select`` and a ``recvmsg`` (a wait). python-can
  spends a ``select`` before every send and receive, two clock reads and its debug
  logging calls, which cost 8–15 µs each under user-mode-linux (docs/BENCHMARKS.md). The
  messages are those python-can builds: id and flags, dlc, payload, the kernel's receive
  timestamp (``SO_TIMESTAMPNS``, which python-can switches on), ``is_rx``, the channel.
  A send the kernel refuses (``ENOBUFS``: transmit queue full) raises
  :class:`can.CanOperationError` with that errno, as python-can's own send does.

* python-can's ``udp_multicast`` (the stand-in for a CAN bus between processes in the
  benchmarks and the real-time smoke test), without receive filters:
  :mod:`drivers.udp_multicast_io`, which sends from a socket of its own and keeps the
  bus's own frames out of its receive socket in the kernel (python-can documents the bus
  as not receiving them, but the multicast loopback delivers them), and decodes without
  python-can's ``select`` and message check.

Anything the fast paths do not recognise (another interface, CAN FD, filters, a python-can
whose classes lack the attributes used) falls back to ``bus.send`` / ``bus.recv``. All
callables here are tick-safe: they allocate only the message the caller gets.
"""

from __future__ import annotations

import queue
import select
import socket
import struct
import time
from collections.abc import Callable
from enum import Enum
from typing import Final, TypeGuard

import can
from can.interfaces.socketcan import SocketcanBus
from can.interfaces.virtual import VirtualBus

from drivers.udp_multicast_io import lean_udp_multicast, udp_multicast_eligible

Sender = Callable[[can.Message], None]
Receiver = Callable[[float], "can.Message | None"]
FrameSender = Callable[[int, bytes | bytearray], None]

_VIRTUAL_ATTRIBUTES: Final = ("channel", "queue", "channel_id", "receive_own_messages", "_open")

CAN_FRAME: Final = struct.Struct("=IBB1xB8s")
"""Linux ``struct can_frame``: can_id with flags, len, padding, reserved, len8_dlc, data."""
CAN_EFF_FLAG: Final = 0x80000000
CAN_RTR_FLAG: Final = 0x40000000
CAN_ERR_FLAG: Final = 0x20000000
_TIMESTAMP: Final = struct.Struct("@ll")
"""``struct timespec`` of the ``SO_TIMESTAMPNS`` control message."""
_ANCILLARY_SIZE: Final = socket.CMSG_SPACE(_TIMESTAMP.size)
_DONTWAIT: Final = socket.MSG_DONTWAIT


class FastPath(Enum):
    """Which send/receive path :func:`message_sender` and :func:`message_receiver` use."""

    PYTHON_CAN = "python-can"
    """``bus.send`` / ``bus.recv``."""
    VIRTUAL = "virtual"
    SOCKETCAN = "socketcan"
    UDP_MULTICAST = "udp_multicast"


def _is_plain_virtual(bus: can.BusABC) -> TypeGuard[VirtualBus]:
    return type(bus) is VirtualBus and all(hasattr(bus, a) for a in _VIRTUAL_ATTRIBUTES)


def _raw_socketcan(bus: can.BusABC) -> socket.socket | None:
    """The raw CAN socket of a plain SocketcanBus bound to one classical-CAN interface."""
    if type(bus) is not SocketcanBus or not bus.channel:
        return None
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket):
        return None
    if bus.protocol is not can.CanProtocol.CAN_20:
        return None
    return sock


def fast_path(bus: can.BusABC, *, receive: bool = False) -> FastPath:
    """The path :func:`message_sender` (or, with ``receive``, :func:`message_receiver`)
    takes for ``bus``. Not for the tick."""
    if _is_plain_virtual(bus):
        if receive and getattr(bus, "_filters", None):
            return FastPath.PYTHON_CAN
        return FastPath.VIRTUAL
    if _raw_socketcan(bus) is not None:
        if receive and bus.filters:
            return FastPath.PYTHON_CAN
        return FastPath.SOCKETCAN
    if udp_multicast_eligible(bus):
        return FastPath.UDP_MULTICAST
    return FastPath.PYTHON_CAN


def _lean(bus: can.BusABC, *, receive: bool) -> Sender | Receiver | None:
    """The lean sender (or receiver) for ``bus``, None where python-can's own is used."""
    path = fast_path(bus, receive=receive)
    if path is FastPath.VIRTUAL:
        assert isinstance(bus, VirtualBus)
        return _virtual_receiver(bus) if receive else _virtual_sender(bus)
    if path is FastPath.SOCKETCAN:
        sock = _raw_socketcan(bus)
        assert isinstance(bus, SocketcanBus)
        assert sock is not None
        return _socketcan_receiver(bus, sock) if receive else _socketcan_sender(bus, sock)
    if path is FastPath.UDP_MULTICAST:
        udp = lean_udp_multicast(bus)
        if udp is not None:
            return udp.recv if receive else udp.send
    return None


def message_sender(bus: can.BusABC) -> Sender:
    """A callable that sends a message on ``bus`` (see the module docstring). Tick-safe."""
    lean = _lean(bus, receive=False)
    return bus.send if lean is None else lean  # type: ignore[return-value]


def frame_sender(bus: can.BusABC) -> FrameSender:
    """A callable ``send(cob_id, payload)`` of standard (11-bit) data frames. Tick-safe.

    On SocketCAN the frame is packed straight into the socket's buffer (no message is
    built), on ``udp_multicast`` into a datagram from bytes prepared per CAN id; elsewhere
    a message is built and handed to :func:`message_sender`'s callable.
    """
    sock = _raw_socketcan(bus)
    if sock is not None:
        return _socketcan_frame_sender(sock)
    udp = lean_udp_multicast(bus)  # None unless a plain udp_multicast bus
    if udp is not None:
        return udp.send_frame
    send = message_sender(bus)
    message = can.Message

    def send_frame(cob_id: int, data: bytes | bytearray) -> None:
        send(message(arbitration_id=cob_id, data=data, is_extended_id=False))

    return send_frame


def message_receiver(bus: can.BusABC) -> Receiver:
    """A callable ``recv(timeout_s)`` returning the next message or None. Tick-safe.

    ``timeout_s`` ≤ 0 polls without waiting.
    """
    lean = _lean(bus, receive=True)
    return bus.recv if lean is None else lean  # type: ignore[return-value]


# ------------------------------------------------------------------ python-can's virtual bus


def _virtual_sender(bus: VirtualBus) -> Sender:
    peers: list[queue.Queue[can.Message]] = bus.channel
    own = bus.queue
    own_too = bool(bus.receive_own_messages)
    preserve = bool(getattr(bus, "preserve_timestamps", False))
    channel_id = bus.channel_id
    message = can.Message
    now = time.time

    def send(msg: can.Message) -> None:
        if not bus._open:  # noqa: SLF001 (python-can's virtual bus state; tests pin it)
            raise can.CanOperationError("Cannot operate on a closed bus")
        timestamp = msg.timestamp if preserve else now()
        for peer in peers:
            is_own = peer is own
            if is_own and not own_too:
                continue
            peer.put(
                message(
                    timestamp,
                    msg.arbitration_id,
                    msg.is_extended_id,
                    msg.is_remote_frame,
                    msg.is_error_frame,
                    channel_id,
                    msg.dlc,
                    msg.data[:],
                    msg.is_fd,
                    not is_own,
                    msg.bitrate_switch,
                    msg.error_state_indicator,
                )
            )

    return send


def _virtual_receiver(bus: VirtualBus) -> Receiver:
    rx: queue.Queue[can.Message] = bus.queue
    get = rx.get
    get_nowait = rx.get_nowait
    empty = queue.Empty

    def recv(timeout_s: float) -> can.Message | None:
        if not bus._open:  # noqa: SLF001 (python-can's virtual bus state; tests pin it)
            raise can.CanOperationError("Cannot operate on a closed bus")
        try:
            if timeout_s <= 0.0:
                return get_nowait()
            return get(True, timeout_s)
        except empty:
            return None

    return recv


# ------------------------------------------------------------------ SocketCAN


def _socketcan_sender(bus: SocketcanBus, sock: socket.socket) -> Sender:
    buffer = bytearray(CAN_FRAME.size)
    pack_into = CAN_FRAME.pack_into
    send_raw = sock.send
    python_can_send = bus.send

    def send(msg: can.Message) -> None:
        if msg.is_fd:
            python_can_send(msg)  # CAN FD frames: python-can's own path
            return
        can_id = msg.arbitration_id
        if msg.is_extended_id:
            can_id |= CAN_EFF_FLAG
        if msg.is_remote_frame:
            can_id |= CAN_RTR_FLAG
        if msg.is_error_frame:
            can_id |= CAN_ERR_FLAG
        data = msg.data
        length = msg.dlc if msg.is_remote_frame else len(data)
        pack_into(buffer, 0, can_id, length, 0, msg.dlc, data)
        try:
            send_raw(buffer, _DONTWAIT)
        except OSError as error:
            raise can.CanOperationError(
                f"Failed to transmit: {error.strerror}", error.errno
            ) from error

    return send


def _socketcan_frame_sender(sock: socket.socket) -> FrameSender:
    buffer = bytearray(CAN_FRAME.size)
    pack_into = CAN_FRAME.pack_into
    send_raw = sock.send

    def send_frame(cob_id: int, data: bytes | bytearray) -> None:
        n = len(data)
        pack_into(buffer, 0, cob_id, n, 0, n, data)
        try:
            send_raw(buffer, _DONTWAIT)
        except OSError as error:
            raise can.CanOperationError(
                f"Failed to transmit: {error.strerror}", error.errno
            ) from error

    return send_frame


def _socketcan_receiver(bus: SocketcanBus, sock: socket.socket) -> Receiver:
    recvmsg = sock.recvmsg
    wait = select.select
    waitable = [sock]
    no_sockets: list[socket.socket] = []
    unpack_from = CAN_FRAME.unpack_from
    timestamp_of = _TIMESTAMP.unpack_from
    message = can.Message
    channel = bus.channel
    size = CAN_FRAME.size
    local = socket.MSG_DONTROUTE

    def recv(timeout_s: float) -> can.Message | None:
        # A poll (timeout 0) is one system call. A waiting call selects first: the tick
        # polls before it waits (Cia402Master.collect_feedback), so a frame already queued
        # costs one read there, and one that must be waited for a select and a read.
        try:
            if timeout_s > 0.0 and not wait(waitable, no_sockets, no_sockets, timeout_s)[0]:
                return None
            frame, ancillary, flags, _address = recvmsg(size, _ANCILLARY_SIZE, _DONTWAIT)
        except BlockingIOError:
            return None
        except OSError as error:
            raise can.CanOperationError(
                f"Failed to receive: {error.strerror}", error.errno
            ) from error
        can_id, length, _pad, _len8, data = unpack_from(frame)
        timestamp = 0.0
        if ancillary:
            seconds, nanoseconds = timestamp_of(ancillary[0][2])
            timestamp = seconds + nanoseconds * 1e-9
        extended = bool(can_id & CAN_EFF_FLAG)
        return message(
            timestamp=timestamp,
            arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
            is_extended_id=extended,
            is_remote_frame=bool(can_id & CAN_RTR_FLAG),
            is_error_frame=bool(can_id & CAN_ERR_FLAG),
            channel=channel,
            dlc=length,
            data=data[:length],
            is_rx=not flags & local,
        )

    return recv
