"""One MCAP file per job, encoded and written by a separate process.

The tick thread only copies numbers into preallocated rings in shared memory
(:mod:`daemon.recording_shm`): a tick slot of :data:`~daemon.recording_layout.TICK_WIDTH`
float64 values (:meth:`Recorder.tick_slot` / :meth:`Recorder.commit_tick`, or
:meth:`Recorder.record_tick` to copy a filled buffer) and a packed CAN-frame slot
(:meth:`Recorder.record_can`), then stores the ring's new head. Neither formats strings,
takes a lock, blocks or allocates a gc-tracked object; when a ring is full the sample is
dropped and counted (never waited for). A writer **process**
(:func:`daemon.recording_child.child_main`, multiprocessing ``forkserver`` context,
started by the constructor) drains the rings every ``poll_interval_s``, formats JSON and
writes it with ``mcap.writer.Writer`` in zstd-compressed chunks (``chunk_size`` bytes,
and a flush at least every ``flush_interval_s``), so a file cut short by SIGKILL or a
power loss still holds every chunk completed before the cut (:func:`daemon.
recording_reader.read_recording` reads such files). The encoding holds its own
interpreter's GIL, never the daemon's: nothing in the tick waits for it. Events (any
thread, rare) and the finish request go to the writer through a pipe, fed by a thread of
this recorder so that no caller ever waits for the writer.

Nothing of a recording can be left behind: the shared segment is an anonymous ``memfd``
(:class:`daemon.recording_shm.Segment`; no name in ``/dev/shm``, freed with the last
process that maps it) and the two pipes need no named semaphores, so a SIGKILL of the
daemon at any moment, even while the writer is starting, leaks neither memory nor a
semaphore. If the writer dies, the tick side keeps going: the rings fill, samples are
dropped and counted, and :meth:`Recorder.finish` raises :class:`DaemonError`. If the
daemon dies, the writer drains every sample it had been given and closes the file with
status FAULTED.

Start-up: the first recorder of a process starts the forkserver (one interpreter that
imports this module's writer side and the main module); each recorder then forks its
writer from it. ``startup_s`` is how long the constructor waited for its writer.

Channels (JSON Schema, Foxglove-readable): ``/tick``, ``/timing``, ``/can``, ``/events``
(``foxglove.Log``), ``/summary``, and ``/truth`` when an emulator feeds it
(:meth:`Recorder.record_truth`, from the emulator's thread; see
:mod:`daemon.recording_layout`). The job and site configurations go in as MCAP metadata
records passed to the constructor; the final status in the ``status`` record.

Timestamps are epoch nanoseconds: the wall clock is read once when the recorder is made
(``start_epoch_ns``) and job times (``t_s`` of a tick or frame) or monotonic offsets
(events without a job time) are added to it, so log times neither start at 1970
(which Foxglove rejects) nor jump with wall-clock adjustments.

Lifecycle: ``Recorder(...)`` starts the writer and returns only once it has opened the file
and written the header (so a recorder is always ready before a job's first tick);
:meth:`Recorder.finish` has it drain, write the status and the MCAP summary, fsync and
close, and waits for it; it is idempotent and is called by ``__exit__`` (with FAULTED on
an exception), so ``with Recorder(...) as rec:`` always ends with a complete file unless
the processes are killed. Recorders still open when the interpreter exits are finished
(STOPPED) by an ``atexit`` hook.
"""

from __future__ import annotations

import array
import atexit
import collections
import contextlib
import multiprocessing
import threading
import time
import weakref
from collections.abc import Iterable, Mapping
from multiprocessing.connection import Connection, wait
from multiprocessing.context import ForkServerContext
from multiprocessing.process import BaseProcess
from pathlib import Path
from types import TracebackType
from typing import Final, Self

from mcap.writer import CompressionType

from daemon.recording_child import ChildSpec, Message, WriterPriority, child_main
from daemon.recording_layout import (
    TICK_WIDTH,
    TRUTH_D,
    TRUTH_Q,
    TRUTH_QD,
    TRUTH_ROW,
    TRUTH_T_EMULATOR_S,
    TRUTH_TAU,
    TRUTH_WIDTH,
    CanDirection,
    LogLevel,
    RecordingStatus,
)
from daemon.recording_reader import Recording, RecordingEvent, read_recording
from daemon.recording_shm import (
    CAN_HEAD,
    CAN_SLOT,
    CAN_TAIL,
    CTL_WORDS,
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
from hilcore.errors import DaemonError

__all__ = [
    "CAN_SLOT",
    "CanDirection",
    "LogLevel",
    "Recorder",
    "Recording",
    "RecordingEvent",
    "RecordingStatus",
    "read_recording",
]

DEFAULT_CHUNK_SIZE: Final = 64 * 1024
DEFAULT_TICK_SLOTS: Final = 8192  # 8 s of ticks at 1 kHz
DEFAULT_TRUTH_SLOTS: Final = 16384  # twice the ticks: it never fills before the tick ring does
DEFAULT_CAN_SLOTS: Final = 65536  # about 9 s of a 7-frame tick at 1 kHz
DEFAULT_EVENT_QUEUE: Final = 4096
DEFAULT_COMPRESSION: Final = CompressionType.ZSTD
"""Chunk compression: zstd makes a 5 s job at 1 kHz about 5x smaller than plain JSON
(docs/BENCHMARKS.md, "Recording size")."""

_NS_PER_S: Final = 1_000_000_000
_LIVE: weakref.WeakSet[Recorder] = weakref.WeakSet()
_CONTEXT: list[ForkServerContext] = []
_CONTEXT_LOCK = threading.Lock()


def _context() -> ForkServerContext:
    """The forkserver context, its server preloading the writer (and the main module)."""
    with _CONTEXT_LOCK:
        if not _CONTEXT:
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(["__main__", "daemon.recording_child"])
            _CONTEXT.append(ctx)
        return _CONTEXT[0]


def process_context() -> ForkServerContext:
    """The context the recorder's writers are started in (its forkserver preloads the
    writer and the main module); the daemon's other helper processes
    (:mod:`daemon.recording_analysis`) are forked by the same server."""
    return _context()


def _finish_open_recorders() -> None:
    """At interpreter exit: finish every recorder still open (before multiprocessing's
    own exit handler joins the writers, which would otherwise wait for ever)."""
    for rec in list(_LIVE):
        with contextlib.suppress(Exception):  # exiting: a failure shows as a missing status
            rec.finish(RecordingStatus.STOPPED, "the daemon exited without finishing the recording")


atexit.register(_finish_open_recorders)


class _MessageFeed:
    """Sends queued messages to the writer on a pipe from its own thread, in order.

    :meth:`put` never blocks (a deque append and an event), so a caller is never held up
    by a slow writer; a writer that is gone makes the sends fail, and the rest is
    discarded. Needs no named semaphore (unlike ``multiprocessing.Queue``), so a SIGKILL
    of the daemon leaves nothing to clean up. Not for the tick's regular path.
    """

    __slots__ = ("_conn", "_pending", "_thread", "_wake")

    _CLOSE: Final = ("close",)

    def __init__(self, conn: Connection) -> None:
        self._conn = conn
        self._pending: collections.deque[Message] = collections.deque()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="smdob-recorder-feed", daemon=True)
        self._thread.start()

    def put(self, message: Message) -> None:
        """Queue ``message`` for the writer (thread-safe, non-blocking)."""
        self._pending.append(message)
        self._wake.set()

    def _run(self) -> None:
        pending = self._pending
        conn = self._conn
        broken = False
        while True:
            self._wake.wait()
            self._wake.clear()
            while pending:
                message = pending.popleft()
                if message is self._CLOSE:
                    conn.close()
                    return
                if broken:
                    continue
                try:
                    conn.send(message)
                except (OSError, ValueError):  # the writer is gone: drop the rest
                    broken = True

    def close(self, timeout_s: float) -> None:
        """Send what is queued, then close the pipe (waits at most ``timeout_s``)."""
        self.put(self._CLOSE)
        self._thread.join(timeout_s)
        if self._thread.is_alive():  # a writer that stopped reading: give up on it
            with contextlib.suppress(OSError):
                self._conn.close()


def _exit_text(process: BaseProcess) -> str:
    code = process.exitcode
    if code is not None and code < 0:
        return f"the recorder process was killed by signal {-code}"
    return f"the recorder process exited with code {code}"


class Recorder:
    """Records one job to an MCAP file; the tick side is lock-free and allocation-free.

    ``metadata`` maps record names (``"job"``, ``"site"``) to string mappings (for example
    the file name and the YAML text); they are written first. Thread model: one tick
    thread calls :meth:`tick_slot`/:meth:`commit_tick`/:meth:`record_tick`/
    :meth:`record_can`; one thread (an emulator's) may call :meth:`record_truth`; any
    thread may call :meth:`event`; one thread calls :meth:`finish`.
    """

    __slots__ = (
        "__weakref__",
        "_can_buf",
        "_can_head",
        "_can_mask",
        "_can_tail",
        "_closed",
        "_ctl",
        "_error",
        "_event_limit",
        "_events_sent",
        "_finish_lock",
        "_finish_timeout_s",
        "_full_ring_wait_s",
        "_inbox",
        "_mask",
        "_outbox",
        "_process",
        "_rows",
        "_scratch",
        "_slot",
        "_slot_ok",
        "_start_mono_ns",
        "_tick_tail",
        "_truth_head",
        "_truth_mask",
        "_truth_rows",
        "_truth_tail",
        "_views",
        "dropped_can_frames",
        "dropped_events",
        "dropped_ticks",
        "dropped_truth",
        "head",
        "path",
        "start_epoch_ns",
        "startup_s",
    )

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        *,
        start_epoch_ns: int | None = None,
        tick_slots: int = DEFAULT_TICK_SLOTS,
        can_slots: int = DEFAULT_CAN_SLOTS,
        truth_slots: int = DEFAULT_TRUTH_SLOTS,
        event_queue: int = DEFAULT_EVENT_QUEUE,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval_s: float = 0.25,
        fsync_interval_s: float | None = 1.0,
        poll_interval_s: float = 0.01,
        batch_size: int = 4,
        compression: CompressionType = DEFAULT_COMPRESSION,
        start_timeout_s: float = 30.0,
        finish_timeout_s: float = 30.0,
        full_ring_wait_s: float = 0.0,
        avoid_cpus: Iterable[int] = (),
        writer_priority: WriterPriority = WriterPriority.NICE,
        _disk_full_after_bytes: int | None = None,
        _writer_start_delay_s: float = 0.0,
    ) -> None:
        """Create the shared rings, start the writer process and wait until it has opened
        ``path`` and written the header, schemas, channels and metadata.

        ``avoid_cpus``: CPUs the writer process must not run on (the tick's:
        :mod:`daemon.cpu_placement`); ``writer_priority``: how it yields the CPU to the
        daemon (:class:`~daemon.recording_child.WriterPriority`). Ring sizes are rounded up
        to powers of two. ``full_ring_wait_s`` is for lockstep,
        where the tick may wait: a producer that finds a ring full waits up to that long for
        the writer to free a slot before it drops the sample (0, for real time: it drops at
        once). The writer cannot keep up with a lockstep job that runs several times faster
        than real time, and without the wait the newest samples were lost. ``batch_size``
        is accepted for compatibility and ignored (the writer no longer shares the daemon's
        GIL).
        ``_disk_full_after_bytes`` and ``_writer_start_delay_s`` are for tests (writes then
        fail with ENOSPC; the writer waits that long after opening the file before it says it
        is ready). Raises
        :class:`DaemonError` if the writer cannot start (for example the file cannot be
        created). Not for the tick (allocates, starts a process).
        """
        del batch_size
        self.path = Path(path)
        self.start_epoch_ns = time.time_ns() if start_epoch_ns is None else int(start_epoch_ns)
        self._start_mono_ns = time.monotonic_ns()
        n_ticks = 1 << max(1, (tick_slots - 1).bit_length())
        n_can = 1 << max(1, (can_slots - 1).bit_length())
        n_truth = 1 << max(1, (truth_slots - 1).bit_length())
        layout = RingLayout(n_ticks, n_can, n_truth)
        self._mask = n_ticks - 1
        self._can_mask = n_can - 1
        self._truth_mask = n_truth - 1
        self._full_ring_wait_s = float(full_ring_wait_s)
        self._truth_head = 0
        self._truth_tail = 0
        self.head = 0  # ticks committed (tick thread writes)
        self._slot = 0
        self._slot_ok = False
        self._can_head = 0
        # The writer's tails as last read: re-read from shared memory only when these say
        # the ring is full, which keeps the common tick-side path to one shared store.
        self._tick_tail = 0
        self._can_tail = 0
        self._event_limit = event_queue
        self._events_sent = 0
        self.dropped_ticks = 0
        self.dropped_can_frames = 0
        self.dropped_events = 0
        self.dropped_truth = 0
        self._error: BaseException | None = None
        self._closed = False
        self._finish_lock = threading.RLock()
        self._finish_timeout_s = finish_timeout_s
        self._scratch: memoryview[float] = memoryview(bytearray(TICK_WIDTH * 8)).cast("d")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        spec = ChildSpec(
            path=str(self.path),
            metadata={
                str(name): {str(k): str(v) for k, v in record.items()}
                for name, record in (metadata or {}).items()
            },
            start_epoch_ns=self.start_epoch_ns,
            start_mono_ns=self._start_mono_ns,
            layout=layout,
            chunk_size=chunk_size,
            flush_interval_s=flush_interval_s,
            fsync_interval_s=fsync_interval_s,
            poll_interval_s=poll_interval_s,
            compression=compression,
            disk_full_after_bytes=_disk_full_after_bytes,
            start_delay_s=_writer_start_delay_s,
            avoid_cpus=frozenset(avoid_cpus),
            priority=writer_priority,
        )
        self.startup_s = self._start_writer(spec, layout, start_timeout_s)
        _LIVE.add(self)

    def _start_writer(self, spec: ChildSpec, layout: RingLayout, start_timeout_s: float) -> float:
        """Create the shared segment, start the writer process on it and wait until it has
        opened the file; returns the seconds that took. On failure nothing is left running.
        Not for the tick."""
        ctx = _context()
        started = time.perf_counter()
        segment = Segment(layout.size)
        try:
            self._views = RingViews(segment, layout)
        except BaseException:
            segment.close()
            raise
        try:
            self._views.prefault()
            self._ctl = self._views.ctl
            self._can_buf = self._views.can
            ticks = self._views.ticks
            self._rows = [
                ticks[i * TICK_WIDTH : (i + 1) * TICK_WIDTH] for i in range(layout.n_ticks)
            ]
            truth = self._views.truth
            self._truth_rows = [
                truth[i * TRUTH_WIDTH : (i + 1) * TRUTH_WIDTH] for i in range(layout.n_truth)
            ]
            child_inbox, inbox_end = ctx.Pipe(duplex=False)
            self._outbox, child_end = ctx.Pipe(duplex=False)
            self._inbox = _MessageFeed(inbox_end)
            self._process = ctx.Process(
                target=child_main,
                args=(spec, segment, child_inbox, child_end),
                name="smdob-recorder",
                daemon=False,
            )
            try:
                self._process.start()
            finally:
                child_end.close()
                child_inbox.close()
            self._await_start(start_timeout_s)
        except BaseException:
            self._teardown(kill=True)
            raise
        return time.perf_counter() - started

    def _await_start(self, timeout_s: float) -> None:
        ready = wait([self._outbox, self._process.sentinel], timeout_s)
        if self._outbox in ready or self._outbox.poll():
            try:
                kind, exc = self._outbox.recv()
            except EOFError:
                kind, exc = "failed", None
            if kind == "ready":
                return
            if exc is not None:
                raise DaemonError(f"recording {self.path} could not start: {exc}") from exc
        if self._process.is_alive():
            raise DaemonError(
                f"recording {self.path}: the recorder process did not start within {timeout_s} s"
            )
        raise DaemonError(f"recording {self.path} could not start: {_exit_text(self._process)}")

    # --- tick side (real-time safe) ----------------------------------------------------

    def tick_slot(self) -> memoryview[float]:
        """The slot to fill for this tick: TICK_WIDTH float64 values, indexed by the
        offsets of :mod:`daemon.recording_layout`. Call :meth:`commit_tick` when filled.

        When the ring is full this returns a scratch slot whose content is discarded (and
        counted in ``dropped_ticks``). Tick-safe: no allocation, no lock, no I/O. The
        slot holds the previous round's values: write every field.
        """
        head = self.head
        if head - self._tick_tail <= self._mask or head - self._refresh_tick_tail() <= self._mask:
            self._slot_ok = True
            return self._rows[head & self._mask]
        self._slot_ok = False
        return self._scratch

    def commit_tick(self) -> None:
        """Publish the slot returned by :meth:`tick_slot` to the writer. Tick-safe."""
        if self._slot_ok:
            self._slot_ok = False
            head = self.head + 1
            self.head = head
            self._ctl[TICK_HEAD] = head
        else:
            self.dropped_ticks += 1
            self._ctl[DROPPED_TICKS] = self.dropped_ticks

    def record_tick(self, values: memoryview[float] | array.array[float]) -> None:
        """Copy a filled buffer of TICK_WIDTH float64 values into the next slot.

        ``values`` must expose the buffer protocol with format ``'d'`` and length
        TICK_WIDTH: an ``array.array('d')`` or a ``memoryview`` cast to ``'d'`` (for a
        float64 numpy array, pass a memoryview of it made once before the job).
        Tick-safe: one buffer copy (about 0.1 µs), no gc-tracked allocation, no lock; a
        full ring drops the sample and counts it.
        """
        head = self.head
        if head - self._tick_tail <= self._mask or head - self._refresh_tick_tail() <= self._mask:
            self._rows[head & self._mask][:] = values
            head += 1
            self.head = head
            self._ctl[TICK_HEAD] = head
        else:
            self.dropped_ticks += 1
            self._ctl[DROPPED_TICKS] = self.dropped_ticks

    def record_can(self, t_s: float, can_id: int, data: bytes | bytearray, direction: int) -> None:
        """Record one CAN frame (``direction``: :class:`CanDirection`) at job time ``t_s``.

        Tick-safe: one ``struct.pack_into`` into a preallocated ring, no gc-tracked
        allocation; a full ring drops the frame and counts it.
        """
        head = self._can_head
        mask = self._can_mask
        if head - self._can_tail <= mask or head - self._refresh_can_tail() <= mask:
            CAN_SLOT.pack_into(
                self._can_buf,
                (head & self._can_mask) * CAN_SLOT.size,
                t_s,
                can_id,
                len(data),
                direction,
                data,
            )
            head += 1
            self._can_head = head
            self._ctl[CAN_HEAD] = head
        else:
            self.dropped_can_frames += 1
            self._ctl[DROPPED_CAN] = self.dropped_can_frames

    def record_truth(
        self,
        t_emulator_s: float,
        q1: float,
        q2: float,
        q3: float,
        qd1: float,
        qd2: float,
        qd3: float,
        tau1: float,
        tau2: float,
        tau3: float,
        d1: float,
        d2: float,
    ) -> None:
        """Record an emulator's truth at the sampling instant of the SYNC being answered:
        the true joint angles and rates, the torques acting from then on and the true
        lumped disturbance of eq. (1) (layout in :mod:`daemon.recording_layout`).

        For the composition layer, which connects an emulator's SYNC hook to it; the
        daemon never calls it. One producer thread at a time. The sample is paired with
        the ``/tick`` message of the same SYNC: the one the tick thread commits next (a
        lockstep emulator answers each SYNC while that tick waits for its feedback).
        Tick-safe: a dozen float stores into a preallocated ring, no allocation, no lock;
        a full ring drops the sample and counts it.
        """
        head = self._truth_head
        mask = self._truth_mask
        if head - self._truth_tail <= mask or head - self._refresh_truth_tail() <= mask:
            slot = self._truth_rows[head & mask]
            slot[TRUTH_ROW] = self.head
            slot[TRUTH_T_EMULATOR_S] = t_emulator_s
            slot[TRUTH_Q] = q1
            slot[TRUTH_Q + 1] = q2
            slot[TRUTH_Q + 2] = q3
            slot[TRUTH_QD] = qd1
            slot[TRUTH_QD + 1] = qd2
            slot[TRUTH_QD + 2] = qd3
            slot[TRUTH_TAU] = tau1
            slot[TRUTH_TAU + 1] = tau2
            slot[TRUTH_TAU + 2] = tau3
            slot[TRUTH_D] = d1
            slot[TRUTH_D + 1] = d2
            head += 1
            self._truth_head = head
            self._ctl[TRUTH_HEAD] = head
        else:
            self.dropped_truth += 1
            self._ctl[DROPPED_TRUTH] = self.dropped_truth

    def _refresh_truth_tail(self) -> int:
        """Re-read the writer's truth tail (only when the cached one says "full")."""
        tail = self._writer_tail(TRUTH_TAIL, self._truth_head - self._truth_mask)
        self._truth_tail = tail
        return tail

    def _refresh_tick_tail(self) -> int:
        """Re-read the writer's tick tail (only when the cached one says "full")."""
        tail = self._writer_tail(TICK_TAIL, self.head - self._mask)
        self._tick_tail = tail
        return tail

    def _refresh_can_tail(self) -> int:
        """Re-read the writer's CAN tail (only when the cached one says "full")."""
        tail = self._writer_tail(CAN_TAIL, self._can_head - self._can_mask)
        self._can_tail = tail
        return tail

    def _writer_tail(self, word: int, needed: int) -> int:
        """The writer's tail ``ctl[word]``; with ``full_ring_wait_s``, waited for (in
        0.2 ms sleeps, at most that long) until it reaches ``needed``, the tail at which
        the producer's next slot is free. Real time (no wait): one read, tick-safe."""
        tail: int = self._ctl[word]
        if tail >= needed or self._full_ring_wait_s <= 0.0:
            return tail
        give_up = time.monotonic() + self._full_ring_wait_s
        while tail < needed and time.monotonic() < give_up:
            time.sleep(0.0002)
            tail = self._ctl[word]
        return tail

    # --- any thread, not the tick --------------------------------------------------------

    def event(
        self,
        level: LogLevel,
        message: str,
        *,
        name: str = "smdob",
        file: str = "",
        line: int = 0,
        t_s: float | None = None,
    ) -> None:
        """Queue a ``/events`` message (foxglove.Log) at job time ``t_s`` (None: now).

        Thread-safe and non-blocking (the queue's feeder thread writes it to the writer);
        more than ``event_queue`` events not yet written are dropped and counted. Not for
        the tick's regular path (it takes the time, builds a tuple and takes the queue's
        lock).
        """
        if self._closed or self._events_sent - self._ctl[EVENTS_DONE] >= self._event_limit:
            self.dropped_events += 1
            if not self._closed:
                self._ctl[DROPPED_EVENTS] = self.dropped_events
            return
        if t_s is None:
            log_ns = self.start_epoch_ns + (time.monotonic_ns() - self._start_mono_ns)
        else:
            log_ns = self.start_epoch_ns + round(t_s * _NS_PER_S)
        self._events_sent += 1
        self._inbox.put(("event", log_ns, int(level), message, name, file, line))

    def epoch_ns(self, t_s: float) -> int:
        """The log time (epoch ns) of job time ``t_s``."""
        return self.start_epoch_ns + round(t_s * _NS_PER_S)

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer process (or its death), if any. Not for
        the tick (polls a pipe)."""
        with self._finish_lock:
            self._poll_writer()
            return self._error

    @property
    def writer_pid(self) -> int | None:
        """The writer process's id."""
        pid: int | None = self._process.pid
        return pid

    @property
    def _tail(self) -> int:
        """Ticks the writer has copied out of the ring (tests wait on it)."""
        return self._ctl[TICK_TAIL]

    def _poll_writer(self) -> None:
        """Pick up a failure report or the death of the writer (finish lock held)."""
        if self._error is not None or self._closed:
            return
        if self._outbox.poll():
            try:
                _, exc = self._outbox.recv()
            except EOFError:
                exc = None
            self._error = exc or self._death()
        elif not self._process.is_alive():
            self._error = self._death()

    def _death(self) -> DaemonError:
        """The error for a writer that ended without a report (reaps it first)."""
        self._process.join(5.0)
        return DaemonError(_exit_text(self._process))

    # --- end -----------------------------------------------------------------------------

    def finish(self, status: RecordingStatus, reason: str = "") -> None:
        """Have the writer drain the rings, write ``/summary`` and the ``status``
        metadata, the MCAP summary section, fsync and close; wait for it (at most
        ``finish_timeout_s``, then it is killed). Idempotent (later calls do nothing).

        Raises :class:`DaemonError` after the writer has ended if it had failed or died
        (the file then holds what was written before). Not for the tick.
        """
        with self._finish_lock:
            if self._closed:
                return
            self._poll_writer()
            self._closed = True
            _LIVE.discard(self)
            try:
                if self._error is None:
                    self._stop_writer(status, reason)
            finally:
                self._teardown(kill=self._error is not None)
            if self._error is not None:
                raise DaemonError(f"recording {self.path} failed: {self._error}") from self._error

    def _stop_writer(self, status: RecordingStatus, reason: str) -> None:
        log_ns = self.start_epoch_ns + (time.monotonic_ns() - self._start_mono_ns)
        self._inbox.put(
            (
                "finish",
                status.value,
                reason,
                self.head,
                self.dropped_ticks,
                self.dropped_can_frames,
                self.dropped_events,
                log_ns,
                self.dropped_truth,
            )
        )
        ready = wait([self._outbox, self._process.sentinel], self._finish_timeout_s)
        if self._outbox in ready or self._outbox.poll():
            try:
                _, exc = self._outbox.recv()
            except EOFError:
                exc = self._death()
            self._error = exc
        elif not ready:
            self._error = DaemonError(
                f"the recorder process did not finish within {self._finish_timeout_s} s"
            )
        else:
            self._error = self._death()

    def _teardown(self, *, kill: bool) -> None:
        """Stop the writer (killed if ``kill`` or stuck), close the queue and the pipe,
        and give the tick side private rings that count every sample as dropped."""
        process = getattr(self, "_process", None)
        if process is not None and process.pid is not None:
            if kill:
                process.kill()
            process.join(5.0)
            if process.is_alive():
                process.kill()
                process.join(5.0)
        inbox = getattr(self, "_inbox", None)
        if inbox is not None:
            inbox.close(timeout_s=5.0)
        outbox = getattr(self, "_outbox", None)
        if outbox is not None:
            outbox.close()
        views = getattr(self, "_views", None)
        if views is not None:
            # Later tick-side calls (a caller's bug) find a full private ring and count.
            ctl: memoryview[int] = memoryview(bytearray(CTL_WORDS * 8)).cast("q")
            ctl[TICK_TAIL] = self.head - self._mask - 1
            ctl[CAN_TAIL] = self._can_head - self._can_mask - 1
            ctl[TRUTH_TAIL] = self._truth_head - self._truth_mask - 1
            self._ctl = ctl
            self._tick_tail = ctl[TICK_TAIL]
            self._can_tail = ctl[CAN_TAIL]
            self._truth_tail = ctl[TRUTH_TAIL]
            self._can_buf = memoryview(bytearray(CAN_SLOT.size))
            for row in (*getattr(self, "_rows", ()), *getattr(self, "_truth_rows", ())):
                row.release()
            self._rows = []
            self._truth_rows = []
            views.release()

    @property
    def finished(self) -> bool:
        """Whether :meth:`finish` has run."""
        return self._closed

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc is not None:
            self.finish(RecordingStatus.FAULTED, f"{type(exc).__name__}: {exc}")
        else:
            self.finish(RecordingStatus.STOPPED, "recorder closed without an explicit status")
