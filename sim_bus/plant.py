"""The truth plant: the paper's 3-DoF planar vertical arm (Table 1), integrated with RK4.

Frames and conventions are those of ``smdob/model.py`` (derivation in ``docs/MODEL.md``):
vertical plane, x horizontal, y up, gravity along -y with g = 9.82 m/s^2. q1 is the
absolute angle of link 1 from +x (the arm hangs at q1 = -pi/2), q2 the angle of link 2
relative to link 1, q3 the angle of link 3 relative to link 2; joint 3 sits at the tip of
link 2. The absolute link angles are θ1 = q1, θ2 = q1 + q2, θ3 = q1 + q2 + q3.

Written in absolute angles the kinetic energy is T = ½ ωᵀ D ω with ω = θ̇ and

    D = [[A,              k12 cos q2,       k13 cos(q2+q3)],
         [k12 cos q2,     B,                k23 cos q3    ],
         [k13 cos(q2+q3), k23 cos q3,       C             ]]

(A, B, C the constant inertias of everything that turns with link 1, 2, 3 about joints 1,
2, 3; k12, k13, k23 the coupling first moments), the potential energy is
V = G1 sin θ1 + G2 sin θ2 + G3 sin θ3, and the joint torques act in absolute coordinates as
(τ1 − τ2, τ2 − τ3, τ3) (each motor's stator takes the reaction). With θ = S q,
S = [[1,0,0],[1,1,0],[1,1,1]], the joint-space model is

    M3(q) q̈ + C3(q, q̇) q̇ + g3(q) = τ,   M3 = Sᵀ D S,  C3 = Sᵀ C_θ S,  g3 = Sᵀ ∂V/∂θ.

The periodic disturbance seen by joints 1-2 is not injected anywhere: it comes out of the
couplings k13, k23 and G3 (link 3's mass centre is lc3 = 0.017 m off joint 3) while link 3
spins, and of the reaction of motor 3's torque on link 2.

Everything in the integration loop is plain float arithmetic (no numpy), and the 3x3 solve
is done in closed form (adjugate of the symmetric D).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hilcore.errors import ModelError
from smdob.model import PAPER_MODEL, ArmModel2
from smdob.params import PAPER_ARM, SPIN_SPEED_RAD_S, ArmParameters

TWO_PI = 2.0 * math.pi

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Vector3 = tuple[float, float, float]

DEFAULT_SPIN_KP_NM_PER_RAD_S = 2.5e-3
"""Spin-loop proportional gain: J3·ωc with J3 ≈ 8.6e-6 kg m² and ωc ≈ 290 rad/s."""

DEFAULT_SPIN_KI_NM_PER_RAD = 0.2
"""Spin-loop integral gain: with kp this gives s² + 290 s + 23 000 (ωn ≈ 152 rad/s, ζ ≈ 0.95)."""

DEFAULT_SPIN_TORQUE_LIMIT_NM = 0.05
"""Motor 3 (Faulhaber 2342S024CR, 16 W) short-term torque ceiling in its drive, N m (judgement)."""

DEFAULT_MAX_SUBSTEP_S = 2.5e-4
"""Largest RK4 substep: 400 substeps per revolution of link 3 at 10 rev/s."""

DEFAULT_COUNTS_PER_REV = 65536
"""Default encoder resolution (16 bit per revolution) for each joint."""


@dataclass(frozen=True, slots=True)
class JointFriction:
    """Coulomb plus viscous friction of joints 1 and 2 (``docs/MODEL.md`` §9), default off.

    τ_f,i = Fc,i · tanh(q̇i / v_s) + Fv,i · q̇i opposes joint i's relative motion. The
    tanh is the usual smooth Coulomb law: above |q̇| ≈ 2 v_s it is the full Fc, below v_s it
    acts as a damper of slope Fc/v_s (there is no true stiction). ``smooth_rad_s`` must keep
    that slope resolvable by the RK4 substep (Fc h / (v_s J) well below 2.8).
    """

    coulomb_nm: tuple[float, float]
    viscous_nm_s_per_rad: tuple[float, float]
    smooth_rad_s: float = 0.01

    def __post_init__(self) -> None:
        values = (*self.coulomb_nm, *self.viscous_nm_s_per_rad)
        if len(self.coulomb_nm) != 2 or len(self.viscous_nm_s_per_rad) != 2:
            raise ModelError("joint friction needs two Coulomb and two viscous values")
        if not all(math.isfinite(v) and v >= 0.0 for v in values):
            raise ModelError(f"joint friction must be finite and >= 0, got {values}")
        if not (self.smooth_rad_s > 0.0 and math.isfinite(self.smooth_rad_s)):
            raise ModelError(f"friction smooth_rad_s must be > 0, got {self.smooth_rad_s!r}")

    def torques_nm(self, qd1: float, qd2: float) -> tuple[float, float]:
        """The friction torques (τ_f,1, τ_f,2) at joint rates q̇1, q̇2. Tick-safe."""
        inv_vs = 1.0 / self.smooth_rad_s
        fc1, fc2 = self.coulomb_nm
        fv1, fv2 = self.viscous_nm_s_per_rad
        return (
            fc1 * math.tanh(qd1 * inv_vs) + fv1 * qd1,
            fc2 * math.tanh(qd2 * inv_vs) + fv2 * qd2,
        )


DATASHEET_FRICTION = JointFriction(
    coulomb_nm=(0.0635, 0.0318), viscous_nm_s_per_rad=(2.02e-4, 1.01e-4)
)
"""Joint friction at the upper end of what the motors' datasheet supports (``docs/MODEL.md``
§9): Yaskawa SGMAH-04A (joint 1) and SGMAH-01A (joint 2). Fc is the friction torque that the
datasheet's oil-seal derating (95 % and 90 % of the rated 1.27 and 0.318 N m) sets aside;
Fv is Fc over the rated speed (3000 min⁻¹, 314 rad/s)."""


@dataclass(frozen=True, slots=True)
class PlantConstants:
    """The constants of the 3-DoF Lagrangian, lumped from :class:`ArmParameters`.

    Inertias in kg m², first moments times lengths in kg m², gravity terms in N m.
    Not for the tick (built once with the plant).
    """

    a_kgm2: float  # everything turning with link 1, about joint 1
    b_kgm2: float  # everything turning with link 2, about joint 2
    c_kgm2: float  # everything turning with link 3, about joint 3
    k12_kgm2: float  # l1 (m_l2 lc2 + (M3 + m_l3) l2)
    k13_kgm2: float  # l1 m_l3 lc3
    k23_kgm2: float  # l2 m_l3 lc3
    g1_nm: float  # g (m_l1 lc1 + (M2 + m_l2 + M3 + m_l3) l1)
    g2_nm: float  # g (m_l2 lc2 + (M3 + m_l3) l2)
    g3_nm: float  # g m_l3 lc3

    @classmethod
    def from_parameters(cls, p: ArmParameters = PAPER_ARM) -> PlantConstants:
        """Lump Table 1 into the 3-DoF constants (see ``docs/MODEL.md``). Not for the tick."""
        m_at_joint3 = p.m_motor3_kg + p.m_link3_kg
        m_beyond_joint2 = p.m_motor2_kg + p.m_link2_kg + m_at_joint3
        a = (
            p.i_link1_kgm2
            + p.m_link1_kg * p.lc1_m**2
            + p.i_rotor1_kgm2  # rotor 1 turns with link 1 (motor 1 stator on the base)
            + p.i_stator2_kgm2  # stator 2 is carried by link 1
            + m_beyond_joint2 * p.l1_m**2
        )
        b = (
            p.i_link2_kgm2
            + p.m_link2_kg * p.lc2_m**2
            + p.i_rotor2_kgm2  # rotor 2 turns with link 2
            + p.i_stator3_kgm2  # stator 3 is carried by link 2
            + m_at_joint3 * p.l2_m**2
        )
        c = p.i_link3_kgm2 + p.m_link3_kg * p.lc3_m**2 + p.i_rotor3_kgm2
        first_moment2 = p.m_link2_kg * p.lc2_m + m_at_joint3 * p.l2_m
        first_moment3 = p.m_link3_kg * p.lc3_m
        g = p.gravity_m_s2
        return cls(
            a_kgm2=a,
            b_kgm2=b,
            c_kgm2=c,
            k12_kgm2=p.l1_m * first_moment2,
            k13_kgm2=p.l1_m * first_moment3,
            k23_kgm2=p.l2_m * first_moment3,
            g1_nm=g * (p.m_link1_kg * p.lc1_m + m_beyond_joint2 * p.l1_m),
            g2_nm=g * first_moment2,
            g3_nm=g * first_moment3,
        )


class SpinVelocityLoop:
    """Motor 3's own PI velocity loop with gravity compensation (as inside drive 3).

    τ3 = kp (ω* − q̇3) + ki ∫(ω* − q̇3) dt + G3 cos θ3, clamped to ±torque_limit_nm, where
    q̇3 is the relative joint speed and G3 cos θ3 = g m_l3 lc3 cos(q1 + q2 + q3) cancels the
    torque gravity exerts on link 3 about joint 3 (Section 5.1: "a linear PI controller with
    gravity compensation", 10 rev/s). The integrator uses conditional integration (it does
    not integrate while the output is saturated in the direction of the error) and is
    clamped to ±torque_limit_nm.

    Default gains: the load seen by motor 3 is J3 = I_l3 + m_l3 lc3² + I_m3 ≈ 8.6e-6 kg m²;
    kp = 2.5e-3 N m s/rad puts the velocity-loop crossover at kp/J3 ≈ 290 rad/s, and
    ki = 0.2 N m/rad places the closed-loop poles at s² + 290 s + 23 000 (ωn ≈ 152 rad/s,
    ζ ≈ 0.95; the PI zero at ki/kp = 80 rad/s).
    """

    __slots__ = (
        "_g3_nm",
        "integral_nm",
        "ki_nm_per_rad",
        "kp_nm_per_rad_s",
        "last_torque_nm",
        "ramp_rad_s2",
        "target_rad_s",
        "torque_limit_nm",
    )

    def __init__(
        self,
        params: ArmParameters = PAPER_ARM,
        *,
        kp_nm_per_rad_s: float = DEFAULT_SPIN_KP_NM_PER_RAD_S,
        ki_nm_per_rad: float = DEFAULT_SPIN_KI_NM_PER_RAD,
        torque_limit_nm: float = DEFAULT_SPIN_TORQUE_LIMIT_NM,
        target_rad_s: float = SPIN_SPEED_RAD_S,
    ) -> None:
        if not (kp_nm_per_rad_s >= 0.0 and ki_nm_per_rad >= 0.0 and torque_limit_nm > 0.0):
            raise ModelError(
                "spin loop needs kp >= 0, ki >= 0 and torque_limit > 0, got "
                f"kp={kp_nm_per_rad_s}, ki={ki_nm_per_rad}, limit={torque_limit_nm}"
            )
        self._g3_nm = params.gravity_m_s2 * params.m_link3_kg * params.lc3_m
        self.kp_nm_per_rad_s = kp_nm_per_rad_s
        self.ki_nm_per_rad = ki_nm_per_rad
        self.torque_limit_nm = torque_limit_nm
        self.target_rad_s = target_rad_s
        self.integral_nm = 0.0
        self.last_torque_nm = 0.0
        self.ramp_rad_s2 = 0.0
        """A deceleration (rad/s²) at which the set point itself moves to 0 (a drive's
        quick stop ramp, CiA 402 0x6085); 0: the set point steps."""

    def torque_nm(self, plant: ArmPlant, dt_s: float) -> float:
        """Motor-3 torque for the plant's current state; integrates the error over dt_s.

        With ``ramp_rad_s2`` > 0 the set point first moves towards 0 by
        ``ramp_rad_s2 · dt_s`` (the quick stop's ramp). ``dt_s = 0`` evaluates the loop
        without changing its integrator or set point (only ``last_torque_nm`` is updated).
        Tick-safe (a few float operations and one cosine).
        """
        rate = self.ramp_rad_s2
        if rate > 0.0:
            target = self.target_rad_s
            step = rate * dt_s
            self.target_rad_s = (
                target - step if target > step else target + step if target < -step else 0.0
            )
        err = self.target_rad_s - plant.qd3
        grav = self._g3_nm * math.cos(plant.q1 + plant.q2 + plant.q3)
        lim = self.torque_limit_nm
        kp_term = self.kp_nm_per_rad_s * err
        candidate = self.integral_nm + self.ki_nm_per_rad * err * dt_s
        candidate = max(-lim, min(lim, candidate))
        u = kp_term + candidate + grav
        if u > lim:
            u = lim
            if err <= 0.0:  # integrating pulls the output back out of saturation
                self.integral_nm = candidate
        elif u < -lim:
            u = -lim
            if err >= 0.0:
                self.integral_nm = candidate
        else:
            self.integral_nm = candidate
        self.last_torque_nm = u
        return u

    def reset(self) -> None:
        """Clear the integrator and any ramp (drive disabled / re-enabled). Tick-safe."""
        self.integral_nm = 0.0
        self.last_torque_nm = 0.0
        self.ramp_rad_s2 = 0.0

    def ramp_to_stop(self, from_rad_s: float, decel_rad_s2: float) -> None:
        """Begin a quick stop: the set point from ``from_rad_s`` (the speed now, so that
        the set point does not jump) down to 0 at ``decel_rad_s2``; a deceleration of 0
        steps it to 0 at once. Tick-safe."""
        self.target_rad_s = from_rad_s if decel_rad_s2 > 0.0 else 0.0
        self.ramp_rad_s2 = max(decel_rad_s2, 0.0)


Snapshot = tuple[float, float, float, float, float, float, float, float]


class ArmPlant:
    """The 3-DoF planar vertical arm of Table 1 (truth model), integrated with RK4.

    State: ``t_s`` and the plain float attributes ``q1, q2, q3, qd1, qd2, qd3`` (rad, rad/s;
    q3 and qd3 are relative to link 2). ``last_tau3_nm`` is the joint-3 torque applied in
    the last substep (what the spin loop produced, or the given τ3).
    """

    __slots__ = (
        "_cpr_scale",
        "_dynamics",
        "_k",
        "_kt",
        "_model2",
        "counts_per_rev",
        "friction",
        "last_tau3_nm",
        "max_substep_s",
        "params",
        "q1",
        "q2",
        "q3",
        "qd1",
        "qd2",
        "qd3",
        "t_s",
    )

    def __init__(
        self,
        params: ArmParameters = PAPER_ARM,
        *,
        q0: tuple[float, float, float] = (-math.pi / 2.0, 0.0, 0.0),
        qd0: tuple[float, float, float] = (0.0, 0.0, SPIN_SPEED_RAD_S),
        max_substep_s: float = DEFAULT_MAX_SUBSTEP_S,
        counts_per_rev: tuple[int, int, int] = (
            DEFAULT_COUNTS_PER_REV,
            DEFAULT_COUNTS_PER_REV,
            DEFAULT_COUNTS_PER_REV,
        ),
        model2: ArmModel2 = PAPER_MODEL,
        friction: JointFriction | None = None,
    ) -> None:
        """Build the plant. ``model2`` is the 2-DoF model the disturbance is measured against
        (the observers' model, :data:`smdob.model.PAPER_MODEL` by default). ``friction``:
        joint friction on joints 1-2 (default none, as in the paper). Not for the tick.
        """
        if not (max_substep_s > 0.0 and math.isfinite(max_substep_s)):
            raise ModelError(f"max_substep_s must be a positive time, got {max_substep_s!r}")
        if len(counts_per_rev) != 3 or any(int(c) <= 0 for c in counts_per_rev):
            raise ModelError(f"counts_per_rev must be 3 positive integers, got {counts_per_rev}")
        self.params = params
        self._k = k = PlantConstants.from_parameters(params)
        self._kt = (
            k.a_kgm2,
            k.b_kgm2,
            k.c_kgm2,
            k.k12_kgm2,
            k.k13_kgm2,
            k.k23_kgm2,
            k.g1_nm,
            k.g2_nm,
            k.g3_nm,
        )
        self._model2 = model2
        self.max_substep_s = max_substep_s
        self.counts_per_rev = (
            int(counts_per_rev[0]),
            int(counts_per_rev[1]),
            int(counts_per_rev[2]),
        )
        self._cpr_scale = tuple(c / TWO_PI for c in self.counts_per_rev)
        self.t_s = 0.0
        self.q1, self.q2, self.q3 = (float(q0[0]), float(q0[1]), float(q0[2]))
        self.qd1, self.qd2, self.qd3 = (float(qd0[0]), float(qd0[1]), float(qd0[2]))
        self.last_tau3_nm = 0.0
        self.friction = friction
        self._dynamics = self._qdd if friction is None else self._qdd_with_friction

    @property
    def constants(self) -> PlantConstants:
        """The Lagrangian constants of this plant."""
        return self._k

    # ---------------------------------------------------------------- dynamics core

    def _qdd(
        self,
        q1: float,
        q2: float,
        q3: float,
        v1: float,
        v2: float,
        v3: float,
        tau1: float,
        tau2: float,
        tau3: float,
    ) -> tuple[float, float, float]:
        """q̈ of the 3-DoF dynamics at an arbitrary state, solved in absolute angles."""
        A, B, C, k12, k13, k23, g1, g2, g3 = self._kt
        cos = math.cos
        sin = math.sin
        c2 = cos(q2)
        s2 = sin(q2)
        c3 = cos(q3)
        s3 = sin(q3)
        ct1 = cos(q1)
        st1 = sin(q1)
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
        # D θ̈ = (τ1 − τ2, τ2 − τ3, τ3) − c_θ(θ, θ̇) − ∂V/∂θ
        r1 = tau1 - tau2 + h12 * w2s + h13 * w3s - g1 * ct1
        r2 = tau2 - tau3 - h12 * w1s + h23 * w3s - g2 * ct2
        r3 = tau3 - h13 * w1s - h23 * w2s - g3 * ct3
        d12 = k12 * c2
        d13 = k13 * c23
        d23 = k23 * c3
        m11 = B * C - d23 * d23
        m12 = d13 * d23 - d12 * C
        m13 = d12 * d23 - B * d13
        m22 = A * C - d13 * d13
        m23 = d12 * d13 - A * d23
        m33 = A * B - d12 * d12
        inv_det = 1.0 / (A * m11 + d12 * m12 + d13 * m13)
        a1 = (m11 * r1 + m12 * r2 + m13 * r3) * inv_det
        a2 = (m12 * r1 + m22 * r2 + m23 * r3) * inv_det
        a3 = (m13 * r1 + m23 * r2 + m33 * r3) * inv_det
        return (a1, a2 - a1, a3 - a2)

    def _qdd_with_friction(
        self,
        q1: float,
        q2: float,
        q3: float,
        v1: float,
        v2: float,
        v3: float,
        tau1: float,
        tau2: float,
        tau3: float,
    ) -> tuple[float, float, float]:
        """:meth:`_qdd` with the joint friction subtracted from the joint-1/2 torques."""
        assert self.friction is not None
        f1, f2 = self.friction.torques_nm(v1, v2)
        return self._qdd(q1, q2, q3, v1, v2, v3, tau1 - f1, tau2 - f2, tau3)

    def accelerations(
        self, tau1_nm: float, tau2_nm: float, tau3_nm: float | None = None
    ) -> tuple[float, float, float]:
        """q̈ from the 3-DoF dynamics (with the joint friction, if any) under joint torques τ.

        ``tau3_nm=None`` uses ``last_tau3_nm``. Tick-safe.
        """
        tau3 = self.last_tau3_nm if tau3_nm is None else tau3_nm
        return self._dynamics(
            self.q1, self.q2, self.q3, self.qd1, self.qd2, self.qd3, tau1_nm, tau2_nm, tau3
        )

    def advance(
        self,
        duration_s: float,
        tau1_nm: float,
        tau2_nm: float,
        tau3_nm: float | None = None,
        spin: SpinVelocityLoop | None = None,
        *,
        min_substeps: int = 2,
    ) -> None:
        """Integrate the state over duration_s with RK4.

        τ1, τ2 are held constant (zero-order hold). Joint 3 gets ``tau3_nm`` if given, else
        ``spin.torque_nm(self, h)`` evaluated at the start of every substep and held over
        it, else zero. The number of substeps is max(min_substeps, ceil(duration_s /
        max_substep_s)); ``min_substeps=1`` lets a short interval (the real-time emulator's
        stretch from a sampled instant to a SYNC's receipt) take one substep.
        Raises :class:`ModelError` for a negative duration or a non-finite state.
        Tick-safe (no allocation beyond float temporaries).
        """
        if duration_s <= 0.0:
            if duration_s == 0.0:
                return
            raise ModelError(f"advance() needs a non-negative duration, got {duration_s!r}")
        n = max(min_substeps, 1, math.ceil(duration_s / self.max_substep_s - 1e-9))
        h = duration_s / n
        hh = 0.5 * h
        h6 = h / 6.0
        f = self._dynamics
        q1 = self.q1
        q2 = self.q2
        q3 = self.q3
        v1 = self.qd1
        v2 = self.qd2
        v3 = self.qd3
        tau3 = 0.0 if tau3_nm is None else tau3_nm
        for _ in range(n):
            if tau3_nm is None and spin is not None:
                self.q1, self.q2, self.q3, self.qd3 = q1, q2, q3, v3
                tau3 = spin.torque_nm(self, h)
            a1, a2, a3 = f(q1, q2, q3, v1, v2, v3, tau1_nm, tau2_nm, tau3)
            b1, b2, b3 = f(
                q1 + hh * v1,
                q2 + hh * v2,
                q3 + hh * v3,
                v1 + hh * a1,
                v2 + hh * a2,
                v3 + hh * a3,
                tau1_nm,
                tau2_nm,
                tau3,
            )
            c1, c2, c3 = f(
                q1 + hh * (v1 + hh * a1),
                q2 + hh * (v2 + hh * a2),
                q3 + hh * (v3 + hh * a3),
                v1 + hh * b1,
                v2 + hh * b2,
                v3 + hh * b3,
                tau1_nm,
                tau2_nm,
                tau3,
            )
            d1, d2, d3 = f(
                q1 + h * (v1 + hh * b1),
                q2 + h * (v2 + hh * b2),
                q3 + h * (v3 + hh * b3),
                v1 + h * c1,
                v2 + h * c2,
                v3 + h * c3,
                tau1_nm,
                tau2_nm,
                tau3,
            )
            # Position increments: h (v + h/6 (k1 + k2 + k3)) for a second-order system.
            q1 += h * (v1 + h6 * (a1 + b1 + c1))
            q2 += h * (v2 + h6 * (a2 + b2 + c2))
            q3 += h * (v3 + h6 * (a3 + b3 + c3))
            v1 += h6 * (a1 + 2.0 * (b1 + c1) + d1)
            v2 += h6 * (a2 + 2.0 * (b2 + c2) + d2)
            v3 += h6 * (a3 + 2.0 * (b3 + c3) + d3)
        if not math.isfinite(q1 + q2 + q3 + v1 + v2 + v3):
            raise ModelError(f"plant state became non-finite at t = {self.t_s + duration_s} s")
        self.q1 = q1
        self.q2 = q2
        self.q3 = q3
        self.qd1 = v1
        self.qd2 = v2
        self.qd3 = v3
        self.last_tau3_nm = tau3
        self.t_s += duration_s

    # ---------------------------------------------------------------- measurements

    def encoder_counts(self, joint: int) -> int:
        """Quantised encoder reading of joint 1, 2 or 3: floor(q · counts_per_rev / 2π).

        No offset, no wrap (multi-turn count); q3 is the relative angle. Tick-safe.
        """
        if joint == 1:
            return math.floor(self.q1 * self._cpr_scale[0])
        if joint == 2:
            return math.floor(self.q2 * self._cpr_scale[1])
        if joint == 3:
            return math.floor(self.q3 * self._cpr_scale[2])
        raise ModelError(f"encoder_counts: joint must be 1, 2 or 3, got {joint!r}")

    def true_disturbance_nm(
        self, tau1_nm: float, tau2_nm: float, tau3_nm: float | None = None
    ) -> tuple[float, float]:
        """The lumped disturbance d of eq. (1) on joints 1-2 at the current state.

        d = M2(q) q̈ + B2(q, q̇) q̇ + g2(q) − u with the 2-DoF model's M2, B2, g2 and the
        truth q̈ of the 3-DoF dynamics under (τ1, τ2, τ3); u = (τ1, τ2). This is what the
        observers estimate. ``tau3_nm=None`` uses ``last_tau3_nm``. Tick-safe.
        """
        qdd = self.accelerations(tau1_nm, tau2_nm, tau3_nm)
        f1, f2 = self._model2.inverse_dynamics(
            (self.q1, self.q2), (self.qd1, self.qd2), (qdd[0], qdd[1])
        )
        return (f1 - tau1_nm, f2 - tau2_nm)

    # ---------------------------------------------------------------- joint-space model

    def mass_matrix3(self, q2: float, q3: float) -> Matrix3:
        """M3(q) = Sᵀ D S, symmetric positive definite; depends on q2, q3 only. Tick-safe."""
        k = self._k
        d12 = k.k12_kgm2 * math.cos(q2)
        d13 = k.k13_kgm2 * math.cos(q2 + q3)
        d23 = k.k23_kgm2 * math.cos(q3)
        A = k.a_kgm2
        B = k.b_kgm2
        C = k.c_kgm2
        m33 = C
        m23 = C + d23
        m13 = C + d13 + d23
        m22 = B + C + 2.0 * d23
        m12 = B + C + d12 + d13 + 2.0 * d23
        m11 = A + B + C + 2.0 * (d12 + d13 + d23)
        return ((m11, m12, m13), (m12, m22, m23), (m13, m23, m33))

    def coriolis_matrix3(self, q2: float, q3: float, qd1: float, qd2: float, qd3: float) -> Matrix3:
        """C3(q, q̇) in Christoffel form (Ṁ3 − 2 C3 skew-symmetric). Tick-safe.

        In absolute angles C_θ[i][j] = k_ij sin(θi − θj) ω_j (zero diagonal); C3 = Sᵀ C_θ S.
        """
        k = self._k
        w1 = qd1
        w2 = qd1 + qd2
        w3 = w2 + qd3
        h12 = k.k12_kgm2 * math.sin(q2)  # k12 sin(θ2 − θ1)
        h13 = k.k13_kgm2 * math.sin(q2 + q3)  # k13 sin(θ3 − θ1)
        h23 = k.k23_kgm2 * math.sin(q3)  # k23 sin(θ3 − θ2)
        # C_θ rows (θ1, θ2, θ3)
        t12 = -h12 * w2
        t13 = -h13 * w3
        t21 = h12 * w1
        t23 = -h23 * w3
        t31 = h13 * w1
        t32 = h23 * w2
        # U = Sᵀ C_θ: row i of U is the sum of rows i..3 of C_θ
        u3 = (t31, t32, 0.0)
        u2 = (t21 + t31, t32, t23)
        u1 = (t21 + t31, t12 + t32, t13 + t23)
        # C3 = U S: column j of C3 is the sum of columns j..3 of U
        rows: list[Vector3] = []
        for r in (u1, u2, u3):
            s3 = r[2]
            s23 = r[1] + s3
            rows.append((r[0] + s23, s23, s3))
        return (rows[0], rows[1], rows[2])

    def gravity3(self, q1: float, q2: float, q3: float) -> Vector3:
        """g3(q) = Sᵀ ∂V/∂θ (N m). Tick-safe."""
        k = self._k
        g3 = k.g3_nm * math.cos(q1 + q2 + q3)
        g2 = k.g2_nm * math.cos(q1 + q2) + g3
        return (k.g1_nm * math.cos(q1) + g2, g2, g3)

    def kinetic_energy(self) -> float:
        """T = ½ ωᵀ D ω at the current state (J). Tick-safe."""
        k = self._k
        w1 = self.qd1
        w2 = w1 + self.qd2
        w3 = w2 + self.qd3
        d12 = k.k12_kgm2 * math.cos(self.q2)
        d13 = k.k13_kgm2 * math.cos(self.q2 + self.q3)
        d23 = k.k23_kgm2 * math.cos(self.q3)
        return 0.5 * (k.a_kgm2 * w1 * w1 + k.b_kgm2 * w2 * w2 + k.c_kgm2 * w3 * w3) + (
            d12 * w1 * w2 + d13 * w1 * w3 + d23 * w2 * w3
        )

    def potential_energy(self) -> float:
        """V = G1 sin θ1 + G2 sin θ2 + G3 sin θ3 (J; zero level through joint 1). Tick-safe."""
        k = self._k
        th2 = self.q1 + self.q2
        return (
            k.g1_nm * math.sin(self.q1)
            + k.g2_nm * math.sin(th2)
            + k.g3_nm * math.sin(th2 + self.q3)
        )

    # ---------------------------------------------------------------- state save/restore

    def snapshot(self) -> Snapshot:
        """The full state (t, q1, q2, q3, qd1, qd2, qd3, last τ3) as a tuple."""
        return (
            self.t_s,
            self.q1,
            self.q2,
            self.q3,
            self.qd1,
            self.qd2,
            self.qd3,
            self.last_tau3_nm,
        )

    def restore(self, snap: Snapshot) -> None:
        """Put back a state taken with :meth:`snapshot`."""
        (
            self.t_s,
            self.q1,
            self.q2,
            self.q3,
            self.qd1,
            self.qd2,
            self.qd3,
            self.last_tau3_nm,
        ) = snap
