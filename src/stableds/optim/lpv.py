"""Step 2 of LPV-DS: the linear systems {A_k} under QLF / P-QLF stability constraints.

With the scheduling weights γ_nk = γ_k(x_n) fixed (step 1) and b_k = −A_k x* (so that x* is
the equilibrium of every local system), the velocity error of the demonstrations is

    J(A) = Σ_n ‖ẋ_n − Σ_k γ_nk A_k e_n‖²,   e_n = x_n − x*,

a convex quadratic in the entries of A_1..A_K. Row i of every A_k only predicts coordinate i
of ẋ, so with the features ψ_n = [γ_n1 e_nᵀ, …, γ_nK e_nᵀ] (length K·d, the matrix Ψ (N, K·d))
and W = [A_1ᵀ; …; A_Kᵀ] (K·d, d):

    J(A) = ‖Ẋ − Ψ W‖²_F = ‖R W − C‖²_F + const,   RᵀR = ΨᵀΨ + λI,  C = R⁻ᵀ ΨᵀẊ,

with const = ‖Ẋ‖²_F − ‖C‖²_F (the ridge λ‖W‖²_F is part of the reduced objective). The SDPs
below are built on the (K·d, K·d) factor R only: no cvxpy expression grows with N.

Constraints (Figueroa & Billard 2018, "A Physically-Consistent Bayesian Non-Parametric Mixture
Model for Dynamical System Learning", CoRL; Billard, Mirrazavi & Figueroa 2022, "Learning for
Adaptive and Reactive Robot Control: A Dynamical Systems Approach", MIT Press):

* ``"qlf"``  (O1): A_kᵀ + A_k ⪯ −m I (P = I).
* ``"pqlf"`` (O3): P is estimated first from the data (:func:`estimate_lyapunov_matrix`), then
  A_kᵀP + P A_k ⪯ −m I with P fixed — one convex SDP.
* ``"pqlf-joint"`` (O2): P and A_k together (bilinear, non-convex), by alternating convex steps
  from the O3 solution (:func:`fit_lpv_joint`).

Units. Positions and velocities are divided by scalar scales s_x = rms‖e_n‖/√d and
s_v = rms‖ẋ_n‖/√d before solving; A is mapped back exactly by A = (s_v/s_x) Ã. A scalar scale
leaves P unchanged, so ε is given in the scaled units: the certified margin in the user's units is
``margin = ε · s_v / s_x`` (1/time), i.e. ε is relative to the data's characteristic rate.

Gain bound. Components fitted to few points (or to points that all lie on a line) leave
directions of A_k that the velocity error does not see; unconstrained, such a component can
extrapolate off the data far faster than any demonstration moved (measured in
benchmarks/README.md, "Mixtures (issue 16)"). With ``gain_bound`` = c the A-step adds the
convex constraint (an LMI, via cvxpy's σ_max)

    ‖A_k‖₂ ≤ c · v_max / r_max,   v_max = max_n ‖ẋ_n‖,  r_max = max_n ‖x_n − x*‖,

i.e. within the data's extent no local system predicts a speed above c times the fastest
demonstrated one (‖A_k e‖ ≤ ‖A_k‖₂ ‖e‖). It is imposed on the scaled matrices (the ratio is
the same in both units). The bound is raised, if needed, to m / λ_min(P) (scaled units), a
value at which A_k = −(m/2 + …)P⁻¹ is feasible, so the margin constraint always stays
feasible (reported as ``details["gain_bound_scaled"]``); the peer lpvDS stack bounds ‖A_k‖_F ≤ 5
in its SDP instead (a Frobenius bound in its own units). ``None`` leaves A_k unbounded.

Solver tolerance. The LMIs are imposed with the margin ε + slack (slack > solver tolerance);
the solution is then certified with numpy and, if it still violates A_kᵀP + PA_k ⪯ −margin·I,
repaired by :func:`repair_lmi` (an exact eigenvalue shift) and certified again.

cvxpy is imported lazily inside the functions so that importing stableds stays fast.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

from .._validation import as_float_array, check_option, check_positive_float
from ..exceptions import ConvergenceWarning, SolverError
from ..math.lyapunov import certify_linear_mixture
from ..math.spd import nearest_spd, symmetrize

__all__ = [
    "LPV_CONSTRAINTS",
    "MSEObjective",
    "LPVSolution",
    "lpv_features",
    "lpv_mse",
    "mse_reduction",
    "estimate_lyapunov_matrix",
    "data_gain_rate",
    "feasible_gain_bound",
    "fit_lpv_matrices",
    "fit_lpv_joint",
    "repair_lmi",
    "learn_lpv_parameters",
    "SdpCost",
    "estimate_sdp_cost",
]

LPV_CONSTRAINTS = ("qlf", "pqlf", "pqlf-joint")
SOLVERS = ("CLARABEL", "SCS")
_SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    "CLARABEL": {},
    "SCS": {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 50_000},
}
# The LMIs are imposed with margin ε + SLACK (scaled units): larger than Clarabel's (1e-8) and
# SCS's (1e-7 here) feasibility tolerances, so the returned matrices normally already certify.
SLACK = 1e-4
_DEFINITIVE = ("infeasible", "unbounded", "infeasible_inaccurate", "unbounded_inaccurate")


# ---------------------------------------------------------------------------- objective --
@dataclass(frozen=True)
class MSEObjective:
    """The velocity error J(A) reduced to small matrices: J = ‖R W − C‖²_F + const.

    Attributes
    ----------
    R : ndarray (K·d, K·d)
        Upper-triangular factor, RᵀR = ΨᵀΨ + λI.
    C : ndarray (K·d, d)
        R⁻ᵀ ΨᵀẊ.
    const : float
        ‖Ẋ‖²_F − ‖C‖²_F.
    n_samples : int
    reg : float
        The ridge λ actually added (absolute).
    vv : ndarray (d, d)
        ẊᵀẊ (used by the joint P-QLF step).
    """

    R: np.ndarray
    C: np.ndarray
    const: float
    n_samples: int
    reg: float
    vv: np.ndarray

    @property
    def n_components(self) -> int:
        return self.R.shape[0] // self.C.shape[1]

    @property
    def n_dims(self) -> int:
        return int(self.C.shape[1])

    def value(self, A: np.ndarray) -> float:
        """J(A) + λ‖A‖²_F for A of shape (K, d, d), from the small matrices only."""
        resid = self.R @ stack_rows(A) - self.C
        return float(np.sum(resid * resid) + self.const)


def stack_rows(A: np.ndarray) -> np.ndarray:
    """W = [A_1ᵀ; …; A_Kᵀ], shape (K·d, d), so that Ψ W predicts Ẋ."""
    A = np.asarray(A, dtype=float)
    return np.transpose(A, (0, 2, 1)).reshape(-1, A.shape[-1])


def unstack_rows(W: np.ndarray, d: int) -> np.ndarray:
    """Inverse of :func:`stack_rows`: (K·d, d) → (K, d, d)."""
    return np.transpose(np.asarray(W).reshape(-1, d, d), (0, 2, 1))


def lpv_features(E: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Ψ with rows ψ_n = [γ_n1 e_nᵀ, …, γ_nK e_nᵀ], shape (N, K·d)."""
    return (gamma[:, :, None] * E[:, None, :]).reshape(len(E), -1)


def lpv_mse(A: np.ndarray, E: np.ndarray, X_dot: np.ndarray, gamma: np.ndarray) -> float:
    """Σ_n ‖ẋ_n − Σ_k γ_nk A_k e_n‖², evaluated point by point (N-sized; for checks/reports)."""
    pred = np.einsum("nk,kij,nj->ni", gamma, np.asarray(A, dtype=float), E)
    return float(np.sum((X_dot - pred) ** 2))


def mse_reduction(E: np.ndarray, X_dot: np.ndarray, gamma: np.ndarray, *, reg: float = 1e-9
                  ) -> MSEObjective:
    """Reduce J(A) to the factor of its Gram matrix (see the module docstring).

    Parameters
    ----------
    E : ndarray (N, d)
        Positions relative to the attractor.
    X_dot : ndarray (N, d)
    gamma : ndarray (N, K)
        Scheduling weights.
    reg : float
        Ridge relative to the mean diagonal of ΨᵀΨ; it keeps R defined when a component has
        (almost) no weight on the data.
    """
    Psi = lpv_features(E, gamma)
    G = Psi.T @ Psi
    lam = reg * max(float(np.trace(G)) / len(G), np.finfo(float).tiny)
    G[np.diag_indices_from(G)] += lam
    L = np.linalg.cholesky(G)  # G = L Lᵀ, R = Lᵀ
    C = solve_triangular(L, Psi.T @ X_dot, lower=True)
    const = float(np.sum(X_dot * X_dot) - np.sum(C * C))
    return MSEObjective(R=np.ascontiguousarray(L.T), C=C, const=const, n_samples=len(E), reg=lam,
                        vv=X_dot.T @ X_dot)


# ------------------------------------------------------------------------------ solving --
def _solve(problem: Any, what: str) -> tuple[str, str]:
    """Solve with Clarabel, falling back to SCS; return (status, solver).

    Raises SolverError on a definitive status (infeasible / unbounded) or when every solver
    fails. ``optimal_inaccurate`` is returned to the caller, which must certify the result.
    """
    import cvxpy as cp

    tried = []
    for solver in SOLVERS:
        try:
            with warnings.catch_warnings():
                # cvxpy's own "Solution may be inaccurate" note: the status is returned and the
                # callers certify the result and warn in their own words.
                warnings.filterwarnings("ignore", message="Solution may be inaccurate",
                                        category=UserWarning)
                problem.solve(solver=solver, **_SOLVER_OPTIONS[solver])
        except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
            tried.append(f"{solver}: error ({exc})")
            continue
        status = str(problem.status)
        if status == cp.OPTIMAL:
            return status, solver
        if status in _DEFINITIVE:
            raise SolverError(f"{what}: the solver {solver} reports the problem {status}.",
                              status=status, solver=solver)
        if status == cp.OPTIMAL_INACCURATE:
            return status, solver
        tried.append(f"{solver}: status {status}")
    raise SolverError(f"{what}: no solver succeeded ({'; '.join(tried)}).",
                      status="solver_error", solver=",".join(SOLVERS))


def _check_values(values: list[Any], what: str, status: str, solver: str) -> None:
    for v in values:
        if v is None or not np.all(np.isfinite(v)):
            raise SolverError(f"{what}: {solver} returned status {status} without a finite "
                              "solution.", status=status, solver=solver)


@dataclass(frozen=True)
class _Solve:
    status: str
    solver: str


def estimate_lyapunov_matrix(E: Any, X_dot: Any, *, min_eig: float = 0.1,
                             descent_weight: float = 0.1, max_points: int = 2000
                             ) -> np.ndarray:
    """Estimate P = Pᵀ ≻ 0 of V(x) = eᵀPe under which the demonstrations descend (O3, step 1).

    With c_n(P) = e_nᵀ P ẋ_n / (‖e_n‖‖ẋ_n‖) (the cosine of the demonstrated velocity with
    −∇V in the P-metric, up to sign; c_n < 0 means V decreases along the demo at x_n), solve
    the convex problem

        minimize  (1/N) Σ_n max(0, c_n(P)) + β (1/N) Σ_n c_n(P)
        s.t.      P ⪰ δ I,  trace(P) = d.

    The hinge counts (softly) the demonstration points that climb V; the small linear term
    (β = ``descent_weight``) rewards descent where every point already descends and selects
    among ties. The trace normalization removes the scale invariance of the LMIs in P, and
    with P ⪰ δI it makes the feasible set compact, so an optimum always exists (P = I is
    feasible). Points with ‖e_n‖ or ‖ẋ_n‖ at rounding level carry no direction and are left
    out; at most ``max_points`` evenly spaced points are used.

    Parameters
    ----------
    E : array-like (N, d)
        Positions relative to the attractor.
    X_dot : array-like (N, d)
    min_eig : float
        δ, the smallest allowed eigenvalue of P (P's eigenvalues average 1).
    descent_weight : float
        β ≥ 0.
    max_points : int

    Returns
    -------
    P : ndarray (d, d)
        Symmetric, eigenvalues ≥ δ, trace d.

    Raises
    ------
    ValueError
        ``min_eig`` outside (0, 1].
    SolverError
        The solver did not reach an optimal status.
    """
    import cvxpy as cp

    E = as_float_array(E, "E", ndim=2)
    V = as_float_array(X_dot, "X_dot", ndim=2)
    d = E.shape[1]
    delta = check_positive_float(min_eig, "min_eig")
    if delta > 1:
        raise ValueError(f"min_eig must be in (0, 1] (P has trace d, so its eigenvalues "
                         f"average 1); got {min_eig!r}.")
    beta = check_positive_float(descent_weight, "descent_weight", allow_zero=True)
    ne, nv = np.linalg.norm(E, axis=1), np.linalg.norm(V, axis=1)
    keep = (ne > 1e-9 * ne.max()) & (nv > 1e-9 * max(nv.max(), np.finfo(float).tiny))
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        return np.eye(d)
    idx = idx[:: int(np.ceil(len(idx) / max_points))]
    w = 1.0 / (ne[idx] * nv[idx])
    F = (E[idx, :, None] * V[idx, None, :]).reshape(len(idx), d * d) * w[:, None]
    F = F.reshape(len(idx), d, d).transpose(0, 2, 1).reshape(len(idx), d * d)  # for vec()
    P = cp.Variable((d, d), symmetric=True)
    c = F @ cp.vec(P, order="F")
    objective = cp.Minimize(cp.sum(cp.pos(c)) / len(idx) + beta * cp.sum(c) / len(idx))
    problem = cp.Problem(objective, [P >> delta * np.eye(d), cp.trace(P) == d])
    status, solver = _solve(problem, "P-QLF estimation")
    _check_values([P.value], "P-QLF estimation", status, solver)
    # Solver tolerance can leave eigenvalues a hair below δ: clip (exact eigendecomposition)
    # and restore the trace; both are tiny corrections of an optimal point.
    P_val = nearest_spd(np.asarray(P.value), min_eig=delta)
    P_val = P_val * (d / np.trace(P_val))
    if status != cp.OPTIMAL:
        warnings.warn(f"P-QLF estimation ended with status {status} ({solver}); the estimate "
                      "was projected onto P ⪰ δI, trace d.", ConvergenceWarning, stacklevel=2)
    return symmetrize(P_val)


def feasible_gain_bound(gain_bound: float, P: np.ndarray, margin: float) -> float:
    """The gain bound actually imposed: max(gain_bound, margin / λ_min(P)).

    A_k = −c P⁻¹ gives A_kᵀP + P A_k = −2c I and ‖A_k‖₂ = c / λ_min(P), so with c = margin/2
    every bound ≥ margin / (2 λ_min(P)) leaves the margin LMI feasible; twice that is used so
    that the feasible set has an interior.
    """
    return max(float(gain_bound), float(margin) / float(np.linalg.eigvalsh(P)[0]))


def _a_step_problem(objective: MSEObjective, m: float, bounded: bool
                    ) -> tuple[Any, list[Any], Any, Any]:
    """min ‖R W − C‖² s.t. A_kᵀP + P A_k ⪯ −m I (and ‖A_k‖₂ ≤ g when ``bounded``), with P and
    g cvxpy Parameters."""
    import cvxpy as cp

    K, d = objective.n_components, objective.n_dims
    P = cp.Parameter((d, d), symmetric=True)
    g = cp.Parameter(nonneg=True)
    A = [cp.Variable((d, d)) for _ in range(K)]
    W = cp.vstack([a.T for a in A])
    eye = np.eye(d)
    cons = [a.T @ P + P @ a << -m * eye for a in A]
    if bounded:
        cons += [cp.sigma_max(a) <= g for a in A]
    problem = cp.Problem(cp.Minimize(cp.sum_squares(objective.R @ W - objective.C)
                                     / objective.n_samples), cons)
    return problem, A, P, g


def fit_lpv_matrices(objective: MSEObjective, P: Any, *, margin: float,
                     gain_bound: float | None = None,
                     _cache: list | None = None) -> tuple[np.ndarray, _Solve]:
    """Minimize J(A) subject to A_kᵀP + P A_k ⪯ −margin·I for a fixed P (O1 with P = I, O3),
    and ‖A_k‖₂ ≤ :func:`feasible_gain_bound` (``gain_bound``, P, margin) when a bound is given.

    Parameters
    ----------
    objective : MSEObjective
    P : array-like (d, d)
        Symmetric Lyapunov matrix (not checked for definiteness here: with an unsuitable P the
        problem is infeasible and a SolverError says so).
    margin : float
        m ≥ 0 in the units of ``objective``.
    gain_bound : float, optional
        Bound on every ‖A_k‖₂ in the units of ``objective`` (raised to keep the margin LMI
        feasible, see :func:`feasible_gain_bound`); ``None``: unbounded.

    Returns
    -------
    A : ndarray (K, d, d)
    solve : status and solver name

    Raises
    ------
    SolverError
        Infeasible, unbounded, or no solver succeeded (``.status`` carries the status).
    """
    P = symmetrize(as_float_array(P, "P", ndim=2))
    if _cache:
        problem, A, P_par, g_par = _cache
    else:
        problem, A, P_par, g_par = _a_step_problem(objective, margin, gain_bound is not None)
        if _cache is not None:
            _cache.extend([problem, A, P_par, g_par])
    P_par.value = P
    g_par.value = 0.0 if gain_bound is None else feasible_gain_bound(gain_bound, P, margin)
    status, solver = _solve(problem, "LPV-DS SDP for the A_k")
    values = [a.value for a in A]
    _check_values(values, "LPV-DS SDP for the A_k", status, solver)
    return np.stack([np.asarray(v, dtype=float) for v in values]), _Solve(status, solver)


def _joint_p_step(objective: MSEObjective, W: np.ndarray, m: float, delta: float
                  ) -> tuple[np.ndarray, _Solve]:
    """Convex step of O2 in (P, Y_k = P A_k), returning P.

    With Y_k = P A_k the LMI A_kᵀP + P A_k = Y_kᵀ + Y_k ⪯ −m I is linear, and the residual
    multiplied by P, P(ẋ_n − Σ_k γ_nk A_k e_n) = P ẋ_n − Σ_k γ_nk Y_k e_n, is linear in
    (P, Y). Weighting it by W = P_prev⁻¹ makes it equal to the true residual at P = P_prev,
    so

        minimize Σ_n ‖W (P ẋ_n − Σ_k γ_nk Y_k e_n)‖²
        s.t.     Y_kᵀ + Y_k ⪯ −m I,  P ⪰ δ I,  trace P = d

    is a convex, locally faithful model of the joint (bilinear) problem. In stacked form the
    residual is [Ψ Ẋ] θ W with θ = [−Z; P], Z = [Y_1ᵀ; …; Y_Kᵀ], whose Gram matrix is built
    from the stored R, C and ẊᵀẊ: no N-sized expression.
    """
    import cvxpy as cp

    K, d = objective.n_components, objective.n_dims
    R, C = objective.R, objective.C
    S2 = symmetrize(objective.vv - C.T @ C)  # Schur complement: Ẋᵀ(I − Ψ(ΨᵀΨ+λI)⁻¹Ψᵀ)Ẋ
    S2[np.diag_indices(d)] += objective.reg
    S = np.linalg.cholesky(S2).T
    RM = np.block([[R, C], [np.zeros((d, K * d)), S]])
    P = cp.Variable((d, d), symmetric=True)
    Y = [cp.Variable((d, d)) for _ in range(K)]
    theta = cp.vstack([-cp.vstack([y.T for y in Y]), P])
    eye = np.eye(d)
    cons = [y.T + y << -m * eye for y in Y] + [P >> delta * eye, cp.trace(P) == d]
    problem = cp.Problem(cp.Minimize(cp.sum_squares(RM @ theta @ W) / objective.n_samples),
                         cons)
    status, solver = _solve(problem, "LPV-DS joint (P, PA) step")
    _check_values([P.value], "LPV-DS joint (P, PA) step", status, solver)
    return symmetrize(np.asarray(P.value, dtype=float)), _Solve(status, solver)


def fit_lpv_joint(objective: MSEObjective, P0: np.ndarray, A0: np.ndarray, *, margin: float,
                  gain_bound: float | None = None, min_eig: float = 0.1, max_iter: int = 10,
                  tol: float = 1e-3) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """O2: estimate P and A_k together by alternating convex steps from the O3 pair (P0, A0).

    Each round solves the convex joint step :func:`_joint_p_step` (weighted by the previous
    P⁻¹) for a new P, then the exact A-step :func:`fit_lpv_matrices` with that P (true
    velocity error, LMIs with margin ``margin``, ‖A_k‖₂ bounded by ``gain_bound``), repaired
    by :func:`repair_lmi`. The P-step itself does not bound A (‖P⁻¹Y_k‖ is not convex in
    (P, Y)); every returned A comes from the bounded A-step (or is A0). Rounds stop
    when the velocity error improves by less than ``tol`` (relative) or after ``max_iter``
    rounds, or at a solver status other than optimal. The best pair is returned, so the
    result is never worse than (P0, A0).

    Returns
    -------
    A : ndarray (K, d, d)
    P : ndarray (d, d)
    history : list of float
        Velocity error J of the best pair after each round (first entry: J(A0)).
    """
    best_A, best_P = A0, P0
    best_J = objective.value(A0)
    history = [best_J]
    cache: list = []
    P_prev = P0
    for _ in range(max_iter):
        W = symmetrize(cho_solve(cho_factor(P_prev), np.eye(len(P_prev))))
        try:
            P, p_solve = _joint_p_step(objective, W, margin, min_eig)
            A, a_solve = fit_lpv_matrices(objective, P, margin=margin, gain_bound=gain_bound,
                                          _cache=cache)
        except SolverError:
            break  # keep the best pair so far; O2 is a refinement of O3
        # Only optimal steps are used (an inaccurate one ends the refinement).
        if p_solve.status != "optimal" or a_solve.status != "optimal":
            break
        if np.linalg.eigvalsh(P).min() <= 0:
            break
        A = repair_lmi(A, P, margin)
        J = objective.value(A)
        improved = J < best_J * (1 - tol)
        if J < best_J:
            best_A, best_P, best_J = A, P, J
        history.append(best_J)
        if not improved:
            break
        P_prev = P
    return best_A, best_P, history


# ---------------------------------------------------------------------------- repairing --
def repair_lmi(A: np.ndarray, P: np.ndarray, margin: float) -> np.ndarray:
    """Shift each A_k just enough that max eig(A_kᵀP + P A_k) ≤ −margin (exactly).

    With Q_k = A_kᵀP + P A_k and A_k' = A_k − c_k P⁻¹ (P⁻¹ symmetric),
    A_k'ᵀP + P A_k' = Q_k − 2 c_k I: every eigenvalue moves by exactly −2c_k. Taking
    c_k = (λ_max(Q_k) + margin)/2 + τ_k, with τ_k = 1e-9·max(‖Q_k‖₂, margin) covering the
    rounding of the products, gives λ_max = −margin − 2τ_k. Components that already satisfy
    the bound are returned unchanged. The change of A is of the size of the solver's
    tolerance, so the velocity error moves by a negligible amount.

    Parameters
    ----------
    A : ndarray (K, d, d)
    P : ndarray (d, d)
        Symmetric positive definite.
    margin : float

    Returns
    -------
    ndarray (K, d, d)
    """
    A = np.array(A, dtype=float)
    d = A.shape[-1]
    factor = cho_factor(P)
    P_inv = symmetrize(cho_solve(factor, np.eye(d)))
    Q = symmetrize(np.swapaxes(A, -1, -2) @ P + P @ A)
    eigs = np.linalg.eigvalsh(Q)
    for k in range(len(A)):
        lam = eigs[k, -1]
        if lam <= -margin and lam < 0:
            continue
        tau = 1e-9 * max(float(np.abs(eigs[k]).max()), margin, np.finfo(float).tiny)
        A[k] = A[k] - (0.5 * (lam + margin) + tau) * P_inv
    return A


# --------------------------------------------------------------------------- cost -------
#: Calibration of :func:`estimate_sdp_cost`: CPU seconds (Clarabel, one BLAS thread) on the
#: project's 2-core AMD EPYC machine, fitted to solves with d = 15-40 and K = 1-12
#: (``benchmarks/README.md``, "Scale (issue 19)"). P estimation on 2000 points, per d⁴ ...
SDP_SECONDS_P = 2.1e-5
#: ... and the A-step SDP, per K^1.6 · d⁴.
SDP_SECONDS_A = 1.7e-6
SDP_K_EXPONENT = 1.6


@dataclass(frozen=True)
class SdpCost:
    """Estimated solve time of LPV-DS step 2, in CPU seconds (see :func:`estimate_sdp_cost`).

    Attributes
    ----------
    p_seconds : float
        P estimation (P-QLF only, else 0).
    a_seconds : float
        The A-step SDP(s): one, or 1 + 2·max_joint_iter for ``"pqlf-joint"``.
    n_unknowns : int
        Unknowns of one A-step SDP, K·d².
    """

    p_seconds: float
    a_seconds: float
    n_unknowns: int

    @property
    def seconds(self) -> float:
        return self.p_seconds + self.a_seconds


def estimate_sdp_cost(n_dims: int, n_components: int, n_points: int, *,
                      constraint: str = "pqlf", max_joint_iter: int = 10) -> SdpCost:
    """Estimated time of step 2 from the problem size alone, before anything is solved.

    An interior-point solver factors, at every iteration, a system in which each LMI
    A_kᵀP + P A_k ⪯ −mI couples all d² entries of A_k (and the estimate of P all d² entries of
    P), so the time grows like (d²)² = d⁴ per matrix; the components are coupled through the
    dense objective factor R (K·d × K·d), which gives about K^1.6 (measured). The rule:

        P estimation:  SDP_SECONDS_P · (min(N, 2000) / 2000) · d⁴     (P-QLF, O2 and O3)
        one A step:    SDP_SECONDS_A · K^1.6 · d⁴

    ``"qlf"`` solves one A step, ``"pqlf"`` estimates P and solves one A step, ``"pqlf-joint"``
    adds up to ``max_joint_iter`` rounds of an A step and a P step of the same size (an upper
    estimate: the alternation usually stops earlier). In 2-D and 3-D every term is below a
    millisecond; at d = 50 the P estimation alone is about 130 s and a 10-component A step
    about 420 s, close to the 564 s measured for LPV-DS P-QLF on 50-D data (issue 19).

    Parameters
    ----------
    n_dims, n_components, n_points : int
        d, K and the number of training samples N.
    constraint : {"qlf", "pqlf", "pqlf-joint"}
    max_joint_iter : int

    Returns
    -------
    SdpCost
    """
    check_option(constraint, "constraint", LPV_CONSTRAINTS)
    d4 = float(n_dims) ** 4
    p = 0.0 if constraint == "qlf" else SDP_SECONDS_P * min(n_points, 2000) / 2000 * d4
    a = SDP_SECONDS_A * float(n_components) ** SDP_K_EXPONENT * d4
    if constraint == "pqlf-joint":
        a *= 1 + 2 * max_joint_iter
    return SdpCost(p_seconds=p, a_seconds=a, n_unknowns=int(n_components * n_dims ** 2))


# ------------------------------------------------------------------------- whole step 2 --
@dataclass(frozen=True)
class LPVSolution:
    """Result of :func:`learn_lpv_parameters`, in the user's units.

    Attributes
    ----------
    A : ndarray (K, d, d)
    P : ndarray (d, d)
        Lyapunov matrix (identity for ``"qlf"``).
    margin : float
        Certified margin: max eig(A_kᵀP + P A_k) ≤ −margin (1/time units).
    status : str
        Solver status of the final A-step (``"optimal"`` or ``"optimal_inaccurate"``).
    solver : str
    mse : float
        Mean squared velocity error (1/N) Σ‖ẋ_n − f(x_n)‖² on the training points.
    repaired : tuple of int
        Components shifted by :func:`repair_lmi`.
    details : dict
        Scales, ε, joint-iteration history, fraction of demo points climbing V.
    """

    A: np.ndarray
    P: np.ndarray
    margin: float
    status: str
    solver: str
    mse: float
    repaired: tuple[int, ...] = ()
    details: dict = field(default_factory=dict)


def data_scales(E: np.ndarray, V: np.ndarray) -> tuple[float, float]:
    """RMS distance to the attractor and RMS speed per axis, (s_x, s_v): the scaling in which
    the LPV-DS programs are solved (a margin ε there is ε·s_v/s_x in the data's units)."""
    d = E.shape[1]
    s_x = float(np.sqrt(np.mean(np.sum(E * E, axis=1)) / d))
    s_v = float(np.sqrt(np.mean(np.sum(V * V, axis=1)) / d))
    return s_x, s_v


def data_gain_rate(E: np.ndarray, V: np.ndarray) -> float:
    """The data's rate v_max / r_max: the fastest demonstrated speed over the largest distance
    to the attractor (1/time); ``gain_bound`` is in multiples of it."""
    return float(np.linalg.norm(V, axis=1).max() / np.linalg.norm(E, axis=1).max())


def learn_lpv_parameters(E: Any, X_dot: Any, gamma: Any, *, constraint: str = "pqlf",
                         margin: float = 0.05, gain_bound: float | None = None,
                         p_min_eig: float = 0.1,
                         descent_weight: float = 0.1, reg: float = 1e-9,
                         max_joint_iter: int = 10, joint_tol: float = 1e-3) -> LPVSolution:
    """Step 2 of LPV-DS: P (for P-QLF) and the certified A_k minimizing the velocity error.

    Parameters
    ----------
    E : array-like (N, d)
        Positions relative to the attractor, x_n − x*.
    X_dot : array-like (N, d)
    gamma : array-like (N, K)
        Scheduling weights (rows sum to 1).
    constraint : {"qlf", "pqlf", "pqlf-joint"}
    margin : float
        ε > 0, stability margin in scaled units (see the module docstring); the certified
        margin returned (``LPVSolution.margin``) is ε·s_v/s_x in 1/time.
    gain_bound : float, optional
        c > 0: ‖A_k‖₂ ≤ c · v_max/r_max (:func:`data_gain_rate`; raised if needed to keep the
        margin feasible, see the module docstring). ``None``: unbounded.
    p_min_eig, descent_weight : float
        See :func:`estimate_lyapunov_matrix`.
    reg : float
        Relative ridge of :func:`mse_reduction`.
    max_joint_iter, joint_tol :
        Stopping rule of :func:`fit_lpv_joint`.

    Returns
    -------
    LPVSolution

    Raises
    ------
    ValueError
        Bad option values, or zero position / velocity scale.
    SolverError
        A solver status other than optimal whose matrices do not pass the certificate, or a
        certificate that still fails after :func:`repair_lmi`.
    """
    check_option(constraint, "constraint", LPV_CONSTRAINTS)
    eps = check_positive_float(margin, "margin")
    if gain_bound is not None:
        gain_bound = check_positive_float(gain_bound, "gain_bound")
    E = as_float_array(E, "E", ndim=2)
    V = as_float_array(X_dot, "X_dot", ndim=2)
    gamma = as_float_array(gamma, "gamma", ndim=2)
    if V.shape != E.shape or gamma.shape[0] != E.shape[0]:
        raise ValueError(f"E {E.shape}, X_dot {V.shape} and gamma {gamma.shape} must have the "
                         "same number of rows (and E, X_dot the same shape).")
    d = E.shape[1]
    s_x, s_v = data_scales(E, V)
    if not (s_x > 0 and s_v > 0):
        raise ValueError(f"positions relative to the attractor (rms {s_x:g}) and velocities "
                         f"(rms {s_v:g}) must both be non-zero to fit an LPV-DS.")
    Es, Vs = E / s_x, V / s_v
    rate = s_v / s_x
    margin = eps * rate  # certified margin in the user's units (1/time)
    m = eps + SLACK  # imposed margin, scaled units
    g = None if gain_bound is None else gain_bound * data_gain_rate(Es, Vs)
    objective = mse_reduction(Es, Vs, gamma, reg=reg)
    details: dict[str, Any] = {"position_scale": s_x, "velocity_scale": s_v, "margin_scaled": eps,
                               "imposed_margin_scaled": m}
    if constraint == "qlf":
        P = np.eye(d)
    else:
        P = estimate_lyapunov_matrix(Es, Vs, min_eig=p_min_eig, descent_weight=descent_weight)
    A_s, solve = fit_lpv_matrices(objective, P, margin=m, gain_bound=g)
    if constraint == "pqlf-joint":
        if solve.status == "optimal":
            A_s = repair_lmi(A_s, P, m)  # the P-step needs A strictly feasible at margin m
        A_s, P, hist = fit_lpv_joint(objective, P, A_s, margin=m, gain_bound=g,
                                     min_eig=p_min_eig, max_iter=max_joint_iter, tol=joint_tol)
        details["joint_history"] = [h / objective.n_samples for h in hist]
    if g is not None:
        details["gain_bound_scaled"] = feasible_gain_bound(g, P, m)
    details["max_gain_scaled"] = float(np.linalg.norm(A_s, 2, axis=(1, 2)).max())
    A = A_s * rate
    b = np.zeros(A.shape[:2])  # b_k = -A_k x* is zero in the attractor frame
    cert = certify_linear_mixture(A, b, np.zeros(d), P=P, margin=margin)
    repaired: tuple[int, ...] = ()
    if not cert.holds:
        if solve.status != "optimal":
            raise SolverError(
                f"the LPV-DS SDP ended with status {solve.status} ({solve.solver}) and its "
                f"matrices fail the certificate: {cert.message}", status=solve.status,
                solver=solve.solver)
        A_new = repair_lmi(A, P, margin)
        repaired = tuple(int(k) for k in np.flatnonzero(np.any(A_new != A, axis=(1, 2))))
        A = A_new
        cert = certify_linear_mixture(A, b, np.zeros(d), P=P, margin=margin)
        if not cert.holds:
            raise SolverError(f"LPV-DS certificate still fails after repair: {cert.message}",
                              status="certificate_failed", solver=solve.solver)
    elif solve.status != "optimal":
        # Reported in the solution (status, details), not warned: the certificate checked the
        # matrices themselves, so an inaccurate solver status costs accuracy, not stability.
        details["certified_despite_status"] = solve.status
    descent = np.einsum("ni,ij,nj->n", E, P, V)
    details["fraction_climbing_V"] = float(np.mean(descent > 0))
    mse = lpv_mse(A, E, V, gamma) / len(E)
    return LPVSolution(A=A, P=P, margin=margin, status=solve.status, solver=solve.solver,
                       mse=mse, repaired=repaired, details=details)
