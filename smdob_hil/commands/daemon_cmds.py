"""``smdob daemon`` (the service) and its operators' commands: submit, status, jobs, stop, cancel.

``smdob daemon --site SITE.yaml`` runs :class:`daemon.service.Service` with a session
factory from :mod:`smdob_hil.embedded` (the bus, the emulator peer, co-scheduling): for a
site on python-can's ``virtual`` bus the emulator of the drives runs in this process; for
any other bus the drives (or ``smdob sim``) must already be on the bus. SIGTERM and SIGINT
stop it gracefully (exit 0).

The client commands talk to the daemon over its control socket: ``--socket PATH``, else
the ``control_socket.path`` of ``--site`` if it names one, else the default path of
:mod:`daemon.socket_path`, the same rule the daemon follows. They print readable text, or
the daemon's JSON answer with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import signal
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

from daemon import client
from daemon.socket_path import RULES_TEXT, resolve_socket_path
from smdob_hil.site import load_site


def _daemon(args: argparse.Namespace) -> int:
    from daemon.job_runner import DriveSession
    from daemon.logs import configure_logging
    from daemon.service import Service
    from smdob_hil import embedded

    configure_logging()
    site = load_site(args.site)

    @contextmanager
    def open_session() -> Iterator[DriveSession]:
        with embedded.session(site) as sess:
            yield sess.drives

    service = Service(site, open_session, socket_path=args.socket)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        service.signal(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return service.run()


def _socket(args: argparse.Namespace) -> Path:
    configured = load_site(args.site).control_socket.path if args.site is not None else None
    return resolve_socket_path(args.socket, configured)


def _print_json(payload: object) -> None:
    print(json.dumps(payload, indent=2, default=str))


def _when(epoch: object) -> str:
    if not isinstance(epoch, int | float):
        return "-"
    return time.strftime("%H:%M:%S", time.localtime(epoch))


def _job_line(job: Mapping[str, object]) -> str:
    result = job.get("result")
    res = result if isinstance(result, dict) else {}
    parts = [f"{job['id']}  {job['state']:<9}  {job['name']}  ({job['file']})"]
    if job.get("reason"):
        parts.append(f"    reason: {job['reason']}")
    details = []
    if res.get("recording"):
        details.append(f"recording {res['recording']}")
    e_rms = res.get("e_rms_job")
    if isinstance(e_rms, list):
        details.append("e_rms_job " + ", ".join(f"{1e3 * v:.3f}" for v in e_rms) + " mrad")
    if res.get("lateness_p99_us") is not None:
        details.append(f"lateness p99 {res['lateness_p99_us']:.0f} µs")
    if res.get("missed_deadlines") is not None:
        details.append(f"missed {res['missed_deadlines']}")
    if details:
        parts.append("    " + "; ".join(details))
    return "\n".join(parts)


def _submit(args: argparse.Namespace) -> int:
    answer = client.submit(_socket(args), args.job)
    if args.json:
        _print_json(answer)
        return 0
    job = answer["job"]
    assert isinstance(job, dict)
    print(f"queued {job['id']}: {job['name']} ({job['file']}, {job['duration_s']} s)")
    return 0


def _status(args: argparse.Namespace) -> int:
    answer = client.status(_socket(args))
    if args.json:
        _print_json(answer)
        return 0
    print(f"state: {answer['state']} ({answer['reason']})")
    current = answer.get("current_job")
    if isinstance(current, dict):
        progress = current.get("progress")
        pct = f"{100 * progress:.0f}%" if isinstance(progress, float) else "?"
        print(
            f"current job: {current['id']} {current['name']}, phase {current.get('phase')}, "
            f"{pct}, started {_when(current.get('started_epoch_s'))}"
        )
    else:
        print("current job: none")
    print(f"queued: {answer['queued']}, finished: {answer['finished']}")
    faults = answer.get("drive_faults")
    if isinstance(faults, list) and faults:
        print(f"drive faults ({len(faults)}):")
        for fault in faults:
            assert isinstance(fault, dict)
            code = f" {fault['code']}" if fault.get("code") else ""
            who = f"node {fault['node']} ({fault['name']})"
            print(f"  {who}: {fault['kind']}{code}: {fault['text']}")
    timing = answer.get("timing")
    if isinstance(timing, dict):
        last = timing.get("last_job")
        text = f"timing: {timing.get('missed_deadlines_total')} missed deadlines in total"
        if isinstance(last, dict):
            p99 = last.get("lateness_p99_us")
            p99_text = f"{p99:.0f} µs" if isinstance(p99, float) else "n/a"
            text += (
                f"; last job {last['id']}: missed {last.get('missed_deadlines')}, "
                f"feedback timeouts {last.get('feedback_timeouts')}, lateness p99 {p99_text}"
            )
        print(text)
    rt = answer.get("realtime")
    if isinstance(rt, dict):
        got = rt.get("obtained", {})
        errors = rt.get("errors", {})
        assert isinstance(got, dict)
        assert isinstance(errors, dict)
        line = (
            f"real time: {got.get('policy')} {got.get('priority')}, "
            f"cpus {got.get('cpu_affinity')}, memory locked {got.get('memory_locked')}"
        )
        if errors:
            line += " — " + "; ".join(f"{k}: {v}" for k, v in errors.items())
        print(line)
    last_job = answer.get("last_job")
    if isinstance(last_job, dict):
        print("last job: " + _job_line(last_job))
    return 0


def _jobs(args: argparse.Namespace) -> int:
    answer = client.jobs(_socket(args))
    if args.json:
        _print_json(answer)
        return 0
    running = answer.get("running")
    queued = answer.get("queued")
    history = answer.get("history")
    assert isinstance(queued, list)
    assert isinstance(history, list)
    print("running:" if running else "running: none")
    if isinstance(running, dict):
        print("  " + _job_line(running))
    print(f"queued ({len(queued)}):")
    for job in queued:
        print("  " + _job_line(job))
    print(f"history ({len(history)}):")
    for job in reversed(history):
        print("  " + _job_line(job))
    return 0


def _stop(args: argparse.Namespace) -> int:
    answer = client.stop(_socket(args), now=args.now)
    if args.json:
        _print_json(answer)
        return 0
    stopping = answer.get("stopping")
    cancelled = answer.get("cancelled")
    if isinstance(stopping, dict):
        how = (
            "torque off at once, drives quick-stopped"
            if args.now
            else "moving the arm to rest, then torque ramped down"
        )
        print(f"stopping {stopping['id']} {stopping['name']} ({how})")
    else:
        print("no job running")
    if isinstance(cancelled, list) and cancelled:
        print("cancelled: " + ", ".join(map(str, cancelled)))
    return 0


def _cancel(args: argparse.Namespace) -> int:
    answer = client.cancel(_socket(args), args.id)
    if args.json:
        _print_json(answer)
        return 0
    job = answer["job"]
    assert isinstance(job, dict)
    if job["state"] == "running":
        print(f"stopping {job['id']} {job['name']} (it was running)")
    else:
        print(f"{job['id']} {job['name']}: {job['state']}")
    return 0


DAEMON_DESCRIPTION = """\
Runs the control daemon (the systemd service): brings the site's drives up, keeps them
supervised between jobs, queues the jobs submitted over its control socket and runs them
one at a time. SIGTERM and SIGINT stop it gracefully (exit 0). With a site on python-can's
virtual bus, the emulated arm runs inside the daemon.

The control socket is --socket, else the site's control_socket.path, else the default
that the clients (submit, status, jobs, stop, cancel) use too:
  1. $SMDOB_SOCKET
  2. /run/smdob/control.sock, when /run/smdob exists (the systemd service's directory)
  3. $XDG_RUNTIME_DIR/smdob.sock
  4. /tmp/smdob-<uid>/smdob.sock
so that 'smdob status' finds a daemon started with the defaults from any directory."""

SOCKET_HELP = "the daemon's control socket (" + RULES_TEXT + ")"


def _client_parser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
    name: str,
    help_text: str,
    description: str,
) -> argparse.ArgumentParser:
    parser = sub.add_parser(
        name,
        help=help_text,
        description=description + "\n\nThe daemon's socket is found as 'smdob daemon --help' says.",
    )
    parser.add_argument("--socket", default=None, help=SOCKET_HELP)
    parser.add_argument(
        "--site",
        default=None,
        help="a site file whose control_socket.path to use (default: not used)",
    )
    parser.add_argument("--json", action="store_true", help="print the daemon's JSON answer")
    return parser


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``daemon``, ``submit``, ``status``, ``jobs``, ``stop`` and ``cancel``."""
    d = sub.add_parser(
        "daemon", help="run the control daemon (systemd service)", description=DAEMON_DESCRIPTION
    )
    d.add_argument("--site", default=None, help="site file (default: the embedded default site)")
    d.add_argument("--socket", default=None, help=SOCKET_HELP)
    d.set_defaults(func=_daemon)

    p = _client_parser(
        sub,
        "submit",
        "check a job file against the daemon's site and queue it",
        "Sends a job file to the daemon, which checks it against its site (limits, gains,\n"
        "the sampled loop's stability) and queues it, or says why it cannot.",
    )
    p.add_argument("job", metavar="JOB.yaml", help="the job file (see configs/jobs/)")
    p.set_defaults(func=_submit)
    _client_parser(
        sub,
        "status",
        "the daemon's state, current job and timing health",
        "Prints what the daemon is doing, its current job and queue, and its timing health.",
    ).set_defaults(func=_status)
    _client_parser(
        sub,
        "jobs",
        "the daemon's queue and job history with results",
        "Prints the running job, the queue and the history of finished jobs with results.",
    ).set_defaults(func=_jobs)
    p = _client_parser(
        sub,
        "stop",
        "stop the running job under control (or --now), cancel the queue",
        "Stops the running job and cancels the queued ones. A controlled stop: the job\n"
        "leaves its trajectory, the arm is moved back to rest (hanging) at a safe speed\n"
        "under control, then the torque is ramped down and the drives are disabled (their\n"
        "dynamic brakes stop the arm); the daemon enables them again once it is at rest.",
    )
    p.add_argument(
        "--now",
        action="store_true",
        help="remove the torque at once and quick-stop the drives, as on a fault (the "
        "motors' dynamic brake stops the arm; the daemon recovers the drives before the "
        "next job)",
    )
    p.set_defaults(func=_stop)
    p = _client_parser(
        sub,
        "cancel",
        "remove a queued job, or stop it if it runs",
        "Removes one queued job from the queue, or stops it if it is running.",
    )
    p.add_argument("id", help="job id, as smdob jobs shows it (j0001 ...)")
    p.set_defaults(func=_cancel)
