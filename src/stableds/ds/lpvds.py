"""LPV-DS: a position-only mixture schedules linear systems fitted under a QLF / P-QLF.

f(x) = Σ_k γ_k(x)(A_k x + b_k) (Figueroa & Billard 2018, "A Physically-Consistent Bayesian
Non-Parametric Mixture Model for Dynamical System Learning", CoRL; Billard, Mirrazavi &
Figueroa 2022, "Learning for Adaptive and Reactive Robot Control: A Dynamical Systems
Approach", MIT Press) is learned in two decoupled steps:

1. γ_k from a Gaussian mixture fitted on the positions only (``clustering``);
2. {A_k, b_k} minimizing the demonstrations' velocity error subject to the stability
   constraints (:mod:`stableds.optim.lpv`), with b_k = −A_k x*.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np

from .._validation import (
    check_is_fitted,
    check_option,
    check_positive_float,
    check_positive_int,
    is_auto,
)
from ..demos import Demonstrations
from ..exceptions import CostError, DataError, ModelFileError
from ..math.lyapunov import StabilityCertificate, certify_linear_mixture
from ..mixture import fit_clustering
from ..mixture.gmm import CRITERIA, GROUPED_CRITERIA
from ..optim.lpv import (
    LPV_CONSTRAINTS,
    data_scales,
    estimate_sdp_cost,
    learn_lpv_parameters,
)
from .base import (
    OFF_DATA_MODES,
    LinearMixtureDS,
    check_convergent_data,
    check_spd_field,
    check_temperature,
    duration_margin,
    mixture_cache,
    mixture_gamma,
    off_data_field,
    scheduling_temperature,
    state_array,
)

__all__ = ["LPVDS", "attractor_offsets", "GAIN_BOUND", "HELDOUT_K_MAX", "BIC_K_MAX"]

#: ``margin="auto"``: the smallest scaled margin (the earlier fixed default).
MIN_SCALED_MARGIN = 0.05
#: Default ``gain_bound``: ‖A_k‖₂ ≤ GAIN_BOUND · (max demo speed / max distance to x*).
GAIN_BOUND = 5.0
#: ``k_max=None``: the cap of the ``"heldout"`` sweep (its own stopping decides K below it).
HELDOUT_K_MAX = 30
#: ``k_max=None``: the cap of the ``"bic"`` / ``"aic"`` sweeps (on trajectories they reach it).
BIC_K_MAX = 10


def attractor_offsets(A: np.ndarray, attractor: np.ndarray) -> np.ndarray:
    """b_k = −A_k x*, shape (K, d): every local system has its equilibrium at x*."""
    return -np.einsum("kij,j->ki", np.asarray(A, dtype=float), np.asarray(attractor, dtype=float))


class LPVDS(LinearMixtureDS):
    """Linear Parameter Varying DS with a QLF or P-QLF stability certificate.

    Parameters
    ----------
    constraint : {"pqlf", "qlf", "pqlf-joint"}, default "pqlf"
        ``"qlf"`` (O1): A_kᵀ + A_k ≺ 0. ``"pqlf"`` (O3): P estimated from the data first,
        then A_kᵀP + P A_k ≺ 0 (one convex SDP). ``"pqlf-joint"`` (O2): P and A_k together by
        alternating convex steps from the O3 solution. In every case b_k = −A_k x*.
    clustering : {"gmm", "pcgmm", "damm", "dpgmm"} or object with ``fit(X, X_dot)``, default "gmm"
        Step 1 (see :func:`stableds.mixture.fit_clustering`).
    n_components : int or {"bic", "aic", "heldout"}, default "bic"
        For ``clustering="gmm"``: K, or the criterion that picks it in [1, k_max]
        (:func:`stableds.mixture.gmm.fit_gmm`). ``"bic"`` / ``"aic"`` treat every sample as
        independent; on densely sampled demonstrations they keep improving up to their cap,
        which then decides K. ``"heldout"``: the likelihood of each demonstration under the
        mixture fitted without it (Smyth 2000), averaged over the demonstrations; the sweep
        stops 3 K after its maximum, well below its cap, but that K is set by how far the
        demonstrations lie from each other, and it is smaller than LPV-DS's velocities need
        (benchmarks/README.md, "Mixtures (issue 16)"). Needs Demonstrations with at least 2
        demonstrations.
    k_max : int or None, default None
        The cap of the criterion's sweep (``"gmm"``). None: ``BIC_K_MAX`` (10) for ``"bic"``
        / ``"aic"``, ``HELDOUT_K_MAX`` (30) for ``"heldout"``.
    reg_covar : float, default 1e-6
    n_init : int, default 4
        EM restarts of every K the sweep scores (``"gmm"``): with fewer, K depends on the
        seed (benchmarks/k_spread.py).
    margin : float or "auto", default "auto"
        Stability margin ε in scaled units: the certified margin is ``margin_ = ε·s_v/s_x``
        in 1/time, with s_x, s_v the rms distance to the attractor and rms speed per axis.
        It bounds the slowest decay V̇ ≤ −margin_·‖x − x*‖²; far smaller values let
        trajectories starting away from the data crawl (on LASA, 1e-3 left up to 26% of
        grid starts unconverged after 20000 steps). ``"auto"``: ε = max(``MIN_SCALED_MARGIN``,
        :func:`~stableds.ds.base.duration_margin` · s_x/s_v), i.e. a margin of at least
        0.3 / (longest demo duration), so that no direction crawls on data of any duration.
    gain_bound : float or None, default GAIN_BOUND
        c: every local system is bounded by ‖A_k‖₂ ≤ c · v_max/r_max, v_max the fastest
        demonstrated speed and r_max the largest distance of a training point to the
        attractor, so that within the data's extent no component predicts a speed above c
        times the fastest demonstration (components fitted to few points otherwise extrapolate
        off the data much faster than the demos). Raised if needed to keep ``margin``
        feasible (see :mod:`stableds.optim.lpv`); the value imposed is
        ``fit_info_["gain_bound_scaled"]`` (scaled units). ``None``: unbounded A_k.
    p_min_eig : float, default 0.1
        Smallest eigenvalue allowed for P (normalized to trace d).
    max_joint_iter : int, default 10
        Rounds of the O2 alternation.
    max_sdp_seconds : float or None, default 120
        Budget of step 2. Its time is estimated from d, K and N before it starts
        (:func:`~stableds.optim.lpv.estimate_sdp_cost`: about K^1.6·d⁴, negligible in 2-D and
        3-D, minutes from d ≈ 45); ``fit`` raises :class:`~stableds.exceptions.CostError`
        when the estimate exceeds the budget — before step 1 for the part known without K, else
        right after step 1 — with the estimate and the settings that bring it down. None
        solves whatever the estimate.
    temperature : float ≥ 1 or "auto", default "auto"
        τ of the scheduling weights γ_k ∝ (π_k N(x | μ_k, Σ_k))^(1/τ) (the mixture's posterior
        tempered as in Ueda & Nakano 1998, "Deterministic annealing EM algorithm", Neural
        Networks). Narrow components far apart relative to their widths make the posterior a
        step function along the demonstrations, and the field then turns by the angle between
        two linear systems within a fraction of a millimetre. ``"auto"`` (the default): step
        2 is solved with the posterior (τ = 1), then τ is the first of 1, 1.5, 2.25, ... at
        which the fitted field turns by at most 20° over every 1 mm step along the
        demonstrations (in their ``length_unit``; 1 % of the mean demonstration's length when
        it is not known, :func:`~stableds.ds.base.turn_step`; their own corners exempt), among
        the τ that raise the mean training velocity error by at most 5 %
        (:func:`~stableds.ds.base.scheduling_temperature`): a model that passes keeps τ = 1.
        A number: step 2 is solved with those weights; 1 is the posterior itself, as in models
        saved before this setting (``benchmarks/README.md``, "Field smoothness"). Any τ keeps
        the certificate: the weights stay convex and every A_k satisfies the QLF / P-QLF
        condition on its own.
    off_data : {"contract", "mixture"}, default "contract"
        Off the demonstrations, blend the field into ẋ = −ρ(x − x*)
        (:class:`~stableds.ds.base.OffDataField`, shared with SEDS), or keep the mixture's own
        field everywhere (files written before this setting load with "mixture").
    random_state : int, default 0

    Learned attributes
    ------------------
    weights_, means_, covariances_, A_, b_, attractor_, temperature_ : see
        :class:`LinearMixtureDS`
    P_ : ndarray (d, d)
        Lyapunov matrix (identity for QLF).
    margin_ : float
        Certified margin: max eig(A_kᵀP + P A_k) ≤ −margin_.
    labels_ : ndarray (N,)
        Step-1 cluster of each training point (not saved in model files).
    fit_info_ : dict
        Solver, status, step timings, training MSE, repaired components (not saved).
    """

    _state_attributes: ClassVar[tuple[str, ...]] = (
        LinearMixtureDS._state_attributes + ("P_", "margin_") + LinearMixtureDS.OFF_DATA_STATE)
    _legacy_params: ClassVar[dict[str, Any]] = {**LinearMixtureDS._legacy_params,
                                                "off_data": "mixture"}
    _legacy_state: ClassVar[dict[str, Any]] = {**LinearMixtureDS._legacy_state,
                                               **LinearMixtureDS.OFF_DATA_LEGACY}

    def __init__(self, *, constraint: str = "pqlf", clustering: Any = "gmm",
                 n_components: int | str = "bic", k_max: int | None = None,
                 reg_covar: float = 1e-6, n_init: int = 4, margin: float | str = "auto",
                 gain_bound: float | None = GAIN_BOUND, p_min_eig: float = 0.1,
                 max_joint_iter: int = 10, max_sdp_seconds: float | None = 120.0,
                 temperature: float | str = "auto", off_data: str = "contract",
                 random_state: int | None = 0) -> None:
        self.constraint = constraint
        self.clustering = clustering
        self.n_components = n_components
        self.k_max = k_max
        self.reg_covar = reg_covar
        self.n_init = n_init
        self.margin = margin
        self.gain_bound = gain_bound
        self.p_min_eig = p_min_eig
        self.max_joint_iter = max_joint_iter
        self.max_sdp_seconds = max_sdp_seconds
        self.temperature = temperature
        self.off_data = off_data
        self.random_state = random_state

    def _fit(self, X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray,
             demos: Demonstrations | None) -> None:
        check_option(self.constraint, "constraint", LPV_CONSTRAINTS)
        check_option(self.off_data, "off_data", OFF_DATA_MODES)
        if not is_auto(self.margin, "margin"):
            check_positive_float(self.margin, "margin")
        if self.gain_bound is not None:
            check_positive_float(self.gain_bound, "gain_bound")
        check_positive_int(self.max_joint_iter, "max_joint_iter")
        if self.max_sdp_seconds is not None:
            check_positive_float(self.max_sdp_seconds, "max_sdp_seconds")
        check_temperature(self.temperature)
        n_unique = check_convergent_data(X, X_dot, attractor, demos)
        self._check_cost(X.shape[1], None, len(X))  # the part known before K: P, one component
        margin = self.margin
        if margin == "auto":
            s_x, s_v = data_scales(X - attractor, X_dot)
            margin = max(MIN_SCALED_MARGIN,
                         duration_margin(X, X_dot, attractor, demos) * s_x / s_v)
        t0 = time.perf_counter()
        mix, criterion = self._cluster(X, X_dot, n_unique, demos)
        t1 = time.perf_counter()
        K, d = mix.means.shape
        if mix.means.shape[1] != X.shape[1] or mix.covariances.shape != (K, d, d):
            raise DataError(f"clustering returned means {mix.means.shape} and covariances "
                            f"{mix.covariances.shape}; expected (K, {X.shape[1]}) and "
                            f"(K, {X.shape[1]}, {X.shape[1]}) position components.")
        self._check_cost(d, K, len(X))
        zeros = np.zeros((K, d, d))
        try:
            # A number: step 2 is solved with those weights; "auto": with the posterior, τ
            # chosen after it (scheduling_temperature).
            tau = 1.0 if self.temperature == "auto" else float(self.temperature)
            gamma = mixture_gamma(X, mixture_cache(mix.weights, mix.means, mix.covariances,
                                                   zeros, zeros[:, :, 0], temperature=tau))
        except np.linalg.LinAlgError:
            raise DataError("clustering returned a covariance that is not positive definite; "
                            "increase reg_covar or use fewer components.") from None
        sol = learn_lpv_parameters(X - attractor, X_dot, gamma, constraint=self.constraint,
                                   margin=margin, gain_bound=self.gain_bound,
                                   p_min_eig=self.p_min_eig,
                                   max_joint_iter=self.max_joint_iter)
        t2 = time.perf_counter()
        self.P_ = sol.P
        self.margin_ = float(sol.margin)
        labels = mix.labels if mix.labels is not None else np.argmax(gamma, axis=1)
        self.labels_ = np.asarray(labels, dtype=int)
        self.fit_info_ = {"solver": sol.solver, "status": sol.status, "mse": sol.mse,
                          "repaired_components": list(sol.repaired),
                          "clustering_time_s": t1 - t0, "optimization_time_s": t2 - t1,
                          "clustering_criterion": criterion,
                          "clustering_scores": dict(mix.scores or {}), **sol.details}
        b = attractor_offsets(sol.A, attractor)
        tau = scheduling_temperature(self.temperature, X, X_dot, attractor, demos, mix.weights,
                                     mix.means, mix.covariances, sol.A, b)
        far = (off_data_field(X, X_dot, attractor, margin=self.margin_,
                              P=None if self.constraint == "qlf" else sol.P, demos=demos)
               if self.off_data == "contract" else None)
        self._set_mixture(mix.weights, mix.means, mix.covariances, sol.A, b, attractor, far,
                          temperature=tau)

    def _check_cost(self, d: int, K: int | None, n: int) -> None:
        """Refuse a step 2 whose estimated time exceeds ``max_sdp_seconds`` (K None: the lower
        bound K = 1, checked before the clustering)."""
        if self.max_sdp_seconds is None:
            return
        limit = float(self.max_sdp_seconds)
        cost = estimate_sdp_cost(d, K or 1, n, constraint=self.constraint,
                                 max_joint_iter=self.max_joint_iter)
        if cost.seconds <= limit:
            return
        fixes = []
        fits = [k for k in range(1, (K or 1)) if estimate_sdp_cost(
            d, k, n, constraint=self.constraint, max_joint_iter=self.max_joint_iter
        ).seconds <= limit]
        if fits:
            fixes.append(f"fewer components (n_components={fits[-1]})")
        if self.constraint != "qlf" and estimate_sdp_cost(d, K or 1, n, constraint="qlf"
                                                          ).seconds <= limit:
            fixes.append("constraint='qlf' (no P estimation)")
        d_max = int((limit / max(cost.seconds, 1e-300)) ** 0.25 * d)
        fixes.append(f"fewer dimensions (about {max(d_max, 1)}-D or less, e.g. by PCA)")
        what = f"K={K}" if K is not None else "K ≥ 1"
        raise CostError(
            f"LPV-DS (constraint={self.constraint!r}) on {d}-D data with {what}: step 2 is "
            f"estimated at ~{cost.seconds:.0f} s CPU (P estimation {cost.p_seconds:.0f} s + A "
            f"step {cost.a_seconds:.0f} s for {cost.n_unknowns:,} unknowns; the time grows "
            f"about as K^1.6·d⁴), above max_sdp_seconds={limit:g}. Use "
            f"{', or '.join(fixes)}; or pass max_sdp_seconds=None to solve anyway.")

    def _cluster(self, X: np.ndarray, X_dot: np.ndarray, n_unique: int,
                 demos: Demonstrations | None) -> tuple[Any, str | None]:
        """Step 1's mixture, and the criterion that picked its K (None: K was given)."""
        if isinstance(self.clustering, str) and self.clustering == "gmm":
            criterion = self.n_components
            groups = None
            if isinstance(criterion, str):
                check_option(criterion, "n_components", CRITERIA)
                if criterion in GROUPED_CRITERIA:
                    if demos is None or demos.n_demos < 2:
                        raise DataError(
                            f"n_components={criterion!r} holds out whole demonstrations and "
                            "needs Demonstrations with at least 2 of them; got "
                            f"{'stacked arrays' if demos is None else '1 demonstration'}. "
                            "Use n_components='bic' or a number.")
                    groups = demos.demo_ids
            if self.k_max is None:
                k_max = HELDOUT_K_MAX if criterion in GROUPED_CRITERIA else BIC_K_MAX
            else:
                k_max = check_positive_int(self.k_max, "k_max")
            k_max = min(k_max, max(1, n_unique // (X.shape[1] + 1)))
            mix = fit_clustering("gmm", X, X_dot, random_state=self.random_state,
                                 n_components=criterion, k_max=k_max, groups=groups,
                                 reg_covar=self.reg_covar, n_init=self.n_init)
            return mix, criterion if isinstance(criterion, str) else None
        return fit_clustering(self.clustering, X, X_dot, random_state=self.random_state), None

    def _check_state(self) -> None:
        super()._check_state()
        check_option(self.constraint, "constraint", LPV_CONSTRAINTS)
        d = self.attractor_.shape[0]
        state_array(self, "P_", shape=(d, d))
        check_spd_field(self, "P_")
        margin = float(state_array(self, "margin_", shape=()))
        if margin < 0:
            raise ModelFileError(f"LPVDS field 'margin_' must be ≥ 0; got {margin!r}. The file "
                                 "was edited or is corrupted.")

    def stability_certificate(self) -> StabilityCertificate:
        """QLF / P-QLF conditions recomputed from A_, b_, attractor_, P_ with numpy.

        Returns
        -------
        StabilityCertificate
            ``kind="qlf"`` (P = I) for ``constraint="qlf"``, else ``"pqlf"``; per-component
            max eig(A_kᵀP + P A_k), min eig(P), the margin and max‖b_k + A_k x*‖.
        """
        check_is_fitted(self, self._state_attributes)
        P = None if self.constraint == "qlf" else np.asarray(self.P_, dtype=float)
        return certify_linear_mixture(*self.field_systems(), self.attractor_, P=P,
                                      margin=float(self.margin_))

    def lyapunov_matrix(self) -> np.ndarray:
        """P of V(x) = (x − x*)ᵀP(x − x*), shape (d, d)."""
        check_is_fitted(self, self._state_attributes)
        return np.array(self.P_, dtype=float)
