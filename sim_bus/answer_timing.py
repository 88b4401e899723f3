"""How fast the real-time emulator answers a SYNC: a preallocated log and its statistics.

For every SYNC it answers, the emulator records two intervals, both from the SYNC's
receipt (the bus's receive timestamp, taken by the kernel when the frame reached the
emulator's socket, on the wall clock):

* ``wake_s``: until the emulator began to handle it (its process was asleep in ``select``
  or busy with something else);
* ``answer_s``: until the last TPDO answering it was handed to the bus, i.e. queued in
  the bus timing model (:class:`~sim_bus.bus_timing.TransmitScheduler`), which then
  decides, from wire time and arbitration, when each frame reaches the master. This is
  what a drive's SYNC-to-transmit-request time is; the wire time comes on top of it.

:meth:`AnswerTimes.record` is tick-safe (two stores into preallocated arrays). The log
keeps the most recent ``capacity`` answers.
"""

from __future__ import annotations

import math
from array import array
from typing import Final

DEFAULT_CAPACITY: Final = 1 << 18
"""Answers kept: 262 144, over four minutes at 1 kHz."""


def _percentile(sorted_values: list[float], p: float) -> float:
    """Nearest-rank percentile of an ascending list (NaN if empty)."""
    n = len(sorted_values)
    if n == 0:
        return math.nan
    return sorted_values[min(n - 1, max(0, math.ceil(p / 100.0 * n) - 1))]


class AnswerTimes:
    """A ring of (wake, answer) intervals in seconds (see the module docstring)."""

    __slots__ = ("_answer", "_wake", "capacity", "count")

    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        self.capacity = capacity
        self._wake = array("d", bytes(8 * capacity))
        self._answer = array("d", bytes(8 * capacity))
        self.count = 0
        """Answers recorded since the start (the ring keeps the last ``capacity``)."""

    def record(self, wake_s: float, answer_s: float) -> None:
        """Log one answered SYNC. Tick-safe."""
        slot = self.count % self.capacity
        self._wake[slot] = wake_s
        self._answer[slot] = answer_s
        self.count += 1

    def _kept(self, column: array[float]) -> list[float]:
        return list(column[: min(self.count, self.capacity)])

    def summary_us(self, prefix: str = "") -> dict[str, float]:
        """p50, p99, p99.9 and max of both intervals in µs, and the count, under keys that
        begin with ``prefix`` (not for the tick: it sorts)."""
        out: dict[str, float] = {f"{prefix}answers": float(self.count)}
        for name, column in (("wake", self._wake), ("answer", self._answer)):
            values = sorted(self._kept(column))
            for p in (50.0, 99.0, 99.9):
                out[f"{prefix}{name}_p{p:g}_us"] = round(_percentile(values, p) * 1e6, 1)
            out[f"{prefix}{name}_max_us"] = round(values[-1] * 1e6, 1) if values else math.nan
        return out


class HandOnLateness:
    """A ring of how late the real-time emulator handed its TPDOs on: per TPDO, seconds
    from the end of its wire time in the bus timing model to the emulator's getting to
    it (a wake-up's latency, or the answer's own work when the wire time ended before
    the TPDO was ready). :meth:`record` is tick-safe (one store into a preallocated array)."""

    __slots__ = ("_late", "capacity", "count")

    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        self.capacity = capacity
        self._late = array("d", bytes(8 * capacity))
        self.count = 0
        """TPDOs recorded since the start (the ring keeps the last ``capacity``)."""

    def record(self, late_s: float) -> None:
        """Log one TPDO's hand-on lateness. Tick-safe."""
        self._late[self.count % self.capacity] = late_s
        self.count += 1

    def summary_us(self) -> dict[str, float]:
        """p50, p99, p99.9 and max in µs, and the count (not for the tick: it sorts)."""
        values = sorted(self._late[: min(self.count, self.capacity)])
        out: dict[str, float] = {"tpdo_handons": float(self.count)}
        for p in (50.0, 99.0, 99.9):
            out[f"handon_late_p{p:g}_us"] = round(_percentile(values, p) * 1e6, 1)
        out["handon_late_max_us"] = round(values[-1] * 1e6, 1) if values else math.nan
        return out
