"""Configuration of the emulated arm: the ``emulator:`` section of a site file.

Example (every key optional)::

    emulator:
      timing: lockstep          # or realtime
      period_s: 0.001           # plant step per SYNC in lockstep (0x1006 overrides it)
      bitrate_bps: 1000000      # default: the site bus's bit rate
      stuffing: worst           # worst | nominal | exact (bit stuffing charged per frame)
      processing_delay_s: 5.0e-5  # real time: SYNC/request to answer ready in the drive
      stale_tpdo_periods: 2.0   # real time: drop a TPDO handed on later than this after its SYNC
      max_substep_s: 2.5e-4     # largest RK4 substep of the plant
      seed: 0                   # random source of rate-limited faults
      initial_state:
        q_rad: [-1.5707963, 0.0, 0.0]
        qd_rad_s: [0.0, 0.0, 62.83185]
      identity: {vendor_id: 0xDB0, product_code: 0x402001, revision: 0x10000,
                 serial_base: 0x5D0B0000}
      faults:
        - {kind: drop_frames, cob_id: 0x201, start_s: 0.5, count: 30}
        - {kind: stall_emulator, at_s: 2.0, duration_s: 0.04}   # timing: realtime only

Fault kinds and their keys: :func:`sim_bus.faults.fault_from_section`.

The drives themselves are the site's ``drives`` (:class:`drivers.config.DriveConfig`).
Parsing is done once at start-up, never in the tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from drivers.config import DEFAULT_DRIVES, DriveConfig
from sim_bus.bus_timing import StuffingModel
from sim_bus.faults import FaultKind, FaultSpec, StallEmulator, faults_from_list
from smdob.params import SPIN_SPEED_RAD_S
from smdob.schema import Section


class TimingMode(Enum):
    """How the emulator's clock runs."""

    LOCKSTEP = "lockstep"
    """One communication cycle of simulated time per SYNC: deterministic, as fast as the
    master goes; heartbeats and watchdogs count simulated time."""
    REALTIME = "realtime"
    """The plant follows the wall clock whatever the master does; answers are delayed by
    their wire time and leave in CAN-id priority order."""


@dataclass(frozen=True, slots=True)
class DriveIdentity:
    """0x1018 of the emulated drives; the serial number is ``serial_base + node_id``."""

    vendor_id: int = 0x00000DB0
    product_code: int = 0x00402001
    revision: int = 0x00010000
    serial_base: int = 0x5D0B0000


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Everything the :class:`~sim_bus.emulator.ArmEmulator` needs besides the bus."""

    drives: tuple[DriveConfig, ...] = DEFAULT_DRIVES
    timing: TimingMode = TimingMode.LOCKSTEP
    period_s: float = 0.001
    bitrate_bps: int = 1_000_000
    stuffing: StuffingModel = StuffingModel.WORST
    processing_delay_s: float = 50e-6
    stale_tpdo_periods: float = 2.0
    """Real time: a TPDO handed on more than this many periods after its SYNC arrived is
    dropped instead (0: never)."""
    max_substep_s: float = 2.5e-4
    seed: int = 0
    q0_rad: tuple[float, float, float] = (-math.pi / 2.0, 0.0, 0.0)
    qd0_rad_s: tuple[float, float, float] = (0.0, 0.0, SPIN_SPEED_RAD_S)
    identity: DriveIdentity = DriveIdentity()
    faults: tuple[FaultSpec, ...] = field(default=())

    @classmethod
    def from_section(
        cls,
        section: Section,
        drives: tuple[DriveConfig, ...],
        *,
        bitrate_bps: int = 1_000_000,
    ) -> EmulatorConfig:
        """Read the ``emulator:`` section (already a :class:`Section`) for ``drives``.

        ``bitrate_bps`` is the site bus's bit rate, used when the section gives none.
        """
        d = cls()
        timing = section.enum("timing", TimingMode, d.timing)
        period = section.float("period_s", d.period_s, min_value=1e-5, max_value=1.0, unit="s")
        bitrate = section.int("bitrate_bps", bitrate_bps, min_value=10_000, max_value=1_000_000)
        stuffing = section.enum("stuffing", StuffingModel, d.stuffing)
        delay = section.float(
            "processing_delay_s", d.processing_delay_s, min_value=0.0, max_value=0.01, unit="s"
        )
        stale = section.float("stale_tpdo_periods", d.stale_tpdo_periods, min_value=0.0)
        substep = section.float(
            "max_substep_s", d.max_substep_s, min_value=1e-6, max_value=0.01, unit="s"
        )
        seed = section.int("seed", d.seed)
        q0, qd0 = d.q0_rad, d.qd0_rad_s
        if section.has("initial_state"):
            init = section.section("initial_state")
            q = init.floats("q_rad", 3, d.q0_rad, unit="rad")
            qd = init.floats("qd_rad_s", 3, d.qd0_rad_s, unit="rad/s")
            init.finish()
            q0, qd0 = (q[0], q[1], q[2]), (qd[0], qd[1], qd[2])
        identity = d.identity
        if section.has("identity"):
            ident = section.section("identity")
            identity = DriveIdentity(
                vendor_id=ident.int(
                    "vendor_id", d.identity.vendor_id, min_value=0, max_value=0xFFFFFFFF
                ),
                product_code=ident.int(
                    "product_code", d.identity.product_code, min_value=0, max_value=0xFFFFFFFF
                ),
                revision=ident.int(
                    "revision", d.identity.revision, min_value=0, max_value=0xFFFFFFFF
                ),
                serial_base=ident.int(
                    "serial_base", d.identity.serial_base, min_value=0, max_value=0xFFFFFF00
                ),
            )
            ident.finish()
        faults = faults_from_list(section)
        if timing is not TimingMode.REALTIME:
            for index, spec in enumerate(faults):
                if isinstance(spec, StallEmulator):
                    raise section.error(
                        f"faults[{index}].kind",
                        FaultKind.STALL_EMULATOR.value,
                        "a fault of a real-time emulator (timing: realtime); lockstep has "
                        "no wall clock to stall",
                    )
        section.finish()
        return cls(
            drives=tuple(drives),
            timing=timing,
            period_s=period,
            bitrate_bps=bitrate,
            stuffing=stuffing,
            processing_delay_s=delay,
            stale_tpdo_periods=stale,
            max_substep_s=substep,
            seed=seed,
            q0_rad=q0,
            qd0_rad_s=qd0,
            identity=identity,
            faults=faults,
        )
