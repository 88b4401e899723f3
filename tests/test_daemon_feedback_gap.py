"""A feedback gap mid-step: no TPDO reaches the master for 8 ticks (40 ms), then they do.

What the 1 kHz benchmark against an emulator in another process met on a shared VM,
made deterministic: lockstep, the drives keep sampling and applying the commands (the arm
moves on under them), but every TPDO1 of the gap is dropped on the way to the master. The
master counts the gap as feedback timeouts (within the budget) and extrapolates the
positions for the controller; the velocity filter holds and then differences the first
sample after the gap against the last one before it, over the whole gap. The job
completes, and the velocity estimate after the gap stays within the arm's true velocity:
no spike from an extrapolation error (which, with the extrapolation differenced as if it
had been measured, reached 39 rad/s here and faulted the velocity limit).

On the virtual bus and on vcan0 (under user-mode-linux in CI), both in lockstep.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from fault_harness import FaultAt, make_site, rig, run

from daemon.config import SiteConfig
from daemon.config_job import JobConfig, parse_job
from daemon.tick_loop import JobStatus
from drivers.cia402.objects import cob_tpdo1
from sim_bus.faults import Direction, DropFrames, FaultSpec, Window

RATE_HZ = 200.0
SPIN_UP_S = 0.1
GAP_TICKS = 8
"""40 ms at 200 Hz: long enough for the arm to move well away from the extrapolation."""
GAP_AT_JOB_S = 0.01
"""Early in the step's transient, where the arm accelerates hardest."""


def _step(site: SiteConfig) -> JobConfig:
    """A 0.3 rad step of both joints from the hanging posture (peak speeds of ~10 rad/s)."""
    return parse_job(
        {
            "name": "gap_step",
            "duration_s": 0.3,
            "trajectory": {"kind": "step", "q0": ["-pi/2", 0], "q_target": ["-pi/2 + 0.3", 0.3]},
            "controller": {"k0": [10, 10], "k1": [0.02, 0.06]},
            "observer": {"kind": "none"},
        },
        "<feedback gap test>",
        site,
    )


@pytest.mark.parametrize(
    "bus",
    [
        pytest.param("virtual", id="virtual"),
        pytest.param("socketcan", id="vcan0", marks=pytest.mark.socketcan),
    ],
)
def test_feedback_gap_mid_step_is_counted_and_makes_no_velocity_spike(
    bus: str, tmp_path: Path
) -> None:
    site = make_site(bus, rate_hz=RATE_HZ)
    site = dataclasses.replace(
        site,
        overrun=dataclasses.replace(site.overrun, max_feedback_timeouts=GAP_TICKS + 2),
    )
    first = round((SPIN_UP_S + GAP_AT_JOB_S) * RATE_HZ)
    period = 1.0 / RATE_HZ

    def drop_all_of(node: int) -> Callable[[float], FaultSpec]:
        def spec(t_s: float) -> FaultSpec:
            window = Window(t_s, t_s + GAP_TICKS * period)
            return DropFrames(cob_tpdo1(node), window, direction=Direction.TX)

        return spec

    faults: list[FaultAt] = [(first, drop_all_of(node)) for node in (1, 2, 3)]
    with rig(bus, tmp_path, site) as arm:
        result = run(arm, _step(site), faults, spin_up_s=SPIN_UP_S)
        errors = arm.control.errors()
    out = result.outcome
    assert out.status is JobStatus.COMPLETED, out
    assert errors == []
    assert out.feedback_timeouts == GAP_TICKS
    # the arm moved during the gap: the first sample after it is far from the last before
    q = result.recording.ticks["q"]
    ticks = result.recording.ticks["tick"]
    before = int(np.searchsorted(ticks, first)) - 1
    after = before + GAP_TICKS + 1
    assert ticks[after] == first + GAP_TICKS
    assert abs(q[after, 1] - q[before, 1]) > 0.05
    # the estimate never exceeded the arm's true speed by more than the filter's ripple
    qd_est = np.abs(result.recording.ticks["qd"])
    qd_true = np.abs(np.array([r.qd_rad_s[:2] for r in result.log]))
    for joint in (0, 1):
        peak_true = float(qd_true[:, joint].max())
        assert peak_true > 0.5  # the step moved the joint
        assert float(qd_est[:, joint].max()) <= 1.15 * peak_true + 0.05, joint
