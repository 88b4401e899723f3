"""Which SYNC a TPDO answers: the SYNC counter and its echo in statusword bits 14, 15, 8.

The real master against the emulated drives (lockstep, virtual bus). With
``sync_counter_echo`` the master sends SYNC with a counter byte and the drives echo its three
low bits in the statusword of the TPDO1 that answers it; a TPDO held back by the bus (a
DelayFrames fault on node 2's TPDO1) is then recognised as the previous SYNC's (a late
sample) or an older one's (stale: not taken), whatever the order in which it arrives.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from drivers.cia402 import objects as od
from drivers.cia402.master import Cia402Master
from drivers.config import DEFAULT_DRIVES, ProtocolTiming
from sim_bus.config import EmulatorConfig
from sim_bus.faults import DelayFrames, Direction, Window
from sim_bus.testing import EmulatorHandle, launch

PERIOD_S = 0.001
ECHO = ProtocolTiming(sync_counter_echo=True)


@pytest.fixture
def arm() -> Iterator[tuple[Cia402Master, EmulatorHandle]]:
    handle = launch("virtual", EmulatorConfig(period_s=PERIOD_S))
    bus = handle.open_bus()
    master = Cia402Master(bus, DEFAULT_DRIVES, ECHO, PERIOD_S)
    try:
        master.bring_up()
        yield master, handle
    finally:
        master.shutdown()
        bus.shutdown()
        handle.close()


def _tick(master: Cia402Master, wait_s: float = 0.2) -> bool:
    master.begin_tick()
    complete = master.collect_feedback(time.monotonic() + wait_s)
    master.send_commands()
    return complete


def _echo(master: Cia402Master, joint: int) -> int:
    return od.sync_echo_of(master.statuswords[joint])


def test_every_tpdo_echoes_the_counter_of_its_sync(
    arm: tuple[Cia402Master, EmulatorHandle],
) -> None:
    master, _ = arm
    # (during bring-up the master waits only a few ms per exchange, so on a loaded machine
    # an answer may come two SYNCs late there and count as stale: count from here)
    stale_before = master.stale_frames
    seen: list[int] = []
    for _ in range(9):
        assert _tick(master)
        counter = master.sync_counter  # of the SYNC just sent
        seen.append(counter)
        assert [_echo(master, j) for j in range(3)] == [counter % od.SYNC_ECHO_MODULO] * 3
    assert seen == list(range(seen[0], seen[0] + 9))  # one counter step per SYNC
    assert master.stale_frames == stale_before
    assert not any(master.feedback_late)


def test_a_tpdo_two_syncs_old_is_stale_and_not_taken(
    arm: tuple[Cia402Master, EmulatorHandle],
) -> None:
    """Node 2's answer to SYNC k is held back 1.5 periods: the emulator releases it just
    before its answer to SYNC k + 2, so it reaches the master first, within tick k + 2.
    Going by arrival the master would take it as tick k + 2's sample; by its echo it is
    an older SYNC's and only its statusword counts."""
    master, handle = arm
    emulator = handle.emulator
    assert emulator is not None
    for _ in range(3):
        assert _tick(master)
    cob = od.cob_tpdo1(2)
    with emulator.lock:  # the emulator's clock stands still between SYNCs (lockstep)
        t_next = emulator.now_s + emulator.config.period_s
        emulator.faults.add(
            DelayFrames(cob, 1.5 * PERIOD_S, Window(t_next - 0.5 * PERIOD_S, count=1), Direction.TX)
        )
    assert not _tick(master, wait_s=0.05)  # tick k: node 2's answer is held back
    assert master.feedback_received == [True, False, True]
    stale_before = master.stale_frames
    assert _tick(master)  # tick k + 1
    assert master.stale_frames == stale_before
    assert _tick(master)  # tick k + 2: the held-back TPDO arrives first
    assert master.stale_frames == stale_before + 1
    assert _echo(master, 1) == master.sync_counter % od.SYNC_ECHO_MODULO
    assert master.feedback_received == [True, True, True]
    assert not master.feedback_late[1]


def test_a_tpdo_one_sync_old_is_a_late_sample(
    arm: tuple[Cia402Master, EmulatorHandle],
) -> None:
    """Held back half a period, node 2's answer to SYNC k arrives within tick k + 1: it is
    flagged as the previous SYNC's sample (feedback_late), then tick k + 1's own follows."""
    master, handle = arm
    emulator = handle.emulator
    assert emulator is not None
    for _ in range(3):
        assert _tick(master)
    cob = od.cob_tpdo1(2)
    with emulator.lock:
        t_next = emulator.now_s + emulator.config.period_s
        emulator.faults.add(
            DelayFrames(cob, 0.5 * PERIOD_S, Window(t_next - 0.5 * PERIOD_S, count=1), Direction.TX)
        )
    stale_before = master.stale_frames
    assert not _tick(master, wait_s=0.05)
    late_before = master.late_frames
    assert _tick(master)
    assert master.feedback_late[1]
    assert master.feedback_received == [True, True, True]
    assert master.late_frames == late_before + 1
    assert master.stale_frames == stale_before


def test_echo_bits_round_trip_and_leave_the_cia402_bits_alone() -> None:
    for counter in range(1, od.SYNC_COUNTER_OVERFLOW + 1):
        bits = od.sync_echo_bits(counter)
        assert bits & ~od.SW_SYNC_ECHO_MASK == 0
        assert od.sync_echo_of(bits | 0x1237) == counter % od.SYNC_ECHO_MODULO
    # the wrap 240 -> 1 keeps the echo's sequence (240 is a multiple of 8)
    assert od.sync_echo_of(od.sync_echo_bits(1)) == (od.SYNC_COUNTER_OVERFLOW + 1) % 8
