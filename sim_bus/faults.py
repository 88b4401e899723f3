"""Fault injection for the emulated arm: frame drops, delays, corruption and drive faults.

A fault is a frozen spec (one dataclass per kind) with an activity window in the
emulator's clock (simulated time in lockstep, wall time since start in real time):
``start_s`` ≤ t < ``end_s``, at most ``count`` frames (None = unlimited), each matching frame
affected with probability ``rate`` (a seeded generator keeps runs deterministic).

Specs come from the ``faults:`` list of the emulator config (:func:`fault_from_section`)
or from tests (:meth:`FaultInjector.add`). The :class:`FaultInjector` is consulted by the
emulator for every frame it sends or receives; with no fault of a kind installed its check
is one attribute test (tick-safe). Installing faults swaps an immutable tuple, so a test
thread may add faults while the emulator thread runs.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Final

from smdob.schema import Section


class FaultKind(Enum):
    """The ``kind`` key of an entry of the ``faults:`` list."""

    DROP_FRAMES = "drop_frames"
    DELAY_FRAMES = "delay_frames"
    CORRUPT_PAYLOAD = "corrupt_payload"
    FREEZE_ENCODER = "freeze_encoder"
    DRIVE_FAULT = "drive_fault"
    STOP_HEARTBEAT = "stop_heartbeat"
    BUS_OFF = "bus_off"
    REFUSE_SDO = "refuse_sdo"
    STALL_EMULATOR = "stall_emulator"


class Direction(Enum):
    """Which frames a frame fault applies to, seen from the emulator."""

    TX = "tx"
    """Frames the emulated drives send (TPDO, SDO answers, EMCY, heartbeat)."""
    RX = "rx"
    """Frames the emulator receives from the master (SYNC, RPDO, SDO requests, NMT)."""
    BOTH = "both"


@dataclass(frozen=True, slots=True)
class Window:
    """When a fault is active and how many frames it may affect."""

    start_s: float = 0.0
    end_s: float = math.inf
    count: int | None = None
    rate: float = 1.0

    def contains(self, t_s: float) -> bool:
        """Whether ``t_s`` lies in [start_s, end_s)."""
        return self.start_s <= t_s < self.end_s


@dataclass(frozen=True, slots=True)
class DropFrames:
    """Drop frames with COB-id ``cob_id`` (never delivered)."""

    cob_id: int
    window: Window = Window()
    direction: Direction = Direction.BOTH


@dataclass(frozen=True, slots=True)
class DelayFrames:
    """Deliver frames with COB-id ``cob_id`` ``delay_s`` later (emulator clock)."""

    cob_id: int
    delay_s: float
    window: Window = Window()
    direction: Direction = Direction.BOTH


@dataclass(frozen=True, slots=True)
class CorruptPayload:
    """XOR the first bytes of frames with ``cob_id`` with ``xor_mask``; ``length`` forces the DLC.

    The CAN CRC covers the corrupted payload (the corruption is "behind" the CRC, as a
    faulty node would send it), so receivers see a valid frame with wrong content.
    """

    cob_id: int
    xor_mask: bytes = b"\xff"
    length: int | None = None
    window: Window = Window()
    direction: Direction = Direction.BOTH


@dataclass(frozen=True, slots=True)
class FreezeEncoder:
    """Drive ``node`` keeps reporting the position it read at ``window.start_s``."""

    node: int
    window: Window = Window()


@dataclass(frozen=True, slots=True)
class DriveFaultAt:
    """Drive ``node`` detects an internal fault with EMCY ``emcy_code`` at ``at_s``."""

    node: int
    at_s: float
    emcy_code: int = 0x5441


@dataclass(frozen=True, slots=True)
class StopHeartbeat:
    """Drive ``node`` stops producing heartbeats during the window (its PDOs continue)."""

    node: int
    window: Window = Window()


@dataclass(frozen=True, slots=True)
class BusOff:
    """Drive ``node`` goes bus-off: it neither sends nor receives during the window.

    Its application keeps running (its watchdogs see the silence). When the window ends it
    rejoins the bus and sends EMCY 0x8140 "recovered from bus off".
    """

    node: int
    window: Window = Window()


@dataclass(frozen=True, slots=True)
class RefuseSdo:
    """Drive ``node`` aborts SDO transfers of ``index`` (sub-index ``subindex`` or any)."""

    node: int
    index: int
    abort_code: int = 0x08000022
    subindex: int | None = None
    window: Window = Window()


@dataclass(frozen=True, slots=True)
class StallEmulator:
    """The whole emulator stops for ``duration_s`` at ``at_s`` (real-time mode only).

    It neither reads nor answers nor runs its timers meanwhile, as when the operating
    system deschedules the emulator's process; frames the master sends meanwhile wait in
    the socket. The plant's physics does not stop: at the end the plant is advanced over
    the stall under the torques latched before it. This is a fault of the test rig, not
    of a drive; it is there to test the master's handling of a feedback gap followed by
    a backlog.
    """

    at_s: float
    duration_s: float


FrameFault = DropFrames | DelayFrames | CorruptPayload
FaultSpec = (
    DropFrames
    | DelayFrames
    | CorruptPayload
    | FreezeEncoder
    | DriveFaultAt
    | StopHeartbeat
    | BusOff
    | RefuseSdo
    | StallEmulator
)

FRAME_PASS: Final = 0
FRAME_DROP: Final = 1
FRAME_DELAY: Final = 2
FRAME_CORRUPT: Final = 3


class _Active:
    """A spec with its use counter."""

    __slots__ = ("spec", "used")

    def __init__(self, spec: FaultSpec) -> None:
        self.spec = spec
        self.used = 0


class FaultInjector:
    """The faults installed in one emulator and the per-frame decisions they make.

    Called from the emulator thread only, except :meth:`add` / :meth:`clear` (any thread).
    """

    __slots__ = ("_rng", "by_node", "fired", "frame_faults", "timed_faults")

    def __init__(self, specs: Sequence[FaultSpec] = (), seed: int = 0) -> None:
        self._rng = random.Random(seed)
        self.frame_faults: tuple[_Active, ...] = ()
        self.by_node: tuple[_Active, ...] = ()
        self.timed_faults: tuple[_Active, ...] = ()
        self.fired: list[tuple[float, FaultSpec]] = []
        for spec in specs:
            self.add(spec)

    def add(self, spec: FaultSpec) -> None:
        """Install ``spec`` (takes effect at the emulator's next frame or tick)."""
        active = _Active(spec)
        if isinstance(spec, DropFrames | DelayFrames | CorruptPayload):
            self.frame_faults = (*self.frame_faults, active)
        elif isinstance(spec, DriveFaultAt | StallEmulator):
            self.timed_faults = (*self.timed_faults, active)
        else:
            self.by_node = (*self.by_node, active)

    def clear(self) -> None:
        """Remove every fault."""
        self.frame_faults = ()
        self.by_node = ()
        self.timed_faults = ()

    def _take(self, active: _Active, window: Window, t_s: float) -> bool:
        if not window.contains(t_s):
            return False
        if window.count is not None and active.used >= window.count:
            return False
        if window.rate < 1.0 and self._rng.random() >= window.rate:
            return False
        active.used += 1
        return True

    def frame_action(
        self, cob_id: int, data: bytes | bytearray, t_s: float, tx: bool
    ) -> tuple[int, float, bytes | bytearray]:
        """What to do with one frame: (FRAME_* action, delay in s, possibly altered data).

        The first matching fault decides. Tick-safe when no frame fault is installed (the
        caller tests :attr:`frame_faults` first).
        """
        for active in self.frame_faults:
            spec = active.spec
            if not isinstance(spec, DropFrames | DelayFrames | CorruptPayload):
                continue
            if spec.cob_id != cob_id:
                continue
            if spec.direction is not Direction.BOTH and (spec.direction is Direction.TX) != tx:
                continue
            if not self._take(active, spec.window, t_s):
                continue
            self.fired.append((t_s, spec))
            if isinstance(spec, DropFrames):
                return FRAME_DROP, 0.0, data
            if isinstance(spec, DelayFrames):
                return FRAME_DELAY, spec.delay_s, data
            return FRAME_CORRUPT, 0.0, corrupt(data, spec.xor_mask, spec.length)
        return FRAME_PASS, 0.0, data

    def node_active(
        self, kind: type[FreezeEncoder | StopHeartbeat | BusOff], node: int, t_s: float
    ) -> bool:
        """Whether a window fault of ``kind`` is active on ``node`` at ``t_s``."""
        for active in self.by_node:
            spec = active.spec
            if type(spec) is kind and spec.node == node and spec.window.contains(t_s):
                return True
        return False

    def sdo_refusal(self, node: int, index: int, subindex: int, t_s: float) -> int | None:
        """The abort code with which ``node`` must refuse an SDO on index:subindex, if any."""
        for active in self.by_node:
            spec = active.spec
            if (
                isinstance(spec, RefuseSdo)
                and spec.node == node
                and spec.index == index
                and (spec.subindex is None or spec.subindex == subindex)
                and self._take(active, spec.window, t_s)
            ):
                self.fired.append((t_s, spec))
                return spec.abort_code
        return None

    def due_drive_faults(self, t_s: float) -> list[DriveFaultAt]:
        """The drive faults whose time has come (each returned once)."""
        due: list[DriveFaultAt] = []
        for active in self.timed_faults:
            spec = active.spec
            if isinstance(spec, DriveFaultAt) and active.used == 0 and t_s >= spec.at_s:
                active.used = 1
                self.fired.append((t_s, spec))
                due.append(spec)
        return due

    def due_stall_s(self, t_s: float) -> float:
        """The duration of a :class:`StallEmulator` whose time has come (each once), or 0."""
        for active in self.timed_faults:
            spec = active.spec
            if isinstance(spec, StallEmulator) and active.used == 0 and t_s >= spec.at_s:
                active.used = 1
                self.fired.append((t_s, spec))
                return spec.duration_s
        return 0.0


def corrupt(data: bytes | bytearray, xor_mask: bytes, length: int | None) -> bytes:
    """``data`` with its first bytes XORed with ``xor_mask``, then cut or zero-padded."""
    out = bytearray(data)
    for i in range(min(len(out), len(xor_mask))):
        out[i] ^= xor_mask[i]
    if length is not None:
        out = out[:length].ljust(length, b"\x00")
    return bytes(out)


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


def _window(section: Section) -> Window:
    start = section.float("start_s", 0.0, min_value=0.0, unit="s")
    end = section.float("end_s", math.inf, unit="s") if section.has("end_s") else math.inf
    if end <= start:
        raise section.error("end_s", end, f"a time after start_s = {start} s")
    count = section.int("count", min_value=1) if section.has("count") else None
    rate = section.float("rate", 1.0, min_value=0.0, max_value=1.0, min_exclusive=True)
    return Window(start, end, count, rate)


def _bytes(section: Section, key: str, default: bytes) -> bytes:
    if not section.has(key):
        return default
    value = section.raw(key)
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 0xFF:
        return bytes((value,))
    if (
        isinstance(value, list)
        and value
        and all(isinstance(b, int) and not isinstance(b, bool) and 0 <= b <= 0xFF for b in value)
    ):
        return bytes(value)
    raise section.error(key, value, "a byte (0..255) or a non-empty list of bytes")


def fault_from_section(section: Section) -> FaultSpec:
    """One entry of the ``faults:`` list. Keys by kind:

    - all frame faults: ``cob_id``, ``direction`` (tx/rx/both), window keys ``start_s``,
      ``end_s``, ``count``, ``rate``; ``delay_frames`` adds ``delay_s``; ``corrupt_payload``
      adds ``xor_mask`` (byte or list of bytes) and ``length``.
    - ``freeze_encoder``, ``stop_heartbeat``, ``bus_off``: ``node`` + window keys.
    - ``drive_fault``: ``node``, ``at_s``, ``emcy_code``.
    - ``refuse_sdo``: ``node``, ``index``, ``subindex``, ``abort_code`` + window keys.
    - ``stall_emulator``: ``at_s``, ``duration_s`` (real-time emulator only).
    """
    kind = section.enum("kind", FaultKind)
    spec: FaultSpec
    if kind in (FaultKind.DROP_FRAMES, FaultKind.DELAY_FRAMES, FaultKind.CORRUPT_PAYLOAD):
        cob_id = section.int("cob_id", min_value=0, max_value=0x7FF)
        direction = section.enum("direction", Direction, Direction.BOTH)
        window = _window(section)
        if kind is FaultKind.DROP_FRAMES:
            spec = DropFrames(cob_id, window, direction)
        elif kind is FaultKind.DELAY_FRAMES:
            delay = section.float("delay_s", min_value=0.0, min_exclusive=True, unit="s")
            spec = DelayFrames(cob_id, delay, window, direction)
        else:
            mask = _bytes(section, "xor_mask", b"\xff")
            length = (
                section.int("length", min_value=0, max_value=8) if section.has("length") else None
            )
            spec = CorruptPayload(cob_id, mask, length, window, direction)
    elif kind is FaultKind.DRIVE_FAULT:
        spec = DriveFaultAt(
            section.int("node", min_value=1, max_value=127),
            section.float("at_s", min_value=0.0, unit="s"),
            section.int("emcy_code", 0x5441, min_value=1, max_value=0xFFFF),
        )
    elif kind is FaultKind.STALL_EMULATOR:
        spec = StallEmulator(
            section.float("at_s", min_value=0.0, unit="s"),
            section.float("duration_s", min_value=0.0, min_exclusive=True, unit="s"),
        )
    elif kind is FaultKind.REFUSE_SDO:
        node = section.int("node", min_value=1, max_value=127)
        index = section.int("index", min_value=0, max_value=0xFFFF)
        sub = (
            section.int("subindex", min_value=0, max_value=0xFF)
            if section.has("subindex")
            else None
        )
        code = section.int("abort_code", 0x08000022, min_value=1, max_value=0xFFFFFFFF)
        spec = RefuseSdo(node, index, code, sub, _window(section))
    else:
        node = section.int("node", min_value=1, max_value=127)
        window = _window(section)
        if kind is FaultKind.FREEZE_ENCODER:
            spec = FreezeEncoder(node, window)
        elif kind is FaultKind.STOP_HEARTBEAT:
            spec = StopHeartbeat(node, window)
        else:
            spec = BusOff(node, window)
    section.finish()
    return spec


def faults_from_list(section: Section, key: str = "faults") -> tuple[FaultSpec, ...]:
    """The ``faults:`` list of the emulator section (absent or empty = no faults)."""
    if not section.has(key):
        return ()
    raw = section.raw(key)
    if raw is None or raw == []:
        return ()
    return tuple(fault_from_section(s) for s in section.sections(key))
