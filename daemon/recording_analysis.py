"""A job's recording read back after the job: its figures, computed in a child process.

The daemon's per-job figures (e_rms_job, lateness percentiles) come from reading the
whole recording back, which takes seconds of CPU. That must neither delay the next job
nor take the interpreter lock from a tick: :func:`analyse_in_child` runs
:func:`analyse_recording` in a process of its own (forked by the recorder's forkserver,
:func:`daemon.recording.process_context`), at a lower priority (``nice``
:data:`ANALYSIS_NICE`), and hands the figures back over a pipe (no named semaphore, so a
SIGKILL of the daemon leaves nothing behind). Nothing here runs inside a tick.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from contextlib import suppress
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Final

import numpy as np

from daemon.cpu_placement import leave_cpus
from daemon.job_metrics import job_error_figures, job_proper_mask
from daemon.recording import process_context
from daemon.recording_layout import RecordingStatus
from daemon.recording_reader import ANALYSIS_TOPICS, read_recording
from hilcore.errors import DaemonError

ANALYSIS_NICE: Final = 10
"""Niceness added to the analysis process: it yields the CPU to the tick, the emulator and
the recorder's writer (all at niceness 0 or real-time), yet is not starved on a busy
machine as it would be at 19 or under SCHED_IDLE."""
KILL_WAIT_S: Final = 1.0
"""How long an analysis process that has answered (or timed out) may take to exit."""


class AnalysisError(DaemonError):
    """The recording's analysis gave no figures (it failed, timed out or its process died)."""


def analyse_recording(path: str | Path, duration_s: float, period_s: float) -> dict[str, object]:
    """Tracking and timing figures of one recording (not for the tick; reads the file).

    ``e_rms_job``/``e_peak_job`` (rad, per joint) over the job proper, as
    :mod:`daemon.job_metrics` defines it (``smdob summary`` reports the same);
    ``lateness_p99_us``/``_max_us`` over every recorded tick; the recording's
    ``status``/``reason`` and tick count.
    """
    rec = read_recording(path, ANALYSIS_TOPICS)
    out: dict[str, object] = {
        "recording_status": rec.status.value if rec.status is not None else None,
        "recording_reason": rec.reason,
        "recording_truncated": rec.truncated,
        "recorded_ticks": len(rec.ticks.get("t_s", ())),
    }
    t = rec.ticks["t_s"]
    if t.size:
        stopped = rec.status is RecordingStatus.STOPPED
        mask = job_proper_mask(t, duration_s, period_s, stopped=stopped)
        out |= job_error_figures(rec.ticks["e"][mask])
    late = rec.timing.get("lateness_us")
    if late is not None and len(late):
        out["lateness_p99_us"] = float(np.percentile(late, 99))
        out["lateness_max_us"] = float(np.max(late))
    return out


def _child_main(
    conn: Connection, path: str, duration_s: float, period_s: float, avoid_cpus: frozenset[int]
) -> None:
    """The analysis process: lower its priority, leave the tick's CPUs, analyse, send
    ("done", figures) or ("failed", text)."""
    with suppress(OSError):
        os.nice(ANALYSIS_NICE)
    leave_cpus(avoid_cpus)
    try:
        conn.send(("done", analyse_recording(path, duration_s, period_s)))
    except Exception as exc:  # handed to the daemon as the analysis's result
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def analyse_in_child(
    path: str | Path,
    duration_s: float,
    period_s: float,
    timeout_s: float,
    avoid_cpus: Iterable[int] = (),
) -> dict[str, object]:
    """:func:`analyse_recording` in a child process at lower priority, off the CPUs in
    ``avoid_cpus`` (the tick's: :mod:`daemon.cpu_placement`; see the module);
    blocks the calling thread (not the tick's: a helper thread) until the figures are
    back. Raises :class:`AnalysisError` if the analysis failed, took longer than
    ``timeout_s`` (its process is killed) or its process died."""
    ctx = process_context()
    receiver, sender = ctx.Pipe(duplex=False)
    process = ctx.Process(
        target=_child_main,
        args=(sender, str(path), duration_s, period_s, frozenset(avoid_cpus)),
        name="smdob-analysis",
        daemon=True,
    )
    try:
        process.start()
        sender.close()
        if not receiver.poll(timeout_s):
            raise AnalysisError(f"no figures after {timeout_s:g} s")
        kind, value = receiver.recv()
    except EOFError as exc:
        raise AnalysisError(
            f"the analysis process ended without figures (exit code {process.exitcode})"
        ) from exc
    finally:
        receiver.close()
        process.join(KILL_WAIT_S)
        if process.is_alive():
            process.kill()
            process.join()
    if kind != "done" or not isinstance(value, dict):
        raise AnalysisError(str(value))
    return value
