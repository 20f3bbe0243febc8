"""Robot arms for closed-loop simulation: the thesis' 3-joint arm and a Franka-Panda-like arm.

Kinematics and rigid-body dynamics come from roboticstoolbox-python (``DHRobot`` with
modified-DH links): forward kinematics and Jacobians from its C-accelerated ETS, mass matrix
``inertia(q)`` and the bias torque ``rne(q, q̇, 0) = C(q, q̇)q̇ + g(q)`` from its recursive
Newton–Euler code. Nothing of the dynamics is written here.

Units
-----
Each arm has a *workspace unit*: the unit of the positions a dynamical system sees (the
thesis' demonstrations are in centimetres, the Panda works in metres). ``length_unit`` is the
size of that unit in metres. Positions given to or returned by :meth:`Arm.position`,
:meth:`Arm.pose` and :meth:`Arm.inverse_kinematics` are in workspace units; Jacobians, masses,
torques and forces are SI (m, kg, N·m, N).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .._validation import as_float_array, check_option, check_positive_float
from ..exceptions import DataError
from ..math import quaternion
from . import _backend

__all__ = ["Arm", "ThesisArm", "PandaArm", "thesis_arm_ik", "thesis_arm_reach"]

#: Table 2 of the thesis (modified/Craig DH: α_{i−1}, a_{i−1}, d_i), lengths in workspace units.
THESIS_DH: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, 0.0),
    (np.pi / 2, 0.0, 5.0),
    (0.0, 45.0, 0.0),
)
#: The end-effector row of Table 2: α = 0, a = 45 (a translation along x of the last frame).
THESIS_TOOL_A = 45.0


class Arm:
    """A serial arm simulated with roboticstoolbox; subclasses build the ``DHRobot``.

    Attributes
    ----------
    name : str
        Short name used by :func:`make_arm`.
    length_unit : float
        Metres per workspace unit.
    """

    name: ClassVar[str] = ""
    supports_orientation: ClassVar[bool] = False
    #: Default stop distance of :func:`~stableds.sim.simulate_arm`, workspace units.
    default_tol: ClassVar[float] = 0.5
    #: Largest motor torque per joint (N·m), or None for an arm without published limits;
    #: :func:`~stableds.sim.simulate_arm` saturates the commanded torque at it.
    torque_limits: ClassVar[tuple[float, ...] | None] = None

    length_unit: float

    def __init__(self) -> None:
        self._robots: dict[float, Any] = {}
        self._ets_cache: Any = None

    # -- library objects ---------------------------------------------------------------------
    def robot(self, payload: float = 0.0) -> Any:
        """The roboticstoolbox ``DHRobot``, optionally with a point ``payload`` (kg) at the tool.

        Raises
        ------
        ImportError
            roboticstoolbox-python is not installed (``pip install "stableds[robot]"``).
        """
        payload = check_positive_float(payload, "payload", allow_zero=True)
        if payload not in self._robots:
            self._robots[payload] = _with_payload(self._build_robot(), payload)
        return self._robots[payload]

    def _build_robot(self) -> Any:
        raise NotImplementedError

    @property
    def _ets(self) -> Any:
        if self._ets_cache is None:
            self._ets_cache = self.robot().ets()
        return self._ets_cache

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return int(self.robot().n)

    @property
    def posture(self) -> np.ndarray:
        """Preferred joint configuration (rad): IK seed and null-space posture target."""
        raise NotImplementedError

    @property
    def joint_limits(self) -> np.ndarray:
        """Joint limits (2, n) in rad."""
        return np.asarray(self.robot().qlim, dtype=float)

    # -- kinematics --------------------------------------------------------------------------
    def transform(self, q: np.ndarray) -> np.ndarray:
        """Base-to-tool homogeneous transform (4, 4), translation in metres."""
        return self._ets.eval(np.asarray(q, dtype=float))

    def position(self, q: np.ndarray) -> np.ndarray:
        """End-effector position (3,) in workspace units."""
        return self.transform(q)[:3, 3] / self.length_unit

    def pose(self, q: np.ndarray) -> np.ndarray:
        """End-effector pose (7,): position in workspace units, unit quaternion (w, x, y, z)."""
        T = self.transform(q)
        return np.concatenate([T[:3, 3] / self.length_unit, quaternion.from_matrix(T[:3, :3])])

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian (6, n) in the base frame: rows (v [m/s], ω [rad/s])."""
        return self._ets.jacob0(np.asarray(q, dtype=float))

    # -- dynamics ----------------------------------------------------------------------------
    def dynamics(self, q: np.ndarray, qd: np.ndarray, *, payload: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Mass matrix M(q) (n, n) and bias torque h = C(q, q̇)q̇ + g(q) (n,), SI units."""
        # One batched Newton–Euler call: rows (q, 0, e_i) give M e_i + g, row (q, 0, 0) gives
        # g and row (q, q̇, 0) gives h, so M = [τ_i − g].
        robot = self.robot(payload)
        n = len(q)
        Q = np.broadcast_to(q, (n + 2, n))
        Qd = np.zeros((n + 2, n))
        Qd[n + 1] = qd
        Qdd = np.zeros((n + 2, n))
        Qdd[:n] = np.eye(n)
        tau = np.asarray(robot.rne(Q, Qd, Qdd), dtype=float)
        g = tau[n]
        return (tau[:n] - g).T, tau[n + 1]

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """g(q) (n,) in N·m."""
        return np.asarray(self.robot().gravload(np.asarray(q, dtype=float)), dtype=float)

    # -- inverse kinematics ------------------------------------------------------------------
    def inverse_kinematics(self, target: Any, *, name: str = "target",
                           seed: Any = None) -> np.ndarray:
        """Joint configuration (n,) that puts the end effector at ``target``.

        Parameters
        ----------
        target : array-like (3,) or (7,)
            Position (workspace units), or pose (position, quaternion w, x, y, z) for arms with
            :attr:`supports_orientation`.
        name : str
            How errors call the point (e.g. ``"start"``).
        seed : array-like (n,), optional
            A joint configuration the solution should stay close to: the IK then returns the
            solution on the initial guess's branch (elbow, wrist) rather than the one nearest the
            arm's :attr:`posture` (see :meth:`start_configuration`).

        Raises
        ------
        DataError
            The point is outside the reachable workspace or the IK does not converge; the
            message names the point, the arm's reach and what to change.
        """
        raise NotImplementedError

    def start_configuration(self, start: Any, target: Any) -> np.ndarray:
        """The joint angles (n,) a run from ``start`` to ``target`` starts from.

        A redundant arm reaches most poses in several configurations (elbow and wrist
        branches); the motion from a start on another branch than the target's may have to
        cross a joint limit, where the velocity IK's clamping loop holds it. So the target's
        configuration is solved first (IK from the :attr:`posture`) and the start's IK is
        seeded with it (:meth:`inverse_kinematics` with ``seed``): the start then lies on the
        branch that reaches the target. This is the start IK of
        :func:`~stableds.sim.simulate_arm` and :func:`~stableds.sim.reachable_starts`.

        Raises
        ------
        DataError
            Start or target not reachable (the message names which).
        """
        q_target = self.inverse_kinematics(target, name="target")
        return self.inverse_kinematics(start, name="start", seed=q_target)

    def reach_from(self, q: np.ndarray, goal: np.ndarray, *, damping: float = 0.01,
                   threshold: float = 0.05, max_iter: int = 100, tol: float = 1e-10,
                   limits: np.ndarray | None = None, max_step: float | None = None
                   ) -> tuple[np.ndarray, float]:
        """Newton steps q ← q + J⁺_λ e of the differential IK from ``q`` towards ``goal``.

        e is the task error in SI units: the position error, and for a pose (7,) the
        rotation vector of q_goal ⊗ q⁻¹. The iterates move continuously from ``q``, so the
        result lies on the branch of ``q`` (what a seeded IK and a Push need).

        Parameters
        ----------
        q : ndarray (n,)
            Initial joint angles (rad).
        goal : ndarray (3,) or (7,)
            Position (workspace units) or pose (position, unit quaternion w, x, y, z).
        damping, threshold : float
            Damped least squares (:func:`~stableds.sim.controller.damped_pseudoinverse`).
        max_iter : int
        tol : float
            Stop when ‖e‖ < tol.
        limits : ndarray (2, n), optional
            Keep the iterates inside [low, high] (clipped after each step); while the steps
            are shortened by ``max_step`` (on the way to the goal, not at it) the null space
            of J also moves joints out of the buffer next to their limits
            (:func:`~stableds.sim.controller.limit_avoidance`, a share
            ``LIMIT_AVOIDANCE_STEP`` of it per step).
        max_step : float, optional
            Largest ‖e‖ (m or rad) used in one step: the iterates then follow the straight
            task-space path to the goal instead of jumping.

        Returns
        -------
        q : ndarray (n,)
        residual : float
            ‖e‖ at ``q``; below ``tol`` when the goal was reached.
        """
        from .controller import damped_pseudoinverse, limit_avoidance, nullspace_projector
        q = np.array(q, dtype=float)
        pose = goal.shape == (7,)
        rows = slice(0, 6 if pose else 3)
        err = np.inf
        for _ in range(max_iter):
            T = self.transform(q)
            e = goal[:3] * self.length_unit - T[:3, 3]
            if pose:
                r = quaternion.multiply(goal[3:], quaternion.conjugate(
                    quaternion.from_matrix(T[:3, :3])))
                e = np.concatenate([e, quaternion.rotation_vector(r if r[0] >= 0 else -r)])
            err = float(np.linalg.norm(e))
            if err < tol:
                break
            if max_step is not None and err > max_step:
                e = e * (max_step / err)
            J = self.jacobian(q)[rows]
            step = damped_pseudoinverse(J, damping, threshold) @ e
            if limits is not None:
                if max_step is not None and err > max_step:  # on the way, not at the goal
                    step = step + LIMIT_AVOIDANCE_STEP * nullspace_projector(J) \
                        @ limit_avoidance(q, limits)
                q = np.clip(q + step, limits[0], limits[1])
            else:
                q = q + step
        return q, err

    def describe_reach(self) -> str:
        """One sentence on the reachable workspace, for error messages."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


# ---------------------------------------------------------------------------------------------
# The thesis arm
# ---------------------------------------------------------------------------------------------
def thesis_arm_reach(point: np.ndarray, *, offset: float, upper: float, fore: float
                     ) -> tuple[float, float]:
    """Squared quantities that decide reachability of ``point`` by the thesis arm.

    Returns
    -------
    rho2_minus_d2 : float
        ρ² − d², ρ the distance from the base axis; must be >= 0 (the arm plane is offset by d).
    planar2 : float
        Squared shoulder–wrist distance u² + w² inside the arm plane; must lie in
        [(a₂ − a₃)², (a₂ + a₃)²].
    """
    rho2 = point[0] ** 2 + point[1] ** 2
    u2 = rho2 - offset**2
    return float(u2), float(max(u2, 0.0) + point[2] ** 2)


def thesis_arm_ik(point: np.ndarray, *, offset: float, upper: float, fore: float,
                  elbow: str = "up") -> np.ndarray:
    """Closed-form IK of the thesis arm (front shoulder branch), angles (3,) in rad.

    With the modified-DH chain of Table 2 the tool position is
    p = Rz(θ₁)(u, −d, w) with u = a₂cθ₂ + a₃cθ₂₃ and w = a₂sθ₂ + a₃sθ₂₃, so
    u = √(ρ² − d²), θ₁ = atan2(p_y, p_x) − atan2(−d, u), and (θ₂, θ₃) solve a planar
    two-link arm. Raises ``ValueError`` for unreachable points (see :class:`ThesisArm`).
    """
    u2, planar2 = thesis_arm_reach(point, offset=offset, upper=upper, fore=fore)
    if u2 < 0:
        raise ValueError("point lies inside the offset cylinder")
    c3 = (planar2 - upper**2 - fore**2) / (2 * upper * fore)
    if c3 > 1 or c3 < -1:
        raise ValueError("point is out of the arm's reach")
    u = np.sqrt(u2)
    w = point[2]
    theta1 = np.arctan2(point[1], point[0]) - np.arctan2(-offset, u)
    s3 = np.sqrt(max(0.0, 1.0 - c3**2))
    theta3 = np.arctan2(-s3 if elbow == "up" else s3, c3)
    theta2 = np.arctan2(w, u) - np.arctan2(fore * np.sin(theta3), upper + fore * np.cos(theta3))
    return np.array([_wrap(theta1), _wrap(theta2), theta3])


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


class ThesisArm(Arm):
    """The thesis' three-revolute-joint arm (PUMA-560-like shoulder), Table 2 of the MSc thesis
    "Robust Guidance of Robotic Manipulators based on Stable-Estimator for Dynamical Systems".

    Modified (Craig) DH rows (α_{i−1}, a_{i−1}, d_i): (0, 0, 0), (π/2, 0, 5), (0, 45, 0), tool
    (0, 45, 0). Joint 1 turns about the vertical z₀; joints 2 and 3 pitch the upper arm and
    forearm (45 each) in a vertical plane offset 5 sideways from the base axis. The shoulder is
    at the origin (height 0).

    Reachable workspace: points whose horizontal distance ρ from the z₀ axis is >= 5 and with
    ρ² − 25 + z² <= 90², i.e. within √(90² + 5²) ≈ 90.14 of the origin.

    Inertial parameters (chosen, the thesis gives none): uniform solid cylinders
    — link 1 (turret) mass 4 kg, radius 8, height 10, axis z₁, centre at the joint;
    link 2 (upper arm) 3 kg, radius 4, length 45 along x₂, centre at its middle;
    link 3 (forearm) 2 kg, radius 3, length 45 along x₃, centre at its middle
    (lengths in workspace units, converted to metres with ``length_unit``). No friction,
    no motor inertia; gravity −9.81 m/s² along z₀.

    Parameters
    ----------
    length_unit : float, default 0.01
        Metres per workspace unit (the thesis' centimetres).
    link_masses : tuple of 3 floats, default (4.0, 3.0, 2.0)
        Masses of links 1–3 in kg; inertias scale with them.
    elbow : {"up", "down"}, default "up"
        Branch of the closed-form IK used for the start configuration.
    """

    name = "arm3"
    default_tol = 0.5

    def __init__(self, *, length_unit: float = 0.01,
                 link_masses: tuple[float, float, float] = (4.0, 3.0, 2.0),
                 elbow: str = "up") -> None:
        super().__init__()
        self.length_unit = check_positive_float(length_unit, "length_unit")
        masses = as_float_array(link_masses, "link_masses", ndim=1)
        if masses.shape != (3,) or np.any(masses <= 0):
            raise ValueError(
                f"link_masses must be three positive masses in kg; got {link_masses!r}.")
        self.link_masses = tuple(float(m) for m in masses)
        self.elbow = check_option(elbow, "elbow", ("up", "down"))

    def __repr__(self) -> str:
        return (f"ThesisArm(length_unit={self.length_unit!r}, link_masses={self.link_masses!r}, "
                f"elbow={self.elbow!r})")

    @property
    def posture(self) -> np.ndarray:
        return np.array([0.0, np.pi / 4, -np.pi / 2])

    def _build_robot(self) -> Any:
        rtb = _backend.rtb()
        sm = _backend.spatialmath()
        s = self.length_unit
        m1, m2, m3 = self.link_masses
        inertias = (
            _cylinder_inertia(m1, 8.0 * s, 10.0 * s, axis=2),
            _cylinder_inertia(m2, 4.0 * s, 45.0 * s, axis=0),
            _cylinder_inertia(m3, 3.0 * s, 45.0 * s, axis=0),
        )
        coms = ((0.0, 0.0, 0.0), (22.5 * s, 0.0, 0.0), (22.5 * s, 0.0, 0.0))
        links = []
        for (alpha, a, d), m, inertia, com in zip(THESIS_DH, self.link_masses, inertias, coms,
                                                   strict=True):
            links.append(rtb.RevoluteMDH(
                alpha=alpha, a=a * s, d=d * s, m=m, r=list(com), I=inertia, Jm=0.0, G=1.0,
                B=0.0, Tc=[0.0, 0.0], qlim=[-np.pi, np.pi]))
        return rtb.DHRobot(links, name="thesis-arm3", tool=sm.SE3.Tx(THESIS_TOOL_A * s),
                           gravity=[0.0, 0.0, -9.81])

    def describe_reach(self) -> str:
        r = np.hypot(45.0 + THESIS_TOOL_A, 5.0)
        return (f"the thesis arm reaches points within {r:.2f} of the shoulder at the origin "
                "(links 45 + 45, sideways offset 5) and at least 5 from the vertical base axis")

    def inverse_kinematics(self, target: Any, *, name: str = "target",
                           seed: Any = None) -> np.ndarray:
        """Closed-form IK (:func:`thesis_arm_ik`) on the :attr:`elbow` branch; with ``seed``,
        on the elbow branch nearest the seed (see :meth:`Arm.inverse_kinematics`)."""
        point = as_float_array(target, name, ndim=1)
        if point.shape != (3,):
            raise DataError(
                f"{name} must be a 3-D position (x, y, z) for the thesis arm; got shape "
                f"{point.shape}. The 3-joint arm controls position only.")
        u2, planar2 = thesis_arm_reach(point, offset=5.0, upper=45.0, fore=THESIS_TOOL_A)
        where = f"{name} {np.array2string(point, precision=3)}"
        if u2 < 0:
            raise DataError(
                f"{where} is {np.hypot(point[0], point[1]):.3f} from the vertical base axis; "
                f"{self.describe_reach()}. Move the point further out horizontally.")
        if planar2 > (45.0 + THESIS_TOOL_A) ** 2:
            raise DataError(
                f"{where} is {np.linalg.norm(point):.3f} from the shoulder; "
                f"{self.describe_reach()}. Move the point closer, or rescale the data "
                "(e.g. to centimetres) so that it fits the workspace.")
        if seed is None:
            return thesis_arm_ik(point, offset=5.0, upper=45.0, fore=THESIS_TOOL_A,
                                 elbow=self.elbow)
        seed = _check_seed(seed, 3)
        branches = [thesis_arm_ik(point, offset=5.0, upper=45.0, fore=THESIS_TOOL_A,
                                  elbow=elbow) for elbow in (self.elbow, "down" if
                                                             self.elbow == "up" else "up")]
        return min(branches, key=lambda q: float(np.linalg.norm(q - seed)))


def _check_seed(seed: Any, n: int) -> np.ndarray:
    out = as_float_array(seed, "seed", ndim=1)
    if out.shape != (n,):
        raise DataError(f"seed must hold {n} joint angles in rad; got shape {out.shape}.")
    return out


def _cylinder_inertia(mass: float, radius: float, length: float, *, axis: int) -> list[float]:
    """Diagonal inertia (Ixx, Iyy, Izz) of a uniform solid cylinder about its centre."""
    axial = 0.5 * mass * radius**2
    transverse = mass * (3 * radius**2 + length**2) / 12.0
    diag = [transverse] * 3
    diag[axis] = axial
    return diag


def _with_payload(robot: Any, payload: float) -> Any:
    """Copy of ``robot`` with a point mass ``payload`` at the tool origin, merged into the last
    link (centre of mass shifted, inertia by the parallel-axis theorem)."""
    if payload == 0.0:
        return robot
    out = robot.copy() if hasattr(robot, "copy") else None
    if out is None:  # pragma: no cover - every supported rtb version has copy()
        raise RuntimeError("this roboticstoolbox version cannot copy robots")
    link = out.links[-1]
    m, r, inertia = float(link.m), np.asarray(link.r, float), np.asarray(link.I, float)
    p = np.asarray(robot.tool.A if hasattr(robot.tool, "A") else robot.tool, float)[:3, 3]
    m_new = m + payload
    r_new = (m * r + payload * p) / m_new

    def shift(mass: float, offset: np.ndarray) -> np.ndarray:
        return mass * (offset @ offset * np.eye(3) - np.outer(offset, offset))

    link.I = inertia + shift(m, r - r_new) + shift(payload, p - r_new)
    link.r = r_new
    link.m = m_new
    return out


# ---------------------------------------------------------------------------------------------
# The 7-joint arm
# ---------------------------------------------------------------------------------------------
#: Share of the joint-limit avoidance direction :meth:`Arm.reach_from` adds per step.
LIMIT_AVOIDANCE_STEP = 0.2
#: A seeded Panda IK keeps joints this far (rad) inside their limits.
SEED_LIMIT_MARGIN = 0.05
#: Largest task error (m or rad) a seeded Panda IK corrects in one Newton step.
SEED_STEP = 0.05
#: Newton steps a seeded Panda IK takes before it gives up (and the unseeded IK is used).
SEED_ITERATIONS = 400


class PandaArm(Arm):
    """Franka Emika Panda (7 revolute joints), roboticstoolbox's ``models.DH.Panda``.

    Kinematic (modified DH) and inertial parameters are the published ones shipped with
    roboticstoolbox-python; the tool frame is the hand's (0.103 m past the flange, turned −45°).
    Motor torques are limited to Franka's published 87 N·m (joints 1–4) and 12 N·m (joints
    5–7), :attr:`torque_limits`.
    Workspace unit: metres. Reach: about 0.855 m from the shoulder at (0, 0, 0.333) to the
    flange, plus the 0.103 m hand.

    Parameters
    ----------
    posture : array-like (7,), optional
        Null-space posture and IK seed; default the model's ready pose ``qr``.
    """

    name = "panda"
    supports_orientation = True
    default_tol = 0.005
    #: Franka Emika's published joint torque limits (N·m), joints 1–7.
    torque_limits = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
    length_unit = 1.0
    shoulder = np.array([0.0, 0.0, 0.333])
    reach = 0.855 + 0.103

    def __init__(self, *, posture: Any = None) -> None:
        super().__init__()
        if posture is not None:
            posture = as_float_array(posture, "posture", ndim=1)
            if posture.shape != (7,):
                raise DataError(
                    f"posture must hold 7 joint angles in rad; got shape {posture.shape}.")
        self._posture = posture

    def __repr__(self) -> str:
        return f"PandaArm(posture={self._posture!r})"

    def _build_robot(self) -> Any:
        return _backend.rtb().models.DH.Panda()

    @property
    def posture(self) -> np.ndarray:
        if self._posture is not None:
            return np.array(self._posture, dtype=float)
        return np.asarray(self.robot().qr, dtype=float)

    def describe_reach(self) -> str:
        x, y, z = (float(c) for c in self.shoulder)
        return (f"the Panda reaches about {self.reach:.3f} m from its shoulder at "
                f"({x:g}, {y:g}, {z:g}) m, within its joint limits")

    def inverse_kinematics(self, target: Any, *, name: str = "target",
                           seed: Any = None) -> np.ndarray:
        """IK of a position (orientation free) or a pose, inside the joint limits.

        Without ``seed``: roboticstoolbox's Levenberg–Marquardt ``ikine_LM`` from the
        :attr:`posture`. With ``seed``: Newton steps of the differential IK from the seed
        (:meth:`Arm.reach_from`, at most ``SEED_STEP`` m or rad of task error per step, so
        the iterates follow the straight path from the initial guess's pose), joints kept
        :data:`SEED_LIMIT_MARGIN` rad inside their limits and pushed out of the buffer
        next to them through the null space; when that does not converge, the unseeded IK.
        """
        point = as_float_array(target, name, ndim=1)
        if point.shape not in ((3,), (7,)):
            raise DataError(
                f"{name} must be a position (3,) or a pose (x, y, z, qw, qx, qy, qz) (7,); "
                f"got shape {point.shape}.")
        where = f"{name} {np.array2string(point[:3], precision=4)}"
        distance = float(np.linalg.norm(point[:3] - self.shoulder))
        if distance > self.reach:
            raise DataError(
                f"{where} is {distance:.3f} m from the shoulder; {self.describe_reach()}. "
                "Move it closer.")
        if point.shape == (7,):
            point = np.concatenate([point[:3], _unit_quaternion(point[3:], name)])
        if seed is not None:
            margin = np.array([[SEED_LIMIT_MARGIN], [-SEED_LIMIT_MARGIN]])
            q, residual = self.reach_from(np.clip(_check_seed(seed, 7), *(self.joint_limits
                                                                          + margin)),
                                          point, limits=self.joint_limits + margin,
                                          max_step=SEED_STEP, max_iter=SEED_ITERATIONS,
                                          damping=1e-3, tol=1e-10)
            if residual < 1e-10:
                return q
        T = np.eye(4)
        T[:3, 3] = point[:3]
        mask = None
        if point.shape == (7,):
            T[:3, :3] = quaternion.to_matrix(point[3:])
        else:
            T[:3, :3] = self.transform(self.posture)[:3, :3]
            mask = [1, 1, 1, 0, 0, 0]
        sol = self._ets.ikine_LM(T, q0=self.posture, ilimit=200, slimit=50, tol=1e-16,
                                 mask=mask, joint_limits=True, seed=0)
        if not sol.success:
            raise DataError(
                f"{where} could not be reached by the Panda's IK within its joint limits "
                f"(residual {float(sol.residual):.2e}); {self.describe_reach()}. Choose a pose "
                "closer to the arm's ready pose or with an orientation the wrist can take.")
        return np.asarray(sol.q, dtype=float)


def _unit_quaternion(quat: np.ndarray, name: str) -> np.ndarray:
    norm = float(np.linalg.norm(quat))
    if not np.isfinite(norm) or abs(norm - 1.0) > 1e-6:
        raise DataError(
            f"{name}'s quaternion (qw, qx, qy, qz) must have unit norm; got norm {norm:.6g}. "
            "Normalize it.")
    return quat / norm
