"""Accuracy and stability metrics of learned dynamical systems (pure, vectorized functions).

Velocity metrics compare a model's velocities with the demonstrated ones at the demonstrated
positions; trajectory metrics compare each demonstration with the model's reproduction from
the demonstration's start (:func:`stableds.rollout.rollout`); :func:`grid_convergence` counts
the starts of a grid around the demonstrations that reach the target. :func:`evaluate`
computes all of them as plain floats.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validation import (
    as_float_array,
    as_points,
    check_positive_float,
    check_positive_int,
    check_random_state,
)
from .demos import Demonstrations
from .ds.base import near_target_windows, resample_by_arc_length, turn_angles
from .ds.spaces import PoseSpace
from .exceptions import DataError
from .math import quaternion as quat
from .pose import PoseDemonstrations
from .rollout import RolloutResult, rollout

__all__ = [
    "velocity_rmse",
    "cosine_dissimilarity",
    "dtw_distance",
    "dtwd",
    "swept_error_area",
    "mean_swept_error_area",
    "frechet_distance",
    "mean_frechet_distance",
    "final_distance",
    "time_aligned",
    "quadrilateral_areas",
    "default_grid_size",
    "grid_starts",
    "halton_design",
    "GRID_MAX_DIMS",
    "DESIGN_STARTS",
    "grid_convergence",
    "longest_duration",
    "guaranteed_arrival",
    "GuaranteedArrival",
    "target_tolerance",
    "arrival_times",
    "arrival_summary",
    "evaluate",
    "evaluate_pose",
    "pose_errors",
    "pose_time_to_tolerance",
    "field_turn_along",
    "path_turn",
    "ZERO_VELOCITY_FRACTION",
    "METRIC_UNITS",
]

ZERO_VELOCITY_FRACTION = 1e-6  # cosine: speeds below this times the largest true speed skipped
#: Default arrival tolerance of :func:`evaluate`: this fraction of the diagonal of the
#: demonstrations' bounding box (attractor included), in the data's units. On the LASA shapes
#: (diagonals 53-71 mm) it is 0.53-0.71 mm, within the 1 mm of the usual LASA criterion; it
#: scales with the data, so rescaled recordings get the same time-to-target ratios.
TARGET_TOL_FRACTION = 0.01
#: Horizon of ``converged_fraction`` in :func:`evaluate`, in longest-demonstration durations.
ARRIVAL_HORIZON = 3.0
#: Unit of each number :func:`evaluate` and ``stableds bench`` report; ``{length}`` stands for
#: the data's length unit (mm for LASA) and ``""`` for a dimensionless number (ė, fractions,
#: time to target / longest demo duration).
METRIC_UNITS = {
    "rmse": "{length}/s", "edot": "", "dtwd": "{length}", "swept_area": "{length}²",
    "frechet": "{length}", "final_distance": "{length}", "fit_time": "s", "predict_us": "µs",
    "converged_fraction": "", "eventual_converged_fraction": "",
    "grid_converged_fraction": "", "grid_eventual_converged_fraction": "",
    "time_to_target_ratio_median": "", "time_to_target_ratio_max": "",
    "grid_time_to_target_ratio_median": "", "grid_time_to_target_ratio_max": "",
}


# -- velocity metrics ----------------------------------------------------------------------------
def _velocity_pair(X_dot_true: Any, X_dot_pred: Any) -> tuple[np.ndarray, np.ndarray]:
    true = as_float_array(X_dot_true, "X_dot_true", ndim=2)
    pred = as_float_array(X_dot_pred, "X_dot_pred", ndim=2)
    if true.shape != pred.shape:
        raise DataError(
            f"X_dot_true and X_dot_pred must have the same shape; got {true.shape} and "
            f"{pred.shape}. Predict at the same positions the true velocities belong to."
        )
    return true, pred


def velocity_rmse(X_dot_true: Any, X_dot_pred: Any) -> float:
    """Velocity error RMSE = (1/N) Σ_n sqrt((1/d) ‖ẋ_n − f(x_n)‖²).

    Parameters
    ----------
    X_dot_true : array-like (N, d)
        Demonstrated velocities.
    X_dot_pred : array-like (N, d)
        Model velocities at the same positions (``model.predict(X)``).

    Returns
    -------
    float
        In the velocities' units.

    Raises
    ------
    DataError
        Shapes differ, NaN values, or empty input.
    """
    true, pred = _velocity_pair(X_dot_true, X_dot_pred)
    return float(np.mean(np.sqrt(np.mean((true - pred) ** 2, axis=1))))


def cosine_dissimilarity(X_dot_true: Any, X_dot_pred: Any) -> float:
    """Direction error ė = (1/N') Σ_n |1 − cos∠(ẋ_n, f(x_n))|.

    Points where either velocity has a norm at most ``ZERO_VELOCITY_FRACTION`` (1e-6) times
    the largest demonstrated speed are skipped (the angle is undefined there, e.g. the zero
    velocity that ends every demonstration); N' counts the points kept.

    Parameters
    ----------
    X_dot_true, X_dot_pred : array-like (N, d)

    Returns
    -------
    float
        In [0, 2].

    Raises
    ------
    DataError
        Shapes differ, NaN values, or no point with two non-zero velocities.
    """
    true, pred = _velocity_pair(X_dot_true, X_dot_pred)
    nt = np.linalg.norm(true, axis=1)
    npred = np.linalg.norm(pred, axis=1)
    floor = ZERO_VELOCITY_FRACTION * float(nt.max())
    keep = (nt > floor) & (npred > floor)
    if not keep.any():
        raise DataError(
            "cosine_dissimilarity: every point has a zero (or ~zero) true or predicted "
            "velocity, so no angle is defined; check that the velocities are not all zero."
        )
    cos = np.einsum("nd,nd->n", true[keep], pred[keep]) / (nt[keep] * npred[keep])
    return float(np.mean(np.abs(1.0 - cos)))


# -- trajectory metrics --------------------------------------------------------------------------
def _curve(value: Any, name: str, n_dims: int | None = None) -> np.ndarray:
    arr = as_float_array(value, name, ndim=2)
    if n_dims is not None and arr.shape[1] != n_dims:
        raise DataError(
            f"{name} must have {n_dims} columns like the other curve; got shape {arr.shape}."
        )
    return arr


def _curve_pair(a: Any, b: Any) -> tuple[np.ndarray, np.ndarray]:
    ca = _curve(a, "a")
    return ca, _curve(b, "b", ca.shape[1])


def _antidiagonal_dp(a: np.ndarray, b: np.ndarray, combine: Callable[..., np.ndarray]) -> float:
    """Value at (T1−1, T2−1) of D[i, j] = combine(c_ij, min(D[i−1, j], D[i, j−1],
    D[i−1, j−1])) with c_ij = ‖a_i − b_j‖ and D[0, 0] = c_00.

    Sweeps the anti-diagonals i + j = s: each cell depends only on the two previous
    diagonals, so a diagonal (its costs included) is a few vector operations and memory stays
    O(T1 + T2). Diagonals are stored by row with one leading inf (index i + 1 holds row i),
    which supplies the missing neighbours at the border.
    """
    n, m = len(a), len(b)
    b_rev = b[::-1]                  # b_j for j = s − i, i = lo..hi, is a slice of b_rev
    prev2 = np.full(n + 1, np.inf)   # diagonal s − 2
    prev1 = np.full(n + 1, np.inf)   # diagonal s − 1
    prev1[1] = np.sqrt(np.sum((a[0] - b[0]) ** 2))
    for s in range(1, n + m - 1):
        lo, hi = max(0, s - m + 1), min(n - 1, s)
        diff = a[lo:hi + 1] - b_rev[m - 1 - s + lo:m - s + hi]
        cost = np.sqrt(np.einsum("nd,nd->n", diff, diff))
        best = np.minimum(np.minimum(prev1[lo:hi + 1],       # D[i−1, j]
                                     prev1[lo + 1:hi + 2]),  # D[i, j−1]
                          prev2[lo:hi + 1])                  # D[i−1, j−1]
        cur = np.full(n + 1, np.inf)
        cur[lo + 1:hi + 2] = combine(cost, best)
        prev2, prev1 = prev1, cur
    return float(prev1[n])


def dtw_distance(a: Any, b: Any) -> float:
    """Dynamic time warping distance with a summed Euclidean cost and no window constraint.

    D[i, j] = ‖a_i − b_j‖ + min(D[i−1, j], D[i, j−1], D[i−1, j−1]); the result is
    D[T1−1, T2−1]: the smallest total point distance over all monotone alignments (it grows
    with the number of samples, so compare curves sampled alike). O(T1 T2) time, O(T1 + T2)
    memory, computed by anti-diagonals (a few numpy operations per diagonal).

    Parameters
    ----------
    a : array-like (T1, d)
    b : array-like (T2, d)

    Returns
    -------
    float

    Raises
    ------
    DataError
        Not 2-D, different dimensions, empty, or NaN values.
    """
    ca, cb = _curve_pair(a, b)
    return _antidiagonal_dp(ca, cb, np.add)


def frechet_distance(a: Any, b: Any) -> float:
    """Discrete Fréchet distance (Eiter & Mannila 1994).

    C[i, j] = max(‖a_i − b_j‖, min(C[i−1, j], C[i, j−1], C[i−1, j−1])); the result is
    C[T1−1, T2−1]: the shortest leash over all monotone alignments of the two point sequences.

    Parameters
    ----------
    a : array-like (T1, d)
    b : array-like (T2, d)

    Returns
    -------
    float

    Raises
    ------
    DataError
        Not 2-D, different dimensions, empty, or NaN values.
    """
    ca, cb = _curve_pair(a, b)
    return _antidiagonal_dp(ca, cb, np.maximum)


def _resample(curve: np.ndarray, n: int) -> np.ndarray:
    """``curve`` linearly interpolated at ``n`` points uniformly spaced in its sample index."""
    if len(curve) == n:
        return curve
    src = np.linspace(0.0, 1.0, len(curve))
    dst = np.linspace(0.0, 1.0, n)
    return np.column_stack([np.interp(dst, src, curve[:, k]) for k in range(curve.shape[1])])


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _triangle_area(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    return 0.5 * np.abs(_cross(q - p, r - p))


def _crossing(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Whether segments p0p1 and q0q1 cross properly, and where (row-wise)."""
    r, s = p1 - p0, q1 - q0
    denom = _cross(r, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        tp = _cross(q0 - p0, s) / denom
        tq = _cross(q0 - p0, r) / denom
    hit = (denom != 0) & (tp > 0) & (tp < 1) & (tq > 0) & (tq < 1)
    point = p0 + np.where(hit, tp, 0.0)[:, None] * r
    return hit, point


def quadrilateral_areas(P0: np.ndarray, P1: np.ndarray, P2: np.ndarray, P3: np.ndarray
                        ) -> np.ndarray:
    """Areas (n,) of the quadrilaterals P0 P1 P2 P3 (each (n, 2)), self-intersecting or not.

    A simple quadrilateral's area is the shoelace formula's absolute value. A bow-tie (one
    pair of opposite edges crossing at X) is two triangles: for P0P1 × P2P3 they are
    (P1, P2, X) and (X, P3, P0); for P1P2 × P3P0 they are (P0, P1, X) and (X, P2, P3).
    """
    shoelace = 0.5 * np.abs(_cross(P0, P1) + _cross(P1, P2) + _cross(P2, P3) + _cross(P3, P0))
    hit_a, xa = _crossing(P0, P1, P2, P3)
    hit_b, xb = _crossing(P1, P2, P3, P0)
    bow_a = _triangle_area(P1, P2, xa) + _triangle_area(xa, P3, P0)
    bow_b = _triangle_area(P0, P1, xb) + _triangle_area(xb, P2, P3)
    return np.where(hit_a, bow_a, np.where(hit_b, bow_b, shoelace))


def swept_error_area(a: Any, b: Any) -> float:
    """Swept error area between a demonstration and a reproduction (2-D only).

    ``b`` is linearly resampled to ``len(a)`` points uniformly in its sample index (uniformly
    in time for a fixed-step rollout), so that point k of each curve corresponds; the result
    is the sum of the areas of the quadrilaterals (a_k, a_{k+1}, b_{k+1}, b_k), a
    self-intersecting one (the curves or the connecting segments cross) counted as its two
    triangles (:func:`quadrilateral_areas`).

    Parameters
    ----------
    a : array-like (T1, 2)
        Demonstration.
    b : array-like (T2, 2)
        Reproduction.

    Returns
    -------
    float
        In squared length units.

    Raises
    ------
    DataError
        Curves that are not 2-D (d != 2), have fewer than 2 points, or NaN values.
    """
    ca, cb = _curve_pair(a, b)
    if ca.shape[1] != 2:
        raise DataError(
            f"swept_error_area is defined for planar (d = 2) curves only; got d = "
            f"{ca.shape[1]}. Use dtw_distance or frechet_distance in other dimensions."
        )
    for name, c in (("a", ca), ("b", cb)):
        if len(c) < 2:
            raise DataError(f"{name} has {len(c)} point(s); swept_error_area needs at least 2.")
    cb = _resample(cb, len(ca))
    return float(np.sum(quadrilateral_areas(ca[:-1], ca[1:], cb[1:], cb[:-1])))


def _reproductions(demos: Demonstrations | Sequence[Any],
                   reproductions: RolloutResult | Sequence[Any]
                   ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    demo_pos = list(demos.positions) if isinstance(demos, Demonstrations) else list(demos)
    rep = (list(reproductions.positions) if isinstance(reproductions, RolloutResult)
           else list(reproductions))
    if len(demo_pos) != len(rep) or not demo_pos:
        raise DataError(
            f"need one reproduction per demonstration; got {len(rep)} reproduction(s) for "
            f"{len(demo_pos)} demonstration(s). Roll out from demos.starts."
        )
    return demo_pos, rep


def time_aligned(reproduction: RolloutResult, times: Sequence[Any]) -> list[np.ndarray]:
    """Reproductions read at the demonstrations' sample times.

    Reproduction m is linearly interpolated at ``times[m] − times[m][0]`` (its own clock
    starts at 0) and held at its last state after it ends, so that sample k of both curves
    belongs to the same instant.

    Parameters
    ----------
    reproduction : RolloutResult
        One start per demonstration.
    times : sequence of array (T_m,)

    Returns
    -------
    list of ndarray (T_m, d)
    """
    if len(times) != reproduction.n_starts:
        raise DataError(
            f"need one reproduction per demonstration; got {reproduction.n_starts} "
            f"reproduction(s) for {len(times)} demonstration(s). Roll out from demos.starts."
        )
    out = []
    for t_demo, t_rep, x_rep in zip(times, reproduction.times, reproduction.positions,
                                    strict=True):
        rel = np.asarray(t_demo, dtype=float) - float(t_demo[0])
        # a push repeats a time stamp: keep the state after the jump
        keep = np.append(np.diff(t_rep) > 0, True)
        out.append(np.column_stack([np.interp(rel, t_rep[keep], x_rep[keep, k])
                                    for k in range(x_rep.shape[1])]))
    return out


def dtwd(demos: Demonstrations | Sequence[Any], reproductions: RolloutResult | Sequence[Any]
         ) -> float:
    """Mean over demonstrations of ``dtw_distance(demo_m, reproduction_m)``.

    Parameters
    ----------
    demos : Demonstrations or sequence of array (T_m, d)
    reproductions : RolloutResult or sequence of array (T'_m, d)
        Reproduction m starts at demonstration m's first point.
    """
    demo_pos, rep = _reproductions(demos, reproductions)
    return float(np.mean([dtw_distance(a, b) for a, b in zip(demo_pos, rep, strict=True)]))


def mean_frechet_distance(demos: Demonstrations | Sequence[Any],
                          reproductions: RolloutResult | Sequence[Any]) -> float:
    """Mean over demonstrations of ``frechet_distance(demo_m, reproduction_m)``."""
    demo_pos, rep = _reproductions(demos, reproductions)
    return float(np.mean([frechet_distance(a, b) for a, b in zip(demo_pos, rep, strict=True)]))


def mean_swept_error_area(demos: Demonstrations | Sequence[Any],
                          reproductions: RolloutResult | Sequence[Any]) -> float:
    """Mean over demonstrations of ``swept_error_area(demo_m, reproduction_m)`` (2-D)."""
    demo_pos, rep = _reproductions(demos, reproductions)
    return float(np.mean([swept_error_area(a, b) for a, b in zip(demo_pos, rep, strict=True)]))


def final_distance(positions: Any, attractor: Any) -> np.ndarray:
    """Euclidean distances of final positions to the attractor.

    Parameters
    ----------
    positions : array-like (n, d) or (d,)
    attractor : array-like (d,)

    Returns
    -------
    ndarray (n,)
    """
    target = as_float_array(attractor, "attractor", ndim=1)
    pts, _ = as_points(positions, "positions", target.shape[0])
    return np.linalg.norm(pts - target, axis=1)


# -- global convergence --------------------------------------------------------------------------
def default_grid_size(n_dims: int) -> int:
    """Points per dimension of the default grid: round(100^(1/d)), at least 2.

    2-D: 10 × 10, 3-D: 5 × 5 × 5 (about a hundred starts in low dimension).
    """
    return max(2, int(round(100.0 ** (1.0 / n_dims))))


def grown_box(lower: np.ndarray, upper: np.ndarray, grow: float = 0.5
              ) -> tuple[np.ndarray, np.ndarray]:
    """A box pushed out on every side by ``grow`` times its width in that dimension.

    A dimension of zero width is first widened, centred, to the largest width of the others
    (1.0 when every width is zero).
    """
    grow = check_positive_float(grow, "grow", allow_zero=True)
    width = upper - lower
    fill = width.max() if width.max() > 0 else 1.0
    flat = width <= 0
    lower = np.where(flat, lower - 0.5 * fill, lower)
    upper = np.where(flat, upper + 0.5 * fill, upper)
    width = upper - lower
    return lower - grow * width, upper + grow * width


#: Largest dimension whose starts form a regular grid; above it a sampled design is used.
GRID_MAX_DIMS = 3
#: Starts of the sampled design in d > ``GRID_MAX_DIMS`` (about the 2-D grid's 10 × 10 and the
#: 3-D grid's 5 × 5 × 5: the same count budget, whatever d).
DESIGN_STARTS = 100


def grid_starts(demos_or_box: Demonstrations | tuple[Any, Any], *, n_per_dim: int | None = None,
                grow: float = 0.5, n_starts: int | None = None, random_state: Any = 0
                ) -> np.ndarray:
    """Starts covering the demonstrations' bounding box, grown on every side.

    Each side of the box is pushed out by ``grow`` times the box's width in that dimension
    (a dimension of zero width is first widened, centred, to the largest width of the others,
    or to 1.0 when every width is zero).

    * d ≤ ``GRID_MAX_DIMS`` (3): a regular grid of ``n_per_dim`` points per dimension
      (default :func:`default_grid_size`: 10 × 10 in 2-D, 5 × 5 × 5 in 3-D), the grown
      box's corners included.
    * d > 3: a regular grid would need n^d points (2⁵⁰ in 50-D); instead ``n_starts``
      (default ``DESIGN_STARTS`` = 100, the low-dimensional grids' budget) points of a
      scrambled Halton sequence (Owen, 2017, "A randomized Halton algorithm in R"), seeded by
      ``random_state``, scaled into the grown box: a quasi-random design that fills the box
      evenly for any count, deterministic for a given seed.

    Parameters
    ----------
    demos_or_box : Demonstrations or (lower (d,), upper (d,))
        Box from :meth:`Demonstrations.bounding_box` (which includes the attractor).
    n_per_dim : int, optional
        Grid points per dimension (d ≤ 3 only).
    grow : float, default 0.5
    n_starts : int, optional
        Size of the sampled design (d > 3 only).
    random_state : int, default 0
        Seed of the design (d > 3).

    Returns
    -------
    ndarray (n_per_dim ** d, d) for d ≤ 3, (n_starts, d) for d > 3

    Raises
    ------
    DataError
        A box whose corners do not match or whose lower corner exceeds the upper one.
    ValueError
        ``n_per_dim`` given for d > 3, or ``n_starts`` for d ≤ 3 (each names the other).
    """
    if isinstance(demos_or_box, Demonstrations):
        lower, upper = demos_or_box.bounding_box()
    else:
        if not isinstance(demos_or_box, (tuple, list)) or len(demos_or_box) != 2:
            raise TypeError(
                "demos_or_box must be Demonstrations or a (lower, upper) pair of corners; got "
                f"{type(demos_or_box).__name__}."
            )
        lower = as_float_array(demos_or_box[0], "lower", ndim=1)
        upper = as_float_array(demos_or_box[1], "upper", ndim=1)
        if lower.shape != upper.shape or np.any(lower > upper):
            raise DataError(
                f"box corners must have the same shape with lower <= upper; got {lower} and "
                f"{upper}."
            )
    d = lower.shape[0]
    lo, hi = grown_box(lower, upper, grow)
    if d > GRID_MAX_DIMS:
        if n_per_dim is not None:
            raise ValueError(
                f"n_per_dim={n_per_dim!r} sets a regular grid, used up to {GRID_MAX_DIMS}-D; "
                f"these data are {d}-D, whose starts are a sampled design: pass n_starts= "
                "instead.")
        count = DESIGN_STARTS if n_starts is None else check_positive_int(n_starts, "n_starts")
        return lo + (hi - lo) * halton_design(count, d, random_state)
    if n_starts is not None:
        raise ValueError(
            f"n_starts={n_starts!r} sets the sampled design of data above {GRID_MAX_DIMS}-D; "
            f"these data are {d}-D, whose starts are a regular grid: pass n_per_dim= instead.")
    n = default_grid_size(d) if n_per_dim is None else check_positive_int(
        n_per_dim, "n_per_dim", minimum=2)
    axes = [np.linspace(lo[k], hi[k], n) for k in range(d)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)


def halton_design(n_points: int, n_dims: int, random_state: Any = 0) -> np.ndarray:
    """``n_points`` points of a scrambled Halton sequence in the unit cube [0, 1)^d.

    Parameters
    ----------
    n_points, n_dims : int
    random_state : int or numpy Generator, default 0
        Seed of the scrambling (same seed, same points).

    Returns
    -------
    ndarray (n_points, n_dims)
    """
    from scipy.stats import qmc

    seed = check_random_state(random_state)
    return qmc.Halton(d=check_positive_int(n_dims, "n_dims"), scramble=True,
                      seed=seed).random(check_positive_int(n_points, "n_points"))


def grid_convergence(model: Any, demos: Demonstrations | tuple[Any, Any], *,
                     n_per_dim: int | None = None, grow: float = 0.5,
                     n_starts: int | None = None, random_state: Any = 0, **rollout_kw: Any
                     ) -> tuple[float, RolloutResult]:
    """Fraction of grid starts (:func:`grid_starts`; a sampled design above 3-D) whose rollout
    converges.

    Parameters
    ----------
    model : fitted DynamicalSystem
    demos : Demonstrations or (lower, upper)
    n_per_dim, grow, n_starts, random_state : see :func:`grid_starts`
    **rollout_kw
        Passed to :func:`stableds.rollout.rollout` (dt, max_steps, tol, method, ...).

    Returns
    -------
    fraction : float
    result : RolloutResult
    """
    starts = grid_starts(demos, n_per_dim=n_per_dim, grow=grow, n_starts=n_starts,
                         random_state=random_state)
    result = rollout(model, starts, **rollout_kw)
    return result.converged_fraction, result


# -- time to target ------------------------------------------------------------------------------
def longest_duration(demos: Demonstrations) -> float:
    """Duration (s) of the longest demonstration (:attr:`Demonstrations.longest_duration`)."""
    return demos.longest_duration


@dataclass(frozen=True)
class GuaranteedArrival:
    """What a certificate guarantees for the demo starts: within ``tol`` of the target after
    at most ``bound`` seconds, ``ratio`` = bound / the longest demo's duration."""

    tol: float
    bound: float
    ratio: float


def guaranteed_arrival(cert: Any, demos: Demonstrations, tol: float | None = None
                       ) -> GuaranteedArrival | None:
    """The certificate's time bound (:meth:`StabilityCertificate.time_to_reach`) from the
    slowest demo start to :func:`target_tolerance`.

    ``None`` when the certificate fails, has no positive rate, or is stated in other
    coordinates than the demonstrations (a tangent-space certificate, a pose's parts).
    """
    rate = float(getattr(cert, "rate", float("nan")))
    attractor = getattr(cert, "attractor", None)
    if not (getattr(cert, "holds", False) and np.isfinite(rate) and rate > 0) or \
            attractor is None or not hasattr(cert, "time_to_reach") or \
            demos.starts.shape[-1] != len(attractor):
        return None
    tol = target_tolerance(demos, tol)
    bound = float(cert.time_to_reach(demos.starts, tol).max())
    return GuaranteedArrival(tol=tol, bound=bound, ratio=bound / demos.longest_duration)


def target_tolerance(demos: Demonstrations, tol: float | None = None) -> float:
    """The arrival tolerance in the data's units: ``tol``, or by default
    ``TARGET_TOL_FRACTION`` times the diagonal of ``demos.bounding_box()``.

    Raises
    ------
    ValueError
        ``tol`` is not a positive finite number.
    """
    if tol is not None:
        return check_positive_float(tol, "tol")
    lower, upper = demos.bounding_box()
    diagonal = float(np.linalg.norm(upper - lower))
    return TARGET_TOL_FRACTION * diagonal if diagonal > 0 else TARGET_TOL_FRACTION


def arrival_times(result: RolloutResult, tol: float) -> np.ndarray:
    """Per start, the first recorded time at which the state is within ``tol`` of the target.

    The distance is the result's space distance to ``result.target``; a rollout run with a
    convergence radius ``tol`` stops there, so its last time is the arrival time.

    Parameters
    ----------
    result : RolloutResult
    tol : float
        Distance in the data's units (> 0).

    Returns
    -------
    ndarray (n_starts,)
        Seconds from the start (its own clock starts at ``times[0]``); ``inf`` for a start
        that never came within ``tol``.

    Raises
    ------
    ValueError
        ``tol`` is not a positive finite number.
    """
    tol = check_positive_float(tol, "tol")
    out = np.full(result.n_starts, np.inf)
    for i, (t, X) in enumerate(zip(result.times, result.positions, strict=True)):
        dist = np.asarray(result.space.distance(X, result.target), dtype=float)
        inside = np.flatnonzero(dist <= tol)
        if inside.size:
            out[i] = float(t[inside[0]] - t[0])
    return out


def arrival_summary(times: Any, duration: float, *, horizon: float = ARRIVAL_HORIZON
                    ) -> dict[str, float | None]:
    """Arrival times in units of a demonstration duration.

    Parameters
    ----------
    times : array-like (n,)
        Arrival times (s), ``inf`` for a start that never arrived (:func:`arrival_times`).
    duration : float
        The reference duration (s), e.g. :func:`longest_duration`.
    horizon : float, default ``ARRIVAL_HORIZON``
        A start counts as arrived in time when its ratio is at most this.

    Returns
    -------
    dict
        ``ratio_median`` and ``ratio_max`` of ``times / duration`` (None when that statistic
        is infinite: a start that never arrived), and ``fraction`` (share of starts with ratio
        ≤ ``horizon``).

    Raises
    ------
    ValueError
        ``duration`` or ``horizon`` is not a positive number, or ``times`` is empty.
    """
    duration = check_positive_float(duration, "duration")
    horizon = check_positive_float(horizon, "horizon")
    ratio = np.asarray(times, dtype=float).ravel() / duration
    if ratio.size == 0:
        raise ValueError("times must hold at least one arrival time; got none.")

    def finite(value: float) -> float | None:
        return float(value) if np.isfinite(value) else None

    return {"ratio_median": finite(np.median(ratio)), "ratio_max": finite(np.max(ratio)),
            "fraction": float(np.mean(ratio <= horizon)),
            "eventual_fraction": float(np.mean(np.isfinite(ratio)))}


def _checked_arrival_times(result: RolloutResult, tol: float) -> np.ndarray:
    times = arrival_times(result, tol)
    if np.any(result.converged & ~np.isfinite(times)):
        raise ValueError(
            f"tol={tol:g} is smaller than the rollouts' convergence radius: they stop before "
            f"coming within tol. Pass rollout_kw={{'tol': {tol:g}}} (or smaller), or a larger tol."
        )
    return times


def evaluate(model: Any, demos: Demonstrations, *, rollout_kw: dict[str, Any] | None = None,
             grid: bool = True, tol: float | None = None) -> dict[str, float | None]:
    """Every metric of ``model`` on ``demos``, as plain floats (JSON-ready).

    Reproductions are rolled out (one batch) from every demonstration's start, by default with
    the demonstrations' sampling period (``dt=demos.dt``) so that curves compared by DTW have
    the same sampling; ``rollout_kw`` overrides any rollout setting. DTW and Fréchet compare
    the whole reproduction (until it converged or stopped) with the demonstration; the swept
    area compares the demonstration with the reproduction read at the demonstration's own
    sample times (:func:`time_aligned`), so it measures timing as well as shape errors.

    Arrival. A start has arrived when it first comes within ``tol`` of the target
    (:func:`arrival_times`); its time to target is divided by the longest demonstration's
    duration T (:func:`arrival_summary`). The rollouts keep their own convergence radius (by
    default 1e-3 of the largest start distance, below the default ``tol``), so DTW and Fréchet
    do not depend on ``tol``. The rollouts run for
    ``max_steps = max(20000, ⌈ARRIVAL_HORIZON·T/dt⌉ + 1)`` steps unless ``rollout_kw`` says
    otherwise.

    Parameters
    ----------
    model : fitted DynamicalSystem
    demos : Demonstrations
    rollout_kw : dict, optional
        Settings of :func:`stableds.rollout.rollout` that override the defaults above.
    grid : bool, default True
        Also roll out from :func:`grid_starts`.
    tol : float, optional
        Arrival tolerance in the data's units; default :func:`target_tolerance`
        (``TARGET_TOL_FRACTION`` = 1% of the bounding box's diagonal).

    Returns
    -------
    dict
        ``rmse`` (:func:`velocity_rmse`), ``edot`` (:func:`cosine_dissimilarity`), ``dtwd``
        (:func:`dtwd`), ``frechet`` (:func:`mean_frechet_distance`), ``swept_area``
        (:func:`mean_swept_error_area`; None unless d = 2), ``final_distance`` (mean distance
        of the reproductions' ends to the target), ``target_tol`` (the arrival tolerance used),
        ``converged_fraction`` (demo starts arrived within ``ARRIVAL_HORIZON`` = 3 times T),
        ``eventual_converged_fraction`` (arrived, at the same tolerance, at any time of the
        rollout: never below ``converged_fraction``),
        ``time_to_target_ratio_median`` / ``_max`` (time to target / T; None when infinite),
        the same four for the grid with a ``grid_`` prefix (:func:`grid_convergence` with the
        same rollout settings; None when ``grid=False``), and for mixture models
        ``direction_spread`` (:func:`component_direction_spread`).

    Raises
    ------
    TypeError
        ``demos`` is not a :class:`Demonstrations`.
    ValueError
        A ``tol`` that is not positive, or smaller than the rollouts' convergence radius.
    """
    if isinstance(demos, PoseDemonstrations):
        return evaluate_pose(model, demos, rollout_kw=rollout_kw)
    if not isinstance(demos, Demonstrations):
        raise TypeError(
            f"demos must be Demonstrations; got {type(demos).__name__}. Build them with "
            "Demonstrations.from_arrays(...)."
        )
    target_tol = target_tolerance(demos, tol)
    duration = longest_duration(demos)
    kw: dict[str, Any] = {"dt": demos.dt}
    kw.update(rollout_kw or {})
    kw.setdefault("max_steps", max(20000, int(np.ceil(ARRIVAL_HORIZON * duration / kw["dt"]))
                                   + 1))
    rep = rollout(model, demos.starts, **kw)
    pred = model.predict(demos.X)
    out: dict[str, float | None] = {
        "rmse": velocity_rmse(demos.X_dot, pred),
        "edot": cosine_dissimilarity(demos.X_dot, pred),
        "dtwd": dtwd(demos, rep),
        "frechet": mean_frechet_distance(demos, rep),
        "swept_area": (mean_swept_error_area(demos, time_aligned(rep, demos.times))
                       if demos.n_dims == 2 else None),
        "final_distance": float(np.mean(rep.final_distance)),
        "target_tol": target_tol,
    }
    results = {"": rep, "grid_": grid_convergence(model, demos, **kw)[1] if grid else None}
    for prefix, result in results.items():
        arrival = ({} if result is None else
                   arrival_summary(_checked_arrival_times(result, target_tol), duration))
        out[f"{prefix}converged_fraction"] = arrival.get("fraction")
        out[f"{prefix}eventual_converged_fraction"] = arrival.get("eventual_fraction")
        out[f"{prefix}time_to_target_ratio_median"] = arrival.get("ratio_median")
        out[f"{prefix}time_to_target_ratio_max"] = arrival.get("ratio_max")
    if hasattr(model, "responsibilities"):
        out["direction_spread"] = component_direction_spread(model, demos)
    return out


def component_direction_spread(model: Any, demos: Demonstrations) -> float:
    """Physical consistency of a mixture model's components on demonstrations.

    Each demo point goes to its most responsible component; the result is
    :func:`stableds.mixture.consistency.direction_spread` of the velocities under that
    assignment (0: every component covers motion in a single direction).
    """
    from .mixture.consistency import direction_spread

    labels = np.argmax(model.responsibilities(demos.X), axis=1)
    return direction_spread(demos.X_dot, labels)


def evaluate_pose(model: Any, demos: PoseDemonstrations, *,
                  rollout_kw: dict[str, Any] | None = None) -> dict[str, float | None]:
    """Metrics of a pose model (position + orientation) on pose demonstrations.

    Reproductions run from every demo's start pose until both the position and the orientation
    are within the model's tolerances (``position_tol``, ``angle_tol``).

    Returns
    -------
    dict
        ``rmse`` and ``edot`` of the linear velocity, ``angular_rmse`` (rad/s, RMS of
        ‖ω − ω_demo‖), ``dtwd`` and ``frechet`` of the position paths, ``final_distance``
        (mean final position error), ``final_orientation_error`` (mean final geodesic angle,
        rad), ``converged_fraction`` (both tolerances met), ``time_to_tolerance`` (mean time
        from which a start stays within both tolerances; NaN-free mean over those that do)
        and ``grid_converged_fraction`` (None: no grid over orientations is defined).
    """
    kw = {"dt": demos.dt, "max_steps": 20000}
    kw.update(rollout_kw or {})
    rep = rollout(model, demos.starts, **kw)
    X = demos.X
    pred = model.predict(X)
    linear = np.concatenate(demos.linear_velocities)
    angular = np.concatenate(demos.angular_velocities)
    position_paths = [p[:, :3] for p in rep.positions]
    pos_err, ang_err = pose_errors(rep.final_positions, rep.target)
    times = pose_time_to_tolerance(rep, position_tol=model.position_tol,
                                   angle_tol=model.angle_tol)
    reached = times[np.isfinite(times)]
    return {
        "rmse": velocity_rmse(linear, pred[:, :3]),
        "edot": cosine_dissimilarity(linear, pred[:, :3]),
        "angular_rmse": quat.angular_velocity_rmse(pred[:, 3:], angular),
        "dtwd": dtwd(list(demos.positions), position_paths),
        "frechet": mean_frechet_distance(list(demos.positions), position_paths),
        "final_distance": float(np.mean(pos_err)),
        "final_orientation_error": float(np.mean(ang_err)),
        "converged_fraction": rep.converged_fraction,
        "time_to_tolerance": float(np.mean(reached)) if len(reached) else None,
        "grid_converged_fraction": None,
    }


# -- pose metrics --------------------------------------------------------------------------------
def pose_errors(X: Any, target: Any) -> tuple[np.ndarray, np.ndarray]:
    """Position error ‖p − p*‖ and orientation error (geodesic angle) of poses to a target.

    Parameters
    ----------
    X : array-like (n, 7) or (7,)
        Poses ``(x, y, z, qw, qx, qy, qz)``.
    target : array-like (7,) or (n, 7)
        One target pose, or one per row of ``X``.

    Returns
    -------
    position_error, angle_error : ndarray (n,), or 0-d arrays for a single pose
        Angles in radians, in [0, π] (``q`` and ``−q`` are the same orientation); NaN where
        a pose holds NaN (e.g. a diverged rollout).

    Raises
    ------
    DataError
        Not poses of 7 values, or a target of another shape.
    """
    poses = np.asarray(X, dtype=float)
    goal = np.asarray(target, dtype=float)
    if poses.ndim not in (1, 2) or poses.shape[-1] != 7:
        raise DataError(f"X must be poses (n, 7) or one pose (7,) (x, y, z, qw, qx, qy, qz); got "
                        f"shape {poses.shape}.")
    if goal.shape != (7,) and goal.shape != poses.shape:
        raise DataError(f"target must be one pose (7,) or one per row of X {poses.shape}; got "
                        f"shape {goal.shape}.")
    return PoseSpace.errors(poses, goal)


def pose_time_to_tolerance(result: RolloutResult, *, position_tol: float, angle_tol: float
                           ) -> np.ndarray:
    """Per start, the first time from which the pose stays within both tolerances.

    Parameters
    ----------
    result : RolloutResult
        Of a pose model (states (T, 7)) or an orientation model (states (T, 4)); the errors
        are measured to ``result.target`` (the final, possibly moved, target).
    position_tol : float
        Ignored for orientation-only results.
    angle_tol : float
        Radians.

    Returns
    -------
    ndarray (n_starts,)
        Seconds; NaN for a start that does not end within tolerance.

    Raises
    ------
    ValueError
        A tolerance that is not a positive number.
    DataError
        ``result.target`` is neither a pose (7,) nor a quaternion (4,).
    """
    position_tol = check_positive_float(position_tol, "position_tol")
    angle_tol = check_positive_float(angle_tol, "angle_tol")
    target = np.asarray(result.target, dtype=float)
    if target.shape not in ((4,), (7,)):
        raise DataError(f"result.target has shape {target.shape}; expected a pose (7,) or a "
                        "quaternion (4,).")
    out = np.full(len(result.positions), np.nan)
    for i, (t, X) in enumerate(zip(result.times, result.positions, strict=True)):
        if target.shape == (4,):
            ok = quat.angle(target, X) <= angle_tol
        else:
            pos, ang = PoseSpace.errors(X, target)
            ok = (pos <= position_tol) & (ang <= angle_tol)
        if ok[-1]:
            bad = np.flatnonzero(~ok)
            out[i] = t[0] if bad.size == 0 else t[bad[-1] + 1]
    return out


# -- smoothness of the learned field ----------------------------------------------------------
def field_turn_along(model: Any, path: Any, *, step: float, exclude_radius: float = 0.0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Turning angle of the field's direction between points ``step`` apart along ``path``.

    The polyline ``path`` is resampled at arc-length spacing ``step``; at consecutive points
    p_i, p_{i+1} the angle between f(p_i) and f(p_{i+1}) is how far the learned field turns its
    direction over that step — a turn of many degrees within a millimetre is a jerk on a robot
    that follows the field.

    Parameters
    ----------
    model : fitted DS
        ``predict`` (n, d) → (n, d) (a position DS).
    path : array-like (T, d)
        A demonstration (or any curve) in the model's units.
    step : float
        Arc-length spacing of the samples (e.g. 1 mm in the data's units).
    exclude_radius : float
        Pairs with a point closer than this to ``model.attractor_`` get NaN: at the target the
        field vanishes and its direction is undefined.

    Returns
    -------
    angles : ndarray (n − 1,)
        Turning angles in degrees (NaN where excluded or where the field vanishes).
    points : ndarray (n, d)
        The resampled points.

    Raises
    ------
    DataError
        ``path`` is not a (T, d) array with T >= 2 and positive length.
    ValueError
        ``step`` is not positive.
    """
    points = _arc_length_samples(path, step)
    angles = turn_angles(np.asarray(model.predict(points), dtype=float))
    if exclude_radius > 0:
        angles[near_target_windows(points, np.asarray(model.attractor_, float),
                                   exclude_radius, 2)] = np.nan
    return angles, points


def path_turn(path: Any, *, step: float, target: Any = None, exclude_radius: float = 0.0
              ) -> np.ndarray:
    """Turning angle of a path's own direction over ``step``: what :func:`field_turn_along`
    measures of a field, measured of the demonstration itself.

    The polyline is resampled at arc-length spacing ``step`` (points p_0, p_1, ...); the angle
    between the chords p_i → p_{i+1} and p_{i+1} → p_{i+2} is how far the path turns over one
    step. A field that follows a demonstration faithfully must turn as much where the
    demonstration does (a corner of a drawn shape).

    Parameters
    ----------
    path : array-like (T, d)
    step : float
        Arc-length spacing, in the path's units.
    target : array-like (d,), optional
        With ``exclude_radius``: angles at a point closer than this to ``target`` are NaN.
    exclude_radius : float

    Returns
    -------
    ndarray (n − 2,)
        Angles in degrees; angle i is the turn at the resampled point p_{i+1}.

    Raises
    ------
    DataError
        ``path`` is not a (T, d) array with T >= 2 and positive length.
    ValueError
        ``step`` is not positive.
    """
    points = _arc_length_samples(path, step)
    angles = turn_angles(np.diff(points, axis=0))
    if exclude_radius > 0 and target is not None:
        angles[near_target_windows(points, as_float_array(target, "target", ndim=1),
                                   exclude_radius, 3)] = np.nan
    return angles


def _arc_length_samples(path: Any, step: float) -> np.ndarray:
    P = _curve(path, "path")
    step = check_positive_float(step, "step")
    if len(P) < 2 or not np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)) > 0:
        raise DataError("path must hold at least two distinct points (T >= 2, positive length).")
    return resample_by_arc_length(P, step)

