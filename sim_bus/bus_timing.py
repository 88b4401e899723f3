"""The physical CAN bus the virtual buses do not model: wire time, load, arbitration.

python-can's ``virtual`` bus and SocketCAN ``vcan`` deliver frames instantly. The emulator
charges every frame its time on a classical CAN bus (``drivers.can_timing``: 47 + 8n bits
nominal, 55 + 10n worst case, or the exact stuffed length of the payload), keeps bus-load
statistics per tick (SYNC to SYNC) and overall, and in real-time mode releases its own
frames in arbitration order (lowest CAN id first once the bus is free), each at the end of
its wire time.

:meth:`BusTimingModel.frame_time_s` in the ``worst``/``nominal`` models is a table lookup
and tick-safe; the ``exact`` model builds the bit stream of the frame (tens of µs of CPU per
frame) and is meant for offline analysis and benchmarks.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from drivers.can_timing import frame_bits, frame_bits_exact


class StuffingModel(Enum):
    """How many stuff bits a frame is charged."""

    WORST = "worst"
    NOMINAL = "nominal"
    EXACT = "exact"


class BusTimingModel:
    """Wire time of frames at one bit rate under one stuffing model."""

    __slots__ = ("_bit_s", "_table", "bitrate_bps", "stuffing")

    def __init__(self, bitrate_bps: int, stuffing: StuffingModel = StuffingModel.WORST) -> None:
        if bitrate_bps <= 0:
            raise ValueError(f"bit rate must be positive, got {bitrate_bps}")
        self.bitrate_bps = bitrate_bps
        self.stuffing = stuffing
        self._bit_s = 1.0 / bitrate_bps
        worst = stuffing is not StuffingModel.NOMINAL
        self._table = tuple(frame_bits(n, worst_case=worst) * self._bit_s for n in range(9))

    def frame_time_s(self, can_id: int, data: bytes | bytearray) -> float:
        """Time on the bus of one frame including the interframe space."""
        if self.stuffing is StuffingModel.EXACT:
            return frame_bits_exact(can_id, data) * self._bit_s
        return self._table[len(data)]


@dataclass(slots=True)
class BusStatistics:
    """Bus occupancy seen by the emulator (all frames it sends and receives).

    A tick runs from one SYNC to the next; ``tick_busy_s`` is the bus time of the frames of
    the tick in progress, ``last_tick_busy_s`` and ``max_tick_busy_s`` those of finished
    ticks. Loads are bus time over elapsed emulator time. ``record`` and ``close_tick`` are
    tick-safe (float arithmetic only).
    """

    frames_rx: int = 0
    frames_tx: int = 0
    frames_dropped: int = 0
    syncs_unanswered: int = 0
    """SYNCs found in a backlog behind a newer SYNC and not answered (real-time mode)."""
    syncs_sampled_late: int = 0
    """SYNCs answered from a sample taken at their receipt, because they arrived too far
    from the instant the drives had sampled the plant for (real time)."""
    tpdos_lost_to_stalls: int = 0
    """TPDOs not delivered because the emulator would have handed them on more than
    ``stale_tpdo_periods`` after their SYNC arrived (real time)."""
    bits_time_s: float = 0.0
    tick_busy_s: float = 0.0
    last_tick_busy_s: float = 0.0
    max_tick_busy_s: float = 0.0
    ticks: int = 0
    tick_start_s: float = 0.0
    last_tick_period_s: float = 0.0
    max_tick_load: float = 0.0
    first_sync_s: float | None = None
    last_sync_s: float = 0.0
    busy_between_syncs_s: float = 0.0

    def record(self, wire_s: float, tx: bool) -> None:
        """Charge one frame of ``wire_s`` seconds."""
        if tx:
            self.frames_tx += 1
        else:
            self.frames_rx += 1
        self.bits_time_s += wire_s
        self.tick_busy_s += wire_s

    def close_tick(self, sync_time_s: float) -> None:
        """A SYNC was seen at ``sync_time_s``: close the tick in progress, start the next."""
        if self.first_sync_s is None:
            self.first_sync_s = sync_time_s
        else:
            period = sync_time_s - self.tick_start_s
            self.ticks += 1
            self.last_tick_busy_s = self.tick_busy_s
            self.last_tick_period_s = period
            self.busy_between_syncs_s += self.tick_busy_s
            self.max_tick_busy_s = max(self.max_tick_busy_s, self.tick_busy_s)
            if period > 0.0:
                self.max_tick_load = max(self.max_tick_load, self.tick_busy_s / period)
        self.last_sync_s = sync_time_s
        self.tick_start_s = sync_time_s
        self.tick_busy_s = 0.0

    @property
    def mean_tick_busy_s(self) -> float:
        """Mean bus time per finished tick."""
        return self.busy_between_syncs_s / self.ticks if self.ticks else 0.0

    @property
    def load(self) -> float:
        """Bus load over the finished ticks (bus time / time between first and last SYNC)."""
        if self.first_sync_s is None:
            return 0.0
        elapsed = self.last_sync_s - self.first_sync_s
        return self.busy_between_syncs_s / elapsed if elapsed > 0.0 else 0.0

    def summary(self) -> dict[str, float]:
        """A plain dict for logs and reports (not for the tick)."""
        return {
            "frames_rx": float(self.frames_rx),
            "frames_tx": float(self.frames_tx),
            "frames_dropped": float(self.frames_dropped),
            "syncs_unanswered": float(self.syncs_unanswered),
            "syncs_sampled_late": float(self.syncs_sampled_late),
            "tpdos_lost_to_stalls": float(self.tpdos_lost_to_stalls),
            "ticks": float(self.ticks),
            "load": self.load,
            "max_tick_load": self.max_tick_load,
            "mean_tick_busy_s": self.mean_tick_busy_s,
            "max_tick_busy_s": self.max_tick_busy_s,
        }


class _Pending:
    __slots__ = ("can_id", "data", "ready_s", "seq", "tag")

    def __init__(
        self, ready_s: float, can_id: int, data: bytes | bytearray, seq: int, tag: float
    ) -> None:
        self.ready_s = ready_s
        self.can_id = can_id
        self.data = data
        self.seq = seq
        self.tag = tag


class TransmitScheduler:
    """Orders the emulator's outgoing frames as a shared CAN bus would (real-time mode).

    Frames are queued with the time they are ready. Whenever the bus is free, the ready
    frame with the lowest CAN id wins arbitration; it occupies the bus for its wire time
    and is delivered (handed to python-can) when its last bit has passed. Frames received
    from other nodes mark the bus busy until their reception time. Single-threaded (the
    emulator thread); tick-safe apart from the small per-frame objects.
    """

    __slots__ = ("_in_flight", "_pending", "_seq", "bus_free_s", "timing")

    def __init__(self, timing: BusTimingModel) -> None:
        self.timing = timing
        self._pending: list[_Pending] = []
        self._in_flight: tuple[float, _Pending] | None = None
        self._seq = 0
        self.bus_free_s = 0.0

    def __len__(self) -> int:
        return len(self._pending) + (self._in_flight is not None)

    def queue(
        self,
        ready_s: float,
        can_id: int,
        data: bytes | bytearray,
        supersede: bool = False,
        tag: float = 0.0,
    ) -> None:
        """Queue a frame that is ready for transmission at ``ready_s``.

        ``supersede``: a frame of the same CAN id still waiting (not yet on the wire) is
        replaced by this one, as a CANopen PDO's transmit buffer holds only the newest
        sample (used for TPDOs; SDO, EMCY and heartbeat frames all go out). ``tag`` is
        handed back by :meth:`due` (the emulator: when the SYNC a TPDO answers arrived).
        """
        if supersede:
            for p in self._pending:
                if p.can_id == can_id:
                    p.data = data
                    p.ready_s = ready_s
                    p.tag = tag
                    return
        self._seq += 1
        self._pending.append(_Pending(ready_s, can_id, data, self._seq, tag))

    def bus_seen_busy_until(self, t_s: float) -> None:
        """A frame of another node ended at ``t_s``: the bus was busy until then."""
        self.bus_free_s = max(self.bus_free_s, t_s)

    def _arbitrate(self, now_s: float) -> None:
        if self._in_flight is not None or not self._pending:
            return
        start = max(self.bus_free_s, min(p.ready_s for p in self._pending))
        if start > now_s:
            return  # nobody may start yet; frames queued meanwhile may still compete
        winner: _Pending | None = None
        for p in self._pending:
            if p.ready_s <= start and (
                winner is None or (p.can_id, p.seq) < (winner.can_id, winner.seq)
            ):
                winner = p
        assert winner is not None
        self._pending.remove(winner)
        end = start + self.timing.frame_time_s(winner.can_id, winner.data)
        self._in_flight = (end, winner)

    def next_event_s(self, now_s: float) -> float | None:
        """When :meth:`due` may next return a frame (None when nothing is queued)."""
        self._arbitrate(now_s)
        if self._in_flight is not None:
            return self._in_flight[0]
        if not self._pending:
            return None
        return max(self.bus_free_s, min(p.ready_s for p in self._pending))

    def due(self, now_s: float) -> tuple[int, bytes | bytearray, float, float] | None:
        """The next frame whose transmission has ended by ``now_s`` (id, data, end time,
        the tag it was queued with)."""
        self._arbitrate(now_s)
        if self._in_flight is None or self._in_flight[0] > now_s:
            return None
        end, frame = self._in_flight
        self._in_flight = None
        self.bus_free_s = end
        return frame.can_id, frame.data, end, frame.tag
