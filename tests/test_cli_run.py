"""``smdob run``: a short job on the embedded default site, exit codes, errors, SIGINT."""

from __future__ import annotations

import dataclasses
import io
import os
import signal
import threading
from pathlib import Path

import pytest

from daemon import job_runner
from daemon.config import DEFAULT_SITE_PATH, default_site
from daemon.job_runner import DriveSession
from daemon.recording_layout import RecordingStatus
from daemon.recording_reader import read_recording
from daemon.tick_loop import Phase
from hilcore.errors import BusError
from smdob_hil import embedded
from smdob_hil.cli import main
from smdob_hil.progress import JobProgress, progress_line
from smdob_hil.summary import summarize

STEP_JOB = """\
name: {name}
duration_s: {duration_s}
trajectory:
  kind: step
  q0: ["-pi/2", 0]
  q_target: ["-pi/2 + 1", 1]
observer:
  kind: smdob
  gains: adaptive
"""

CONTOUR_JOB = """\
name: {name}
duration_s: {duration_s}
trajectory:
  kind: contour
  x0_m: 0.08
  y0_m: -0.08
  ell_m: 0.05
  theta_rate_rad_s: -1.278
  theta0_rad: "3*pi/2"
  elbow: q2_positive
observer:
  kind: chen
  kc: 0.10
"""


def write_job(
    directory: Path, name: str = "short_step", duration_s: float = 0.3, template: str = STEP_JOB
) -> Path:
    """A job file ``directory/<name>.yaml`` from ``template``."""
    path = directory / f"{name}.yaml"
    path.write_text(template.format(name=name, duration_s=duration_s))
    return path


def only_recording(directory: Path) -> Path:
    """The one ``.mcap`` file in ``directory``."""
    files = sorted(directory.glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]


def test_run_completes_and_writes_a_readable_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    job = write_job(tmp_path)
    out = tmp_path / "results"
    assert main(["run", str(job), "--out", str(out)]) == 0
    path = only_recording(out)
    text = capsys.readouterr().out
    assert f"recording: {path}" in text
    assert "short_step (step): completed" in text
    rec = read_recording(path)
    assert rec.status is RecordingStatus.COMPLETED
    assert not rec.truncated
    t_s = rec.ticks["t_s"]
    # 0.5 s spin-up + 0.3 s job + ramp-down, one tick per millisecond.
    assert t_s[0] == pytest.approx(-0.5)
    assert t_s[-1] > 0.3
    assert rec.metadata["job"]["name"] == "short_step"


def test_run_faulted_exits_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A site copy whose emulator faults drive 2 during the job: exit 3, recording says why."""
    site = tmp_path / "site.yaml"
    site.write_text(
        DEFAULT_SITE_PATH.read_text()
        + "emulator:\n  faults:\n    - {kind: drive_fault, node: 2, at_s: 0.65}\n"
    )
    job = write_job(tmp_path)
    out = tmp_path / "results"
    assert main(["run", str(job), "--site", str(site), "--out", str(out)]) == 3
    rec = read_recording(only_recording(out))
    assert rec.status is RecordingStatus.FAULTED
    assert "node 2" in rec.reason
    text = capsys.readouterr().out
    assert "faulted" in text
    assert "fault: node 2" in text


def test_bad_job_file_is_one_line_naming_file_and_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    job = tmp_path / "bad.yaml"
    job.write_text(STEP_JOB.format(name="bad", duration_s='"soon"'))
    assert main(["run", str(job), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(job) in err
    assert "duration_s" in err
    assert "soon" in err
    assert not (tmp_path / "r").exists()


def test_bad_site_file_is_one_line_naming_file_and_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    site = tmp_path / "site.yaml"
    site.write_text(DEFAULT_SITE_PATH.read_text().replace("rate_hz: 1000", "rate_hz: 0"))
    job = write_job(tmp_path)
    assert main(["run", str(job), "--site", str(site)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(site) in err
    assert "tick.rate_hz" in err


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("interface: virtual", "interface: virtul", "bus.interface"),
        ("channel: smdob", "chanel: smdob", "bus.chanel"),
        (
            "  clock: lockstep\n",
            "  clock: lockstep\n  actuation_delay: 1\n",
            "tick.actuation_delay",
        ),
        (
            "results_dir: results",
            "results_dir: results\nemulator: {timing: lockstpe}",
            "emulator.timing",
        ),
    ],
    ids=["interface", "key", "unknown", "emulator"],
)
def test_bad_site_key_is_named_with_the_closest_right_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str, key: str
) -> None:
    site = tmp_path / "site.yaml"
    text = DEFAULT_SITE_PATH.read_text()
    assert old in text
    site.write_text(text.replace(old, new, 1))
    assert main(["run", str(write_job(tmp_path)), "--site", str(site)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"{site}: {key} = " in err
    assert "did you mean" in err


def test_bus_open_failure_names_the_site_file_and_the_bus_keys() -> None:
    base = default_site()
    bus = dataclasses.replace(base.bus, interface="socketcan", channel="smdob-no-such-can")
    site = dataclasses.replace(base, bus=bus, file="lab-site.yaml")
    with pytest.raises(BusError) as info, embedded.session(site):
        pass
    text = str(info.value)
    assert text.startswith(
        "lab-site.yaml: bus.interface = 'socketcan', bus.channel = 'smdob-no-such-can': "
        "cannot open the bus ("
    )


def test_sigint_stops_with_a_ramp_and_a_complete_recording(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGINT once the job runs: exit 1, recording complete with status stopped, cut short."""
    real_run_job = job_runner.run_job

    def run_job_then_interrupt(sess: DriveSession, *args: object, **kw: object) -> object:
        def interrupt() -> None:
            while sess.loop.phase is not Phase.RUN:
                threading.Event().wait(0.001)
            os.kill(os.getpid(), signal.SIGINT)

        threading.Thread(target=interrupt, daemon=True).start()
        return real_run_job(sess, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(job_runner, "run_job", run_job_then_interrupt)
    job = write_job(tmp_path, duration_s=20.0)
    out = tmp_path / "results"
    # what the process had before: Python's default, or SIG_IGN when a shell started the
    # test run in the background (`smdob run` installs its own handler either way)
    handler_before = signal.getsignal(signal.SIGINT)
    assert main(["run", str(job), "--out", str(out)]) == 1
    rec = read_recording(only_recording(out))
    assert rec.status is RecordingStatus.STOPPED
    assert not rec.truncated
    t_s = rec.ticks["t_s"]
    assert 0.0 <= t_s[-1] < 19.0
    # The torque was ramped to zero, not cut: the last commands shrink to (near) zero.
    u = rec.ticks["u"]
    assert abs(u[-1]).max() < 0.1 * abs(u[-21]).max() + 1e-9
    # The summary's job part ends where the ramp-down began (20 ticks before the end).
    job_part = (t_s >= 0.0) & (t_s <= t_s[-1] - 0.020 + 1e-9)
    assert summarize(rec)["job_ticks"] == int(job_part.sum())
    assert signal.getsignal(signal.SIGINT) is handler_before  # put back as it was


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


class _Source:
    def __init__(self) -> None:
        self.phase = Phase.SPIN_UP
        self.progress = 0.0


def test_progress_is_drawn_on_a_terminal_only() -> None:
    source = _Source()
    terminal = _Terminal()
    with JobProgress(source, "job", terminal, refresh_s=0.001):
        source.phase = Phase.RUN
        source.progress = 0.5
        for _ in range(10_000):
            if " 50 %  run" in terminal.getvalue():
                break
            threading.Event().wait(0.001)
        else:
            pytest.fail(f"no progress line drawn: {terminal.getvalue()!r}")
    assert terminal.getvalue().endswith("\r")  # the line is cleared at the end
    assert progress_line("j", Phase.RUN, 0.5, 1.0).startswith("j [" + "#" * 15 + "." * 15 + "]")
    pipe = io.StringIO()
    with JobProgress(source, "job", pipe, refresh_s=0.001) as progress:
        assert progress.enabled is False
    assert pipe.getvalue() == ""
