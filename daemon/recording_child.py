"""The recording writer process: drains the shared rings, encodes JSON, writes MCAP.

:func:`child_main` is the target of the process a :class:`daemon.recording.Recorder`
starts (multiprocessing ``forkserver`` context). It maps the shared segment
(:mod:`daemon.recording_shm`, inherited as a descriptor), opens the file, writes the
header, schemas, channels and metadata, says ``("ready", None)`` on its pipe, and then
every ``poll_interval_s`` (or at once when a message arrives) copies the committed tick,
truth and CAN slots out of the rings, advances the tails, and writes ``/tick``,
``/timing``, ``/truth`` and ``/can`` messages in chunks of ``chunk_size`` bytes, flushing
at least every ``flush_interval_s`` and fsyncing every ``fsync_interval_s``, so that a file
cut short still holds its completed chunks. Events and the final ``("finish", ...)``
request come through a pipe.

A truth slot names its ``/tick`` message by row; it is written once that tick has been
drained, with the tick's ``tick`` and ``t_s`` (and, of several truth slots for one row, the
last one: the SYNC actually answered for that tick).

It ends in one of three ways, each reported on the pipe as ``("done", error_or_None)``:
the finish request (drain, ``/summary`` and ``status``, MCAP summary, fsync, close);
a write error (the file is closed as far as possible, the error reported); the daemon
process dying, noticed by the end of its pipe, at any time, even before the writer said
it was ready (drain every committed sample, close with status FAULTED). It ignores SIGINT
and SIGTERM (the daemon ends it), leaves real-time scheduling if it inherited it and runs
at nice +10.

Runs in its own process: nothing here touches the daemon's GIL. Not for the tick.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import multiprocessing
import os
import pickle
import signal
import time
from dataclasses import dataclass
from enum import Enum
from multiprocessing.connection import Connection
from typing import Final, cast

import numpy as np
from mcap.writer import CompressionType, Writer

from daemon.cpu_placement import leave_cpus
from daemon.recording_layout import (
    CAN_SCHEMA,
    INTEGER_FIELDS,
    LAYOUT_VERSION,
    LOG_SCHEMA,
    LOG_SCHEMA_NAME,
    METADATA_RECORDING,
    METADATA_STATUS,
    SUMMARY_SCHEMA,
    TICK,
    TICK_FIELDS,
    TICK_SCHEMA,
    TICK_WIDTH,
    TIMING_FIELDS,
    TIMING_SCHEMA,
    TOPIC_CAN,
    TOPIC_EVENTS,
    TOPIC_SUMMARY,
    TOPIC_TICK,
    TOPIC_TIMING,
    TOPIC_TRUTH,
    TRUTH_FIELDS,
    TRUTH_ROW,
    TRUTH_SCHEMA,
    TRUTH_WIDTH,
    CanDirection,
    LogLevel,
    RecordingStatus,
)
from daemon.recording_shm import (
    CAN_HEAD,
    CAN_SLOT,
    CAN_TAIL,
    DROPPED_CAN,
    DROPPED_EVENTS,
    DROPPED_TICKS,
    DROPPED_TRUTH,
    EVENTS_DONE,
    TICK_HEAD,
    TICK_TAIL,
    TRUTH_HEAD,
    TRUTH_TAIL,
    RingLayout,
    RingViews,
    Segment,
)

_NS_PER_S: Final = 1_000_000_000

Message = tuple[object, ...]
"""Pipe messages: ``("event", log_ns, level, message, name, file, line)``,
``("finish", status_value, reason, ticks, dropped_ticks, dropped_can, dropped_events,
log_ns, dropped_truth)``."""


class WriterPriority(Enum):
    """How the writer process yields the CPU to the daemon (:func:`_lower_priority`)."""

    NICE = "nice"
    """SCHED_OTHER at nice +:data:`WRITER_NICE`: for a tick thread under SCHED_FIFO, which
    preempts it anyway; the writer keeps a fair share beside other work of the machine."""
    IDLE = "idle"
    """SCHED_IDLE: for a real-time tick under SCHED_OTHER. The kernel's fair scheduler
    (EEVDF) lets a woken thread preempt the running one only if the woken one has not had
    more than its share, so a tick thread that sleeps and wakes 1 000 times a second could
    wait behind a nice +10 writer until the writer's slice ended (up to 2.4 ms, measured:
    docs/BENCHMARKS.md); a SCHED_IDLE task is preempted by any other at once. It then
    runs on the CPU time nothing else wants: its rings hold seconds of data."""


@dataclass(frozen=True, slots=True)
class ChildSpec:
    """Everything the writer process needs (picklable)."""

    path: str
    metadata: dict[str, dict[str, str]]
    start_epoch_ns: int
    start_mono_ns: int  # the daemon's CLOCK_MONOTONIC at start (system-wide on Linux)
    layout: RingLayout
    chunk_size: int
    flush_interval_s: float
    fsync_interval_s: float | None
    poll_interval_s: float
    compression: CompressionType
    disk_full_after_bytes: int | None = None
    """For tests: writes fail with ENOSPC once this many bytes follow the start-up."""
    start_delay_s: float = 0.0
    """For tests: wait this long between opening the file and saying ready (a slow start)."""
    avoid_cpus: frozenset[int] = frozenset()
    """CPUs the writer must not run on (the tick's): :func:`daemon.cpu_placement.leave_cpus`."""
    priority: WriterPriority = WriterPriority.NICE
    """How the writer yields the CPU (:class:`WriterPriority`)."""


def _tick_template() -> str:
    parts = []
    for name, _, width in TICK_FIELDS:
        one = "%d" if name in INTEGER_FIELDS else "%r"
        value = one if width == 1 else "[" + ",".join([one] * width) + "]"
        parts.append(f'"{name}":{value}')
    return "{" + ",".join(parts) + "}"


def _timing_template() -> str:
    parts = ['"tick":%d']
    for name, _, _ in TIMING_FIELDS:
        parts.append(f'"{name}":{"%d" if name in INTEGER_FIELDS else "%r"}')
    return "{" + ",".join(parts) + "}"


_TICK_TEMPLATE: Final = _tick_template()
_CAN_TEMPLATE: Final = '{"t_s":%r,"id":[%s],"dlc":[%s],"data":[%s],"direction":[%s]}'
_DIRECTION_NAMES: Final = {int(d): f'"{d.name.lower()}"' for d in CanDirection}
_TIMING_TEMPLATE: Final = _timing_template()


def _truth_template() -> str:
    parts = ['"tick":%d', '"t_s":%r']
    for name, _, width in TRUTH_FIELDS:
        value = "%r" if width == 1 else "[" + ",".join(["%r"] * width) + "]"
        parts.append(f'"{name}":{value}')
    return "{" + ",".join(parts) + "}"


_TRUTH_TEMPLATE: Final = _truth_template()
_TRUTH_VALUES: Final = slice(TRUTH_FIELDS[0][1], TRUTH_WIDTH)
_TICK_END: Final = TICK_FIELDS[-1][1] + TICK_FIELDS[-1][2]  # slot values of /tick: [0, end)
_TIMING_START: Final = TIMING_FIELDS[0][1]


def _time_json(epoch_ns: int) -> dict[str, int]:
    return {"sec": epoch_ns // _NS_PER_S, "nsec": epoch_ns % _NS_PER_S}


def _slow_json(row: list[float], fields: tuple[tuple[str, int, int], ...]) -> dict[str, object]:
    """A message for a row holding NaN or infinity (JSON null for each non-finite value)."""

    def one(name: str, value: float) -> object:
        if not math.isfinite(value):
            return None
        return int(value) if name in INTEGER_FIELDS else value

    out: dict[str, object] = {}
    for name, offset, width in fields:
        values = [one(name, v) for v in row[offset : offset + width]]
        out[name] = values[0] if width == 1 else values
    return out


class _File(io.FileIO):
    """A file whose writes fail with ENOSPC after ``budget`` bytes (None: never)."""

    budget: int | None = None

    def write(self, data: object) -> int:
        n = memoryview(cast("bytes", data)).nbytes
        if self.budget is not None:
            if n > self.budget:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self.budget -= n
        return super().write(cast("bytes", data))


def portable(exc: BaseException | None) -> BaseException | None:
    """``exc`` if it pickles, else a RuntimeError carrying its type and text."""
    if exc is None:
        return None
    try:
        pickle.loads(pickle.dumps(exc))  # noqa: S301 (our own bytes, just made)
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")
    return exc


class _Writer:
    """The MCAP side of the writer process."""

    def __init__(self, spec: ChildSpec, views: RingViews) -> None:
        self.spec = spec
        self.views = views
        self.ctl = views.ctl
        n_ticks = spec.layout.n_ticks
        self.mask = n_ticks - 1
        self.truth_mask = spec.layout.n_truth - 1
        self.can_mask = spec.layout.n_can - 1
        self.last_log_ns = spec.start_epoch_ns
        self.events_done = 0
        self.tick_k: list[int] = []
        """``tick`` of every /tick message written so far, by row."""
        self.tick_t_s: list[float] = []
        """``t_s`` of every /tick message written so far, by row."""
        self.truth_pending: list[float] | None = None
        """The newest truth slot not yet written (a later one for its row may follow)."""
        self.truth_ready: list[list[float]] = []
        """Truth slots final for their row, waiting for their tick to be written."""
        raw = _File(spec.path, "w")
        self.file = io.BufferedWriter(raw)
        try:
            self.writer = Writer(
                self.file, chunk_size=spec.chunk_size, compression=spec.compression
            )
            self.writer.start(profile="", library="smdob-hil")
            self.channels = self._register()
            self.writer.add_metadata(
                METADATA_RECORDING,
                {
                    "layout_version": str(LAYOUT_VERSION),
                    "start_epoch_ns": str(spec.start_epoch_ns),
                    "tick_slots": str(n_ticks),
                },
            )
            for name, record in spec.metadata.items():
                self.writer.add_metadata(name, record)
            self.writer.flush()  # type: ignore[no-untyped-call]
        except BaseException:
            self.file.close()
            raise
        raw.budget = spec.disk_full_after_bytes
        # Views of the rings last, once nothing can fail: an exception's traceback would
        # keep them alive and the segment could not be closed.
        self.ticks = np.frombuffer(cast("memoryview[int]", views.ticks), dtype=np.float64).reshape(
            n_ticks, TICK_WIDTH
        )
        self.truth = np.frombuffer(cast("memoryview[int]", views.truth), dtype=np.float64).reshape(
            spec.layout.n_truth, TRUTH_WIDTH
        )

    def _register(self) -> dict[str, int]:
        channels: dict[str, int] = {}
        for topic, name, schema in (
            (TOPIC_TICK, "smdob.Tick", TICK_SCHEMA),
            (TOPIC_TIMING, "smdob.Timing", TIMING_SCHEMA),
            (TOPIC_TRUTH, "smdob.Truth", TRUTH_SCHEMA),
            (TOPIC_CAN, "smdob.CanFrame", CAN_SCHEMA),
            (TOPIC_EVENTS, LOG_SCHEMA_NAME, LOG_SCHEMA),
            (TOPIC_SUMMARY, "smdob.Summary", SUMMARY_SCHEMA),
        ):
            schema_id = self.writer.register_schema(name=name, encoding="jsonschema", data=schema)
            channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
        return channels

    def now_ns(self) -> int:
        """The log time (epoch ns) of this moment."""
        return self.spec.start_epoch_ns + (time.monotonic_ns() - self.spec.start_mono_ns)

    def run(self, inbox: Connection) -> None:
        """Drain and write until the finish request or the daemon's death."""
        spec = self.spec
        last_flush = time.monotonic()
        last_fsync = last_flush
        dropped_reported = (0, 0, 0, 0)
        parent = multiprocessing.parent_process()
        while True:
            wrote = self.drain()
            daemon_gone = False
            try:
                waiting = inbox.poll(0.0 if wrote else spec.poll_interval_s)
                while waiting:
                    msg = inbox.recv()
                    if msg[0] == "finish":
                        self.drain()
                        self.write_status(*msg[1:])
                        self.close()
                        return
                    if msg[0] == "event":
                        self.write_event(*msg[1:])
                    waiting = inbox.poll(0.0)
            except (EOFError, OSError):
                daemon_gone = True  # the daemon's end of the pipe is closed: it died
            now = time.monotonic()
            if now - last_flush >= spec.flush_interval_s:
                ctl = self.ctl
                dropped = (
                    ctl[DROPPED_TICKS],
                    ctl[DROPPED_CAN],
                    ctl[DROPPED_EVENTS],
                    ctl[DROPPED_TRUTH],
                )
                if dropped != dropped_reported:
                    dropped_reported = dropped
                    self.write_event(
                        self.now_ns(),
                        int(LogLevel.WARNING),
                        f"recorder fell behind: dropped {dropped[0]} ticks, "
                        f"{dropped[1]} CAN frames, {dropped[2]} events, "
                        f"{dropped[3]} truth samples so far",
                        "recorder",
                        "",
                        0,
                    )
                self.writer.flush()  # type: ignore[no-untyped-call]
                last_flush = now
                if spec.fsync_interval_s is not None and now - last_fsync >= spec.fsync_interval_s:
                    os.fsync(self.file.fileno())
                    last_fsync = now
            if daemon_gone or (parent is not None and not parent.is_alive()):
                self.close_after_death()
                return

    def close_after_death(self) -> None:
        """The daemon died: write every committed sample and close the file as FAULTED."""
        self.drain()
        ctl = self.ctl
        self.write_status(
            RecordingStatus.FAULTED.value,
            "the daemon process died before it finished the recording",
            ctl[TICK_HEAD],
            ctl[DROPPED_TICKS],
            ctl[DROPPED_CAN],
            ctl[DROPPED_EVENTS],
            self.now_ns(),
            ctl[DROPPED_TRUTH],
        )
        self.close()

    def release(self) -> None:
        """Drop the ring views and this process's mapping of the segment."""
        self.ticks = np.empty((0, TICK_WIDTH))
        self.truth = np.empty((0, TRUTH_WIDTH))
        with contextlib.suppress(BufferError, ValueError):
            self.views.release()

    def drain(self) -> bool:
        """Write everything committed so far; whether there was anything. The truth ring
        is freed first: its copy is quick, and the ticks' writing, which takes long when a
        lockstep job has run ahead, then no longer holds its slots (they ran out first)."""
        b = self.drain_truth()
        a = self.drain_ticks()
        c = self.drain_can()
        return a or b or c

    def drain_ticks(self) -> bool:
        """Copy the committed tick slots, free them, write /tick and /timing."""
        ctl = self.ctl
        tail = ctl[TICK_TAIL]
        head = ctl[TICK_HEAD]
        if head == tail:
            return False
        start = tail & self.mask
        stop = start + (head - tail)
        n = len(self.ticks)
        block = (
            self.ticks[start:stop].copy()
            if stop <= n
            else np.concatenate((self.ticks[start:], self.ticks[: stop - n]))
        )
        ctl[TICK_TAIL] = head  # the slots are copied: the tick thread may reuse them
        finite = cast("list[bool]", np.isfinite(block).all(axis=1).tolist())
        tick_k = self.tick_k
        tick_t_s = self.tick_t_s
        tick_channel = self.channels[TOPIC_TICK]
        timing_channel = self.channels[TOPIC_TIMING]
        add = self.writer.add_message
        start_ns = self.spec.start_epoch_ns
        for row, ok in zip(block.tolist(), finite, strict=True):
            t_s = row[0]
            log_ns = start_ns + round(t_s * _NS_PER_S) if math.isfinite(t_s) else self.last_log_ns
            if ok:
                tick_json = _TICK_TEMPLATE % tuple(row[:_TICK_END])
                timing_json = _TIMING_TEMPLATE % (row[TICK], *row[_TIMING_START:])
            else:
                tick_json = json.dumps(_slow_json(row, TICK_FIELDS))
                timing_fields = (("tick", TICK, 1), *TIMING_FIELDS)
                timing_json = json.dumps(_slow_json(row, timing_fields))
            k = int(row[TICK]) if math.isfinite(row[TICK]) else -1
            tick_k.append(k)
            tick_t_s.append(t_s)
            seq = k & 0xFFFFFFFF
            add(tick_channel, log_ns, tick_json.encode(), log_ns, seq)
            add(timing_channel, log_ns, timing_json.encode(), log_ns, seq)
            self.last_log_ns = max(self.last_log_ns, log_ns)
        return True

    def drain_truth(self) -> bool:
        """Copy the committed truth slots, free them, write the /truth messages whose tick
        has been written (the newest slot waits: a later one may replace it)."""
        ctl = self.ctl
        tail = ctl[TRUTH_TAIL]
        head = ctl[TRUTH_HEAD]
        if head == tail:
            return self.flush_truth(final=False)
        n = len(self.truth)
        start = tail & self.truth_mask
        stop = start + (head - tail)
        block = (
            self.truth[start:stop].copy()
            if stop <= n
            else np.concatenate((self.truth[start:], self.truth[: stop - n]))
        )
        ctl[TRUTH_TAIL] = head
        for values in cast("list[list[float]]", block.tolist()):
            pending = self.truth_pending
            if pending is not None and values[TRUTH_ROW] > pending[TRUTH_ROW]:
                self.truth_ready.append(pending)
            self.truth_pending = values
        self.flush_truth(final=False)
        return True

    def flush_truth(self, *, final: bool) -> bool:
        """Write the truth slots whose tick is written (with ``final``, the newest too)."""
        if final and self.truth_pending is not None:
            self.truth_ready.append(self.truth_pending)
            self.truth_pending = None
        ready = self.truth_ready
        if not ready:
            return False
        n_rows = len(self.tick_k)
        wrote = 0
        channel = self.channels[TOPIC_TRUTH]
        start_ns = self.spec.start_epoch_ns
        for values in ready:
            row = int(values[TRUTH_ROW])
            if row >= n_rows:
                if not final:
                    break
                continue  # its tick was never committed (the daemon died in that tick)
            t_s = self.tick_t_s[row]
            log_ns = start_ns + round(t_s * _NS_PER_S) if math.isfinite(t_s) else self.last_log_ns
            numbers = values[_TRUTH_VALUES]
            if all(math.isfinite(v) for v in numbers) and math.isfinite(t_s):
                text = _TRUTH_TEMPLATE % (self.tick_k[row], t_s, *numbers)
            else:
                message = _slow_json(values, TRUTH_FIELDS)
                text = json.dumps(
                    {"tick": self.tick_k[row], "t_s": t_s if math.isfinite(t_s) else None} | message
                )
            self.writer.add_message(channel, log_ns, text.encode(), log_ns)
            wrote += 1
        if final:
            ready.clear()
        else:
            del ready[:wrote]
        return wrote > 0

    def drain_can(self) -> bool:
        """Copy the committed CAN slots, free them, write /can: one message per run of
        frames with the same job time (a tick's frames)."""
        ctl = self.ctl
        tail = ctl[CAN_TAIL]
        head = ctl[CAN_HEAD]
        if head == tail:
            return False
        size = CAN_SLOT.size
        buf = self.views.can
        mask = self.can_mask
        records = [CAN_SLOT.unpack_from(buf, (k & mask) * size) for k in range(tail, head)]
        ctl[CAN_TAIL] = head
        run: list[tuple[float, int, int, int, bytes]] = []
        for record in records:
            if run and record[0] != run[0][0]:
                self.write_can(run)
                run = []
            run.append(record)
        self.write_can(run)
        return True

    def write_can(self, frames: list[tuple[float, int, int, int, bytes]]) -> None:
        """One /can message for ``frames`` (all with the same job time)."""
        raw_t_s = frames[0][0]
        # A non-finite time is a caller's bug; keep the frames, at the job's start.
        t_s = raw_t_s if math.isfinite(raw_t_s) else 0.0
        log_ns = self.spec.start_epoch_ns + round(t_s * _NS_PER_S)
        text = _CAN_TEMPLATE % (
            t_s,
            ",".join(str(f[1]) for f in frames),
            ",".join(str(f[2]) for f in frames),
            ",".join(f'"{f[4][: f[2]].hex()}"' for f in frames),
            ",".join(_DIRECTION_NAMES[f[3]] for f in frames),
        )
        self.writer.add_message(self.channels[TOPIC_CAN], log_ns, text.encode(), log_ns)

    def write_event(
        self,
        log_ns: object,
        level: object,
        message: object,
        name: object,
        file: object,
        line: object,
    ) -> None:
        """One /events message (foxglove.Log)."""
        t_ns = cast("int", log_ns)
        record = {
            "timestamp": _time_json(t_ns),
            "level": level,
            "message": message,
            "name": name,
            "file": file,
            "line": line,
        }
        self.writer.add_message(
            self.channels[TOPIC_EVENTS], t_ns, json.dumps(record).encode(), t_ns
        )
        self.last_log_ns = max(self.last_log_ns, t_ns)
        self.events_done += 1
        self.ctl[EVENTS_DONE] = self.events_done

    def write_status(
        self,
        status: object,
        reason: object,
        ticks: object,
        dropped_ticks: object,
        dropped_can: object,
        dropped_events: object,
        log_ns: object,
        dropped_truth: object = 0,
    ) -> None:
        """The /summary message and the ``status`` metadata record (after the last
        truth samples)."""
        self.flush_truth(final=True)
        summary = {
            "status": status,
            "reason": reason,
            "ticks": ticks,
            "dropped_ticks": dropped_ticks,
            "dropped_can_frames": dropped_can,
            "dropped_events": dropped_events,
            "dropped_truth": dropped_truth,
        }
        t_ns = max(self.last_log_ns, cast("int", log_ns))
        self.writer.add_message(
            self.channels[TOPIC_SUMMARY], t_ns, json.dumps(summary).encode(), t_ns
        )
        self.writer.add_metadata(METADATA_STATUS, {k: str(v) for k, v in summary.items()})

    def close(self) -> None:
        """MCAP summary section, flush, fsync, close."""
        try:
            self.writer.finish()  # type: ignore[no-untyped-call]
            self.file.flush()
            os.fsync(self.file.fileno())
        finally:
            self.file.close()

    def abandon(self) -> None:
        """After a failure: end the file as far as it goes, then close it."""
        with contextlib.suppress(BaseException):
            self.writer.finish()  # type: ignore[no-untyped-call]
        with contextlib.suppress(BaseException):
            self.file.close()


WRITER_NICE: Final = 10
"""The writer's nice increment: under CPU contention it yields to the daemon and whatever
else runs at the default priority (its rings hold seconds of data)."""


def _lower_priority(priority: WriterPriority) -> None:
    """Drop SCHED_FIFO/SCHED_RR inherited from the daemon and add :data:`WRITER_NICE`,
    then, for :attr:`WriterPriority.IDLE`, move to SCHED_IDLE (lowering a priority is
    always allowed; a refusal leaves the writer at nice +10). Call it before the process
    starts threads: they inherit it."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass
    with contextlib.suppress(OSError):
        os.nice(WRITER_NICE)
    if priority is WriterPriority.IDLE:
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def child_main(spec: ChildSpec, segment: Segment, inbox: Connection, outbox: Connection) -> None:
    """The writer process's body (see the module docstring). Not for the tick."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _lower_priority(spec.priority)
    leave_cpus(spec.avoid_cpus)
    views: RingViews | None = None
    try:
        views = RingViews(segment, spec.layout)
        writer = _Writer(spec, views)
    except BaseException as exc:
        with contextlib.suppress(BufferError):  # the process ends now anyway
            if views is not None:
                views.release()
            else:
                segment.close()
        with contextlib.suppress(OSError):  # the daemon may be gone
            outbox.send(("failed", portable(exc)))
        return
    error: BaseException | None = None
    try:
        if spec.start_delay_s > 0.0:
            time.sleep(spec.start_delay_s)
        try:
            outbox.send(("ready", None))
        except OSError:
            writer.close_after_death()  # the daemon died while this process was starting
        else:
            writer.run(inbox)
    except BaseException as exc:
        error = exc
        writer.abandon()
    finally:
        writer.release()
    with contextlib.suppress(OSError):  # the daemon may be gone
        outbox.send(("done", portable(error)))
