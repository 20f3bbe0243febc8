"""SEDS as an unconstrained problem: a parametrization that satisfies the constraints exactly.

SEDS (Khansari-Zadeh & Billard 2011, "Learning Stable Nonlinear Dynamical Systems With Gaussian
Mixture Models", IEEE T-RO; written as eqs. 9-13 of the MSc thesis "Robust Guidance of Robotic
Manipulators based on Stable-Estimator for Dynamical Systems", Politecnico di Milano, cited
below as "the thesis") fits a K-component GMM on ``[x, ẋ]`` under

(a) b_k = −A_k x*, (b) A_k + A_kᵀ ≺ 0, (c) Σ_k ≻ 0, (d) 0 < π_k ≤ 1, (e) Σ_k π_k = 1,

with A_k = Σ^k_ẋx (Σ^k_x)⁻¹ and b_k = μ^k_ẋ − A_k μ^k_x. Everything here works in the
attractor frame (x* = 0, so (a) reads μ^k_ẋ = A_k μ^k_x) on data the caller has scaled.

Parametrization of one component (vector ``theta``, see :class:`SedsLayout`)

* π = softmax(w)                                              → (d), (e)
* μ_x = m (free)
* Σ_x = L Lᵀ + δI, L lower-triangular with log-diagonal        → Σ_x ⪰ δI ≻ 0
* A = −(B Bᵀ + ½εI) + (S − Sᵀ), B lower-triangular (free), S strictly lower-triangular
  → A + Aᵀ = −2BBᵀ − εI ⪯ −εI                                  → (b) with margin ε
* C = L_c L_cᵀ + δI (likelihood objective; fixed for MSE)     → conditional covariance ≻ 0
* μ_ẋ = A μ_x, Σ_ẋx = A Σ_x, Σ_ẋ = A Σ_x Aᵀ + C                → (a), and (c) by the Schur
  complement: the joint Σ ≻ 0 because Σ_x ≻ 0 and Σ_ẋ − Σ_ẋx Σ_x⁻¹ Σ_xẋ = C ≻ 0.

The map is onto the feasible set {Σ_x ⪰ δI, C ⪰ δI, A + Aᵀ ⪯ −εI}: any such joint GMM has
A = Σ_ẋx Σ_x⁻¹ and C = Σ_ẋ − AΣ_xAᵀ, every matrix with symmetric part ⪯ −½εI is
−(BBᵀ + ½εI) plus a skew part, and every PSD matrix has a (possibly singular) lower-triangular
factor B. So minimizing over ``theta`` is the constrained SEDS problem with δ, ε as margins.

Because the joint density factorizes as p(x, ẋ | k) = N(x | μ_x, Σ_x) N(ẋ | A x, C), the
likelihood and the GMR output share one vectorized evaluation over (N, K, d) arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum
from functools import lru_cache

import numpy as np
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

from .._progress import report
from ..exceptions import SolverError
from ..math.gaussian import LOG_2PI, gaussian_log_pdf_columns
from ..math.spd import nearest_spd, symmetrize

__all__ = [
    "OBJECTIVES",
    "SedsLayout",
    "SedsParams",
    "SedsResult",
    "feasible_initial_guess",
    "floored_initial_guess",
    "component_margins",
    "FarField",
    "with_far_field",
    "pack_parameters",
    "unpack_parameters",
    "seds_objective",
    "solve_seds",
    "seds_n_parameters",
    "seds_bic",
    "joint_gaussians",
    "StopReason",
]

OBJECTIVES = ("mse", "likelihood")
#: ``solve_seds(fixed=)``: the parameters that can be held at their initial values, and
#: their block of :class:`SedsLayout`.
FIXABLE = {"weights": "w", "means": "m"}
#: Iterations over which :func:`solve_seds`'s stalling rule measures the decrease of J.
STALL_WINDOW = 25


class StopReason(str, Enum):
    """Why :func:`solve_seds` stopped.

    * ``STALLED``: the stalling rule: J (relative to its initial value for the MSE) decreased
      by less than ``tol`` · J over the last ``STALL_WINDOW`` iterations: converged.
    * ``CONVERGED``: L-BFGS-B's own test (projected gradient or relative change below its
      safety-net tolerances, or a line search at rounding level with a negligible gradient).
    * ``MAX_ITER``: the iteration limit stopped the solver before either test: not converged.
    """

    STALLED = "stalled"
    CONVERGED = "converged"
    MAX_ITER = "max_iter"


@dataclass(frozen=True)
class SedsParams:
    """One SEDS model in the attractor frame (x* = 0).

    Attributes
    ----------
    weights : ndarray (K,)
    means : ndarray (K, d)            μ_x
    cov_x : ndarray (K, d, d)         Σ_x
    A : ndarray (K, d, d)
    cond_cov : ndarray (K, d, d)      C = Σ_ẋ − A Σ_x Aᵀ
    """

    weights: np.ndarray
    means: np.ndarray
    cov_x: np.ndarray
    A: np.ndarray
    cond_cov: np.ndarray

    @property
    def n_components(self) -> int:
        return int(len(self.weights))


@dataclass(frozen=True)
class SedsResult:
    """Outcome of :func:`solve_seds`.

    Attributes
    ----------
    params : SedsParams
    value : float          objective at ``params`` (scaled data)
    initial_value : float  objective at the initial guess
    n_iter : int
    converged : bool       False when the iteration limit stopped the solver
    status : int           scipy's status code
    message : str
    margins : ndarray (K,)  ε_k that the parametrization guaranteed: A_k + A_kᵀ ⪯ −ε_k I
    stop_reason : StopReason
    """

    params: SedsParams
    value: float
    initial_value: float
    n_iter: int
    converged: bool
    status: int
    message: str
    margins: np.ndarray
    stop_reason: StopReason = StopReason.CONVERGED


@dataclass(frozen=True)
class FarField:
    """A fixed component that governs the field far from the data (attractor frame, scaled).

    π_0 = ``weight``, μ_x = x* = 0, Σ_x = ``spread``² I, A_0 = −``rate`` I (so b_0 = 0 and
    A_0 + A_0ᵀ = −2·rate·I), C_0 = ``cond_var`` I. Its density is far below the learned
    components' on the data, but decays slowest, so it wins the responsibilities away from
    the demonstrations and sends every start there straight towards x* at ``rate``.
    """

    weight: float
    spread: float
    rate: float
    cond_var: float

    def log_density(self, Xt: np.ndarray) -> np.ndarray:
        """log N(x | 0, spread² I) for points as columns (d, N), shape (N,)."""
        return _isotropic_log_pdf(Xt, self.spread ** 2)


@dataclass(frozen=True)
class SedsLayout:
    """Where each block of the parameter vector lives.

    Parameters
    ----------
    n_components, n_dims : int
    objective : {"mse", "likelihood"}
    margin : float or tuple of K floats
        ε (one for all components, or ε_k per component): the parametrization guarantees
        A_k + A_kᵀ ⪯ −ε_k I.
    reg : float
        δ: floor added to Σ_x (and C for the likelihood).
    far : FarField, optional
        A fixed extra component; the learned priors then sum to 1 − far.weight.
    size_scale : float, default 0
        s ≥ 0: the margin grows with the component's size,
        ε_k(Σ_k) = ε_k · (1 + s · tr Σ_k / d) (data scaled to unit RMS spread, so a component
        as wide as the data has tr Σ_k / d ≈ 1). A wide component must then contract
        faster: it cannot spread a slow field over the space around the data.
    temperature : float, default 1
        τ ≥ 1 of the scheduling weights γ_k ∝ (π_k N(x | k))^(1/τ) the MSE objective fits
        the field with (the far field's included), the τ the model will be evaluated with
        (:func:`stableds.ds.base.mixture_cache`); the likelihood does not use it.
    cov_floor : ndarray (K, d, d), optional
        F_k ⪰ 0 added to every Σ_x: Σ_x = L Lᵀ + δI + F_k ⪰ δI + F_k, so no component can be
        narrower than F_k (:func:`floored_initial_guess`). None: no floor beyond δ.
    """

    n_components: int
    n_dims: int
    objective: str
    margin: float | tuple[float, ...]
    reg: float
    far: FarField | None = None
    size_scale: float = 0.0
    temperature: float = 1.0
    cov_floor: np.ndarray | None = None

    def floor(self) -> np.ndarray | float:
        """δI + F_k, the least Σ_x of every component: (K, d, d), or δ·I as (d, d)."""
        eye = self.reg * np.eye(self.n_dims)
        return eye if self.cov_floor is None else eye + self.cov_floor

    @property
    def margins(self) -> np.ndarray:
        """The base ε_k of every component, shape (K,)."""
        return np.broadcast_to(np.asarray(self.margin, dtype=float), (self.n_components,))

    def margins_for(self, cov_x: np.ndarray) -> np.ndarray:
        """ε_k(Σ_k) of components with position covariances ``cov_x`` (K, d, d), shape (K,)."""
        size = np.trace(cov_x, axis1=1, axis2=2) / self.n_dims
        return self.margins * (1.0 + self.size_scale * size)

    @property
    def n_tri(self) -> int:
        return self.n_dims * (self.n_dims + 1) // 2

    @property
    def n_skew(self) -> int:
        return self.n_dims * (self.n_dims - 1) // 2

    def blocks(self) -> dict[str, slice]:
        K, d = self.n_components, self.n_dims
        sizes = [("w", K), ("m", K * d), ("L", K * self.n_tri), ("B", K * self.n_tri),
                 ("S", K * self.n_skew)]
        if self.objective == "likelihood":
            sizes.append(("Lc", K * self.n_tri))
        out, start = {}, 0
        for name, size in sizes:
            out[name] = slice(start, start + size)
            start += size
        return out

    @property
    def size(self) -> int:
        return max(s.stop for s in self.blocks().values())


# -- triangular helpers ---------------------------------------------------------------------
@lru_cache(maxsize=32)
def _tril(d: int, strict: bool) -> tuple[np.ndarray, np.ndarray]:
    return np.tril_indices(d, -1 if strict else 0)


def _tri_from_vec(v: np.ndarray, K: int, d: int, *, log_diag: bool, strict: bool = False
                  ) -> np.ndarray:
    ti, tj = _tril(d, strict)
    M = np.zeros((K, d, d))
    M[:, ti, tj] = v.reshape(K, len(ti))
    if log_diag:
        idx = np.arange(d)
        M[:, idx, idx] = np.exp(M[:, idx, idx])
    return M


def _vec_from_tri(M: np.ndarray, *, log_diag: bool, strict: bool = False) -> np.ndarray:
    d = M.shape[-1]
    M = M.copy()
    if log_diag:
        idx = np.arange(d)
        M[:, idx, idx] = np.log(M[:, idx, idx])
    ti, tj = _tril(d, strict)
    return M[:, ti, tj].ravel()


def _tri_grad(G: np.ndarray, M: np.ndarray, *, log_diag: bool, strict: bool = False
              ) -> np.ndarray:
    """Gradient w.r.t. the vector of :func:`_tri_from_vec` given dJ/dM = G."""
    d = G.shape[-1]
    G = G.copy()
    if log_diag:
        idx = np.arange(d)
        G[:, idx, idx] *= M[:, idx, idx]
    ti, tj = _tril(d, strict)
    return G[:, ti, tj].ravel()


# -- parametrization ------------------------------------------------------------------------
def _decode(theta: np.ndarray, layout: SedsLayout) -> dict[str, np.ndarray]:
    K, d = layout.n_components, layout.n_dims
    blk = layout.blocks()
    eye = np.eye(d)
    w = theta[blk["w"]]
    L = _tri_from_vec(theta[blk["L"]], K, d, log_diag=True)
    B = _tri_from_vec(theta[blk["B"]], K, d, log_diag=False)
    S = _tri_from_vec(theta[blk["S"]], K, d, log_diag=False, strict=True)
    cov_x = L @ np.swapaxes(L, 1, 2) + layout.floor()
    eps = layout.margins_for(cov_x)
    out = {
        "log_softmax": w - (w.max() + np.log(np.sum(np.exp(w - w.max())))),
        "m": theta[blk["m"]].reshape(K, d),
        "L": L, "B": B, "cov_x": cov_x, "eps": eps,
        "A": -(B @ np.swapaxes(B, 1, 2) + 0.5 * eps[:, None, None] * eye)
        + S - np.swapaxes(S, 1, 2),
    }
    out["log_pi"] = out["log_softmax"] + (np.log1p(-layout.far.weight) if layout.far else 0.0)
    if layout.objective == "likelihood":
        Lc = _tri_from_vec(theta[blk["Lc"]], K, d, log_diag=True)
        out["Lc"] = Lc
        out["cond_cov"] = Lc @ np.swapaxes(Lc, 1, 2) + layout.reg * eye
    return out


def unpack_parameters(theta: np.ndarray, layout: SedsLayout,
                      cond_cov: np.ndarray | None = None) -> SedsParams:
    """The SEDS model encoded by ``theta`` (every constraint (a)-(e) holds by construction).

    Parameters
    ----------
    theta : ndarray (layout.size,)
    layout : SedsLayout
    cond_cov : ndarray (K, d, d), optional
        The fixed conditional covariance C of the MSE objective (ignored for the likelihood).
    """
    p = _decode(np.asarray(theta, dtype=float), layout)
    K, d = layout.n_components, layout.n_dims
    C = p["cond_cov"] if layout.objective == "likelihood" else (
        np.broadcast_to(np.eye(d), (K, d, d)).copy() if cond_cov is None else cond_cov)
    return SedsParams(weights=np.exp(p["log_pi"]), means=p["m"].copy(), cov_x=p["cov_x"],
                      A=p["A"], cond_cov=np.array(C, dtype=float))


def pack_parameters(params: SedsParams, layout: SedsLayout) -> np.ndarray:
    """The vector ``theta`` encoding ``params``.

    ``params`` must satisfy the layout's margins: Σ_x − δI ≻ 0 (and C − δI ≻ 0 for the
    likelihood) and A + Aᵀ ⪯ −εI. The PSD factor BBᵀ = −sym(A) − ½εI is taken by Cholesky
    with a tiny jitter, which can only make A more contracting.

    Raises
    ------
    ValueError
        If ``params`` violate the margins.
    """
    d = layout.n_dims
    eye = np.eye(d)
    L = _chol(params.cov_x - layout.floor(), "cov_x")
    M = -symmetrize(params.A) - 0.5 * layout.margins_for(params.cov_x)[:, None, None] * eye
    if np.linalg.eigvalsh(M).min() < -1e-9 * max(1.0, float(np.abs(M).max())):
        raise ValueError("params.A violates A + Aᵀ ⪯ -margin·I; transform it first with "
                         "feasible_initial_guess.")
    B = _chol(nearest_spd(M, min_eig=0.0), "A", jitter=True)
    skew = 0.5 * (params.A - np.swapaxes(params.A, 1, 2))
    parts = {
        "w": np.log(params.weights),
        "m": np.asarray(params.means, dtype=float).ravel(),
        "L": _vec_from_tri(L, log_diag=True),
        "B": _vec_from_tri(B, log_diag=False),
        "S": _vec_from_tri(skew, log_diag=False, strict=True),
    }
    if layout.objective == "likelihood":
        parts["Lc"] = _vec_from_tri(_chol(params.cond_cov - layout.reg * eye, "cond_cov"),
                                    log_diag=True)
    theta = np.zeros(layout.size)
    for name, sl in layout.blocks().items():
        theta[sl] = parts[name]
    return theta


def _chol(M: np.ndarray, name: str, *, jitter: bool = False) -> np.ndarray:
    M = symmetrize(np.asarray(M, dtype=float))
    scale = max(1.0, float(np.abs(M).max()))
    for j in ([0.0] + [10.0 ** e for e in range(-12, -3)] if jitter else [0.0]):
        try:
            return np.linalg.cholesky(M + j * scale * np.eye(M.shape[-1]))
        except np.linalg.LinAlgError:
            continue
    raise ValueError(f"params.{name} is not positive definite beyond the regularization floor.")


# -- objective and gradient -----------------------------------------------------------------
# Arrays are laid out coordinates-first, (K, d, N) with the N points contiguous
# (:func:`~stableds.math.gaussian.gaussian_log_pdf_columns`).


def _isotropic_log_pdf(Rt: np.ndarray, variance: float) -> np.ndarray:
    """log N(r | 0, variance · I) for residuals as columns (d, N), shape (N,)."""
    chol = np.sqrt(variance) * np.eye(Rt.shape[0])
    return gaussian_log_pdf_columns(Rt[None], chol[None])[0][0]


def _cov_grad(g: np.ndarray, z: np.ndarray, prec: np.ndarray) -> np.ndarray:
    """dJ/dΣ_k = Σ_n g_kn · ½(z zᵀ − Σ⁻¹) for J depending on log N through weights g (K, N)."""
    zz = (z * g[:, None, :]) @ np.swapaxes(z, 1, 2)
    return 0.5 * (zz - g.sum(axis=1)[:, None, None] * prec)


def _softmax_k(logw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized weights over axis 0 and the log normalizer (N,)."""
    mx = logw.max(axis=0)
    w = np.exp(logw - mx)
    tot = w.sum(axis=0)
    return w / tot, mx + np.log(tot)


def seds_objective(theta: np.ndarray, layout: SedsLayout, X: np.ndarray, X_dot: np.ndarray,
                   cond_cov: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """SEDS objective and its analytic gradient.

    Parameters
    ----------
    theta : ndarray (layout.size,)
    layout : SedsLayout
    X, X_dot : ndarray (N, d)
        Positions in the attractor frame (x* = 0) and velocities, both scaled.
    cond_cov : ignored; kept for a uniform call signature with :func:`unpack_parameters`.

    Returns
    -------
    J : float
        ``"mse"``: 1/(2N) Σ_n ‖f(x_n) − ẋ_n‖² (thesis eq. 9); ``"likelihood"``:
        −1/N Σ_n log p(x_n, ẋ_n) (eq. 13).
    grad : ndarray (layout.size,)
    """
    p = _decode(theta, layout)
    N, d = X.shape
    K = layout.n_components
    Xt, Vt = np.ascontiguousarray(X.T), np.ascontiguousarray(X_dot.T)
    log_pi, m, A = p["log_pi"], p["m"], p["A"]
    Rx = Xt[None] - m[:, :, None]                                   # (K, d, N)
    logNx, zx, prec_x = gaussian_log_pdf_columns(Rx, np.linalg.cholesky(p["cov_x"]))
    Y = A @ Xt                                                      # A_k x_n, (K, d, N)
    far = layout.far
    if far is not None:                     # the fixed component is the last row of the softmax
        log_far = np.log(far.weight) + far.log_density(Xt)
        Y_far = -far.rate * Xt
    if layout.objective == "mse":
        tau = float(layout.temperature)
        logw = log_pi[:, None] + logNx
        if far is not None:
            logw = np.vstack([logw, log_far[None]])
        gamma_all, _ = _softmax_k(logw / tau)
        gamma = gamma_all[:K]
        F = np.einsum("kn,kdn->dn", gamma, Y)
        if far is not None:
            F = F + gamma_all[K] * Y_far
        E = F - Vt
        J = 0.5 * float(np.sum(E * E)) / N
        r = E / N
        gA = (gamma[:, None, :] * r[None]) @ X
        # dJ/d(log π_k + log N_k) = dJ/dlogit_k / τ.
        g = gamma * (np.einsum("kdn,dn->kn", Y, r) - np.einsum("dn,dn->n", r, F)[None, :]) / tau
    else:
        Rv = Vt[None] - Y
        logNv, zv, prec_v = gaussian_log_pdf_columns(Rv, np.linalg.cholesky(p["cond_cov"]))
        logw = log_pi[:, None] + logNx + logNv
        if far is not None:
            Rf = Vt - Y_far
            log_far = log_far + _isotropic_log_pdf(Rf, far.cond_var)
            logw = np.vstack([logw, log_far[None]])
        resp, lse = _softmax_k(logw)
        resp = resp[:K]
        J = -float(np.mean(lse))
        g = -resp / N                                               # dJ/dlog p_kn
        gA = (zv * g[:, None, :]) @ X
        gC = _cov_grad(g, zv, prec_v)
    grads = {}
    G_pi = g.sum(axis=1)
    grads["w"] = G_pi - np.exp(p["log_softmax"]) * G_pi.sum()
    grads["m"] = np.einsum("kn,kdn->kd", g, zx).ravel()
    gS = _cov_grad(g, zx, prec_x)
    if layout.size_scale:  # ε_k(Σ_k) enters A_k as −½ε_k I
        dJ_deps = -0.5 * np.trace(gA, axis1=1, axis2=2)
        gS = gS + (dJ_deps * layout.margins * layout.size_scale / d)[:, None, None] * np.eye(d)
    grads["L"] = _tri_grad(2.0 * gS @ p["L"], p["L"], log_diag=True)
    grads["B"] = _tri_grad(-(gA + np.swapaxes(gA, 1, 2)) @ p["B"], p["B"], log_diag=False)
    grads["S"] = _tri_grad(gA - np.swapaxes(gA, 1, 2), gA, log_diag=False, strict=True)
    if layout.objective == "likelihood":
        grads["Lc"] = _tri_grad(2.0 * gC @ p["Lc"], p["Lc"], log_diag=True)
    grad = np.zeros(layout.size)
    for name, sl in layout.blocks().items():
        grad[sl] = grads[name]
    return J, grad


# -- initialization -------------------------------------------------------------------------
def feasible_initial_guess(weights: np.ndarray, joint_means: np.ndarray,
                           joint_covs: np.ndarray, margin: float | np.ndarray, reg: float,
                           size_scale: float = 0.0) -> SedsParams:
    """Turn an EM fit of the joint GMM into a feasible SEDS starting point (thesis eq. 11).

    Works in the attractor frame (x* = 0). Per component:

    * π_k, μ^k_x and Σ^k_x are kept (Σ_x is lifted to eigenvalues ≥ 2δ if needed);
    * A_k = Σ^k_ẋx (Σ^k_x)⁻¹ is replaced by the Frobenius-nearest matrix whose symmetric part
      is ⪯ −(ε/2 + δ)I, so that A + Aᵀ ⪯ −εI: the eigenvalues of ½(A + Aᵀ) are clipped at
      −ε/2 − δ and the skew part is kept (symmetric and skew parts are orthogonal, so this is
      the exact projection);
    * C_k = Σ^k_ẋ − A_k Σ^k_x A_kᵀ of the EM fit (its own Schur complement), lifted to ≥ 2δ;
    * the transformed joint covariance is Σ_ẋx = A_k Σ_x, Σ_ẋ = A_k Σ_x A_kᵀ + C_k and the mean
      μ_ẋ = A_k μ_x = Σ̃_ẋx Σ̃_x⁻¹(μ̃_x − x*), eq. 11.

    Parameters
    ----------
    weights : ndarray (K,)
    joint_means : ndarray (K, 2d)
    joint_covs : ndarray (K, 2d, 2d)
    margin : float or ndarray (K,)
        ε (or ε_k) of A + Aᵀ ⪯ −εI.
    reg : float
        δ, the covariance floor of :class:`SedsLayout`.
    size_scale : float
        s of :class:`SedsLayout`: the margin used is ε_k (1 + s tr Σ_k / d).
    """
    d = joint_means.shape[1] // 2
    cov_x = nearest_spd(joint_covs[:, :d, :d], min_eig=2.0 * reg)
    margin = np.reshape(margin, (-1,)) * (1.0 + size_scale * np.trace(cov_x, axis1=1, axis2=2) / d)
    cov_vx = joint_covs[:, d:, :d]
    A = np.swapaxes(np.linalg.solve(cov_x, np.swapaxes(cov_vx, 1, 2)), 1, 2)
    H = symmetrize(A)
    lam, V = np.linalg.eigh(H)
    lam = np.minimum(lam, -0.5 * np.reshape(margin, (-1, 1)) - reg)
    A_new = (V * lam[:, None, :]) @ np.swapaxes(V, 1, 2) + 0.5 * (A - np.swapaxes(A, 1, 2))
    schur = joint_covs[:, d:, d:] - A @ cov_x @ np.swapaxes(A, 1, 2)
    C = nearest_spd(schur, min_eig=2.0 * reg)
    w = np.clip(np.asarray(weights, dtype=float), 1e-12, None)
    return SedsParams(weights=w / w.sum(), means=joint_means[:, :d].copy(), cov_x=cov_x,
                      A=A_new, cond_cov=C)


def floored_initial_guess(params: SedsParams, floor: float, margin: float | np.ndarray,
                          reg: float, size_scale: float = 0.0) -> SedsParams:
    """``params`` moved into the feasible set of a covariance floor Σ_x ⪰ (``floor`` + δ)I.

    Every eigenvalue of Σ_x below floor + 2δ is raised to it (the wider directions are
    kept), and the result is made feasible as an EM fit is (:func:`feasible_initial_guess`:
    A_k keeps its skew part and is projected onto the margins, which grow with the wider
    Σ_x when ``size_scale`` > 0; C_k, μ_x and π_k are kept).

    Parameters
    ----------
    params : SedsParams
        A solution in the attractor frame, scaled data.
    floor : float
        f ≥ 0: the least variance of every component in every direction, beyond δ.
    margin, reg, size_scale
        As for :func:`feasible_initial_guess`.
    """
    lam, V = np.linalg.eigh(params.cov_x)
    cov_x = symmetrize((V * np.maximum(lam, float(floor) + 2.0 * reg)[:, None, :])
                       @ np.swapaxes(V, 1, 2))
    joint_means, joint_covs = joint_gaussians(replace(params, cov_x=cov_x))
    out = feasible_initial_guess(params.weights, joint_means, joint_covs, margin, reg,
                                 size_scale)
    return replace(out, weights=params.weights, cond_cov=params.cond_cov)


def component_margins(joint_means: np.ndarray, joint_covs: np.ndarray, base: float, *,
                      inward: float | None = None, outward: float | None = None) -> np.ndarray:
    """Per-component margins ε_k = b_k · max(1, ρ_k) from an EM fit on scaled data.

    ρ_k = sqrt(‖μ_ẋ‖² + tr Σ_ẋ) / sqrt(‖μ_x‖² + tr Σ_x) is the component's own rate (RMS speed
    over RMS distance to the attractor of its points); on the scaled data (RMS velocity and
    RMS spread 1) the whole set's rate is about 1. b_k = ``base``, or with ``inward`` given,
    b_k = base + (inward − base) · max(0, c_k), c_k = −μ_ẋᵀμ_x / (‖μ_ẋ‖ ‖μ_x‖) the cosine
    between the component's mean velocity and the direction to the attractor: a component
    whose data head for the target loses no direction accuracy by contracting faster, one
    whose data move sideways or away keeps the lower floor. With ``outward`` given, b_k rises
    likewise towards it with max(0, −c_k): a component whose data move away from the
    attractor cannot follow them under the QLF (its field must point inwards), and an
    objective that only fits the data there, the likelihood, parks its contraction along
    them at the floor, so a start that joins those data runs back along them at that rate.

    Parameters
    ----------
    joint_means : ndarray (K, 2d)       in the attractor frame, scaled
    joint_covs : ndarray (K, 2d, 2d)
    base : float                        the set-wide margin ε
    inward : float, optional            the floor of components moving straight to x* (≥ base)
    outward : float, optional           the floor of components moving straight away (≥ base)

    Returns
    -------
    ndarray (K,)
    """
    d = joint_means.shape[1] // 2
    tr = np.trace(joint_covs[:, :d, :d], axis1=1, axis2=2)
    tr_v = np.trace(joint_covs[:, d:, d:], axis1=1, axis2=2)
    dist = np.sqrt(np.sum(joint_means[:, :d] ** 2, axis=1) + tr)
    speed = np.sqrt(np.sum(joint_means[:, d:] ** 2, axis=1) + tr_v)
    floor = np.full(len(joint_means), float(base))
    if inward is not None or outward is not None:
        mx, mv = joint_means[:, :d], joint_means[:, d:]
        norm = np.linalg.norm(mx, axis=1) * np.linalg.norm(mv, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.where(norm > 0, -np.einsum("kd,kd->k", mx, mv) / norm, 0.0)
    if inward is not None:
        floor = floor + (max(float(inward), float(base)) - base) * np.clip(cos, 0.0, 1.0)
    if outward is not None:
        floor = floor + (max(float(outward), float(base)) - base) * np.clip(-cos, 0.0, 1.0)
    return floor * np.maximum(1.0, speed / np.maximum(dist, 1e-12))


# -- solver ---------------------------------------------------------------------------------
def solve_seds(X: np.ndarray, X_dot: np.ndarray, init: SedsParams, *, objective: str,
               margin: float | np.ndarray, reg: float, max_iter: int = 500,
               tol: float = 1e-4, far: FarField | None = None, size_scale: float = 0.0,
               temperature: float = 1.0, cov_floor: np.ndarray | None = None,
               fixed: tuple[str, ...] = (), stage: str = "SEDS") -> SedsResult:
    """Minimize the SEDS objective from a feasible ``init`` by L-BFGS-B on :func:`pack_parameters`.

    Parameters
    ----------
    X, X_dot : ndarray (N, d)
        Scaled data in the attractor frame.
    init : SedsParams
        Feasible start (see :func:`feasible_initial_guess`).
    objective : {"mse", "likelihood"}
    margin, reg : float
        ε and δ of :class:`SedsLayout`.
    size_scale : float
        s of :class:`SedsLayout` (margins that grow with the component's size).
    temperature : float
        τ of :class:`SedsLayout` (the scheduling weights the MSE is measured with).
    cov_floor : ndarray (K, d, d), optional
        F_k of :class:`SedsLayout`: Σ_x ⪰ δI + F_k; ``init`` must lie above it.
    fixed : tuple of {"weights", "means"}
        Parameters held at their values in ``init`` (bounds of L-BFGS-B).
    far : FarField, optional
        A fixed extra component taken into account by the objective; ``result.params`` holds
        the learned components only (priors summing to 1 − far.weight), see
        :func:`with_far_field`.
    max_iter : int
    tol : float
        Stalling rule: stop once J decreased by less than ``tol`` (relative to J) over the
        last ``STALL_WINDOW`` iterations. A window, unlike a per-iteration test, is not
        fooled by one short step; L-BFGS-B's own ``ftol`` is only kept as a safety net at
        1e-12.
    stage : str
        Label of the :func:`stableds._progress.report` record sent after every iteration
        (``done`` = iterations so far, ``total`` = ``max_iter``).

    Raises
    ------
    SolverError
        When L-BFGS-B stops abnormally (not a success, not the iteration limit) without
        having reached a point where the gradient is negligible, or the objective is not finite.
    """
    K, d = init.weights.shape[0], X.shape[1]
    margin = float(margin) if np.ndim(margin) == 0 else tuple(float(m) for m in margin)
    layout = SedsLayout(K, d, objective, margin, reg, far, size_scale, float(temperature),
                        None if cov_floor is None else np.asarray(cov_floor, dtype=float))
    theta0 = pack_parameters(init, layout)
    C = init.cond_cov
    bounds = None
    if fixed:
        blk = layout.blocks()
        bounds = [(None, None)] * layout.size
        for name in fixed:
            if name not in FIXABLE:
                raise ValueError(f"fixed must name parameters of {tuple(FIXABLE)}; got "
                                 f"{name!r}.")
            sl = blk[FIXABLE[name]]
            bounds[sl] = [(v, v) for v in theta0[sl]]

    def raw(t: np.ndarray) -> tuple[float, np.ndarray]:
        with np.errstate(over="ignore", invalid="ignore"):
            J, g = seds_objective(t, layout, X, X_dot)
        if not np.isfinite(J) or not np.all(np.isfinite(g)):
            return np.inf, np.zeros_like(g)
        return J, g

    J0, _ = raw(theta0)
    if not np.isfinite(J0):
        raise SolverError("SEDS objective is not finite at the initial guess.",
                          status="nonfinite", solver="L-BFGS-B")
    # The MSE is divided by its initial value so that ``tol`` is a relative decrease.
    scale = abs(J0) if objective == "mse" and J0 > 0 else 1.0

    def fun(t: np.ndarray) -> tuple[float, np.ndarray]:
        J, g = raw(t)
        return J / scale, g / scale
    theta, n_iter, status, message = theta0, 0, 0, ""
    jname = "J/J0" if scale != 1.0 else "J"
    reason = StopReason.CONVERGED
    history: list[float] = []

    def stall(intermediate_result) -> None:
        history.append(float(intermediate_result.fun))
        report(stage, n_iter + len(history), max_iter, f"{jname} = {history[-1]:.4g}")
        if len(history) > STALL_WINDOW and (history[-STALL_WINDOW - 1] - history[-1]
                                            <= tol * abs(history[-1])):
            raise StopIteration

    # L-BFGS-B may stop in a line search at the limits of floating-point precision; one
    # restart from the last point (fresh curvature memory) tells that apart from a failure.
    for _attempt in range(2):
        history.clear()
        with threadpool_limits(limits=1):  # tiny BLAS calls: threads only add overhead
            res = minimize(fun, theta, jac=True, method="L-BFGS-B", callback=stall, bounds=bounds,
                           options={"maxiter": max(max_iter - n_iter, 1),
                                    "ftol": 1e-12, "gtol": 1e-9,
                                    "maxcor": 20})
        progressed = res.fun < fun(theta)[0] - 1e-12 * max(1.0, abs(res.fun))
        theta, n_iter = res.x, n_iter + int(res.nit)
        status, message = int(res.status), str(res.message)
        reason = StopReason.MAX_ITER if status == 1 else StopReason.CONVERGED
        if status == 99:  # the stalling rule raised StopIteration: converged
            status, message = 0, f"relative decrease of J below tol over {STALL_WINDOW} iterations"
            reason = StopReason.STALLED
        if status != 2 or n_iter >= max_iter:
            break
        if not progressed:
            break
    J, g = raw(theta)
    if not np.isfinite(J):
        raise SolverError(f"SEDS optimization produced a non-finite objective ({message}).",
                          status=str(status), solver="L-BFGS-B")
    if status == 2:
        gnorm = float(np.max(np.abs(g))) / scale
        if gnorm > 1e-4:
            raise SolverError(
                f"L-BFGS-B stopped without converging: {message} (status {status}, "
                f"max |gradient| {gnorm:.3g}).", status=message, solver="L-BFGS-B")
        status = 0
    params = unpack_parameters(theta, layout, C)
    return SedsResult(params=params, value=float(J), initial_value=float(J0), n_iter=n_iter,
                      converged=status == 0, status=status, message=message,
                      margins=layout.margins_for(params.cov_x),
                      stop_reason=reason)


def drop_unused_components(result: SedsResult, X: np.ndarray, far: FarField | None, *,
                           min_responsibility: float
                           ) -> tuple[SedsResult, FarField | None, np.ndarray]:
    """Remove learned components that (almost) no training point belongs to.

    Such a component barely changes the fit (the data hardly see it) but may still own a
    region off or beside the data, where its field can be arbitrarily slow. Every remaining
    prior, the
    far field's included, is divided by 1 − π_dropped: the ratios between the remaining
    components, and so their share of each point, are unchanged; a point's field changes
    only by the dropped components' share of it (summed over the data: below
    ``min_responsibility`` each).

    Parameters
    ----------
    result : SedsResult
    X : ndarray (N, d)          scaled positions in the attractor frame
    far : FarField, optional
    min_responsibility : float  components with Σ_n γ_nk below this are dropped

    Returns
    -------
    result : SedsResult         with the kept components (at least one)
    far : FarField or None      with its weight rescaled
    kept : ndarray (K,) of bool
        Which learned components were kept (all True when none was dropped).
    """
    p = result.params
    Xt = np.ascontiguousarray(X.T)
    logN, _, _ = gaussian_log_pdf_columns(Xt[None] - p.means[:, :, None],
                                          np.linalg.cholesky(p.cov_x))
    logw = np.log(p.weights)[:, None] + logN
    if far is not None:
        logw = np.vstack([logw, (np.log(far.weight) + far.log_density(Xt))[None]])
    gamma, _ = _softmax_k(logw)
    keep = gamma[:p.n_components].sum(axis=1) >= min_responsibility
    if keep.all() or not keep.any():
        return result, far, np.ones(p.n_components, dtype=bool)
    scale = 1.0 / (1.0 - float(p.weights[~keep].sum()))
    params = SedsParams(weights=p.weights[keep] * scale, means=p.means[keep],
                        cov_x=p.cov_x[keep], A=p.A[keep], cond_cov=p.cond_cov[keep])
    if far is not None:
        far = replace(far, weight=far.weight * scale)
    return replace(result, params=params, margins=result.margins[keep]), far, keep


def with_far_field(params: SedsParams, far: FarField | None) -> SedsParams:
    """The learned components followed by the fixed far-field one (K + 1 components)."""
    if far is None:
        return params
    d = params.means.shape[1]
    eye = np.eye(d)[None]
    return SedsParams(weights=np.append(params.weights, far.weight),
                      means=np.vstack([params.means, np.zeros((1, d))]),
                      cov_x=np.concatenate([params.cov_x, far.spread ** 2 * eye]),
                      A=np.concatenate([params.A, -far.rate * eye]),
                      cond_cov=np.concatenate([params.cond_cov, far.cond_var * eye]))


# -- model selection and file form ----------------------------------------------------------
def seds_n_parameters(n_components: int, n_dims: int, objective: str) -> int:
    """Free parameters n_p counted as in the thesis (sec. 3.2.2-3.2.3).

    MSE: K(1 + 3d(d+1)) as the thesis states it; likelihood: K(1 + 2d(d+1)).
    """
    K, d = n_components, n_dims
    return K * (1 + 3 * d * (d + 1)) if objective == "mse" else K * (1 + 2 * d * (d + 1))


def seds_bic(value: float, n_points: int, n_components: int, n_dims: int, objective: str
             ) -> float:
    """Bayesian information criterion of a SEDS fit, halved as in the thesis: −log L̂ + n_p/2·log T.

    * ``"likelihood"``: J is the mean negative log-likelihood, so this is the thesis' eq. 12,
      BIC = T·J(θ) + n_p/2 · log T, exactly.
    * ``"mse"``: the MSE objective is not a log-likelihood, and T·J + n_p/2·log T (eq. 12 read
      literally) changes its verdict with the units of ẋ — on data scaled to unit RMS speed the
      residuals are implicitly given a noise variance as large as the signal and the penalty
      dominates, so K stays small whatever the fit gains. Reading the residuals as i.i.d.
      Gaussian with an unknown variance per coordinate, σ̂² = 2J/d at the optimum (J =
      1/(2T)·Σ‖e‖²), gives −log L̂ = T·d/2 · (log(2π σ̂²) + 1) and

          BIC = T·d/2 · (log(2J/d) + log 2π + 1) + n_p/2 · log T,

      which only depends on the units through a constant shared by every K (the usual
      n·log(RSS/n) + k·log n of least squares). n_p keeps the thesis' count for MSE.

    Parameters
    ----------
    value : float
        J of the fit (:func:`seds_objective`).
    n_points : int
        T, the number of training points J averages over.
    n_components, n_dims : int
    objective : {"mse", "likelihood"}
    """
    n_p = seds_n_parameters(n_components, n_dims, objective)
    penalty = 0.5 * n_p * np.log(n_points)
    if objective == "likelihood":
        return float(n_points * value + penalty)
    sigma2 = max(2.0 * float(value) / n_dims, np.finfo(float).tiny)
    return float(0.5 * n_points * n_dims * (np.log(sigma2) + LOG_2PI + 1.0) + penalty)


def joint_gaussians(params: SedsParams) -> tuple[np.ndarray, np.ndarray]:
    """Joint means (K, 2d) and covariances (K, 2d, 2d) of ``[x, ẋ]`` in the attractor frame."""
    A, S = params.A, params.cov_x
    SAt = S @ np.swapaxes(A, 1, 2)
    mean_v = np.einsum("kij,kj->ki", A, params.means)
    top = np.concatenate([S, SAt], axis=2)
    bottom = np.concatenate([np.swapaxes(SAt, 1, 2), A @ SAt + params.cond_cov], axis=2)
    return (np.concatenate([params.means, mean_v], axis=1),
            symmetrize(np.concatenate([top, bottom], axis=1)))
