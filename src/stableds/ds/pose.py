"""The pose dynamical system: :class:`PoseDS` on SE(3), position and orientation together.

Poses are 7-vectors ``(x, y, z, qw, qx, qy, qz)`` and their velocities twists ``[v, ω]``
(world frame). The position part is a certified Euclidean DS on ``(x, y, z)``; the orientation
part a :class:`~stableds.ds.quaternion.QuaternionDS`. They are decoupled, so the pose
converges when both certified parts do (:class:`PoseCertificate`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .._validation import check_is_fitted, check_positive_float
from ..math.lyapunov import StabilityCertificate
from ..pose import PoseDemonstrations
from .base import DynamicalSystem
from .learners import fit_certified, learner_spec, make_learner, point_function
from .quaternion import QuaternionDS, _PoseDataDS
from .spaces import PoseSpace

__all__ = ["PoseDS", "PoseCertificate", "DEFAULT_POSITION_LEARNER"]

#: Method name (see :data:`stableds.ds.learners.METHODS`) of the default position learner.
DEFAULT_POSITION_LEARNER = "lpvds-pqlf"


@dataclass(frozen=True)
class PoseCertificate:
    """Stability evidence of a :class:`PoseDS`: one certificate per part.

    Attributes
    ----------
    position : StabilityCertificate
    orientation : StabilityCertificate
        On the tangent space of the target orientation (see :class:`QuaternionDS`).
    """

    position: StabilityCertificate
    orientation: StabilityCertificate

    @property
    def holds(self) -> bool:
        """True when both parts are certified."""
        return bool(self.position.holds and self.orientation.holds)

    @property
    def kind(self) -> str:
        return f"pose({self.position.kind}, {self.orientation.kind})"

    @property
    def rate(self) -> float:
        """Guaranteed rate (1/s) of the slower part: both Lyapunov functions decay at least
        as fast as exp(−rate·t), so position and orientation arrive within the slower bound."""
        return float(min(self.position.rate, self.orientation.rate))

    @property
    def message(self) -> str:
        return f"Position: {self.position.message} Orientation: {self.orientation.message}"

    def to_dict(self) -> dict:
        """A JSON-ready summary."""
        orient = self.orientation.to_dict()
        orient["region"] = self.orientation.details.get("region", "")
        return {"kind": self.kind, "holds": self.holds, "rate": self.rate,
                "position": self.position.to_dict(), "orientation": orient}


class PoseDS(_PoseDataDS):
    """Position and orientation DS run together: ``[v, ω] = f(x, q)`` on SE(3).

    The position part ``v = f_p(x)`` and the orientation part ``ω = f_o(q)`` (a
    :class:`QuaternionDS`) are learned from the same demonstrations and are decoupled, so the
    pose converges when both certified parts do.

    ``predict(X)`` maps poses ``(n, 7)`` or ``(7,)`` ``(x, y, z, qw, qx, qy, qz)`` to twists
    ``[v, ω]`` (world frame) ``(n, 6)`` or ``(6,)``; a zero quaternion or NaN raises
    :class:`DataError`. Single poses take a path with no per-call array set-up (timings in
    ``benchmarks/README.md``, "Pose DS and real time").

    Parameters
    ----------
    position_learner : str, DynamicalSystem or dict, default "lpvds-pqlf"
        Certified position model (method name, unfitted model or ``{"class", "params"}``).
    orientation_learner : str, DynamicalSystem or dict, default "lpvds-qlf"
        Tangent-space learner of the :class:`QuaternionDS`.
    position_tol : float, default 1e-3
        Position tolerance (data units, e.g. m) used by :meth:`state_space`.
    angle_tol : float, default 1e-2
        Orientation tolerance in radians used by :meth:`state_space`.

    Attributes
    ----------
    attractor_ : ndarray (7,)
        Target pose.
    position_ : DynamicalSystem
    orientation_ : QuaternionDS
    position_state_, orientation_state_ : dict
        Their ``to_dict()`` forms (what model files store).
    """

    _state_attributes: ClassVar[tuple[str, ...]] = (
        "attractor_", "position_state_", "orientation_state_")
    _state = ("pose", 7, "x, y, z, qw, qx, qy, qz")
    _velocity = ("twists", 6)
    _parts = ("position", "orientation")
    _score_blocks = ((0, 3), (3, 6))

    def __init__(self, *, position_learner: Any = None, orientation_learner: Any = None,
                 position_tol: float = 1e-3, angle_tol: float = 1e-2) -> None:
        self.position_learner = position_learner
        self.orientation_learner = orientation_learner
        self.position_tol = position_tol
        self.angle_tol = angle_tol

    def _check_settings(self) -> None:
        check_positive_float(self.position_tol, "position_tol")
        check_positive_float(self.angle_tol, "angle_tol")

    def _fit_demos(self, demos: PoseDemonstrations, target: np.ndarray) -> None:
        self._fit_parts(target, demos.position_demos(), (demos,))

    def _fit_arrays(self, X: np.ndarray, V: np.ndarray, target: np.ndarray) -> None:
        self._fit_parts(target, (X[:, :3], V[:, :3]), (X[:, 3:], V[:, 3:]))

    def _fit_parts(self, target: np.ndarray, position_data: Any, orientation_args: tuple
                   ) -> None:
        position = make_learner(self.position_learner, "position_learner",
                                DEFAULT_POSITION_LEARNER)
        fit_certified(position, position_data, target[:3], "position_learner")
        orientation = QuaternionDS(learner=self.orientation_learner)
        orientation.fit(*orientation_args, attractor=target[3:])
        self._set_parts(target, position=position, orientation=orientation)

    def _part_target(self, name: str) -> tuple[type[DynamicalSystem] | None, np.ndarray]:
        if name == "position":
            return None, np.asarray(self.attractor_[:3])
        return QuaternionDS, np.asarray(self.attractor_[3:])

    def _after_load(self) -> None:
        super()._after_load()
        self._fp = self.position_._predict
        self._fo = self.orientation_._predict
        self._fp_point = point_function(self.position_)
        self._fo_point = self.orientation_._fast.velocity

    def to_dict(self) -> dict[str, Any]:
        data = super().to_dict()
        data["params"] = {**data["params"],
                          "position_learner": learner_spec(self.position_learner),
                          "orientation_learner": learner_spec(self.orientation_learner)}
        return data

    def _predict(self, X: np.ndarray) -> np.ndarray:
        out = np.empty((len(X), 6))
        if len(X) == 1:
            out[0, :3] = self._fp_point(X[0, :3])
            out[0, 3:] = self._fo_point(X[0, 3:])
            return out
        out[:, :3] = self._fp(X[:, :3])
        out[:, 3:] = self._fo(X[:, 3:])
        return out

    def stability_certificate(self) -> PoseCertificate:
        """Both parts' certificates (``.position``, ``.orientation``, ``.holds``)."""
        check_is_fitted(self, self._state_attributes)
        return PoseCertificate(self.position_.stability_certificate(),
                               self.orientation_.stability_certificate())

    def state_space(self) -> PoseSpace:
        """The space :func:`stableds.rollout.rollout` integrates on (see :class:`PoseSpace`)."""
        return PoseSpace(self.position_tol, self.angle_tol)
