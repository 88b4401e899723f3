"""A job's recording survives a SIGKILL of the daemon, in lockstep and in real time.

``smdob daemon`` runs as a subprocess; once its job is well under way it is killed
outright. The recording's writer process, orphaned, must then drain every tick the daemon
had committed and close the file with status FAULTED; the daemon's resource tracker
(which shares the daemon's stderr) must find no leaked shared memory or semaphore, and
the writer must not fail. On the virtual bus the emulator runs inside the daemon
(lockstep); on vcan0 (``tools/run-vcan-suite``, under user-mode-linux on this project's
CI) the emulator is ``smdob sim`` in another process and both run on the wall clock.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from service_harness import wait_for, write_job

from daemon import client
from daemon.config import CONFIGS_DIR
from daemon.recording_layout import RecordingStatus
from daemon.recording_reader import Recording, read_recording
from smdob_hil.commands.sim import READY_LINE

REPOSITORY_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def short_dir() -> Iterator[Path]:
    directory = Path(tempfile.mkdtemp(prefix="smdob-kill-"))  # AF_UNIX paths are short
    try:
        yield directory
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPOSITORY_ROOT))


def _kill_while_ticking(
    cwd: Path, sock: Path, job: Path, site: Path | None, *, phase: str | None, after_s: float
) -> tuple[subprocess.Popen[str], str]:
    """Start the daemon, submit ``job``, SIGKILL the daemon ``after_s`` into the job's
    ``phase`` (None: from its first tick, in whatever phase); return the process and
    everything it and its children wrote on stderr. A job that ends before fails the test
    with its reason."""
    command = [sys.executable, "-m", "smdob_hil.cli", "daemon", "--socket", str(sock)]
    if site is not None:
        command += ["--site", str(site)]
    proc = subprocess.Popen(
        command,
        cwd=cwd,
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _until_in_job(proc, sock, job, phase=phase, after_s=after_s)
    except BaseException as exc:  # the daemon's own words make the failure readable
        proc.kill()
        _, stderr = proc.communicate(timeout=120)
        raise AssertionError(f"{exc}\n--- the daemon's stderr (end) ---\n{stderr[-6000:]}") from exc
    proc.kill()
    _, stderr = proc.communicate(timeout=120)  # EOF once the writer and helpers are gone
    return proc, stderr


def _until_in_job(
    proc: subprocess.Popen[str], sock: Path, job: Path, *, phase: str | None, after_s: float
) -> None:
    """Wait for the daemon's bring-up, submit ``job`` and wait until it is ``after_s`` into
    its ``phase`` (None: into its ticks, from the first)."""
    wait_for(sock.exists, 300.0, "the control socket")
    deadline = time.monotonic() + 300.0  # user-mode-linux under load is slow
    while (status := client.status(sock))["state"] != "idle":
        assert time.monotonic() < deadline, f"no bring-up: {status['state']}: {status['reason']}"
        time.sleep(0.05)
    client.submit(sock, job)
    ticking_since: list[float] = []

    def ticked_long_enough() -> bool:
        assert proc.poll() is None, f"the daemon exited with status {proc.returncode}"
        current = client.status(sock)["current_job"]
        now = current.get("phase") if isinstance(current, dict) else None
        tick = current.get("tick") if isinstance(current, dict) else None
        started = phase is None and isinstance(tick, int) and tick > 0
        if now is not None and (started or now == phase or ticking_since):
            ticking_since[:] = ticking_since or [time.monotonic()]
            return time.monotonic() - ticking_since[0] >= after_s
        history = client.jobs(sock)["history"]
        assert not history, f"the job ended before the kill: {history}"
        return False

    wait_for(ticked_long_enough, 300.0, f"{after_s} s into the job's {phase or 'ticks'}")


def _closed_recording(results: Path) -> Recording:
    deadline = time.monotonic() + 60
    while True:
        files = sorted(results.glob("*.mcap"))
        out = read_recording(files[-1]) if files else None
        if out is not None and not out.truncated:
            assert len(files) == 1, files
            return out
        assert time.monotonic() < deadline, "the orphaned writer did not close the file"
        time.sleep(0.05)


def _last_ticks(out: Recording, n: int = 8) -> str:
    ticks = out.ticks
    rows = [
        f"t={ticks['t_s'][i]:.4f} q={ticks['q'][i]} qd={ticks['qd'][i]} u={ticks['u'][i]} "
        f"sw={ticks['statusword'][i]}"
        for i in range(max(0, ticks["t_s"].size - n), ticks["t_s"].size)
    ]
    return "\n".join([*rows, *(e.message for e in out.events)])


def _check(out: Recording, stderr: str, min_ticks: int) -> None:
    assert out.status is RecordingStatus.FAULTED, out.reason
    assert "daemon process died" in out.reason, _last_ticks(out)
    assert out.summary is not None
    n = out.ticks["t_s"].size
    assert n >= min_ticks  # spin-up and part of the job
    assert out.summary["ticks"] == n  # every committed tick is in the file
    assert out.summary["dropped_ticks"] == 0
    assert np.all(np.diff(out.ticks["t_s"]) > 0.0)
    for bad in ("leaked", "Traceback", "BrokenPipeError", "BufferError"):
        assert bad not in stderr, stderr[-4000:]


def test_sigkill_of_the_lockstep_daemon_leaves_a_closed_faulted_recording(
    tmp_path: Path, short_dir: Path
) -> None:
    job = write_job(tmp_path, "hold_long", 4.0)
    _, stderr = _kill_while_ticking(
        tmp_path, short_dir / "ctl.sock", job, None, phase="run", after_s=0.5
    )
    out = _closed_recording(tmp_path / "results")
    _check(out, stderr, min_ticks=1000)  # 0.5 s of spin-up and 0.5 s of the job at 1 kHz
    np.testing.assert_array_equal(out.ticks["tick"], np.arange(out.ticks["tick"].size))


def _vcan0_site(tmp_path: Path) -> Path:
    """site-vcan0.yaml with its results and socket in the test's directories and a
    tolerant overrun budget and heartbeat timeouts: user-mode-linux is too slow for the
    shipped real-time budget (a drive's heartbeat was seen 251 ms apart there, beyond the
    master's 250 ms), and this test is about the recording, not the timing."""
    text = (CONFIGS_DIR / "site-vcan0.yaml").read_text()
    replacements = {
        "results_dir: /var/lib/smdob/results": f"results_dir: {tmp_path / 'results'}",
        "  path: /run/smdob/control.sock\n  group: smdob\n": f"  path: {tmp_path}/unused.sock\n",
        "  max_consecutive_misses: 3": "  max_consecutive_misses: 100000",
        "  max_misses_per_s: 20": "  max_misses_per_s: 100000",
        "  max_feedback_timeouts: 3": "  max_feedback_timeouts: 100000",
        "  rpdo_timeout_ms: 20": "  rpdo_timeout_ms: 2000",
        "  heartbeat_consumer_timeout_ms: 150": "  heartbeat_consumer_timeout_ms: 3000",
        "  drive_heartbeat_ms: 100": (
            "  drive_heartbeat_ms: 100\n  drive_heartbeat_timeout_ms: 3000"
        ),
        "  sched_fifo_priority: 80 ": "  sched_fifo_priority: 0 ",
        "  cpu_affinity: [1]": "  cpu_affinity: []",
        "  lock_memory: true": "  lock_memory: false",
    }
    for old, new in replacements.items():
        assert old in text, old
        text = text.replace(old, new)
    site = tmp_path / "site-vcan0-kill.yaml"
    site.write_text(text)
    return site


@pytest.mark.socketcan
def test_sigkill_of_the_realtime_daemon_on_vcan0_leaves_a_closed_faulted_recording(
    tmp_path: Path, short_dir: Path
) -> None:
    site = _vcan0_site(tmp_path)
    sim = subprocess.Popen(
        [sys.executable, "-m", "smdob_hil.cli", "sim", "--site", str(site)],
        stdout=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        assert sim.stdout is not None
        for line in sim.stdout:
            if line.strip() == READY_LINE:
                break
        else:
            pytest.fail("smdob sim ended before it was ready")
        # Soft gains (a fifth of the paper's): under user-mode-linux the emulator answers
        # only about one SYNC in five (measured: 37-41 TPDOs per drive against 190 SYNCs in
        # 0.25 s), so the controller runs mostly on extrapolated positions, which this
        # site's budget tolerates. With that much delay the paper's gains drove the hanging
        # arm into a growing oscillation, and drive 2's overspeed fault (EMCY 0x8400) ended
        # the job before the kill in 2 of 3 runs; at a fifth of them the hold stays calm.
        job = write_job(tmp_path, "hold_long", 6.0, controller="{k0: [2, 2], k1: [0.004, 0.012]}")
        # From the first tick on, not from the run phase: under user-mode-linux on this
        # project's VM the emulator's heartbeat sometimes did not arrive for the drives'
        # 3 s timeout (or the held arm drifted out of its limits) before the run phase, in
        # 2 of 8 runs on main before this session and 2 of 14 after it; the recording's
        # survival does not depend on the phase (the report: killed 1.5 s in).
        _, stderr = _kill_while_ticking(
            tmp_path, short_dir / "ctl.sock", job, site, phase=None, after_s=1.0
        )
    finally:
        sim.send_signal(signal.SIGINT)
        sim.communicate(timeout=30)
    out = _closed_recording(tmp_path / "results")
    # Under user-mode-linux a real-time tick takes milliseconds: most periods are skipped
    # and counted, so a second holds far fewer than 1000 ticks.
    _check(out, stderr, min_ticks=20)
    ticks = out.timing["tick"]
    assert np.all(np.diff(ticks) >= 1)  # real time: missed periods are skipped, never repeated
