"""The velocity filter across missing samples: only measured positions are differenced."""

from __future__ import annotations

import math

import pytest

from smdob.velocity_filter import VelocityFilter

CUTOFF = 200.0
PERIOD = 0.001


def test_missing_sample_holds_the_estimate_and_ignores_the_position() -> None:
    flt = VelocityFilter(CUTOFF, PERIOD)
    flt.reset(0.0, 0.0, 1.0, -2.0)
    flt.update(123.0, 0.0005, PERIOD, fresh1=False, fresh2=True)
    assert flt.v1 == 1.0  # held: the (absurd) position of joint 1 was not used
    assert flt.measured_age_s(0) == pytest.approx(PERIOD)
    assert flt.measured_age_s(1) == 0.0
    assert flt.v2 != -2.0  # joint 2 was measured and differenced as usual


def test_gap_equals_one_update_over_the_whole_interval() -> None:
    """Three missing ticks then a sample: the same as one update over 4 periods."""
    gap = VelocityFilter(CUTOFF, PERIOD)
    one = VelocityFilter(CUTOFF, PERIOD)
    for flt in (gap, one):
        flt.reset(0.1, 0.2, 0.5, 0.5)
    for _ in range(3):
        gap.update(9.9, 9.9, PERIOD, False, False)
    gap.update(0.103, 0.199, PERIOD)
    one.update(0.103, 0.199, 4 * PERIOD)
    assert gap.v1 == pytest.approx(one.v1, rel=1e-12)
    assert gap.v2 == pytest.approx(one.v2, rel=1e-12)
    a = 1.0 - math.exp(-CUTOFF * 4 * PERIOD)
    assert gap.v1 == pytest.approx(0.5 + a * (0.003 / (4 * PERIOD) - 0.5), rel=1e-12)


def _accelerating_gap(extrapolate_into_filter: bool) -> tuple[float, float]:
    """Constant acceleration; 40 samples missing; the caller extrapolates q with the held
    velocity. Returns (estimate at the first sample after the gap, true velocity then)."""
    accel = 50.0  # rad/s², a step transient of joint 2
    flt = VelocityFilter(CUTOFF, PERIOD)
    flt.reset(0.0, 0.0)
    for k in range(1, 101):  # converge on the ramp first
        t = k * PERIOD
        flt.update(0.5 * accel * t * t, 0.0, PERIOD)
    q = 0.5 * accel * (100 * PERIOD) ** 2
    for _missing in range(40):
        q += flt.v1 * PERIOD
        if extrapolate_into_filter:
            flt.update(q, 0.0, PERIOD)  # the old way: the extrapolation is differenced
        else:
            flt.update(q, 0.0, PERIOD, fresh1=False)
    t = 141 * PERIOD
    flt.update(0.5 * accel * t * t, 0.0, PERIOD)
    return flt.v1, accel * t


def test_extrapolation_error_does_not_become_a_velocity_spike() -> None:
    estimate, truth = _accelerating_gap(extrapolate_into_filter=False)
    # the estimate after the gap lies below the true velocity (the mean over the gap is
    # lower, and the filter lags): no overshoot
    assert 0.0 < estimate <= truth
    spiked, _ = _accelerating_gap(extrapolate_into_filter=True)
    # differencing the extrapolation instead overshoots the truth (what the gap handling
    # exists to prevent): the test would catch a regression to it
    assert spiked > 1.5 * truth
