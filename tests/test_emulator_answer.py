"""The real-time emulator answers a SYNC first, from the plant at the SYNC's receipt.

Thread-less: frames are handed to :meth:`ArmEmulator.process` with a receive timestamp in
the past, as the bus would stamp a frame that waited in the socket, and the emulator's
state is read back: the sample instant, the wire timing of the answer, the answer log and
where the period's integration is scheduled.
"""

from __future__ import annotations

import math
import struct
import time
import uuid
from collections.abc import Iterator

import can
import pytest

from drivers.cia402 import objects as o
from sim_bus import emulator as emulator_module
from sim_bus.answer_timing import AnswerTimes, HandOnLateness
from sim_bus.config import EmulatorConfig, InitialState, TimingMode
from sim_bus.drive import K_POS, K_SW
from sim_bus.emulator import PRE_ADVANCE_LEAD, SAMPLE_TOLERANCE, ArmEmulator
from sim_bus.plant import ArmPlant

PERIOD_S = 0.001


@pytest.fixture
def emulator() -> Iterator[tuple[ArmEmulator, can.BusABC]]:
    """A real-time emulator, booted and operational, TPDO1 on every SYNC; and a watcher."""
    channel = f"answer-{uuid.uuid4().hex}"
    ebus = can.Bus(interface="virtual", channel=channel)
    watch = can.Bus(interface="virtual", channel=channel)
    emu = ArmEmulator(ebus, EmulatorConfig(timing=TimingMode.REALTIME))
    try:
        emu.boot()
        for node in (1, 2, 3):  # SDO expedited download: TPDO1 transmission type 1
            request = [0x2F, 0x00, 0x18, 0x02, 0x01, 0, 0, 0]
            sdo = can.Message(arbitration_id=0x600 + node, data=request, is_extended_id=False)
            emu.process(sdo)
        emu.process(can.Message(arbitration_id=o.COB_NMT, data=[1, 0], is_extended_id=False))
        while emu.scheduler.due(math.inf) is not None:  # booting's frames are not of interest
            pass
        yield emu, watch
    finally:
        watch.shutdown()
        ebus.shutdown()


def _sync(emu: ArmEmulator, waited_s: float) -> float:
    """Hand the emulator a SYNC that arrived ``waited_s`` ago; return the emulator-clock
    time of its receipt, as measured around the call."""
    received_wall = time.time() - waited_s
    before = emu._clock() - waited_s
    emu.process(
        can.Message(
            timestamp=received_wall, arbitration_id=o.COB_SYNC, data=b"\x01", is_extended_id=False
        )
    )
    return before


def test_the_answer_samples_the_plant_at_the_syncs_receipt(
    emulator: tuple[ArmEmulator, can.BusABC],
) -> None:
    emu, _watch = emulator
    time.sleep(0.002)
    before = _sync(emu, 0.0004)  # it waited 0.4 ms in the socket
    after = emu._clock()
    # the plant was integrated to the receipt, not to when the emulator got round to it
    assert before - 1e-4 <= emu.plant.t_s <= before + 2e-4
    assert emu.plant.t_s < after - 3e-4
    # the TPDOs are queued with the drive's processing delay after the receipt
    start = emu.scheduler.next_event_s(emu.plant.t_s)
    assert start == pytest.approx(emu.plant.t_s + emu.config.processing_delay_s, abs=1e-9)
    first_end = emu.scheduler.next_event_s(emu.plant.t_s + 1.0)  # the first on the wire
    assert first_end is not None
    layout = emu.drives[0].tpdo
    assert layout is not None
    wire_s = emu.timing.frame_time_s(0x181, bytes(layout.length))
    assert first_end == pytest.approx(
        emu.plant.t_s + emu.config.processing_delay_s + wire_s, abs=1e-9
    )
    assert len(emu.scheduler) == 3
    # and the answer was logged: receipt to handling, receipt to the last TPDO queued
    assert emu.answers.count == 1
    summary = emu.answers.summary_us()
    assert 400.0 <= summary["wake_p50_us"] <= summary["answer_p50_us"] < 400.0 + 50_000.0


def test_the_periods_integration_is_scheduled_off_the_receive_path(
    emulator: tuple[ArmEmulator, can.BusABC],
) -> None:
    emu, _watch = emulator
    time.sleep(0.002)
    _sync(emu, 0.0)
    t_sync = emu.plant.t_s
    assert emu._next_poll_s == pytest.approx(t_sync + (1.0 - PRE_ADVANCE_LEAD) * PERIOD_S)
    # the answer did not integrate past the receipt: the period is the pre-advance's
    time.sleep(0.001)
    _sync(emu, 0.0)
    assert emu.plant.t_s > t_sync
    assert emu.answers.count == 2


def test_a_frame_older_than_a_period_takes_effect_now(
    emulator: tuple[ArmEmulator, can.BusABC],
) -> None:
    emu, _watch = emulator
    time.sleep(0.002)
    before = emu._clock()
    _sync(emu, 0.05)  # 50 periods in the socket (the process was not running)
    assert emu.plant.t_s >= before


def test_event_times_never_go_back(emulator: tuple[ArmEmulator, can.BusABC]) -> None:
    emu, _watch = emulator
    time.sleep(0.002)
    _sync(emu, 0.0)
    t_first = emu.plant.t_s
    _sync(emu, 0.0009)  # stamped before the SYNC already handled
    assert emu._last_event_s >= t_first
    assert emu.plant.t_s >= t_first


def test_tpdos_are_handed_on_at_the_end_of_their_wire_time_and_their_lateness_logged(
    emulator: tuple[ArmEmulator, can.BusABC],
) -> None:
    emu, watch = emulator
    time.sleep(0.002)
    _sync(emu, 0.0)
    answered_wall = time.time()
    emu.wall_clock = lambda: answered_wall  # a slow machine must not make them stale
    ends: list[float] = []
    while (end := emu.scheduler.next_event_s(math.inf)) is not None and len(ends) < 3:
        emu.deliver_due(end - 1e-7)  # just before its wire time ends: not yet
        assert watch.recv(0.0) is None
        late_s = 2e-5 * (len(ends) + 1)
        emu.deliver_due(end + late_s)  # 20, 40, 60 µs after it
        got = watch.recv(0.1)
        assert got is not None
        assert got.arbitration_id == 0x181 + len(ends)
        ends.append(end)
    assert ends == sorted(ends)
    summary = emu.handons.summary_us()
    assert summary["tpdo_handons"] == 3.0
    assert summary["handon_late_p50_us"] == pytest.approx(40.0, abs=0.1)
    assert summary["handon_late_max_us"] == pytest.approx(60.0, abs=0.1)


def test_handon_lateness_summary() -> None:
    log = HandOnLateness(capacity=3)
    assert log.summary_us()["tpdo_handons"] == 0.0
    assert math.isnan(log.summary_us()["handon_late_p99_us"])
    for i in range(5):  # the ring keeps the last three: 2, 3, 4
        log.record(i * 1e-6)
    summary = log.summary_us()
    assert summary["tpdo_handons"] == 5.0
    assert summary["handon_late_p50_us"] == 3.0
    assert summary["handon_late_max_us"] == 4.0
    with pytest.raises(ValueError, match="capacity"):
        HandOnLateness(0)


def test_answer_times_summary() -> None:
    log = AnswerTimes(capacity=4)
    assert log.summary_us()["answers"] == 0.0
    assert math.isnan(log.summary_us()["answer_p50_us"])
    for i in range(6):  # the ring keeps the last four: 2..5
        log.record(i * 1e-6, i * 1e-5)
    summary = log.summary_us()
    assert summary["answers"] == 6.0
    assert summary["wake_p50_us"] == 3.0
    assert summary["answer_max_us"] == 50.0
    with pytest.raises(ValueError, match="capacity"):
        AnswerTimes(0)


def test_one_substep_for_a_short_interval() -> None:
    """``min_substeps=1`` takes one RK4 step where the default takes two (lockstep's)."""
    one, two, halves = ArmPlant(), ArmPlant(), ArmPlant()
    one.advance(2e-4, 0.3, 0.1, 0.0, min_substeps=1)
    two.advance(2e-4, 0.3, 0.1, 0.0)
    halves.advance(1e-4, 0.3, 0.1, 0.0, min_substeps=1)
    halves.advance(1e-4, 0.3, 0.1, 0.0, min_substeps=1)
    assert two.snapshot() == halves.snapshot()  # two substeps of 0.1 ms, bit for bit
    assert one.snapshot() != two.snapshot()
    assert one.q1 == pytest.approx(two.q1, abs=1e-12)
    assert one.t_s == two.t_s == pytest.approx(2e-4)


def _sdo_write(emu: ArmEmulator, node: int, index: int, sub: int, value: int, size: int) -> None:
    """An expedited SDO download (``size`` bytes) straight into the emulator."""
    command = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    data = bytes([command, index & 0xFF, index >> 8, sub]) + value.to_bytes(4, "little")
    emu.process(can.Message(arbitration_id=0x600 + node, data=data, is_extended_id=False))


class _EmulatorTime:
    """Stands in for the ``time`` module of :mod:`sim_bus.emulator`: its clocks move only
    when the test sets them, so that these thread-less tests do not depend on how promptly
    a loaded machine runs this process. ``set(t)`` puts the emulator's clock at ``t`` s."""

    WALL_OFFSET_S = 1.8e9  # the wall clock (receive timestamps) runs this far ahead

    def __init__(self) -> None:
        self.t = 100.0
        self.t0 = 0.0

    def perf_counter(self) -> float:
        return self.t

    def time(self) -> float:
        return self.t + self.WALL_OFFSET_S

    def process_time(self) -> float:
        return 0.0

    def set(self, emulator_s: float) -> None:
        self.t = self.t0 + emulator_s

    def wall(self, emulator_s: float) -> float:
        return self.t0 + emulator_s + self.WALL_OFFSET_S


@pytest.fixture
def moving(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[ArmEmulator, _EmulatorTime]]:
    """A real-time emulator on a clock the test sets, whose arm swings (joints 1-2 at
    ±5 rad/s), TPDO1 mapped to statusword and position, sent on every SYNC; booted and
    operational at emulator time 0."""
    clock = _EmulatorTime()
    monkeypatch.setattr(emulator_module, "time", clock)
    channel = f"answer-moving-{uuid.uuid4().hex}"
    ebus = can.Bus(interface="virtual", channel=channel)
    cfg = EmulatorConfig(
        timing=TimingMode.REALTIME,
        initial_state=InitialState(q_rad=(0.0, 0.0, 0.0), qd_rad_s=(5.0, -5.0, 0.0)),
    )
    emu = ArmEmulator(ebus, cfg)
    try:
        emu.boot()
        clock.t0 = emu._t0
        for node in (1, 2, 3):  # CiA 301: the PDO is invalid while its mapping changes
            _sdo_write(emu, node, 0x1800, 1, 0x80000180 + node, 4)
            _sdo_write(emu, node, 0x1A00, 0, 0, 1)
            _sdo_write(emu, node, 0x1A00, 1, 0x60410010, 4)
            _sdo_write(emu, node, 0x1A00, 2, 0x60640020, 4)
            _sdo_write(emu, node, 0x1A00, 0, 2, 1)
            _sdo_write(emu, node, 0x1800, 1, 0x180 + node, 4)
            _sdo_write(emu, node, 0x1800, 2, 1, 1)
        emu.process(can.Message(arbitration_id=o.COB_NMT, data=[1, 0], is_extended_id=False))
        _drain(emu)
        yield emu, clock
    finally:
        ebus.shutdown()


def _drain(emu: ArmEmulator) -> list[tuple[int, bytes]]:
    """The frames queued in the bus timing model, taken out in wire order."""
    frames: list[tuple[int, bytes]] = []
    while (frame := emu.scheduler.due(math.inf)) is not None:
        frames.append((frame[0], bytes(frame[1])))
    return frames


def _sync_at(emu: ArmEmulator, clock: _EmulatorTime, receipt_s: float, handled_s: float) -> None:
    """A SYNC received at emulator time ``receipt_s`` and handled at ``handled_s``."""
    clock.set(handled_s)
    sync = can.Message(
        timestamp=clock.wall(receipt_s),
        arbitration_id=o.COB_SYNC,
        data=b"\x01",
        is_extended_id=False,
    )
    emu.process(sync)


def _pre_advance_on_schedule(emu: ArmEmulator, clock: _EmulatorTime) -> float:
    """Run the pre-advance at its scheduled instant; the SYNC instant it sampled for."""
    clock.set(emu._next_poll_s)
    with emu.lock:
        emu.pre_advance(emu._clock())
    return emu._sampled_for_s


def _on_the_grid(emu: ArmEmulator, clock: _EmulatorTime) -> float:
    """A first SYNC at 2 ms, then the pre-advance for the next; the instant it sampled for."""
    _sync_at(emu, clock, 0.002, 0.00203)
    _drain(emu)
    return _pre_advance_on_schedule(emu, clock)


def _tpdo_positions(frames: list[tuple[int, bytes]]) -> dict[int, tuple[int, int]]:
    """node → (statusword, position) of the TPDO1s among ``frames``."""
    out: dict[int, tuple[int, int]] = {}
    for cob, data in frames:
        if 0x181 <= cob <= 0x1FF:
            out[cob - 0x180] = struct.unpack("<Hi", data)
    return out


def test_a_sync_on_time_is_answered_from_the_sample_taken_for_its_instant(
    moving: tuple[ArmEmulator, _EmulatorTime],
) -> None:
    emu, clock = moving
    sampled_for = _on_the_grid(emu, clock)
    # the first SYNC: nothing was sampled for it, it was sampled at its receipt
    assert emu.stats.syncs_sampled_late == 1
    for _ in range(3):
        assert sampled_for == pytest.approx(emu._clock() + PRE_ADVANCE_LEAD * PERIOD_S)
        assert emu.plant.t_s == pytest.approx(sampled_for, abs=1e-12)  # ahead of time
        sampled = {d.node_id: d.values[K_POS] for d in emu.drives}
        # it arrives 20 µs after the instant sampled for, and is handled 30 µs later
        _sync_at(emu, clock, sampled_for + 2e-5, sampled_for + 5e-5)
        assert emu.stats.syncs_sampled_late == 1
        answered = _tpdo_positions(_drain(emu))
        assert {node: pos for node, (_sw, pos) in answered.items()} == sampled
        # then the plant went on to the receipt (5 rad/s: 20 µs is about 1 count)
        # (to 1 µs: a receive timestamp on the wall clock resolves about 0.24 µs)
        assert emu.plant.t_s == pytest.approx(sampled_for + 2e-5, abs=1e-6)
        sampled_for = _pre_advance_on_schedule(emu, clock)


def test_a_late_sync_is_sampled_at_its_receipt(
    moving: tuple[ArmEmulator, _EmulatorTime],
) -> None:
    emu, clock = moving
    sampled_for = _on_the_grid(emu, clock)
    sampled = emu.drives[0].values[K_POS]
    assert isinstance(sampled, int)
    late_s = 0.3 * PERIOD_S  # three times the tolerance
    assert late_s > SAMPLE_TOLERANCE * PERIOD_S
    _sync_at(emu, clock, sampled_for + late_s, sampled_for + late_s + 3e-5)
    assert emu.stats.syncs_sampled_late == 2
    assert emu.plant.t_s == pytest.approx(sampled_for + late_s, abs=1e-6)
    answered = _tpdo_positions(_drain(emu))
    # 5 rad/s over 0.3 ms at 65 536 counts/rev: about 16 counts further
    assert answered[1][1] - sampled == pytest.approx(5.0 * late_s * 65536 / (2 * math.pi), abs=2)


def test_the_answer_carries_the_statusword_of_the_syncs_instant(
    moving: tuple[ArmEmulator, _EmulatorTime],
) -> None:
    """A state change between the sample and the SYNC (here an SDO controlword write)
    shows in the TPDO that answers it: only the encoder is sampled ahead."""
    emu, clock = moving
    sampled_for = _on_the_grid(emu, clock)
    before = emu.drives[0].values[K_SW]
    clock.set(sampled_for - 1e-4)
    # switch on disabled → ready to switch on
    _sdo_write(emu, 1, 0x6040, 0, int(o.ControlCommand.SHUTDOWN), 2)
    _drain(emu)  # the SDO's answer
    _sync_at(emu, clock, sampled_for + 2e-5, sampled_for + 5e-5)
    assert emu.stats.syncs_sampled_late == 1
    statusword = _tpdo_positions(_drain(emu))[1][0]
    assert statusword != before
    assert o.decode_state(statusword) is o.Cia402State.READY_TO_SWITCH_ON
