"""One emulated CiA 402 drive: NMT slave, SDO server, PDOs, heartbeat, EMCY, state machine.

The drive is a passive object driven by :class:`sim_bus.emulator.ArmEmulator`, which owns
the bus, the clock and the plant. Every entry point takes the emulator clock ``now_s`` and
appends the frames the drive wants to send to :attr:`EmulatedDrive.outbox` as
``(cob_id, payload)``; the emulator applies fault injection and bus timing to them.

Behaviour (CiA 301 / CiA 402, as on real drives):

- NMT: boot-up frame, pre-operational / operational / stopped, reset node (all objects to
  their defaults, CiA 402 state machine restarts) and reset communication (0x1000-0x1FFF).
  SDO is served in pre-operational and operational, PDOs only in operational.
- PDOs are processed per the mapping in 0x1600 / 0x1A00 (dynamic mapping: disable the PDO
  through bit 31 of its COB-id, set the count to 0, write the entries, set the count,
  re-enable). RPDO transmission types 0-240 are latched and applied at the next SYNC,
  254/255 at once. TPDO types 1-240 are sent every n-th SYNC, 0 and 254/255 when the
  mapped data change.
- Heartbeat producer (0x1017), consumer of the master (0x1016 sub 1), RPDO timeout
  (manufacturer object 0x2010, counted while operation is enabled): on loss the drive
  sends EMCY 0x8130 / 0x8250 and applies 0x6007 (1 fault, 2 disable voltage, 3 quick stop).
- Modes CST (10) and CSV (9); target torque in per-mille of 0x6076 clamped to 0x6072;
  the spin drive runs :class:`~sim_bus.plant.SpinVelocityLoop` on its CSV target.
  Software position limit 0x607D (disabled when min >= max) and max speed 0x6080 are
  monitored while operation is enabled: exceeding them is a fault with EMCY 0x8612 /
  0x8400. Quick stop of a torque drive removes the torque at once; the spin drive brakes
  on its velocity loop, its set point ramped to zero at the quick stop deceleration
  0x6085; then, for 0x605A in 0..3, switch on disabled. A fault of the spin drive in CSV
  decelerates the same way during its fault reaction (as 0x605E = 2, quick stop ramp),
  then enters Fault; a torque drive's fault reaction removes the torque at once.
- Dynamic braking: whenever a joint's power stage is off (any state but operation
  enabled, quick stop and fault reaction included), the motor's windings are shorted, as
  a servo amplifier's dynamic brake does, and the joint feels the viscous torque
  −b·q̇ with b ≈ Kt²/R of its motor (:data:`DYNAMIC_BRAKE_NM_S_RAD`, docs/MODEL.md §12).
  The object dictionary's torque actual reads 0 then (the brake current does not pass
  the drive's current sensors).

The per-SYNC path (:meth:`EmulatedDrive.on_sync`, :meth:`poll`) uses pre-compiled structs
and dict lookups and allocates only its output payloads; SDO handling allocates and is
event handling.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import struct
from collections.abc import Callable
from typing import Final

import canopen
from canopen.objectdictionary import ODVariable

from drivers.cia402 import objects as o
from drivers.config import DriveConfig, DriveRole
from sim_bus.object_dictionary import (
    ABORT_CANNOT_MAP,
    ABORT_DEVICE_STATE,
    ABORT_INVALID_VALUE,
    ABORT_NO_OBJECT,
    ABORT_PDO_LENGTH,
    STRUCT_CHAR,
    NodeDefaults,
    ObjectStore,
    SdoAbortError,
    key_of,
    load_dictionary,
    supported_modes_bits,
)
from sim_bus.plant import ArmPlant, SpinVelocityLoop
from sim_bus.sdo_server import SdoServer

S = o.Cia402State
C = o.ControlCommand
TWO_PI: Final = 2.0 * math.pi
_EPS_S: Final = 1e-9
I32_MIN: Final = -(1 << 31)
I32_MAX: Final = (1 << 31) - 1
SW_FOLLOWS_COMMAND: Final = 1 << 12
"""Statusword bit 12 in CST/CSV: the drive follows the command value."""
SPIN_STOPPED_RAD_S: Final = 0.5
"""Below this speed a quick stop of the spin drive counts as completed."""
QUICK_STOP_DECEL_REV_S2: Final = 50.0
"""The emulated drives' quick stop deceleration 0x6085 (rev/s²; the object holds it in
counts/s²): the spin drive stops from 10 rev/s in 0.2 s."""
FAULT_REACTION_MAX_S: Final = 1.0
"""Longest fault reaction of the spin drive (its deceleration); then Fault in any case."""
OD_QUICK_STOP_DECELERATION: Final = 0x6085
DYNAMIC_BRAKE_NM_S_RAD: Final = {1: 0.080, 2: 0.0086, 3: 9.6e-5}
"""Viscous damping b ≈ Kt²/R (N m s/rad) of joint 1's Yaskawa SGMAH-04A, joint 2's
SGMAH-01A and joint 3's Faulhaber 2342S024CR with their windings shorted (the
amplifier's dynamic brake), by joint number; the derivation and sources are in
docs/MODEL.md §12. The spin drive brakes on its velocity loop while that runs (quick
stop, fault reaction) and dynamically once its power stage is off."""

EMCY_HEARTBEAT: Final = 0x8130
EMCY_RPDO_TIMEOUT: Final = 0x8250
EMCY_PDO_LENGTH: Final = 0x8210
EMCY_REFERENCE_LIMIT: Final = 0x8612
EMCY_VELOCITY: Final = 0x8400
EMCY_RECOVERED_BUS_OFF: Final = 0x8140

ERR_GENERIC: Final = 0x01
ERR_CURRENT: Final = 0x02
ERR_VOLTAGE: Final = 0x04
ERR_TEMPERATURE: Final = 0x08
ERR_COMMUNICATION: Final = 0x10
ERR_PROFILE: Final = 0x20
ERR_MANUFACTURER: Final = 0x80


def _k(index: int, sub: int = 0) -> int:
    return (index << 8) | sub


K_CW: Final = _k(o.OD_CONTROLWORD)
K_SW: Final = _k(o.OD_STATUSWORD)
K_MODE: Final = _k(o.OD_MODES_OF_OPERATION)
K_MODE_DISPLAY: Final = _k(o.OD_MODES_OF_OPERATION_DISPLAY)
K_POS: Final = _k(o.OD_POSITION_ACTUAL)
K_VEL: Final = _k(o.OD_VELOCITY_ACTUAL)
K_TARGET_TORQUE: Final = _k(o.OD_TARGET_TORQUE)
K_MAX_TORQUE: Final = _k(o.OD_MAX_TORQUE)
K_RATED: Final = _k(o.OD_MOTOR_RATED_TORQUE)
K_TORQUE: Final = _k(o.OD_TORQUE_ACTUAL)
K_TARGET_VEL: Final = _k(o.OD_TARGET_VELOCITY)
K_POS_MIN: Final = _k(o.OD_SOFTWARE_POSITION_LIMIT, 1)
K_POS_MAX: Final = _k(o.OD_SOFTWARE_POSITION_LIMIT, 2)
K_MAX_SPEED: Final = _k(o.OD_MAX_MOTOR_SPEED)
K_ERROR_CODE: Final = _k(o.OD_ERROR_CODE)
K_ERROR_REGISTER: Final = _k(o.OD_ERROR_REGISTER)
K_ABORT_OPTION: Final = _k(o.OD_ABORT_CONNECTION_OPTION)
K_QUICK_STOP_OPTION: Final = _k(o.OD_QUICK_STOP_OPTION)
K_QUICK_STOP_DECEL: Final = _k(OD_QUICK_STOP_DECELERATION)
K_HB_PRODUCER: Final = _k(o.OD_PRODUCER_HEARTBEAT_TIME)
K_HB_CONSUMER: Final = _k(o.OD_CONSUMER_HEARTBEAT_TIME, 1)
K_RPDO_TIMEOUT: Final = _k(o.OD_RPDO_TIMEOUT)
K_SYNC_ECHO: Final = _k(o.OD_SYNC_COUNTER_ECHO)
K_SYNC_OVERFLOW: Final = _k(o.OD_SYNC_COUNTER_OVERFLOW)
K_CYCLE_PERIOD: Final = _k(o.OD_COMM_CYCLE_PERIOD)
K_SYNC_COB: Final = _k(o.OD_COB_ID_SYNC)
K_EMCY_COB: Final = _k(o.OD_COB_ID_EMCY)
K_ERROR_COUNT: Final = _k(o.OD_PREDEFINED_ERROR_FIELD, 0)
K_RPDO_COB: Final = _k(o.OD_RPDO1_COMM, 1)
K_RPDO_TYPE: Final = _k(o.OD_RPDO1_COMM, 2)
K_TPDO_COB: Final = _k(o.OD_TPDO1_COMM, 1)
K_TPDO_TYPE: Final = _k(o.OD_TPDO1_COMM, 2)
ERROR_HISTORY_DEPTH: Final = 4

EMULATOR_IDENTITY: Final = (0x00000DB0, 0x00402001)
"""0x1018 vendor id and product code of the emulator's own EDS: only a drive built from it
gives 0x2010 (RPDO timeout) and 0x2011 (SYNC counter echo) their meaning here."""
K_NONE: Final = -1
"""Key of an internal value that is always 0 (a function the drive's EDS does not offer)."""
_HEARTBEAT_PAYLOADS: Final = {state: bytes((state.value,)) for state in o.NmtState}


def profile_for(
    drive: DriveConfig,
    serial_base: int = 0x5D0B0000,
    vendor_id: int | None = None,
    product_code: int | None = None,
    revision: int | None = None,
) -> NodeDefaults:
    """The object-dictionary defaults of the emulated drive for one site drive config."""
    cpr = drive.counts_per_rev
    rated_mnm = max(1, int(drive.rated_torque_nm * 1000.0 + 0.5))
    max_permille = min(0xFFFF, int(drive.max_torque_nm / (rated_mnm / 1000.0) * 1000.0 + 0.5))
    if math.isfinite(drive.position_min_rad) and math.isfinite(drive.position_max_rad):
        pmin = math.floor(drive.position_min_rad * cpr / TWO_PI) + drive.zero_offset_counts
        pmax = math.ceil(drive.position_max_rad * cpr / TWO_PI) + drive.zero_offset_counts
        pmin, pmax = max(I32_MIN, pmin), min(I32_MAX, pmax)
    else:
        pmin = pmax = 0  # min >= max: limit monitoring off (the spinning link)
    speed = min(0xFFFFFFFF, int(drive.velocity_max_rad_s * cpr / TWO_PI))
    if drive.role is DriveRole.SPIN_VELOCITY:
        modes: tuple[int, ...] = (
            o.OperationMode.CYCLIC_SYNC_VELOCITY,
            o.OperationMode.CYCLIC_SYNC_TORQUE,
        )
    else:
        modes = (o.OperationMode.CYCLIC_SYNC_TORQUE,)
    return NodeDefaults(
        node_id=drive.node_id,
        vendor_id=vendor_id,
        product_code=product_code,
        revision=revision,
        serial=serial_base + drive.node_id,
        device_name=f"smdob emulated CiA 402 drive ({drive.name})",
        rated_torque_mnm=rated_mnm,
        max_torque_permille=max_permille,
        counts_per_rev=cpr,
        position_min_counts=pmin,
        position_max_counts=pmax,
        max_speed_counts_s=speed,
        supported_modes=modes,
    )


def published_modes(profile: NodeDefaults, dictionary: canopen.ObjectDictionary) -> NodeDefaults:
    """``profile`` with only the modes its EDS's 0x6502 default also lists, when the EDS
    publishes 0x6502 with a default: a drive whose EDS says it lacks CST has no CST."""
    if o.OD_SUPPORTED_DRIVE_MODES not in dictionary:
        return profile
    entry = dictionary[o.OD_SUPPORTED_DRIVE_MODES]
    default = entry.default if isinstance(entry, ODVariable) else None
    if not isinstance(default, int):
        return profile
    modes = tuple(m for m in profile.supported_modes if default >> (m - 1) & 1)
    return dataclasses.replace(profile, supported_modes=modes)


def error_register_bits(code: int) -> int:
    """0x1001 bits for EMCY ``code`` (generic bit always, plus the class bit)."""
    bits = ERR_GENERIC
    top = code >> 12
    if top == 0x2:
        bits |= ERR_CURRENT
    elif top == 0x3:
        bits |= ERR_VOLTAGE
    elif top == 0x4:
        bits |= ERR_TEMPERATURE
    elif code & 0xFF00 in (0x8100, 0x8200):
        bits |= ERR_COMMUNICATION
    elif top == 0x8:
        bits |= ERR_PROFILE
    elif top in {0x5, 0xF}:
        bits |= ERR_MANUFACTURER
    return bits


class _PdoLayout:
    """A compiled PDO mapping: struct, mapped keys, payload length."""

    __slots__ = ("get", "keys", "length", "struct")

    def __init__(self, fmt: str, keys: tuple[int, ...]) -> None:
        self.struct = struct.Struct(fmt)
        self.keys = keys
        self.length = self.struct.size
        getter = operator.itemgetter(*keys)
        if len(keys) == 1:
            self.get: Callable[[dict[int, int | str]], tuple[int | str, ...]] = lambda values: (
                getter(values),
            )
        else:
            self.get = getter


class EmulatedDrive:
    """One CiA 402 drive node of the emulated arm (see the module docstring)."""

    __slots__ = (
        "_cw_last",
        "_hb_next_s",
        "_hb_period_s",
        "_joint_speed",
        "_k_echo",
        "_k_rpdo_timeout",
        "_length_error_sent",
        "_op_since_s",
        "_reaction_ramp",
        "_reaction_since_s",
        "_rpdo_len_ok",
        "_tpdo_last",
        "_tpdo_sync_count",
        "brake_damping_nm_s_rad",
        "bus_off",
        "command_torque_nm",
        "config",
        "consumer_lost",
        "consumer_node",
        "consumer_time_s",
        "error_history",
        "fault_code",
        "frozen_counts",
        "heartbeat_muted",
        "internal_limit",
        "joint",
        "last_master_hb_s",
        "last_rpdo_s",
        "nmt",
        "node_id",
        "now_s",
        "on_routes_changed",
        "outbox",
        "pending_rpdo",
        "profile",
        "rpdo",
        "rpdo_cob",
        "rpdo_lost",
        "rpdo_sync",
        "rpdo_timeout_s",
        "sdo",
        "spin",
        "state",
        "store",
        "tpdo",
        "tpdo_cob",
        "tpdo_every",
        "values",
    )

    def __init__(
        self,
        config: DriveConfig,
        profile: NodeDefaults | None = None,
        spin: SpinVelocityLoop | None = None,
    ) -> None:
        """Build the drive from its EDS (``config.eds_file``) with the node's values
        (``profile``; not for the tick). ``spin`` is the drive's own velocity loop (the
        spin drive); without it the drive has no CSV capability in the physics.
        """
        self.config = config
        self.node_id = config.node_id
        self.joint = config.joint_index + 1
        self.brake_damping_nm_s_rad = DYNAMIC_BRAKE_NM_S_RAD.get(self.joint, 0.0)
        """b of the dynamic brake (0: none); a test may change it."""
        dictionary = load_dictionary(config.eds_file, self.node_id)
        self.profile = published_modes(
            profile if profile is not None else profile_for(config), dictionary
        )
        overrides = self.profile.overrides()
        overrides[_k(o.OD_SUPPORTED_DRIVE_MODES)] = supported_modes_bits(
            self.profile.supported_modes
        )
        overrides[K_QUICK_STOP_DECEL] = round(QUICK_STOP_DECEL_REV_S2 * config.counts_per_rev)
        if o.OD_MOTOR_RATED_TORQUE not in dictionary:
            # The rated torque is the drive's own, unpublished: its max torque in per-mille
            # of it is not rounded through whole mN m.
            overrides[K_MAX_TORQUE] = min(
                0xFFFF, round(config.max_torque_nm / config.rated_torque_nm * 1000.0)
            )
        internal = _internal(self.node_id)
        internal[K_QUICK_STOP_DECEL] = overrides[K_QUICK_STOP_DECEL]
        self.store = ObjectStore(dictionary, self.node_id, overrides, internal)
        self.values = self.store.values
        info = dictionary.device_information
        own = (info.vendor_number, info.product_number) == EMULATOR_IDENTITY
        self._k_rpdo_timeout = K_RPDO_TIMEOUT if own else K_NONE
        self._k_echo = K_SYNC_ECHO if own else K_NONE
        self.sdo = SdoServer(self.store)
        self.spin = spin
        self.outbox: list[tuple[int, bytes]] = []
        self.on_routes_changed: Callable[[], None] = _nothing
        self.now_s = 0.0
        self.nmt = o.NmtState.INITIALISING
        self.state = S.NOT_READY_TO_SWITCH_ON
        self.heartbeat_muted = False
        self.bus_off = False
        self.frozen_counts: int | None = None
        self._joint_speed = 0.0
        self._hb_next_s = 0.0
        self._install_hooks()
        self._reset_runtime()

    # ------------------------------------------------------------------ set-up

    def _install_hooks(self) -> None:
        st = self.store
        for index in (o.OD_RPDO1_MAPPING, o.OD_TPDO1_MAPPING):
            for sub in range(256):
                if st.has(index, sub):
                    st.validate[_k(index, sub)] = self._validate_mapping
                    st.after_write[_k(index, sub)] = self._pdo_changed
        for key in (K_RPDO_COB, K_TPDO_COB):
            st.validate[key] = self._validate_pdo_cob
            st.after_write[key] = self._pdo_changed
        for key in (K_RPDO_TYPE, K_TPDO_TYPE):
            st.validate[key] = self._validate_transmission_type
            st.after_write[key] = self._pdo_changed
        st.validate[K_MODE] = self._validate_mode
        st.after_write[K_MODE] = self._mode_written
        st.after_write[K_CW] = self._controlword_written
        for key in (K_TARGET_TORQUE, K_TARGET_VEL, K_MAX_TORQUE, K_RATED):
            st.after_write[key] = self._targets_written
        for key in (K_HB_PRODUCER, K_HB_CONSUMER, self._k_rpdo_timeout):
            st.after_write[key] = self._timers_written
        st.after_write[K_SYNC_COB] = self._routes_written
        st.validate[K_SYNC_OVERFLOW] = self._validate_sync_overflow
        st.validate[K_ERROR_COUNT] = self._validate_error_count
        st.after_write[K_ERROR_COUNT] = self._error_count_written

    def _reset_runtime(self) -> None:
        self.pending_rpdo: bytes | bytearray | None = None
        self.last_rpdo_s = -math.inf
        self._op_since_s = 0.0
        self._reaction_ramp = False
        self._reaction_since_s = 0.0
        self.rpdo_lost = False
        self.consumer_lost = False
        self.last_master_hb_s: float | None = None
        self.fault_code = 0
        self.internal_limit = False
        self.command_torque_nm = 0.0
        self.error_history: list[int] = []
        self._cw_last = 0
        self._tpdo_sync_count = 0
        self._tpdo_last: bytes | None = None
        self._length_error_sent = False
        self._rpdo_len_ok = True
        self._compile_pdos()
        self._read_timers()
        if self.spin is not None:
            self.spin.reset()
            self.spin.target_rad_s = 0.0

    # ------------------------------------------------------------------ NMT

    def boot(self, now_s: float) -> None:
        """Power-on / reset node: all objects to defaults, boot-up frame, pre-operational."""
        self.now_s = now_s
        self.store.reset()
        self.state = S.NOT_READY_TO_SWITCH_ON
        self._reset_runtime()
        self.state = S.SWITCH_ON_DISABLED  # self-test passed
        self._update_statusword()
        self._bootup(now_s)

    def _bootup(self, now_s: float) -> None:
        self.nmt = o.NmtState.PRE_OPERATIONAL
        self._hb_next_s = now_s + self._hb_period_s
        self.outbox.append((o.cob_heartbeat(self.node_id), b"\x00"))
        self.on_routes_changed()

    def on_nmt(self, command: int, now_s: float) -> None:
        """An NMT command addressed to this node (or broadcast)."""
        self.now_s = now_s
        if command == o.NmtCommand.START:
            self.nmt = o.NmtState.OPERATIONAL
        elif command == o.NmtCommand.STOP:
            self.nmt = o.NmtState.STOPPED
        elif command == o.NmtCommand.ENTER_PRE_OPERATIONAL:
            self.nmt = o.NmtState.PRE_OPERATIONAL
        elif command == o.NmtCommand.RESET_NODE:
            self.boot(now_s)
        elif command == o.NmtCommand.RESET_COMMUNICATION:
            self.store.reset(0x1000, 0x1FFF)
            self.pending_rpdo = None
            self._compile_pdos()
            self._read_timers()
            self.last_master_hb_s = None
            self._bootup(now_s)

    # ------------------------------------------------------------------ receive

    def on_sdo(self, data: bytes | bytearray, now_s: float) -> None:
        """An SDO request on 0x600 + n (ignored in NMT stopped)."""
        if self.nmt is o.NmtState.STOPPED:
            return
        self.now_s = now_s
        response = self.sdo.handle(data)
        if response is not None:
            self.outbox.append((o.cob_sdo_tx(self.node_id), response))

    def on_rpdo(self, data: bytes | bytearray, now_s: float) -> None:
        """RPDO1 received: latched for the next SYNC (sync types) or applied at once."""
        if self.nmt is not o.NmtState.OPERATIONAL or self.rpdo is None:
            return
        if len(data) < self.rpdo.length:
            if not self._length_error_sent:
                self._length_error_sent = True
                self._emcy(EMCY_PDO_LENGTH)
            return
        self.last_rpdo_s = now_s
        if self.rpdo_lost:
            self.rpdo_lost = False
            self._communication_recovered()
        if self.rpdo_sync:
            self.pending_rpdo = data
        else:
            self.now_s = now_s
            self._apply_rpdo(data)

    def on_heartbeat(self, node: int, now_s: float) -> None:
        """A heartbeat of ``node``; feeds the consumer if it is the monitored master."""
        if node != self.consumer_node or self.consumer_time_s <= 0.0:
            return
        self.last_master_hb_s = now_s
        if self.consumer_lost:
            self.consumer_lost = False
            self._communication_recovered()

    def on_sync(self, now_s: float, plant: ArmPlant, counter: int = 0) -> None:
        """Lockstep SYNC: latch the RPDO, sample the encoder, check limits, send TPDO1.

        ``counter``: the SYNC's counter byte (0: none). With 0x2011 = 1 and 0x1019 set, its
        three low bits go into statusword bits 14, 15 and 8 of the TPDO1 that answers it.
        In real time the emulator answers first instead (:meth:`answer_sync`, then
        :meth:`latch_sync`). Tick-safe.
        """
        if self._latch(now_s, plant):
            self.sample(plant)
            self._send_tpdo(counter)

    def answer_sync(self, counter: int = 0) -> None:
        """Real time: send the TPDO1 that answers a SYNC, packed now from the encoder values
        :meth:`read_actuals` took for the SYNC's instant (the emulator samples the plant
        there before the SYNC arrives) and the statusword as it stands. The RPDO this SYNC
        latches acts after the answer (:meth:`latch_sync`): the TPDO shows the drive at the
        SYNC's instant, before the new command. Tick-safe (one ``struct.pack``)."""
        if self.nmt is o.NmtState.OPERATIONAL:
            self._send_tpdo(counter)

    def latch_sync(self, now_s: float, plant: ArmPlant) -> None:
        """Real time, after :meth:`answer_sync`: latch the RPDO received since the last SYNC
        and check the answered sample against the position and speed limits (a violation
        faults the drive now and shows in the next TPDO). Tick-safe."""
        if not self._latch(now_s, plant):
            return
        values = self.values
        counts = values[K_POS]
        velocity = values[K_VEL]
        assert isinstance(counts, int)
        assert isinstance(velocity, int)
        self._check_limits(plant, counts, velocity)
        self._update_statusword()

    def _latch(self, now_s: float, plant: ArmPlant) -> bool:
        """A SYNC at ``now_s``: apply the RPDO received since the last one; False (the
        encoder sampled, nothing latched) when the node is not operational."""
        self.now_s = now_s
        if self.nmt is not o.NmtState.OPERATIONAL:
            self.sample(plant)
            return False
        pending = self.pending_rpdo
        if pending is not None:
            self.pending_rpdo = None
            self._apply_rpdo(pending)
        return True

    def _send_tpdo(self, counter: int) -> None:
        layout = self.tpdo
        if layout is None:
            return
        values = self.values
        if values[self._k_echo] and values[K_SYNC_OVERFLOW]:
            word = values[K_SW]
            assert isinstance(word, int)
            values[K_SW] = (word & ~o.SW_SYNC_ECHO_MASK) | o.sync_echo_bits(counter)
        payload = layout.struct.pack(*layout.get(values))
        if self.tpdo_every > 0:
            self._tpdo_sync_count += 1
            if self._tpdo_sync_count >= self.tpdo_every:
                self._tpdo_sync_count = 0
                self.outbox.append((self.tpdo_cob, payload))
        elif payload != self._tpdo_last:
            self._tpdo_last = payload
            self.outbox.append((self.tpdo_cob, payload))

    # ------------------------------------------------------------------ time

    def poll(self, now_s: float) -> None:
        """Timers at ``now_s``: heartbeat production, consumer and RPDO watchdogs, and the
        completion of fault reaction and quick stop.
        """
        self.now_s = now_s
        state = self.state  # first complete what began in the previous cycle
        if state is S.FAULT_REACTION_ACTIVE:
            if not self._reaction_ramp or (
                self._stopped() or now_s - self._reaction_since_s >= FAULT_REACTION_MAX_S
            ):
                self._reaction_ramp = False
                self.state = S.FAULT
                self._update_statusword()
        elif state is S.QUICK_STOP_ACTIVE:
            option = self.store.int_value(o.OD_QUICK_STOP_OPTION)
            if option <= 3 and self._stopped():
                self._enter(S.SWITCH_ON_DISABLED)
        if self._hb_period_s > 0.0 and now_s + _EPS_S >= self._hb_next_s:
            self._hb_next_s += self._hb_period_s
            if self._hb_next_s <= now_s + _EPS_S:
                self._hb_next_s = now_s + self._hb_period_s
            if not self.heartbeat_muted:
                self.outbox.append((o.cob_heartbeat(self.node_id), _HEARTBEAT_PAYLOADS[self.nmt]))
        last_hb = self.last_master_hb_s
        if (
            last_hb is not None
            and not self.consumer_lost
            and now_s - last_hb > self.consumer_time_s + _EPS_S
        ):
            self.consumer_lost = True
            self.last_master_hb_s = None  # monitoring restarts with the next heartbeat
            self._connection_lost(EMCY_HEARTBEAT)
        if (
            self.rpdo_timeout_s > 0.0
            and self.state is S.OPERATION_ENABLED
            and not self.rpdo_lost
            and now_s - max(self.last_rpdo_s, self._op_since_s) > self.rpdo_timeout_s + _EPS_S
        ):
            self.rpdo_lost = True
            self._connection_lost(EMCY_RPDO_TIMEOUT)

    def _stopped(self) -> bool:
        if self.spin_active:
            return self.frozen_counts is None and abs(self._joint_speed) < SPIN_STOPPED_RAD_S
        return True

    # ------------------------------------------------------------------ physics interface

    @property
    def spin_active(self) -> bool:
        """Whether the drive's own velocity loop is driving joint 3 now."""
        return (
            self.spin is not None
            and (self.state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE) or self._reaction_ramp)
            and self.values[K_MODE_DISPLAY] == o.OperationMode.CYCLIC_SYNC_VELOCITY
        )

    @property
    def torque_nm(self) -> float:
        """The torque the drive applies now in CST (0 when the power stage is off)."""
        if (
            self.state is S.OPERATION_ENABLED
            and self.values[K_MODE_DISPLAY] == o.OperationMode.CYCLIC_SYNC_TORQUE
        ):
            return self.command_torque_nm
        return 0.0

    def applied_torque_nm(self, speed_rad_s: float) -> float:
        """The torque this drive's motor puts on its joint turning at ``speed_rad_s``: the
        CST command while operation is enabled, else the dynamic brake's
        −b·``speed_rad_s`` (power stage off, windings shorted). Tick-safe (a few
        comparisons)."""
        if self.state is S.OPERATION_ENABLED:
            return self.torque_nm
        return -self.brake_damping_nm_s_rad * speed_rad_s

    @property
    def braking(self) -> bool:
        """Whether the dynamic brake acts now (power stage off, a brake fitted; not while
        the spin drive's own loop decelerates its link)."""
        return (
            self.state is not S.OPERATION_ENABLED
            and self.brake_damping_nm_s_rad > 0.0
            and not self.spin_active
        )

    def sample(self, plant: ArmPlant) -> None:
        """Read the encoder into 0x6064 / 0x606C and 0x6077; check position and speed limits."""
        counts, velocity = self.read_actuals(plant)
        self._check_limits(plant, counts, velocity)
        self._update_statusword()

    def _check_limits(self, plant: ArmPlant, counts: int, velocity: int) -> None:
        """Fault on a position outside 0x607D or a speed over 0x6080 while enabled."""
        if self.state is not S.OPERATION_ENABLED:
            return
        values = self.values
        pmin = values[K_POS_MIN]
        pmax = values[K_POS_MAX]
        assert isinstance(pmin, int)
        assert isinstance(pmax, int)
        max_speed = values[K_MAX_SPEED]
        assert isinstance(max_speed, int)
        if pmin < pmax and not pmin <= counts <= pmax:
            self.raise_fault(EMCY_REFERENCE_LIMIT)
            self.read_actuals(plant)  # torque actual is now 0
        elif abs(velocity) > max_speed:
            self.raise_fault(EMCY_VELOCITY)
            self.read_actuals(plant)

    def read_actuals(self, plant: ArmPlant) -> tuple[int, int]:
        """Update 0x6064, 0x606C, 0x6077 from the plant; return (position, velocity) counts.

        What a drive does continuously; the emulator calls it at SYNC and before SDO access.
        """
        joint = self.joint
        cpr = self.config.counts_per_rev
        if joint == 1:
            speed = plant.qd1
        elif joint == 2:
            speed = plant.qd2
        else:
            speed = plant.qd3
        values = self.values
        if self.frozen_counts is not None:
            counts = self.frozen_counts
            velocity = 0
        else:
            raw = plant.encoder_counts(joint) + self.config.zero_offset_counts
            counts = ((raw - I32_MIN) & 0xFFFFFFFF) + I32_MIN  # a 32-bit counter wraps
            velocity = max(I32_MIN, min(I32_MAX, round(speed * cpr / TWO_PI)))
        values[K_POS] = counts
        values[K_VEL] = velocity
        self._joint_speed = speed
        tau = plant.last_tau3_nm if self.spin_active else self.torque_nm
        rated = values[K_RATED]
        assert isinstance(rated, int)
        permille = round(tau * 1.0e6 / rated)
        values[K_TORQUE] = max(-32768, min(32767, permille))
        return counts, velocity

    def freeze_encoder(self, frozen: bool) -> None:
        """Start (hold the last reading) or end an encoder freeze."""
        if frozen and self.frozen_counts is None:
            value = self.values[K_POS]
            assert isinstance(value, int)
            self.frozen_counts = value
        elif not frozen:
            self.frozen_counts = None

    # ------------------------------------------------------------------ faults

    def raise_fault(self, code: int) -> None:
        """An internal fault with EMCY ``code``: torque off, fault reaction, then Fault."""
        if self.state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            return
        self.fault_code = code
        self.values[K_ERROR_CODE] = code
        self._record_error(code)
        self._enter(S.FAULT_REACTION_ACTIVE)
        self._emcy(code)

    def recovered_from_bus_off(self) -> None:
        """The node rejoined the bus after bus-off: EMCY 0x8140."""
        self._emcy(EMCY_RECOVERED_BUS_OFF)

    def _record_error(self, code: int) -> None:
        self.values[K_ERROR_REGISTER] = int(self.values[K_ERROR_REGISTER]) | error_register_bits(
            code
        )
        history = self.error_history
        history.insert(0, code)
        del history[ERROR_HISTORY_DEPTH:]
        self.values[K_ERROR_COUNT] = len(history)
        for i in range(ERROR_HISTORY_DEPTH):
            self.values[_k(o.OD_PREDEFINED_ERROR_FIELD, i + 1)] = (
                history[i] if i < len(history) else 0
            )

    def _emcy(self, code: int) -> None:
        cob = self.values[K_EMCY_COB]
        assert isinstance(cob, int)
        if cob & o.PDO_COB_ID_INVALID:
            return
        register = self.values[K_ERROR_REGISTER]
        assert isinstance(register, int)
        self.outbox.append((cob & 0x7FF, o.encode_emcy(code, register)))

    def _connection_lost(self, code: int) -> None:
        self._record_error(code)
        option = self.store.int_value(o.OD_ABORT_CONNECTION_OPTION)
        if option == o.AbortConnectionOption.FAULT:
            if self.state not in (S.FAULT, S.FAULT_REACTION_ACTIVE):
                self.fault_code = code
                self.values[K_ERROR_CODE] = code
                self._enter(S.FAULT_REACTION_ACTIVE)
            self._emcy(code)
            return
        self._emcy(code)
        if option == o.AbortConnectionOption.DISABLE_VOLTAGE:
            self._command(C.DISABLE_VOLTAGE)
        elif option == o.AbortConnectionOption.QUICK_STOP:
            self._command(C.QUICK_STOP)

    def _communication_recovered(self) -> None:
        if self.state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            return
        self.values[K_ERROR_REGISTER] = 0
        self._emcy(0x0000)

    def _clear_fault(self) -> None:
        self.fault_code = 0
        self.values[K_ERROR_CODE] = 0
        self.values[K_ERROR_REGISTER] = 0
        self._emcy(0x0000)

    # ------------------------------------------------------------------ state machine

    def _enter(self, state: o.Cia402State) -> None:
        previous = self.state
        spinning = self.spin_active
        self.state = state
        self._reaction_ramp = False
        if state is S.OPERATION_ENABLED and previous is not S.OPERATION_ENABLED:
            self._op_since_s = self.now_s
            self.rpdo_lost = False
            if self.spin is not None:
                if previous is S.QUICK_STOP_ACTIVE:
                    self.spin.ramp_rad_s2 = 0.0
                else:
                    self.spin.reset()
            self._apply_targets()
        elif state is S.QUICK_STOP_ACTIVE and self.spin is not None:
            self._ramp_spin_to_stop()
        elif state is S.FAULT_REACTION_ACTIVE and spinning:
            self._reaction_ramp = True  # spin_active again: the loop decelerates the link
            self._reaction_since_s = self.now_s
            self._ramp_spin_to_stop()
        self._update_statusword()

    def _ramp_spin_to_stop(self) -> None:
        """The spin drive's quick stop: its set point from the speed now to zero at the
        quick stop deceleration 0x6085 (counts/s²)."""
        spin = self.spin
        assert spin is not None
        decel = self.values[K_QUICK_STOP_DECEL]
        assert isinstance(decel, int)
        spin.ramp_to_stop(self._joint_speed, decel * TWO_PI / self.config.counts_per_rev)

    def _controlword(self, controlword: int) -> None:
        edge = bool(controlword & o.CW_FAULT_RESET_BIT) and not self._cw_last & o.CW_FAULT_RESET_BIT
        self._cw_last = controlword
        if self.state is S.FAULT:
            if edge:
                self._clear_fault()
                self._enter(S.SWITCH_ON_DISABLED)
            return
        self._command(o.decode_controlword(controlword & 0x7F))

    def _command(self, command: o.ControlCommand) -> None:
        state = self.state
        target: o.Cia402State | None = None
        if state is S.SWITCH_ON_DISABLED:
            if command is C.SHUTDOWN:
                target = S.READY_TO_SWITCH_ON
        elif state is S.READY_TO_SWITCH_ON:
            if command is C.SWITCH_ON:
                target = S.SWITCHED_ON
            elif command is C.ENABLE_OPERATION:
                target = S.OPERATION_ENABLED  # transitions 3 + 4
            elif command in (C.DISABLE_VOLTAGE, C.QUICK_STOP):
                target = S.SWITCH_ON_DISABLED
        elif state is S.SWITCHED_ON:
            if command is C.ENABLE_OPERATION:
                target = S.OPERATION_ENABLED
            elif command is C.SHUTDOWN:
                target = S.READY_TO_SWITCH_ON
            elif command in (C.DISABLE_VOLTAGE, C.QUICK_STOP):
                target = S.SWITCH_ON_DISABLED
        elif state is S.OPERATION_ENABLED:
            if command is C.SWITCH_ON:  # disable operation
                target = S.SWITCHED_ON
            elif command is C.SHUTDOWN:
                target = S.READY_TO_SWITCH_ON
            elif command is C.DISABLE_VOLTAGE:
                target = S.SWITCH_ON_DISABLED
            elif command is C.QUICK_STOP:
                option = self.store.int_value(o.OD_QUICK_STOP_OPTION)
                target = S.SWITCH_ON_DISABLED if option == 0 else S.QUICK_STOP_ACTIVE
        elif state is S.QUICK_STOP_ACTIVE:
            if command is C.DISABLE_VOLTAGE:
                target = S.SWITCH_ON_DISABLED
            elif (
                command is C.ENABLE_OPERATION and self.store.int_value(o.OD_QUICK_STOP_OPTION) >= 5
            ):
                target = S.OPERATION_ENABLED
        if target is not None:
            self._enter(target)

    def _update_statusword(self) -> None:
        state = self.state
        word = _STATUSWORDS[state][self.internal_limit]
        if state is S.OPERATION_ENABLED and self.values[K_MODE_DISPLAY] in (
            o.OperationMode.CYCLIC_SYNC_TORQUE,
            o.OperationMode.CYCLIC_SYNC_VELOCITY,
        ):
            word |= SW_FOLLOWS_COMMAND
        self.values[K_SW] = word

    # ------------------------------------------------------------------ commands

    def _apply_rpdo(self, data: bytes | bytearray) -> None:
        layout = self.rpdo
        if layout is None:
            return
        values = self.values
        mode_before = values[K_MODE]
        for key, value in zip(layout.keys, layout.struct.unpack_from(data), strict=True):
            values[key] = value
        if values[K_MODE] != mode_before:
            if values[K_MODE] in self.profile.supported_modes or values[K_MODE] == 0:
                values[K_MODE_DISPLAY] = values[K_MODE]
            else:
                values[K_MODE] = mode_before
        self._apply_targets()
        if K_CW in layout.keys:
            cw = values[K_CW]
            assert isinstance(cw, int)
            self._controlword(cw)

    def _apply_targets(self) -> None:
        values = self.values
        target = values[K_TARGET_TORQUE]
        limit = values[K_MAX_TORQUE]
        rated = values[K_RATED]
        assert isinstance(target, int)
        assert isinstance(limit, int)
        assert isinstance(rated, int)
        clamped = max(-limit, min(limit, target))
        self.internal_limit = clamped != target
        self.command_torque_nm = clamped * rated * 1.0e-6
        spin = self.spin
        if spin is not None:
            spin.torque_limit_nm = max(1.0e-6, limit * rated * 1.0e-6)
            if self.state not in (S.QUICK_STOP_ACTIVE, S.FAULT_REACTION_ACTIVE):
                # (in those the quick stop's ramp owns the set point)
                velocity = values[K_TARGET_VEL]
                assert isinstance(velocity, int)
                spin.target_rad_s = velocity * TWO_PI / self.config.counts_per_rev

    # ------------------------------------------------------------------ SDO hooks

    def _controlword_written(self, _var: ODVariable, value: int | str) -> None:
        assert isinstance(value, int)
        self._controlword(value)

    def _targets_written(self, _var: ODVariable, _value: int | str) -> None:
        self._apply_targets()
        self._update_statusword()

    def _validate_mode(self, var: ODVariable, value: int | str) -> None:
        if value != 0 and value not in self.profile.supported_modes:
            raise SdoAbortError(ABORT_INVALID_VALUE, var.index, var.subindex)

    def _mode_written(self, _var: ODVariable, value: int | str) -> None:
        self.values[K_MODE_DISPLAY] = value
        self._update_statusword()

    def _timers_written(self, _var: ODVariable, _value: int | str) -> None:
        self._read_timers()
        self._hb_next_s = self.now_s + self._hb_period_s
        self.last_master_hb_s = None
        self.consumer_lost = False

    def _routes_written(self, _var: ODVariable, _value: int | str) -> None:
        self.on_routes_changed()

    def _validate_sync_overflow(self, var: ODVariable, value: int | str) -> None:
        if self.values[K_CYCLE_PERIOD] != 0:  # CiA 301: only while 0x1006 is 0
            raise SdoAbortError(ABORT_DEVICE_STATE, var.index, var.subindex)

    def _validate_error_count(self, var: ODVariable, value: int | str) -> None:
        if value != 0:
            raise SdoAbortError(ABORT_INVALID_VALUE, var.index, var.subindex)

    def _error_count_written(self, _var: ODVariable, _value: int | str) -> None:
        self.error_history.clear()
        for i in range(ERROR_HISTORY_DEPTH):
            self.values[_k(o.OD_PREDEFINED_ERROR_FIELD, i + 1)] = 0

    def _read_timers(self) -> None:
        values = self.values
        hb = values[K_HB_PRODUCER]
        consumer = values[K_HB_CONSUMER]
        rpdo = values[self._k_rpdo_timeout]
        assert isinstance(hb, int)
        assert isinstance(consumer, int)
        assert isinstance(rpdo, int)
        self._hb_period_s = hb * 1.0e-3
        self.consumer_node = (consumer >> 16) & 0x7F
        self.consumer_time_s = (consumer & 0xFFFF) * 1.0e-3
        self.rpdo_timeout_s = rpdo * 1.0e-3

    # ------------------------------------------------------------------ PDO configuration

    def _comm_index(self, mapping_index: int) -> int:
        return o.OD_RPDO1_COMM if mapping_index == o.OD_RPDO1_MAPPING else o.OD_TPDO1_COMM

    def _validate_pdo_cob(self, var: ODVariable, value: int | str) -> None:
        assert isinstance(value, int)
        current = self.values[key_of(var)]
        assert isinstance(current, int)
        if value & (1 << 29) or value & 0x1FFFF800:
            raise SdoAbortError(ABORT_INVALID_VALUE, var.index, var.subindex)  # no 29-bit ids
        both_valid = not (current | value) & o.PDO_COB_ID_INVALID
        if both_valid and (current & 0x7FF) != (value & 0x7FF):
            raise SdoAbortError(ABORT_INVALID_VALUE, var.index, var.subindex)

    def _validate_transmission_type(self, var: ODVariable, value: int | str) -> None:
        assert isinstance(value, int)
        if not (value <= 240 or value in (254, 255)):
            raise SdoAbortError(ABORT_INVALID_VALUE, var.index, var.subindex)

    def _mapped_variable(self, mapping_index: int, entry: int) -> ODVariable:
        index, sub, bits = o.decode_pdo_mapping_entry(entry)
        var = self.store.variables.get(_k(index, sub))
        if var is None:
            raise SdoAbortError(ABORT_NO_OBJECT, mapping_index, 0)
        receive = mapping_index == o.OD_RPDO1_MAPPING
        allowed = var.writable if receive else var.readable
        if not var.pdo_mappable or not allowed or bits != len(var):
            raise SdoAbortError(ABORT_CANNOT_MAP, mapping_index, 0)
        return var

    def _validate_mapping(self, var: ODVariable, value: int | str) -> None:
        assert isinstance(value, int)
        index = var.index
        cob = self.values[_k(self._comm_index(index), 1)]
        assert isinstance(cob, int)
        if not cob & o.PDO_COB_ID_INVALID:
            raise SdoAbortError(ABORT_DEVICE_STATE, index, var.subindex)  # PDO must be disabled
        count = self.values[_k(index, 0)]
        if var.subindex == 0:
            total = 0
            for sub in range(1, value + 1):
                entry = self.values[_k(index, sub)]
                assert isinstance(entry, int)
                try:
                    total += len(self._mapped_variable(index, entry))
                except SdoAbortError as abort:
                    raise SdoAbortError(abort.code, index, 0) from abort
            if total > 64:
                raise SdoAbortError(ABORT_PDO_LENGTH, index, 0)
            return
        if count != 0:
            raise SdoAbortError(ABORT_DEVICE_STATE, index, var.subindex)  # set the count to 0 first
        if value != 0:
            try:
                self._mapped_variable(index, value)
            except SdoAbortError as abort:
                raise SdoAbortError(abort.code, index, var.subindex) from abort

    def _pdo_changed(self, _var: ODVariable, _value: int | str) -> None:
        self._compile_pdos()
        self.on_routes_changed()

    def _layout(self, mapping_index: int) -> _PdoLayout | None:
        values = self.values
        count = values[_k(mapping_index, 0)]
        assert isinstance(count, int)
        fmt = "<"
        keys: list[int] = []
        for sub in range(1, count + 1):
            entry = values[_k(mapping_index, sub)]
            assert isinstance(entry, int)
            index, subindex, _bits = o.decode_pdo_mapping_entry(entry)
            var = self.store.variables[_k(index, subindex)]
            fmt += STRUCT_CHAR[var.data_type or 0]
            keys.append(key_of(var))
        return _PdoLayout(fmt, tuple(keys)) if keys else None

    def _compile_pdos(self) -> None:
        values = self.values
        rcob = values[K_RPDO_COB]
        tcob = values[K_TPDO_COB]
        rtype = values[K_RPDO_TYPE]
        ttype = values[K_TPDO_TYPE]
        assert isinstance(rcob, int)
        assert isinstance(tcob, int)
        assert isinstance(rtype, int)
        assert isinstance(ttype, int)
        self.rpdo = None if rcob & o.PDO_COB_ID_INVALID else self._layout(o.OD_RPDO1_MAPPING)
        self.rpdo_cob = None if self.rpdo is None else rcob & 0x7FF
        self.rpdo_sync = rtype <= 240
        self.tpdo = None if tcob & o.PDO_COB_ID_INVALID else self._layout(o.OD_TPDO1_MAPPING)
        self.tpdo_cob = tcob & 0x7FF
        self.tpdo_every = ttype if 1 <= ttype <= 240 else 0
        self._tpdo_sync_count = 0
        self._tpdo_last = None
        self._length_error_sent = False

    @property
    def sync_cob(self) -> int:
        """The COB-id this drive takes as SYNC (0x1005)."""
        value = self.values[K_SYNC_COB]
        assert isinstance(value, int)
        return value & 0x7FF

    @property
    def cycle_period_s(self) -> float:
        """0x1006 in seconds (0 = not set)."""
        value = self.values[K_CYCLE_PERIOD]
        assert isinstance(value, int)
        return value * 1.0e-6


_STATUSWORDS: Final = {
    state: (o.statusword_for(state), o.statusword_for(state, internal_limit=True))
    for state in o.Cia402State
}
"""statusword_for(state, internal_limit=...) of every state, indexed [state][internal_limit]."""


def _nothing() -> None:
    return None


def _internal(node_id: int) -> dict[int, int | str]:
    """The values the drive's behaviour needs whatever its EDS publishes (CiA defaults).

    A drive whose EDS lacks one of these still behaves: it has a rated torque, a SYNC
    COB-id, an abort connection option (1: fault), no RPDO timeout and no echo.
    """
    values: dict[int, int | str] = dict.fromkeys(
        (
            K_NONE,
            K_ERROR_REGISTER,
            K_ERROR_CODE,
            K_MODE_DISPLAY,
            K_VEL,
            K_HB_CONSUMER,
            K_SYNC_OVERFLOW,
            K_CYCLE_PERIOD,
            K_ERROR_COUNT,
            K_RPDO_TIMEOUT,
            K_SYNC_ECHO,
            K_TARGET_VEL,
            K_TARGET_TORQUE,
            K_TORQUE,
        ),
        0,
    )
    values |= {_k(o.OD_PREDEFINED_ERROR_FIELD, i + 1): 0 for i in range(ERROR_HISTORY_DEPTH)}
    values[K_SYNC_COB] = o.COB_SYNC
    values[K_EMCY_COB] = o.COB_EMCY_BASE + node_id
    values[K_ABORT_OPTION] = int(o.AbortConnectionOption.FAULT)
    values[K_QUICK_STOP_OPTION] = 2
    for key in (K_RATED, K_MAX_TORQUE, K_POS_MIN, K_POS_MAX, K_MAX_SPEED):
        values[key] = 0  # the node's own values come from NodeDefaults.overrides()
    return values
