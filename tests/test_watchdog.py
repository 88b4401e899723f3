"""systemd notify behaviour of the service against a socket standing in for systemd.

READY=1 after bring-up, STATUS= lines with the state and the current job, WATCHDOG=1
pings driven by the loops' progress — and no pings while the tick thread is stalled on
purpose (idle, before a job's first tick, and in the middle of a job).

The stalls are checked by counting, not by timing windows: the supervisor pings at most
once per interval and only when the progress counter moved since its last ping (or
within the bounded grace of a blocking step), so once the tick thread is known to be held
(the hook notes the instant it blocks) at most two pings can still follow — one decided
just before that instant, one for the counter's last move — however late the machine
runs any thread. A daemon that went on pinging would send about ten in the second the
test watches. The notifier notes the instant of every ping it sends (``time.monotonic``),
so no ping is attributed to the wrong stretch by when the test happened to read it.
"""

from __future__ import annotations

import socket
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from service_harness import running_service, wait_for, write_job

from daemon import client
from daemon.config_job import JobConfig
from daemon.sdnotify import Notifier
from daemon.service import ServiceOptions
from smdob_hil import embedded

WATCHDOG_USEC = 200_000  # pings every 0.1 s


STALL_WATCHED_S = 1.0
"""How long a stall is watched for pings (ten ping intervals)."""
MAX_PINGS_AFTER_STALL = 2
"""Pings that may still follow the instant the tick thread is held (module docstring)."""


class StampedNotifier(Notifier):
    """The service's notifier, noting when it sent each ``WATCHDOG=1``."""

    def __init__(self, environ: dict[str, str]) -> None:
        super().__init__(environ)
        self.pings_s: list[float] = []
        """``time.monotonic()`` of every ping, taken as the supervisor sends it."""

    def watchdog(self) -> bool:
        self.pings_s.append(time.monotonic())
        return super().watchdog()

    def pings_after(self, t_s: float) -> int:
        """Pings sent after ``time.monotonic()`` was ``t_s``."""
        return sum(1 for p in list(self.pings_s) if p > t_s)


@pytest.fixture
def systemd() -> Iterator[tuple[socket.socket, StampedNotifier]]:
    directory = Path(tempfile.mkdtemp(prefix="smdob-nfy-"))
    path = directory / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    notifier = StampedNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": str(WATCHDOG_USEC)})
    try:
        yield sock, notifier
    finally:
        sock.close()
        path.unlink(missing_ok=True)
        directory.rmdir()


def collect(sock: socket.socket, seconds: float) -> list[str]:
    """Every assignment received within ``seconds``."""
    out: list[str] = []
    deadline = time.monotonic() + seconds
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return out
        sock.settimeout(left)
        try:
            data = sock.recv(4096)
        except TimeoutError:
            return out
        out.extend(data.decode().split("\n"))


def wait_message(sock: socket.socket, predicate: object, timeout_s: float = 20.0) -> list[str]:
    """Receive until an assignment satisfies ``predicate``; returns everything received."""
    assert callable(predicate)
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = collect(sock, 0.05)
        seen.extend(got)
        if any(predicate(line) for line in got):
            return seen
    raise AssertionError(f"no matching notification; got {seen[-20:]}")


def pings(lines: list[str]) -> int:
    return sum(1 for line in lines if line == "WATCHDOG=1")


def wait_pings_after(
    sock: socket.socket, notifier: StampedNotifier, t_s: float, n: int = 2, timeout_s: float = 20.0
) -> None:
    """Read the socket until ``n`` pings were sent after ``t_s`` (``time.monotonic()``)."""
    deadline = time.monotonic() + timeout_s
    while notifier.pings_after(t_s) < n:
        assert time.monotonic() < deadline, f"fewer than {n} pings within {timeout_s} s"
        collect(sock, 0.05)


def assert_pings_stop(
    sock: socket.socket,
    notifier: StampedNotifier,
    from_s: float,
    allowed: int = MAX_PINGS_AFTER_STALL,
) -> None:
    """No progress from ``from_s`` on: watch :data:`STALL_WATCHED_S` from then, reading the
    socket; at most ``allowed`` pings were sent after ``from_s``."""
    collect(sock, from_s + STALL_WATCHED_S - time.monotonic())
    after = [round(p - from_s, 3) for p in notifier.pings_s if p > from_s]
    assert len(after) <= allowed, f"pings {after} s after the progress stopped"


def test_ready_status_and_pings_stop_while_the_idle_loop_is_stalled(
    tmp_path: Path, systemd: tuple[socket.socket, StampedNotifier]
) -> None:
    sock, notifier = systemd
    gate = threading.Event()
    gate.set()
    held = threading.Event()
    held_s: list[float] = []

    def hook() -> None:
        if not gate.is_set():
            held_s.append(time.monotonic())
            held.set()
        gate.wait()

    with running_service(tmp_path, notifier=notifier, idle_hook=hook) as h:
        first = wait_message(sock, lambda line: line == "READY=1")
        ready_at = first.index("READY=1")
        assert any(line.startswith("STATUS=idle") for line in first[ready_at:])
        wait_pings_after(sock, notifier, time.monotonic())  # idle progress keeps them going
        gate.clear()  # stall the tick thread at its next idle iteration
        assert held.wait(20.0)
        progress_held = h.service.idle_progress
        assert_pings_stop(sock, notifier, held_s[0])
        assert h.service.idle_progress == progress_held  # the tick thread was held all along
        resumed_s = time.monotonic()
        gate.set()
        wait_pings_after(sock, notifier, resumed_s)  # resumed with the loop
        assert h.service.idle_progress > progress_held


def test_status_lines_name_the_running_job_and_stopping_is_sent(
    tmp_path: Path, systemd: tuple[socket.socket, StampedNotifier]
) -> None:
    sock, notifier = systemd
    job_file = write_job(tmp_path, "hold_short", 0.5)
    with running_service(tmp_path, notifier=notifier) as h:
        wait_message(sock, lambda line: line == "READY=1")
        job = client.submit(h.socket, job_file)["job"]
        assert isinstance(job, dict)
        seen = wait_message(sock, lambda line: line.startswith(f"STATUS=running {job['id']}"))
        during = seen + wait_message(
            sock, lambda line: line.startswith(f"STATUS=idle: last job {job['id']} completed")
        )
        assert pings(during) >= 1  # the job's ticks kept the pings going
        assert any("hold_short" in line for line in during if line.startswith("STATUS=running"))
        h.stop()
    assert "STOPPING=1" in collect(sock, 0.3)


def test_pings_stop_when_a_job_stalls_mid_run(
    tmp_path: Path, systemd: tuple[socket.socket, StampedNotifier]
) -> None:
    sock, notifier = systemd
    gate = threading.Event()
    gate.set()
    stall_now = threading.Event()
    held = threading.Event()
    held_s: list[float] = []

    def patch(sess: embedded.Session, job: JobConfig) -> None:
        proto = sess.drives.protocol
        original = proto.collect_feedback

        def collect_feedback(deadline_s: float) -> bool:
            if stall_now.is_set() and not held.is_set():
                held_s.append(time.monotonic())
                held.set()
                gate.wait()
            return original(deadline_s)

        proto.collect_feedback = collect_feedback  # type: ignore[method-assign]

    # long enough that it is still running when the test stalls it, however slow the
    # machine (the service's shutdown stops it at the end)
    job_file = write_job(tmp_path, "hold_long", 30.0)
    with running_service(tmp_path, notifier=notifier, run_hook=patch) as h:
        wait_message(sock, lambda line: line == "READY=1")
        client.submit(h.socket, job_file)

        def in_run() -> bool:
            current = client.status(h.socket)["current_job"]
            return isinstance(current, dict) and current.get("phase") == "run"

        wait_for(in_run, 30.0, "the run phase")
        wait_pings_after(sock, notifier, time.monotonic())  # ticks advance watchdog_tick
        gate.clear()
        stall_now.set()
        assert held.wait(20.0)
        loop = h.sessions[0].drives.loop
        ticks_held = loop.watchdog_tick
        assert_pings_stop(sock, notifier, held_s[0])
        assert loop.watchdog_tick == ticks_held  # the tick thread was held all along
        resumed_s = time.monotonic()
        gate.set()
        wait_pings_after(sock, notifier, resumed_s)
        assert loop.watchdog_tick > ticks_held


def test_the_grace_before_a_jobs_first_tick_is_bounded(
    tmp_path: Path, systemd: tuple[socket.socket, StampedNotifier]
) -> None:
    """A job that blocks before its first tick: pings go on for the grace (0.3 s) at most,
    counted from before the block began; after it at most one more, decided within it."""
    sock, notifier = systemd
    gate = threading.Event()
    blocked = threading.Event()
    blocked_s: list[float] = []

    def hang(sess: embedded.Session, job: JobConfig) -> None:
        blocked_s.append(time.monotonic())
        blocked.set()
        gate.wait(60.0)

    grace_s = 0.3
    options = ServiceOptions(apply_realtime=False, blocking_grace_s=grace_s)
    job_file = write_job(tmp_path, "hold_short", 0.3)
    with running_service(tmp_path, notifier=notifier, options=options, run_hook=hang) as h:
        wait_message(sock, lambda line: line == "READY=1")
        client.submit(h.socket, job_file)
        assert blocked.wait(20.0)
        # the grace began before the hook ran: it is over by then
        assert_pings_stop(sock, notifier, blocked_s[0] + grace_s, allowed=1)
        resumed_s = time.monotonic()
        gate.set()
        wait_pings_after(sock, notifier, resumed_s)
        h.wait_job_done("j0001")
