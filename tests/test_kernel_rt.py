"""The kernel facts the real-time report gives (daemon.kernel_rt), on a fake root.

Each source of the preemption model is checked on its own, in the order the module reads
them; kernel threads are told from user processes of the same name by their parent.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import pytest

from daemon.kernel_rt import (
    Preemption,
    kernel_preemption,
    kernel_threads_running,
    kernel_warning,
)
from daemon.realtime import RealtimeReport

DYNAMIC = "#1 SMP PREEMPT_DYNAMIC Thu Dec 17 00:00:00 UTC 2026"


def _put(root: Path, relative: str, text: str) -> None:
    path = root / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _config(root: Path, *lines: str) -> None:
    (root / "proc").mkdir(parents=True, exist_ok=True)
    with gzip.open(root / "proc/config.gz", "wt") as config:
        config.write("\n".join(("CONFIG_SMP=y", *lines)) + "\n")


def test_a_preempt_rt_kernel_says_so_in_sysfs(tmp_path: Path) -> None:
    _put(tmp_path, "sys/kernel/realtime", "1\n")
    assert kernel_preemption(tmp_path, version="#1 SMP") is Preemption.RT


def test_debugfs_names_a_dynamic_kernels_current_model(tmp_path: Path) -> None:
    _put(tmp_path, "sys/kernel/debug/sched/preempt", "none voluntary (full) lazy\n")
    _config(tmp_path, "CONFIG_PREEMPT_NONE=y")
    assert kernel_preemption(tmp_path, version=DYNAMIC) is Preemption.FULL


def test_a_boot_parameter_overrides_a_dynamic_kernels_build_default(tmp_path: Path) -> None:
    _put(tmp_path, "proc/cmdline", "console=ttyS0 preempt=full quiet\n")
    _config(tmp_path, "CONFIG_PREEMPT_NONE=y")
    assert kernel_preemption(tmp_path, version=DYNAMIC) is Preemption.FULL


def test_without_a_boot_parameter_a_dynamic_kernel_runs_its_build_default(
    tmp_path: Path,
) -> None:
    _put(tmp_path, "proc/cmdline", "console=ttyS0 quiet\n")
    _config(tmp_path, "CONFIG_PREEMPT_BUILD=y", "CONFIG_PREEMPT_NONE=y", "CONFIG_PREEMPT_DYNAMIC=y")
    assert kernel_preemption(tmp_path, version=DYNAMIC) is Preemption.NONE


@pytest.mark.parametrize(
    ("version", "expected"),
    [
        ("#1 SMP PREEMPT_RT Thu Dec 17", Preemption.RT),
        ("#1 SMP PREEMPT Thu Dec 17", Preemption.FULL),
        ("#1 SMP Thu Dec 17", Preemption.UNKNOWN),
    ],
)
def test_the_version_string_names_static_models(
    tmp_path: Path, version: str, expected: Preemption
) -> None:
    assert kernel_preemption(tmp_path, version=version) is expected


def test_a_kernel_thread_is_told_from_a_user_process_of_its_name(tmp_path: Path) -> None:
    _put(tmp_path, "proc/344/comm", "kdamond.0\n")
    _put(tmp_path, "proc/344/status", "Name:\tkdamond.0\nPPid:\t2\n")
    _put(tmp_path, "proc/900/comm", "kdamond.1\n")
    _put(tmp_path, "proc/900/status", "Name:\tkdamond.1\nPPid:\t1\n")  # a user process
    _put(tmp_path, "proc/12/comm", "kworker/0:0\n")
    _put(tmp_path, "proc/12/status", "Name:\tkworker/0:0\nPPid:\t2\n")
    assert kernel_threads_running(root=tmp_path) == ("kdamond.0",)


def test_the_warning_names_what_an_operator_can_change() -> None:
    assert kernel_warning(Preemption.FULL, ()) == ""
    assert kernel_warning(Preemption.RT, ()) == ""
    none = kernel_warning(Preemption.NONE, ())
    assert "preemption model is none" in none
    assert "preempt=full" in none
    threads = kernel_warning(Preemption.FULL, ("kdamond.0",))
    assert "kdamond.0" in threads
    assert "preemption" not in threads


def test_the_real_time_report_carries_the_kernel_facts() -> None:
    report = RealtimeReport(
        requested_priority=80, requested_cpus=(1,), requested_lock_memory=True, freeze_gc=True
    )
    report.kernel_preemption = Preemption.VOLUNTARY
    report.kernel_threads = ("kdamond.0",)
    kernel = report.as_dict()["kernel"]
    assert isinstance(kernel, dict)
    assert kernel["preemption"] == "voluntary"
    assert kernel["long_running_threads"] == ["kdamond.0"]
    assert "kdamond.0" in kernel["warning"]
    assert report.metadata()["kernel_preemption"] == "voluntary"
    assert "kernel preemption voluntary" in report.summary()
