"""How long the emulated arm takes to come to rest after each stop, each kind of fault and a
job's normal end (issue 11's target: at rest, every link's true |q̇| < 0.05 rad/s, within
2 s of the release), from the moving and from the raised posture.

The cases and the measurement are ``tests/rest_harness`` (the daemon's master and tick
loop on the embedded site in lockstep, then the service's wait for rest, fault reset and
enable). Printed per case, over ``--repeats`` runs: the time from the release to the last
SYNC at which some link moved at 0.05 rad/s or more (median, max), the largest |q̇1|, |q̇2|
after the release, the wait for rest before the drives were enabled again (the drives' time, as
the daemon counts it), and the largest |q̇| of any link in the second after they were.

    .venv/bin/python bench/rest_after_stop.py [--repeats 3] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from fault_harness import rig
from rest_harness import make_cases, measure

from sim_bus.drive import DYNAMIC_BRAKE_NM_S_RAD


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per case (default 3)")
    parser.add_argument("--only", nargs="*", default=None, help="cases to run (default all)")
    parser.add_argument(
        "--raised-at-s",
        type=float,
        default=1.0,
        help="job time of the raised cases' stop or fault (default 1.0 s)",
    )
    parser.add_argument(
        "--brake-scale",
        type=float,
        default=1.0,
        help="a what-if: the dynamic brakes' b times this (default 1: the datasheets')",
    )
    parser.add_argument(
        "--brake-joints",
        type=int,
        nargs="*",
        default=[1, 2, 3],
        help="the joints whose b --brake-scale scales (default 1 2 3)",
    )
    args = parser.parse_args()
    cases = make_cases(args.raised_at_s)
    names = [n for n in args.only if n in cases] if args.only is not None else list(cases)
    print(
        f"load average at the start: {os.getloadavg()[0]:.1f}; brakes x{args.brake_scale} on "
        f"joints {args.brake_joints}; raised cases at {args.raised_at_s} s"
    )
    with tempfile.TemporaryDirectory() as tmp, rig("virtual", Path(tmp)) as arm:
        emulator = arm.sess.emulator
        assert emulator is not None
        for drive in emulator.drives:
            if drive.joint in args.brake_joints:
                b = DYNAMIC_BRAKE_NM_S_RAD[drive.joint]
                drive.brake_damping_nm_s_rad = b * args.brake_scale
        for name in names:
            runs = [measure(arm, cases[name]) for _ in range(args.repeats)]
            settle = [r.settle_s for r in runs]
            waits = [r.waited_s for r in runs if r.waited_s is not None]
            wait = f"{statistics.median(waits):.2f} s" if waits else "-"
            print(
                f"{name:>24}: at rest {statistics.median(settle):.2f} s after the release "
                f"(median; max {max(settle):.2f} s; |q̇1|, |q̇2| at most "
                f"{max(r.peak_arm_rad_s for r in runs):.3f} rad/s); "
                f"enabled after a wait of {wait} (median; "
                f"{len(runs) - len(waits)} timed out); then at most "
                f"{max(r.after_enable_rad_s for r in runs):.4f} rad/s",
                flush=True,
            )
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
