"""The interface every dynamical-system model shares, and the mixture-of-linear-systems core.

Conventions
-----------
* States are positions in the user's frame, arrays ``(n_samples, n_dims)``; a single point
  may be passed as ``(n_dims,)`` and comes back with the same shape.
* ``__init__`` only stores settings; :meth:`DynamicalSystem.fit` validates and learns; learned
  attributes end in ``_``; queries call :func:`check_is_fitted` first.
* A model's file form is ``to_dict()``: class name, settings and learned arrays, nothing that
  needs code to be run to be read back.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator

from .._progress import ProgressCallback, reporting
from .._validation import as_float_array, as_points, check_is_fitted, check_option
from ..demos import (
    LENGTH_UNITS,
    MAX_FIT_SAMPLES,
    Demonstrations,
    SampleLimit,
    check_length_unit,
    limit_samples,
    thinned_indices,
)
from ..exceptions import DataError, ModelFileError
from ..math.gaussian import gaussian_log_pdf_quadratic
from ..math.kernel_sum import (
    ONE_POINT_GRID_MIN,
    KernelSumIndex,
    kernel_sum_index,
    kernel_sum_one,
    kernel_sums,
    truncated_sum,
)
from ..math.lyapunov import StabilityCertificate
from ..pose import PoseDemonstrations

_REGISTRY: dict[str, type[DynamicalSystem]] = {}
#: Names of the abstract bases (never loaded from a model file).
_ABSTRACT: set[str] = {"DynamicalSystem"}

#: Points evaluated per block in large batches (keeps the intermediate arrays in cache).
CHUNK = 8192


def model_class(name: str) -> type[DynamicalSystem]:
    """The concrete model class registered under ``name`` (used by model files).

    Raises
    ------
    ModelFileError
        ``name`` is not a registered class, or is an abstract base.
    """
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        known = ", ".join(sorted(_REGISTRY))
        if isinstance(name, str) and name in _ABSTRACT:
            raise ModelFileError(
                f"model class {name!r} is an abstract base, not a model that can be loaded; "
                f"a model file names one of {known}."
            ) from None
        raise ModelFileError(
            f"unknown model class {name!r}; this version of stableds knows {known}."
        ) from None


def registered_models() -> dict[str, type[DynamicalSystem]]:
    """All model classes that can be saved and loaded, by name."""
    return dict(_REGISTRY)


class DynamicalSystem(BaseEstimator):
    """Base class of every learned dynamical system ẋ = f(x).

    Subclasses implement ``_fit(X, X_dot, attractor, demos)``, ``_predict(X)`` and
    ``stability_certificate()``, and list their learned attributes in ``_state_attributes``.

    The scikit-learn estimator protocol comes with the base class, so every model (a new
    one included) is a scikit-learn multi-output regressor from positions to velocities:
    ``get_params(deep=True)`` and ``set_params(**settings)`` (nested ``part__name`` for
    settings that are estimators; an unknown name raises ``ValueError`` naming the valid ones,
    values are checked by ``fit`` as scikit-learn prescribes), ``sklearn.base.clone``, a repr
    of the settings that differ from the defaults, ``fit(X, y)`` with positions and
    velocities, :meth:`score` (the velocity R², higher is better), ``n_features_in_`` after
    ``fit`` and :class:`~stableds.exceptions.NotFittedError` (a subclass of scikit-learn's)
    before it. ``GridSearchCV`` and ``cross_val_score`` therefore accept any model; the
    attractor of array data is passed as a fit parameter (``search.fit(X, y, groups=demo_ids,
    attractor=target)``), see ``examples/grid_search_seds.py``.
    """

    _state_attributes: ClassVar[tuple[str, ...]] = ("attractor_",)
    #: Column blocks of the velocity that :meth:`score` scores separately and averages
    #: (None: one block). Pose models score linear and angular velocities apart, since their
    #: units differ.
    _score_blocks: ClassVar[tuple[tuple[int, int], ...] | None] = None
    #: True for learners that need whole demonstrated paths (Demonstrations), not stacked
    #: (X, y) arrays; their ``fit`` refuses arrays with a DataError saying so.
    _needs_paths: ClassVar[bool] = False
    #: Settings added after model files were written: a file without one loads with this
    #: value (the behaviour it was written with) instead of the new default.
    _legacy_params: ClassVar[dict[str, Any]] = {}
    #: Learned state added after model files were written: a file without one of these fields
    #: loads with this value (the behaviour it was written with).
    _legacy_state: ClassVar[dict[str, Any]] = {}

    def __init_subclass__(cls, *, abstract: bool = False, **kwargs: Any) -> None:
        # Only concrete classes are registered, so a model file cannot name an abstract base
        # (``class LinearMixtureDS(DynamicalSystem, abstract=True)``).
        super().__init_subclass__(**kwargs)
        if abstract:
            _ABSTRACT.add(cls.__name__)
        elif not cls.__name__.startswith("_"):
            _REGISTRY[cls.__name__] = cls

    # -- settings (scikit-learn protocol) ----------------------------------------------------
    def set_params(self, **params: Any) -> DynamicalSystem:
        """Change settings (``name=value``, or ``part__name=value`` inside a setting that is
        itself an estimator); returns self. Values are validated when :meth:`fit` runs.

        Raises
        ------
        ValueError
            A name that is not a setting of this model (the message lists the valid ones).
        """
        valid = self.get_params(deep=True)  # nested names only for estimator-valued settings
        unknown = [name for name in params if name not in valid]
        if unknown:
            raise ValueError(
                f"{type(self).__name__} has no setting {unknown[0]!r}; valid settings are "
                f"{', '.join(sorted(valid))}.")
        return super().set_params(**params)

    def __sklearn_tags__(self) -> Any:
        from sklearn.utils import RegressorTags

        tags = super().__sklearn_tags__()
        tags.estimator_type = "regressor"
        tags.regressor_tags = RegressorTags()
        tags.target_tags.required = True
        tags.target_tags.single_output = False
        tags.target_tags.multi_output = True
        return tags

    def __sklearn_is_fitted__(self) -> bool:
        return all(hasattr(self, a) for a in self._state_attributes)

    # -- pickling (joblib, multiprocessing): caches are rebuilt, as on load -------------------
    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        return {k: v for k, v in state.items()
                if not k.startswith("_") or k == "_sklearn_version"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        if self.__sklearn_is_fitted__():
            self._after_load()

    # -- learning ----------------------------------------------------------------------------
    def fit(self, X: Demonstrations | Any, y: Any = None, *, attractor: Any = None,
            progress: ProgressCallback | None = None,
            max_samples: int | None = MAX_FIT_SAMPLES) -> DynamicalSystem:
        """Learn the model from demonstrations, or from positions and velocities.

        Parameters
        ----------
        X : Demonstrations or array-like (N, d)
            Demonstrations, or stacked positions when ``y`` is given (scikit-learn's form).
        y : array-like (N, d), optional
            Velocities of the stacked positions.
        attractor : array-like (d,), optional
            The target. With arrays it is required (there are no demonstration ends to infer
            it from; scikit-learn's searches pass it on as a fit parameter). With
            Demonstrations it overrides ``X.attractor``; otherwise the attractor the
            demonstrations carry is used: the one given to ``Demonstrations.from_arrays`` (or
            read from the file), used as is, or else the mean of the demos' last points, which
            is refused when those spread (see :func:`check_attractor_inferable`).
        progress : callable, optional
            Called with a :class:`stableds.Progress` after every iteration of the fit's
            iterative steps (SEDS' solver, the PC-GMM / DAMM samplers, nested learners
            included); the library itself never prints. See :mod:`stableds._progress`.
        max_samples : int or None, default ``stableds.demos.MAX_FIT_SAMPLES`` (10 000)
            Data with more samples are thinned to at most this many before learning, by the one
            rule of :func:`stableds.demos.limit_samples` (evenly spaced in time, the same share
            of every demo, each demo's first and last sample kept; stacked arrays are thinned
            as one sequence). None uses every sample. ``fit_info_["subsampling"]`` reports it
            (a :class:`stableds.demos.SampleLimit`).

        Returns
        -------
        self

        Raises
        ------
        DataError
            Malformed data (see :meth:`Demonstrations.from_arrays`), no attractor, or a
            ``max_samples`` below 3 per demonstration.
        """
        if self._needs_paths and not isinstance(X, Demonstrations):
            raise DataError(
                f"{type(self).__name__} learns whole demonstrated paths, so it needs "
                "Demonstrations, not stacked (X, y) arrays; build them with "
                "Demonstrations.from_arrays(positions, dt=..., attractor=...).")
        with reporting(progress):
            Xs, Xd, target, demo_obj, limit = _training_data(X, y, attractor, max_samples)
            self.__dict__.pop("fit_info_", None)
            if "length_unit_" in self._state_attributes:
                self.length_unit_ = None if demo_obj is None else demo_obj.length_unit
            self._fit(Xs, Xd, target, demo_obj)
        self.fit_info_ = {**getattr(self, "fit_info_", {}), "subsampling": limit}
        self.n_features_in_ = int(Xs.shape[1])
        return self

    def _fit(self, X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray,
             demos: Demonstrations | None) -> None:
        raise NotImplementedError

    # -- queries -----------------------------------------------------------------------------
    @property
    def n_dims_(self) -> int:
        check_is_fitted(self)
        return int(self.attractor_.shape[0])

    def predict(self, X: Any) -> np.ndarray:
        """Velocities f(x).

        Parameters
        ----------
        X : array-like (n, d) or (d,)

        Returns
        -------
        ndarray, same shape as ``X``
        """
        check_is_fitted(self, self._state_attributes)
        pts, single = as_points(X, "X", self.attractor_.shape[0])
        out = self._predict(pts)
        return out[0] if single else out

    def _predict(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _stacked(self, demos: Demonstrations | PoseDemonstrations
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The model's inputs and velocities stacked from demonstrations (for :meth:`score`)."""
        if not isinstance(demos, Demonstrations):
            raise DataError(f"{type(self).__name__} models positions; score it on "
                            f"Demonstrations, not {type(demos).__name__}.")
        return demos.X, demos.X_dot

    def score(self, X: Any, y: Any = None, sample_weight: Any = None) -> float:
        """How well the model reproduces demonstrated velocities: the velocity R².

        R² = 1 − Σ_n w_n‖ẏ_n − f(x_n)‖² / Σ_n w_n‖ẏ_n − ȳ‖² (:func:`velocity_r2`): 1 is a
        perfect fit, 0 is no better than the mean velocity, and higher is better, as
        scikit-learn's searches expect. The squared errors are summed over the coordinates
        before the ratio (scikit-learn's ``multioutput="variance_weighted"``) rather than
        averaged per axis, so the score does not depend on the orientation of the frame and
        an axis the demonstrations barely move along does not dominate it; being a ratio, it
        is unit-free and comparable across folds. For pose models linear and angular
        velocities (different units) are scored apart and the two R² averaged.

        Parameters
        ----------
        X : Demonstrations, PoseDemonstrations or array-like (n, d)
            Data, or positions (poses for pose models) when ``y`` is given.
        y : array-like (n, k), optional
            Demonstrated velocities; required with arrays.
        sample_weight : array-like (n,), optional

        Returns
        -------
        float

        Raises
        ------
        NotFittedError
            Before :meth:`fit`.
        DataError
            ``y`` missing with arrays, or of another shape than the predictions.
        """
        check_is_fitted(self, self._state_attributes)
        if isinstance(X, (Demonstrations, PoseDemonstrations)):
            if y is not None:
                raise TypeError("y must not be given together with demonstrations.")
            X, y = self._stacked(X)
        if y is None:
            raise DataError("score needs the demonstrated velocities y with positions X; "
                            "call score(X, y) or score(demos).")
        pred = self.predict(X)
        target = as_float_array(y, "y", ndim=(1, 2))
        if target.shape != pred.shape:
            raise DataError(f"y must have the shape of the predictions {pred.shape}; got "
                            f"{target.shape}.")
        if pred.ndim == 1:
            pred, target = pred[None], target[None]
        return velocity_r2(target, pred, sample_weight=sample_weight, blocks=self._score_blocks)

    def stability_certificate(self) -> StabilityCertificate:
        """Evidence of global asymptotic stability, recomputed from the stored parameters."""
        raise NotImplementedError

    # -- file form ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Settings and learned state as plain Python values and numpy arrays."""
        check_is_fitted(self, self._state_attributes)
        state = {}
        for name in self._state_attributes:
            value = getattr(self, name)
            state[name] = np.asarray(value) if isinstance(value, np.ndarray) else value
        return {"class": type(self).__name__, "params": self.get_params(deep=False),
                "state": state}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DynamicalSystem:
        """Rebuild a fitted model from :meth:`to_dict` output."""
        for key in ("class", "params", "state"):
            if key not in data:
                raise ModelFileError(f"model data lacks the field {key!r}.")
        target = model_class(data["class"]) if cls is DynamicalSystem else cls
        if target.__name__ != data["class"]:
            raise ModelFileError(f"data describes a {data['class']}, not a {target.__name__}.")
        try:
            model = target(**{**target._legacy_params, **data["params"]})
        except TypeError as exc:
            raise ModelFileError(f"settings of {data['class']} do not match: {exc}") from None
        if not isinstance(data["state"], dict):
            raise ModelFileError(f"model data field 'state' must be a mapping of learned "
                                 f"fields; got {type(data['state']).__name__}.")
        state = {**target._legacy_state, **data["state"]}
        missing = [a for a in target._state_attributes if a not in state]
        if missing:
            raise ModelFileError(f"{data['class']} state lacks the field(s) {missing}.")
        for name in target._state_attributes:
            setattr(model, name, state[name])
        try:
            model._check_state()
            model._after_load()
            model.n_features_in_ = int(np.shape(model.attractor_)[0])
        except ModelFileError:
            raise
        except (ValueError, TypeError, IndexError, KeyError, AttributeError,
                np.linalg.LinAlgError) as exc:
            raise ModelFileError(
                f"{data['class']} state is inconsistent ({exc}); the file was edited or is "
                "corrupted. Re-create it with 'stableds fit'."
            ) from None
        return model

    def _check_state(self) -> None:
        """Check learned state read from a file (shapes, finite values) before it is used.

        Raises
        ------
        ModelFileError
            Naming the field, what was expected and what was found.
        """
        state_array(self, "attractor_", ndim=1)

    def _after_load(self) -> None:
        """Recompute caches derived from the learned state."""


def velocity_r2(y_true: np.ndarray, y_pred: np.ndarray, *, sample_weight: Any = None,
                blocks: tuple[tuple[int, int], ...] | None = None) -> float:
    """Coefficient of determination of predicted velocities, summed over coordinates.

    R² = 1 − Σ_n w_n‖y_n − ŷ_n‖² / Σ_n w_n‖y_n − ȳ‖², ȳ the weighted mean velocity (equal to
    scikit-learn's ``r2_score(..., multioutput="variance_weighted")``). With ``blocks``
    (column ranges ``(start, stop)``) each block gets its own R² and their mean is returned.

    Parameters
    ----------
    y_true, y_pred : ndarray (n, k)
    sample_weight : array-like (n,), optional
    blocks : tuple of (int, int), optional

    Returns
    -------
    float
        1 for a perfect fit, 0 for the mean velocity, negative when worse; when every
        y_true equals its mean, 1 if the prediction is exact too, else 0 (scikit-learn's
        convention).

    Raises
    ------
    DataError
        ``sample_weight`` not of length n, negative or all zero.
    """
    n = y_true.shape[0]
    w = np.ones(n) if sample_weight is None else as_float_array(sample_weight, "sample_weight",
                                                                 ndim=1)
    if w.shape != (n,) or np.any(w < 0) or not w.sum() > 0:
        raise DataError(f"sample_weight must be {n} non-negative weights, not all zero; got "
                        f"shape {w.shape}.")
    scores = []
    for start, stop in blocks or ((0, y_true.shape[1]),):
        yt, yp = y_true[:, start:stop], y_pred[:, start:stop]
        mean = np.average(yt, axis=0, weights=w)
        residual = float(np.sum(w * np.sum((yt - yp) ** 2, axis=1)))
        total = float(np.sum(w * np.sum((yt - mean) ** 2, axis=1)))
        scores.append(1.0 - residual / total if total > 0 else float(residual == 0.0))
    return float(np.mean(scores))


#: Last points of the demos may spread at most this fraction of the data's extent before the
#: attractor is considered impossible to infer.
ATTRACTOR_SPREAD = 0.1


def check_attractor_inferable(demos: Demonstrations) -> None:
    """Refuse to infer the attractor as the mean end point when the demos end far apart.

    Raises
    ------
    DataError
        The end points spread more than ``ATTRACTOR_SPREAD`` of the data's extent.
    """
    last = np.array([p[-1] for p in demos.positions])
    lo, hi = demos.bounding_box()
    extent = float(np.linalg.norm(hi - lo))
    spread = float(np.max(np.linalg.norm(last - last.mean(axis=0), axis=1)))
    if spread > ATTRACTOR_SPREAD * extent:
        raise DataError(
            f"cannot infer the attractor: the demonstrations end up to {spread:.3g} apart from "
            f"their mean end point, more than {ATTRACTOR_SPREAD:.0%} of the data extent "
            f"({extent:.3g}). Pass attractor=[...] to fit (or to Demonstrations.from_arrays), "
            "or trim the demos so they end at the target.")


def check_convergent_data(X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray,
                          demos: Demonstrations | None = None) -> int:
    """Reject data from which no DS converging to the attractor can be learned.

    Used by every stable method (SEDS, LPV-DS); returns the number of distinct positions.

    Raises
    ------
    DataError
        All positions at the attractor, fewer than d + 2 distinct positions, a demonstration
        that ends farther from the attractor than it starts, or (without demonstration
        boundaries) every sample moving away from the attractor.

    Warns
    -----
    UserWarning
        More than half of the samples are exact duplicates, or more than half move away from
        the attractor.
    """
    E = X - attractor
    d = X.shape[1]
    dist = np.linalg.norm(E, axis=1)
    speed = np.linalg.norm(X_dot, axis=1)
    if not np.any(dist > 0):
        raise DataError("X: every position equals the attractor; the demonstrations must start "
                        "away from the target.")
    n_unique = len(np.unique(X, axis=0))
    if n_unique < d + 2:
        raise DataError(f"X has only {n_unique} distinct position(s); at least {d + 2} are needed "
                        f"in {d}-D. Remove duplicated samples or record more data.")
    n_dup = len(X) - len(np.unique(np.hstack([X, X_dot]), axis=0))
    if n_dup > len(X) / 2:
        warnings.warn(f"{n_dup} of {len(X)} samples are exact duplicates of others; they weigh "
                      "the fit towards the repeated points.", UserWarning, stacklevel=3)
    if demos is not None:
        away = []
        for m, pos in enumerate(demos.positions):
            d0, d1 = np.linalg.norm(pos[0] - attractor), np.linalg.norm(pos[-1] - attractor)
            if d1 > d0:
                away.append(f"{m} ({d0:.3g} → {d1:.3g})")
        if away:
            raise DataError(
                f"demonstration(s) {', '.join(away)} end farther from the attractor than they "
                "start (distance start → end); a DS that converges to the attractor cannot "
                "reproduce them. Check the attractor, or reverse or remove these demos.")
    moving = (speed > 1e-12 * speed.max()) & (dist > 0)
    outward = np.einsum("ni,ni->n", E[moving], X_dot[moving]) > 0
    if outward.all():
        raise DataError("every sample moves away from the attractor (x - x*)ᵀẋ > 0); a stable "
                        "DS converging to the attractor cannot reproduce the data. Check the "
                        "attractor and the sign of the velocities.")
    if outward.mean() > 0.5:
        warnings.warn(f"{outward.mean():.0%} of the samples move away from the attractor; the "
                      "stable model will reproduce them poorly.", UserWarning, stacklevel=3)
    return n_unique


#: Default margins of the certified methods: the certificate's guaranteed rate λ (V̇ ≤ −λV)
#: is at least RATE_PER_DURATION / T, T the longest demonstration's duration ...
RATE_PER_DURATION = 0.3
#: ... or, for bare (X, X_dot) arrays without times, T ≈ DURATION_PER_RATE · s_x / s_v
#: (RMS distance to the attractor over RMS speed; on the LASA shapes and thesis3d T is
#: 2.4-8.2 times that ratio, so 3 sits near the short end: the faster floor).
DURATION_PER_RATE = 3.0


def duration_margin(X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray,
                    demos: Demonstrations | None = None, *,
                    rate_per_duration: float = RATE_PER_DURATION) -> float:
    """The default rate floor λ₀ = RATE_PER_DURATION / T of the certified methods (1/time).

    The rule: a certificate's time bound (``math.lyapunov``) is t ≤ ln(V₀/(λ_min(P) tol²))/λ,
    so with λ·T fixed every direction of every component closes a given ratio distance/
    tolerance in a fixed number of demonstration durations, whatever the data's units,
    duration or sampling rate. A margin set as a fraction of the data's own rate s_v/s_x
    alone (the earlier rule) left the directions no demonstration moves along contracting
    with time constants of tens of demonstration durations (the crawl of issue 14). The
    value of λ·T is a compromise measured on LASA and thesis3d (``benchmarks/README.md``,
    "Time to target (issue 14)"): a lower floor lets grid starts crawl again, a higher one
    costs velocity accuracy, since every component must then contract in every direction.

    Parameters
    ----------
    X, X_dot : ndarray (N, d)
    attractor : ndarray (d,)
    demos : Demonstrations, optional
        Gives T (the longest ``times[-1] - times[0]``); without it T is estimated as
        ``DURATION_PER_RATE`` RMS distances to the attractor over the RMS speed.
    rate_per_duration : float, default RATE_PER_DURATION
        κ = λ₀·T; SEDS uses its own, lower κ (``stableds.ds.seds.SEDS_RATE_PER_DURATION``).

    Returns
    -------
    float
        λ₀ > 0 in 1/time units.
    """
    T = 0.0
    if demos is not None:
        T = demos.longest_duration
    if not T > 0:
        s_x = float(np.sqrt(np.mean(np.sum((X - attractor) ** 2, axis=1))))
        s_v = float(np.sqrt(np.mean(np.sum(X_dot ** 2, axis=1)))) or 1.0
        T = DURATION_PER_RATE * s_x / s_v
    return rate_per_duration / T


#: ``temperature="auto"``: the field may turn its direction by at most this many degrees over
#: one step along a demonstration (see :func:`scheduling_temperature`) ...
TURN_LIMIT_DEG = 20.0
#: ... a step of this many metres when the demonstrations' length unit is known
#: (:func:`turn_step`) ...
TURN_STEP_METRES = 1e-3
#: ... else of this fraction of the mean demonstration's arc length (0.6–1.5 mm on LASA) ...
TURN_STEP_FRACTION = 0.01
#: ... and at least 1/TURN_MAX_POINTS of the demonstrations' total arc length (bounds the
#: check's cost on long recordings: 20 m of paths at 1 mm) ...
TURN_MAX_POINTS = 20_000
#: ... leaving out the steps within this many steps of a point where the demonstration itself
#: turns by more than TURN_LIMIT_DEG (a corner the field must follow) or of the attractor ...
TURN_EXEMPT_STEPS = 2
#: ... among the τ whose mean training velocity error (1/N) Σ ‖f(x_n) − ẋ_n‖ (the "rmse" of
#: the LASA benchmarks, up to √d) exceeds that of τ = 1 by at most this fraction.
TEMPERATURE_ERROR_BUDGET = 0.05
#: The τ tried by ``temperature="auto"``, smallest first: 1, 1.5, 2.25, ... (≈ 1e3).
TEMPERATURE_LADDER = tuple(float(1.5 ** k) for k in range(18))
#: Settings accepted as ``temperature`` besides a number ≥ 1.
TEMPERATURE_RULES = ("auto",)


def check_temperature(value: Any) -> float | str:
    """A ``temperature`` setting: "auto" or a finite number ≥ 1.

    Raises
    ------
    ValueError
        Naming the setting, the value received and what is accepted.
    """
    if isinstance(value, str) and value in TEMPERATURE_RULES:
        return value
    if not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating)) \
            and np.isfinite(value) and value >= 1.0:
        return float(value)
    raise ValueError(f"temperature must be 'auto' or a number ≥ 1 (1: the mixture's own "
                     f"posterior); got {value!r}.")


def scheduling_temperature(setting: float | str, X: np.ndarray, X_dot: np.ndarray,
                           attractor: np.ndarray, demos: Demonstrations | None,
                           weights: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                           A: np.ndarray, b: np.ndarray, *,
                           resolve: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
                           | None = None) -> float:
    """τ of the scheduling weights γ_k ∝ (π_k N(x | μ_k, Σ_k))^(1/τ) for a ``temperature``
    setting, chosen by the smoothness criterion itself.

    ``"auto"``: the first τ of :data:`TEMPERATURE_LADDER` (1, 1.5, 2.25, ...) at which the
    fitted field f(x) = Σ_k γ_k(x)(A_k x + b_k), followed along every demonstration in steps of
    :func:`turn_step` (1 mm when ``demos.length_unit`` is known, else 1 % of the mean arc
    length), turns its direction by at most
    ``TURN_LIMIT_DEG`` over every step (:func:`field_turn_excess`: the steps near the
    attractor and at the demonstrations' own corners left out), among the τ that keep the
    mean training velocity error within ``TEMPERATURE_ERROR_BUDGET`` of τ = 1's. A model that passes
    with τ = 1 keeps τ = 1 (the fit unchanged); otherwise the switches are smoothed only as far
    as the check needs. Where no τ within the budget passes, the smallest one with the fewest
    failing steps. Without demonstrations (arrays) there are no paths to follow and τ = 1.
    A number is returned as given. The weights stay convex for every τ, so a certificate
    that holds for each component alone holds after tempering.

    Parameters
    ----------
    setting : float or "auto"
    X, X_dot : ndarray (N, d)
        Training positions and velocities (the error budget).
    attractor : ndarray (d,)
    demos : Demonstrations, optional
        The paths, when fitted from demonstrations.
    weights, means, covariances : ndarray (K,), (K, d), (K, d, d)
        The scheduling mixture.
    A, b : ndarray (K, d, d), (K, d)
        The fitted linear systems.
    resolve : callable, optional
        γ (N, K) → (A, b): the systems for a τ > 1, solved again from its tempered weights on
        the training points X (GMR's re-fit, :func:`stableds.ds.gmr.tempered_systems`); the
        check and the error budget then judge the field with those. None: A, b for every τ.

    Returns
    -------
    float
        τ ≥ 1 (with ``resolve``, the caller solves its systems for this τ again).

    Raises
    ------
    ValueError
        ``setting`` is neither "auto" nor a number ≥ 1.
    """
    setting = check_temperature(setting)
    if not isinstance(setting, str):
        return setting

    def caches() -> Iterator[tuple[float, dict]]:
        for tau in TEMPERATURE_LADDER:
            cache = mixture_cache(weights, means, covariances, A, b, temperature=tau)
            if resolve is not None and tau > 1.0:
                cache = mixture_cache(weights, means, covariances,
                                      *resolve(mixture_gamma(X, cache)), temperature=tau)
            yield tau, cache
    return smoothest_field(caches(), X, X_dot, attractor, demos, default=1.0)


def smoothest_field(candidates: Iterable[tuple[Any, dict]], X: np.ndarray, X_dot: np.ndarray,
                    attractor: np.ndarray, demos: Demonstrations | None, *, default: Any
                    ) -> Any:
    """The first of a sequence of fields that passes the turn check within the error budget:
    the search of :func:`scheduling_temperature`, over any candidates.

    The first candidate is the reference: the others may raise its mean training velocity
    error (1/N) Σ ‖f(x_n) − ẋ_n‖ by at most ``TEMPERATURE_ERROR_BUDGET``. The first candidate
    within the budget whose field turns by at most ``TURN_LIMIT_DEG`` over every checked step
    of :func:`turn_step` along every demonstration (:func:`field_turn_excess`) wins; where none
    does, the earliest with the fewest failing steps. The candidates are consumed lazily, so a
    later one is only built when the earlier ones failed.

    Parameters
    ----------
    candidates : iterable of (key, cache)
        The key to return and the field as a :func:`mixture_cache`, reference first.
    X, X_dot : ndarray (N, d)
        Training positions and velocities (the error budget).
    attractor : ndarray (d,)
    demos : Demonstrations, optional
        The paths; without them (or with paths of zero length) ``default`` is returned and no
        candidate is built.
    default : object
        The key returned without paths.

    Returns
    -------
    object
        The winning candidate's key.
    """
    paths = [] if demos is None else [np.asarray(p, dtype=float) for p in demos.positions]
    paths = [p for p in paths if _arc_length(p) > 0]
    if not paths:
        return default
    step = turn_step(paths, demos.length_unit)
    paths = [resample_by_arc_length(p, step) for p in paths]
    keep = checked_steps(paths, attractor)
    best, budget = (np.inf, default), None
    for key, cache in candidates:
        error = float(np.mean(np.linalg.norm(mixture_velocity(X, cache) - X_dot, axis=1)))
        if budget is None:
            budget = (1.0 + TEMPERATURE_ERROR_BUDGET) * error
        elif error > budget:
            continue
        n_over = field_turn_excess(lambda P, c=cache: mixture_velocity(P, c), paths,
                                   attractor, keep=keep)[0]
        if n_over == 0:
            return key
        if n_over < best[0]:
            best = (n_over, key)
    return best[1]


def turn_step(paths: list[np.ndarray], length_unit: str | None) -> float:
    """The arc-length step of the smoothness check along demonstrated paths.

    The rule: 1 mm (:data:`TURN_STEP_METRES`, in the paths' ``length_unit``) when the unit is
    known; else :data:`TURN_STEP_FRACTION` (1 %) of the mean path's arc length, which is
    0.6–1.5 mm on the LASA shapes (60–150 mm long) but means nothing physical. Either way at
    least the total arc length / :data:`TURN_MAX_POINTS`, so that the check's cost stays
    bounded on long recordings.

    Parameters
    ----------
    paths : list of ndarray (n_i, d)
        The demonstrated positions, at least one of positive length.
    length_unit : {"mm", "cm", "m"} or None
        Their unit (:attr:`stableds.demos.Demonstrations.length_unit`).

    Returns
    -------
    float
        The step, in the paths' units.

    Raises
    ------
    DataError
        ``length_unit`` is not a known unit.
    """
    unit = check_length_unit(length_unit)
    lengths = [_arc_length(np.asarray(p, dtype=float)) for p in paths]
    step = (TURN_STEP_FRACTION * float(np.mean(lengths)) if unit is None
            else TURN_STEP_METRES / LENGTH_UNITS[unit])
    return max(step, float(np.sum(lengths)) / TURN_MAX_POINTS)


def turn_angles(V: np.ndarray) -> np.ndarray:
    """Angles in degrees between consecutive rows of V (n, d), shape (n − 1,) (NaN where a row
    vanishes)."""
    speed = np.linalg.norm(V, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        U = V / speed[:, None]
        cos = np.clip(np.einsum("nd,nd->n", U[:-1], U[1:]), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def near_target_windows(points: np.ndarray, target: np.ndarray, radius: float, span: int
                        ) -> np.ndarray:
    """Windows of ``span`` consecutive points (i, …, i + span − 1) of which one lies closer
    than ``radius`` to ``target``, shape (n − span + 1,) of bool: the turning angles that
    involve a point where the field (or the path) is about to vanish."""
    near = np.linalg.norm(points - target, axis=1) < radius
    return np.any(np.lib.stride_tricks.sliding_window_view(near, span), axis=1)


def corner_steps(path_turn: np.ndarray, n_steps: int, *, limit: float = TURN_LIMIT_DEG,
                 window: int = TURN_EXEMPT_STEPS) -> np.ndarray:
    """Steps (points i, i+1) of a resampled path that lie at one of its corners: within
    ``window`` steps of a point where the path itself turns by more than ``limit`` degrees.

    Parameters
    ----------
    path_turn : ndarray (n − 2,)
        The path's own turn, angle j at point j + 1 (:func:`turn_angles` of its chords).
    n_steps : int
        n − 1, the number of steps.

    Returns
    -------
    ndarray (n_steps,) of bool
    """
    corner = np.zeros(n_steps, dtype=bool)
    for j in np.flatnonzero(np.nan_to_num(path_turn) > limit):
        corner[max(0, j - window):j + 1 + window] = True
    return corner


def checked_steps(paths: list[np.ndarray], attractor: np.ndarray, *,
                  limit: float = TURN_LIMIT_DEG, window: int = TURN_EXEMPT_STEPS
                  ) -> list[np.ndarray]:
    """The steps of each resampled path that :func:`field_turn_excess` checks: all but those
    within ``window`` steps of one of the path's own corners (:func:`corner_steps`) or with a
    point closer than ``window`` steps to the attractor. Depends on the paths only, so a
    search over fields computes it once. List of (n_i − 1,) bool arrays (empty for paths of
    fewer than 3 points)."""
    keep = []
    for P in paths:
        if len(P) < 3:
            keep.append(np.zeros(max(len(P) - 1, 0), dtype=bool))
            continue
        step = float(np.linalg.norm(P[1] - P[0]))
        exempt = near_target_windows(P, attractor, window * step, 2) | corner_steps(
            turn_angles(np.diff(P, axis=0)), len(P) - 1, limit=limit, window=window)
        keep.append(~exempt)
    return keep


def field_turn_excess(field: Any, paths: list[np.ndarray], attractor: np.ndarray, *,
                      limit: float = TURN_LIMIT_DEG, window: int = TURN_EXEMPT_STEPS,
                      keep: list[np.ndarray] | None = None) -> tuple[int, float]:
    """How often a field turns its direction by more than ``limit`` degrees over one step
    along paths resampled at a constant arc-length step, the paths' own corners exempt.

    A step is left out when it lies within ``window`` steps of a point where the path itself
    turns by more than ``limit`` (:func:`corner_steps`: a field that follows a drawn corner
    must turn as much) or when one of its points is closer than ``window`` steps to the
    attractor (the field vanishes there); see :func:`checked_steps`.

    Parameters
    ----------
    field : callable
        (n, d) → (n, d) velocities.
    paths : list of ndarray (n_i, d)
        Paths resampled at one arc-length step (:func:`resample_by_arc_length`).
    attractor : ndarray (d,)
    keep : list of ndarray, optional
        :func:`checked_steps` of these paths, when already computed.

    Returns
    -------
    n_over : int
        Steps turning more than ``limit`` outside the exempt ones.
    max_turn : float
        The largest turn of those steps, degrees (0 when none is left).
    """
    if keep is None:
        keep = checked_steps(paths, attractor, limit=limit, window=window)
    n_over, worst = 0, 0.0
    for P, k in zip(paths, keep, strict=True):
        if not k.any():
            continue
        a = np.nan_to_num(turn_angles(np.asarray(field(P), dtype=float))[k])
        n_over += int(np.sum(a > limit))
        worst = max(worst, float(a.max(initial=0.0)))
    return n_over, worst


def _arc_length(path: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))


def resample_by_arc_length(path: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline ``path`` (T, d) read at arc lengths 0, spacing, 2·spacing, ... (up to its
    length L, within half a spacing), shape (n, d)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    grid = np.arange(0.0, s[-1] + 0.5 * spacing, spacing)
    return np.column_stack([np.interp(grid, s, path[:, j]) for j in range(path.shape[1])])


#: ``off_data="contract"`` (SEDS, LPV-DS): the data-support kernel around a training point p
#: has the width h(p) = OFF_DATA_WIDTH · max(‖p − x*‖, OFF_DATA_CORE · R), R the RMS distance
#: of the training points to x*: a tube around the demonstrations that narrows, in
#: proportion, towards the target ...
OFF_DATA_WIDTH = 0.05
#: ... down to this share of R ...
OFF_DATA_CORE = 0.05
#: ... and the gain G of the blend weight β(x) = exp(−G·Σ_m exp(−‖x − p_m‖² / 2h_m²)).
OFF_DATA_GAIN = 10.0
#: ... its rate ρ is at least OFF_DATA_RATE times the default rate floor
#: (:func:`duration_margin`, 0.3 / T): 3 / T, so that a start 50 tolerances away needs
#: at most ln(50)/3 ≈ 1.3 T on it ...
OFF_DATA_RATE = 10.0
#: ... and near the target it is raised towards the fitted field's own rate there: the median
#: of ‖f(x)‖ / ‖x − x*‖ over this share of the training points nearest the target (see
#: :func:`off_data_rate`, :func:`off_data_near_rate`).
OFF_DATA_NEAR_SHARE = 0.2
#: Settings of ``off_data``: blend towards the contracting linear system off the
#: demonstrations, or the mixture's own field everywhere (the field before issue 14).
OFF_DATA_MODES = ("contract", "mixture")
#: Most support points kept (more are thinned evenly; bounds the cost of an evaluation).
OFF_DATA_MAX_POINTS = 2000
#: Largest change of β from truncating its kernel sum (see :func:`off_data_index`).
OFF_DATA_TOLERANCE = 1e-9


@dataclass(frozen=True)
class OffDataField:
    """The field off the demonstrations: ẋ = −ρ(x)·(x − x*), blended in by β(x).

    f(x) = (1 − β(x))·Σ_k γ_k(x)(A_k x + b_k) − β(x)·ρ(x)(x − x*), with
    β(x) = exp(−G·Σ_m exp(−‖x − p_m‖² / 2h_m²)) over the support ``points`` p_m (M, d) and
    their ``widths`` h_m (M,) (see :func:`off_data_weight`), and the rate
    ρ(x) = clip(``speed`` / ‖x − x*‖, ``rate``, ``near_rate``) (:func:`off_data_rate`):
    ``rate`` far away, the demonstrations' RMS ``speed`` in between, the fitted field's rate
    near the target. ``speed`` = 0 (files written before it existed) is the constant rate.
    """

    points: np.ndarray
    widths: np.ndarray
    rate: float
    speed: float = 0.0
    near_rate: float = 0.0
    #: Fit time only (not model state): the training points nearest the target, at which
    #: :meth:`LinearMixtureDS._set_mixture` sets ``near_rate`` to the fitted mixture's own rate
    #: (:func:`off_data_near_rate`).
    near_points: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def fastest_rate(self) -> float:
        """The largest ρ(x): ``near_rate`` when it is used, else ``rate``."""
        return max(self.rate, self.near_rate) if self.speed > 0 else self.rate


def off_data_rate(distance: Any, rate: float, speed: float, near_rate: float) -> Any:
    """ρ(r) = clip(speed / r, rate, max(rate, near_rate)) of the off-data field at distance r.

    Why: a constant rate is either slow near the target (a start that reaches the target
    from a side no demonstration came from creeps the last stretch at ρ) or fast far away.
    Off the data the field therefore moves at the demonstrations' RMS speed, at least at
    rate ρ (far away, where ρr is larger) and at most at the fitted field's own rate near
    the target (close to it, where speed / r grows without bound). ρ(r) lies between two
    rates that both meet the certificate's margin, so −ρ(r)(x − x*) is a convex combination
    of −ρI and −ρ_near·I, both counted in :meth:`LinearMixtureDS.field_systems`.

    Parameters
    ----------
    distance : float or ndarray
        ‖x − x*‖ ≥ 0.
    rate, speed, near_rate : float
        ρ > 0, the RMS speed ≥ 0 (0: the constant ρ) and ρ_near.

    Returns
    -------
    float or ndarray, like ``distance``
    """
    if speed <= 0.0:
        return rate + 0.0 * distance
    top = max(rate, near_rate)
    if isinstance(distance, float):  # one point: the same clip without an array round trip
        return top if distance * top <= speed else max(speed / distance, rate)
    with np.errstate(divide="ignore"):
        return np.minimum(np.maximum(speed / np.asarray(distance, dtype=float), rate), top)


def off_data_near_rate(points: np.ndarray, velocities: np.ndarray, attractor: np.ndarray,
                       rate: float) -> float:
    """ρ_near = max(ρ, median of ‖v_i‖ / ‖p_i − x*‖): the rate the velocities ``velocities``
    (n, d) contract at the points ``points`` (n, d), at least ``rate``; ``rate`` if n = 0."""
    r = np.linalg.norm(points - attractor, axis=1)
    keep = r > 0
    if not np.any(keep):
        return float(rate)
    return max(float(rate), float(np.median(np.linalg.norm(velocities[keep], axis=1) / r[keep])))


def constant_off_data_rate(model: Any) -> None:
    """Give a fitted mixture's off-data field the constant rate ρ(x) = ρ, in place.

    The distance-dependent rate of :func:`off_data_rate` is dropped (speed 0, the form files
    written before it load with) and the mixture's evaluation cache rebuilt; the certificate
    then counts −ρI alone. A model without an off-data field (``off_data="mixture"``, GMR,
    any other class) is left as it is. Used by :class:`~stableds.ds.pose.PoseDS` for its
    parts (its module docstring says why).

    Parameters
    ----------
    model : DynamicalSystem
        A fitted model.
    """
    if getattr(model, "off_data_field_", None) is None or model.off_data_field_.speed <= 0:
        return
    model.off_data_speed_ = 0.0
    model.off_data_near_rate_ = 0.0
    model._after_load()


def support_widths(points: np.ndarray, attractor: np.ndarray, scale: float, *,
                   width: float | None = None) -> np.ndarray:
    """h(p) = ``width`` · max(‖p − x*‖, ``OFF_DATA_CORE`` · scale), shape (M,).

    ``width=None`` reads the module's ``OFF_DATA_WIDTH`` at call time (not at import), so
    that a study that sets it (the tube-width table of ``benchmarks/bench_pose.py``)
    reaches every fit.
    """
    width = OFF_DATA_WIDTH if width is None else width
    r = np.linalg.norm(points - attractor, axis=1)
    return width * np.maximum(r, OFF_DATA_CORE * scale)


def support_points(X: np.ndarray, attractor: np.ndarray, scale: float, *,
                   width: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Training points thinned so that every one lies within the width of a kept one.

    Greedy, nearest the target first: a point is kept when no kept point p lies within
    h(p) (:func:`support_widths`) of it. At most ``OFF_DATA_MAX_POINTS`` are kept (beyond,
    evenly spaced in that order, each widened to reach the training points nearest to it).

    Parameters
    ----------
    X : ndarray (N, d)
    attractor : ndarray (d,)
    scale : float
        R > 0, the RMS distance of the training points to the attractor.
    width : float, optional
        The tube's width relative to the distance to x* (:func:`support_widths`); default
        ``OFF_DATA_WIDTH``, read at call time.

    Returns
    -------
    points : ndarray (M, d), M ≤ N
    widths : ndarray (M,)
    """
    order = np.argsort(np.linalg.norm(X - attractor, axis=1), kind="stable")
    Xs = X[order]
    hs = support_widths(Xs, attractor, scale, width=width)
    kept = np.empty_like(Xs)
    kept_h = np.empty(len(Xs))
    m = 0
    for x, h in zip(Xs, hs, strict=True):
        if m and np.any(np.sum((kept[:m] - x) ** 2, axis=1) <= kept_h[:m] ** 2):
            continue
        kept[m], kept_h[m] = x, h
        m += 1
    if m <= OFF_DATA_MAX_POINTS:
        return np.ascontiguousarray(kept[:m]), kept_h[:m].copy()
    idx = np.linspace(0, m - 1, OFF_DATA_MAX_POINTS).round().astype(int)
    points, widths = np.ascontiguousarray(kept[idx]), kept_h[idx].copy()
    # Fewer points than the rule asks for: widen each to reach the points nearest to it, so
    # that every training point stays within the width of a kept one.
    p2 = np.sum(points * points, axis=1)
    for start in range(0, len(X), 1024):
        block = X[start:start + 1024]
        sq = np.maximum(np.sum(block * block, axis=1)[:, None] - 2.0 * block @ points.T
                        + p2, 0.0) / widths ** 2
        nearest = np.argmin(sq, axis=1)
        reach = np.sqrt(sq[np.arange(len(block)), nearest]) * widths[nearest]
        np.maximum.at(widths, nearest, reach)
    return points, widths


def off_data_field(X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray, *,
                   margin: float, P: np.ndarray | None = None,
                   demos: Demonstrations | None = None,
                   width: float | None = None) -> OffDataField:
    """The certified off-data field of a QLF / P-QLF mixture fitted on (X, X_dot).

    The far rate is the demonstrations' own, ρ = RMS speed / RMS distance to x*, or
    ``OFF_DATA_RATE`` · :func:`duration_margin` (3 / T) if that is larger, and raised where
    needed so that A_0 = −ρI meets the mixture's margin: A_0ᵀP + PA_0 = −2ρP ⪯ −margin·I
    needs ρ ≥ margin / (2 λ_min(P)); it is set to at least margin / λ_min(P). Nearer the
    target the field moves at the RMS speed, up to the near rate ρ_near ≥ ρ, the median of
    ‖ẋ‖ / ‖x − x*‖ over the ``OFF_DATA_NEAR_SHARE`` of the training points nearest the target
    (:func:`off_data_rate`, :func:`off_data_near_rate`); a mixture that takes the field
    (:meth:`LinearMixtureDS._set_mixture`) replaces ẋ by its own velocities there, so that off
    the data the field never approaches the target faster than the fitted field does on the
    data (a start that crosses the tube's edge near the target — a tracking error, a push —
    keeps its time to go). −ρ_near·I meets the margin since ρ_near ≥ ρ. Since every
    convex combination of systems that satisfy A_kᵀP + PA_k ⪯ −ε I satisfies it too, the
    blend keeps the certificate (Khansari-Zadeh & Billard 2011, "Learning Stable Nonlinear
    Dynamical Systems With Gaussian Mixture Models"; Figueroa & Billard 2018, "A
    Physically-Consistent Bayesian Non-Parametric Mixture Model for Dynamical System
    Learning"), and its rate is counted in the certificate's
    (:meth:`LinearMixtureDS.field_systems`).

    Parameters
    ----------
    X, X_dot : ndarray (N, d)
    attractor : ndarray (d,)
    margin : float
        ε of the certificate (1/time).
    P : ndarray (d, d), optional
        Lyapunov matrix; None is the identity (QLF).
    demos : Demonstrations, optional
        Their longest duration T (see :func:`duration_margin`).
    width : float, optional
        The support tube's width (:func:`support_points`); default ``OFF_DATA_WIDTH``, read
        at call time.

    Returns
    -------
    OffDataField
    """
    E = X - attractor
    s_x = float(np.sqrt(np.mean(np.sum(E ** 2, axis=1)))) or 1.0
    s_v = float(np.sqrt(np.mean(np.sum(X_dot ** 2, axis=1))))
    min_eig = 1.0 if P is None else float(np.linalg.eigvalsh(P).min())
    rate = max(s_v / s_x, OFF_DATA_RATE * duration_margin(X, X_dot, attractor, demos),
               float(margin) / min_eig)
    r = np.linalg.norm(E, axis=1)
    order = np.argsort(r, kind="stable")
    near = order[r[order] > 0][:max(1, int(np.ceil(OFF_DATA_NEAR_SHARE * len(r))))]
    points, widths = support_points(X, attractor, s_x, width=width)
    return OffDataField(points=points, widths=widths, rate=rate, speed=s_v,
                        near_rate=off_data_near_rate(X[near], X_dot[near], attractor, rate),
                        near_points=X[near])


def off_data_weight(X: np.ndarray, points: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """β(x) = exp(−G·Σ_m exp(−‖x − p_m‖² / 2h_m²)), G = ``OFF_DATA_GAIN``, shape (n,).

    A smooth measure of how far x is from the demonstrations, relative to its distance to
    the target: the kernel sum is ≥ e^(−1/2) within h_m of a support point, so β ≤
    e^(−G/√e) ≈ 2e-3 on every training point (see :func:`support_points`); β = ½ about
    2.3 h from an isolated point and → 1 beyond ~4 h. Unlike the scheduling mixture's
    density, it does not stay high where a wide component spans the space between
    demonstrations, and near the target, where the demonstrations converge, a start a few
    widths to the side of every demonstration counts as off them.

    The kernel sum is truncated (:func:`off_data_index`), so the value is within
    ``OFF_DATA_TOLERANCE`` (1e-9) of the full sum's β, never below it.

    Parameters
    ----------
    X : ndarray (n, d)
    points : ndarray (M, d)
    widths : ndarray (M,)
        h_m > 0.
    """
    return off_data_beta(kernel_sums(np.asarray(X, dtype=float), off_data_index(points, widths)))


def off_data_index(points: np.ndarray, widths: np.ndarray) -> KernelSumIndex:
    """The truncated kernel sum of β, built once per model (at fit and load).

    β's sum S(x) = Σ_m exp(−‖x − p_m‖² / 2h_m²) is replaced by S_c(x) = Σ_m max(0,
    exp(−‖x − p_m‖² / 2h_m²) − e^(−c²/2)), which only has terms within c·h_m of x
    (:mod:`stableds.math.kernel_sum`): 0 ≤ S − S_c ≤ M·e^(−c²/2) = ``OFF_DATA_TOLERANCE``/G.
    Since t ↦ e^(−Gt) is G-Lipschitz on t ≥ 0, the truncated β_c = e^(−G·S_c) satisfies
    0 ≤ β_c − β ≤ G·(S − S_c) ≤ ``OFF_DATA_TOLERANCE``, and the velocity f moves by at most
    that times ‖A_0(x − x*) − f_mixture(x)‖. With M = 500, c ≈ 7.6.

    The certificate does not depend on β's value: f(x) = (1 − β)·Σγ_k(A_k x + b_k) +
    β·A_0(x − x*) is a convex combination of the systems of
    :meth:`LinearMixtureDS.field_systems` for every β in [0, 1], and β_c = e^(−G·S_c) is in
    (0, 1] because S_c ≥ 0. S_c is continuous in x (each term reaches 0 on its cut-off
    sphere), so the field stays continuous.
    """
    return kernel_sum_index(points, widths, tolerance=OFF_DATA_TOLERANCE / OFF_DATA_GAIN)


def off_data_beta(kernel_sum: Any) -> Any:
    """β = exp(−G·S) from the kernel sum S (an array, or one float)."""
    if isinstance(kernel_sum, float):
        return math.exp(-OFF_DATA_GAIN * kernel_sum)
    return np.exp(-OFF_DATA_GAIN * kernel_sum)


def state_array(model: Any, name: str, *, ndim: int | None = None,
                shape: tuple[int, ...] | None = None) -> np.ndarray:
    """A learned attribute of a loaded model as a finite float array of the expected shape.

    Raises
    ------
    ModelFileError
        Not numeric, not finite, or not of the given number of dimensions / shape.
    """
    what = f"{type(model).__name__} field {name!r}"
    value = getattr(model, name)
    arr = np.asarray(value) if not isinstance(value, (bool, str, dict)) else None
    if arr is None or arr.dtype.kind not in "fiub":
        raise ModelFileError(f"{what} must be numeric; got {type(value).__name__} "
                             f"{str(value)[:40]!r}. The file was edited or is corrupted.")
    arr = arr.astype(float)
    if (ndim is not None and arr.ndim != ndim) or (shape is not None and arr.shape != shape):
        want = f"shape {shape}" if shape is not None else f"{ndim} dimension(s)"
        raise ModelFileError(f"{what} must have {want}; got shape {arr.shape}. The file was "
                             "edited or is corrupted.")
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{what} contains NaN, infinite or missing values. The file was "
                             "edited or is corrupted.")
    setattr(model, name, arr)
    return arr


def check_off_data_state(model: Any, d: int) -> None:
    """A loaded model's ``off_data`` fields (``off_data_points_``, ``off_data_widths_``,
    ``off_data_rate_``, and where the model has them ``off_data_speed_`` and
    ``off_data_near_rate_``): M ≥ 1 support points (M, d), width and rate > 0, speed ≥ 0
    and (with a speed) a near rate ≥ the rate with ``off_data="contract"``; none (M = 0)
    with ``"mixture"``.

    Raises
    ------
    ModelFileError
        Naming the setting and the shapes and values found.
    """
    mode = check_option(model.off_data, "off_data", OFF_DATA_MODES)
    pts = np.asarray(model.off_data_points_, dtype=float)
    model.off_data_points_ = pts.reshape(0, d) if pts.size == 0 else pts
    state_array(model, "off_data_points_", ndim=2)
    M, width_d = model.off_data_points_.shape
    widths = state_array(model, "off_data_widths_", shape=(M,))
    rate = float(state_array(model, "off_data_rate_", shape=()))
    varying = hasattr(model, "off_data_near_rate_")  # the mixtures (DiffeoDS checks its cap)
    speed = float(state_array(model, "off_data_speed_", shape=())) if varying else 0.0
    near = float(state_array(model, "off_data_near_rate_", shape=())) if varying else 0.0
    contract_ok = (M >= 1 and width_d == d and bool(np.all(widths > 0)) and rate > 0
                   and speed >= 0 and (speed == 0 or near >= rate))
    ok = contract_ok if mode == "contract" else M == 0
    if not ok:
        raise ModelFileError(
            f"{type(model).__name__} with off_data={mode!r} needs "
            + (f"support points of shape (M ≥ 1, {d}), positive widths and rate"
               + (", a speed ≥ 0 and a near rate ≥ the rate" if varying else "")
               if mode == "contract" else "no support points")
            + f"; got points of shape {model.off_data_points_.shape}, widths "
            f"{np.array2string(widths, precision=3, threshold=4)}, rate {rate!r}"
            + (f", speed {speed!r}, near rate {near!r}" if varying else "")
            + ". The file was edited or is corrupted.")


#: Stored weights must sum to 1 within this (they are written with full float precision).
WEIGHTS_ATOL = 1e-6
#: A stored symmetric matrix S may differ from Sᵀ by this fraction of its largest entry.
SYMMETRY_RTOL = 1e-9


def check_weights_field(model: Any, name: str) -> np.ndarray:
    """A loaded field of mixture weights: K ≥ 1 values ≥ 0 summing to 1 (within
    :data:`WEIGHTS_ATOL`).

    Raises
    ------
    ModelFileError
        Naming the field and the values found.
    """
    w = state_array(model, name, ndim=1)
    if w.size == 0 or np.any(w < 0) or abs(float(w.sum()) - 1.0) > WEIGHTS_ATOL:
        raise ModelFileError(
            f"{type(model).__name__} field {name!r} must be K ≥ 1 non-negative weights summing "
            f"to 1; got {np.array2string(w, precision=3, threshold=12)} (sum "
            f"{float(w.sum()):.6g}). The file was edited or is corrupted.")
    return w


def check_spd_field(model: Any, name: str) -> np.ndarray:
    """A loaded field of symmetric positive-definite matrices, shape (..., d, d): symmetric
    within :data:`SYMMETRY_RTOL` of each matrix's largest entry, and with a Cholesky factor.

    Raises
    ------
    ModelFileError
        Naming the field and the first matrix that fails.
    """
    S = np.asarray(getattr(model, name), dtype=float)
    what = f"{type(model).__name__} field {name!r}"
    if S.ndim < 2 or S.shape[-1] != S.shape[-2]:
        raise ModelFileError(f"{what} must hold square matrices; got shape {S.shape}.")
    flat = S.reshape(-1, *S.shape[-2:])
    scale = np.abs(flat).max(axis=(1, 2))
    asym = np.abs(flat - np.swapaxes(flat, 1, 2)).max(axis=(1, 2))
    bad = np.flatnonzero(asym > SYMMETRY_RTOL * scale)
    if bad.size:
        raise ModelFileError(f"{what} must hold symmetric matrices; matrix {int(bad[0])} differs "
                             f"from its transpose by {asym[bad[0]]:.3g}. The file was edited or "
                             "is corrupted.")
    for k, matrix in enumerate(flat):
        try:
            np.linalg.cholesky(matrix)
        except np.linalg.LinAlgError:
            raise ModelFileError(f"{what} holds a matrix that is not positive definite (matrix "
                                 f"{k}). The file was edited or is corrupted.") from None
    return S


def _training_data(demos: Any, X_dot: Any, attractor: Any, max_samples: int | None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Demonstrations | None,
                              SampleLimit]:
    if isinstance(demos, Demonstrations):
        if X_dot is not None:
            raise TypeError("y (velocities) must not be given together with Demonstrations.")
        if attractor is None and not demos.attractor_given:
            check_attractor_inferable(demos)
        target = demos.attractor if attractor is None else attractor
        target = as_float_array(target, "attractor", ndim=1)
        if target.shape != (demos.n_dims,):
            raise DataError(f"attractor must have shape ({demos.n_dims},); got {target.shape}.")
        demos, limit = limit_samples(demos, max_samples)
        _check_moving(demos.X, demos.X_dot)
        return demos.X, demos.X_dot, target, demos, limit
    if X_dot is None:
        raise TypeError(
            "fit expects Demonstrations, or positions X with velocities y and an attractor; "
            f"got {type(demos).__name__} without y. Use Demonstrations.from_arrays(...)."
        )
    X = as_float_array(demos, "X", ndim=2)
    Xd = as_float_array(X_dot, "y", ndim=2)
    if X.shape != Xd.shape:
        raise DataError(f"X and y (the velocities) must have the same shape; got {X.shape} "
                        f"and {Xd.shape}.")
    if attractor is None:
        raise DataError("attractor is required when fitting from arrays; pass attractor=[...].")
    target = as_float_array(attractor, "attractor", ndim=1)
    if target.shape != (X.shape[1],):
        raise DataError(f"attractor must have shape ({X.shape[1]},); got {target.shape}.")
    if len(X) < 3:
        raise DataError(f"X has {len(X)} point(s); at least 3 are needed to fit a model.")
    idx = thinned_indices([len(X)], max_samples)[0]
    limit = SampleLimit(len(X), len(idx), max_samples)
    if limit.applied:
        X, Xd = X[idx], Xd[idx]
    _check_moving(X, Xd)
    return X, Xd, target, None, limit


def _check_moving(X: np.ndarray, X_dot: np.ndarray) -> None:
    """Every method needs moving demonstrations (speeds not all ~0 for the data's size)."""
    size = float(np.max(np.abs(X - X.mean(axis=0))))
    speed = float(np.max(np.linalg.norm(X_dot, axis=1)))
    if not speed > 1e-12 * size:
        raise DataError(f"X_dot: all velocities are zero (max speed {speed:.3g}); the "
                        "demonstrations do not move. Check the time stamps or dt the "
                        "velocities were computed from.")


class LinearMixtureDS(DynamicalSystem, abstract=True):
    """f(x) = Σ_k γ_k(x)(A_k x + b_k), γ_k(x) ∝ (π_k N(x | μ_k, Σ_k))^(1/τ): GMR, SEDS, LPV-DS.

    The scheduling weights γ_k are the mixture's posterior tempered by τ = ``temperature_``
    ≥ 1 (τ = 1: the posterior itself; larger τ: smoother switches between components, see
    :func:`scheduling_temperature`). They are convex weights for every
    τ, so a certificate that holds for each component alone (QLF, P-QLF) holds for any τ.

    Learned attributes
    ------------------
    weights_ : ndarray (K,)
    means_ : ndarray (K, d)       position means of the scheduling mixture
    covariances_ : ndarray (K, d, d)
    A_ : ndarray (K, d, d)
    b_ : ndarray (K, d)
    attractor_ : ndarray (d,)
    temperature_ : float          τ ≥ 1 of the scheduling weights (files without it: 1)
    length_unit_ : str or None    the unit of the demonstrations' positions the model was
        fitted to ("mm", "cm", "m"; None: not known, arrays, or files without it), which set
        the step of the ``temperature="auto"`` check (:func:`turn_step`)
    off_data_points_, off_data_widths_ : ndarray (M, d), (M,)
    off_data_rate_, off_data_speed_, off_data_near_rate_ : float
        SEDS and LPV-DS only: the off-data field (:class:`OffDataField`) the velocities blend
        into away from the demonstrations (M = 0: none, ``off_data="mixture"``; files
        without the speed: 0, the constant rate).
    """

    _state_attributes: ClassVar[tuple[str, ...]] = (
        "weights_", "means_", "covariances_", "A_", "b_", "attractor_", "temperature_",
        "length_unit_")
    _legacy_state: ClassVar[dict[str, Any]] = {"temperature_": 1.0, "length_unit_": None}
    _legacy_params: ClassVar[dict[str, Any]] = {"temperature": 1.0}
    #: The learned fields of the ``off_data`` setting (:class:`OffDataField`); the certified
    #: mixtures (SEDS, LPV-DS) add them to ``_state_attributes``, and files written before
    #: it existed load with ``OFF_DATA_LEGACY`` (and ``off_data="mixture"``).
    OFF_DATA_STATE: ClassVar[tuple[str, ...]] = (
        "off_data_points_", "off_data_widths_", "off_data_rate_", "off_data_speed_",
        "off_data_near_rate_")
    OFF_DATA_LEGACY: ClassVar[dict[str, Any]] = {
        "off_data_points_": [], "off_data_widths_": [], "off_data_rate_": 0.0,
        "off_data_speed_": 0.0, "off_data_near_rate_": 0.0}

    @property
    def n_components_(self) -> int:
        check_is_fitted(self, self._state_attributes)
        return int(len(self.weights_))

    def _set_mixture(self, weights: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                     A: np.ndarray, b: np.ndarray, attractor: np.ndarray,
                     off_data: OffDataField | None = None, *,
                     temperature: float = 1.0) -> None:
        self.temperature_ = float(temperature)
        # fit sets the demonstrations' unit first; a mixture built by hand has none known
        self.__dict__.setdefault("length_unit_", None)
        if "off_data_points_" in self._state_attributes:
            d = np.shape(attractor)[0]
            self.off_data_points_ = (np.zeros((0, d)) if off_data is None
                                     else np.asarray(off_data.points, dtype=float))
            self.off_data_widths_ = (np.zeros(0) if off_data is None
                                     else np.asarray(off_data.widths, dtype=float))
            self.off_data_rate_ = 0.0 if off_data is None else float(off_data.rate)
            self.off_data_speed_ = 0.0 if off_data is None else float(off_data.speed)
            self.off_data_near_rate_ = 0.0 if off_data is None else float(off_data.near_rate)
            if off_data is not None and off_data.speed > 0 and off_data.near_points is not None:
                # near the target the field off the data contracts at the fitted mixture's own
                # rate there, not the demonstrations' (which a loose fit does not reproduce):
                # a start that drifts across the tube's edge keeps its time to go
                plain = mixture_cache(weights, means, covariances, A, b,
                                      temperature=float(temperature))
                near = np.asarray(off_data.near_points, dtype=float)
                self.off_data_near_rate_ = off_data_near_rate(
                    near, mixture_velocity(near, plain), np.asarray(attractor, dtype=float),
                    float(off_data.rate))
        self.weights_ = np.asarray(weights, dtype=float)
        self.means_ = np.asarray(means, dtype=float)
        self.covariances_ = np.asarray(covariances, dtype=float)
        self.A_ = np.asarray(A, dtype=float)
        self.b_ = np.asarray(b, dtype=float)
        self.attractor_ = np.asarray(attractor, dtype=float)
        self._after_load()

    def _check_state(self) -> None:
        """Shapes (K,), (K, d), (K, d, d), (K, d, d), (K, d), (d,); weights ≥ 0 summing to 1;
        symmetric positive-definite covariances."""
        d = state_array(self, "attractor_", ndim=1).shape[0]
        K = state_array(self, "weights_", ndim=1).shape[0]
        for name, shape in (("means_", (K, d)), ("covariances_", (K, d, d)), ("A_", (K, d, d)),
                            ("b_", (K, d))):
            state_array(self, name, shape=shape)
        check_weights_field(self, "weights_")
        check_spd_field(self, "covariances_")
        tau = float(state_array(self, "temperature_", shape=()))
        if not (np.isfinite(tau) and tau >= 1.0):
            raise ModelFileError(f"{type(self).__name__} field 'temperature_' must be a finite "
                                 f"number ≥ 1; got {tau!r}. The file was edited or is "
                                 "corrupted.")
        unit = self.length_unit_
        if unit is not None and not (isinstance(unit, str) and unit in LENGTH_UNITS):
            raise ModelFileError(f"{type(self).__name__} field 'length_unit_' must be null or one "
                                 f"of {', '.join(LENGTH_UNITS)}; got {unit!r}. The file was "
                                 "edited or is corrupted.")
        if "off_data_points_" in self._state_attributes:
            check_off_data_state(self, d)

    @property
    def off_data_field_(self) -> OffDataField | None:
        """The blend off the demonstrations, or None (``off_data="mixture"``, GMR)."""
        pts = getattr(self, "off_data_points_", None)
        if pts is None or len(pts) == 0:
            return None
        return OffDataField(points=np.asarray(pts, dtype=float),
                            widths=np.asarray(self.off_data_widths_, dtype=float),
                            rate=float(self.off_data_rate_),
                            speed=float(getattr(self, "off_data_speed_", 0.0)),
                            near_rate=float(getattr(self, "off_data_near_rate_", 0.0)))

    def field_systems(self) -> tuple[np.ndarray, np.ndarray]:
        """The linear systems the field blends, (A (K', d, d), b (K', d)): the mixture's, and
        with an off-data field its A_0 = −ρI, b_0 = ρx* (and A_00 = −ρ_near·I, b_00 =
        ρ_near·x* where the rate varies, :func:`off_data_rate`) last (K' = K + 1 or K + 2). A
        certificate of these holds for the whole field, since every value of f is a convex
        combination."""
        check_is_fitted(self, self._state_attributes)
        far = self.off_data_field_
        if far is None:
            return self.A_, self.b_
        d = self.attractor_.shape[0]
        rates = sorted({far.rate, far.fastest_rate})
        return (np.concatenate([self.A_] + [-r * np.eye(d)[None] for r in rates]),
                np.vstack([self.b_] + [r * self.attractor_[None] for r in rates]))

    def _after_load(self) -> None:
        for name in self._state_attributes:
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                setattr(self, name, np.asarray(value, dtype=float))
        self._cache = mixture_cache(self.weights_, self.means_, self.covariances_, self.A_,
                                    self.b_, temperature=float(self.temperature_),
                                    off_data=self.off_data_field_, attractor=self.attractor_)

    def _predict(self, X: np.ndarray) -> np.ndarray:
        n = X.shape[0]
        if n == 1:
            return mixture_velocity_single(X[0], self._cache)[None, :]
        if n <= CHUNK:
            return mixture_velocity(X, self._cache)
        # Blocks that stay in cache are ~2x faster than one pass over a large batch.
        out = np.empty_like(X)
        for start in range(0, n, CHUNK):
            out[start:start + CHUNK] = mixture_velocity(X[start:start + CHUNK], self._cache)
        return out

    def responsibilities(self, X: Any) -> np.ndarray:
        """Scheduling weights γ_k(x) of the mixture, shape (n, K) (an off-data field's β(x)
        is applied on top of them, see :class:`OffDataField`)."""
        check_is_fitted(self, self._state_attributes)
        pts, _ = as_points(X, "X", self.attractor_.shape[0])
        return mixture_gamma(pts, self._cache)


def mixture_cache(weights: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                  A: np.ndarray, b: np.ndarray, *, temperature: float = 1.0,
                  off_data: OffDataField | None = None,
                  attractor: np.ndarray | None = None) -> dict[str, Any]:
    """Precompute the matrices that make evaluation a few matrix products.

    With y = x − c (c the mean of the component means, which keeps the numbers small),
    log π_k N(x | k) is a quadratic polynomial in y:

        log π_k N = w0_k + w1_kᵀ y − ½ yᵀ Σ_k⁻¹ y,

    so the log-weights of all components are one product of the monomials of y (y_i y_j for
    i ≤ j, y_i and 1) with a (n_monomials, K) matrix; the coefficients come from
    :func:`~stableds.math.gaussian.gaussian_log_pdf_quadratic`. Arrays are laid out
    (features, points) so that every reduction over components runs along contiguous rows.
    ``temperature`` τ divides the log-weights: γ_k ∝ (π_k N(x | k))^(1/τ), the tempered
    posterior of :func:`~stableds.math.gaussian.log_responsibilities`.
    With ``off_data`` (and the ``attractor``) the velocities blend into the off-data field
    (:class:`OffDataField`); the index of its kernel sum (:func:`off_data_index`) holds the
    support points relative to c as well.
    """
    K, d = means.shape
    center = means.mean(axis=0)
    iu, ju = np.triu_indices(d)
    w2, w1, w0 = gaussian_log_pdf_quadratic(means, covariances, center)
    w0 = w0 + np.log(weights)
    W = np.ascontiguousarray(np.hstack([w2, w1, w0[:, None]]) / float(temperature))
    A_rows = np.ascontiguousarray(np.asarray(A).reshape(K, d * d).T)  # (d*d, K)
    b_rows = np.ascontiguousarray(np.asarray(b).T)                    # (d, K)
    cache = {"K": K, "d": d, "center": center[:, None], "iu": iu, "ju": ju,
             "W": W,                                                  # (K, n_features)
             "A_rows": A_rows, "b_rows": b_rows, "off_data": None, "one_point": None}
    if off_data is not None:
        index = off_data_index(off_data.points - center, off_data.widths)
        target = np.asarray(attractor, dtype=float)
        rates = (float(off_data.rate), float(off_data.speed), float(off_data.near_rate))
        cache["off_data"] = (index, rates, target)
        if index.grid is None or len(index.inv) < ONE_POINT_GRID_MIN:
            # One point: the kernel exponents are quadratics of y as well, so one product
            # gives them with the log-weights; −I, x* join the systems, which the weights
            # ((1 − β)γ, βρ(x)) combine.
            rows = index.rows                                         # over [y, ‖y‖², 1]
            Q = np.zeros((len(rows), W.shape[1]))
            Q[:, np.flatnonzero(iu == ju)] = rows[:, d:d + 1]
            Q[:, len(iu):-1] = rows[:, :d]
            Q[:, -1] = rows[:, d + 1]
            cache["one_point"] = (
                np.ascontiguousarray(np.vstack([W, Q])),
                np.ascontiguousarray(np.hstack([A_rows, -np.eye(d).reshape(-1, 1)])),
                np.ascontiguousarray(np.hstack([b_rows, target[:, None]])))
    return cache


def _features(X: np.ndarray, cache: dict) -> tuple[np.ndarray, np.ndarray]:
    """Monomials of y = x − c laid out (n_features, n) and the transposed points (d, n)."""
    XT = np.ascontiguousarray(X.T)
    Y = XT - cache["center"]
    iu, ju = cache["iu"], cache["ju"]
    n_quad = len(iu)
    F = np.empty((n_quad + cache["d"] + 1, X.shape[0]))
    np.multiply(Y[iu], Y[ju], out=F[:n_quad])
    F[n_quad:-1] = Y
    F[-1] = 1.0
    return F, XT


def _unnormalized_gamma(F: np.ndarray, cache: dict) -> tuple[np.ndarray, np.ndarray]:
    """exp(log-weights − max) laid out (K, n), and its column sums."""
    logw = cache["W"] @ F
    logw -= logw.max(axis=0)
    np.exp(logw, out=logw)
    return logw, logw.sum(axis=0)


def mixture_log_weights(X: np.ndarray, cache: dict) -> np.ndarray:
    """log π_k N(x_n | k) for every point and component (divided by the cache's temperature),
    shape (n, K)."""
    F, _ = _features(X, cache)
    return (cache["W"] @ F).T


def mixture_gamma(X: np.ndarray, cache: dict) -> np.ndarray:
    """Normalized responsibilities γ_k(x), shape (n, K), computed in log space."""
    F, _ = _features(X, cache)
    E, total = _unnormalized_gamma(F, cache)
    return (E / total).T


def mixture_velocity(X: np.ndarray, cache: dict) -> np.ndarray:
    """f(x) = Σ_k γ_k(x)(A_k x + b_k), shape (n, d), blended into the off-data field when
    the cache has one (:class:`OffDataField`).

    Σ_k γ_k A_k is formed first (one product), then applied to x, which costs d² per point
    instead of K·d².
    """
    F, XT = _features(X, cache)
    E, total = _unnormalized_gamma(F, cache)
    d = cache["d"]
    M = cache["A_rows"] @ E          # (d*d, n): row i*d + j is Σ_k e_k A_k[i, j]
    out = cache["b_rows"] @ E        # (d, n)
    for j in range(d):
        out += M[j::d] * XT[j]
    out /= total
    if cache["off_data"] is not None:
        index, rates, target = cache["off_data"]
        beta = off_data_beta(kernel_sums(F[len(cache["iu"]):-1].T, index))
        E = XT - target[:, None]
        rho = off_data_rate(np.sqrt(np.sum(E * E, axis=0)), *rates)
        out += beta * (-rho * E - out)
    return out.T


def mixture_velocity_single(x: np.ndarray, cache: dict) -> np.ndarray:
    """:func:`mixture_velocity` for one point (d,), with the fewest array operations.

    With an off-data field, f = Σ_k (1 − β)γ_k(A_k x + b_k) − βρ(x)(x − x*); where β is 1
    (no support point within its cut-off) the mixture is not evaluated."""
    y = x - cache["center"][:, 0]
    F = np.concatenate((y[cache["iu"]] * y[cache["ju"]], y, _ONE))
    d = cache["d"]
    if cache["off_data"] is None:
        logw = cache["W"] @ F
        e = np.exp(logw - logw.max())
        return ((cache["A_rows"] @ e).reshape(d, d) @ x + cache["b_rows"] @ e) / e.sum()
    index, rates, target = cache["off_data"]
    K = cache["K"]
    if cache["one_point"] is not None:
        W, A_rows, b_rows = cache["one_point"]
        z = W @ F
        logw, beta = z[:K], off_data_beta(truncated_sum(z[K:], index))
    else:
        A_rows, b_rows = cache["A_rows"], cache["b_rows"]
        logw, beta = cache["W"] @ F, off_data_beta(kernel_sum_one(y, index))
    err = x - target
    rho = off_data_rate(math.sqrt(float(err @ err)), *rates)
    if beta == 1.0:
        return -rho * err
    e = np.exp(logw - logw.max())
    e *= (1.0 - beta) / e.sum()
    if cache["one_point"] is None:
        return (A_rows @ e).reshape(d, d) @ x + b_rows @ e - beta * rho * err
    e = np.concatenate((e, (beta * rho,)))
    return (A_rows @ e).reshape(d, d) @ x + b_rows @ e


_ONE = np.ones(1)
