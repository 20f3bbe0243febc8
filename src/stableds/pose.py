"""Pose demonstrations: positions and orientations sampled together.

Conventions
-----------
* Quaternions are unit quaternions in the order **w, x, y, z** (see
  :mod:`stableds.math.quaternion`); a pose is the 7-vector ``(x, y, z, qw, qx, qy, qz)``.
* Angular velocities are in the **world frame** (``q̇ = ½ (0, ω) ⊗ q``), in rad/s, like the
  linear velocities. Body-frame input is converted at the boundary (``angular_frame="body"``).
* Each demonstration's quaternions are made sign-consistent: consecutive samples have
  non-negative dot products, and every demonstration ends in the hemisphere of the attractor
  quaternion. What was flipped is recorded in :attr:`PoseDemonstrations.notes`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ._validation import as_float_array, check_option
from .demos import (
    MIN_SAMPLES,
    VELOCITY_METHODS,
    Demonstrations,
    _freeze,
    _make_times,
    _split_demos,
    check_length_unit,
    demo_indices,
    finite_differences,
    median_period,
)
from .exceptions import DataError
from .math import quaternion as quat

__all__ = ["PoseDemonstrations", "UNIT_TOL"]

#: Quaternions whose norm differs from 1 by more than this are normalized with a warning
#: (smaller deviations, e.g. from rounding in text files, are normalized silently).
UNIT_TOL = 1e-4


@dataclass(frozen=True, eq=False)
class PoseDemonstrations:
    """M demonstrated pose trajectories (position + orientation) reaching one attractor pose.

    Build it with :meth:`from_arrays` or :meth:`from_poses`; the constructor expects already
    validated tuples.

    Attributes
    ----------
    positions : tuple of ndarray, each (T_m, 3)
    quaternions : tuple of ndarray, each (T_m, 4)
        Unit quaternions (w, x, y, z), sign-consistent.
    linear_velocities : tuple of ndarray, each (T_m, 3)
    angular_velocities : tuple of ndarray, each (T_m, 3)
        World frame, rad/s.
    times : tuple of ndarray, each (T_m,)
    attractor_position : ndarray (3,)
    attractor_quaternion : ndarray (4,)
    name : str
    notes : tuple of str
        What validation changed (normalized or sign-flipped quaternions).
    length_unit : {"mm", "cm", "m"} or None
        The unit of the positions, when known (as :attr:`Demonstrations.length_unit
        <stableds.demos.Demonstrations>`; handed on by :meth:`position_demos`).
    """

    positions: tuple[np.ndarray, ...]
    quaternions: tuple[np.ndarray, ...]
    linear_velocities: tuple[np.ndarray, ...]
    angular_velocities: tuple[np.ndarray, ...]
    times: tuple[np.ndarray, ...]
    attractor_position: np.ndarray
    attractor_quaternion: np.ndarray
    name: str = ""
    notes: tuple[str, ...] = ()
    length_unit: str | None = None

    @classmethod
    def from_arrays(
        cls,
        positions: Sequence[Any] | np.ndarray,
        quaternions: Sequence[Any] | np.ndarray,
        linear_velocities: Sequence[Any] | np.ndarray | None = None,
        angular_velocities: Sequence[Any] | np.ndarray | None = None,
        times: Sequence[Any] | np.ndarray | None = None,
        *,
        dt: float | None = None,
        attractor: Any = None,
        velocity_method: str = "forward",
        angular_frame: str = "world",
        name: str = "",
        length_unit: str | None = None,
    ) -> PoseDemonstrations:
        """Validate raw arrays and build pose demonstrations.

        Parameters
        ----------
        positions : sequence of array-like (T_m, 3), or array (M, T, 3) or (T, 3)
        quaternions : same layout with 4 columns (w, x, y, z)
            Non-unit quaternions are normalized (with a ``UserWarning`` when the norm is off
            by more than :data:`UNIT_TOL`); signs are made consistent (see module notes).
        linear_velocities : same layout as ``positions``, optional
            Default: :func:`stableds.demos.finite_differences` of the positions.
        angular_velocities : same layout as ``positions``, optional
            Default: :func:`stableds.math.quaternion.angular_velocity` of the quaternions
            (world frame, same ``velocity_method``).
        times : sequence of array-like (T_m,), optional
            Strictly increasing; default ``arange(T_m) * dt``.
        dt : float, optional
            Sampling period when ``times`` is not given (default 1.0).
        attractor : array-like (7,), optional
            Attractor pose ``(x, y, z, qw, qx, qy, qz)``. Default: the mean of the last
            positions and the average rotation (:func:`~stableds.math.quaternion.mean`) of
            the last quaternions.
        velocity_method : {"forward", "central"}
        angular_frame : {"world", "body"}
            Frame of the given ``angular_velocities``; body-frame values are rotated to the
            world frame, ``ω = R(q) ω_b``.
        name : str
        length_unit : {"mm", "cm", "m"}, optional
            The unit of the positions (None: not known).

        Raises
        ------
        DataError
            Empty input, NaN/inf, a position array without 3 columns or a quaternion array
            without 4, different numbers of demos or samples between positions, quaternions
            and velocities, a demo with fewer than 3 samples, a zero quaternion, a bad attractor
            or times that do not increase.
        """
        check_option(velocity_method, "velocity_method", VELOCITY_METHODS)
        check_option(angular_frame, "angular_frame", quat.FRAMES)
        unit = check_length_unit(length_unit)
        pos = _columns(_split_demos(positions, "positions"), "positions", 3, "x, y, z")
        quats = _matching(quaternions, "quaternions", pos, 4, "w, x, y, z")
        for m, p in enumerate(pos):
            if len(p) < MIN_SAMPLES:
                raise DataError(
                    f"positions: demonstration {m} has {len(p)} sample(s); each needs at least "
                    f"{MIN_SAMPLES}. Remove it or record a longer demonstration."
                )
        notes: list[str] = []
        quats = [_unit(q, m, notes) for m, q in enumerate(quats)]
        tim = _make_times(pos, times, dt)
        goal_p, goal_q = _attractor(attractor, pos, quats)
        quats = [_hemisphere(q, goal_q, m, notes) for m, q in enumerate(quats)]
        if linear_velocities is None:
            lin = [finite_differences(p, t, method=velocity_method)
                   for p, t in zip(pos, tim, strict=True)]
        else:
            lin = _matching(linear_velocities, "linear_velocities", pos, 3, "vx, vy, vz")
        if angular_velocities is None:
            ang = [quat.angular_velocity(q, t, method=velocity_method)
                   for q, t in zip(quats, tim, strict=True)]
        else:
            ang = _matching(angular_velocities, "angular_velocities", pos, 3, "wx, wy, wz")
            if angular_frame == "body":
                ang = [quat.rotate(q, w) for q, w in zip(quats, ang, strict=True)]
        return cls(
            positions=tuple(_freeze(p) for p in pos),
            quaternions=tuple(_freeze(q) for q in quats),
            linear_velocities=tuple(_freeze(v) for v in lin),
            angular_velocities=tuple(_freeze(w) for w in ang),
            times=tuple(_freeze(t) for t in tim),
            attractor_position=_freeze(goal_p),
            attractor_quaternion=_freeze(goal_q),
            name=name,
            notes=tuple(notes),
            length_unit=unit,
        )

    @classmethod
    def from_poses(cls, poses: Sequence[Any] | np.ndarray, times: Any = None, *,
                   dt: float | None = None, attractor: Any = None,
                   velocity_method: str = "forward",
                   name: str = "", length_unit: str | None = None) -> PoseDemonstrations:
        """Build from 7-column pose arrays ``(x, y, z, qw, qx, qy, qz)``.

        Parameters
        ----------
        poses : sequence of array-like (T_m, 7), or array (M, T, 7) or (T, 7)
        times, dt, attractor, velocity_method, name, length_unit
            As in :meth:`from_arrays`.

        Raises
        ------
        DataError
            A pose array without 7 columns, or any error of :meth:`from_arrays`.
        """
        arrays = _columns(_split_demos(poses, "poses"), "poses", 7, "x, y, z, qw, qx, qy, qz")
        return cls.from_arrays([a[:, :3] for a in arrays], [a[:, 3:] for a in arrays],
                               times=times, dt=dt, attractor=attractor,
                               velocity_method=velocity_method, name=name,
                               length_unit=length_unit)

    # -- views -------------------------------------------------------------------------------
    @property
    def n_demos(self) -> int:
        """Number of demonstrations M."""
        return len(self.positions)

    @property
    def n_samples(self) -> int:
        """Total number of samples."""
        return int(sum(len(p) for p in self.positions))

    @property
    def attractor(self) -> np.ndarray:
        """Attractor pose (7,): position then quaternion."""
        return np.concatenate([self.attractor_position, self.attractor_quaternion])

    @property
    def poses(self) -> tuple[np.ndarray, ...]:
        """Per demo (T_m, 7) arrays ``(x, y, z, qw, qx, qy, qz)``."""
        pairs = zip(self.positions, self.quaternions, strict=True)
        return tuple(np.hstack([p, q]) for p, q in pairs)

    @property
    def X(self) -> np.ndarray:
        """All poses stacked, (n_samples, 7)."""
        return np.concatenate(self.poses, axis=0)

    @property
    def twists(self) -> np.ndarray:
        """All velocities stacked, (n_samples, 6): linear then angular (world frame)."""
        return np.hstack([np.concatenate(self.linear_velocities),
                          np.concatenate(self.angular_velocities)])

    @property
    def starts(self) -> np.ndarray:
        """First pose of every demonstration, (M, 7)."""
        return np.array([p[0] for p in self.poses])

    @property
    def dt(self) -> float:
        """Median sampling period."""
        return median_period(self.times)

    def position_demos(self) -> Demonstrations:
        """The positions and linear velocities as :class:`~stableds.demos.Demonstrations`."""
        return Demonstrations.from_arrays(list(self.positions), list(self.linear_velocities),
                                          list(self.times), attractor=self.attractor_position,
                                          name=self.name, length_unit=self.length_unit)

    def subset(self, indices: Sequence[int]) -> PoseDemonstrations:
        """The demonstrations at ``indices`` (same attractor)."""
        idx = demo_indices(indices, self.n_demos)
        pick = lambda seq: tuple(seq[i] for i in idx)  # noqa: E731
        return replace(self, positions=pick(self.positions), quaternions=pick(self.quaternions),
                       linear_velocities=pick(self.linear_velocities),
                       angular_velocities=pick(self.angular_velocities), times=pick(self.times))

    def __len__(self) -> int:
        return self.n_demos

    def __repr__(self) -> str:
        lengths = [len(p) for p in self.positions]
        return (f"PoseDemonstrations(name={self.name!r}, n_demos={self.n_demos}, "
                f"lengths={lengths}, attractor={np.round(self.attractor, 4).tolist()})")


def _columns(arrays: list[np.ndarray], name: str, n_cols: int, labels: str
             ) -> list[np.ndarray]:
    for m, a in enumerate(arrays):
        if a.shape[1] != n_cols:
            raise DataError(
                f"{name}: demonstration {m} has shape {a.shape}; expected {n_cols} columns "
                f"({labels})."
            )
    return arrays


def _matching(value: Any, name: str, pos: list[np.ndarray], n_cols: int, labels: str
              ) -> list[np.ndarray]:
    """Split ``value`` into demos and check they pair one-to-one with the positions."""
    arrays = _split_demos(value, name)
    if len(arrays) != len(pos):
        raise DataError(
            f"{name}: got {len(arrays)} demonstration(s) but positions has {len(pos)}; pass "
            "one array per demonstration."
        )
    _columns(arrays, name, n_cols, labels)
    for m, (a, p) in enumerate(zip(arrays, pos, strict=True)):
        if len(a) != len(p):
            raise DataError(
                f"{name}: demonstration {m} has {len(a)} sample(s) but its positions have "
                f"{len(p)}; positions and orientations must be sampled at the same times."
            )
    return arrays


def _unit(q: np.ndarray, m: int, notes: list[str]) -> np.ndarray:
    name = f"quaternions[{m}]"
    unit = quat.normalize(q, name=name)
    dev = np.abs(np.linalg.norm(q, axis=1) - 1.0)
    if np.any(dev > UNIT_TOL):
        msg = (f"{name}: {int(np.count_nonzero(dev > UNIT_TOL))} non-unit quaternion(s) "
               f"(largest |‖q‖ − 1| = {float(dev.max()):.3g}) were normalized.")
        warnings.warn(msg, UserWarning, stacklevel=3)
        notes.append(msg)
    continuous = quat.make_continuous(unit)
    flipped = int(np.count_nonzero(np.any(continuous != unit, axis=1)))
    if flipped:
        notes.append(
            f"{name}: the sign of {flipped} sample(s) was flipped so that consecutive "
            "quaternions have positive dot products (q and −q are the same rotation)."
        )
    return continuous


def _attractor(attractor: Any, pos: list[np.ndarray], quats: list[np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray]:
    if attractor is None:
        return np.mean([p[-1] for p in pos], axis=0), quat.mean(np.array([q[-1] for q in quats]))
    arr = as_float_array(attractor, "attractor", ndim=1)
    if arr.shape != (7,):
        raise DataError(
            f"attractor must be a pose (x, y, z, qw, qx, qy, qz) of shape (7,); got {arr.shape}."
        )
    return arr[:3], quat.normalize(arr[3:], on_non_unit="warn", tol=UNIT_TOL,
                                   name="attractor quaternion")


def _hemisphere(q: np.ndarray, goal_q: np.ndarray, m: int, notes: list[str]) -> np.ndarray:
    if float(q[-1] @ goal_q) < 0:
        notes.append(
            f"quaternions[{m}]: the whole demonstration was negated so that it ends in the "
            "hemisphere of the attractor quaternion."
        )
        return -q
    return q
