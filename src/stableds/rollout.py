"""Integrate a learned dynamical system ẋ = f(x) from one or many starts, with perturbations.

:func:`rollout` integrates every start of a batch at once: each stage of the integrator makes
one ``predict`` call on the ``(n_active, d)`` block of starts still running, and a start that
has finished (converged, diverged, stalled) is frozen and dropped from the block.

State-space protocol
--------------------
The integrator never adds a velocity to a state itself; it goes through a *state space*
object, so that models whose states live on a manifold (unit quaternions, poses) plug in
without any change to this module. A model may define a method ``state_space()`` returning an
object with

``retract(X, V, dt) -> X_new``
    One Euler step on the space: from states ``X (n, d)`` along tangent velocities
    ``V (n, m)`` for a time ``dt`` (a float). Euclidean space: ``X + dt * V``.
``distance(X, Y) -> (n,)``
    Distance of each state to ``Y``: one state ``(d,)`` (the target) or one per row
    ``(n, d)``; used for convergence, divergence and stalls.
``translate(X, delta) -> X_shifted`` (optional)
    Moves states by a displacement ``delta`` (what :class:`MovingTarget` moves the target
    by). Only spaces that define it support :class:`MovingTarget`.

Without ``state_space`` the model is Euclidean (:class:`EuclideanSpace`). The target is
``model.attractor_`` unless the ``attractor`` argument of :func:`rollout` is given. Runge-Kutta
stages are combined in the tangent space at the current state and mapped by ``retract``
(stage ``k2`` is evaluated at ``retract(X, k1, h/2)``, and so on); this is the exact classical
scheme in Euclidean space, while on a curved space the order may drop (no dexp correction).

Statuses and rules
------------------
Let ``L`` be the distance scale: the largest initial distance of a start to the target, or the
largest perturbation displacement if that is larger (1.0 if both are zero); let ``M`` be the
model's own extent around its target when it is a Gaussian mixture (``max_k ‖μ_k − x*‖ +
2 max_k √λ_max(Σ_k)``, the scale of the data it was fitted on; ``M = L`` for other models),
and let ``H = max_steps * dt`` be the time horizon.

* tolerance: ``tol=None`` means the state space's own ``tol`` when it has one (a pose space
  sets it so that "distance <= tol" means position and orientation both within tolerance),
  else ``1e-3 * min(L, M)``: 0.1 % of the motion's extent, never looser than 0.1 % of the
  target's (the data's) scale, so a start 1e7 away is not "converged" 1e4 from the target
  (for LASA, in mm with starts 50-200 mm away, about 0.05-0.2 mm).
* :attr:`RolloutStatus.CONVERGED`: distance to the (possibly moved) target ``<= tol``.
* :attr:`RolloutStatus.DIVERGED`: a non-finite state or velocity, or a distance to the target
  above ``1e3 * max(L, M)``.
* :attr:`RolloutStatus.STALLED`: the start is (practically) at rest away from the target: for a
  sustained window ``w = 0.05 * H`` it stays within a ball of radius ``1e-3 * dist * w / H``
  (``dist``: its distance to the target when the ball was placed), i.e. its mean speed over
  the window is below ``1e-3 * dist / H``. At that speed it would cover less than 0.1 % of its
  remaining distance over the whole horizon, so a motion that keeps approaching the target at
  any pace that matters within the horizon - exponentially, or algebraically like
  ẋ = −‖x‖²x - is never labelled stalled, while spurious attractors (common for GMR) are,
  long before the horizon. Using a ball rather than the instantaneous speed makes the rule
  immune to the small jitter of an adaptive integrator around an equilibrium. The test runs
  every ``w / 20``.
* :attr:`RolloutStatus.MAX_STEPS`: still running at the horizon ``H`` or after ``max_steps``
  steps.

Convergence and stalls are only judged once every perturbation is over, so a start that
reaches the target before a push is pushed and must recover; divergence is judged throughout.
Non-convergence is reported in the result's ``status``, never by a warning.

Numerical range
---------------
Starts are refused (:class:`~stableds.exceptions.DataError`) beyond
``|x_i| <= MAX_STATE_MAGNITUDE = 1e100``: the models' quadratic forms (squared Mahalanobis
distances, Lyapunov values xᵀPx) overflow float64 near |x| ≈ 1e154, and the margin leaves room
for inverse covariances and matrix norms. Stability certificates hold on this range only.

Step range
----------
For a Euclidean model the Jacobian J of f at the target (central differences) gives the
linearization's rates λ. With a fixed-step method, ``dt`` beyond the largest step for which
``|R(λ dt)| <= 1`` for every decaying mode (:func:`max_stable_step`; RK4: ``|λ| dt <= 2.785``
on the negative real axis, Euler: 2) raises a :class:`~stableds.exceptions.StepSizeWarning`:
a "diverged" result then comes from the integrator, not the model. A horizon so short that
even the fastest mode moves less than 0.1 % (``H max|λ| < 1e-3``) while no start moves 0.1 %
of its distance at its initial speed also warns, and stalls are then not judged (those starts
end as ``max_steps``).

Memory
------
Every start's states are recorded at every step unless that exceeds ``max_samples`` steps or
``RECORD_BUDGET`` floats (2**24, ~134 MB): the records are then decimated by two (repeatedly),
keeping the first state, the states around perturbations and every start's final state.

Integrators
-----------
Every method is one explicit Runge-Kutta scheme given by its Butcher tableau (:data:`EULER`,
:data:`RK4`, :data:`DORMAND_PRINCE`) and stepped by :func:`explicit_rk_stages`, the stepper the
robot arms' plant uses too.

Time-based perturbations are never skipped by large steps: every step is clipped so that it
ends exactly on the next event time (push, window start or end, horizon), after which the
regular grid resumes from that time.
"""

from __future__ import annotations

import enum
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ._validation import (
    as_float_array,
    as_points,
    check_is_fitted,
    check_option,
    check_positive_float,
    check_positive_int,
)
from .ds.base import DynamicalSystem
from .exceptions import ConvergenceWarning, DataError, StepSizeWarning

__all__ = [
    "StateSpace",
    "EuclideanSpace",
    "RolloutStatus",
    "Push",
    "Force",
    "Hold",
    "MovingTarget",
    "Wrench",
    "RolloutEvent",
    "Trajectory",
    "RolloutResult",
    "rollout",
    "METHODS",
    "ButcherTableau",
    "EULER",
    "RK4",
    "DORMAND_PRINCE",
    "explicit_rk_step",
    "explicit_rk_stages",
    "stability_function",
    "max_stable_step",
]

METHODS = ("euler", "rk4", "adaptive")

TOL_FRACTION = 1e-3          # default tol = TOL_FRACTION * L
DIVERGENCE_FACTOR = 1e3      # diverged beyond DIVERGENCE_FACTOR * L
STALL_SPEED_FRACTION = 1e-3  # stalled: speed < STALL_SPEED_FRACTION * dist / H ...
STALL_WINDOW_FRACTION = 0.05  # ... for a window of STALL_WINDOW_FRACTION * H
ADAPTIVE_TOL = 1e-6          # adaptive: local error per step <= ADAPTIVE_TOL * L
#: Largest |coordinate| of a start: beyond it the models' quadratic forms (squared
#: Mahalanobis distances, Lyapunov values xᵀPx) overflow float64 (|x|² > 1e308 near 1e154).
MAX_STATE_MAGNITUDE = 1e100
#: Default bound on the stored samples of a rollout, in floats (about 134 MB).
RECORD_BUDGET = 2 ** 24


# -- explicit Runge-Kutta ------------------------------------------------------------------------
@dataclass(frozen=True)
class ButcherTableau:
    """Coefficients of an explicit Runge-Kutta method (Butcher, 2008, *Numerical Methods for
    Ordinary Differential Equations*, ch. 3).

    Attributes
    ----------
    name : str
    c : tuple of float (s,)
        Stage times as fractions of the step; ``c[0] = 0``.
    a : tuple of tuples
        ``a[i]`` holds the ``i`` weights of stages ``0..i-1`` in stage ``i`` (strictly lower
        triangular, ``a[0] = ()``).
    b : tuple of float (s,)
        Weights of the stages in the step.
    error : tuple of float (s,), optional
        Weights of the embedded error estimate ``h Σ error_i k_i`` (adaptive methods).
    order : int
        Order of accuracy of ``b``.
    """

    name: str
    c: tuple[float, ...]
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    order: int
    error: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        s = len(self.c)
        if len(self.a) != s or len(self.b) != s or any(len(r) != i for i, r in enumerate(self.a)):
            raise ValueError(f"tableau {self.name!r}: c, a and b must describe {s} stages "
                             "(a strictly lower triangular).")

    @property
    def n_stages(self) -> int:
        return len(self.c)


EULER = ButcherTableau("euler", c=(0.0,), a=((),), b=(1.0,), order=1)
RK4 = ButcherTableau(
    "rk4", c=(0.0, 0.5, 0.5, 1.0), a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    b=(1 / 6, 1 / 3, 1 / 3, 1 / 6), order=4)
#: Dormand & Prince (1980), "A family of embedded Runge-Kutta formulae"; 5th-order weights
#: (first same as last: the last stage is f at the new state) with a 4th-order error estimate.
DORMAND_PRINCE = ButcherTableau(
    "dopri5", c=(0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0),
    a=((), (1 / 5,), (3 / 40, 9 / 40), (44 / 45, -56 / 15, 32 / 9),
       (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
       (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
       (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)),
    b=(35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0), order=5,
    error=(71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40))
TABLEAUS = {"euler": EULER, "rk4": RK4, "adaptive": DORMAND_PRINCE}


def _euclidean_retract(x: np.ndarray, v: np.ndarray, h: float) -> np.ndarray:
    return x + h * v


def explicit_rk_stages(f: Callable[[np.ndarray, float], np.ndarray], x: np.ndarray, dt: float,
                       tableau: ButcherTableau, *, t: float = 0.0, k1: np.ndarray | None = None,
                       retract: Callable | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """One explicit Runge-Kutta step and its stage velocities.

    Parameters
    ----------
    f : callable (x, t) -> velocity
        The field; ``x`` and the velocity keep the shapes of the ``x`` given (any array,
        e.g. (n, d) for a batch).
    x : ndarray
        State at time ``t``.
    dt : float
        Step.
    tableau : ButcherTableau
    t : float
        Time at ``x`` (stage ``i`` is evaluated at ``t + c_i dt``).
    k1 : ndarray, optional
        ``f(x, t)`` when the caller already has it.
    retract : callable (x, v, h) -> x, optional
        How a state moves along a velocity (``x + h v`` by default; a manifold's retraction,
        see :class:`StateSpace`). Stage increments are combined in the tangent space at ``x``.

    Returns
    -------
    x_new : ndarray
    stages : list of ndarray
        The ``s`` stage velocities ``k_i``.
    """
    retract = _euclidean_retract if retract is None else retract
    ks = [f(x, t) if k1 is None else k1]
    for i in range(1, tableau.n_stages):
        incr = sum(a * k for a, k in zip(tableau.a[i], ks, strict=True) if a != 0.0)
        ks.append(f(retract(x, incr, dt), t + tableau.c[i] * dt))
    incr = sum(b * k for b, k in zip(tableau.b, ks, strict=True) if b != 0.0)
    return retract(x, incr, dt), ks


def explicit_rk_step(f: Callable[[np.ndarray, float], np.ndarray], x: np.ndarray, dt: float,
                     tableau: ButcherTableau = RK4, *, t: float = 0.0,
                     k1: np.ndarray | None = None, retract: Callable | None = None
                     ) -> np.ndarray:
    """The state after one explicit Runge-Kutta step (:func:`explicit_rk_stages`)."""
    return explicit_rk_stages(f, x, dt, tableau, t=t, k1=k1, retract=retract)[0]


def stability_function(tableau: ButcherTableau, z: Any) -> np.ndarray:
    """R(z) = 1 + z bᵀ(I − zA)⁻¹𝟙: one step of the method on ẋ = λx multiplies x by R(λ dt).

    The step is stable for that mode when ``|R(λ dt)| <= 1`` (Hairer & Wanner, 1996, *Solving
    Ordinary Differential Equations II*, sec. IV.2). For RK4 on the negative real axis this
    holds for ``λ dt >= −2.785``; for Euler for ``λ dt >= −2``.
    """
    s = tableau.n_stages
    A = np.zeros((s, s))
    for i, row in enumerate(tableau.a):
        A[i, :i] = row
    b = np.asarray(tableau.b)
    zs = np.atleast_1d(np.asarray(z, dtype=complex)).ravel()
    # One batched solve for every z (a loop of small solves dominated rollouts in high d).
    u = np.linalg.solve(np.eye(s) - zs[:, None, None] * A, np.ones((len(zs), s, 1)))[..., 0]
    out = 1.0 + zs * (u @ b)
    return out.reshape(np.shape(z)) if np.ndim(z) else out[0]


def max_stable_step(tableau: ButcherTableau, eigenvalues: Any) -> float:
    """Largest dt with ``|R(λ dt)| <= 1`` on ``[0, dt]`` for every eigenvalue with Re λ < 0.

    Eigenvalues with Re λ >= 0 (modes that do not decay) are ignored; ``inf`` if none decays.
    """
    lams = np.asarray(eigenvalues, dtype=complex).ravel()
    best = np.inf
    for lam in lams[lams.real < 0]:
        r = abs(lam)
        grid = np.linspace(0.0, 8.0 / r, 801)[1:]
        mags = np.abs(stability_function(tableau, lam * grid))
        bad = np.nonzero(mags > 1.0 + 1e-12)[0]
        if bad.size == 0:
            continue
        lo = grid[bad[0] - 1] if bad[0] > 0 else 0.0
        hi = grid[bad[0]]
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            if abs(stability_function(tableau, lam * mid)) > 1.0 + 1e-12:
                hi = mid
            else:
                lo = mid
        best = min(best, lo)
    return float(best)


# -- state spaces --------------------------------------------------------------------------------
@runtime_checkable
class StateSpace(Protocol):
    """What :func:`rollout` needs from a state space (see the module docstring)."""

    def retract(self, X: np.ndarray, V: np.ndarray, dt: float) -> np.ndarray:
        """States reached from ``X (n, d)`` along ``V (n, m)`` after time ``dt``."""
        ...

    def distance(self, X: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Distances ``(n,)`` of ``X (n, d)`` to ``target`` (d,) or row-wise (n, d)."""
        ...


class EuclideanSpace:
    """Flat space R^d: ``retract(X, V, dt) = X + dt V``, Euclidean distance and translation."""

    def retract(self, X: np.ndarray, V: np.ndarray, dt: float) -> np.ndarray:
        return X + dt * V

    def distance(self, X: np.ndarray, target: np.ndarray) -> np.ndarray:
        diff = X - target
        return np.sqrt(np.einsum("nd,nd->n", diff, diff))

    def translate(self, X: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return X + delta

    def __repr__(self) -> str:
        return "EuclideanSpace()"


# -- outcomes ------------------------------------------------------------------------------------
class RolloutStatus(enum.Enum):
    """How the integration of one start ended (rules in the module docstring)."""

    CONVERGED = "converged"
    MAX_STEPS = "max_steps"
    DIVERGED = "diverged"
    STALLED = "stalled"


_CODES = (RolloutStatus.CONVERGED, RolloutStatus.MAX_STEPS, RolloutStatus.DIVERGED,
          RolloutStatus.STALLED)
_CONV, _MAXS, _DIV, _STALL = range(4)


# -- perturbations -------------------------------------------------------------------------------
def _check_time(value: Any, name: str, *, positive: bool = False) -> float:
    return check_positive_float(value, name, allow_zero=not positive)


def _frozen_vector(value: Any, name: str) -> np.ndarray:
    arr = np.array(as_float_array(value, name, ndim=1), dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Push:
    """Spatial perturbation: at ``time`` the state jumps by the tangent vector ``offset``.

    The jump is ``retract(x, offset, 1.0)`` (``x + offset`` in Euclidean space). The
    trajectory records the state just before and just after the jump at the same time.
    """

    time: float
    offset: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", _check_time(self.time, "Push.time"))
        object.__setattr__(self, "offset", _frozen_vector(self.offset, "Push.offset"))

    @property
    def end(self) -> float:
        return self.time


@dataclass(frozen=True, eq=False)
class Force:
    """An extra velocity ``velocity`` added to f(x) on the window ``[start, start+duration)``."""

    start: float
    duration: float
    velocity: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _check_time(self.start, "Force.start"))
        object.__setattr__(self, "duration",
                           _check_time(self.duration, "Force.duration", positive=True))
        object.__setattr__(self, "velocity", _frozen_vector(self.velocity, "Force.velocity"))

    @property
    def end(self) -> float:
        return self.start + self.duration


@dataclass(frozen=True, eq=False)
class Hold:
    """Temporal perturbation: the state is held still on ``[start, start+duration)``.

    The recorded velocity is zero during the hold; the motion resumes from where it stopped.
    """

    start: float
    duration: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _check_time(self.start, "Hold.start"))
        object.__setattr__(self, "duration",
                           _check_time(self.duration, "Hold.duration", positive=True))

    @property
    def end(self) -> float:
        return self.start + self.duration


@dataclass(frozen=True, eq=False)
class MovingTarget:
    """The target moves by ``offset``: linearly over ``[start, start+duration]``, or jumps at
    ``start`` when ``duration`` is 0.

    The model is shifted, not refitted: with δ(t) the target's displacement so far the field
    becomes f(x − δ(t)) (``f(translate(x, −δ))``), whose equilibrium moves with the target.
    Convergence is judged against the moved target. Needs a space with ``translate``.
    """

    start: float
    duration: float
    offset: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _check_time(self.start, "MovingTarget.start"))
        object.__setattr__(self, "duration",
                           _check_time(self.duration, "MovingTarget.duration"))
        object.__setattr__(self, "offset", _frozen_vector(self.offset, "MovingTarget.offset"))

    @property
    def end(self) -> float:
        return self.start + self.duration


@dataclass(frozen=True, eq=False)
class Wrench:
    """A physical push on a robot arm: an external force (and moment) on its end effector on
    the window ``[start, start+duration)``, for :func:`stableds.sim.simulate_arm`.

    It enters the arm's dynamics as τ_ext = J(q)ᵀ F with the base-frame geometric Jacobian.
    A point rollout has no mass to push and refuses it (use :class:`Force` or :class:`Push`).

    Parameters
    ----------
    start : float
        Time (s) at which the push begins.
    duration : float
        Length (s) of the push, > 0.
    force : array-like (3,) or (6,)
        Force in N in the base frame, or (force N, moment N·m) for a pose-controlled arm.
    """

    start: float
    duration: float
    force: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _check_time(self.start, "Wrench.start"))
        object.__setattr__(self, "duration",
                           _check_time(self.duration, "Wrench.duration", positive=True))
        force = _frozen_vector(self.force, "Wrench.force")
        if force.shape not in ((3,), (6,)):
            raise DataError(
                f"Wrench.force must be a force (3,) in N or a wrench (6,) (N, N·m); got shape "
                f"{force.shape}.")
        object.__setattr__(self, "force", force)

    @property
    def end(self) -> float:
        return self.start + self.duration

    def active(self, t: float) -> bool:
        """Whether the push acts at time ``t`` (window [start, start + duration))."""
        return self.start <= t < self.end


#: What :func:`rollout` applies; the arms take :class:`Wrench`, :class:`Force` and :class:`Hold`.
PERTURBATIONS = (Push, Force, Hold, MovingTarget)
ALL_PERTURBATIONS = PERTURBATIONS + (Wrench,)


@dataclass(frozen=True)
class RolloutEvent:
    """A perturbation boundary reached during the integration.

    Attributes
    ----------
    time : float
    kind : str
        ``"push"``, ``"force_start"``, ``"force_end"``, ``"hold_start"``, ``"hold_end"``,
        ``"target_move_start"`` or ``"target_move_end"``.
    perturbation : Push, Force, Hold or MovingTarget
    """

    time: float
    kind: str
    perturbation: Any = field(compare=False)


# -- results -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trajectory:
    """One start's integrated motion: times (T,), positions (T, d), velocities (T, m)."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    status: RolloutStatus


@dataclass(frozen=True, eq=False)
class RolloutResult:
    """Trajectories of every start of a :func:`rollout` call.

    A single start ``(d,)`` still gives lists of length 1; use :meth:`single` (or ``result[0]``)
    to get its :class:`Trajectory`.

    Attributes
    ----------
    times : list of ndarray (T_i,)
        Non-decreasing; a :class:`Push` repeats its time (state before and after the jump).
    positions : list of ndarray (T_i, d)
    velocities : list of ndarray (T_i, m)
        The velocity actually applied at each recorded state (f, plus forces, zero on hold).
    status : tuple of RolloutStatus
    target : ndarray (d,)
        The target at the end of the integration (moved by any :class:`MovingTarget`).
    tol : float
        The convergence tolerance used.
    events : tuple of RolloutEvent
        Perturbation boundaries reached, in time order.
    method : str
    dt : float
    space : StateSpace
    """

    times: list[np.ndarray]
    positions: list[np.ndarray]
    velocities: list[np.ndarray]
    status: tuple[RolloutStatus, ...]
    target: np.ndarray
    tol: float
    events: tuple[RolloutEvent, ...] = ()
    method: str = "rk4"
    dt: float = 0.01
    space: Any = field(default_factory=EuclideanSpace, repr=False)

    @property
    def n_starts(self) -> int:
        """Number of starts n."""
        return len(self.positions)

    @property
    def converged(self) -> np.ndarray:
        """Boolean array (n,): which starts converged."""
        return np.array([s is RolloutStatus.CONVERGED for s in self.status], dtype=bool)

    @property
    def converged_fraction(self) -> float:
        """Fraction of starts that converged, in [0, 1]."""
        return float(np.mean(self.converged))

    @property
    def final_positions(self) -> np.ndarray:
        """Last recorded state of every start, shape (n, d)."""
        return np.array([p[-1] for p in self.positions])

    @property
    def final_distance(self) -> np.ndarray:
        """Distance of every final state to the final target, shape (n,)."""
        return np.asarray(self.space.distance(self.final_positions, self.target), dtype=float)

    def __getitem__(self, i: int) -> Trajectory:
        return Trajectory(self.times[i], self.positions[i], self.velocities[i], self.status[i])

    def __len__(self) -> int:
        return self.n_starts

    def single(self) -> Trajectory:
        """The only trajectory of a one-start rollout.

        Raises
        ------
        ValueError
            If the rollout has more than one start.
        """
        if self.n_starts != 1:
            raise ValueError(
                f"single() needs a rollout with one start; this one has {self.n_starts}. "
                "Index the result instead, e.g. result[0]."
            )
        return self[0]


# -- the schedule of perturbations ------------------------------------------------------------
class _Schedule:
    """Perturbations grouped by kind as arrays, so that per-step work is a few numpy calls."""

    def __init__(self, perts: Sequence[Any], space: Any, d: int, m: int) -> None:
        self.pushes = sorted((p for p in perts if isinstance(p, Push)), key=lambda p: p.time)
        forces = [p for p in perts if isinstance(p, Force)]
        holds = [p for p in perts if isinstance(p, Hold)]
        moves = [p for p in perts if isinstance(p, MovingTarget)]
        self.space = space
        for p in self.pushes:
            _check_dim(p.offset, m, "Push.offset", "tangent (velocity)")
        for p in forces:
            _check_dim(p.velocity, m, "Force.velocity", "tangent (velocity)")
        if moves and not callable(getattr(space, "translate", None)):
            raise ValueError(
                f"MovingTarget needs a state space with a translate(X, delta) method; "
                f"{type(space).__name__} has none. Remove the MovingTarget perturbations."
            )
        if moves and isinstance(space, EuclideanSpace):
            for p in moves:
                _check_dim(p.offset, d, "MovingTarget.offset", "state")
        self.f_start = np.array([p.start for p in forces])
        self.f_end = np.array([p.end for p in forces])
        self.f_vel = np.array([p.velocity for p in forces]).reshape(len(forces), m)
        self.h_start = np.array([p.start for p in holds])
        self.h_end = np.array([p.end for p in holds])
        self.moves = moves
        self.any_window = bool(forces or holds or moves)
        self.empty = not (self.any_window or self.pushes)
        self.quiet = max((p.end for p in perts), default=0.0)
        bounds = {p.time for p in self.pushes}
        kinds = []
        for p in forces:
            kinds += [(p.start, "force_start", p), (p.end, "force_end", p)]
        for p in holds:
            kinds += [(p.start, "hold_start", p), (p.end, "hold_end", p)]
        for p in moves:
            kinds += [(p.start, "target_move_start", p), (p.end, "target_move_end", p)]
        self.window_events = sorted(kinds, key=lambda e: e[0])
        bounds.update(e[0] for e in kinds)
        self.bounds = np.array(sorted(bounds))
        self._next_push = 0
        self._next_event = 0

    def next_boundary(self, t: float) -> float:
        i = int(np.searchsorted(self.bounds, t, side="right"))
        return float(self.bounds[i]) if i < len(self.bounds) else np.inf

    def held(self, t_step: float) -> bool:
        return bool(np.any((self.h_start <= t_step) & (t_step < self.h_end)))

    def force(self, t_step: float) -> np.ndarray | None:
        on = (self.f_start <= t_step) & (t_step < self.f_end)
        return on @ self.f_vel if on.any() else None

    def delta(self, t: float, t_step: float) -> np.ndarray | None:
        """Target displacement at stage time ``t`` of the step that starts at ``t_step``."""
        total = None
        for p in self.moves:
            if p.duration > 0:
                frac = min(max((t - p.start) / p.duration, 0.0), 1.0)
            else:
                frac = 1.0 if t_step >= p.start else 0.0
            if frac > 0:
                total = p.offset * frac if total is None else total + p.offset * frac
        return total

    def due_pushes(self, t: float) -> list[Push]:
        out = []
        while self._next_push < len(self.pushes) and self.pushes[self._next_push].time <= t:
            out.append(self.pushes[self._next_push])
            self._next_push += 1
        return out

    def due_window_events(self, t: float) -> list[RolloutEvent]:
        out = []
        while (self._next_event < len(self.window_events)
               and self.window_events[self._next_event][0] <= t):
            time, kind, p = self.window_events[self._next_event]
            out.append(RolloutEvent(float(time), kind, p))
            self._next_event += 1
        return out


def _check_dim(vec: np.ndarray, m: int, name: str, what: str) -> None:
    if vec.shape != (m,):
        raise ValueError(
            f"{name} must have shape ({m},) to match the model's {what} dimension; got "
            f"{vec.shape}."
        )


# -- the field with perturbations applied -------------------------------------------------------
def _velocity_function(model: Any) -> Callable[[np.ndarray], np.ndarray]:
    """``model.predict`` without its per-call validation when it is the base-class one."""
    if isinstance(model, DynamicalSystem):
        check_is_fitted(model, model._state_attributes)
        if type(model).predict is DynamicalSystem.predict:
            return model._predict
    return model.predict


class _Dynamics:
    """v(X, t) = f(translate(X, −δ(t))) + force(t), or 0 while held."""

    def __init__(self, f: Callable, schedule: _Schedule, space: Any, target: np.ndarray,
                 m: int) -> None:
        self.f = f
        self.m = m
        self.schedule = schedule
        self.space = space
        self.target0 = target

    def velocity(self, X: np.ndarray, t: float, t_step: float) -> np.ndarray:
        s = self.schedule
        if not s.any_window:
            return self.f(X)
        if s.held(t_step):
            return np.zeros((len(X), self.m))
        V = self._f_at(X, t, t_step)
        extra = s.force(t_step)
        return V if extra is None else V + extra

    def _f_at(self, X: np.ndarray, t: float, t_step: float) -> np.ndarray:
        delta = self.schedule.delta(t, t_step)
        if delta is None:
            return self.f(X)
        return self.f(self.space.translate(X, -delta))

    def target(self, t: float) -> np.ndarray:
        delta = self.schedule.delta(t, t)
        if delta is None:
            return self.target0
        return np.asarray(self.space.translate(self.target0[None, :], delta))[0]


# -- integrators ---------------------------------------------------------------------------------
def _rk_attempt(dyn: _Dynamics, X: np.ndarray, k1: np.ndarray, t: float, h: float,
                tableau: ButcherTableau) -> tuple[np.ndarray, list[np.ndarray]]:
    """One step of ``tableau`` on the perturbed field, stages combined by the space's retract."""
    return explicit_rk_stages(lambda Y, s: dyn.velocity(Y, s, t), X, h, tableau, t=t, k1=k1,
                              retract=dyn.space.retract)


def _dp_attempt(dyn: _Dynamics, X: np.ndarray, k1: np.ndarray, t: float, h: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """One Dormand-Prince step: the 5th-order state and the per-start error vector (n, m)."""
    X_new, ks = _rk_attempt(dyn, X, k1, t, h, DORMAND_PRINCE)
    err = h * sum(e * k for e, k in zip(DORMAND_PRINCE.error, ks, strict=True) if e != 0.0)
    return X_new, err


# -- the main loop -------------------------------------------------------------------------------
def rollout(model: Any, starts: Any, *, dt: float = 0.01, max_steps: int = 20000,
            tol: float | None = None, method: str = "rk4",
            perturbations: Sequence[Any] = (), attractor: Any = None,
            max_samples: int | None = None) -> RolloutResult:
    """Integrate ẋ = f(x) from one start or a batch of starts.

    Parameters
    ----------
    model : DynamicalSystem or object with ``predict(X (n, d)) -> (n, m)``
        Fitted model. Optional ``state_space()`` (module docstring); its target is
        ``model.attractor_`` unless ``attractor`` is given.
    starts : array-like (d,) or (n, d)
        One start or a batch. A single start still gives a result with lists of length 1.
    dt : float, default 0.01
        Step of "euler" and "rk4"; initial step of "adaptive". The horizon is
        ``H = max_steps * dt`` for every method.
    max_steps : int, default 20000
        Most (accepted) steps.
    tol : float, optional
        Convergence radius. Default ``1e-3 * L`` with ``L`` the largest initial distance to the
        target (or perturbation displacement, if larger).
    method : {"euler", "rk4", "adaptive"}, default "rk4"
        Fixed-step explicit Euler, fixed-step classical Runge-Kutta 4, or Dormand-Prince 5(4)
        with a step shared by the batch, controlled so that every start's local error is at
        most ``1e-6 * L`` per step.
    perturbations : sequence of Push, Force, Hold, MovingTarget
        Applied to every start; each must end before the horizon.
    attractor : array-like (d,), optional
        Target to judge convergence against (required if the model has no ``attractor_``).
    max_samples : int, optional
        Most recorded steps of the rollout. Memory is bounded in every case: when the records
        would exceed ``max_samples`` steps, or ``RECORD_BUDGET`` (2**24) stored floats in all
        (default), every other regular step is dropped and only every 2nd (4th, ...) step is
        recorded from then on. The first state, the states around perturbation events and
        every start's final state are always kept, so ``final_positions`` and ``status`` do
        not depend on it. A few starts over the default horizon are never decimated.

    Returns
    -------
    RolloutResult

    Warns
    -----
    StepSizeWarning
        ``dt`` outside the step range where the integrator is stable for the model's
        linearization at the target, or a horizon ``max_steps * dt`` shorter than the model's
        slowest time constant there (module docstring, "Step range").

    Raises
    ------
    DataError
        ``starts`` or ``attractor`` with NaN/inf values or a wrong shape, or a start with a
        coordinate beyond ``MAX_STATE_MAGNITUDE`` (1e100) in magnitude.
    ValueError
        Bad ``dt``, ``max_steps``, ``tol``, ``method`` or perturbation (wrong dimension, after
        the horizon, MovingTarget on a space without ``translate``).
    TypeError
        A model without ``predict``, or a perturbation of an unknown type.
    """
    check_option(method, "method", METHODS)
    dt = check_positive_float(dt, "dt")
    max_steps = check_positive_int(max_steps, "max_steps")
    if not callable(getattr(model, "predict", None)):
        raise TypeError(
            f"model must have a predict(X) method (a fitted DynamicalSystem); got "
            f"{type(model).__name__}."
        )
    f = _velocity_function(model)
    space_fn = getattr(model, "state_space", None)
    space = space_fn() if callable(space_fn) else EuclideanSpace()
    target = _target(model, attractor)
    X0, _ = as_points(starts, "starts", target.shape[0])
    _check_magnitude(X0)
    if max_samples is not None:
        max_samples = check_positive_int(max_samples, "max_samples")
    V0 = np.asarray(f(X0[:1]), dtype=float)
    perts = _check_perturbations(perturbations)
    schedule = _Schedule(perts, space, target.shape[0], V0.shape[1])
    horizon = max_steps * dt
    late = [p for p in perts if p.end > horizon]
    if late:
        raise ValueError(
            f"perturbation {late[0]!r} ends at t={late[0].end:g}, after the horizon "
            f"max_steps*dt={horizon:g}; raise max_steps or move the perturbation earlier."
        )
    scale = _distance_scale(space, X0, target, perts)
    model_scale = _model_scale(model, target) if isinstance(space, EuclideanSpace) else None
    if tol is None:
        conv_scale = scale if model_scale is None else min(scale, model_scale)
        tol = getattr(space, "tol", None) or TOL_FRACTION * conv_scale
    tol = check_positive_float(tol, "tol")
    judge_stalls = True
    if isinstance(space, EuclideanSpace):
        judge_stalls = _check_step(f, X0, target, model_scale or scale, dt, horizon, method)
    dyn = _Dynamics(f, schedule, space, target, V0.shape[1])
    loop = _Loop(dyn, X0, dt, max_steps, horizon, tol, scale, method,
                 max_samples=max_samples, judge_stalls=judge_stalls,
                 divergence_scale=max(scale, model_scale or 0.0))
    loop.run()
    return loop.result()


def _target(model: Any, attractor: Any) -> np.ndarray:
    if attractor is not None:
        target = as_float_array(attractor, "attractor", ndim=1)
        own = getattr(model, "attractor_", None)
        if own is not None and np.shape(own) != target.shape:
            raise ValueError(
                f"attractor must have shape {np.shape(own)} like the model's attractor_; got "
                f"{target.shape}."
            )
        return target
    if not hasattr(model, "attractor_"):
        raise ValueError(
            f"{type(model).__name__} has no attractor_; pass attractor=[...] to rollout, or fit "
            "the model first."
        )
    return as_float_array(model.attractor_, "model.attractor_", ndim=1)


def _check_perturbations(perturbations: Sequence[Any]) -> list[Any]:
    if isinstance(perturbations, ALL_PERTURBATIONS):
        perturbations = [perturbations]
    out = []
    for i, p in enumerate(perturbations):
        if isinstance(p, Wrench):
            raise TypeError(
                f"perturbations[{i}] is a Wrench, a force on a robot arm's end effector "
                "(stableds.sim.simulate_arm); a point rollout takes Force (an extra velocity) "
                "or Push (a jump of the state) instead.")
        if not isinstance(p, PERTURBATIONS):
            raise TypeError(
                f"perturbations[{i}] must be a Push, Force, Hold or MovingTarget; got "
                f"{type(p).__name__}."
            )
        out.append(p)
    return out


def _check_magnitude(X0: np.ndarray) -> None:
    big = np.max(np.abs(X0), axis=1) > MAX_STATE_MAGNITUDE
    if big.any():
        i = int(np.argmax(big))
        raise DataError(
            f"starts: start {i} has a coordinate of magnitude {np.max(np.abs(X0[i])):.3g}, beyond "
            f"the numerical range |x| <= {MAX_STATE_MAGNITUDE:g} in which the models' quadratic "
            "forms stay finite in float64; give starts in the data's units and range.")


def _model_scale(model: Any, target: np.ndarray) -> float | None:
    """Extent of a mixture model around its target: max_k ‖μ_k − x*‖ + 2 max_k √λ_max(Σ_k).

    None when the model has no Gaussian components (``means_``, ``covariances_``).
    """
    means = getattr(model, "means_", None)
    covs = getattr(model, "covariances_", None)
    d = target.shape[0]
    try:
        mu = np.asarray(means, dtype=float)[:, :d]
        cov = np.asarray(covs, dtype=float)[:, :d, :d]
    except (TypeError, IndexError, ValueError):
        return None
    if mu.ndim != 2 or mu.shape[1] != d or cov.shape != (len(mu), d, d) or len(mu) == 0:
        return None
    spread = np.sqrt(np.max(np.linalg.eigvalsh(0.5 * (cov + cov.transpose(0, 2, 1)))
                            .clip(min=0.0)))
    value = float(np.max(np.linalg.norm(mu - target, axis=1)) + 2.0 * spread)
    return value if np.isfinite(value) and value > 0 else None


def _jacobian_at(f: Callable, x: np.ndarray, scale: float) -> np.ndarray | None:
    """Central-difference Jacobian (m, d) of ``f`` at ``x`` (one batched call), or None."""
    d = x.shape[0]
    eps = 1e-6 * scale
    X = np.concatenate([x + eps * np.eye(d), x - eps * np.eye(d)])
    with np.errstate(all="ignore"):
        V = np.asarray(f(X), dtype=float)
    if V.shape[0] != 2 * d or V.shape[1] != d or not np.all(np.isfinite(V)):
        return None
    return ((V[:d] - V[d:]) / (2 * eps)).T


def _check_step(f: Callable, X0: np.ndarray, target: np.ndarray, scale: float, dt: float,
                horizon: float, method: str) -> bool:
    """Warn when ``dt`` is outside the useful range for the model's linearization at the
    target; return whether stalls can be judged (False when the horizon is too short)."""
    J = _jacobian_at(f, target, scale)
    if J is None:
        return True
    lams = np.linalg.eigvals(J)
    decaying = lams[lams.real < 0]
    if decaying.size == 0:
        return True
    if method != "adaptive":
        limit = max_stable_step(TABLEAUS[method], decaying)
        if dt > limit:
            rho = float(np.max(np.abs(decaying)))
            warnings.warn(
                f"dt={dt:g} is outside the stable step range of {method} for this model: its "
                f"linearization at the target has rates up to |λ|={rho:.3g} 1/s, stable only "
                f"for dt <= {limit:.3g}; a 'diverged' or oscillating result comes from the "
                "integrator, not the model. Use a smaller dt or method='adaptive'.",
                StepSizeWarning, stacklevel=3)
    fastest = float(np.max(np.abs(decaying)))
    if horizon * fastest >= STALL_SPEED_FRACTION:
        return True
    with np.errstate(all="ignore"):
        speed = np.linalg.norm(np.asarray(f(X0), dtype=float), axis=1)
    dist = np.linalg.norm(X0 - target, axis=1)
    if np.all(horizon * speed < STALL_SPEED_FRACTION * dist):
        warnings.warn(
            f"the horizon max_steps*dt={horizon:.3g} s is far shorter than the model's fastest "
            f"time constant at the target ({1.0 / fastest:.3g} s): no start can move more than "
            "0.1 % of its distance, so stalls are not judged (the starts end as max_steps). "
            "Use a larger dt or max_steps.", StepSizeWarning, stacklevel=3)
        return False
    return True


def _distance_scale(space: Any, X0: np.ndarray, target: np.ndarray, perts: list[Any]) -> float:
    scale = float(np.max(space.distance(X0, target)))
    for p in perts:
        vec = getattr(p, "offset", None)
        if vec is not None:
            scale = max(scale, float(np.linalg.norm(vec)))
    return scale if scale > 0 and np.isfinite(scale) else 1.0


class _Loop:
    """State of one integration: the active block, records and statuses."""

    def __init__(self, dyn: _Dynamics, X0: np.ndarray, dt: float, max_steps: int,
                 horizon: float, tol: float, scale: float, method: str, *,
                 max_samples: int | None = None, judge_stalls: bool = True,
                 divergence_scale: float | None = None) -> None:
        self.dyn = dyn
        self.space = dyn.space
        self.n = len(X0)
        self.X = np.array(X0, dtype=float)
        self.idx = np.arange(self.n)
        self.dt, self.max_steps, self.horizon = dt, max_steps, horizon
        self.tol, self.scale, self.method = tol, scale, method
        self.status = np.full(self.n, _MAXS)
        self.records: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self.rec_steps: list[int] = []  # step of each record; -1: always kept
        self.n_stored = 0               # floats held by the records
        self.stride = 1                 # regular steps recorded every `stride` steps
        self.max_samples = max_samples
        self.judge_stalls = judge_stalls
        self.events: list[RolloutEvent] = []
        self.t = 0.0
        self.h_next = dt
        self.div_limit = DIVERGENCE_FACTOR * (divergence_scale or scale)
        self.stall_window = STALL_WINDOW_FRACTION * horizon
        self.next_stall_check = 0.0
        self.anchor: np.ndarray | None = None
        self.anchor_t = self.anchor_r = np.empty(0)

    # -- loop ---------------------------------------------------------------------------------
    def run(self) -> None:
        dyn, sched = self.dyn, self.dyn.schedule
        tableau = None if self.method == "adaptive" else TABLEAUS[self.method]
        n_steps = 0
        while True:
            t = self.t
            if not sched.empty:
                self._apply_perturbations(t)
            n_events = len(self.events)
            V = dyn.velocity(self.X, t, t)
            off_stride = n_steps % self.stride != 0 and len(self.events) == n_events
            self._record(t, self.X, V, -1 if len(self.events) > n_events else n_steps)
            V = self._check(V, t)
            if self.idx.size == 0 or n_steps >= self.max_steps or t >= self.horizon:
                self.rec_steps[-1] = -1
                break
            h, t_new = self._step_size(t)
            if tableau is None:
                accepted = self._adaptive_step(V, t, h, t_new)
                if accepted is None:
                    break
                t_new = accepted
            else:
                self.X = _rk_attempt(dyn, self.X, V, t, h, tableau)[0]
            if off_stride:
                self._reduce_last_record()
            self.t = t_new
            n_steps += 1

    # -- bounded records ------------------------------------------------------------------------
    def _record(self, t: float, X: np.ndarray, V: np.ndarray, step: int) -> None:
        self.records.append((t, self.idx, X, V))
        self.rec_steps.append(step)
        self.n_stored += X.size + V.size
        over_count = self.max_samples is not None and len(self.records) > self.max_samples
        if over_count or self.n_stored > RECORD_BUDGET:
            self._thin()

    def _thin(self) -> None:
        """Drop every other regular record; record every 2nd regular step from now on."""
        self.stride *= 2
        keep = [i for i, k in enumerate(self.rec_steps) if k < 0 or k % self.stride == 0
                or i == len(self.rec_steps) - 1]
        self.records = [self.records[i] for i in keep]
        self.rec_steps = [self.rec_steps[i] for i in keep]
        self.n_stored = sum(r[2].size + r[3].size for r in self.records)

    def _reduce_last_record(self) -> None:
        """An off-stride record keeps only the rows of starts that finished at it."""
        t, idx, X, V = self.records[-1]
        self.n_stored -= X.size + V.size
        gone = ~np.isin(idx, self.idx)
        if not gone.any():
            self.records.pop()
            self.rec_steps.pop()
            return
        self.records[-1] = (t, idx[gone], X[gone], V[gone])
        self.rec_steps[-1] = -1
        self.n_stored += X[gone].size + V[gone].size

    def _step_size(self, t: float) -> tuple[float, float]:
        """Planned step and its end time, clipped to land on the next boundary or horizon."""
        h = self.h_next if self.method == "adaptive" else self.dt
        sched = self.dyn.schedule
        end = self.horizon if sched.empty else min(sched.next_boundary(t), self.horizon)
        if t + h >= end - 1e-6 * h:
            return end - t, end
        return h, t + h

    def _adaptive_step(self, k1: np.ndarray, t: float, h_max: float, t_end: float
                       ) -> float | None:
        """Take one accepted Dormand-Prince step of at most ``h_max``; return its end time."""
        atol = ADAPTIVE_TOL * self.scale
        h = h_max
        while True:
            X_new, err = _dp_attempt(self.dyn, self.X, k1, t, h)
            e = np.max(np.abs(err), axis=1) / atol
            bad = ~np.isfinite(e) | ~np.all(np.isfinite(X_new), axis=1)
            if bad.any():  # the step overflowed for these starts: they are diverging
                self._finish(bad, _DIV)
                if self.idx.size == 0:
                    return None
                k1, X_new, e = k1[~bad], X_new[~bad], e[~bad]
            e_max = float(np.max(e))
            factor = 5.0 if e_max == 0 else min(5.0, max(0.2, 0.9 * e_max ** -0.2))
            if e_max <= 1.0:
                self.X = X_new
                clipped = h == h_max and h_max < self.h_next
                self.h_next = max(self.h_next, h * factor) if clipped else h * factor
                return t_end if h == h_max else t + h
            h *= factor
            if h < 1e-12 * self.horizon:
                warnings.warn(
                    f"adaptive rollout: step size underflow at t={t:g} (local error cannot be "
                    "controlled); the remaining starts are reported as max_steps.",
                    ConvergenceWarning, stacklevel=4)
                return None

    def _apply_perturbations(self, t: float) -> None:
        sched = self.dyn.schedule
        for p in sched.due_pushes(t):
            V = self.dyn.velocity(self.X, t, t)
            self._record(t, self.X, V, -1)
            offset = np.broadcast_to(p.offset, (len(self.X), p.offset.shape[0]))
            self.X = np.asarray(self.space.retract(self.X, offset, 1.0), dtype=float)
            self.events.append(RolloutEvent(float(t), "push", p))
        self.events.extend(sched.due_window_events(t))

    # -- statuses -----------------------------------------------------------------------------
    def _check(self, V: np.ndarray, t: float) -> np.ndarray:
        """Retire finished starts; return the velocities of those still running."""
        dist = self.space.distance(self.X, self.dyn.target(t))
        speed2 = np.einsum("nm,nm->n", V, V)
        # NaN/inf in a state or velocity makes dist or speed2 non-finite: both tests fail.
        diverged = ~((dist <= self.div_limit) & (speed2 < np.inf))
        if t >= self.dyn.schedule.quiet:
            conv = dist <= self.tol
            stalled = (self._stalled(dist, t)
                       if self.judge_stalls and t >= self.next_stall_check else None)
            done = diverged | conv if stalled is None else diverged | conv | stalled
            if not done.any():
                return V
            self.status[self.idx[conv & ~diverged]] = _CONV
            if stalled is not None:
                self.status[self.idx[stalled & ~diverged & ~conv]] = _STALL
        else:
            done = diverged
            if not done.any():
                return V
        self.status[self.idx[diverged]] = _DIV
        keep = ~done
        self.X, V, self.idx = self.X[keep], V[keep], self.idx[keep]
        if self.anchor is not None:
            self.anchor, self.anchor_t = self.anchor[keep], self.anchor_t[keep]
            self.anchor_r = self.anchor_r[keep]
        return V

    def _stalled(self, dist: np.ndarray, t: float) -> np.ndarray:
        """True where a start has stayed in a ball of radius 1e-3 dist w / H for a window w.

        Staying in that ball for the window means a mean speed below 1e-3 dist / H; it is
        tested every w / 20 (checking every step would only add cost).
        """
        self.next_stall_check = t + self.stall_window / 20
        radius = STALL_SPEED_FRACTION * self.stall_window / self.horizon * dist
        if self.anchor is None:
            self.anchor, self.anchor_t, self.anchor_r = self.X, np.full(len(dist), t), radius
            return np.zeros(len(dist), dtype=bool)
        left = ~(self.space.distance(self.X, self.anchor) <= self.anchor_r)
        if left.any():
            self.anchor = np.where(left[:, None], self.X, self.anchor)
            self.anchor_t = np.where(left, t, self.anchor_t)
            self.anchor_r = np.where(left, radius, self.anchor_r)
        return t - self.anchor_t >= self.stall_window

    def _finish(self, mask: np.ndarray, code: int) -> None:
        self.status[self.idx[mask]] = code
        keep = ~mask
        self.X, self.idx = self.X[keep], self.idx[keep]
        if self.anchor is not None:
            self.anchor, self.anchor_t = self.anchor[keep], self.anchor_t[keep]
            self.anchor_r = self.anchor_r[keep]

    # -- output -------------------------------------------------------------------------------
    def result(self) -> RolloutResult:
        recs = self.records
        counts = np.array([len(r[1]) for r in recs])
        ids = np.concatenate([r[1] for r in recs])
        ts = np.repeat(np.array([r[0] for r in recs]), counts)
        Xs = np.concatenate([r[2] for r in recs], axis=0)
        Vs = np.concatenate([r[3] for r in recs], axis=0)
        order = np.argsort(ids, kind="stable")
        splits = np.cumsum(np.bincount(ids, minlength=self.n))[:-1]
        times = np.split(ts[order], splits)
        positions = np.split(Xs[order], splits)
        velocities = np.split(Vs[order], splits)
        return RolloutResult(
            times=times, positions=positions, velocities=velocities,
            status=tuple(_CODES[c] for c in self.status),
            target=np.array(self.dyn.target(self.t)), tol=float(self.tol),
            events=tuple(self.events), method=self.method, dt=self.dt, space=self.space,
        )
