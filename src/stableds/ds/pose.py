"""The pose dynamical system: :class:`PoseDS` on SE(3), position and orientation together.

Poses are 7-vectors ``(x, y, z, qw, qx, qy, qz)`` and their velocities twists ``[v, ω]``
(world frame). The position part is a certified Euclidean DS v = f_p(x) on ``(x, y, z)``; the
orientation part a :class:`~stableds.ds.quaternion.QuaternionDS` ω = f_o(q).

Coupling: position and orientation arriving together
----------------------------------------------------
Learned separately, the two parts reach their tolerances at unrelated times (a large turn
with a short reach finishes the reach first and keeps turning on the spot). With
``coupling="time"`` (the default) the orientation runs on a state-dependent clock scheduled by
the position's progress: ω = σ(x, q) f_o(q), with

    σ = s^w,   s = clip(T_o / T_p, σ_min, σ_max),
    T_p = (d/‖v‖) ln⁺(d/tol_p),   T_o = (θ/‖ω_o‖) ln⁺(θ/tol_o),
    w = (1 − min(1, ln⁺(d/tol_p) / ln(R/tol_p)))^p,   p = 2,

d = ‖x − x*‖, θ the angle to the target orientation, ω_o = f_o(q), ln⁺ = max(ln, 0). T_p and T_o
are the times each part would still need to reach its tolerance if it kept decaying at its
current local rate (‖v‖/d, ‖ω_o‖/θ): s > 1 hurries an orientation that would arrive late,
s < 1 slows one that would arrive early, so that the orientation's time to go is the
position's, T_o/s = T_p, re-estimated at every state (a feedback, not a timing computed
once). This is the time-scaling coupling of coupled dynamical systems (Shukla & Billard,
"Coupled dynamical system based arm-hand grasping model for learning fast adaptation
strategies", Robotics and Autonomous Systems 2012, where one system's state sets the other's
pace); the orientation part is scheduled by the position state rather than by the position
mixture's responsibilities as in the SE(3) LPV-DS of Sun, Figueroa & Billard ("SE(3)
linear parameter varying dynamical systems for globally asymptotically stable end-effector
control", 2024), so any certified position learner can drive it.

Calibration on the demonstrations: the weight w. Demonstrations stop at zero error in finite
time, so *when* each part crosses its tolerance is not something they show: it is set by the
exponential tails of the learned parts near the target, where their local rates differ. Along
the path, on the other hand, the demonstrations fix the orientation's timing, and there any
σ ≠ 1 departs from it (the raw clock s is not 1 on the demonstrations: the two learned parts
decay at other local rates than the data). The exponent w measures how far the position has
come in log-distance, ℓ_p = ln⁺(d/tol_p), against the demonstrations' reach R (the largest
distance of a training position from the target, :attr:`PoseDS.clock_reach_`): w = 0 — the
clock is neutral, σ = 1, the orientation field as fitted — at the demonstrations' distance
and beyond, rising to w = 1, the full synchronizing clock, at the position tolerance. The
power p = 2 (:data:`CLOCK_WEIGHT_POWER`) keeps σ near 1 over the demonstrated motion and
concentrates the re-timing in the final approach, where the orientation error is small and
re-timing it costs little accuracy (figures in ``benchmarks/README.md``, "Coupled pose").
The price: from starts far from the demonstrated poses (a large turn begun close to the
target) the clock acts late, and the arrivals are further apart than under the raw clock s
over the whole path, which ``coupling="arrival"`` keeps (w = 1; it re-times the demonstrated
motion too).

Why both certificates still hold. The position part is unchanged, so its certificate
(V_p with V̇_p ≤ −λ_p V_p) is untouched. The orientation part's certificate is a Lyapunov
function V_o on the tangent space of q* with ∇V_o · f_o ≤ −λ_o V_o; the coupled field is
σ f_o with the scalar σ = s^w between 1 and s, so σ ∈ [σ_min, σ_max] with σ_min ≤ 1 ≤ σ_max,
σ_min > 0; hence ∇V_o · (σ f_o) = σ ∇V_o · f_o ≤ −σ_min λ_o V_o: V_o still decreases along
every coupled trajectory, whatever x does, at a rate at least σ_min λ_o (σ only re-times the
orientation path, it never changes its direction). The pose is therefore globally
asymptotically stable on the certificate's region, with the guaranteed rate
min(λ_p, σ_min λ_o) that :attr:`PoseCertificate.rate` reports. σ is a continuous function of
the state (the clip, ln⁺ and min are continuous, T_p → 0 gives s → σ_max, and w depends on d
alone), so the coupled field stays continuous; the same holds for ``coupling="arrival"``
(σ = s). ``coupling="none"`` keeps the two parts independent.

The parts' off-data rate. A certified mixture part (SEDS, LPV-DS) blends, away from its
demonstrations, into ẋ = −ρ(x)(x − x*), whose rate rises towards the target up to the
fitted field's own rate there (:func:`~stableds.ds.base.off_data_rate`): a point model
then covers its final approach in a fraction of the time the constant rate ρ takes. Inside a
pose that is what the clock cannot absorb: the calibration weight w leaves σ near 1 until the
position's last log-distance, and σ only re-times the orientation, within [σ_min, σ_max]. A
position part that reaches its tolerance several times faster leaves an orientation that
lags beyond what σ_max recovers in that window (pouring: arrivals 27 % apart from a demo
start), and an orientation part that does leads the position where w is still small
(pose6d: 29 %). PoseDS therefore gives both fitted parts the constant off-data rate ρ
(:func:`~stableds.ds.base.constant_off_data_rate`): both then approach their targets with
exponential tails of the kind the clock's time-to-go estimates T_p, T_o assume, and the
arrivals stay within 20 % of each other (figures in ``benchmarks/README.md``, "Coupled
pose"). Far starts still reach the data at ρ ≥ 3/T. Both certificates still hold (they
count −ρI alone); model files of earlier versions have parts with the constant rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .._validation import check_is_fitted, check_option, check_positive_float
from ..exceptions import ModelFileError
from ..math import quaternion as quat
from ..math.lyapunov import StabilityCertificate
from ..pose import PoseDemonstrations
from .base import DynamicalSystem, constant_off_data_rate
from .learners import fit_certified, learner_spec, make_learner, point_function
from .quaternion import QuaternionDS, _PoseDataDS
from .spaces import PoseSpace

__all__ = ["PoseDS", "PoseCertificate", "DEFAULT_POSITION_LEARNER", "COUPLINGS",
           "SYNC_BOUNDS", "CLOCK_WEIGHT_POWER", "synchronization_factor"]

#: Method name (see :data:`stableds.ds.learners.METHODS`) of the default position learner.
DEFAULT_POSITION_LEARNER = "lpvds-pqlf"
#: ``PoseDS(coupling=...)``: orientation clocked by the position's progress (calibrated on the
#: demonstrations, or the raw clock over the whole path), or independent.
COUPLINGS = ("time", "arrival", "none")
#: (σ_min, σ_max) of the time-scaling coupling (module docstring).
SYNC_BOUNDS = (0.25, 4.0)
#: Exponent p of the clock's calibration weight w = (1 − ℓ_p/ℓ_R)^p (module docstring; the
#: measurements behind p = 2 are in ``benchmarks/README.md``, "Coupled pose").
CLOCK_WEIGHT_POWER = 2.0
_TINY = 1e-200


def synchronization_factor(distance: Any, angle: Any, speed: Any, angular_speed: Any, *,
                           position_tol: float, angle_tol: float, reach: float | None = None,
                           power: float = CLOCK_WEIGHT_POWER,
                           bounds: tuple[float, float] = SYNC_BOUNDS) -> np.ndarray:
    """The orientation's clock rate σ of the time-scaling coupling (module docstring).

    Parameters
    ----------
    distance, angle : array-like (n,)
        Position error d (data units) and orientation error θ (rad) to the target.
    speed, angular_speed : array-like (n,)
        ‖v‖ of the position part and ‖ω‖ of the uncoupled orientation part at the state.
    position_tol, angle_tol : float
        Tolerances the two times to go are counted to.
    reach : float, optional
        The demonstrations' reach R (data units): σ = s^w with the calibration weight w of the
        module docstring, 0 at distance R, 1 at the position tolerance. ``None`` (or R at or
        below the tolerance): w = 1, the raw clock s.
    power : float
        Exponent p of the weight w = (1 − ln⁺(d/tol)/ln(R/tol))^p.
    bounds : (float, float)
        σ_min ∈ (0, 1] and σ_max ≥ 1.

    Returns
    -------
    ndarray (n,)
        σ between 1 and s = clip(T_o / T_p, σ_min, σ_max); s is σ_max once the position is
        within tolerance and the orientation is not, σ_min once the orientation is.
    """
    lo, hi = bounds
    distance, angle, speed, angular_speed = (
        np.asarray(v, dtype=float) for v in (distance, angle, speed, angular_speed))
    # _TINY keeps the divisions finite where a part is at rest (its time to go is then 0 or
    # very large); PoseDS._point_clock_rate is the same expression on floats
    log_p = np.log(np.maximum(distance / position_tol, 1.0))
    t_p = distance / np.maximum(speed, _TINY) * log_p
    t_o = angle / np.maximum(angular_speed, _TINY) * np.log(np.maximum(angle / angle_tol, 1.0))
    raw = np.clip(t_o / np.maximum(t_p, _TINY), lo, hi)
    if reach is None or reach <= position_tol:
        return raw
    weight = (1.0 - np.minimum(log_p / math.log(reach / position_tol), 1.0)) ** power
    return raw ** weight


@dataclass(frozen=True)
class PoseCertificate:
    """Stability evidence of a :class:`PoseDS`: one certificate per part.

    Attributes
    ----------
    position : StabilityCertificate
    orientation : StabilityCertificate
        On the tangent space of the target orientation (see :class:`QuaternionDS`), of the
        uncoupled orientation part.
    orientation_scale : float
        The smallest clock rate σ_min of the coupling (1 without coupling): the coupled
        orientation part decays at least at ``orientation_scale × orientation.rate``.
    """

    position: StabilityCertificate
    orientation: StabilityCertificate
    orientation_scale: float = 1.0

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
        as fast as exp(−rate·t), so position and orientation arrive within the slower bound
        (the orientation's rate times the coupling's σ_min)."""
        return float(min(self.position.rate, self.orientation_scale * self.orientation.rate))

    @property
    def message(self) -> str:
        return f"Position: {self.position.message} Orientation: {self.orientation.message}"

    def to_dict(self) -> dict:
        """A JSON-ready summary."""
        orient = self.orientation.to_dict()
        orient["region"] = self.orientation.details.get("region", "")
        return {"kind": self.kind, "holds": self.holds, "rate": self.rate,
                "position": self.position.to_dict(), "orientation": orient,
                "orientation_scale": self.orientation_scale}


class PoseDS(_PoseDataDS):
    """Position and orientation DS run together: ``[v, ω] = f(x, q)`` on SE(3).

    The position part ``v = f_p(x)`` and the orientation part ``ω = f_o(q)`` (a
    :class:`QuaternionDS`) are learned from the same demonstrations; with the default
    ``coupling="time"`` the orientation runs at the clock rate σ(x, q) of
    :func:`synchronization_factor`, ω = σ f_o(q), so that both reach their tolerances
    together; the pose converges when both certified parts do (module docstring).

    ``predict(X)`` maps poses ``(n, 7)`` or ``(7,)`` ``(x, y, z, qw, qx, qy, qz)`` to twists
    ``[v, ω]`` (world frame) ``(n, 6)`` or ``(6,)``; a zero quaternion or NaN raises
    :class:`DataError`. Single poses take a path with no per-call array set-up (timings in
    ``benchmarks/README.md``, "Pose DS and real time").

    Parameters
    ----------
    position_learner : str, DynamicalSystem or dict, default "lpvds-pqlf"
        Certified position model (method name, unfitted model or ``{"class", "params"}``).
    orientation_learner : str, DynamicalSystem or dict, optional
        Tangent-space learner of the :class:`QuaternionDS`; ``None`` (default): its default,
        LPV-DS QLF with the posterior's own scheduling weights
        (:data:`~stableds.ds.quaternion.DEFAULT_TANGENT_SETTINGS`).
    position_tol : float, default 1e-3
        Position tolerance (data units, e.g. m) used by :meth:`state_space`.
    angle_tol : float, default 1e-2
        Orientation tolerance in radians used by :meth:`state_space` and the coupling.
    coupling : {"time", "arrival", "none"}, default "time"
        ``"time"``: the orientation clocked by the position's progress, calibrated to be
        neutral over the demonstrated motion (module docstring); ``"arrival"``: the raw clock
        s (w = 1) over the whole path, which synchronizes the arrivals from any start but
        re-times the demonstrated orientation motion too; ``"none"``: the two parts
        independent. Model files written before this option load with ``"none"`` (their
        behaviour).

    Attributes
    ----------
    attractor_ : ndarray (7,)
        Target pose.
    position_ : DynamicalSystem
    orientation_ : QuaternionDS
    position_state_, orientation_state_ : dict
        Their ``to_dict()`` forms (what model files store).
    clock_reach_ : float or None
        The demonstrations' reach R: the largest distance of a training position from the
        target position (data units), where the clock of ``coupling="time"`` is neutral.
        ``None`` in model files written before the calibration (their raw clock, w = 1).
    """

    _state_attributes: ClassVar[tuple[str, ...]] = (
        "attractor_", "position_state_", "orientation_state_", "clock_reach_")
    _state = ("pose", 7, "x, y, z, qw, qx, qy, qz")
    _velocity = ("twists", 6)
    _parts = ("position", "orientation")
    _score_blocks = ((0, 3), (3, 6))
    _legacy_params: ClassVar[dict[str, Any]] = {"coupling": "none"}
    _legacy_state: ClassVar[dict[str, Any]] = {"clock_reach_": None}

    def __init__(self, *, position_learner: Any = None, orientation_learner: Any = None,
                 position_tol: float = 1e-3, angle_tol: float = 1e-2,
                 coupling: str = "time") -> None:
        self.position_learner = position_learner
        self.orientation_learner = orientation_learner
        self.position_tol = position_tol
        self.angle_tol = angle_tol
        self.coupling = coupling

    def _check_settings(self) -> None:
        check_positive_float(self.position_tol, "position_tol")
        check_positive_float(self.angle_tol, "angle_tol")
        check_option(self.coupling, "coupling", COUPLINGS)

    def _fit_demos(self, demos: PoseDemonstrations, target: np.ndarray) -> None:
        self._fit_parts(target, demos.position_demos(), (demos,), demos.X[:, :3])

    def _fit_arrays(self, X: np.ndarray, V: np.ndarray, target: np.ndarray) -> None:
        self._fit_parts(target, (X[:, :3], V[:, :3]), (X[:, 3:], V[:, 3:]), X[:, :3])

    def _fit_parts(self, target: np.ndarray, position_data: Any, orientation_args: tuple,
                   positions: np.ndarray) -> None:
        self.clock_reach_ = float(np.linalg.norm(positions - target[:3], axis=1).max())
        position = make_learner(self.position_learner, "position_learner",
                                DEFAULT_POSITION_LEARNER)
        fit_certified(position, position_data, target[:3], "position_learner")
        orientation = QuaternionDS(learner=self.orientation_learner)
        orientation.fit(*orientation_args, attractor=target[3:])
        # both parts' off-data fields at their constant rate (module docstring)
        constant_off_data_rate(position)
        constant_off_data_rate(orientation.learner_)
        orientation._set_parts(orientation.attractor_, learner=orientation.learner_)
        self._set_parts(target, position=position, orientation=orientation)

    def _part_target(self, name: str) -> tuple[type[DynamicalSystem] | None, np.ndarray]:
        if name == "position":
            return None, np.asarray(self.attractor_[:3])
        return QuaternionDS, np.asarray(self.attractor_[3:])

    def _check_state(self) -> None:
        super()._check_state()
        reach = self.clock_reach_
        if reach is not None and not (isinstance(reach, (int, float))
                                      and not isinstance(reach, bool)
                                      and math.isfinite(reach) and reach >= 0):
            raise ModelFileError(f"PoseDS field 'clock_reach_' must be a finite distance >= 0 "
                                 f"or null; got {reach!r}. The file was edited or is "
                                 "corrupted.")

    def _after_load(self) -> None:
        super()._after_load()
        reach = self.clock_reach_
        calibrated = self.coupling == "time" and reach is not None and reach > self.position_tol
        self._clock_log_reach = math.log(reach / self.position_tol) if calibrated else None
        self._fp = self.position_._predict
        self._fo = self.orientation_._predict
        self._fp_point = point_function(self.position_)
        self._fo_point = self.orientation_._fast.velocity
        check_option(self.coupling, "coupling", COUPLINGS)
        self._coupled = self.coupling != "none"
        self._target_pos = np.asarray(self.attractor_[:3], dtype=float)
        self._target_quat = np.asarray(self.attractor_[3:], dtype=float)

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
            if self._coupled:
                out[0, 3:] *= self._point_clock_rate(X[0], out[0])
            return out
        out[:, :3] = self._fp(X[:, :3])
        out[:, 3:] = self._fo(X[:, 3:])
        if self._coupled:
            out[:, 3:] *= self.clock_rate(X, out)[:, None]
        return out

    def _point_clock_rate(self, x: np.ndarray, v: np.ndarray) -> float:
        """:meth:`clock_rate` of one pose with float arithmetic (the 1 kHz path)."""
        dx = x[:3] - self._target_pos
        q = x[3:] / math.sqrt(x[3:] @ x[3:])
        t = self._target_quat if q @ self._target_quat >= 0 else -self._target_quat
        a, b = q - t, q + t
        theta = 4.0 * math.atan2(math.sqrt(a @ a), math.sqrt(b @ b))
        # synchronization_factor's expression on floats (the batch path uses the function;
        # tests hold the two equal)
        d, ptol, atol = math.sqrt(dx @ dx), self.position_tol, self.angle_tol
        log_p = math.log(max(d / ptol, 1.0))
        t_p = d / max(math.sqrt(v[:3] @ v[:3]), _TINY) * log_p
        t_o = theta / max(math.sqrt(v[3:] @ v[3:]), _TINY) * math.log(max(theta / atol, 1.0))
        lo, hi = SYNC_BOUNDS
        raw = min(max(t_o / max(t_p, _TINY), lo), hi)
        if self._clock_log_reach is None:
            return raw
        return raw ** ((1.0 - min(log_p / self._clock_log_reach, 1.0)) ** CLOCK_WEIGHT_POWER)

    def clock_rate(self, X: np.ndarray, uncoupled: np.ndarray) -> np.ndarray:
        """σ (n,) of the coupling at poses ``X`` (n, 7), given the uncoupled twists (n, 6)."""
        d = np.linalg.norm(X[:, :3] - self._target_pos, axis=1)
        theta = quat.angle(self._target_quat, X[:, 3:])
        return synchronization_factor(
            d, theta, np.linalg.norm(uncoupled[:, :3], axis=1),
            np.linalg.norm(uncoupled[:, 3:], axis=1), position_tol=self.position_tol,
            angle_tol=self.angle_tol, power=CLOCK_WEIGHT_POWER,
            reach=None if self._clock_log_reach is None else self.clock_reach_)

    def stability_certificate(self) -> PoseCertificate:
        """Both parts' certificates (``.position``, ``.orientation``, ``.holds``)."""
        check_is_fitted(self, self._state_attributes)
        scale = SYNC_BOUNDS[0] if self.coupling != "none" else 1.0
        return PoseCertificate(self.position_.stability_certificate(),
                               self.orientation_.stability_certificate(), scale)

    def state_space(self) -> PoseSpace:
        """The space :func:`stableds.rollout.rollout` integrates on (see :class:`PoseSpace`)."""
        return PoseSpace(self.position_tol, self.angle_tol)
