"""The shared-memory block of a recording: control counters, the tick ring, the CAN ring.

One ``multiprocessing.shared_memory`` segment holds, in this order: a control block of
int64 words (ring heads written by the daemon's tick thread, tails written by the writer
process, drop counters), :data:`~daemon.recording_layout.TICK_WIDTH` float64 values per
tick slot, and one packed :data:`CAN_SLOT` per CAN frame. Each counter sits on its own
64-byte line so that the producer and the consumer do not share a cache line.

Publication order: the producer writes a slot, then stores the new head; the consumer
reads the head, copies the slots, then stores the new tail. Python gives no memory
barriers, so this relies on the CPU keeping stores in order (x86-64 does; a weakly ordered
CPU such as aarch64 does not guarantee it).

Pure layout arithmetic and views; :func:`ring_views` is not for the tick.
"""

from __future__ import annotations

import mmap
import struct
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory
from typing import Final

from daemon.recording_layout import TICK_WIDTH

SHM_PREFIX: Final = "smdob-rec-"
"""Name prefix of every recording segment (``/dev/shm/smdob-rec-<pid>-<n>-<token>``)."""

CAN_SLOT: Final = struct.Struct("<dIBB8s")
"""t_s (f64), CAN id (u32), dlc (u8), direction (u8), data padded to 8 bytes."""

_LINE_WORDS: Final = 8  # one 64-byte cache line of int64 words per counter

TICK_HEAD: Final = 0 * _LINE_WORDS  # ticks committed (tick thread)
TICK_TAIL: Final = 1 * _LINE_WORDS  # ticks copied out (writer process)
CAN_HEAD: Final = 2 * _LINE_WORDS  # CAN frames committed (tick thread)
CAN_TAIL: Final = 3 * _LINE_WORDS  # CAN frames copied out (writer process)
DROPPED_TICKS: Final = 4 * _LINE_WORDS  # ticks dropped on a full ring (tick thread)
DROPPED_CAN: Final = 4 * _LINE_WORDS + 1  # CAN frames dropped on a full ring (tick thread)
DROPPED_EVENTS: Final = 4 * _LINE_WORDS + 2  # events dropped (any thread of the daemon)
EVENTS_DONE: Final = 5 * _LINE_WORDS  # events written (writer process)
CTL_WORDS: Final = 6 * _LINE_WORDS


@dataclass(frozen=True, slots=True)
class RingLayout:
    """Byte offsets of the parts of a segment for ``n_ticks`` tick and ``n_can`` CAN slots
    (both powers of two)."""

    n_ticks: int
    n_can: int

    @property
    def tick_offset(self) -> int:
        """Start of the tick ring (bytes)."""
        return CTL_WORDS * 8

    @property
    def can_offset(self) -> int:
        """Start of the CAN ring (bytes)."""
        return self.tick_offset + self.n_ticks * TICK_WIDTH * 8

    @property
    def size(self) -> int:
        """Total segment size (bytes)."""
        return self.can_offset + self.n_can * CAN_SLOT.size


class RingViews:
    """Typed views of a segment: ``ctl`` (int64 words), ``ticks`` (float64, flat) and
    ``can`` (bytes). :meth:`release` drops every view so the segment can be closed."""

    __slots__ = ("can", "ctl", "shm", "ticks")

    def __init__(self, shm: SharedMemory, layout: RingLayout) -> None:
        buf = shm.buf
        if buf is None:
            raise ValueError(f"shared memory {shm.name} is closed")
        self.shm = shm
        self.ctl: memoryview[int] = buf[: layout.tick_offset].cast("q")
        self.ticks: memoryview[float] = buf[layout.tick_offset : layout.can_offset].cast("d")
        self.can: memoryview[int] = buf[layout.can_offset : layout.size]

    def prefault(self) -> None:
        """Write to every page of the segment (its first byte, rewritten with its own
        value), so that the tick's first write into each page does not take a page fault
        (tmpfs allocates pages on first touch; about 0.1 µs per tick slot otherwise).

        Allocates nothing. It used to copy from a 1 MiB zero buffer (and a 0.5 MiB slice
        of it): the recorder is built on a short-lived thread, which glibc gives its own
        malloc arena, and once a freed mmap-ed block has raised glibc's dynamic mmap
        threshold such buffers come from that arena's heap, whose free top stays resident
        below the raised trim threshold (``malloc_trim`` does not return it either): about
        1.5 MB per arena, 2.6 MB in all over the first jobs. Not for the tick.
        """
        buf = self.shm.buf
        if buf is None:
            return
        for offset in range(0, len(buf), mmap.PAGESIZE):
            buf[offset] = buf[offset]

    def release(self) -> None:
        """Release the views (any row views made from ``ticks`` must be released first)
        and close this process's mapping. Not for the tick."""
        for view in (self.ctl, self.ticks, self.can):
            view.release()
        self.shm.close()
