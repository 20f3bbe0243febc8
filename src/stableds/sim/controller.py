"""Joint-space computed-torque control and differential inverse kinematics (pure functions).

The controller is eqs. (22)–(23) of the MSc thesis "Robust Guidance of Robotic Manipulators based
on Stable-Estimator for Dynamical Systems" (Politecnico di Milano; "the thesis" below):

    e = q_m − q_d,   ė = q̇_m − q̇_d,
    τ = M(q_m)(q̈_d − K_d ė − K_p e) + C(q_m, q̇_m)q̇_m + g(q_m).

The desired joint motion comes from a desired task velocity ẋ_d through damped least squares,
q̇_d = J⁺_λ ẋ_d + N (k_n (q_posture − q) + k_l a(q)), with N the projector onto the null space
of J and a(q) the joint-limit avoidance of :func:`limit_avoidance`. The damping λ grows from 0
to ``Gains.damping`` as the smallest singular value σ of J falls below
``Gains.singular_threshold`` ε, λ² = λ_max²(1 − (σ/ε)²) (Nakamura & Hanafusa, "Inverse
kinematic solutions with singularity robustness for robot manipulator control", ASME J. Dyn.
Syst. Meas. Control 1986; the schedule of Chiaverini, "Singularity-robust task-priority
redundancy resolution for real-time kinematic control of robot manipulators", IEEE Trans.
Robotics and Automation 1997). Near a singularity J⁺_λ maps a task velocity to joint
velocities of at most 1/(2λ) per unit, so λ bounds how fast a push can swing the arm through
a singular configuration (and onto another elbow or wrist branch).

Joint limits
------------
The clamping loop (:func:`clamp_joint_velocity`) only stops a joint at its limit; on the
7-joint Panda driven in 6-D a held joint leaves six joints for six task directions, often
near a singularity, and the arm can stall there (a deadlock: the DS keeps asking for a
motion the free joints cannot produce). The redundant arm therefore uses its null space to
keep joints away from their limits before they reach them: inside a buffer of width b next
to a limit the joint is pushed back with a(q)_i = (b − d_i) (d_i its distance to the
limit), the negative gradient of the penalty ½ Σ_i (b − d_i)₊², which is zero away from
the limits. This is the gradient projection method of Liégeois, "Automatic supervisory
control of the configuration and behavior of multibody mechanisms" (IEEE Trans. SMC, 1977),
with the penalty restricted to a buffer as in the joint-limit activation of Chan & Dubey, "A
weighted least-norm solution based scheme for avoiding joint limits for redundant joint
manipulators" (IEEE Trans. Robotics and Automation, 1995).

Disturbance observer
--------------------
The PD law has no integral action: an unmodelled load (a payload the model does not know) is
a constant torque d that leaves a steady error K_p e = M⁻¹d, and in the measured loop (where
e ≡ 0) a steady desired velocity K_d ė = M⁻¹d, i.e. the arm stops short of the target. The
controller therefore subtracts an estimate d̂ of the lumped disturbance
d = M(q)q̈ + C(q, q̇)q̇ + g(q) − τ (everything the model does not explain, pushes included),

    τ = M(q_m)(q̈_d − K_d ė − K_p e) + C(q_m, q̇_m)q̇_m + g(q_m) − d̂,

with d̂ the generalized-momentum observer of De Luca & Mattone, "Sensorless robot collision
detection and isolation" (ICRA 2005) — ḋ̂ = K_O (d − d̂), a first-order low-pass of d at
bandwidth K_O, computed from measured joint velocities and the commanded torque only
(:func:`observe_disturbance`, the exact discrete form for the semi-implicit plant step).
Compared with integral action on e (PID computed torque) it needs no position error, so it
works in the measured loop. A linear observer, however, remembers a push too: d̂ is a
low-pass of d, so ∫ d̂ dt = ∫ d dt over any episode after which d̂ is back at zero, and once a
push has ended the decaying estimate applies the push's whole impulse again, the other way.
In the measured loop (velocity error ε = q̇ − q̇_d, ε̇ = −K_d ε + M⁻¹(d − d̂)) the transfer
from d to the arm's drift ∫ε is M⁻¹ s / ((s + K_d)(s + K_O)), zero at s = 0: a push leaves
no net displacement beside the DS's own motion, and the re-planning from where the push left
the arm is undone (``benchmarks/README.md``, "Time to target (issue 14)", the thesis arm
after a push). A load and a contact differ in how suddenly they appear, so the observer
follows the innovation d − d̂ only up to ±δ per joint (``Gains.observer_contact``), the
momentum residual read as a contact detector (De Luca & Mattone 2005; Haddadin, De Luca &
Albu-Schäffer, "Robot collisions: a survey on detection, isolation, and identification",
IEEE T-RO 2017): a load within δ of the estimate is followed at the full bandwidth, a larger
step (a payload picked up, a push) at most at K_O·δ N·m/s. A push of duration T then leaves
at most K_O·δ·T in d̂ and passes, while a payload is still taken out within seconds. The
bandwidth K_O (``Gains.observer``) sets the rest of the trade-off: a load is cancelled after
a few 1/K_O.

Anti-windup: d̂ is clamped to ±``Gains.observer_limit`` per joint and the clamped value is the
observer state, so while a joint is blocked (a contact, a joint limit) the estimate stays
bounded and recovers at once when the block ends.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import as_float_array, check_positive_float

__all__ = ["Gains", "computed_torque", "damped_pseudoinverse", "nullspace_projector",
           "desired_joint_velocity", "clamp_joint_velocity", "limit_avoidance",
           "observe_disturbance"]

#: Joints are held this far (rad) inside their limits by :func:`clamp_joint_velocity`.
LIMIT_MARGIN = 0.01


@dataclass(frozen=True)
class Gains:
    """Controller and IK gains.

    Parameters
    ----------
    kp : float or array-like (n,), default 400
        Proportional gain K_p (1/s²), one value or one per joint.
    kd : float or array-like (n,), default 40
        Derivative gain K_d (1/s); 2√K_p gives critical damping of the error dynamics.
    damping : float, default 0.05
        Largest damping λ of the least-squares IK, reached at a singularity (in the units of
        the Jacobian's singular values: m, or rad for rotation rows).
    singular_threshold : float, default 0.05
        Smallest singular value below which damping starts (λ² = λ_max²(1 − (σ/ε)²)).
    posture : float, default 2.0
        Null-space posture gain k_n (1/s); only used for redundant arms.
    observer : float, default 2.0
        Bandwidth K_O (1/s) of the disturbance observer (module docstring); 0 switches it off
        (the thesis' plain PD computed torque).
    observer_limit : float, default 30.0
        Largest disturbance torque (N·m per joint) the observer compensates (anti-windup clamp).
    observer_contact : float, default 2.0
        Innovation bound δ (N·m per joint): the observer follows d − d̂ up to ±δ, a larger
        residual (a contact, a push) at most at K_O·δ N·m/s (module docstring); ``inf``: the
        linear observer. Chosen so that a push passes while an unmodelled payload is still
        taken out (measurements: ``benchmarks/README.md``, "Time to target (issue 14)").
    limit_avoidance : float, default 5.0
        Gain k_l (1/s) of the null-space joint-limit avoidance (module docstring); only used
        for redundant arms with enforced joint limits; 0 switches it off.
    limit_buffer : float, default 0.3
        Width b (rad) of the buffer next to each joint limit in which the avoidance acts.
    """

    kp: Any = 400.0
    kd: Any = 40.0
    damping: float = 0.05
    singular_threshold: float = 0.05
    posture: float = 2.0
    observer: float = 2.0
    observer_limit: float = 30.0
    observer_contact: float = 2.0
    limit_avoidance: float = 5.0
    limit_buffer: float = 0.3

    def __post_init__(self) -> None:
        for name in ("kp", "kd"):
            value = as_float_array(getattr(self, name), f"gains.{name}", ndim=(0, 1))
            if np.any(value <= 0):
                raise ValueError(
                    f"gains.{name} must be positive (one value or one per joint); got "
                    f"{getattr(self, name)!r}.")
            object.__setattr__(self, name, value)
        check_positive_float(self.damping, "gains.damping", allow_zero=True)
        check_positive_float(self.singular_threshold, "gains.singular_threshold")
        check_positive_float(self.posture, "gains.posture", allow_zero=True)
        check_positive_float(self.observer, "gains.observer", allow_zero=True)
        check_positive_float(self.observer_limit, "gains.observer_limit")
        if not self.observer_contact > 0:  # inf allowed: the linear observer
            raise ValueError("gains.observer_contact must be a positive torque (N·m) or inf; "
                             f"got {self.observer_contact!r}.")
        check_positive_float(self.limit_avoidance, "gains.limit_avoidance", allow_zero=True)
        check_positive_float(self.limit_buffer, "gains.limit_buffer")

    def for_joints(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """K_p and K_d as (n,) vectors.

        Raises
        ------
        ValueError
            A per-joint gain has the wrong length.
        """
        out = []
        for name in ("kp", "kd"):
            value = getattr(self, name)
            if value.ndim == 1 and value.shape != (n,):
                raise ValueError(
                    f"gains.{name} has {value.shape[0]} values but the arm has {n} joints; "
                    f"pass one value or {n}.")
            out.append(np.broadcast_to(value, (n,)).astype(float))
        return out[0], out[1]


def computed_torque(M: np.ndarray, h: np.ndarray, q: np.ndarray, qd: np.ndarray,
                    q_des: np.ndarray, qd_des: np.ndarray, qdd_des: np.ndarray,
                    kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """Joint torques (n,) of the thesis' PD computed-torque law (eqs. 22–23).

    Parameters
    ----------
    M : ndarray (n, n)
        Mass matrix at the measured configuration.
    h : ndarray (n,)
        C(q, q̇)q̇ + g(q) at the measured state.
    q, qd : ndarray (n,)
        Measured joint angles and velocities.
    q_des, qd_des, qdd_des : ndarray (n,)
        Desired joint angles, velocities and accelerations.
    kp, kd : ndarray (n,) or float
        Gains.
    """
    e = q - q_des
    e_dot = qd - qd_des
    return M @ (qdd_des - kd * e_dot - kp * e) + h


def observe_disturbance(estimate: np.ndarray, M: np.ndarray, h: np.ndarray, qd: np.ndarray,
                        qd_next: np.ndarray, tau: np.ndarray, *, gain: float, dt: float,
                        limit: float, contact: float = np.inf) -> np.ndarray:
    """One step of the disturbance observer (De Luca & Mattone 2005), shape (n,).

    Over the step from velocity ``qd`` to ``qd_next`` under the commanded torque ``tau``, the
    disturbance the model (M, h at the step's start) does not explain is
    d = M (q̇_next − q̇)/dt + h − τ — exact for a semi-implicit Euler step of the plant. The
    estimate follows it through the first-order filter ḋ̂ = K_O (d − d̂) discretized exactly,
    d̂ ← d̂ + (1 − e^{−K_O dt})·clip(d − d̂, ±``contact``) (the innovation bound δ: a larger
    residual is a contact, module docstring), then is clamped to ±``limit`` (anti-windup).

    Parameters
    ----------
    estimate : ndarray (n,)
        d̂ before the step (N·m).
    M : ndarray (n, n)
        Model mass matrix at the step's start.
    h : ndarray (n,)
        Model C(q, q̇)q̇ + g(q) at the step's start.
    qd, qd_next : ndarray (n,)
        Measured joint velocities at the start and the end of the step.
    tau : ndarray (n,)
        Torque commanded over the step (what the controller sent, without external pushes).
    gain : float
        Bandwidth K_O (1/s); 0 returns zeros.
    dt : float
        Step (s).
    limit : float
        Clamp (N·m) on every component.
    contact : float, default inf
        Innovation bound δ (N·m) on every component; ``inf``: the linear observer.
    """
    if gain == 0.0:
        return np.zeros_like(estimate)
    d = M @ ((qd_next - qd) / dt) + h - tau
    alpha = -np.expm1(-gain * dt)
    return np.clip(estimate + alpha * np.clip(d - estimate, -contact, contact), -limit, limit)


def _svd(J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.linalg.svd(J, full_matrices=True)


def damped_pseudoinverse(J: np.ndarray, damping: float, threshold: float) -> np.ndarray:
    """Damped least-squares inverse J⁺_λ = V diag(σ/(σ² + λ²)) Uᵀ, shape (n, m).

    λ is zero while the smallest singular value σ_min >= ``threshold`` and grows to
    ``damping`` at a singularity: λ² = damping²(1 − (σ_min/threshold)²).
    """
    U, s, Vt = _svd(J)
    return _dls_from_svd(U, s, Vt, damping, threshold)


def _dls_from_svd(U: np.ndarray, s: np.ndarray, Vt: np.ndarray, damping: float,
                  threshold: float) -> np.ndarray:
    s_min = s[-1] if len(s) else 0.0
    lam2 = 0.0 if s_min >= threshold else damping**2 * (1.0 - (s_min / threshold) ** 2)
    denom = s * s + lam2
    if lam2 == 0.0 and s_min <= 0.0:  # rank-deficient with damping switched off
        denom = np.where(denom > 0, denom, np.inf)
    inv = s / denom
    r = len(s)
    return (Vt[:r].T * inv) @ U[:, :r].T


def nullspace_projector(J: np.ndarray, *, rank_tol: float = 1e-9) -> np.ndarray:
    """Orthogonal projector (n, n) onto the null space of J (exact, from the SVD)."""
    _, s, Vt = _svd(J)
    rank = int(np.sum(s > rank_tol * max(1.0, s[0] if len(s) else 1.0)))
    V2 = Vt[rank:].T
    return V2 @ V2.T


def limit_avoidance(q: np.ndarray, limits: np.ndarray, *, buffer: float = 0.3
                    ) -> np.ndarray:
    """Joint-limit avoidance direction a(q) (n,) in rad (module docstring, "Joint limits").

    a_i = (b − (q_i − low_i))₊ − (b − (high_i − q_i))₊: zero while joint i is at least
    ``buffer`` b from both limits, growing linearly to b at a limit, pointing inwards. It is
    −∇ of ½ Σ_i (b − d_i)₊², d_i the distance to the nearer limit.

    Parameters
    ----------
    q : ndarray (n,)
        Joint angles (rad).
    limits : ndarray (2, n)
        Lower and upper limits (rad).
    buffer : float
        Width b (rad) of the zone next to each limit where the avoidance acts.
    """
    low, high = limits
    return np.maximum(0.0, buffer - (q - low)) - np.maximum(0.0, buffer - (high - q))


def desired_joint_velocity(J: np.ndarray, task_velocity: np.ndarray, gains: Gains,
                           q: np.ndarray | None = None, posture: np.ndarray | None = None,
                           limits: np.ndarray | None = None) -> np.ndarray:
    """q̇_d = J⁺_λ ẋ_d + N (k_n (q_posture − q) + k_l a(q)), shape (n,).

    The null-space terms are added only when J has more columns than rows (a redundant
    arm) and ``q`` is given: the posture term when ``posture`` is, the joint-limit avoidance
    a(q) of :func:`limit_avoidance` (gain ``gains.limit_avoidance``, buffer
    ``gains.limit_buffer``) when ``limits`` (2, n) are. N projects them so that they do not
    move the task.
    """
    U, s, Vt = _svd(J)
    qdot = _dls_from_svd(U, s, Vt, gains.damping, gains.singular_threshold) @ task_velocity
    m, n = J.shape
    if q is None or n <= m:
        return qdot
    z = np.zeros(n)
    if posture is not None and gains.posture > 0:
        z = z + gains.posture * (posture - q)
    if limits is not None and gains.limit_avoidance > 0:
        z = z + gains.limit_avoidance * limit_avoidance(q, limits, buffer=gains.limit_buffer)
    if z.any():
        tol = 1e-9 * max(1.0, s[0])
        rank = int(np.sum(s > tol))
        V2 = Vt[rank:].T
        qdot = qdot + V2 @ (V2.T @ z)
    return qdot


def clamp_joint_velocity(J: np.ndarray, task_velocity: np.ndarray, gains: Gains, q: np.ndarray,
                         qdot: np.ndarray, limits: np.ndarray, dt: float, *,
                         margin: float = LIMIT_MARGIN) -> np.ndarray:
    """Keep the next step q + dt·q̇ inside the joint limits (the clamping loop of IK solvers).

    A joint whose step would leave [low + margin, high − margin] while moving outwards is held
    (q̇_i = 0) and the task velocity is solved again by damped least squares with the other
    joints' columns of J, until no free joint leaves its range (at most n passes). A joint
    outside its range may always move back in.

    Parameters
    ----------
    J : ndarray (m, n)
    task_velocity : ndarray (m,)
    gains : Gains                damping and singular threshold of the re-solves
    q, qdot : ndarray (n,)       joint angles and the unclamped joint velocity
    limits : ndarray (2, n)      lower and upper limits (rad)
    dt : float                   step over which the limits must hold

    Returns
    -------
    ndarray (n,)
        ``qdot`` itself when no joint is clamped.
    """
    low, high = limits[0] + margin, limits[1] - margin
    n = len(q)
    free = np.ones(n, dtype=bool)
    for _ in range(n):
        nxt = q + dt * qdot
        leaving = free & (((nxt > high) & (qdot > 0)) | ((nxt < low) & (qdot < 0)))
        if not leaving.any():
            return qdot
        free &= ~leaving
        qdot = np.zeros(n)
        if free.any():
            U, s, Vt = _svd(J[:, free])
            qdot[free] = _dls_from_svd(U, s, Vt, gains.damping, gains.singular_threshold) \
                @ task_velocity
    return qdot
