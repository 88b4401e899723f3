"""A lean receive and send path on python-can's ``udp_multicast`` bus (master and emulator).

The inter-process benchmarks and the real-time smoke test run the emulator in its own
process on python-can's ``udp_multicast`` interface (in a private network namespace), the
stand-in for a CAN bus between two processes where SocketCAN is missing. There python-can's
``recv`` costs 20-60 µs per frame on this project's VM (a ``select``, the ``recvmsg``, the
msgpack decoding and a checked :class:`can.Message`), and a ``udp_multicast`` bus also
receives every frame it sent itself (the kernel's multicast loopback), although python-can
documents the bus as not receiving its own messages (``receive_own_messages`` is
unsupported): about eight frames per tick at each end, half of them its own, each a
wake-up. A CAN controller does not hand its own frames back either (SocketCAN's
``recv_own_msgs`` is off by default). :func:`lean_udp_multicast` returns, for such a bus,
a receiver and a frame sender that

* send from a socket of their own (an ephemeral source port, the bus's hop limit, to the
  bus's group and port), so that every other member of the group receives the frames as
  before, and keep the emulator's own frames out of its receive socket in the kernel: a
  classic BPF filter (``SO_ATTACH_FILTER``) on that socket drops datagrams from that
  source port, so that they neither wake the process nor cost a ``recvmsg``;
* read the bus's own socket without waiting when a frame is already there (one
  ``recvmsg``; a ``select`` first only when it must wait);
* decode what arrives as python-can does (msgpack, the kernel's receive timestamp),
  without the message check (the frames come from python-can's own packing);
* send frames packed exactly as python-can packs them, from bytes prepared per CAN id
  (:func:`pack_frame`: one join instead of msgpack's encoding of an 11-key map).

It reads attributes python-can does not document (the bus's ``_multicast`` socket, its
destination, hop limit and timestamp settings) and mirrors its wire format;
:func:`lean_udp_multicast` returns None when they are missing or the filter cannot be
attached (Linux only), and ``tests/test_udp_multicast_io.py`` fails loudly if a python-can
upgrade changes either. :mod:`drivers.bus_io` hands these callables to the master and the
emulator (:attr:`drivers.bus_io.FastPath.UDP_MULTICAST`). One bus gets one pair, made on the
first call and returned again on later ones (a second filter would replace the first and
let the first sender's frames back in). The callables are tick-safe apart from the
message the receiver returns and the datagram the sender joins.
"""

from __future__ import annotations

import ctypes
import select
import socket
import struct
import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, Final

import can
import msgpack
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message

if TYPE_CHECKING:
    from drivers.bus_io import FrameSender, Receiver, Sender

_TIMESTAMP: Final = struct.Struct("@ll")
_ANCILLARY_SIZE: Final = socket.CMSG_SPACE(_TIMESTAMP.size)

SO_ATTACH_FILTER: Final = 26
"""``setsockopt`` option (asm-generic/socket.h): attach a classic BPF socket filter."""
_BPF_INSTRUCTION: Final = struct.Struct("=HBBI")
"""``struct sock_filter``: code, jt, jf, k."""
_BPF_LD_H_ABS: Final = 0x28
_BPF_JEQ_K: Final = 0x15
_BPF_RET_K: Final = 0x06


def _python_can_datagram(cob_id: int, data: bytes) -> bytes:
    """What ``can.interfaces.udp_multicast.utils.pack_message`` sends for a new standard
    data frame (the reference :func:`pack_frame` reproduces). Not for the tick."""
    return msgpack.packb(  # type: ignore[no-any-return]
        {
            "timestamp": 0.0,
            "arbitration_id": cob_id,
            "is_extended_id": False,
            "is_remote_frame": False,
            "is_error_frame": False,
            "channel": None,
            "dlc": len(data),
            "data": data,
            "is_fd": False,
            "bitrate_switch": False,
            "error_state_indicator": False,
        },
        use_bin_type=True,
    )


_DLC_KEY: Final = msgpack.packb("dlc")
_DATA_KEY: Final = msgpack.packb("data")
_EMPTY: Final = _python_can_datagram(0, b"")
_TAIL: Final = _EMPTY[_EMPTY.index(_DATA_KEY) + len(_DATA_KEY) + 2 :]
"""The map's last three entries (after ``data``), the same for every frame."""
_LENGTH_PART: Final = tuple(bytes((n,)) + _DATA_KEY + b"\xc4" + bytes((n,)) for n in range(9))
"""``dlc`` n, the ``data`` key and its bin 8 header of length n (msgpack)."""
_HEADS: dict[int, bytes] = {}
"""Per CAN id: the datagram up to and including the ``dlc`` key."""


def pack_frame(cob_id: int, data: bytes | bytearray) -> bytes:
    """The datagram python-can's ``udp_multicast`` sends for a standard data frame of at
    most 8 bytes (``pack_message`` of a new message), byte for byte. Tick-safe once the id
    has been packed before (its first packing prepares its head)."""
    head = _HEADS.get(cob_id)
    if head is None:
        full = _python_can_datagram(cob_id, b"")
        head = _HEADS[cob_id] = full[: full.index(_DLC_KEY, 1) + len(_DLC_KEY)]
    return b"".join((head, _LENGTH_PART[len(data)], data, _TAIL))


def _own_port_filter(port: int) -> bytes:
    """A classic BPF program for a UDP socket that drops datagrams from source ``port``
    (the filter sees the UDP header at offset 0) and accepts every other one."""
    program = (
        (_BPF_LD_H_ABS, 0, 0, 0),  # A = the UDP source port
        (_BPF_JEQ_K, 0, 1, port),  # A == port: drop, else accept
        (_BPF_RET_K, 0, 0, 0),
        (_BPF_RET_K, 0, 0, 0xFFFFFFFF),
    )
    return b"".join(_BPF_INSTRUCTION.pack(*ins) for ins in program)


def _attach_filter(sock: socket.socket, program: bytes) -> bool:
    """``SO_ATTACH_FILTER`` of ``program`` on ``sock``; False where refused (not Linux)."""
    code = ctypes.create_string_buffer(program)
    fprog = struct.pack("HL", len(program) // _BPF_INSTRUCTION.size, ctypes.addressof(code))
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    except OSError:
        return False
    return True  # the kernel has copied the program: ``code`` may go


def _send_socket(family: int, hop_limit: int) -> socket.socket:
    """An unbound-port UDP socket that sends to the group as python-can's does."""
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        ttl = struct.pack("@I", hop_limit)
        if family == socket.AF_INET:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
            sock.bind(("0.0.0.0", 0))  # noqa: S104 (a sender's port, as python-can binds it)
        else:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, ttl)
            sock.bind(("::", 0))
    except OSError:
        sock.close()
        raise
    return sock


class LeanUdpPath:
    """The lean callables of one ``udp_multicast`` bus (see the module docstring)."""

    __slots__ = ("recv", "send", "send_frame")

    def __init__(self, recv: Receiver, send_frame: FrameSender, send: Sender) -> None:
        self.recv = recv
        """``recv(timeout_s)``: the next frame another member sent, or None. Tick-safe."""
        self.send_frame = send_frame
        """``send_frame(cob_id, payload)`` of a standard data frame. Tick-safe."""
        self.send = send
        """``send(message)``: any frame, from the same socket. Tick-safe."""


_PATHS: weakref.WeakKeyDictionary[can.BusABC, LeanUdpPath] = weakref.WeakKeyDictionary()


def udp_multicast_eligible(bus: can.BusABC) -> bool:
    """Whether ``bus`` is a plain ``udp_multicast`` bus, without receive filters, exposing
    what the lean path uses (nothing is attached). Not for the tick."""
    if type(bus) is not UdpMulticastBus or bus.filters:
        return False
    multicast = getattr(bus, "_multicast", None)
    sock = getattr(multicast, "_socket", None)
    return (
        isinstance(sock, socket.socket)
        and sock.family in (socket.AF_INET, socket.AF_INET6)
        and isinstance(getattr(multicast, "_send_destination", None), tuple)
        and isinstance(getattr(multicast, "max_buffer", None), int)
        and isinstance(getattr(multicast, "hop_limit", None), int)
        and getattr(multicast, "timestamp_nanosecond", None) is True
    )


def lean_udp_multicast(bus: can.BusABC) -> LeanUdpPath | None:
    """The lean path of a plain ``udp_multicast`` bus without receive filters, or None
    (use python-can's own). The first call attaches the socket filter to the bus's socket
    and opens the send socket (which closes with the bus object); later calls return the
    same path. Not for the tick."""
    known = _PATHS.get(bus)
    if known is not None:
        return known
    if not udp_multicast_eligible(bus):
        return None
    multicast = bus._multicast  # type: ignore[attr-defined]  # noqa: SLF001 (checked above)
    sock: socket.socket = multicast._socket  # noqa: SLF001
    try:
        sender = _send_socket(sock.family, multicast.hop_limit)
    except OSError:
        return None
    if not _attach_filter(sock, _own_port_filter(sender.getsockname()[1])):
        sender.close()
        return None
    weakref.finalize(bus, sender.close)
    fd = bus.protocol is can.CanProtocol.CAN_FD
    destination = multicast._send_destination  # noqa: SLF001
    path = LeanUdpPath(
        _receiver(sock, multicast.max_buffer, fd),
        _sender(sender, destination),
        _message_sender(sender, destination),
    )
    _PATHS[bus] = path
    return path


def _sender(sock: socket.socket, destination: tuple[object, ...]) -> FrameSender:
    sendto = sock.sendto
    pack = pack_frame

    def send_frame(cob_id: int, data: bytes | bytearray) -> None:
        try:
            sendto(pack(cob_id, data), destination)
        except OSError as error:
            raise can.CanOperationError("failed to send via socket") from error

    return send_frame


def _message_sender(sock: socket.socket, destination: tuple[object, ...]) -> Sender:
    sendto = sock.sendto
    pack = pack_frame
    pack_any = pack_message

    def send(msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            datagram = pack_any(msg)  # python-can's own packing, for the rare frame kinds
        else:
            datagram = pack(msg.arbitration_id, msg.data)
        try:
            sendto(datagram, destination)
        except OSError as error:
            raise can.CanOperationError("failed to send via socket") from error

    return send


def _receiver(sock: socket.socket, max_buffer: int, fd: bool) -> Receiver:
    recvmsg = sock.recvmsg
    wait = select.select
    waitable = [sock]
    none: list[socket.socket] = []
    unpackb = msgpack.unpackb
    timestamp_of = _TIMESTAMP.unpack_from
    message: Callable[..., can.Message] = can.Message
    dontwait = socket.MSG_DONTWAIT

    def recv(timeout_s: float) -> can.Message | None:
        while True:
            try:
                if timeout_s > 0.0 and not wait(waitable, none, none, timeout_s)[0]:
                    return None
                datagram, ancillary, _flags, _address = recvmsg(
                    max_buffer, _ANCILLARY_SIZE, dontwait
                )
            except BlockingIOError:
                return None
            except OSError as error:
                raise can.CanOperationError(f"Failed to receive: {error}") from error
            fields = unpackb(datagram, raw=False)
            if ancillary:
                seconds, nanoseconds = timestamp_of(ancillary[0][2])
                fields["timestamp"] = seconds + nanoseconds * 1e-9
            msg = message(**fields)
            if msg.is_fd and not fd:
                timeout_s = 0.0
                continue  # python-can ignores CAN FD frames on a bus opened without fd
            return msg

    return recv
