"""Demonstrations: the training data of every model, and pure preprocessing functions.

Conventions
-----------
* A demonstration is one trajectory: positions ``(T_m, d)``, velocities ``(T_m, d)`` and times
  ``(T_m,)``. Demonstrations may have different lengths ``T_m`` but share the dimension ``d``.
* Positions are in the user's frame; :func:`shift_to_attractor` moves them into the attractor
  frame (attractor at the origin) when a method wants that.
* Every function here returns a new :class:`Demonstrations`; nothing is modified in place.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from ._validation import as_float_array, check_option, check_positive_int, check_random_state
from .exceptions import DataError

__all__ = [
    "Demonstrations",
    "finite_differences",
    "smooth",
    "trim_to_attractor",
    "subsample",
    "limit_samples",
    "thinned_indices",
    "SampleLimit",
    "MAX_FIT_SAMPLES",
    "shift_to_attractor",
    "train_test_split",
    "LENGTH_UNITS",
    "check_length_unit",
]

MIN_SAMPLES = 3
VELOCITY_METHODS = ("forward", "central")
#: Default ``max_samples`` of every learner's ``fit``: demonstrations with more samples in all
#: are thinned to this many by :func:`limit_samples` before learning. Above the LASA shapes'
#: 7 000 samples (3 500 in ``stableds bench``; thesis3d: 3 282), so the datasets of the published
#: benchmarks are never thinned; low enough that the slowest method, SEDS, fits a thinned
#: 10⁶-row recording within a minute (``benchmarks/README.md``, "Scale (issue 19)").
MAX_FIT_SAMPLES = 10_000
#: The length units positions may be given in, and their size in metres
#: (``Demonstrations.length_unit``; None: not known).
LENGTH_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def check_length_unit(value: Any, name: str = "length_unit") -> str | None:
    """A length unit: one of :data:`LENGTH_UNITS` (case-insensitive), or None (unknown).

    Raises
    ------
    DataError
        Naming the argument, the value received and the accepted units.
    """
    if value is None:
        return None
    if isinstance(value, str) and value.strip().lower() in LENGTH_UNITS:
        return value.strip().lower()
    raise DataError(f"{name} must be one of {', '.join(LENGTH_UNITS)} (the unit of the "
                    f"positions) or None (not known); got {value!r}.")


def _freeze(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Demonstrations:
    """A set of M demonstrated trajectories converging to one attractor.

    Build it with :meth:`from_arrays`; the constructor expects already validated tuples.

    Attributes
    ----------
    positions : tuple of ndarray, each (T_m, d)
    velocities : tuple of ndarray, each (T_m, d)
    times : tuple of ndarray, each (T_m,)
    attractor : ndarray, shape (d,)
    name : str
        A label used in reports and figures.
    attractor_given : bool
        True when the attractor was given (to :meth:`from_arrays`, :meth:`with_attractor`, or
        by the file), False when it is the mean of the demos' last points. Models fit to a
        given attractor as is; an inferred one is refused when the last points spread.
    length_unit : {"mm", "cm", "m"} or None
        The unit of the positions, when known (:data:`LENGTH_UNITS`): the named sets carry
        theirs (LASA mm, ``builtin:thesis3d`` cm, ``builtin:pose6d`` and the RoboTasks
        recordings m), files get it from ``length_unit=`` of the loaders. Kept by every
        function here and by :meth:`subset`; the learners' smoothness check steps 1 mm along
        the demonstrations when it is known (:func:`stableds.ds.base.turn_step`).
    """

    positions: tuple[np.ndarray, ...]
    velocities: tuple[np.ndarray, ...]
    times: tuple[np.ndarray, ...]
    attractor: np.ndarray
    name: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)
    attractor_given: bool = False
    length_unit: str | None = None

    @classmethod
    def from_arrays(
        cls,
        positions: Sequence[Any] | np.ndarray,
        velocities: Sequence[Any] | np.ndarray | None = None,
        times: Sequence[Any] | np.ndarray | None = None,
        *,
        dt: float | None = None,
        attractor: Any = None,
        velocity_method: str = "forward",
        name: str = "",
        length_unit: str | None = None,
    ) -> Demonstrations:
        """Validate raw arrays and build demonstrations.

        Parameters
        ----------
        positions : sequence of array-like (T_m, d), or array (M, T, d) or (T, d)
            One array per demonstration; lengths may differ. A single 2-D array is one demo.
        velocities : same layout as ``positions``, optional
            Missing velocities are computed by :func:`finite_differences`.
        times : sequence of array-like (T_m,), optional
            Time stamps, strictly increasing. Default: ``arange(T_m) * dt``.
        dt : float, optional
            Sampling period used when ``times`` is not given (default 1.0).
        attractor : array-like (d,), optional
            Target of the motion. Default: the mean of the demonstrations' last points.
        velocity_method : {"forward", "central"}
            Finite-difference scheme for missing velocities.
        name : str
            Label for reports.
        length_unit : {"mm", "cm", "m"}, optional
            The unit of the positions (None: not known).

        Raises
        ------
        DataError
            Empty input, NaN/inf values, demos of different dimension, a demo with fewer than
            3 points, velocities or times whose length does not match the positions, times
            that do not increase, or an unknown ``length_unit``.
        """
        check_option(velocity_method, "velocity_method", VELOCITY_METHODS)
        unit = check_length_unit(length_unit)
        pos = _split_demos(positions, "positions")
        dims = {p.shape[1] for p in pos}
        if len(dims) != 1:
            shapes = ", ".join(str(p.shape) for p in pos)
            raise DataError(
                f"positions: all demonstrations must have the same dimension; got shapes "
                f"{shapes}. Drop or fix the demos whose column count differs."
            )
        for m, p in enumerate(pos):
            if len(p) < MIN_SAMPLES:
                raise DataError(
                    f"positions: demonstration {m} has {len(p)} point(s); each needs at least "
                    f"{MIN_SAMPLES}. Remove it or record a longer demonstration."
                )
        tim = _make_times(pos, times, dt)
        if velocities is None:
            with np.errstate(over="ignore", invalid="ignore"):
                vel = tuple(finite_differences(p, t, method=velocity_method)
                            for p, t in zip(pos, tim, strict=True))
            if not all(np.all(np.isfinite(v)) for v in vel):
                raise DataError(
                    "velocities computed from the positions overflow (values near the float "
                    "limit); rescale the positions, e.g. to metres or millimetres.")
        else:
            vel = _split_demos(velocities, "velocities")
            if len(vel) != len(pos):
                raise DataError(
                    f"velocities: got {len(vel)} demonstration(s) but positions has {len(pos)}; "
                    "pass one velocity array per demonstration or omit velocities."
                )
            for m, (p, v) in enumerate(zip(pos, vel, strict=True)):
                if v.shape != p.shape:
                    raise DataError(
                        f"velocities: demonstration {m} has shape {v.shape} but its positions "
                        f"have shape {p.shape}; they must match."
                    )
        d = pos[0].shape[1]
        if attractor is None:
            target = np.mean([p[-1] for p in pos], axis=0)
        else:
            target = as_float_array(attractor, "attractor", ndim=1)
            if target.shape != (d,):
                raise DataError(
                    f"attractor must have shape ({d},) to match the demonstrations; got "
                    f"{target.shape}."
                )
        return cls(
            positions=tuple(_freeze(p) for p in pos),
            velocities=tuple(_freeze(v) for v in vel),
            times=tuple(_freeze(t) for t in tim),
            attractor=_freeze(target),
            name=name,
            attractor_given=attractor is not None,
            length_unit=unit,
        )

    # -- views -------------------------------------------------------------------------------
    @property
    def n_demos(self) -> int:
        """Number of demonstrations M."""
        return len(self.positions)

    @property
    def n_dims(self) -> int:
        """State dimension d."""
        return int(self.positions[0].shape[1])

    @property
    def n_samples(self) -> int:
        """Total number of samples over all demonstrations."""
        return int(sum(len(p) for p in self.positions))

    @property
    def X(self) -> np.ndarray:
        """All positions stacked, shape (n_samples, d)."""
        return np.concatenate(self.positions, axis=0)

    @property
    def X_dot(self) -> np.ndarray:
        """All velocities stacked, shape (n_samples, d)."""
        return np.concatenate(self.velocities, axis=0)

    @property
    def demo_ids(self) -> np.ndarray:
        """Index of the demonstration each row of :attr:`X` comes from, shape (n_samples,):
        the ``groups`` of a scikit-learn split that keeps every demonstration whole
        (``GroupKFold``), so no fold trains on part of a trajectory and tests on the rest."""
        return np.repeat(np.arange(self.n_demos), [len(p) for p in self.positions])

    @property
    def starts(self) -> np.ndarray:
        """First point of every demonstration, shape (M, d)."""
        return np.array([p[0] for p in self.positions])

    @property
    def dt(self) -> float:
        """Median sampling period over all demonstrations."""
        return median_period(self.times)

    @property
    def longest_duration(self) -> float:
        """Duration (s) of the longest demonstration, ``max_m (t_m[-1] − t_m[0])``: the time
        scale that arrival metrics and the default margins are measured against."""
        return float(max(float(t[-1]) - float(t[0]) for t in self.times))

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of the box holding every position and the attractor."""
        pts = np.vstack([self.X, self.attractor[None, :]])
        return pts.min(axis=0), pts.max(axis=0)

    def __len__(self) -> int:
        return self.n_demos

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        return iter(zip(self.positions, self.velocities, self.times, strict=True))

    def subset(self, indices: Sequence[int]) -> Demonstrations:
        """The demonstrations at ``indices`` (same attractor)."""
        idx = demo_indices(indices, self.n_demos)
        return replace(
            self,
            positions=tuple(self.positions[i] for i in idx),
            velocities=tuple(self.velocities[i] for i in idx),
            times=tuple(self.times[i] for i in idx),
        )

    def with_attractor(self, attractor: Any) -> Demonstrations:
        """A copy with another attractor."""
        target = as_float_array(attractor, "attractor", ndim=1)
        if target.shape != (self.n_dims,):
            raise DataError(f"attractor must have shape ({self.n_dims},); got {target.shape}.")
        return replace(self, attractor=_freeze(target), attractor_given=True)

    def __repr__(self) -> str:
        lengths = [len(p) for p in self.positions]
        return (
            f"Demonstrations(name={self.name!r}, n_demos={self.n_demos}, n_dims={self.n_dims}, "
            f"lengths={lengths}, attractor={np.round(self.attractor, 4).tolist()}, "
            f"length_unit={self.length_unit!r})"
        )


def median_period(times: Sequence[np.ndarray]) -> float:
    """Median time step over several time-stamp vectors."""
    return float(np.median(np.concatenate([np.diff(t) for t in times])))


def _split_demos(value: Any, name: str) -> list[np.ndarray]:
    """Turn a list of (T_m, d) arrays, an (M, T, d) array or one (T, d) array into a list."""
    if isinstance(value, np.ndarray) or not isinstance(value, (list, tuple)):
        arr = as_float_array(value, name, ndim=(2, 3))
        demos = list(arr) if arr.ndim == 3 else [arr]
    else:
        if len(value) == 0:
            raise DataError(f"{name} is empty; pass at least one demonstration.")
        demos = [as_float_array(v, f"{name}[{m}]", ndim=(1, 2)) for m, v in enumerate(value)]
        demos = [d[:, None] if d.ndim == 1 else d for d in demos]
    for m, d in enumerate(demos):
        if d.shape[1] == 0:
            raise DataError(f"{name}[{m}] has no columns; each demo must be (T, d) with d >= 1.")
    return demos


def demo_indices(indices: Sequence[int], n_demos: int) -> list[int]:
    """Validated demonstration indices (negative ones count from the end).

    Raises
    ------
    TypeError
        An index that is not an integer.
    DataError
        An index out of range, or no index at all.
    """
    idx = []
    for i in indices:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"indices must be integers; got {i!r} ({type(i).__name__}).")
        if not -n_demos <= i < n_demos:
            raise DataError(f"demo index {i} is out of range for {n_demos} demonstration(s); "
                            f"use 0..{n_demos - 1}.")
        idx.append(int(i))
    if not idx:
        raise DataError("indices must select at least one demonstration; got none.")
    return idx


def _make_times(pos: list[np.ndarray], times: Any, dt: float | None) -> list[np.ndarray]:
    if times is None:
        try:
            step = 1.0 if dt is None else float(dt)
        except (TypeError, ValueError):
            step = float("nan")
        if isinstance(dt, bool) or not np.isfinite(step) or step <= 0:
            raise DataError(f"dt must be a positive number of seconds; got {dt!r}.")
        return [np.arange(len(p)) * step for p in pos]
    if isinstance(times, (str, bytes, int, float, np.number)) or (
            isinstance(times, np.ndarray) and times.ndim == 0):
        raise DataError(f"times must hold one time vector per demonstration; got {times!r}. "
                        "For a fixed sampling period pass dt= instead.")
    if isinstance(times, np.ndarray) and times.ndim == 1 and len(pos) == 1:
        times = [times]
    if isinstance(times, np.ndarray) and times.ndim == 2:
        times = list(times)
    if len(times) != len(pos):
        raise DataError(
            f"times: got {len(times)} time vector(s) for {len(pos)} demonstration(s); pass one "
            "per demonstration or use dt."
        )
    out = []
    for m, (p, t) in enumerate(zip(pos, times, strict=True)):
        tm = as_float_array(t, f"times[{m}]", ndim=1)
        if len(tm) != len(p):
            raise DataError(
                f"times[{m}] has {len(tm)} entries but demonstration {m} has {len(p)} points."
            )
        if np.any(np.diff(tm) <= 0):
            raise DataError(
                f"times[{m}] must be strictly increasing; sort the samples or drop duplicates."
            )
        out.append(tm)
    return out


def finite_differences(positions: np.ndarray, times: np.ndarray, *,
                       method: str = "forward") -> np.ndarray:
    """Velocities of one trajectory by finite differences.

    Parameters
    ----------
    positions : ndarray (T, d)
    times : ndarray (T,)
    method : {"forward", "central"}
        ``"forward"``: v_t = (x_{t+1} - x_t) / (t_{t+1} - t_t) with the last velocity set to
        zero (the robot stops at the target, as in the MSc thesis "Robust Guidance of Robotic
        Manipulators based on Stable-Estimator for Dynamical Systems", Politecnico di Milano).
        ``"central"``: second-order differences (``numpy.gradient`` with the time stamps),
        one-sided at the ends, and the last velocity set to zero.

    Returns
    -------
    ndarray (T, d)
    """
    check_option(method, "method", VELOCITY_METHODS)
    x = np.asarray(positions, dtype=float)
    t = np.asarray(times, dtype=float)
    vel = np.zeros_like(x)
    if method == "forward":
        vel[:-1] = np.diff(x, axis=0) / np.diff(t)[:, None]
    else:
        vel[:] = np.gradient(x, t, axis=0)
        vel[-1] = 0.0
    return vel


def smooth(demos: Demonstrations, *, window: int = 11, order: int = 3,
           velocity_method: str = "forward") -> Demonstrations:
    """Savitzky-Golay smoothing of positions; velocities are recomputed from the result.

    The window shrinks to the largest odd length a short demo allows.
    """
    window = check_positive_int(window, "window", minimum=3)
    order = check_positive_int(order, "order", minimum=1)
    new_pos = []
    for p in demos.positions:
        w = min(window, len(p) if len(p) % 2 else len(p) - 1)
        new_pos.append(savgol_filter(p, w, min(order, w - 1), axis=0) if w > order else p)
    return _handed_on(demos, Demonstrations.from_arrays(
        new_pos, times=list(demos.times), attractor=demos.attractor,
        velocity_method=velocity_method, name=demos.name))


def trim_to_attractor(demos: Demonstrations, *, velocity_method: str = "forward"
                      ) -> Demonstrations:
    """Cut every demo at its point closest to the attractor (sec. 3.1 of the MSc thesis "Robust
    Guidance of Robotic Manipulators based on Stable-Estimator for Dynamical Systems").

    Velocities are recomputed so that the last one is zero at the new end point.
    """
    pos, tim = [], []
    for p, t in zip(demos.positions, demos.times, strict=True):
        end = max(int(np.argmin(np.linalg.norm(p - demos.attractor, axis=1))), MIN_SAMPLES - 1)
        pos.append(p[: end + 1])
        tim.append(t[: end + 1])
    return _handed_on(demos, Demonstrations.from_arrays(
        pos, times=tim, attractor=demos.attractor, velocity_method=velocity_method,
        name=demos.name))


def subsample(demos: Demonstrations, step: int = 2) -> Demonstrations:
    """Keep every ``step``-th sample of each demo (velocities are kept, not recomputed)."""
    step = check_positive_int(step, "step")
    return _handed_on(demos, Demonstrations.from_arrays(
        [p[::step] for p in demos.positions],
        [v[::step] for v in demos.velocities],
        [t[::step] for t in demos.times],
        attractor=demos.attractor,
        name=demos.name,
    ))


@dataclass(frozen=True)
class SampleLimit:
    """What :func:`limit_samples` did: ``n_given`` samples in, ``n_used`` kept.

    Attributes
    ----------
    n_given : int
    n_used : int
    max_samples : int or None
        The cap applied (None: no cap).
    """

    n_given: int
    n_used: int
    max_samples: int | None

    @property
    def applied(self) -> bool:
        """Whether samples were dropped."""
        return self.n_used < self.n_given

    @property
    def message(self) -> str:
        """One line for the user, e.g. ``subsampled 1,000,000 -> 10,000 samples (...)``."""
        if not self.applied:
            cap = "no cap" if self.max_samples is None else f"max_samples={self.max_samples:,}"
            return f"all {self.n_given:,} samples used ({cap})"
        return (f"subsampled {self.n_given:,} -> {self.n_used:,} samples (rule: the same share "
                f"of every demo, evenly spaced in time, first and last samples kept; "
                f"max_samples={self.max_samples:,})")


def thinned_indices(lengths: Sequence[int], max_samples: int | None = MAX_FIT_SAMPLES
                    ) -> list[np.ndarray]:
    """The samples :func:`limit_samples` keeps in demonstrations of the given lengths.

    The rule: when the lengths add up to more than ``max_samples`` = C, demonstration m of
    T_m samples (N in all) keeps k_m = max(3, ⌊T_m·C/N⌋) samples at the rounded positions of
    ``linspace(0, T_m − 1, k_m)``: evenly spaced in time (for a uniform sampling rate), the
    first and last sample kept, the same share of every demonstration (so the demos keep their
    relative weight in the fit's sample means), Σ k_m ≤ C. Deterministic; at most C samples.

    Parameters
    ----------
    lengths : sequence of int
        T_m ≥ 1 per demonstration (stacked arrays: one entry).
    max_samples : int or None, default ``MAX_FIT_SAMPLES``
        C; None keeps every sample.

    Returns
    -------
    list of ndarray of int
        Increasing indices per demonstration (all of them when nothing is dropped).

    Raises
    ------
    TypeError, ValueError
        ``max_samples`` is not an integer ≥ 1.
    DataError
        ``max_samples`` below 3 per demonstration.
    """
    sizes = np.asarray([int(n) for n in lengths], dtype=np.int64)
    total = int(sizes.sum())
    if max_samples is None or total <= check_positive_int(max_samples, "max_samples"):
        return [np.arange(n) for n in sizes]
    cap = int(max_samples)
    floor = np.minimum(sizes, MIN_SAMPLES)
    if cap < int(floor.sum()):
        raise DataError(
            f"max_samples={cap} leaves fewer than {MIN_SAMPLES} samples for some of the "
            f"{len(sizes)} demonstrations; pass at least {int(floor.sum())}, or "
            "max_samples=None to use all samples.")
    keep = np.maximum(floor, (sizes * cap) // total)
    excess = int(keep.sum()) - cap
    while excess > 0:  # only when the floor of 3 lifted short demos: trim the longest
        i = int(np.argmax(keep - floor))
        cut = min(excess, int(keep[i] - floor[i]))
        keep[i] -= cut
        excess -= cut
    return [np.rint(np.linspace(0, n - 1, k)).astype(np.int64) for n, k in zip(sizes, keep,
                                                                                strict=True)]


def limit_samples(demos: Demonstrations, max_samples: int | None = MAX_FIT_SAMPLES
                  ) -> tuple[Demonstrations, SampleLimit]:
    """Thin demonstrations of more than ``max_samples`` samples in all (:func:`thinned_indices`).

    The one rule every learner's ``fit`` applies (``max_samples=`` there). It loses nothing a
    smooth DS fit can use: the learned field's resolution is set by its mixture components
    (K ≤ 16 Gaussians, each spanning a stretch of the demonstrations), not by the sampling
    rate. The fit objectives are means over samples, i.e. Riemann sums of time integrals
    along the demonstrations; with C = 10 000 evenly spaced samples every component still sees
    hundreds of them, and the sum's discretization error is far below the
    model's own error, while a 10⁶-sample recording would cost 100x the time and memory
    for the same field. Positions, velocities (the full-rate estimates, not recomputed) and
    time stamps are kept at the selected samples; the attractor, the starts, the end points
    and the demo durations are unchanged.

    Parameters
    ----------
    demos : Demonstrations
    max_samples : int or None, default ``MAX_FIT_SAMPLES``
        At most this many samples are kept; None keeps all.

    Returns
    -------
    demos : Demonstrations
        ``demos`` itself when nothing is dropped.
    limit : SampleLimit
        The counts, for reports (``fit_info_["subsampling"]`` of the learners).

    Raises
    ------
    TypeError, ValueError, DataError
        See :func:`thinned_indices`.
    """
    n = demos.n_samples
    idx = thinned_indices([len(p) for p in demos.positions], max_samples)
    limit = SampleLimit(n, int(sum(len(i) for i in idx)), max_samples)
    if not limit.applied:
        return demos, limit
    return replace(
        demos,
        positions=tuple(_freeze(p[i]) for p, i in zip(demos.positions, idx, strict=True)),
        velocities=tuple(_freeze(v[i]) for v, i in zip(demos.velocities, idx, strict=True)),
        times=tuple(_freeze(t[i]) for t, i in zip(demos.times, idx, strict=True)),
    ), limit


def shift_to_attractor(demos: Demonstrations) -> Demonstrations:
    """Express positions in the attractor frame (attractor moved to the origin)."""
    return _handed_on(demos, Demonstrations.from_arrays(
        [p - demos.attractor for p in demos.positions],
        list(demos.velocities),
        list(demos.times),
        attractor=np.zeros(demos.n_dims),
        name=demos.name,
    ))


def _handed_on(source: Demonstrations, derived: Demonstrations) -> Demonstrations:
    """``derived`` (made from ``source`` by a preprocessing step that hands its attractor and
    positions' scale on) with ``source``'s ``attractor_given`` and ``length_unit``."""
    return replace(derived, attractor_given=source.attractor_given,
                   length_unit=source.length_unit)


def train_test_split(demos: Demonstrations, *, test_size: int | float = 0.3,
                     shuffle: bool = True, random_state: Any = None
                     ) -> tuple[Demonstrations, Demonstrations]:
    """Split whole demonstrations into a training and a test set.

    Parameters
    ----------
    test_size : int or float
        Number of test demos, or their fraction in (0, 1).
    shuffle : bool
        Draw the test demos at random (seeded by ``random_state``); otherwise the last ones.

    Raises
    ------
    DataError
        Fewer than two demonstrations, or a split that leaves one side empty.
    """
    m = demos.n_demos
    if m < 2:
        raise DataError(f"train_test_split needs at least 2 demonstrations; got {m}.")
    if isinstance(test_size, float) and 0 < test_size < 1:
        n_test = int(round(test_size * m))
    elif isinstance(test_size, (int, np.integer)) and not isinstance(test_size, bool):
        n_test = int(test_size)
    else:
        raise ValueError(f"test_size must be an int or a float in (0, 1); got {test_size!r}.")
    if not 1 <= n_test <= m - 1:
        raise DataError(
            f"test_size={test_size!r} leaves {m - n_test} training and {n_test} test demos of "
            f"{m}; both sides need at least one."
        )
    order = check_random_state(random_state).permutation(m) if shuffle else np.arange(m)
    test_idx = sorted(order[m - n_test:].tolist())
    train_idx = sorted(order[: m - n_test].tolist())
    return demos.subset(train_idx), demos.subset(test_idx)
