"""The CiA 402 master: bring-up by SDO, then a lean SYNC / TPDO / RPDO exchange per tick.

Per tick (all tick-safe, no gc-tracked allocation on the normal path):

* :meth:`Cia402Master.begin_tick` sends the pre-built SYNC, produces the master's heartbeat
  every ``master_heartbeat_ms`` counted in ticks, drains frames that arrived since the last
  tick (late TPDOs, heartbeats, EMCY; without ``sync_counter_echo`` before the SYNC, since
  only the order then says which SYNC a TPDO answers), and checks every drive's heartbeat
  age (in ticks).
* :meth:`Cia402Master.collect_feedback` receives until each drive's TPDO1 of this SYNC
  arrived or the deadline passes; frames are routed by COB-id through one dict lookup.
  Which SYNC a TPDO answers comes from its SYNC echo (the emulator's profile) or, on a
  standard drive, from its arrival window after the SYNC (:mod:`drivers.cia402.arrival`)
  and the drive's order. The previous SYNC's sample (one that missed its tick's deadline)
  is flagged in ``feedback_late`` for the tick loop, which uses it with its true sample
  time; an older one, a repeat, or one that fits no window is not taken: its statusword
  counts, its position does not.
* :meth:`Cia402Master.send_commands` packs each RPDO1 in place (``struct.pack_into`` on the
  message's own bytearray) from the staged command lists, converted and clamped by
  :class:`~drivers.units.JointScale`, and sends the pre-built messages.

Bring-up (blocking): NMT reset communication, boot-up, SDO configuration
(:mod:`drivers.cia402.configure`), NMT start, then the CiA 402
state machine walked with controlwords in the RPDO to *operation enabled*. The canopen
library (SDO client) is used only during bring-up and shutdown.
"""

from __future__ import annotations

import errno
import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Final

import can

from drivers import budget
from drivers.base import (
    FRAME_RX,
    FRAME_TX,
    BusEvent,
    DriveEvent,
    DriveEventKind,
    DriveProtocol,
    EmcyEvent,
    HeartbeatEvent,
    NmtEvent,
    StateEvent,
)
from drivers.bus_io import message_receiver, message_sender
from drivers.can_timing import tick_bus_time_s
from drivers.cia402 import objects as od
from drivers.cia402.arrival import ArrivalWindow, arrival_windows
from drivers.cia402.configure import DriveReadings, check_drive, configure_drive
from drivers.cia402.eds import DriveEds
from drivers.cia402.heartbeat import HeartbeatProducer
from drivers.cia402.objects import (
    RPDO1_TORQUE_STRUCT,
    RPDO1_VELOCITY_STRUCT,
    STATE_BY_STATUS_BITS,
    TPDO1_STRUCT,
    Cia402State,
    NmtCommand,
    NmtState,
)
from drivers.cia402.plan import DrivePlan, make_plan
from drivers.cia402.sdo import SdoSession
from drivers.cia402.state_machine import (
    DRIVE_STATE_OF,
    Transition,
    TransitionTimeoutError,
    next_step,
)
from drivers.config import DriveConfig, DriveRole, ProtocolTiming
from drivers.units import JointScale, unwrap_int32
from hilcore.errors import (
    BusError,
    ConfigError,
    DriveFault,
    ProtocolError,
    SdoError,
    SmdobError,
)

_log = logging.getLogger(__name__)

_wall_clock: Final = time.time
"""The clock of python-can's receive timestamps (SocketCAN's kernel time, the virtual
bus's send time): SYNC send times are taken on it to compare with them."""

MAX_QUEUED_EVENTS: Final = 256
"""Events kept between two poll_events() calls; more are counted as lost."""
BLOCKING_COLLECT_MIN_S: Final = 0.005
"""During blocking phases (bring-up, enable, disable) wait at least this for TPDOs."""
LOCKSTEP_ANSWER_WAIT_S: Final = 0.5
"""In lockstep (:attr:`DriveProtocol.lockstep`), how long an exchange outside a job waits
(wall clock) for the drives' answers: an emulator answers within milliseconds, a dead one
is found after this."""
NMT_POLL_S: Final = 0.005
"""Sleep between checks while waiting for boot-up or heartbeats."""
WALK_TRANSITIONS: Final = 5
"""The CiA 402 walk of a drive may take this many state_transition_timeout_s in all (the
longest way, from fault to operation enabled, has four transitions)."""
ABANDON_CYCLES: Final = 3
"""Cycles of zero torque and 'disable voltage' sent to the drives after a failed step."""
ABANDON_SDO_TIMEOUT_S: Final = 0.1
"""SDO timeout while switching the heartbeat consumers off after a failed step."""

SYNC_HISTORY: Final = 8
"""SYNC send times kept for telling which SYNC a TPDO answers (a power of two)."""

_KIND_TPDO: Final = 0
_KIND_EMCY: Final = 1
_KIND_HEARTBEAT: Final = 2
_KIND_OWN: Final = 3
"""The master's own heartbeat: the kernel's broadcast manager sends it from a socket of
its own, so SocketCAN delivers it to the master's socket too. Ignored."""

_NMT_NAMES: Final = {
    0x00: "boot-up",
    0x04: "stopped",
    0x05: "operational",
    0x7F: "pre-operational",
    -1: "unknown",
}


def _nmt_name(state: int) -> str:
    return _NMT_NAMES.get(state, f"0x{state:02X}")


class Cia402Master(DriveProtocol):
    """CiA 402 master for a set of drives on one python-can bus (any interface).

    ``drives`` must cover joint indices 0..n-1 once each; the public feedback and command
    lists are indexed by joint. ``cycle_period_s`` is the tick period (written to 0x1006
    and used to count heartbeats in ticks). ``clock`` is the monotonic clock (tests may
    replace it). Each drive's EDS is loaded from ``DriveConfig.eds_file`` with canopen,
    unless ``eds`` gives it (node id → :class:`~drivers.cia402.eds.DriveEds`), and its
    bring-up is planned from it (:attr:`plans`). ``bitrate_bps`` is the site's bit rate
    (the bus timing of :meth:`bus_time_per_tick_s` and of the TPDOs' arrival windows;
    default: the bus object's, else 1 Mbit/s). Nothing is sent before :meth:`bring_up`.
    """

    def __init__(
        self,
        bus: can.BusABC,
        drives: Sequence[DriveConfig],
        timing: ProtocolTiming | None = None,
        cycle_period_s: float = 0.001,
        *,
        site_file: str = "<site config>",
        clock: Callable[[], float] = time.monotonic,
        eds: Mapping[int, DriveEds] | None = None,
        bitrate_bps: int | None = None,
    ) -> None:
        if sorted(d.joint_index for d in drives) != list(range(len(drives))):
            raise ConfigError(
                site_file,
                "drives",
                [d.joint_index for d in drives],
                f"joint indices 0..{len(drives) - 1}, each once",
            )
        if cycle_period_s <= 0.0:
            raise ConfigError(site_file, "tick_rate_hz", cycle_period_s, "a positive period")
        super().__init__(len(drives))
        self._bus = bus
        self._bitrate_bps = bitrate_bps
        self._tx = message_sender(bus)
        self._rx = message_receiver(bus)
        self._config_order = tuple(drives)
        self.drives: tuple[DriveConfig, ...] = tuple(sorted(drives, key=lambda d: d.joint_index))
        self.timing = timing if timing is not None else ProtocolTiming()
        self.cycle_period_s = cycle_period_s
        self.site_file = site_file
        self._clock = clock
        self._plan(eds)
        self._build_frames()
        self._init_drive_state()
        self._init_counters()

    def _plan(self, eds: Mapping[int, DriveEds] | None) -> None:
        """Load each drive's EDS (unless given) and plan its bring-up (no frame sent)."""
        site_file = self.site_file
        t = self.timing
        keys = {d.node_id: f"nodes[{i}]" for i, d in enumerate(self._config_order)}
        given = eds if eds is not None else {}
        self.eds: dict[int, DriveEds] = {
            d.node_id: given.get(d.node_id)
            or DriveEds.load(d.eds_file, d.node_id, file=site_file, key=f"{keys[d.node_id]}.eds")
            for d in self._config_order
        }
        self.plans: list[DrivePlan] = [
            make_plan(d, keys[d.node_id], self.eds[d.node_id], t, self.cycle_period_s, site_file)
            for d in self._config_order
        ]
        """The bring-up plan of each drive, in site order (warnings in each plan)."""
        self.readings: dict[int, DriveReadings] = {}
        """What the last bring-up read from each drive (node id → readings)."""
        self.notes: list[str] = []
        """Bring-up warnings that concern the whole bus (SYNC counter echo not usable)."""

    def _build_frames(self) -> None:
        """The SYNC echo decision, the pre-built frames, per-drive constants and routes."""
        t = self.timing
        self._echo = t.sync_counter_echo and all(p.echo_capable for p in self.plans)
        if t.sync_counter_echo and not self._echo:
            lacking = ", ".join(
                f"node {p.node_id} ({p.drive.name})" for p in self.plans if not p.echo_capable
            )
            self.notes.append(
                f"protocol.sync_counter_echo is not used: {lacking} has no drive profile with "
                "a SYNC counter echo (and 0x1019); samples are assigned to SYNCs by their "
                "arrival time instead"
            )
        self._sync_msg = can.Message(
            arbitration_id=od.COB_SYNC,
            data=bytearray(1) if self._echo else b"",
            is_extended_id=False,
        )
        self._init_arrival()
        self._sync_counter = 0
        """Counter byte of the last SYNC sent (1..SYNC_COUNTER_OVERFLOW; with the echo)."""
        self._echo_now = 0
        """The last SYNC's counter modulo 8: what a TPDO answering it echoes."""
        self._hb_msg = can.Message(
            arbitration_id=od.cob_heartbeat(t.master_node_id),
            data=bytearray([int(NmtState.OPERATIONAL)]),
            is_extended_id=False,
        )
        self._is_spin: list[bool] = [d.role is DriveRole.SPIN_VELOCITY for d in self.drives]
        self._rpdo_msgs: list[can.Message] = [
            can.Message(
                arbitration_id=od.cob_rpdo1(d.node_id),
                data=bytearray(budget.rpdo_length(d)),
                is_extended_id=False,
            )
            for d in self.drives
        ]
        self._scales: list[JointScale] = [JointScale(d) for d in self.drives]
        self._route: dict[int, int] = {}
        for i, d in enumerate(self.drives):
            self._route[od.cob_tpdo1(d.node_id)] = (_KIND_TPDO << 8) | i
            self._route[od.cob_emcy(d.node_id)] = (_KIND_EMCY << 8) | i
            self._route[od.cob_heartbeat(d.node_id)] = (_KIND_HEARTBEAT << 8) | i
        self._route[od.cob_heartbeat(t.master_node_id)] = _KIND_OWN << 8
        self._node_index: dict[int, int] = {d.node_id: i for i, d in enumerate(self.drives)}

    def _init_arrival(self) -> None:
        """What tells which SYNC a standard drive's TPDO answers (see _classify_by_arrival)."""
        self.syncs_sent = 0
        """SYNC frames handed to the bus since construction (every phase)."""
        self.arrival_windows: tuple[ArrivalWindow, ...] = arrival_windows(
            self.drives, self._bitrate(), self._echo
        )
        """Per joint: when its TPDO1 answering a SYNC can arrive after it (bus model)."""
        self._earliest_s: list[float] = [w.earliest_s for w in self.arrival_windows]
        self._latest_s: list[float] = [w.latest_s for w in self.arrival_windows]
        self._sync_wall_s: list[float] = [0.0] * SYNC_HISTORY
        """``time.time()`` just before each of the last SYNCs was sent (the clock of the
        frames' receive timestamps), indexed by SYNC number modulo SYNC_HISTORY."""
        self._answered: list[int] = [0] * self.n_joints
        """Per joint: the number of the SYNC its last TPDO1 was taken to answer."""
        self._deadline_after_sync_s = 0.5 * self.cycle_period_s
        """How long after its SYNC the last collect_feedback waited (its deadline)."""
        self.timestamps_off_model: list[bool] = [False] * self.n_joints
        """Per joint: a TPDO arrived sooner after its SYNC than the bus allows (the bus's
        timestamps are not a wire's: python-can's virtual bus, an emulator in lockstep,
        an adapter's own clock); that joint's SYNC is then told by order alone."""

    def _init_drive_state(self) -> None:
        """Per-drive state, rewritten in place from here on; the heartbeat producer."""
        n = self.n_joints
        t = self.timing
        cycle_period_s = self.cycle_period_s
        self.controlwords: list[int] = [0] * n
        """Controlword sent in each drive's next RPDO1."""
        self.cia402_states: list[Cia402State | None] = [None] * n
        """CiA 402 state decoded from the latest statusword (None: invalid pattern / none yet)."""
        self.nmt_states: list[int] = [-1] * n
        """NMT state from the latest heartbeat (-1: none received)."""
        self.position_counts: list[int] = [0] * n
        """Unwrapped position in encoder counts (before the zero offset)."""
        self._last_raw_position: list[int] = [0] * n
        self._have_position: list[bool] = [False] * n
        self._feedback_count = 0
        self._hb_last_tick: list[int] = [0] * n
        self._hb_last_s: list[float] = [0.0] * n
        self._hb_lost: list[bool] = [False] * n
        self._last_emcy: list[int] = [0] * n
        """The error code of each drive's last EMCY (0: none yet)."""
        self._hb_timeout_s = t.drive_heartbeat_timeout_ms / 1000.0
        self._hb_timeout_ticks = max(1, round(self._hb_timeout_s / cycle_period_s))
        self._master_hb_ticks = max(1, round(t.master_heartbeat_ms / 1000.0 / cycle_period_s))
        self._master_hb_period_s = t.master_heartbeat_ms / 1000.0
        self._master_hb_countdown = 0
        self._master_hb_sent_s = -1e9
        self.heartbeat = HeartbeatProducer(
            self._bus,
            self._hb_msg,
            self._master_hb_period_s,
            clock=self._clock,
            on_sent=self._hb_sent,
        )
        """The master's heartbeat during the blocking phases: the kernel's broadcast
        manager on SocketCAN, a thread of its own elsewhere."""
        self._next_idle_tick_s = -1e9
        self._idle_complete = True
        """Whether the last lockstep idle exchange had every drive's answer."""
        self._tick = 0
        self.tick_start_s = 0.0
        """``clock()`` when the current tick's SYNC was sent."""

    def _init_counters(self) -> None:
        """The statistics counters (never reset by the master) and the event queue."""
        self.ticks_incomplete = 0
        """Ticks whose collect_feedback returned False."""
        self.late_frames = 0
        """TPDOs that were not the current SYNC's answer in time: arrived after their tick's
        collect_feedback gave up, repeats, and stale ones."""
        self.stale_frames = 0
        """TPDOs that answer an older SYNC than the last two (by their SYNC echo, or by
        their arrival window and the drive's order), or repeat an answer already taken:
        their statusword is taken, their sample is not."""
        self.unplaced_frames = 0
        """Without the echo: TPDOs that arrived outside every arrival window after an
        answer of the same drive was lost, so which SYNC they answer cannot be told:
        their statusword is taken, their sample is not."""
        self.unexpected_frames = 0
        self.bad_frames = 0
        self.frames_dropped = 0
        self.events_lost = 0
        self._enobufs_run = 0

        self._draining = False
        """True while begin_tick drains the frames that arrived since the last tick."""
        self._events: list[DriveEvent] = []
        self._events_lock = threading.Lock()
        self._cyclic = False
        self._booted: set[int] = set()
        self._bringup_lock = threading.Condition()

    # ------------------------------------------------------------------ the tick
    def begin_tick(self) -> None:
        """Drain pending frames, send SYNC and, when due, the master heartbeat. Tick-safe.

        The heartbeat is due on the SYNC grid: every ``master_heartbeat_ms`` of the tick's
        own time (one tick is one period, in real time and in lockstep alike).
        """
        self._begin_tick(not self.heartbeat.running)

    def _hb_sent(self, now_s: float) -> None:
        self._master_hb_sent_s = now_s

    def _begin_tick(self, heartbeat_in_ticks: bool) -> None:
        late = self.feedback_late
        for i in range(self.n_joints):
            late[i] = False
        echo = self._echo
        if not echo:
            # Without the echo only the order tells a late TPDO from this SYNC's answer:
            # what arrived before the SYNC answers the last one.
            self._draining = True
            try:
                self._drain()
            finally:
                self._draining = False
        received = self.feedback_received
        for i in range(self.n_joints):
            received[i] = False
        self._feedback_count = 0
        self._tick += 1
        self.tick_start_s = self._clock()
        self._send_sync()
        self._master_hb_countdown -= 1
        if heartbeat_in_ticks and self._master_hb_countdown <= 0:
            self._master_hb_countdown = self._master_hb_ticks
            self._master_hb_sent_s = self.tick_start_s
            self._send(self._hb_msg)
        if echo:
            # With the echo the SYNC goes out first, on time (draining a backlog first
            # delayed it: on udp_multicast by about 40 µs per frame, own echoes included);
            # a late TPDO is then told apart by the SYNC it echoes (_classify_by_echo).
            self._drain()
        tick = self._tick
        limit = self._hb_timeout_ticks
        last = self._hb_last_tick
        lost = self._hb_lost
        for i in range(self.n_joints):
            if not lost[i] and tick - last[i] > limit:
                self._heartbeat_lost(i, (tick - last[i]) * self.cycle_period_s)

    def collect_feedback(self, deadline_s: float) -> bool:
        """Receive until every TPDO1 of this SYNC is in or ``clock()`` ≥ deadline_s. Tick-safe."""
        n = self.n_joints
        clock = self._clock
        after_sync = deadline_s - self.tick_start_s
        if after_sync > 0.0:
            self._deadline_after_sync_s = after_sync
        recv = self._recv
        while self._feedback_count < n:
            # A frame already queued is taken without reading the clock (under
            # user-mode-linux every clock read is a system call); only when none is does
            # the deadline decide how long to wait.
            msg = recv(0.0)
            if msg is None:
                remaining = deadline_s - clock()
                if remaining <= 0.0:
                    self.ticks_incomplete += 1
                    return False
                msg = recv(remaining)
                if msg is None:
                    continue
            if self._dispatch(msg):
                self.late_frames += 1
        return True

    def send_commands(self) -> None:
        """Pack and send every drive's RPDO1 from the staged commands. Tick-safe."""
        msgs = self._rpdo_msgs
        scales = self._scales
        words = self.controlwords
        torque = self.command_torque_nm
        velocity = self.command_velocity_rad_s
        for i in range(self.n_joints):
            msg = msgs[i]
            if self._is_spin[i]:
                RPDO1_VELOCITY_STRUCT.pack_into(
                    msg.data, 0, words[i], scales[i].velocity_command_counts_per_s(velocity[i])
                )
            else:
                RPDO1_TORQUE_STRUCT.pack_into(
                    msg.data, 0, words[i], scales[i].torque_command_permille(torque[i])
                )
            self._send(msg)

    def zero_torque(self) -> None:
        """Stage zero torque on every torque joint and send the RPDOs now. Tick-safe."""
        torque = self.command_torque_nm
        for i in range(self.n_joints):
            torque[i] = 0.0
        if self._cyclic:
            self.send_commands()

    def quick_stop(self) -> None:
        """Send the quick-stop controlword to every drive, followed by a SYNC. Tick-safe.

        The extra SYNC makes the drives latch the command even if no further tick follows.
        The controlwords stay at quick stop until :meth:`enable` or :meth:`disable`.
        """
        words = self.controlwords
        for i in range(self.n_joints):
            words[i] = int(od.ControlCommand.QUICK_STOP)
            self.command_torque_nm[i] = 0.0
            self.command_velocity_rad_s[i] = 0.0
        if self._cyclic:
            self.send_commands()
            self._send_sync()

    def service_idle(self, now_s: float) -> None:
        """Between jobs: one cyclic exchange per cycle period when due, heartbeats by wall time.

        Sends SYNC and the held RPDOs (so RPDO and SYNC timeouts of the drives stay quiet),
        the master heartbeat every master_heartbeat_ms of wall time, and checks the drives'
        heartbeat age in seconds. Non-blocking; call it at least every cycle period. In
        lockstep the exchange waits for the answers and heartbeats are counted in cycles
        (:meth:`_idle_lockstep`). Not for the tick.
        """
        if self.lockstep:
            self._idle_lockstep(now_s)
            return
        if self._cyclic and now_s >= self._next_idle_tick_s:
            # On a fixed grid (one exchange per period however often this is called), and
            # back onto the clock after a gap instead of bursting to catch up.
            nxt = self._next_idle_tick_s + self.cycle_period_s
            self._next_idle_tick_s = nxt if nxt > now_s else now_s + self.cycle_period_s
            self._begin_tick(False)
            self.send_commands()
        else:
            self._drain()
        if now_s - self._master_hb_sent_s >= self._master_hb_period_s:
            self._master_hb_sent_s = now_s
            self._master_hb_countdown = self._master_hb_ticks
            self._send(self._hb_msg)
        for i in range(self.n_joints):
            if not self._hb_lost[i] and now_s - self._hb_last_s[i] > self._hb_timeout_s:
                self._heartbeat_lost(i, now_s - self._hb_last_s[i])

    def _idle_lockstep(self, now_s: float) -> None:
        """:meth:`service_idle` in lockstep: the drives' time is the SYNCs' count, so the
        wall clock only paces the exchanges (one per cycle period, no burst after a gap);
        each exchange waits for the drives' answers (:meth:`exchange`), and the master's
        heartbeat and the drives' heartbeat ages are counted in cycles there, as in a
        job's tick. An exchange after an incomplete one waits one period only, so that a
        silent drive is found lost after its timeout in cycles, not in answer waits."""
        if not self._cyclic or now_s < self._next_idle_tick_s:
            self._drain()
            return
        nxt = self._next_idle_tick_s + self.cycle_period_s
        self._next_idle_tick_s = nxt if nxt > now_s else now_s + self.cycle_period_s
        wait_s = LOCKSTEP_ANSWER_WAIT_S if self._idle_complete else self.cycle_period_s
        self._idle_complete = self.exchange(wait_s)

    def poll_events(self) -> list[DriveEvent]:
        """The events queued since the last call, oldest first (check events_pending first)."""
        with self._events_lock:
            events = self._events
            self._events = []
            self.events_pending = False
        if self.events_lost:
            lost = self.events_lost
            self.events_lost = 0
            events.append(
                BusEvent(DriveEventKind.EVENTS_LOST, -1, 0, self._clock(), "event queue full", lost)
            )
        return events

    def bus_time_per_tick_s(self, worst_case: bool = True) -> float:
        """Bus time of one tick's frames (SYNC, RPDOs as currently packed, TPDOs)."""
        if worst_case:
            worst = budget.tick_frames(self.drives, self._echo)
            return tick_bus_time_s(worst, self._bitrate(), worst_case=True)
        frames: list[tuple[int, bytes]] = [(od.COB_SYNC, bytes(self._sync_msg.data))]
        frames += [(m.arbitration_id, bytes(m.data)) for m in self._rpdo_msgs]
        frames += [(od.cob_tpdo1(d.node_id), bytes(TPDO1_STRUCT.size)) for d in self.drives]
        return tick_bus_time_s(frames, self._bitrate(), worst_case=False)

    def _bitrate(self) -> int:
        """The site's bit rate if given, else the bus's, else 1 Mbit/s."""
        if self._bitrate_bps is not None:
            return self._bitrate_bps
        bitrate = getattr(self._bus, "bitrate", None)
        return bitrate if isinstance(bitrate, int) and bitrate > 0 else 1_000_000

    # ------------------------------------------------------------------ frame handling
    def _recv(self, timeout_s: float) -> can.Message | None:
        try:
            msg: can.Message | None = self._rx(timeout_s)
        except can.CanError as exc:
            raise BusError(f"CAN receive failed: {exc}") from exc
        return msg

    def _send(self, msg: can.Message) -> bool:
        """Send one frame; False if the transmit queue was full (ENOBUFS, counted)."""
        try:
            self._tx(msg)
        except can.CanOperationError as exc:
            if exc.error_code != errno.ENOBUFS:
                raise BusError(f"CAN send of 0x{msg.arbitration_id:03X} failed: {exc}") from exc
            self._enobufs_run += 1
            self.frames_dropped += 1
            if self._enobufs_run >= self.timing.enobufs_limit:
                raise BusError(
                    f"{self._enobufs_run} consecutive sends failed with ENOBUFS: the transmit "
                    "queue does not drain, so nothing on the bus acknowledges frames (drives "
                    "unpowered, cable, termination or bus-off)"
                ) from exc
            if self._enobufs_run == 1:
                self._push(
                    BusEvent(
                        DriveEventKind.FRAME_DROPPED,
                        -1,
                        0,
                        self._clock(),
                        f"ENOBUFS: frame 0x{msg.arbitration_id:03X} dropped (TX queue full)",
                        self.frames_dropped,
                    )
                )
            return False
        except can.CanError as exc:
            raise BusError(f"CAN send of 0x{msg.arbitration_id:03X} failed: {exc}") from exc
        self._enobufs_run = 0
        tap = self.frame_tap
        if tap is not None:
            tap(msg.arbitration_id, msg.data, FRAME_TX)
        return True

    def sync_sent_wall_s(self, number: int) -> float:
        """``time.time()`` just before SYNC ``number`` (1 = the first; one of the last
        SYNC_HISTORY) was sent: the time its TPDOs' arrival windows start from. Without
        ``sync_counter_echo`` only; with it the windows are not used and this is 0.0."""
        if not self.syncs_sent - SYNC_HISTORY < number <= self.syncs_sent:
            raise ValueError(f"SYNC {number} is not one of the last {SYNC_HISTORY} sent")
        return self._sync_wall_s[number & (SYNC_HISTORY - 1)]

    @property
    def sync_counter(self) -> int:
        """Counter byte of the last SYNC sent (0: none yet, or sync_counter_echo off)."""
        return self._sync_counter

    def _send_sync(self) -> None:
        """Send SYNC; with the echo, its counter byte first advanced (in place). Tick-safe."""
        if self._echo:
            c = self._sync_counter + 1
            if c > od.SYNC_COUNTER_OVERFLOW:
                c = 1
            self._sync_counter = c
            self._echo_now = c & 7
            self._sync_msg.data[0] = c
        # The send time is what the arrival windows start from; with the echo, which
        # names the SYNC each TPDO answers, no window is needed and the clock is not read.
        wall_s = 0.0 if self._echo else _wall_clock()
        if self._send(self._sync_msg):
            n = self.syncs_sent + 1
            self.syncs_sent = n
            self._sync_wall_s[n & (SYNC_HISTORY - 1)] = wall_s

    def _drain(self) -> None:
        """Process every frame already received, without waiting. Tick-safe."""
        while True:
            msg = self._recv(0.0)
            if msg is None:
                return
            if self._dispatch(msg):
                self.late_frames += 1

    def _dispatch(self, msg: can.Message) -> bool:
        """Route one frame; returns True if it was a late TPDO (drained before a SYNC, or
        for a slot already filled)."""
        tap = self.frame_tap
        if tap is not None:
            tap(msg.arbitration_id, msg.data, FRAME_RX)
        code = self._route.get(msg.arbitration_id, -1)
        if code < 0 or msg.is_error_frame or msg.is_remote_frame:
            self.unexpected_frames += 1
            return False
        kind = code >> 8
        i = code & 0xFF
        data = msg.data
        if kind == _KIND_OWN:
            return False
        if kind == _KIND_TPDO:
            if len(data) != 8:
                self.bad_frames += 1
                return False
            return self._on_tpdo(i, data, msg.timestamp)
        if kind == _KIND_HEARTBEAT:
            if len(data) >= 1:
                self._on_heartbeat(i, data[0] & 0x7F)
            return False
        self._on_emcy(i, bytes(data))
        return False

    def _on_tpdo(self, i: int, data: bytes | bytearray, arrived_s: float) -> bool:
        """Take one TPDO1 of joint ``i`` received at ``arrived_s`` (its receive timestamp);
        returns True if it was not this tick's sample (see _dispatch)."""
        statusword, raw_position, torque = TPDO1_STRUCT.unpack_from(data)
        late = self.feedback_received[i]
        self.statuswords[i] = statusword
        state = STATE_BY_STATUS_BITS[statusword & 0x7F]
        if state is not self.cia402_states[i]:
            self._state_changed(i, state, statusword)
        draining = self._draining
        if self._echo:
            take = self._classify_by_echo(i, statusword, late, draining)
        else:
            take = self._classify_by_arrival(i, arrived_s, draining)
        if not take:
            return True
        if self._have_position[i]:
            self.position_counts[i] += unwrap_int32(raw_position, self._last_raw_position[i])
        else:
            self.position_counts[i] = raw_position
            self._have_position[i] = True
        self._last_raw_position[i] = raw_position
        scale = self._scales[i]
        self.positions_rad[i] = scale.position_rad(self.position_counts[i])
        self.torque_actual_nm[i] = scale.torque_nm(torque)
        return late or draining or not self.feedback_received[i]

    def _classify_by_echo(self, i: int, statusword: int, late: bool, draining: bool) -> bool:
        """With the SYNC echo: whether to take the sample, and which flags it sets. Tick-safe.

        The echo in statusword bits 14, 15 and 8 names the SYNC the sample answers (modulo
        8; see drivers.cia402.objects.sync_echo_of, inlined). The last SYNC's: this tick's
        feedback (or, while draining before the next SYNC, the last tick's, late). The one
        before: a late sample, until this tick's own arrives. Anything older is stale: its
        statusword counts, its sample does not.
        """
        tag = ((statusword >> 14) & 3) | ((statusword >> 6) & 4)
        now = self._echo_now
        if tag == now:
            if late:
                return False  # a repeat of a sample already taken
            self.feedback_received[i] = True
            if draining:
                self.feedback_late[i] = True  # the last SYNC's, after its deadline
            else:
                self._feedback_count += 1
            return True
        if tag == ((now - 1) & 7) and not draining and not late and not self.feedback_late[i]:
            self.feedback_late[i] = True
            return True
        self.stale_frames += 1
        return False

    def _classify_by_arrival(self, i: int, arrived_s: float, draining: bool) -> bool:
        """Without the echo: which SYNC the TPDO answers, from its arrival window and the
        drive's order, and whether to take the sample. Tick-safe.

        A drive answers each SYNC once, oldest first, so the TPDO answers a SYNC after the
        one its last TPDO answered (``lo``). By the bus model it cannot answer a SYNC sent
        less than ``earliest_s`` before it arrived, so the newest it can answer is ``j``.
        If ``lo`` = ``j`` that is the one. If older SYNCs are still unanswered (a TPDO
        was lost or is late), it is taken as ``j``'s answer when it arrived within ``j``'s
        window (up to ``end_s`` after it); outside every window it cannot be told which
        one it answers, and its sample is not taken. The last SYNC's answer is this tick's
        feedback (drained before the next SYNC: the last tick's, late); the one before is a
        late sample; anything older is stale: its statusword counts, its sample does not.
        """
        k = self.syncs_sent
        lo = self._answered[i] + 1
        if lo > k:  # it has answered the last SYNC already: a repeat
            self.stale_frames += 1
            return False
        lo = max(lo, k - (SYNC_HISTORY - 1))
        sent = self._sync_wall_s
        mask = SYNC_HISTORY - 1
        if arrived_s <= 0.0:  # a frame without a receive timestamp: now
            arrived_s = _wall_clock()
        earliest = self._earliest_s[i]
        j = k
        while j > lo and arrived_s < sent[j & mask] + earliest:
            j -= 1
        if j == lo and arrived_s < sent[j & mask] + earliest and not self.timestamps_off_model[i]:
            # sooner than the bus allows even for the oldest SYNC it may answer: these
            # timestamps are not a wire's; from now on this joint is told by order only
            self.timestamps_off_model[i] = True
            self._earliest_s[i] = 0.0
        if j > lo:
            latest = self._latest_s[i]
            deadline = self._deadline_after_sync_s
            if arrived_s > sent[j & mask] + (latest if latest > deadline else deadline):
                self._answered[i] = lo  # it answers lo..j: which one cannot be told
                self.unplaced_frames += 1
                return False
        self._answered[i] = j
        age = k - j
        if age == 0:
            self.feedback_received[i] = True
            if draining:
                self.feedback_late[i] = True  # the last SYNC's, after its deadline
            else:
                self._feedback_count += 1
            return True
        late = self.feedback_late
        if age == 1 and not draining and not self.feedback_received[i] and not late[i]:
            late[i] = True
            return True
        self.stale_frames += 1
        return False

    def _on_heartbeat(self, i: int, state: int) -> None:
        self._hb_last_tick[i] = self._tick
        now = self._clock()
        self._hb_last_s[i] = now
        if self._hb_lost[i]:
            self._hb_lost[i] = False
            self._push(
                HeartbeatEvent(
                    DriveEventKind.HEARTBEAT_RESUMED,
                    i,
                    self.drives[i].node_id,
                    now,
                    "heartbeat received again",
                    0.0,
                    self._hb_timeout_s,
                )
            )
        previous = self.nmt_states[i]
        if state != previous:
            self.nmt_states[i] = state
            if state == 0:
                with self._bringup_lock:
                    self._booted.add(self.drives[i].node_id)
                    self._bringup_lock.notify_all()
            self._push(
                NmtEvent(
                    DriveEventKind.NMT_STATE_CHANGED,
                    i,
                    self.drives[i].node_id,
                    now,
                    f"NMT {_nmt_name(previous)} -> {_nmt_name(state)}",
                    _nmt_name(previous),
                    _nmt_name(state),
                )
            )

    def _on_emcy(self, i: int, data: bytes) -> None:
        record = od.decode_emcy(data)
        if not record.is_error_reset:
            self._last_emcy[i] = record.code
        kind = DriveEventKind.ERROR_RESET if record.is_error_reset else DriveEventKind.EMCY
        self._push(
            EmcyEvent(
                kind,
                i,
                self.drives[i].node_id,
                self._clock(),
                f"EMCY 0x{record.code:04X} {record.name} "
                f"(error register 0x{record.error_register:02X})",
                record.code,
                record.error_register,
                record.vendor,
            )
        )

    def _state_changed(self, i: int, state: Cia402State | None, statusword: int) -> None:
        previous = DRIVE_STATE_OF[self.cia402_states[i]]
        self.cia402_states[i] = state
        new = DRIVE_STATE_OF[state]
        self.states[i] = new
        faulted = bool(statusword & od.SW_FAULT)
        name = state.value if state is not None else "invalid statusword"
        self._push(
            StateEvent(
                DriveEventKind.STATUSWORD_FAULT if faulted else DriveEventKind.STATE_CHANGED,
                i,
                self.drives[i].node_id,
                self._clock(),
                f"{name} (statusword 0x{statusword:04X})",
                previous,
                new,
                name,
                statusword,
            )
        )

    def _heartbeat_lost(self, i: int, silent_for_s: float) -> None:
        self._hb_lost[i] = True
        self._push(
            HeartbeatEvent(
                DriveEventKind.HEARTBEAT_LOST,
                i,
                self.drives[i].node_id,
                self._clock(),
                f"no heartbeat for {silent_for_s * 1000:.0f} ms "
                f"(timeout {self._hb_timeout_s * 1000:.0f} ms)",
                silent_for_s,
                self._hb_timeout_s,
            )
        )

    def _push(self, event: DriveEvent) -> None:
        with self._events_lock:
            if len(self._events) >= MAX_QUEUED_EVENTS:
                self.events_lost += 1
            else:
                self._events.append(event)
            self.events_pending = True

    # ------------------------------------------------------------------ blocking phases
    def _nmt(self, command: NmtCommand, node: int) -> None:
        self._send(
            can.Message(
                arbitration_id=od.COB_NMT, data=bytes([int(command), node]), is_extended_id=False
            )
        )

    def _bringup_listener(self, msg: can.Message) -> None:
        """Frames seen by the SDO session's notifier thread: heartbeats, boot-up, EMCY."""
        code = self._route.get(msg.arbitration_id, -1)
        if code >= 0 and code >> 8 != _KIND_TPDO:
            self._dispatch(msg)

    def _wait_nodes(self, condition: Callable[[int], bool], timeout_s: float, what: str) -> None:
        """Wait until ``condition(joint)`` holds for every drive, sending the heartbeat."""
        end = self._clock() + timeout_s
        while True:
            missing = [d for i, d in enumerate(self.drives) if not condition(i)]
            if not missing:
                return
            now = self._clock()
            if now >= end:
                names = ", ".join(f"node {d.node_id} ({d.name})" for d in missing)
                raise ProtocolError(f"{names}: no {what} within {timeout_s:.2f} s")
            time.sleep(NMT_POLL_S)

    def check_plans(self) -> None:
        """Raise ConfigError for the first drive whose plan cannot work (before any frame)."""
        for plan in self.plans:
            if plan.problems:
                raise plan.problems[0]
            if plan.missing:
                listed = "; ".join(str(m) for m in plan.missing)
                raise ConfigError(
                    self.site_file,
                    f"{plan.key}.eds",
                    plan.eds.source,
                    f"an EDS with the objects bring-up needs on node {plan.node_id} "
                    f"({plan.drive.name}); missing: {listed}",
                )

    @property
    def warnings(self) -> list[str]:
        """Every fallback and note of the plans (and the bus), for the bring-up report."""
        out = list(self.notes)
        off = [
            f"node {d.node_id}" for i, d in enumerate(self.drives) if self.timestamps_off_model[i]
        ]
        if off and not self._echo:
            out.append(
                f"{', '.join(off)}: TPDOs arrived sooner after their SYNC than the bus allows at "
                f"{self._bitrate()} bit/s (the receive timestamps are not a wire's: a virtual "
                "bus, an emulator in lockstep, an adapter's own clock); which SYNC each answers "
                "is told by the drive's order alone"
            )
        if self.heartbeat.fallback_reason:
            out.append(
                "the master's heartbeat during bring-up comes from a thread, not the kernel: "
                + self.heartbeat.fallback_reason
            )
        for plan in self.plans:
            who = f"node {plan.node_id} ({plan.drive.name})"
            out += [f"{who}: {f}" for f in plan.fallbacks]
            out += [f"{who}: {n}" for n in plan.notes]
        return out

    def bring_up(self) -> None:
        """Reset, check, configure, start and enable every drive (blocking, before any job).

        Every drive is checked (identity, device type, modes, limits) before any is
        written to. The master's heartbeat runs on its own thread throughout. If any step
        fails, every drive is put back to pre-operational with zero torque and its
        heartbeat consumer off (:meth:`abandon`), and the error is raised: SdoError,
        ConfigError (the drive disagrees with the site file), ProtocolError (no boot-up or
        heartbeat), StateTransitionError, DriveFault or BusError.
        """
        self.check_plans()
        self._cyclic = False
        self.heartbeat.start()
        try:
            self._bring_up()
        except BaseException:
            self.abandon()
            raise
        finally:
            self.heartbeat.stop()
        for text in self.warnings:
            _log.warning("bring-up: %s", text)

    def _bring_up(self) -> None:
        nodes = [d.node_id for d in self.drives]
        names = {d.node_id: d.name for d in self.drives}
        with SdoSession(
            self._bus,
            nodes,
            self.timing.sdo_timeout_s,
            self._bringup_listener,
            eds=self.eds,
            names=names,
        ) as sdo:
            self.sdo_log = sdo.log
            with self._bringup_lock:
                self._booted.clear()
            for i in range(self.n_joints):
                self.nmt_states[i] = -1
            for node in nodes:
                self._nmt(NmtCommand.RESET_COMMUNICATION, node)

            def booted(i: int) -> bool:
                with self._bringup_lock:
                    return self.drives[i].node_id in self._booted

            self._wait_nodes(
                booted, self.timing.bootup_timeout_s, "boot-up after NMT reset communication"
            )
            for plan in self.plans:  # reads only: nothing is changed before all pass
                self.readings[plan.node_id] = check_drive(sdo, plan, self.site_file)
            for plan in self.plans:
                configure_drive(
                    sdo,
                    plan,
                    timing=self.timing,
                    cycle_period_s=self.cycle_period_s,
                    echo=self._echo,
                )
                # per-mille torque is relative to what the drive holds in 0x6076
                drive = plan.drive
                rated_nm = self.readings[plan.node_id].rated_torque_nm
                self._scales[drive.joint_index] = JointScale(
                    replace(drive, rated_torque_nm=rated_nm)
                )
            self._cyclic = True
            for i in range(self.n_joints):
                self._answered[i] = self.syncs_sent  # PDOs answer the SYNCs from now on
            for node in nodes:
                self._nmt(NmtCommand.START, node)
            # Operational is confirmed by the TPDOs of the first SYNCs (PDOs flow only in
            # operational), not by waiting for a heartbeat: a lockstep emulator advances its
            # clock, and so produces heartbeats, only on SYNC.
        # the notifier is stopped: from here on only this thread reads the bus
        now = self._clock()
        for i in range(self.n_joints):
            self._hb_last_s[i] = now
            self._hb_last_tick[i] = self._tick
            self._hb_lost[i] = False
            self.controlwords[i] = int(od.ControlCommand.DISABLE_VOLTAGE)
        self.enable(reset_faults=True)

    def abandon(self) -> None:
        """After a failed step: leave the bus clean. Raises nothing.

        If PDOs flow, every drive gets zero torque and 'disable voltage' for a few cycles;
        then every drive is sent to NMT pre-operational and its heartbeat consumer
        (0x1016:1) is switched off by SDO where it answers, so that no drive is left
        enabled, half-configured as a consumer of a master that stopped, or operational.
        The master's heartbeat keeps going until the consumers are off.
        """
        self.heartbeat.start()
        try:
            if self._cyclic:
                for i in range(self.n_joints):
                    self.command_torque_nm[i] = 0.0
                    self.command_velocity_rad_s[i] = 0.0
                    self.controlwords[i] = int(od.ControlCommand.DISABLE_VOLTAGE)
                for _ in range(ABANDON_CYCLES):
                    self._begin_tick(False)
                    self.send_commands()
                    time.sleep(self.cycle_period_s)
                self._drain()
        except SmdobError as exc:
            _log.warning("abandon: zero torque not sent: %s", exc)
        self._cyclic = False
        for drive in self.drives:
            try:
                self._nmt(NmtCommand.ENTER_PRE_OPERATIONAL, drive.node_id)
            except SmdobError as exc:
                _log.warning("abandon: NMT pre-operational to node %d: %s", drive.node_id, exc)
        nodes = [
            d.node_id
            for d in self.drives
            if self.eds[d.node_id].has(od.OD_CONSUMER_HEARTBEAT_TIME, 1)
        ]
        try:
            with SdoSession(self._bus, nodes, ABANDON_SDO_TIMEOUT_S, eds=self.eds) as sdo:
                for node in nodes:
                    try:
                        sdo.write(node, od.OD_CONSUMER_HEARTBEAT_TIME, 1, 0)
                    except SdoError as exc:
                        _log.warning("abandon: %s", exc)
        except (SmdobError, can.CanError) as exc:
            _log.warning("abandon: heartbeat consumers not switched off: %s", exc)
        finally:
            self.heartbeat.stop()

    def enable(self, reset_faults: bool = False) -> None:
        """Walk every drive to operation enabled with zero commands (blocking).

        A drive in fault raises DriveFault unless ``reset_faults``. The spin drive's velocity
        command is left at 0: set command_velocity_rad_s (or call spin(True)) afterwards.
        """
        for i in range(self.n_joints):
            self.command_torque_nm[i] = 0.0
            self.command_velocity_rad_s[i] = 0.0
        self._run_until(Cia402State.OPERATION_ENABLED, reset_faults=reset_faults)

    def spin(self, on: bool) -> None:
        """Stage the configured spin velocity (or 0) on every velocity drive. Tick-safe."""
        for i, drive in enumerate(self.drives):
            if self._is_spin[i]:
                self.command_velocity_rad_s[i] = drive.spin_velocity_rad_s if on else 0.0

    def disable(self) -> None:
        """Zero the commands and walk every drive to switch on disabled (blocking).

        A drive in fault counts as disabled (its power stage is off). A drive in quick stop
        active is left to complete its quick stop (at most state_transition_timeout_s).
        """
        for i in range(self.n_joints):
            self.command_torque_nm[i] = 0.0
            self.command_velocity_rad_s[i] = 0.0
        self._run_until(Cia402State.SWITCH_ON_DISABLED, reset_faults=False)

    def fault_reset(self) -> None:
        """Reset latched faults (rising edge of controlword bit 7) until switch on disabled."""
        for i in range(self.n_joints):
            self.command_torque_nm[i] = 0.0
            self.command_velocity_rad_s[i] = 0.0
        self._run_until(Cia402State.SWITCH_ON_DISABLED, reset_faults=True)

    def _run_until(self, goal: Cia402State, *, reset_faults: bool) -> None:
        """Exchange cycles, stepping each drive's state machine, until all reach ``goal``."""
        if not self._cyclic:
            raise ProtocolError("the drives are not started (call bring_up first)")
        timeout = self.timing.state_transition_timeout_s
        started = self._clock()
        collect_s = max(self.cycle_period_s, BLOCKING_COLLECT_MIN_S)
        # loop passes are not a clock: the heartbeat thread keeps the period
        own_heartbeat = not self.heartbeat.running
        self.heartbeat.start()
        try:
            self._walk(goal, reset_faults, timeout, started, collect_s)
        finally:
            if own_heartbeat:
                self.heartbeat.stop()

    def _walk(
        self,
        goal: Cia402State,
        reset_faults: bool,
        timeout: float,
        started: float,
        collect_s: float,
    ) -> None:
        n = self.n_joints
        attempt: list[Transition | None] = [None] * n
        attempt_start = [started] * n
        resets = [0] * n
        heard = [started] * n  # when each drive's TPDO1 last came in
        next_cycle = started
        # In lockstep every cycle waits for the answers (the walk then takes as many SYNCs
        # each run), except after a cycle that lacked one: a silent drive is not waited for.
        wait_s = LOCKSTEP_ANSWER_WAIT_S if self.lockstep else collect_s
        while True:
            self._begin_tick(False)
            complete = self.collect_feedback(self._clock() + wait_s)
            if self.lockstep:
                wait_s = LOCKSTEP_ANSWER_WAIT_S if complete else collect_s
            now = self._clock()
            done = True
            for i in range(n):
                drive = self.drives[i]
                if not self.feedback_received[i]:
                    done = False
                    if now - heard[i] > timeout:
                        raise ProtocolError(
                            f"node {drive.node_id} ({drive.name}): no TPDO1 after SYNC for "
                            f"{now - heard[i]:.2f} s (mapping, transmission type or NMT state?)"
                        )
                    continue
                heard[i] = now
                state = self.cia402_states[i]
                if (
                    goal is Cia402State.SWITCH_ON_DISABLED
                    and not reset_faults
                    and state is Cia402State.FAULT
                ):
                    self.controlwords[i] = int(od.ControlCommand.DISABLE_VOLTAGE)
                    continue
                if (
                    goal is Cia402State.SWITCH_ON_DISABLED
                    and state is Cia402State.QUICK_STOP_ACTIVE
                    and now - started <= timeout
                ):
                    # a quick stop under way is let complete (a velocity drive decelerates
                    # on its quick stop ramp, 0x6085; it disables itself after, 0x605A 1..3):
                    # disable voltage would cut it short and let the spinning link coast
                    self.controlwords[i] = int(od.ControlCommand.QUICK_STOP)
                    done = False
                    continue
                word, transition = next_step(state, goal, self.controlwords[i])
                if transition is Transition.T15_FAULT_RESET and not reset_faults:
                    raise DriveFault(
                        f"node {drive.node_id} ({drive.name}) is in fault (statusword "
                        f"0x{self.statuswords[i]:04X}): it cannot be enabled before its fault is "
                        "reset"
                    )
                if transition is not None:
                    done = False
                    if now - started > WALK_TRANSITIONS * timeout:  # going round in circles
                        raise self._walk_error(i, goal, now - started, resets[i])
                    if transition is not attempt[i]:
                        attempt[i] = transition
                        attempt_start[i] = now
                        resets[i] += transition is Transition.T15_FAULT_RESET
                    elif now - attempt_start[i] > timeout:
                        raise TransitionTimeoutError(
                            drive.node_id,
                            name=drive.name,
                            transition=transition,
                            seen=state,
                            statusword=self.statuswords[i],
                            waited_s=now - attempt_start[i],
                            goal=goal,
                            cause=self._fault_cause(i, transition),
                        )
                self.controlwords[i] = word
            self.send_commands()
            if done:
                return
            next_cycle += self.cycle_period_s
            delay = next_cycle - self._clock()
            if delay > 0.0:
                time.sleep(delay)
            else:
                next_cycle = self._clock()

    def _walk_error(
        self, i: int, goal: Cia402State, waited_s: float, resets: int
    ) -> DriveFault | ProtocolError:
        """The error of a drive that did not reach ``goal`` within the walk's time."""
        drive = self.drives[i]
        state = self.cia402_states[i]
        text = (
            f"node {drive.node_id} ({drive.name}): not '{goal.value}' after {waited_s:.2f} s "
            f"(the walk allows {WALK_TRANSITIONS} transitions of "
            f"state_transition_timeout_s = {self.timing.state_transition_timeout_s:g} s); it is "
            f"'{state.value if state is not None else 'no state'}' (statusword "
            f"0x{self.statuswords[i]:04X})"
        )
        if not resets:
            return ProtocolError(text)
        code = self._last_emcy[i]
        return DriveFault(
            f"{text} and faulted again after each of {resets} fault resets (last EMCY "
            f"0x{code:04X} {od.emcy_code_name(code)}): the cause persists; clear it at the drive"
        )

    def _fault_cause(self, i: int, transition: Transition) -> str:
        """For a fault reset that does not take: the drive's last EMCY, if any."""
        code = self._last_emcy[i]
        if transition is not Transition.T15_FAULT_RESET or not code:
            return ""
        return (
            f"last EMCY 0x{code:04X} {od.emcy_code_name(code)}: the fault's cause persists; "
            "clear it at the drive"
        )

    def shutdown(self) -> None:
        """Reverse of bring-up: zero torque, disable, NMT pre-operational, heartbeat consumer off.

        Every step is attempted; the first error is raised at the end.
        """
        errors: list[BaseException] = []
        if self._cyclic:
            self.heartbeat.start()
            self.zero_torque()
            try:
                self.disable()
            except (ProtocolError, BusError, DriveFault) as exc:
                errors.append(exc)
            for drive in self.drives:
                try:
                    self._nmt(NmtCommand.ENTER_PRE_OPERATIONAL, drive.node_id)
                except BusError as exc:
                    errors.append(exc)
            self._cyclic = False
            nodes = [d.node_id for d in self.drives]
            try:
                with SdoSession(self._bus, nodes, self.timing.sdo_timeout_s, eds=self.eds) as sdo:
                    for drive in self.drives:
                        try:
                            sdo.write(drive.node_id, od.OD_CONSUMER_HEARTBEAT_TIME, 1, 0)
                        except SdoError as exc:
                            errors.append(exc)
            finally:
                self.heartbeat.stop()
        if errors:
            raise errors[0]
