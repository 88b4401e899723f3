"""The lean udp_multicast path (drivers.udp_multicast_io) against python-can's own.

The packing test runs everywhere; the exchange tests need a private network namespace
(the smoke suite, ``tools/run-realtime-smoke``): python-can's udp_multicast must never
reach a real network.
"""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message
from test_drivers_bus_io import message_fields

from drivers.bus_io import FastPath, fast_path, frame_sender, message_receiver, message_sender
from drivers.udp_multicast_io import lean_udp_multicast, pack_frame

GROUP = "239.74.163.2"
PORT = 43117  # not the benchmarks' port: a smoke run beside this test never mixes
RECV_TIMEOUT_S = 1.0

FRAMES = [(0x181, bytes(range(8))), (0x702, b"\x05"), (0x080, b""), (0x583, b"\x60\x00\x10")]


def test_frames_are_packed_as_python_can_packs_them() -> None:
    """Fails loudly if a python-can upgrade changes udp_multicast's wire format."""
    for cob, data in FRAMES:
        reference = can.Message(arbitration_id=cob, data=data, is_extended_id=False)
        assert pack_frame(cob, data) == pack_message(reference), hex(cob)


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    emulator = can.Bus(interface="udp_multicast", channel=GROUP, port=PORT)
    other = can.Bus(interface="udp_multicast", channel=GROUP, port=PORT)
    try:
        yield emulator, other
    finally:
        emulator.shutdown()
        other.shutdown()


@pytest.mark.realtime_udp
def test_lean_path_is_in_use_with_the_locked_python_can(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    """Fails loudly if python-can's udp_multicast bus stops exposing what the path uses."""
    assert lean_udp_multicast(buses[0]) is not None, f"python-can {can.__version__}"


@pytest.mark.realtime_udp
def test_lean_path_exchanges_frames_as_python_can_does(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    emulator, other = buses
    lean = lean_udp_multicast(emulator)
    assert lean is not None
    recv, send_frame = lean.recv, lean.send_frame
    assert recv(0.0) is None
    for cob, data in FRAMES:
        send_frame(cob, data)
        got = other.recv(RECV_TIMEOUT_S)  # what a python-can peer receives
        assert got is not None
        assert (got.arbitration_id, bytes(got.data)) == (cob, data)
        assert other.recv(0.0) is None  # one frame, once
        # the emulator's own frame came back to its socket and is dropped unseen
        assert recv(0.05) is None
    for cob, data in FRAMES:
        sent = can.Message(arbitration_id=cob, data=data, is_extended_id=False)
        other.send(sent)
        mine = recv(RECV_TIMEOUT_S)
        assert other.recv(RECV_TIMEOUT_S) is not None  # the peer's own, looped back
        assert mine is not None
        assert message_fields(mine) == message_fields(sent)
        assert mine.timestamp > 1.0e9  # the kernel's receive time, on the wall clock
    assert recv(0.05) is None


@pytest.mark.realtime_udp
def test_bus_io_gives_the_master_the_lean_path_once_per_bus(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    """message_sender, message_receiver and frame_sender of one bus share one lean path:
    a second filter would replace the first and let the first sender's frames back in."""
    master, _other = buses
    assert fast_path(master) is FastPath.UDP_MULTICAST
    assert fast_path(master, receive=True) is FastPath.UDP_MULTICAST
    first = lean_udp_multicast(master)
    assert first is not None
    assert lean_udp_multicast(master) is first
    assert message_receiver(master) is first.recv
    assert message_sender(master) is first.send
    assert frame_sender(master) is first.send_frame


@pytest.mark.realtime_udp
def test_master_receives_what_others_send_and_not_its_own(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    """As python-can documents udp_multicast (no own messages) and a CAN controller
    behaves: every kind of frame the master sends reaches a peer, none comes back."""
    master, other = buses
    send = message_sender(master)
    send_frame = frame_sender(master)
    recv = message_receiver(master)
    sent = [
        can.Message(arbitration_id=0x080, data=b"\x07", is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True),
        can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False),
    ]
    for msg in sent:
        send(msg)
        got = other.recv(RECV_TIMEOUT_S)
        assert got is not None
        assert message_fields(got) == message_fields(msg)
    send_frame(0x201, b"\x00\x01\x02\x03")
    got = other.recv(RECV_TIMEOUT_S)
    assert got is not None
    assert (got.arbitration_id, bytes(got.data)) == (0x201, b"\x00\x01\x02\x03")
    assert recv(0.05) is None  # none of the master's own four came back
    other.send(sent[0])
    mine = recv(RECV_TIMEOUT_S)
    assert mine is not None
    assert message_fields(mine) == message_fields(sent[0])


@pytest.mark.realtime_udp
def test_a_udp_bus_with_receive_filters_stays_on_python_can() -> None:
    bus = can.Bus(
        interface="udp_multicast",
        channel=GROUP,
        port=PORT,
        can_filters=[{"can_id": 0x181, "can_mask": 0x7FF}],
    )
    try:
        assert fast_path(bus) is FastPath.PYTHON_CAN
        assert message_receiver(bus) == bus.recv
    finally:
        bus.shutdown()
