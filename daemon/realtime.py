"""Real-time set-up of the tick thread, with an honest report of what was obtained.

:func:`apply_tick_thread` is called on the tick thread, once, before bring-up. It asks for

* ``SCHED_FIFO`` at the site's ``realtime.sched_fifo_priority`` (0: not asked), for the
  calling thread only, with ``SCHED_RESET_ON_FORK`` so that threads the tick thread
  creates later (the recorder's writer) start as ``SCHED_OTHER``;
* the site's ``realtime.cpu_affinity`` for the calling thread;
* ``mlockall(MCL_CURRENT | MCL_FUTURE)`` when ``realtime.lock_memory`` (process-wide);
* a timer slack of :data:`TICK_TIMER_SLACK_NS` for the calling thread, always: under
  SCHED_OTHER the tick's timed sleep would otherwise end up to Linux's default 50 µs late
  (its wake-up lateness p50 fell from 65-70 to 15-17 µs, docs/BENCHMARKS.md); SCHED_FIFO
  threads have no slack anyway.

Every request is then *read back* (``os.sched_getscheduler``, ``os.sched_getparam``,
``os.sched_getaffinity``, ``VmLck`` of ``/proc/self/status``): a call that returned
without error but did not take effect (seen under systemd on kernels with RT group
scheduling, where the cgroup has no RT budget) is reported as not obtained, and a refused
call is reported with its errno name (``EPERM``, ``ENOMEM``...). Nothing here raises for a
refusal: the daemon runs without real time and says so (log, ``smdob status``, and each
recording's ``realtime`` metadata).

:func:`demote_current_thread` puts the calling thread back to ``SCHED_OTHER`` (lowering is
always allowed): the service calls it on its main thread, which systemd may have started
at ``CPUSchedulingPolicy=fifo``.

``freeze_gc`` is applied by the tick loop for the duration of each job; it is only echoed
in the report. Nothing here is for use inside the tick.
"""

from __future__ import annotations

import ctypes
import errno
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

from daemon.config import RealtimeConfig
from daemon.kernel_rt import (
    Preemption,
    kernel_preemption,
    kernel_threads_running,
    kernel_warning,
)
from hilcore.timer_slack import REALTIME_TIMER_SLACK_NS, set_timer_slack_ns, timer_slack_ns

MCL_CURRENT: Final = 1
MCL_FUTURE: Final = 2
TICK_TIMER_SLACK_NS: Final = REALTIME_TIMER_SLACK_NS
"""The tick thread's timer slack (``PR_SET_TIMERSLACK``): 1 µs."""

_POLICY_NAMES: Final = {
    os.SCHED_OTHER: "SCHED_OTHER",
    os.SCHED_FIFO: "SCHED_FIFO",
    os.SCHED_RR: "SCHED_RR",
    getattr(os, "SCHED_BATCH", 3): "SCHED_BATCH",
    getattr(os, "SCHED_IDLE", 5): "SCHED_IDLE",
}
_RESET_ON_FORK: Final = getattr(os, "SCHED_RESET_ON_FORK", 0x40000000)


@dataclass(slots=True)
class RealtimeReport:
    """What was asked for and what the kernel actually gave the tick thread.

    ``policy``/``priority``/``cpus`` are read back after the requests; ``memory_locked``
    is True when ``mlockall`` succeeded and ``VmLck`` is non-zero; ``errors`` maps the
    request (``sched_fifo``, ``cpu_affinity``, ``mlockall``) to an errno name and text.
    """

    requested_priority: int
    requested_cpus: tuple[int, ...]
    requested_lock_memory: bool
    freeze_gc: bool
    policy: str = "unknown"
    priority: int = 0
    reset_on_fork: bool = False
    cpus: tuple[int, ...] = ()
    memory_locked: bool = False
    locked_kib: int = 0
    thread: str = ""
    errors: dict[str, str] = field(default_factory=dict)
    kernel_preemption: Preemption = Preemption.UNKNOWN
    kernel_threads: tuple[str, ...] = ()
    """Running kernel threads known to hold a CPU for long (:mod:`daemon.kernel_rt`)."""
    timer_slack_ns: int | None = None
    """The tick thread's timer slack as read back (None: not readable)."""

    @property
    def kernel_warning(self) -> str:
        """What the kernel means for a real-time tick, "" if nothing (daemon.kernel_rt)."""
        return kernel_warning(self.kernel_preemption, self.kernel_threads)

    @property
    def fifo_obtained(self) -> bool:
        """Whether the tick thread runs SCHED_FIFO at the requested priority."""
        return (
            self.requested_priority > 0
            and self.policy == "SCHED_FIFO"
            and self.priority == self.requested_priority
        )

    @property
    def complete(self) -> bool:
        """Whether everything asked for was obtained (True when nothing was asked)."""
        fifo_ok = self.requested_priority == 0 or self.fifo_obtained
        cpus_ok = not self.requested_cpus or set(self.cpus) == set(self.requested_cpus)
        lock_ok = not self.requested_lock_memory or self.memory_locked
        return fifo_ok and cpus_ok and lock_ok

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form (``smdob status``)."""
        return {
            "requested": {
                "sched_fifo_priority": self.requested_priority,
                "cpu_affinity": list(self.requested_cpus),
                "lock_memory": self.requested_lock_memory,
            },
            "obtained": {
                "policy": self.policy,
                "priority": self.priority,
                "reset_on_fork": self.reset_on_fork,
                "cpu_affinity": list(self.cpus),
                "memory_locked": self.memory_locked,
                "locked_kib": self.locked_kib,
                "timer_slack_ns": self.timer_slack_ns,
            },
            "freeze_gc": self.freeze_gc,
            "complete": self.complete,
            "thread": self.thread,
            "errors": dict(self.errors),
            "kernel": {
                "preemption": self.kernel_preemption.value,
                "long_running_threads": list(self.kernel_threads),
                "warning": self.kernel_warning,
            },
        }

    def metadata(self) -> dict[str, str]:
        """Flat string form for a recording's ``realtime`` metadata record."""
        return {
            "requested_sched_fifo_priority": str(self.requested_priority),
            "requested_cpu_affinity": ",".join(map(str, self.requested_cpus)),
            "requested_lock_memory": str(self.requested_lock_memory).lower(),
            "policy": self.policy,
            "priority": str(self.priority),
            "cpu_affinity": ",".join(map(str, self.cpus)),
            "memory_locked": str(self.memory_locked).lower(),
            "freeze_gc": str(self.freeze_gc).lower(),
            "timer_slack_ns": "" if self.timer_slack_ns is None else str(self.timer_slack_ns),
            "complete": str(self.complete).lower(),
            "errors": "; ".join(f"{k}: {v}" for k, v in sorted(self.errors.items())),
            "kernel_preemption": self.kernel_preemption.value,
            "kernel_long_running_threads": ",".join(self.kernel_threads),
        }

    def summary(self) -> str:
        """One line for logs and ``smdob status``."""
        parts = [f"{self.policy} {self.priority}" if self.priority else self.policy]
        if self.cpus:
            parts.append("cpus " + ",".join(map(str, self.cpus)))
        parts.append("memory locked" if self.memory_locked else "memory not locked")
        parts.append(f"kernel preemption {self.kernel_preemption.value}")
        text = ", ".join(parts)
        if self.errors:
            text += " (" + "; ".join(f"{k}: {v}" for k, v in sorted(self.errors.items())) + ")"
        return text


def _errno_text(exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno or 0, f"errno {exc.errno}")
    return f"{name}: {exc.strerror or exc}"


def _locked_kib(status_path: Path = Path("/proc/self/status")) -> int:
    """``VmLck`` of this process (kB), 0 if unknown."""
    try:
        for line in status_path.read_text().splitlines():
            if line.startswith("VmLck:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return 0
    return 0


def _mlockall_libc(flags: int) -> int:
    """``mlockall(flags)`` through libc; returns 0 or the errno."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(ctypes.c_int(flags)) != 0:
        return ctypes.get_errno()
    return 0


def read_back(report: RealtimeReport) -> None:
    """Fill ``report`` with the calling thread's scheduling, affinity and locked memory,
    and the kernel's preemption model and long-running kernel threads."""
    try:
        raw = os.sched_getscheduler(0)
        report.reset_on_fork = bool(raw & _RESET_ON_FORK)
        policy = raw & ~_RESET_ON_FORK
        report.policy = _POLICY_NAMES.get(policy, f"policy {policy}")
        report.priority = os.sched_getparam(0).sched_priority
    except OSError as exc:
        report.errors.setdefault("read_back", _errno_text(exc))
    try:
        report.cpus = tuple(sorted(os.sched_getaffinity(0)))
    except OSError as exc:
        report.errors.setdefault("read_back", _errno_text(exc))
    report.locked_kib = _locked_kib()
    report.timer_slack_ns = timer_slack_ns()
    report.kernel_preemption = kernel_preemption()
    report.kernel_threads = kernel_threads_running()


def apply_tick_thread(
    config: RealtimeConfig,
    *,
    mlockall: Callable[[int], int] = _mlockall_libc,
) -> RealtimeReport:
    """Ask for the site's real-time settings for the calling thread; report what was got.

    Never raises for a refused request (see the module docstring). Call it on the tick
    thread before it creates other threads. Not for use inside the tick.
    """
    report = RealtimeReport(
        requested_priority=config.sched_fifo_priority,
        requested_cpus=tuple(config.cpu_affinity),
        requested_lock_memory=config.lock_memory,
        freeze_gc=config.freeze_gc,
        thread=threading.current_thread().name,
    )
    if config.sched_fifo_priority > 0:
        try:
            os.sched_setscheduler(
                0,
                os.SCHED_FIFO | _RESET_ON_FORK,
                os.sched_param(config.sched_fifo_priority),
            )
        except OSError as exc:
            report.errors["sched_fifo"] = _errno_text(exc)
    if config.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(config.cpu_affinity))
        except OSError as exc:
            report.errors["cpu_affinity"] = _errno_text(exc)
    set_timer_slack_ns(TICK_TIMER_SLACK_NS)
    locked_ok = False
    if config.lock_memory:
        code = mlockall(MCL_CURRENT | MCL_FUTURE)
        if code:
            name = errno.errorcode.get(code, f"errno {code}")
            report.errors["mlockall"] = f"{name}: {os.strerror(code)}"
        else:
            locked_ok = True
    read_back(report)
    report.memory_locked = locked_ok and report.locked_kib > 0
    if config.lock_memory and locked_ok and not report.memory_locked:
        report.errors["mlockall"] = "returned 0 but VmLck is 0 kB"
    if (
        config.sched_fifo_priority > 0
        and "sched_fifo" not in report.errors
        and not report.fifo_obtained
    ):
        report.errors["sched_fifo"] = (
            f"sched_setscheduler returned without error but the thread runs "
            f"{report.policy} {report.priority} (silently refused)"
        )
    if (
        config.cpu_affinity
        and "cpu_affinity" not in report.errors
        and set(report.cpus) != set(config.cpu_affinity)
    ):
        report.errors["cpu_affinity"] = (
            f"asked {list(config.cpu_affinity)}, got {list(report.cpus)}"
        )
    return report


def demote_current_thread() -> str | None:
    """Put the calling thread on SCHED_OTHER (nice unchanged); None, or the error text."""
    try:
        policy = os.sched_getscheduler(0) & ~_RESET_ON_FORK
        if policy in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError as exc:
        return _errno_text(exc)
    return None


def thread_policy() -> tuple[str, int]:
    """The calling thread's scheduling policy name and priority."""
    raw = os.sched_getscheduler(0) & ~_RESET_ON_FORK
    return _POLICY_NAMES.get(raw, f"policy {raw}"), os.sched_getparam(0).sched_priority
