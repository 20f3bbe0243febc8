"""The orientation dynamical system: :class:`QuaternionDS` on unit quaternions (S³).

Conventions
-----------
* Quaternions are unit quaternions (w, x, y, z); poses are 7-vectors
  ``(x, y, z, qw, qx, qy, qz)``; angular velocities ω are in the **world frame**
  (``q̇ = ½ (0, ω) ⊗ q``), see :mod:`stableds.math.quaternion`.
* :class:`QuaternionDS` maps ``(n, 4)`` orientations to ``(n, 3)`` angular velocities;
  :class:`stableds.ds.pose.PoseDS` runs it beside a position DS on ``(n, 7)`` poses.

The orientation DS
------------------
With target q* and ``u = log(q*⁻¹ ⊗ q) ∈ ℝ³`` (taken after moving q to the hemisphere of q*,
so that ``q`` and ``−q`` give the same u and ``‖u‖ ≤ π/2``), a Euclidean DS ``u̇ = g(u)``
with attractor 0 is learned by a certified library model (default LPV-DS with a QLF). The
demonstrations' u come from the log map and their u̇ from their angular velocities through
the exact inverse Jacobian, ``u̇ = ½ J_l(2u)⁻¹ R(q*)ᵀ ω``. Predictions use the exact forward
relation ``ω = 2 R(q*) J_l(2u) g(u)`` (derived in :mod:`stableds.math.quaternion`), so the
orientation ``q(t) = q* ⊗ exp(u(t))`` obtained by integrating ω has ``u̇ = g(u)`` exactly and
``u → 0`` (q → q*) follows from g's Lyapunov certificate on u.

Region of convergence. The chart ``u`` covers every rotation except those by exactly π from
q* (the cut locus, ``‖u‖ = π/2``: there the hemisphere choice is ambiguous, both choices
are valid and point the flow inwards). With the QLF certificate (``V(u) = uᵀu``, default)
``‖u‖`` decreases along every trajectory, the chart is never left, and every orientation off
the cut locus converges to q*. With a P-QLF (``V = uᵀPu``) convergence is guaranteed on the
sublevel set ``V(u) < λ_min(P) π²/4`` (the largest one inside the chart); it is reported in the
certificate's ``details``. Training samples are mapped into the chart one by one, so a
demonstration that passes more than π away from q* on its way contributes a jump in u there.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np

from .._progress import ProgressCallback, reporting
from .._validation import as_float_array, as_points, check_is_fitted
from ..demos import Demonstrations
from ..exceptions import DataError, ModelFileError
from ..math import quaternion as quat
from ..math.lyapunov import StabilityCertificate
from ..pose import PoseDemonstrations
from .base import DynamicalSystem, model_class, state_array
from .learners import fit_certified, learner_spec, make_learner, point_function
from .spaces import QuaternionSpace

__all__ = ["QuaternionDS", "DEFAULT_ORIENTATION_LEARNER", "DEFAULT_TANGENT_SETTINGS"]

#: Method name (see :data:`stableds.ds.learners.METHODS`) of the default tangent-space
#: learner: the QLF keeps ‖u‖ decreasing, hence convergence from every orientation off the cut
#: locus.
DEFAULT_ORIENTATION_LEARNER = "lpvds-qlf"
#: Settings the default tangent-space learner (``learner=None``) is built with, on top of the
#: method's: the mixture's own posterior as scheduling weights (``temperature=1``), not the
#: turn-checked temperature of position fields. That rule smooths the field's direction per
#: 1 % of the demonstrations' length within a 5 % budget on the mean training velocity
#: error; in the tangent chart that budget does not protect the reproduced orientation path
#: (an orientation field is a loose fit of demonstrations whose orientation follows the task's
#: phase, so its reproductions leave the data and their path depends on the field off it,
#: which the training error does not see: on the RoboTasks recordings the tempered field
#: loses several degrees of orientation error along the path for a few % of training error,
#: ``benchmarks/README.md``, "Coupled pose"); and that limit (20° per step) is one on
#: end-effector paths. The off-data field (``off_data="contract"``) is kept: it is what brings
#: far starts to the target in time (the coupled arrival gaps from far starts).
DEFAULT_TANGENT_SETTINGS: dict[str, Any] = {"temperature": 1.0}
_ZERO_NORM = 1e-12
#: A stored target quaternion may differ from unit norm by this much (fit normalizes it).
QUATERNION_NORM_TOL = 1e-6


def _check_quaternions(Q: np.ndarray, name: str) -> None:
    if np.any(np.einsum("ni,ni->n", Q, Q) < _ZERO_NORM):
        raise DataError(f"{name} contains a zero quaternion; orientations must be non-zero "
                        "(w, x, y, z) quaternions.")


class _PoseDataDS(DynamicalSystem):
    """The fit front-end of the models learned from :class:`~stableds.pose.PoseDemonstrations`
    (or stacked arrays): input checks and the target, then ``_fit_demos`` / ``_fit_arrays``.

    Subclasses name their states in ``_state`` (noun, dimension m, fields) and velocities in
    ``_velocity`` (noun, dimension k); the state ends with the quaternion (w, x, y, z).
    """

    _state: ClassVar[tuple[str, int, str]]
    _velocity: ClassVar[tuple[str, int]]
    #: Names of the nested fitted models: ``<name>_`` is stored as ``<name>_state_`` (its
    #: ``to_dict()``, what model files hold) and rebuilt from it on load.
    _parts: ClassVar[tuple[str, ...]]

    def fit(self, X: PoseDemonstrations | Any, y: Any = None, *, attractor: Any = None,
            progress: ProgressCallback | None = None) -> _PoseDataDS:
        """Learn from pose demonstrations, or from stacked states and world-frame velocities.

        Parameters
        ----------
        X : PoseDemonstrations or array-like (N, m)
            Demonstrations (poses, velocities and times), or stacked states when ``y`` is
            given: quaternions (w, x, y, z), m = 4, for :class:`QuaternionDS`; poses
            (x, y, z, qw, qx, qy, qz), m = 7, for :class:`~stableds.ds.pose.PoseDS`.
        y : array-like (N, k), optional
            Velocities of the stacked states: angular velocities (k = 3) or twists ``[v, ω]``
            (k = 6), world frame.
        attractor : array-like (m,), optional
            Target; required with arrays, overrides the demonstrations' attractor otherwise.
        progress : callable, optional
            See :meth:`DynamicalSystem.fit`.

        Returns
        -------
        self

        Raises
        ------
        TypeError
            Arrays without ``y``, or ``y`` beside PoseDemonstrations.
        DataError
            Malformed data or target.
        ValueError
            Bad settings, or a learner that ends without a valid stability certificate.
        """
        with reporting(progress):
            self._fit_any(X, y, attractor)
        self.n_features_in_ = self._state[1]
        return self

    def _fit_any(self, demos: Any, X_dot: Any, attractor: Any) -> None:
        self._check_settings()
        noun, m, fields = self._state
        velocities, k = self._velocity
        if isinstance(demos, PoseDemonstrations):
            if X_dot is not None:
                raise TypeError("y (velocities) must not be given together with "
                                "PoseDemonstrations.")
            target = demos.attractor[7 - m:] if attractor is None else self._target(attractor)
            self._fit_demos(demos, target)
            return
        if X_dot is None:
            raise TypeError(
                f"fit expects PoseDemonstrations, or {noun}s X (N, {m}) with {velocities} "
                f"y (N, {k}) and attractor=[{fields}]; got {type(demos).__name__} without "
                "y. Use PoseDemonstrations.from_arrays(...)."
            )
        X = as_float_array(demos, "X", ndim=2)
        V = as_float_array(X_dot, "y", ndim=2)
        if X.shape[1] != m or V.shape != (len(X), k):
            raise DataError(f"X must be (N, {m}) {noun}s and y (N, {k}) {velocities}; got "
                            f"{X.shape} and {V.shape}.")
        if attractor is None:
            raise DataError(f"attractor (the target {noun}) is required when fitting from "
                            f"arrays; pass attractor=[{fields}].")
        self._fit_arrays(X, V, self._target(attractor))

    def _stacked(self, demos: Any) -> tuple[np.ndarray, np.ndarray]:
        """The model's states (last m pose columns) and velocities (last k twist columns)."""
        if not isinstance(demos, PoseDemonstrations):
            raise DataError(f"{type(self).__name__} models {self._state[0]}s; score it on "
                            f"PoseDemonstrations, not {type(demos).__name__}.")
        m, k = self._state[1], self._velocity[1]
        return demos.X[:, 7 - m:], demos.twists[:, 6 - k:]

    def _target(self, value: Any) -> np.ndarray:
        noun, m, fields = self._state
        arr = as_float_array(value, "attractor", ndim=1)
        if arr.shape != (m,):
            raise DataError(f"attractor must be a {noun} ({fields}) of shape ({m},); got "
                            f"{arr.shape}.")
        return np.concatenate([arr[:-4], quat.normalize(arr[-4:], name="attractor quaternion")])

    def _check_settings(self) -> None:
        """Validate the settings before fitting (raises ValueError)."""

    def _set_parts(self, target: np.ndarray, **parts: DynamicalSystem) -> None:
        self.attractor_ = target
        for name, model in parts.items():
            setattr(self, f"{name}_", model)
            setattr(self, f"{name}_state_", model.to_dict())
        self._after_load()

    def _part_target(self, name: str) -> tuple[type[DynamicalSystem] | None, np.ndarray]:
        """The class a nested part must be (None: any point model) and its attractor."""
        raise NotImplementedError

    def _check_state(self) -> None:
        """The target ((m,) finite, unit quaternion) and every nested part: a dict that loads
        as a model of the right kind (each validated by its own class), whose attractor is the
        part of the target it drives."""
        noun, m, fields = self._state
        name = type(self).__name__
        target = state_array(self, "attractor_", shape=(m,))
        norm = float(np.linalg.norm(target[-4:]))
        if abs(norm - 1.0) > QUATERNION_NORM_TOL:
            raise ModelFileError(f"{name} field 'attractor_' must end with a unit quaternion "
                                 f"(w, x, y, z); its norm is {norm:.6g}. The file was edited "
                                 "or is corrupted.")
        for part in self._parts:
            field = f"{part}_state_"
            state = getattr(self, field)
            if not (isinstance(state, dict) and isinstance(state.get("class"), str)):
                raise ModelFileError(f"{name} field {field!r} must be a model description "
                                     "{'class', 'params', 'state'}; got "
                                     f"{type(state).__name__}. The file was edited or is "
                                     "corrupted.")
            required, expected = self._part_target(part)
            is_pose = issubclass(model_class(state["class"]), _PoseDataDS)
            if (required is None and is_pose) or (
                    required is not None and state["class"] != required.__name__):
                want = required.__name__ if required is not None else "a point model"
                raise ModelFileError(f"{name} field {field!r} holds a {state['class']}; it "
                                     f"must be {want}. The file was edited or is corrupted.")
            try:
                model = DynamicalSystem.from_dict(state)
            except ModelFileError as exc:
                raise ModelFileError(f"{name} field {field!r}: {exc}") from None
            got = np.asarray(model.attractor_, dtype=float)
            if got.shape != expected.shape or not np.allclose(got, expected, rtol=1e-9,
                                                              atol=1e-9):
                raise ModelFileError(f"{name} field {field!r}: its attractor {got} must be "
                                     f"{expected} (the part of the target it drives). The "
                                     "file was edited or is corrupted.")
            setattr(self, f"{part}_", model)

    def _after_load(self) -> None:
        self.attractor_ = np.asarray(self.attractor_, dtype=float)
        for name in self._parts:
            if getattr(self, f"{name}_", None) is None:
                state = getattr(self, f"{name}_state_")
                setattr(self, f"{name}_", DynamicalSystem.from_dict(state))

    def _fit_demos(self, demos: PoseDemonstrations, target: np.ndarray) -> None:
        raise NotImplementedError

    def _fit_arrays(self, X: np.ndarray, V: np.ndarray, target: np.ndarray) -> None:
        raise NotImplementedError


class QuaternionDS(_PoseDataDS):
    """A globally convergent DS on unit quaternions: ω = f(q) → target q* (module docstring).

    ``predict(X)`` maps quaternions ``(n, 4)`` or ``(4,)`` (w, x, y, z; ``q`` and ``−q``
    give the same result, only the direction of q matters) to world-frame angular velocities
    ``(n, 3)`` or ``(3,)``; a zero quaternion or NaN raises :class:`DataError`.

    Parameters
    ----------
    learner : str, DynamicalSystem or dict, optional
        The certified Euclidean learner of ``u̇ = g(u)``: a method name of
        :data:`stableds.ds.learners.METHODS` (``"lpvds-qlf"``, ``"lpvds-pqlf"``, ``"seds"``,
        ...), an unfitted model (copied, never modified) or ``{"class", "params"}``, used with
        its own settings. ``None`` (default): ``"lpvds-qlf"`` with
        :data:`DEFAULT_TANGENT_SETTINGS` (the posterior's own scheduling weights, τ = 1).

    Attributes
    ----------
    attractor_ : ndarray (4,)
        Target quaternion q* (w, x, y, z).
    learner_ : DynamicalSystem
        The fitted tangent-space model (attractor 0).
    learner_state_ : dict
        ``learner_.to_dict()``, what model files store.
    """

    _state_attributes: ClassVar[tuple[str, ...]] = ("attractor_", "learner_state_")
    _state = ("quaternion", 4, "w, x, y, z")
    _velocity = ("angular velocities", 3)
    _parts = ("learner",)

    def __init__(self, *, learner: Any = None) -> None:
        self.learner = learner

    # -- learning ------------------------------------------------------------------------------
    def _fit_demos(self, demos: PoseDemonstrations, target: np.ndarray) -> None:
        us, uds = [], []
        for q, w in zip(demos.quaternions, demos.angular_velocities, strict=True):
            u = quat.log_at(target, q)
            us.append(u)
            uds.append(quat.angular_to_tangent_velocity(target, u, w))
        self._fit_tangent(target, Demonstrations.from_arrays(
            us, uds, list(demos.times), attractor=np.zeros(3), name=demos.name))

    def _fit_arrays(self, X: np.ndarray, V: np.ndarray, target: np.ndarray) -> None:
        U = quat.log_at(target, quat.normalize(X, name="X"))
        self._fit_tangent(target, (U, quat.angular_to_tangent_velocity(target, U, V)))

    def _fit_tangent(self, target: np.ndarray, data: Any) -> None:
        """Fit the learner on the tangent-space data (u, u̇) with attractor u = 0."""
        learner = make_learner(self.learner, "learner", DEFAULT_ORIENTATION_LEARNER)
        if self.learner is None:
            learner.set_params(**DEFAULT_TANGENT_SETTINGS)
        fit_certified(learner, data, np.zeros(3), "learner")
        self._set_parts(target, learner=learner)

    def _after_load(self) -> None:
        super()._after_load()
        q = self.attractor_
        self._q_conj = quat.conjugate(q)
        self._R = quat.to_matrix(q)
        self._f = self.learner_._predict
        self._fast = _FastOrientation(q, self._R, self.learner_)

    def _part_target(self, name: str) -> tuple[type[DynamicalSystem] | None, np.ndarray]:
        return None, np.zeros(3)  # the tangent-space learner: any point model, attractor u = 0

    def to_dict(self) -> dict[str, Any]:
        data = super().to_dict()
        data["params"] = {"learner": learner_spec(self.learner)}
        return data

    # -- queries -------------------------------------------------------------------------------
    def _predict(self, X: np.ndarray) -> np.ndarray:
        if len(X) == 1:
            return self._fast.velocity(X[0])[None, :]
        _check_quaternions(X, "X")
        u = quat.log(quat.multiply(self._q_conj, X), hemisphere=True)
        return (2.0 * quat.left_jacobian_apply(2.0 * u, self._f(u))) @ self._R.T

    def tangent(self, X: Any) -> np.ndarray:
        """``u = log(q*⁻¹ ⊗ q)`` (hemisphere of q*), shape (n, 3) or (3,)."""
        check_is_fitted(self, self._state_attributes)
        pts, single = as_points(X, "X", 4)
        _check_quaternions(pts, "X")
        u = quat.log(quat.multiply(self._q_conj, pts), hemisphere=True)
        return u[0] if single else u

    def tangent_velocity(self, X: Any) -> np.ndarray:
        """``u̇ = g(u)`` at the orientations ``X``, shape (n, 3) or (3,)."""
        u = self.tangent(X)
        out = self._f(np.atleast_2d(u))
        return out[0] if u.ndim == 1 else out

    def stability_certificate(self) -> StabilityCertificate:
        """The tangent-space learner's certificate on u, with the region of convergence.

        ``details`` holds ``space`` (``"u = log(q*⁻¹ ⊗ q)"``), ``region`` (words) and
        ``level`` (the guaranteed sublevel ``V(u) < level``; ``inf`` for a QLF, meaning every
        orientation off the cut locus).
        """
        check_is_fitted(self, self._state_attributes)
        inner = self.learner_.stability_certificate()
        at_zero = bool(np.allclose(np.asarray(self.learner_.attractor_, dtype=float), 0.0))
        if inner.kind == "qlf":
            level = math.inf
            region = ("every orientation except rotations by exactly π from q* (the cut locus, "
                      "where the log map is undefined)")
        else:
            P = np.eye(3) if inner.P is None else np.asarray(inner.P, dtype=float)
            level = float(np.linalg.eigvalsh(P).min()) * (math.pi / 2) ** 2
            region = f"orientations with V(u) = uᵀPu < {level:.4g} (inside the log chart)"
        holds = bool(inner.holds and at_zero)
        if holds:
            msg = (f"In the tangent space u = log(q*⁻¹ ⊗ q): {inner.message} Converges from "
                   f"{region}.")
        else:
            msg = f"Orientation certificate fails: {inner.message}"
            if not at_zero:
                msg += " The tangent-space attractor is not u = 0."
        lyap = "V(u) = uᵀu" if inner.kind == "qlf" else "V(u) = uᵀ P u"
        return replace(inner, holds=holds, message=msg,
                       lyapunov=f"{lyap}, u = log(q*⁻¹ ⊗ q)",
                       details={**inner.details, "space": "u = log(q*⁻¹ ⊗ q)",
                                "region": region, "level": level})

    def state_space(self) -> QuaternionSpace:
        """The space :func:`stableds.rollout.rollout` integrates on."""
        return QuaternionSpace()


class _FastOrientation:
    """Single-orientation evaluation in plain floats (no per-call numpy overhead).

    The learner is evaluated through its mixture cache when it is a linear mixture; the
    quaternion maths (product, log, J_l, rotation) are scalar expressions of the same
    formulas as the vectorized path.
    """

    def __init__(self, q: np.ndarray, R: np.ndarray, learner: DynamicalSystem) -> None:
        self.qw, self.qx, self.qy, self.qz = (float(c) for c in q)
        self.R = R.tolist()
        self.f = point_function(learner)

    def tangent(self, q: np.ndarray) -> tuple[float, float, float]:
        w, x, y, z = (float(c) for c in q)
        if w * w + x * x + y * y + z * z < _ZERO_NORM:
            raise DataError("X contains a zero quaternion; orientations must be non-zero "
                            "(w, x, y, z) quaternions.")
        a, b, c, d = self.qw, -self.qx, -self.qy, -self.qz
        rw = a * w - b * x - c * y - d * z
        rx = a * x + b * w + c * z - d * y
        ry = a * y - b * z + c * w + d * x
        rz = a * z + b * y - c * x + d * w
        if rw < 0:
            rw, rx, ry, rz = -rw, -rx, -ry, -rz
        n = math.sqrt(rx * rx + ry * ry + rz * rz)
        k = math.atan2(n, rw) / n if n > 1e-300 else 0.0
        return k * rx, k * ry, k * rz

    def velocity(self, q: np.ndarray) -> np.ndarray:
        """ω (3,) at one quaternion q (4,)."""
        ux, uy, uz = self.tangent(q)
        g = self.f(np.array([ux, uy, uz]))
        wx, wy, wz = _scalar_omega_local(ux, uy, uz, float(g[0]), float(g[1]), float(g[2]))
        R = self.R
        return np.array([R[0][0] * wx + R[0][1] * wy + R[0][2] * wz,
                         R[1][0] * wx + R[1][1] * wy + R[1][2] * wz,
                         R[2][0] * wx + R[2][1] * wy + R[2][2] * wz])


def _scalar_omega_local(ux: float, uy: float, uz: float, gx: float, gy: float, gz: float
                        ) -> tuple[float, float, float]:
    """2 J_l(2u) g with scalars: J_l(φ)g = g + a φ×g + b φ×(φ×g)."""
    px, py, pz = 2 * ux, 2 * uy, 2 * uz
    th = math.sqrt(px * px + py * py + pz * pz)
    if th < 1e-8:
        a, b = 0.5 - th * th / 24.0, 1.0 / 6.0 - th * th / 120.0
    else:
        a, b = (1.0 - math.cos(th)) / (th * th), (th - math.sin(th)) / (th * th * th)
    cx, cy, cz = py * gz - pz * gy, pz * gx - px * gz, px * gy - py * gx
    ccx, ccy, ccz = py * cz - pz * cy, pz * cx - px * cz, px * cy - py * cx
    return (2 * (gx + a * cx + b * ccx), 2 * (gy + a * cy + b * ccy),
            2 * (gz + a * cz + b * ccz))
