"""The site configuration: bus, drives, protocol timing, tick, overrun budget, real time.

A site file describes the machine the daemon runs on; job files (:mod:`daemon.config_job`)
describe one experiment and are checked against the site's limits. Both are YAML, read by
:func:`hilcore.yaml_file.load_yaml_file` and validated by
:func:`hilcore.config_model.load_section` into frozen pydantic dataclasses, whose fields,
types and defaults are the schema (numbers may be written as expressions such as
``"20*pi"``). Every error is a :class:`~hilcore.errors.ConfigError` naming the file, the
key path, the value and what was expected; unknown keys are rejected with the closest
known key; the whole file is validated before anything is returned, so nothing is ever
partially applied.

The embedded default site is ``configs/site.yaml`` itself, shipped in this package as
``daemon/site.yaml`` (a link to it in the source tree): python-can's in-process
``virtual`` bus in lockstep with the emulator, drives on nodes 1, 2 and 3. Relative paths
in a site file (``results_dir``, ``control_socket.path``) are kept as written and resolved
against the daemon's working directory when used.

The ``emulator:`` section belongs to the emulator, which the daemon never imports: it is
kept here as read, and ``smdob_hil.site.load_site`` validates it when the site loads.

Nothing here is for use inside the tick; the resulting dataclasses may be read there.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.resources
import math
import re
from collections.abc import Mapping
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Final

import pydantic

from drivers.budget import tick_budget
from drivers.config import BusConfig, BusProtocol, DriveConfig, DriveRole, DriveSet, ProtocolTiming
from hilcore.config_model import (
    Flag,
    Integer,
    NonEmptyStr,
    Number,
    config_section,
    invalid,
    load_section,
)
from hilcore.yaml_file import load_yaml_file, parse_yaml_text

__all__ = [
    "CONFIGS_DIR",
    "DEFAULT_SITE_PATH",
    "EMBEDDED_SITE_NAME",
    "JOBS_DIR",
    "REPOSITORY_ROOT",
    "BusProtocol",
    "ControlSocketConfig",
    "JobLimits",
    "OverrunBudget",
    "RealtimeConfig",
    "SiteConfig",
    "TickClock",
    "TickConfig",
    "default_site",
    "default_site_data",
    "default_site_text",
    "load_site",
    "parse_site",
]

REPOSITORY_ROOT: Final = Path(__file__).resolve().parent.parent
"""The source tree this module was imported from (an editable install keeps it there)."""

CONFIGS_DIR: Final = REPOSITORY_ROOT / "configs"
DEFAULT_SITE_PATH: Final = CONFIGS_DIR / "site.yaml"
"""``configs/site.yaml``: the embedded default site as users read and copy it."""
JOBS_DIR: Final = CONFIGS_DIR / "jobs"
"""``configs/jobs/``: the paper's experiments as job files."""

EMBEDDED_SITE_NAME: Final = "<embedded default site>"
_PACKAGED_SITE: Final = "site.yaml"
"""The embedded default site's file in this package (package data)."""

MAX_TORQUE_OVER_RATED: Final = 4.0
"""A drive's torque clamp may be at most this multiple of its rated torque (peak torques of
the paper's Yaskawa SGMAH and Faulhaber 2342 motors are about 3x rated)."""

RPDO_TIMEOUT_MIN_PERIODS: Final = 2
"""A drive-side RPDO timeout shorter than this many tick periods would fault on one late tick."""

_OCTAL_MODE = re.compile(r"0?[0-7]{3,4}")


class TickClock(Enum):
    """What paces the tick."""

    REALTIME = "realtime"
    """The wall clock: one SYNC per period on an absolute-deadline schedule."""
    LOCKSTEP = "lockstep"
    """The emulated plant: each SYNC advances it one period, as fast as the master goes."""


@config_section
class TickConfig:
    """The tick: rate, clock, feedback deadline and actuation delay.

    ``feedback_deadline_fraction`` is the part of the period after SYNC within which all
    TPDOs must have arrived. ``actuation_delay_samples`` D is 1 for CiA 402 cyclic
    synchronous modes (a command sent after SYNC k acts from SYNC k+1), 0 for a drive that
    applies commands on receipt, 2 for a drive that buffers one more cycle.
    """

    rate_hz: Annotated[float, Number(unit="Hz", ge=1.0, le=20_000.0)]
    clock: TickClock
    feedback_deadline_fraction: Annotated[float, Number(gt=0.0, le=1.0)] = 0.5
    actuation_delay_samples: Annotated[int, Integer(unit="samples", ge=0, le=2)] = 1

    @property
    def period_s(self) -> float:
        """The tick period (s)."""
        return 1.0 / self.rate_hz

    @property
    def feedback_deadline_s(self) -> float:
        """Time after SYNC by which the feedback must be complete (s)."""
        return self.feedback_deadline_fraction * self.period_s


Count = Annotated[int, Integer(ge=1)]


@config_section
class OverrunBudget:
    """How many missed deadlines the daemon tolerates before it stops the job (fault)."""

    max_consecutive_misses: Count = 3
    max_misses_per_s: Count = 20
    max_feedback_timeouts: Count = 3


def _cpu_list(value: object) -> object:
    """Distinct CPU numbers >= 0, each checked where it stands."""
    expected = "a list of distinct CPU numbers >= 0 (empty: no pinning)"
    if not isinstance(value, list | tuple):
        raise invalid((), value, expected)
    for i, cpu in enumerate(value):
        if isinstance(cpu, bool) or not isinstance(cpu, int) or cpu < 0:
            raise invalid((i,), cpu, "a CPU number >= 0")
    if len(set(value)) != len(value):
        raise invalid((), value, expected)
    return tuple(value)


@config_section
class RealtimeConfig:
    """Scheduling of the tick thread. ``sched_fifo_priority`` 0 means: do not ask for FIFO."""

    sched_fifo_priority: Annotated[int, Integer(ge=0, le=99)] = 0
    cpu_affinity: Annotated[tuple[int, ...], pydantic.BeforeValidator(_cpu_list)] = ()
    lock_memory: Flag = False
    freeze_gc: Flag = True
    spin_wait_us: Annotated[float, Number(unit="µs", ge=0.0, le=500.0)] = 0.0
    """The last stretch before each tick's deadline waited for awake (busy) instead of
    asleep (:class:`daemon.clock.RealtimeClock`); taken only when the tick thread got its
    ``cpu_affinity`` and other CPUs remain (:func:`daemon.job_runner.tick_spin_s`)."""


@config_section
class JobLimits:
    """Limits every job must respect besides the drives' own (position limits etc.)."""

    max_duration_s: Annotated[float, Number(unit="s", gt=0.0)] = 120.0


def _socket_mode(value: object, info: pydantic.ValidationInfo) -> object:
    """A quoted octal permission string from a file; Python code may pass the number."""
    if isinstance(value, int) and not isinstance(value, bool) and info.context is None:
        mode = value
    elif isinstance(value, str) and _OCTAL_MODE.fullmatch(value):
        mode = int(value, 8)
    else:
        raise invalid(
            (),
            value,
            'a quoted octal permission string such as "0660" (YAML reads a bare 0660 as 432)',
        )
    if mode & 0o7007:
        raise invalid((), value, "no permissions for others and no special bits")
    return mode


def _non_empty_path(value: object) -> object:
    if isinstance(value, Path) or (isinstance(value, str) and value):
        return Path(value)
    raise invalid((), value, "a non-empty string")


@config_section
class ControlSocketConfig:
    """The daemon's control socket (AF_UNIX stream). ``group`` None: keep the process's.
    ``path`` None: the default of :mod:`daemon.socket_path` (the same for the clients)."""

    path: Annotated[Path, pydantic.BeforeValidator(_non_empty_path)] | None = None
    group: NonEmptyStr | None = None
    mode: Annotated[int, pydantic.BeforeValidator(_socket_mode)] = 0o660


def _emulator_section(value: object) -> object:
    """The ``emulator:`` mapping, deep-copied (validated by the emulator's composer)."""
    if value is None:
        return None
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise invalid((), value, "a mapping (the emulator's settings)")
    return copy.deepcopy(dict(value))


@config_section
class SiteConfig:
    """One site file, validated. ``file`` is where it came from (for messages)."""

    bus: BusConfig
    nodes: DriveSet
    tick: TickConfig
    results_dir: Annotated[Path, pydantic.BeforeValidator(_non_empty_path)]
    control_socket: ControlSocketConfig
    protocol: ProtocolTiming = ProtocolTiming()
    overrun: OverrunBudget = OverrunBudget()
    realtime: RealtimeConfig = RealtimeConfig()
    job_limits: JobLimits = JobLimits()
    emulator: Annotated[Mapping[str, Any] | None, pydantic.BeforeValidator(_emulator_section)] = (
        None
    )
    file: Annotated[str, pydantic.Field(exclude=True)] = dataclasses.field(
        default=EMBEDDED_SITE_NAME, compare=False
    )

    @property
    def bus_protocol(self) -> BusProtocol:
        """The drive protocol on the bus (``bus.protocol``)."""
        return self.bus.protocol

    def joint_drive(self, joint_index: int) -> DriveConfig:
        """The torque drive of joint ``joint_index`` (0 or 1)."""
        for node in self.nodes:
            if node.role is DriveRole.JOINT_TORQUE and node.joint_index == joint_index:
                return node
        raise KeyError(joint_index)

    def node_key(self, node: DriveConfig) -> str:
        """The key path of ``node`` in the site file (``nodes[i]``)."""
        return f"nodes[{self.nodes.index(node)}]"

    @property
    def spin_drive(self) -> DriveConfig:
        """The drive spinning link 3."""
        for node in self.nodes:
            if node.role is DriveRole.SPIN_VELOCITY:
                return node
        raise KeyError("spin_velocity")

    @pydantic.model_validator(mode="after")
    def _consistent(self) -> SiteConfig:
        """The checks across sections: the node set, each clamp against its rating, the
        protocol against the tick, and the bus budget at the tick rate."""
        _check_node_set(self.nodes)
        for i, node in enumerate(self.nodes):
            limit = MAX_TORQUE_OVER_RATED * node.rated_torque_nm
            if node.max_torque_nm > limit:
                raise invalid(
                    ("nodes", i, "max_torque_nm"),
                    node.max_torque_nm,
                    f"at most {MAX_TORQUE_OVER_RATED:g} x rated_torque_nm = {limit:.6g} N m",
                )
        _check_protocol_against_tick(self.protocol, self.tick, self.nodes)
        _check_bus_budget(self.bus, self.nodes, self.tick, self.protocol.sync_counter_echo)
        return self


def _check_node_set(nodes: tuple[DriveConfig, ...]) -> None:
    """Exactly two torque drives (joints 0 and 1) and one spin drive (joint 2)."""
    roles = [n.role for n in nodes]
    expected = "two joint_torque nodes (joint_index 0 and 1) and one spin_velocity node"
    if roles.count(DriveRole.JOINT_TORQUE) != 2 or roles.count(DriveRole.SPIN_VELOCITY) != 1:
        raise invalid("nodes", [f"{n.name}: {n.role.value}" for n in nodes], expected)
    for i, node in enumerate(nodes):
        if node.role is DriveRole.JOINT_TORQUE and node.joint_index not in (0, 1):
            raise invalid(("nodes", i, "joint_index"), node.joint_index, "0 or 1 (torque joint)")
        if node.role is DriveRole.SPIN_VELOCITY:
            if node.joint_index != 2:
                raise invalid(("nodes", i, "joint_index"), node.joint_index, "2 (spinning link)")
            if node.spin_velocity_rad_s == 0.0:
                raise invalid(
                    ("nodes", i, "spin_velocity_rad_s"),
                    0.0,
                    "a non-zero spin velocity in rad/s",
                )


def _check_protocol_against_tick(
    protocol: ProtocolTiming, tick: TickConfig, nodes: tuple[DriveConfig, ...]
) -> None:
    """The master's node id is free, and the RPDO timeout survives one late tick."""
    for node in nodes:
        if node.node_id == protocol.master_node_id:
            raise invalid(
                ("protocol", "master_node_id"),
                protocol.master_node_id,
                f"a node id not used by drive {node.name!r}",
            )
    timeout_ms = protocol.rpdo_timeout_ms
    min_ms = RPDO_TIMEOUT_MIN_PERIODS * tick.period_s * 1e3
    if timeout_ms is not None and timeout_ms != 0 and timeout_ms < min_ms:
        raise invalid(
            ("protocol", "rpdo_timeout_ms"),
            timeout_ms,
            f"0 (off) or at least {RPDO_TIMEOUT_MIN_PERIODS} tick periods = {min_ms:.6g} ms",
        )


def _check_bus_budget(
    bus: BusConfig, nodes: tuple[DriveConfig, ...], tick: TickConfig, sync_counter: bool
) -> None:
    per_tick_s = tick_budget(nodes, tick.rate_hz, bus, sync_counter).worst_s
    load = per_tick_s * tick.rate_hz
    if load > bus.load_ceiling:
        max_rate = math.floor(bus.load_ceiling / per_tick_s)
        raise invalid(
            ("tick", "rate_hz"),
            tick.rate_hz,
            f"a rate whose worst-case bus load ({load:.1%} at {bus.bitrate_bps} bit/s) is within "
            f"bus.load_ceiling {bus.load_ceiling:.0%}: at most {max_rate} Hz",
            budget=True,
        )


def default_site_text() -> str:
    """The text of the embedded default site (``configs/site.yaml``, as package data)."""
    return importlib.resources.files(__package__).joinpath(_PACKAGED_SITE).read_text("utf-8")


def default_site_data() -> dict[str, Any]:
    """The embedded default site as plain data, for building variants of it."""
    data = parse_yaml_text(default_site_text(), EMBEDDED_SITE_NAME)
    assert isinstance(data, dict)  # the shipped file is a mapping (a test loads it)
    return data


def default_site() -> SiteConfig:
    """The embedded default site (virtual bus, lockstep, nodes 1-3)."""
    return parse_site(default_site_data(), EMBEDDED_SITE_NAME)


def load_site(path: str | Path | None = None) -> SiteConfig:
    """Read and check the site file at ``path`` (None: the embedded default site)."""
    if path is None:
        return default_site()
    data, _ = load_yaml_file(path)
    return parse_site(data, str(path))


def parse_site(data: object, file: str) -> SiteConfig:
    """Check the parsed YAML ``data`` of site file ``file`` and build a :class:`SiteConfig`."""
    return load_section(SiteConfig, data, file)
