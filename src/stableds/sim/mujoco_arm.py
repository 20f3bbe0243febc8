"""The Panda in the MuJoCo physics engine (the optional ``mujoco`` extra).

:class:`MuJoCoPandaArm` is :class:`~stableds.sim.PandaArm` with MuJoCo doing the physics: the
package ships ``panda_dh.xml``, an MJCF written from the same kinematic (modified DH) and
inertial parameters as roboticstoolbox's ``models.DH.Panda`` (tests check forward
kinematics, Jacobian, mass matrix and gravity torques against roboticstoolbox), plus a table
top the end effector can touch. Kinematics and dynamics come from MuJoCo (``mj_kinematics``,
``mj_jacSite``, ``mj_fullM``, ``qfrc_bias``) and the plant is advanced by ``mj_step`` with the
commanded torques as applied generalized forces, so contacts with the table act on the arm.
The inverse kinematics of start and target poses is :class:`PandaArm`'s (the models agree),
so roboticstoolbox is needed as well. ``mujoco`` is imported on first use.

MuJoCo: Todorov, Erez & Tassa, "MuJoCo: A physics engine for model-based control", IROS 2012.
"""

from __future__ import annotations

from collections.abc import Sequence
from importlib import resources
from typing import Any

import numpy as np

from .._validation import as_float_array, check_option
from ..demos import Demonstrations
from ..exceptions import DataError
from . import _backend
from .arms import PandaArm, ThesisArm

__all__ = ["MuJoCoPandaArm", "MJCF_FILE", "ARM_NAMES", "make_arm", "reachable_starts",
           "to_panda_workspace", "THESIS3D_CENTRE", "THESIS3D_SCALE"]

#: Where :func:`to_panda_workspace` puts the origin of ``builtin:thesis3d`` (m) and its scale
#: (m per centimetre of the thesis' data): the nine starts then lie 0.26–0.68 m high and
#: 0.27–0.78 m from the shoulder, the target at (0.568, −0.124, 0.398).
THESIS3D_CENTRE = (0.5, 0.0, 0.45)
THESIS3D_SCALE = 0.004

#: The MJCF shipped with the package (in ``stableds/sim``).
MJCF_FILE = "panda_dh.xml"


class MuJoCoPandaArm(PandaArm):
    """Franka Panda simulated by MuJoCo, from the DH Panda's parameters (module docstring).

    Parameters
    ----------
    posture : array-like (7,), optional
        Null-space posture and IK seed; default the ready pose ``qr``.
    table : bool, default True
        Keep the table top (0.8 m × 1.2 m, top at z = 0, centred 0.5 m in front of the base);
        ``False`` removes its collisions.

    Notes
    -----
    An unmodelled ``payload`` of :func:`~stableds.sim.simulate_arm` is simulated with the
    DH model's dynamics (no contacts then): MuJoCo's body inertias cannot take the point mass
    without re-diagonalizing them.
    """

    name = "panda-mujoco"

    def __init__(self, *, posture: Any = None, table: bool = True) -> None:
        super().__init__(posture=posture)
        self.table = bool(table)
        self._mj: tuple[Any, Any, int] | None = None

    def __repr__(self) -> str:
        return f"MuJoCoPandaArm(posture={self._posture!r}, table={self.table!r})"

    def mujoco_model(self) -> tuple[Any, Any, int]:
        """(MjModel, MjData, tool site id), loaded once from the shipped MJCF.

        Raises
        ------
        ImportError
            mujoco is not installed (``pip install "stableds[mujoco]"``).
        """
        if self._mj is None:
            mj = _backend.mujoco()
            xml = resources.files("stableds.sim").joinpath(MJCF_FILE).read_text()
            model = mj.MjModel.from_xml_string(xml)
            if not self.table:
                table = mj.mj_name2id(model, mj.mjtObj.mjOBJ_GEOM, "table")
                model.geom_conaffinity[table] = 0
            site = mj.mj_name2id(model, mj.mjtObj.mjOBJ_SITE, "tool")
            self._mj = (model, mj.MjData(model), site)
        return self._mj

    @property
    def n_joints(self) -> int:
        return 7

    def _kinematics(self, q: np.ndarray) -> tuple[Any, Any, Any, int]:
        mj = _backend.mujoco()
        model, data, site = self.mujoco_model()
        data.qpos[:] = q
        mj.mj_kinematics(model, data)
        return mj, model, data, site

    def transform(self, q: np.ndarray) -> np.ndarray:
        _, _, data, site = self._kinematics(np.asarray(q, dtype=float))
        T = np.eye(4)
        T[:3, :3] = data.site_xmat[site].reshape(3, 3)
        T[:3, 3] = data.site_xpos[site]
        return T

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        mj, model, data, site = self._kinematics(np.asarray(q, dtype=float))
        mj.mj_comPos(model, data)
        J = np.zeros((6, 7))
        mj.mj_jacSite(model, data, J[:3], J[3:], site)
        return J

    def dynamics(self, q: np.ndarray, qd: np.ndarray, *, payload: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray]:
        if payload:
            return super().dynamics(q, qd, payload=payload)
        mj = _backend.mujoco()
        model, data, _ = self.mujoco_model()
        data.qpos[:] = q
        data.qvel[:] = qd
        mj.mj_forward(model, data)
        M = np.zeros((7, 7))
        mj.mj_fullM(model, data, M)
        return M, data.qfrc_bias.copy()

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        return self.dynamics(np.asarray(q, dtype=float), np.zeros(7))[1]

    def physics_step(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt: float
                     ) -> tuple[np.ndarray, np.ndarray]:
        """One ``mj_step`` of length ``dt`` from (q, q̇) under the joint torques ``tau``
        (contacts with the table included); returns the new (q, q̇)."""
        mj = _backend.mujoco()
        model, data, _ = self.mujoco_model()
        model.opt.timestep = dt
        data.qpos[:] = q
        data.qvel[:] = qd
        data.qfrc_applied[:] = tau
        mj.mj_step(model, data)
        data.qfrc_applied[:] = 0.0
        return data.qpos.copy(), data.qvel.copy()


ARM_NAMES = ("arm3", "panda", "panda-mujoco")


def make_arm(name: str, **settings: Any) -> PandaArm | ThesisArm:
    """Build an arm by name: ``"arm3"`` (:class:`~stableds.sim.ThesisArm`), ``"panda"``
    (:class:`~stableds.sim.PandaArm`) or ``"panda-mujoco"`` (:class:`MuJoCoPandaArm`).

    Raises
    ------
    ValueError
        An unknown name.
    """
    check_option(name, "name", ARM_NAMES)
    return {"arm3": ThesisArm, "panda": PandaArm, "panda-mujoco": MuJoCoPandaArm}[name](
        **settings)


def reachable_starts(arm: PandaArm, demos: Demonstrations, n_starts: int, *,
                     fractions: Sequence[float] = (0.0, 0.1, 0.2, 0.3, 0.4),
                     min_height: float = 0.1, limit_margin: float = 0.04) -> np.ndarray:
    """Up to ``n_starts`` start states on the demonstrations that the Panda reaches.

    Candidates are the points at each fraction of each demo's length (all demos at the first
    fraction, then the next); a candidate is kept when it is at least ``min_height`` m above
    the table top (z = 0) and ``arm.start_configuration(point, demos.attractor)`` (the
    configuration :func:`~stableds.sim.simulate_arm` starts from: the IK seeded with the
    target's) reaches it with every joint at least ``limit_margin`` rad inside its limits.

    Parameters
    ----------
    arm : PandaArm or MuJoCoPandaArm
    demos : Demonstrations
        3-D positions (m) or a pose set (:class:`~stableds.pose.PoseDemonstrations`, with
        ``quaternions``): the starts are then poses (7,).
    n_starts : int
    fractions : sequence of float in [0, 1)
    min_height, limit_margin : float
        Metres above the table; rad inside the joint limits. The seeded start IK keeps
        joints 0.05 rad inside (``arms.SEED_LIMIT_MARGIN``), so the default 0.04 keeps every
        start it reaches and drops those only the unseeded fallback reaches near a limit.

    Returns
    -------
    ndarray (k, 3) or (k, 7), k <= n_starts
    """
    quats = getattr(demos, "quaternions", None)
    low, high = arm.joint_limits
    out: list[np.ndarray] = []
    for frac in fractions:
        for m, pos in enumerate(demos.positions):
            i = int(frac * (len(pos) - 1))
            point = pos[i] if quats is None else np.concatenate([pos[i], quats[m][i]])
            if len(out) >= n_starts or point[2] < min_height:
                continue
            try:
                q = arm.start_configuration(point, demos.attractor)
            except DataError:
                continue
            if np.all(q - low >= limit_margin) and np.all(high - q >= limit_margin):
                out.append(point)
    return np.array(out)


def to_panda_workspace(demos: Demonstrations, *, centre: Any = THESIS3D_CENTRE,
                       scale: float = THESIS3D_SCALE) -> Demonstrations:
    """3-D demonstrations mapped into the Panda's workspace: x ↦ centre + scale · x.

    With the defaults, ``builtin:thesis3d`` (centimetres around the thesis arm's shoulder)
    becomes a task 0.26–0.68 m above the table in front of the Panda (1 cm → 4 mm);
    velocities scale by the same factor, times are kept.

    Raises
    ------
    DataError
        The demonstrations are not 3-D, or ``centre`` is not (3,).
    ValueError
        ``scale`` is not positive.
    """
    if demos.n_dims != 3:
        raise DataError(f"demos must be 3-D positions; got {demos.n_dims}-D. A pose set "
                        "(builtin:pose6d) is already in metres.")
    c = as_float_array(centre, "centre", ndim=1)
    if c.shape != (3,):
        raise DataError(f"centre must be a point (3,) in m; got shape {c.shape}.")
    if not scale > 0:
        raise ValueError(f"scale must be positive (m per data unit); got {scale!r}.")
    return Demonstrations.from_arrays(
        [c + scale * p for p in demos.positions], [scale * v for v in demos.velocities],
        list(demos.times), attractor=c + scale * demos.attractor,
        name=f"{demos.name} in the Panda workspace", length_unit="m")
