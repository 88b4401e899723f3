"""Where the real-time emulator's SYNC answer goes, and what the options would save.

Thread-less, in one process, the emulator in real-time mode (three operational drives,
TPDO1 on every SYNC), paced at 1 kHz by a busy wait:

* ``answer``: from the SYNC's (simulated) receipt to its three TPDOs queued in the bus
  timing model, as the emulator logs it (:attr:`ArmEmulator.answers`): the TPDOs packed
  from the sample the drives took at the pre-advance;
* ``sync_handling``: the whole :meth:`ArmEmulator.process` of the SYNC, the answer and
  what follows it (the plant brought to the receipt, the drives' timers, the RPDOs
  latched, the limits checked);
* ``pre_advance``: :meth:`ArmEmulator.pre_advance`, :data:`sim_bus.emulator.PRE_ADVANCE_LEAD`
  of a period before the SYNC, off the receive path (the period's integration up to the
  SYNC's instant, the drives' samples there, their timers);
* ``plant_1ms``: ``ArmPlant.advance`` over a whole 1 ms period (4 substeps), which was on
  the answer path before the answer came first.

``--numba`` (needs numba installed, which the project does not depend on): the same RK4
step compiled with numba ``njit``, checked bit for bit against ``ArmPlant.advance`` over
``--ticks`` periods, and timed; plus its compile time.

``--udp`` (inside ``tools/netns-run``): the receive cost per frame on python-can's
``udp_multicast``, python-can's ``recv`` against :mod:`drivers.udp_multicast_io`'s lean receiver,
and the lean receiver's cost of a read just after the emulator sent a frame of its own
(which the kernel's socket filter keeps out: the read finds nothing), in alternating
blocks of the same run.

    .venv/bin/python bench/emulator_answer.py [--ticks 5000] [--numba] [--json]
    tools/netns-run .venv/bin/python bench/emulator_answer.py --udp [--json]
"""

from __future__ import annotations

import argparse
import gc
import importlib
import json
import math
import platform
import sys
import time
import uuid
from collections.abc import Callable

import can

from drivers.cia402 import objects as o
from drivers.udp_multicast_io import lean_udp_multicast
from sim_bus.answer_timing import AnswerTimes
from sim_bus.config import EmulatorConfig, TimingMode
from sim_bus.emulator import PRE_ADVANCE_LEAD, ArmEmulator
from sim_bus.plant import ArmPlant

PERIOD_S = 0.001


def _us(sorted_ns: list[int], p: float) -> float:
    """Nearest-rank percentile of sorted ns values, in µs, rounded to 0.1."""
    idx = min(len(sorted_ns) - 1, max(0, math.ceil(p / 100.0 * len(sorted_ns)) - 1))
    return round(sorted_ns[idx] / 1000.0, 1)


def _describe(samples: list[int]) -> dict[str, float]:
    samples.sort()
    return {"p50_us": _us(samples, 50), "p99_us": _us(samples, 99), "n": float(len(samples))}


def _busy_until(t_s: float) -> None:
    while time.perf_counter() < t_s:
        pass


def answer_path(ticks: int) -> dict[str, object]:
    """The answer and its parts, thread-less (see the module docstring)."""
    channel = f"emulator_answer-{uuid.uuid4().hex}"
    ebus = can.Bus(interface="virtual", channel=channel)
    sink = can.Bus(interface="virtual", channel=channel)
    emu = ArmEmulator(ebus, EmulatorConfig(timing=TimingMode.REALTIME))
    sync = can.Message(arbitration_id=o.COB_SYNC, data=b"\x01", is_extended_id=False)
    handling: list[int] = []
    pre: list[int] = []
    clock = time.perf_counter_ns
    try:
        emu.boot()
        for node in (1, 2, 3):  # TPDO1 transmission type 1 (every SYNC), then operational
            request = [0x2F, 0x00, 0x18, 0x02, 0x01, 0, 0, 0]
            emu.process(can.Message(arbitration_id=0x600 + node, data=request))
        emu.process(can.Message(arbitration_id=o.COB_NMT, data=[1, 0], is_extended_id=False))
        gc.collect()
        gc.freeze()
        next_s = time.perf_counter() + PERIOD_S
        for k in range(ticks + 200):
            if k == 200:
                emu.answers = AnswerTimes()  # from here on
            _busy_until(next_s - PRE_ADVANCE_LEAD * PERIOD_S)
            t0 = clock()
            with emu.lock:
                emu.pre_advance(emu._clock())
            t1 = clock()
            _busy_until(next_s)
            sync.timestamp = time.time()
            t2 = clock()
            emu.process(sync)
            t3 = clock()
            emu.deliver_due(emu._clock() + 0.01)
            while sink.recv(0.0) is not None:
                pass
            if k >= 200:
                pre.append(t1 - t0)
                handling.append(t3 - t2)
            next_s += PERIOD_S
        answers = emu.answers.summary_us()
        sampled_late = emu.stats.syncs_sampled_late
    finally:
        gc.unfreeze()
        sink.shutdown()
        ebus.shutdown()
    plant = ArmPlant()
    whole: list[int] = []
    for k in range(ticks):
        tau1 = 0.2 * math.sin(0.01 * k)
        t0 = clock()
        plant.advance(PERIOD_S, tau1, 0.05, 0.001)
        whole.append(clock() - t0)
    return {
        "bench": "emulator_answer",
        "measure": "answer_path",
        "answer": {
            "p50_us": answers["answer_p50_us"],
            "p99_us": answers["answer_p99_us"],
            "n": answers["answers"],
        },
        "syncs_sampled_late": float(sampled_late),
        "sync_handling": _describe(handling),
        "pre_advance": _describe(pre),
        "plant_1ms_4_substeps": _describe(whole),
        "python": platform.python_version(),
    }


def numba_step(ticks: int) -> dict[str, object]:
    """ArmPlant.advance against the same RK4 compiled with numba (see the docstring)."""
    numba = importlib.import_module("numba")  # optional: only this measurement needs it

    plant = ArmPlant()
    constants = plant._kt
    started = time.perf_counter()
    rk4 = _compiled_rk4(numba.njit)
    rk4(constants, 4, PERIOD_S / 4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    compile_s = time.perf_counter() - started
    state = (plant.q1, plant.q2, plant.q3, plant.qd1, plant.qd2, plant.qd3)
    identical = True
    python_ns: list[int] = []
    numba_ns: list[int] = []
    clock = time.perf_counter_ns
    for k in range(ticks):
        tau1 = 0.2 * math.sin(0.01 * k)
        t0 = clock()
        plant.advance(PERIOD_S, tau1, 0.05, 0.001)
        t1 = clock()
        state = rk4(constants, 4, PERIOD_S / 4, *state, tau1, 0.05, 0.001)
        t2 = clock()
        python_ns.append(t1 - t0)
        numba_ns.append(t2 - t1)
        identical = identical and state == (
            plant.q1,
            plant.q2,
            plant.q3,
            plant.qd1,
            plant.qd2,
            plant.qd3,
        )
    return {
        "bench": "emulator_answer",
        "measure": "numba_plant_step",
        "numba": numba.__version__,
        "bitwise_identical_over_ticks": identical,
        "ticks": ticks,
        "compile_s": round(compile_s, 2),
        "python_1ms": _describe(python_ns),
        "numba_1ms": _describe(numba_ns),
    }


Kernel = Callable[..., tuple[float, float, float, float, float, float]]


def _compiled_rk4(njit: Callable[[object], object]) -> Kernel:
    """``ArmPlant._qdd`` and ``advance``'s RK4 loop (fixed τ3), compiled with ``njit``."""

    def qdd(
        kt: tuple[float, ...],
        q: tuple[float, float, float],
        v: tuple[float, float, float],
        tau: tuple[float, float, float],
    ) -> tuple[float, float, float]:
        a, b, c, k12, k13, k23, g1, g2, g3 = kt
        q1, q2, q3 = q
        v1, v2, v3 = v
        tau1, tau2, tau3 = tau
        c2 = math.cos(q2)
        s2 = math.sin(q2)
        c3 = math.cos(q3)
        s3 = math.sin(q3)
        ct1 = math.cos(q1)
        st1 = math.sin(q1)
        c23 = c2 * c3 - s2 * s3
        s23 = s2 * c3 + c2 * s3
        ct2 = ct1 * c2 - st1 * s2
        st2 = st1 * c2 + ct1 * s2
        ct3 = ct2 * c3 - st2 * s3
        w1 = v1
        w2 = v1 + v2
        w3 = w2 + v3
        h12 = k12 * s2
        h13 = k13 * s23
        h23 = k23 * s3
        w1s = w1 * w1
        w2s = w2 * w2
        w3s = w3 * w3
        r1 = tau1 - tau2 + h12 * w2s + h13 * w3s - g1 * ct1
        r2 = tau2 - tau3 - h12 * w1s + h23 * w3s - g2 * ct2
        r3 = tau3 - h13 * w1s - h23 * w2s - g3 * ct3
        d12 = k12 * c2
        d13 = k13 * c23
        d23 = k23 * c3
        m11 = b * c - d23 * d23
        m12 = d13 * d23 - d12 * c
        m13 = d12 * d23 - b * d13
        m22 = a * c - d13 * d13
        m23 = d12 * d13 - a * d23
        m33 = a * b - d12 * d12
        inv_det = 1.0 / (a * m11 + d12 * m12 + d13 * m13)
        a1 = (m11 * r1 + m12 * r2 + m13 * r3) * inv_det
        a2 = (m12 * r1 + m22 * r2 + m23 * r3) * inv_det
        a3 = (m13 * r1 + m23 * r2 + m33 * r3) * inv_det
        return (a1, a2 - a1, a3 - a2)

    f = njit(qdd)
    assert callable(f)

    def rk4(
        kt: tuple[float, ...],
        n: int,
        h: float,
        q1: float,
        q2: float,
        q3: float,
        v1: float,
        v2: float,
        v3: float,
        tau1: float,
        tau2: float,
        tau3: float,
    ) -> tuple[float, float, float, float, float, float]:
        hh = 0.5 * h
        h6 = h / 6.0
        tau = (tau1, tau2, tau3)
        for _ in range(n):
            a1, a2, a3 = f(kt, (q1, q2, q3), (v1, v2, v3), tau)
            b1, b2, b3 = f(
                kt,
                (q1 + hh * v1, q2 + hh * v2, q3 + hh * v3),
                (v1 + hh * a1, v2 + hh * a2, v3 + hh * a3),
                tau,
            )
            c1, c2, c3 = f(
                kt,
                (q1 + hh * (v1 + hh * a1), q2 + hh * (v2 + hh * a2), q3 + hh * (v3 + hh * a3)),
                (v1 + hh * b1, v2 + hh * b2, v3 + hh * b3),
                tau,
            )
            d1, d2, d3 = f(
                kt,
                (q1 + h * (v1 + hh * b1), q2 + h * (v2 + hh * b2), q3 + h * (v3 + hh * b3)),
                (v1 + h * c1, v2 + h * c2, v3 + h * c3),
                tau,
            )
            q1 += h * (v1 + h6 * (a1 + b1 + c1))
            q2 += h * (v2 + h6 * (a2 + b2 + c2))
            q3 += h * (v3 + h6 * (a3 + b3 + c3))
            v1 += h6 * (a1 + 2.0 * (b1 + c1) + d1)
            v2 += h6 * (a2 + 2.0 * (b2 + c2) + d2)
            v3 += h6 * (a3 + 2.0 * (b3 + c3) + d3)
        return q1, q2, q3, v1, v2, v3

    compiled = njit(rk4)
    assert callable(compiled)
    return compiled


def udp_receive(frames: int, block: int = 200) -> dict[str, object]:
    """Per-frame receive cost on udp_multicast: python-can against the lean receiver."""
    group = "239.74.163.2"
    port = 43119
    peer = can.Bus(interface="udp_multicast", channel=group, port=port)
    plain = can.Bus(interface="udp_multicast", channel=group, port=port)
    lean_bus = can.Bus(interface="udp_multicast", channel=group, port=port)
    lean = lean_udp_multicast(lean_bus)
    if lean is None:
        raise RuntimeError("the lean udp_multicast path is not available")
    recv, send_frame = lean.recv, lean.send_frame
    tpdo = can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False)
    samples: dict[str, list[int]] = {"python_can": [], "lean": [], "lean_own_frame": []}
    clock = time.perf_counter_ns
    try:
        done = 0
        while done < frames:
            for _ in range(block):
                peer.send(tpdo)
                time.sleep(0.0002)  # delivered: both receivers have it queued
                t0 = clock()
                got_plain = plain.recv(0.0)
                t1 = clock()
                got_lean = recv(0.0)
                t2 = clock()
                send_frame(0x182, b"\x01\x02")
                time.sleep(0.0002)
                t3 = clock()
                own = recv(0.0)  # its own frame never reaches its socket (the kernel filter)
                t4 = clock()
                if got_plain is None or got_lean is None or own is not None:
                    raise RuntimeError("a frame went missing")
                samples["python_can"].append(t1 - t0)
                samples["lean"].append(t2 - t1)
                samples["lean_own_frame"].append(t4 - t3)
                for bus in (peer, plain):
                    while bus.recv(0.0) is not None:
                        pass
            done += block
    finally:
        for bus in (peer, plain, lean_bus):
            bus.shutdown()
    return {
        "bench": "emulator_answer",
        "measure": "udp_receive_per_frame",
        **{name: _describe(values) for name, values in samples.items()},
    }


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--numba", action="store_true")
    parser.add_argument("--udp", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    results = [udp_receive(args.ticks)] if args.udp else [answer_path(args.ticks)]
    if args.numba:
        results.append(numba_step(args.ticks))
    for result in results:
        print(json.dumps(result) if args.json else result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
