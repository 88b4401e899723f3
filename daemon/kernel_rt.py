"""What the running kernel offers a real-time tick: its preemption model, and kernel
threads known to hold a CPU for long.

On a kernel without full preemption (``PREEMPT_NONE`` or ``PREEMPT_VOLUNTARY``) a task
running inside the kernel keeps its CPU until it reaches a preemption point, whatever the
priority of the SCHED_FIFO thread that waits for it. On this project's VM DAMON's kernel
thread (``kdamond.0``) did so for up to 0.5 ms about twice a second, and every late
wake-up of the real-time smoke test's tick and emulated drives but one was behind it
(docs/BENCHMARKS.md, "Fourth pass"). The daemon reports both facts with its real-time
set-up (:mod:`daemon.realtime`), so that an operator sees at start-up why a real-time job
may miss deadlines on this machine. Nothing here raises; nothing is for the tick.

The preemption model is read, first found wins, from ``/sys/kernel/realtime`` (PREEMPT_RT
kernels), debugfs's ``sched/preempt`` (a ``PREEMPT_DYNAMIC`` kernel's current model, shown
in parentheses; readable only where debugfs is mounted and allowed), the kernel's version
string (``uname -v``: ``PREEMPT_RT``, ``PREEMPT`` or ``PREEMPT_DYNAMIC``), for a dynamic
kernel the ``preempt=`` boot parameter, and the build configuration (``/proc/config.gz``
or ``/boot/config-<release>``).
"""

from __future__ import annotations

import gzip
import os
import re
from collections.abc import Iterable
from enum import Enum
from pathlib import Path
from typing import Final


class Preemption(Enum):
    """The kernel's preemption model, as far as it can be found out."""

    RT = "rt"
    """PREEMPT_RT: nearly everything in the kernel is preemptible."""
    FULL = "full"
    LAZY = "lazy"
    """PREEMPT_LAZY: full preemption for real-time tasks, lazy for the others."""
    VOLUNTARY = "voluntary"
    NONE = "none"
    UNKNOWN = "unknown"

    @property
    def preempts_kernel_for_realtime(self) -> bool:
        """Whether a waking SCHED_FIFO thread preempts a task running in the kernel."""
        return self in (Preemption.RT, Preemption.FULL, Preemption.LAZY)


LONG_RUNNING_KERNEL_THREADS: Final = ("kdamond",)
"""Name prefixes of kernel threads seen holding a CPU for hundreds of µs (DAMON's)."""

_ROOT: Final = Path("/")
_DYNAMIC_CHOICE: Final = re.compile(r"\((\w+)\)")
_BOOT_PREEMPT: Final = re.compile(r"(?:^|\s)preempt=(\w+)")
_CONFIG_MODELS: Final = (
    ("CONFIG_PREEMPT_RT=y", Preemption.RT),
    ("CONFIG_PREEMPT_LAZY=y", Preemption.LAZY),
    ("CONFIG_PREEMPT=y", Preemption.FULL),
    ("CONFIG_PREEMPT_VOLUNTARY=y", Preemption.VOLUNTARY),
    ("CONFIG_PREEMPT_NONE=y", Preemption.NONE),
)


def _read(path: Path) -> str | None:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError):
        return None


def _model(name: str) -> Preemption:
    try:
        return Preemption(name.strip().lower())
    except ValueError:
        return Preemption.UNKNOWN


def _config_model(root: Path, release: str) -> Preemption:
    """The preemption model the kernel was built with, from its configuration."""
    text: str | None = None
    try:
        with gzip.open(root / "proc/config.gz", "rt") as config:
            text = config.read()
    except (OSError, EOFError, UnicodeDecodeError):
        text = _read(root / "boot" / f"config-{release}")
    if text is None:
        return Preemption.UNKNOWN
    lines = set(text.splitlines())
    for line, model in _CONFIG_MODELS:
        if line in lines:
            return model
    return Preemption.UNKNOWN


def kernel_preemption(root: Path = _ROOT, version: str | None = None) -> Preemption:
    """The running kernel's preemption model (see the module docstring). ``root`` and
    ``version`` (``uname -v``) are for tests. Never raises."""
    if (_read(root / "sys/kernel/realtime") or "").strip() == "1":
        return Preemption.RT
    dynamic = _read(root / "sys/kernel/debug/sched/preempt")
    if dynamic is not None and (chosen := _DYNAMIC_CHOICE.search(dynamic)):
        return _model(chosen[1])
    uname = os.uname()
    words = set((version if version is not None else uname.version).split())
    if "PREEMPT_RT" in words:
        return Preemption.RT
    if "PREEMPT_DYNAMIC" in words:
        boot = _BOOT_PREEMPT.search(_read(root / "proc/cmdline") or "")
        if boot:
            return _model(boot[1])
        return _config_model(root, uname.release)
    if "PREEMPT" in words:
        return Preemption.FULL
    return _config_model(root, uname.release)


def kernel_threads_running(
    prefixes: Iterable[str] = LONG_RUNNING_KERNEL_THREADS, root: Path = _ROOT
) -> tuple[str, ...]:
    """The names of running kernel threads (children of ``kthreadd``) that start with one
    of ``prefixes``, sorted. Never raises."""
    wanted = tuple(prefixes)
    found: set[str] = set()
    try:
        entries = list((root / "proc").iterdir())
    except OSError:
        return ()
    for entry in entries:
        if not entry.name.isdigit():
            continue
        comm = (_read(entry / "comm") or "").strip()
        if not comm.startswith(wanted):
            continue
        status = _read(entry / "status") or ""
        if re.search(r"^PPid:\s+2$", status, re.MULTILINE):
            found.add(comm)
    return tuple(sorted(found))


def kernel_warning(preemption: Preemption, threads: tuple[str, ...]) -> str:
    """What an operator should know about this kernel for a real-time tick ("" if
    nothing)."""
    parts: list[str] = []
    if preemption is Preemption.UNKNOWN:
        parts.append("the kernel's preemption model could not be read")
    elif not preemption.preempts_kernel_for_realtime:
        parts.append(
            f"the kernel's preemption model is {preemption.value}: a task inside the kernel "
            "keeps its CPU until its next preemption point, whatever the tick's priority "
            "(boot with preempt=full, or use a PREEMPT_RT kernel)"
        )
    if threads:
        parts.append(
            f"kernel threads known to hold a CPU for hundreds of µs are running: "
            f"{', '.join(threads)} (DAMON; keep them off the tick's CPU or switch DAMON off)"
        )
    return "; ".join(parts)
