"""SEDS: the Stable Estimator of Dynamical Systems (Khansari-Zadeh & Billard 2011, "Learning
Stable Nonlinear Dynamical Systems With Gaussian Mixture Models", IEEE T-RO)."""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np
from threadpoolctl import threadpool_limits

from .._validation import (
    as_float_array,
    check_is_fitted,
    check_option,
    check_positive_float,
    check_positive_int,
    is_auto,
)
from ..demos import MAX_FIT_SAMPLES, Demonstrations
from ..exceptions import ConvergenceWarning, DataError, ModelFileError, SolverError
from ..math.gaussian import gmm_log_likelihood
from ..math.lyapunov import StabilityCertificate, certify_linear_mixture
from ..mixture.gmm import fit_gmm
from ..optim.seds import (
    OBJECTIVES,
    FarField,
    SedsParams,
    SedsResult,
    component_margins,
    drop_unused_components,
    feasible_initial_guess,
    floored_initial_guess,
    joint_gaussians,
    seds_bic,
    solve_seds,
    with_far_field,
)
from .base import (
    OFF_DATA_MODES,
    LinearMixtureDS,
    check_convergent_data,
    check_spd_field,
    check_temperature,
    duration_margin,
    mixture_cache,
    mixture_velocity,
    off_data_field,
    scheduling_temperature,
    smoothest_field,
    state_array,
    turn_step,
)

#: ``margin="auto"``: set-wide margin ε = AUTO_MARGIN[objective] · (RMS velocity / RMS
#: position spread), a contraction floor of 0.5 % (MSE) or 1.5 % (likelihood) of the
#: demonstrations' own rate, raised per component in proportion to the component's own rate
#: and size (see the class docstring).
AUTO_MARGIN = {"mse": 0.005, "likelihood": 0.015}
#: ``far_field=True``: prior weight of the fixed far-field component ...
FAR_WEIGHT = 1e-6
#: ... and its spread, in RMS distances of the data to the attractor.
FAR_SPREAD = 10.0
#: ``margin="auto"``: margins grow with the component's size (see ``SedsLayout.size_scale``).
SIZE_MARGIN = 1.0
#: Learned components that fewer than this many training points (in summed responsibility)
#: belong to are dropped after the solve (see ``optim.seds.drop_unused_components``) ...
MIN_RESPONSIBILITY = 1e-3
#: ... and, with the solve continued on the components kept, those that this share of the
#: training points does not reach (``margin="auto"`` only, see the class docstring).
MIN_RESPONSIBILITY_SHARE = 0.01
#: ``margin="auto"``: κ of the rate floor λ₀ = κ / T (:func:`~stableds.ds.base.duration_margin`,
#: T the longest demonstration's duration) per objective. For MSE lower than LPV-DS'
#: ``RATE_PER_DURATION`` = 0.3, since the floor binds on every component whose data move
#: sideways or away from the target, at a cost in velocity accuracy. Its value: halved from
#: the fourth session's 0.1 while every grid start of the development shapes and of the
#: RoboTasks recordings still arrives within 3 T (at 0.05 the slowest, LASA Sharpc, takes
#: 2.8 T: a component moving sideways carries it in at the floor; below 0.05 the velocity
#: error no longer falls, BendedLine ė 0.303 → 0.298 at 0.03). The floor binds only on the
#: sideways and outward components' own neighbourhood: the components that head for the
#: target, or sit where the demos start at rest, have their own higher floor
#: (``SEDS_INWARD_RATE_PER_DURATION``), and starts away from the data are carried by the
#: off-data field. The likelihood, which does not see the field, keeps 0.3 (at 0.1 its grid
#: starts on LASA BendedLine's outward stroke no longer arrive; ``benchmarks/README.md``,
#: "Time to target (issue 14)") ...
SEDS_RATE_PER_DURATION = {"mse": 0.05, "likelihood": 0.3}
#: ... and the floor of components whose data head straight for the target (see
#: ``optim.seds.component_margins``), in between with the cosine of their mean velocity to
#: the direction of the target (for the likelihood the same as the set-wide floor).
SEDS_INWARD_RATE_PER_DURATION = {"mse": 0.6, "likelihood": 0.3}
#: ... and the floor of components whose data move straight away from the target, in between
#: with the cosine's negative (for MSE the set-wide floor). A QLF field cannot follow data
#: that move away from x*; the likelihood then parks the component's contraction along them
#: at the floor, and a start that joins them runs back along them at that rate (LASA
#: BendedLine's outward stroke, 987 points at 0.3 / T: 5.1 T to the target). Its value: the
#: smallest of 0.6, 0.9, 1.2 with which every BendedLine grid start arrives within 3 T
#: (3.08, 2.79, 2.12 T; a higher value costs more velocity accuracy where the data move
#: away, ``benchmarks/README.md``, "Time to target (issue 14)"). MSE does not need it: its
#: field turns sideways there.
SEDS_OUTWARD_RATE_PER_DURATION = {"mse": 0.05, "likelihood": 0.9}
#: ``covariance_floor="auto"`` with ``temperature="auto"`` (MSE): when the fitted field
#: fails the turn check, the solve is
#: continued from it with every Σ_x floored at (c·h)² I, h the check's step
#: (:func:`~stableds.ds.base.turn_step`, 1 mm), for each (c, held parameters) of this ladder
#: in turn, first with every parameter free, then with the means and priors held at the
#: fit's (which keeps the optimizer from moving the components apart to sharpen the switches
#: again); the first that passes within the error budget is kept (see the class docstring).
SMOOTH_FLOORS = ((1.0, ()), (2.0, ()), (2.0, ("weights", "means")),
                 (3.0, ("weights", "means")), (4.0, ("weights", "means")))
#: Settings of ``covariance_floor``.
COVARIANCE_FLOORS = ("none", "auto")
#: Settings accepted as ``n_components`` besides an int.
K_RULES = ("max", "bic")
#: BIC sweep over K stops after the criterion rose this many times in a row.
SELECT_PATIENCE = 3


class SEDS(LinearMixtureDS):
    """SEDS: regression on a GMM of ``[x, ẋ]`` fitted under stability constraints.

    The field is Gaussian mixture regression on the joint mixture, ẋ = Σ_k γ_k(x)(A_k x + b_k)
    with A_k = Σ^k_ẋx (Σ^k_x)⁻¹ and b_k = μ^k_ẋ − A_k μ^k_x, fitted under the SEDS constraints
    (a) b_k = −A_k x*, (b) A_k + A_kᵀ ⪯ −ε_k I, (c) Σ_k ≻ 0, (d) 0 < π_k ≤ 1, (e) Σ_k π_k = 1
    [1]_, which make V(x) = ‖x − x*‖² a Lyapunov function: the model converges to x* from every
    start (certificate kind ``"qlf"``, recomputed from the stored parameters).

    Parameters
    ----------
    n_components : int, "max" or "bic", default "max"
        A fixed K, the largest K of ``k_range`` the data support, or K chosen by BIC. "max"
        fits the velocities best; "bic" picks about half as many components, which reach the
        target sooner from starts away from the demonstrations but fit them less closely
        (``benchmarks/README.md``, "Time to target (issue 14)").
    k_range : tuple of two ints, default (1, 16)
        Smallest and largest K for "max" and "bic" (the upper end is lowered to what the data
        support: 2d + 1 points per component).
    objective : {"mse", "likelihood"}, default "mse"
        Mean squared velocity error of the regression, or mean negative log-likelihood of the
        joint mixture.
    margin : float or "auto", default "auto"
        Stability margin in the data's units (1/time): every A_k + A_kᵀ ⪯ −ε I. ``"auto"``
        uses ε = max(``AUTO_MARGIN[objective]`` · RMS(ẋ) / RMS-spread(x), κ / T), T the longest
        demo duration and κ = ``SEDS_RATE_PER_DURATION[objective]`` (0.05 for MSE, 0.3 for
        the likelihood; :func:`~stableds.ds.base.duration_margin`), a guaranteed rate of at
        least κ / T,
        raised per component (see Notes); a float gives every component that margin.
    max_iter : int, default 2000
        L-BFGS-B iterations of the chosen K in total (and of the continued solve after the
        1 % rule drops components, see Notes); a cap, not the stopping rule (a
        ConvergenceWarning when it stops the solver, ``fit_info_["stop_reason"]`` "max_iter").
    tol : float, default 5e-4
        The stopping rule: the fit has converged ("stalled") when J decreased by less than this
        fraction of J over the last ``STALL_WINDOW`` = 25 iterations (at most 2e-5 per
        iteration). A looser rule (1e-3) costs accuracy: it stops while J still falls by a few
        per cent over the next hundreds of iterations.
    select_iter : int, default 100
        Iterations per candidate K during BIC selection.
    select_points : int, default 1000
        About this many points (every m-th) are used to score the candidate K.
    reg_covar : float, default 1e-4
        Covariance floor δ on the scaled data (Σ_x ⪰ δI, C ⪰ δI) and EM's regularization.
    n_init : int, default 1
        EM restarts used for the initial guess.
    far_field : bool, default True
        Add the fixed far-field component (see Notes).
    temperature : float ≥ 1 or "auto", default "auto"
        τ of the scheduling weights γ_k ∝ (π_k N(x | k))^(1/τ) (see
        :class:`~stableds.ds.lpvds.LPVDS`); it keeps the certificate (each A_k is certified on
        its own). A number: the MSE objective is measured with these weights (the likelihood
        does not see them). ``"auto"``: applied after the solve, the smallest τ that passes
        the turn check within the 5 % training-error budget
        (:func:`~stableds.ds.base.scheduling_temperature`); the solve fits the components to
        the untempered posterior, so the budget mostly keeps τ = 1 (``covariance_floor``
        smooths inside the solve). (Re-solving at a τ does not smooth the
        field: tempering equals the plain posterior of (π'_k, τΣ_k), so the fit narrows Σ_k
        by about 1/τ and the switches come back; ``benchmarks/README.md``, "SEDS: why the
        defaults".)
    covariance_floor : {"none", "auto"}, default "none"
        ``"auto"`` (MSE, with ``temperature="auto"``): a fit whose field fails the turn
        check (no 1 mm step along a demonstration may turn it by more than 20°,
        :func:`~stableds.ds.base.smoothest_field`) is solved again under a floor on every
        Σ_x, the first of ``SMOOTH_FLOORS`` that passes within the 5 % training-error budget
        (see Notes); a fit that passes keeps its solve. Not the default: on the 30 LASA
        shapes it passes the turn check but raises the mean ė past the 5 % accuracy budget
        and slows the demo starts of CShape to 3.7 T (``benchmarks/README.md``, "Field
        smoothness").
    off_data : {"contract", "mixture"}, default "contract"
        Off the demonstrations, blend the field into ẋ = −ρ(x − x*)
        (:class:`~stableds.ds.base.OffDataField`, shared with LPV-DS), or keep the mixture's
        own field everywhere (files written before this setting load with "mixture").
    random_state : int, default 0
        Seed of the EM initialization.

    Attributes
    ----------
    margin_ : float
        The set-wide margin ε, data units.
    margins_ : ndarray (K',)
        ε_k ≥ ε per component: A_k + A_kᵀ ⪯ −ε_k I.
    far_field_ : bool
        Whether the last component is the fixed far field.
    joint_means_ : ndarray (K', 2d)
    joint_covariances_ : ndarray (K', 2d, 2d)
        The joint GMM, data units; K' = K + 1 with the far field, else K, the same rows as
        ``weights_``, ``A_``, ...
    objective_value_ : float
        J of the returned model on the training data, data units.
    n_iter_ : int
    converged_ : bool
    fit_info_ : dict
        How the solver stopped (not saved): ``n_iter``, ``stop_reason`` (a
        :class:`stableds.optim.seds.StopReason`: ``"stalled"`` by the stalling rule of ``tol``,
        ``"converged"`` by L-BFGS-B's own test, ``"max_iter"``, the only one that warns),
        ``message`` and ``objective_value``.
    bic_scores_ : dict {K: BIC}
        Scores of the K swept (selection fits, scaled data); empty unless
        ``n_components="bic"``.

    Notes
    -----
    *Solver.* The constraints hold by construction through an exact reparametrization
    (:mod:`stableds.optim.seds`) that reaches every feasible mixture up to the floors δ and ε,
    so the unconstrained L-BFGS-B problem with analytic gradients is the SEDS problem. It runs
    in the attractor frame on data divided by one scalar per block (which keeps A + Aᵀ ≺ 0
    invariant), from EM made feasible by :func:`~stableds.optim.seds.feasible_initial_guess`.

    *Choosing K.* ``"max"``: the constraints hold for every K, so extra components cannot cost
    stability, and one fit is cheaper than a sweep. ``"bic"`` fits K = k_min, k_min + 1, ...
    for ``select_iter`` iterations on a thinned copy of the data, scores them with
    :func:`~stableds.optim.seds.seds_bic` (for MSE a unit-free form, see there), stops after
    ``SELECT_PATIENCE`` rises in a row and refits the best K on all points.

    *Margins.* ε/2 is the slowest contraction rate the certificate guarantees, so the margin
    trades accuracy (components whose data move tangentially or outwards sit at it) against
    how fast regions without data are left. ``"auto"`` raises it per component,
    ε_k = ε · max(1, ρ_k / ρ) · (1 + tr Σ_k / (d s²)) with ρ_k the component's RMS speed over
    its RMS distance to x*, ρ the same for all data and s their RMS spread
    (:func:`~stableds.optim.seds.component_margins`): a component that is fast for its
    distance, or wide, must contract faster, so none lays a slow field over the space around
    the data. For MSE the base ε itself rises from the set-wide floor κ / T towards
    ``SEDS_INWARD_RATE_PER_DURATION["mse"]`` / T = 0.6 / T with the cosine between the
    component's mean velocity and the direction to x* (none for components moving sideways
    or away): the
    floor costs velocity accuracy only where the data do not head for the target, and it
    governs the components fitted to slow data (demonstrations starting or pausing at rest),
    whose field otherwise carries starts beside the demonstrations in at the floor. For the
    likelihood the base rises instead towards ``SEDS_OUTWARD_RATE_PER_DURATION["likelihood"]``
    / T = 0.9 / T with the cosine's negative: a QLF field cannot follow data that move away
    from x*, and the likelihood, which only fits the data, parks such a component's
    contraction along them at the floor, where a start that joins them runs back against
    them (the MSE objective turns its field sideways there instead).
    Components that fewer than ``MIN_RESPONSIBILITY_SHARE`` (1 %) of the training points
    belong to (summed responsibility) are dropped after the solve, and the solve continues on
    the others (up to ``max_iter`` more iterations), which refits the points they held:
    such a component is not pinned by the data, and its tail can own the space beside them
    (LASA Line: a component of 11 points beyond the demonstrations' starts held grid starts
    2–3 mm beside them at its margin). This applies to the MSE objective with K chosen by a
    rule ("max", "bic") and ``margin="auto"``; otherwise only the components below
    ``MIN_RESPONSIBILITY`` points are dropped, and the solve is not continued (for the
    likelihood, whose many narrow components hold few points each, dropping them cost
    accuracy on LASA BendedLine).

    *Far field.* Far from the data GMR follows the slowest-decaying component. With
    ``far_field=True`` one more, fixed component (prior ``FAR_WEIGHT``, mean x*,
    Σ_x = (``FAR_SPREAD`` · R)² I with R the RMS distance of the data to x*, A_0 = −ρI, hence
    b_0 = 0) turns the field into ẋ = −ρ(x − x*) beyond the demonstrations and leaves (a)-(e)
    and the certificate untouched. The MSE objective sees it during the optimization; for the
    likelihood it is appended afterwards, since a broad fixed component inside the likelihood
    is an outlier floor under which the fit gives up points. ``n_components_`` counts the
    learned components only.

    *Off the demonstrations* (``off_data="contract"``, :class:`~stableds.ds.base.OffDataField`,
    the same blend as LPV-DS'). The far-field component above only governs starts many data
    sizes away; closer in, a start between or beside the demonstrations is carried by
    whichever learned components reach there, at their margin if they contract slowly in that
    direction. After the fit the field is blended, with a weight β(x) that is ≈ 0 within a
    tube around the training points (its width proportional to the distance to x*) and → 1
    outside it, into ẋ = −ρ(x − x*), ρ the data's rate: the fit on the demonstrations is
    unchanged and the certificate covers the blend (its A_0 is one more system of the QLF
    check).

    *Smoothness* (``covariance_floor="auto"``, ``temperature="auto"``, MSE). The field's
    sharp turns sit where the responsibilities switch from one narrow component to the next
    within a step, a switch over a length of about 4σ²/Δμ (σ the widths across the switch,
    Δμ the means' spacing).
    When the fit fails the turn check, the solve is continued from it with Σ_x ⪰ (c·h)² I, h
    the check's step (1 mm; :func:`~stableds.ds.base.turn_step`), for the (c, held) of
    ``SMOOTH_FLOORS`` in turn: c = 1 and 2 with every parameter free, then c = 2, 3, 4 with
    the means and priors held at the fit's, since a free solve moves the means apart to make
    the switch sharp again (:func:`~stableds.optim.seds.floored_initial_guess`,
    ``solve_seds(cov_floor=, fixed=)``). The first within the error budget that passes is
    kept; where none passes, the one with the fewest failing steps. The certificate does
    not depend on Σ_x, so every floor keeps it.

    The measurements behind these rules and the variants that were tried and rejected are in
    ``benchmarks/README.md`` ("SEDS on the 26 single-pattern LASA shapes", "SEDS: why the
    defaults").

    References
    ----------
    .. [1] S. M. Khansari-Zadeh and A. Billard, "Learning Stable Nonlinear Dynamical Systems
       With Gaussian Mixture Models", IEEE Transactions on Robotics 27(5), 943-957, 2011.
    .. [2] A. Billard, S. Mirrazavi and N. Figueroa, "Learning for Adaptive and Reactive Robot
       Control: A Dynamical Systems Approach", MIT Press, 2022.
    .. [3] "Robust Guidance of Robotic Manipulators based on Stable-Estimator for Dynamical
       Systems", MSc thesis, Politecnico di Milano: the objectives (eqs. 9, 13), the BIC
       (eq. 12) and the parameter counts (secs. 3.2.2-3.2.3) used here.
    """

    _state_attributes: ClassVar[tuple[str, ...]] = LinearMixtureDS._state_attributes + (
        "margin_", "margins_", "far_field_", "joint_means_", "joint_covariances_",
        "objective_value_", "n_iter_", "converged_", "bic_scores_"
    ) + LinearMixtureDS.OFF_DATA_STATE
    _legacy_params: ClassVar[dict[str, Any]] = {**LinearMixtureDS._legacy_params,
                                                "off_data": "mixture"}
    _legacy_state: ClassVar[dict[str, Any]] = {**LinearMixtureDS._legacy_state,
                                               **LinearMixtureDS.OFF_DATA_LEGACY}

    def __init__(self, *, n_components: int | str = "max", k_range: tuple[int, int] = (1, 16),
                 objective: str = "mse", margin: float | str = "auto", max_iter: int = 2000,
                 tol: float = 5e-4, select_iter: int = 100, select_points: int = 1000,
                 reg_covar: float = 1e-4, n_init: int = 1, far_field: bool = True,
                 temperature: float | str = "auto", covariance_floor: str = "none",
                 off_data: str = "contract", random_state: int | None = 0) -> None:
        self.n_components = n_components
        self.k_range = k_range
        self.objective = objective
        self.margin = margin
        self.max_iter = max_iter
        self.tol = tol
        self.select_iter = select_iter
        self.select_points = select_points
        self.reg_covar = reg_covar
        self.n_init = n_init
        self.far_field = far_field
        self.temperature = temperature
        self.covariance_floor = covariance_floor
        self.off_data = off_data
        self.random_state = random_state

    def fit(self, X: Demonstrations | Any, y: Any = None, *, attractor: Any = None,
            progress: Any = None, max_samples: int | None = MAX_FIT_SAMPLES) -> SEDS:
        """Learn the model (see :meth:`DynamicalSystem.fit`).

        When ``X`` is a :class:`Demonstrations` and ``attractor`` is not given, the
        attractor is ``X.attractor``; when it was inferred (not given to
        ``Demonstrations.from_arrays`` nor read from the file) it is only trusted when the demos'
        last points lie close together: their largest distance from their mean must not exceed
        ``stableds.ds.base.ATTRACTOR_SPREAD`` (10 %) of the diagonal of the data's bounding box.

        Raises
        ------
        DataError
            No attractor can be inferred, or K exceeds what the data support.
        SolverError
            L-BFGS-B failed, or the fitted model does not pass its stability certificate.
        """
        return super().fit(X, y, attractor=attractor, progress=progress,
                           max_samples=max_samples)

    def _fit(self, X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray,
             demos: Demonstrations | None) -> None:
        objective = check_option(self.objective, "objective", OBJECTIVES)
        if not isinstance(self.far_field, (bool, np.bool_)):
            raise TypeError(f"far_field must be True or False; got {self.far_field!r}.")
        check_option(self.off_data, "off_data", OFF_DATA_MODES)
        check_option(self.covariance_floor, "covariance_floor", COVARIANCE_FLOORS)
        if not is_auto(self.margin, "margin"):
            check_positive_float(self.margin, "margin")
        reg = check_positive_float(self.reg_covar, "reg_covar")
        max_iter = check_positive_int(self.max_iter, "max_iter")
        check_positive_int(self.select_iter, "select_iter")
        check_positive_int(self.select_points, "select_points")
        tol = check_positive_float(self.tol, "tol")
        check_temperature(self.temperature)
        check_convergent_data(X, X_dot, attractor, demos)
        n, d = X.shape
        candidates = _candidate_ks(self.n_components, self.k_range, n, d)
        sx = float(np.sqrt(np.mean(np.var(X, axis=0)))) or 1.0
        sv = float(np.sqrt(np.mean(X_dot ** 2))) or 1.0
        E, V = (X - attractor) / sx, X_dot / sv
        far = self._far_field(E)
        # ε on the scaled A_s = (sx/sv)A; the small extra keeps the certificate's ≤ −ε
        # comparison safe from rounding.
        if self.margin == "auto":
            data_rate = AUTO_MARGIN[objective] * sv / sx
            eps = max(data_rate, duration_margin(
                X, X_dot, attractor, demos, rate_per_duration=SEDS_RATE_PER_DURATION[objective]))
            eps_in = max(data_rate, duration_margin(
                X, X_dot, attractor, demos,
                rate_per_duration=SEDS_INWARD_RATE_PER_DURATION[objective]))
            eps_out = max(data_rate, duration_margin(
                X, X_dot, attractor, demos,
                rate_per_duration=SEDS_OUTWARD_RATE_PER_DURATION[objective]))
        else:
            eps = eps_in = eps_out = float(self.margin)
        self.margin_ = eps
        eps_s = tuple(e * sx / sv * (1.0 + 1e-6) for e in (eps, eps_in, eps_out))
        solve_far = far if objective == "mse" else None
        # A number τ: the MSE is fitted with the scheduling weights the model is used with.
        tau = float(self.temperature) if objective == "mse" and not isinstance(
            self.temperature, str) else 1.0
        with threadpool_limits(limits=1):
            result, scores, n_iter, margins = self._select_and_solve(
                E, V, candidates, objective, eps_s, reg, max_iter, tol, solve_far, tau)
            if self.margin == "auto" and objective == "mse" and isinstance(self.n_components,
                                                                          str):
                result, solve_far, n_iter, margins = self._drop_and_resolve(
                    result, E, V, solve_far, margins, objective, reg, max_iter, n_iter, tol,
                    tau)
        if objective == "mse":
            far = solve_far
            if self.temperature == "auto" and self.covariance_floor == "auto":
                result, n_iter = self._smoothed(result, far, E, V, margins, reg, max_iter, tol,
                                                n_iter, X, X_dot, attractor, sx, sv, demos)
        if objective == "likelihood" and far is not None:
            # Appended after the solve: the learned priors make room for it (Σ π = 1).
            p = result.params
            result = replace(result, params=replace(p, weights=p.weights * (1.0 - far.weight)))
        result, far, _ = drop_unused_components(result, E, far,
                                                min_responsibility=MIN_RESPONSIBILITY)
        best = result.params.n_components
        if not result.converged:
            warnings.warn(
                f"SEDS (K={best}) reached max_iter={max_iter} before converging "
                f"(L-BFGS-B status {result.status}: {result.message}); increase max_iter.",
                ConvergenceWarning, stacklevel=3)
        self.bic_scores_ = scores if len(candidates) > 1 else {}
        self._store(result, far, X, X_dot, attractor, sx, sv, objective, n_iter, demos)
        cert = self.stability_certificate()
        if not cert.holds:
            raise SolverError(f"SEDS produced a model that fails its certificate: {cert.message}",
                              status="certificate_failed", solver="L-BFGS-B")

    def _smoothed(self, result: SedsResult, far: FarField | None, E: np.ndarray,
                  V: np.ndarray, margins: np.ndarray | float, reg: float, max_iter: int,
                  tol: float, n_iter: int, X: np.ndarray, X_dot: np.ndarray,
                  attractor: np.ndarray, sx: float, sv: float,
                  demos: Demonstrations | None) -> tuple[SedsResult, int]:
        """The fit, or its continuation under the first covariance floor of ``SMOOTH_FLOORS``
        whose field passes the turn check within the error budget
        (:func:`~stableds.ds.base.smoothest_field`; a fit that passes is returned unchanged
        and nothing is solved again). Returns the result and the iterations so far."""
        iters = [n_iter]

        def candidates():
            yield result, mixture_cache(*_mixture(result, far, attractor, sx, sv))
            step = turn_step([np.asarray(p, dtype=float) for p in demos.positions],
                             demos.length_unit) / sx
            K, d = result.params.means.shape
            for c, held in SMOOTH_FLOORS:
                floor = (c * step) ** 2
                init = floored_initial_guess(result.params, floor, margins, reg,
                                             self._size_scale())
                current = solve_seds(E, V, init, objective="mse", margin=margins, reg=reg,
                                     max_iter=max_iter, tol=tol, far=far,
                                     size_scale=self._size_scale(),
                                     cov_floor=np.broadcast_to(floor * np.eye(d), (K, d, d)),
                                     fixed=held, stage=f"SEDS smoothing, floor {c:g} steps")
                iters[0] += current.n_iter
                yield current, mixture_cache(*_mixture(current, far, attractor, sx, sv))
        # without paths smoothest_field returns the fit and builds no candidate
        return smoothest_field(candidates(), X, X_dot, attractor, demos,
                               default=result), iters[0]

    def _drop_and_resolve(self, result: SedsResult, E: np.ndarray, V: np.ndarray,
                          far: FarField | None, margins: np.ndarray | float, objective: str,
                          reg: float, max_iter: int, n_iter: int, tol: float, tau: float = 1.0
                          ) -> tuple[SedsResult, FarField | None, int, np.ndarray | float]:
        """Drop the components that fewer than ``MIN_RESPONSIBILITY_SHARE`` of the points
        belong to and continue the solve on the others (a new problem, K smaller: up to
        ``max_iter`` more iterations), so that the points they held are refitted. Returns the
        result, the far field, the iterations so far and the kept components' margins."""
        n = E.shape[0]
        kept_result, kept_far, kept = drop_unused_components(
            result, E, far, min_responsibility=max(MIN_RESPONSIBILITY,
                                                   MIN_RESPONSIBILITY_SHARE * n))
        if kept.all():
            return result, far, n_iter, margins
        margins = margins if np.ndim(margins) == 0 else np.asarray(margins)[kept]
        more = solve_seds(E, V, kept_result.params, objective=objective, margin=margins,
                          reg=reg, max_iter=max_iter, tol=tol,
                          far=kept_far, size_scale=self._size_scale(), temperature=tau,
                          stage=f"SEDS K={kept_result.params.n_components}")
        return more, kept_far, n_iter + more.n_iter, margins

    def _select_and_solve(self, E: np.ndarray, V: np.ndarray, candidates: list[int],
                          objective: str, eps_s: tuple[float, ...], reg: float, max_iter: int,
                          tol: float, far: FarField | None, tau: float = 1.0
                          ) -> tuple[SedsResult, dict[int, float], int, np.ndarray | float]:
        """Score K in increasing order by BIC on a thinned copy, finish the chosen K on all data.

        Each candidate gets EM + the feasible transform + ``select_iter`` iterations on every
        m-th point (about ``select_points`` of them; J is a mean, which the thinned smooth
        trajectories estimate closely) and is scored by :func:`seds_bic` with T the full count.
        The sweep stops once the criterion has risen ``SELECT_PATIENCE`` times in a row. The
        chosen fit is then continued on all points up to ``max_iter`` iterations in total.
        """
        n, d = E.shape
        if len(candidates) == 1:
            k = candidates[0]
            gmm = fit_gmm(np.hstack([E, V]), k, reg_covar=reg, n_init=self.n_init,
                          random_state=self.random_state)
            margins = self._margins(gmm, eps_s)
            init = feasible_initial_guess(gmm.weights, gmm.means, gmm.covariances, margins, reg,
                                          self._size_scale())
            result = solve_seds(E, V, init, objective=objective, margin=margins, reg=reg,
                                max_iter=max_iter, tol=tol, far=far, size_scale=self._size_scale(),
                                temperature=tau, stage=f"SEDS K={k}")
            return result, {}, result.n_iter, margins
        step = _thinning_step(n, d, candidates[-1], self.select_points)
        Es, Vs = E[::step], V[::step]
        budget = min(self.select_iter, max_iter)
        fits: dict[int, SedsResult] = {}
        margins: dict[int, np.ndarray | float] = {}
        scores: dict[int, float] = {}
        rises = 0
        for k in candidates:
            gmm = fit_gmm(np.hstack([Es, Vs]), k, reg_covar=reg, n_init=self.n_init,
                          random_state=self.random_state)
            margins[k] = self._margins(gmm, eps_s)
            init = feasible_initial_guess(gmm.weights, gmm.means, gmm.covariances, margins[k],
                                          reg, self._size_scale())
            fits[k] = solve_seds(Es, Vs, init, objective=objective, margin=margins[k], reg=reg,
                                 max_iter=budget, tol=tol, far=far, size_scale=self._size_scale(),
                                 temperature=tau, stage=f"SEDS BIC selection K={k}")
            scores[k] = seds_bic(fits[k].value, n, k, d, objective)
            rises = rises + 1 if len(scores) > 1 and scores[k] > scores[k - 1] else 0
            if rises >= SELECT_PATIENCE:
                break
        best = min(scores, key=scores.get)
        n_iter = fits[best].n_iter
        result = fits[best]
        if step > 1 or not result.converged:
            result = solve_seds(E, V, result.params, objective=objective, margin=margins[best],
                                reg=reg, max_iter=max(max_iter - n_iter, 1), tol=tol,
                                far=far, size_scale=self._size_scale(), temperature=tau,
                                stage=f"SEDS K={best}")
            n_iter += result.n_iter
        return result, scores, n_iter, margins[best]

    def _margins(self, gmm: Any, eps_s: tuple[float, ...]) -> np.ndarray | float:
        """The solve's margins on the scaled data from the set-wide floor and the floors of
        components whose data move straight to / away from the target, ``eps_s``."""
        if self.margin != "auto":
            return eps_s[0]
        return component_margins(gmm.means, gmm.covariances, eps_s[0], inward=eps_s[1],
                                 outward=eps_s[2])

    def _size_scale(self) -> float:
        return SIZE_MARGIN if self.margin == "auto" else 0.0

    def _far_field(self, E: np.ndarray) -> FarField | None:
        """The fixed far-field component on the scaled data, or None when switched off."""
        if not self.far_field:
            return None
        reach = max(1.0, float(np.sqrt(np.mean(np.sum(E ** 2, axis=1)))))
        return FarField(weight=FAR_WEIGHT, spread=FAR_SPREAD * reach, rate=1.0, cond_var=1.0)

    def _store(self, result: SedsResult, far: FarField | None, X: np.ndarray,
               X_dot: np.ndarray, attractor: np.ndarray, sx: float, sv: float, objective: str,
               n_iter: int, demos: Demonstrations | None = None) -> None:
        p: SedsParams = with_far_field(result.params, far)
        d = attractor.shape[0]
        _, mu_x, cov_x, A, b = _mixture(result, far, attractor, sx, sv)
        jm, jc = joint_gaussians(p)
        scale = np.concatenate([np.full(d, sx), np.full(d, sv)])
        self.joint_means_ = jm * scale
        self.joint_means_[:, :d] += attractor
        self.joint_covariances_ = jc * np.outer(scale, scale)
        margins = np.asarray(result.margins, dtype=float)
        if far is not None:
            margins = np.append(margins, 2.0 * far.rate)
        self.margins_ = margins * (sv / sx)
        self.far_field_ = far is not None
        # τ after the solve: the components are certified one by one, so any weighting keeps
        # the certificate.
        tau = scheduling_temperature(self.temperature, X, X_dot, attractor, demos, p.weights,
                                     mu_x, cov_x, A, b)
        # J of the returned model (for the likelihood the far field joined after the solve).
        if objective == "mse":
            F = mixture_velocity(X, mixture_cache(p.weights, mu_x, cov_x, A, b,
                                                  temperature=tau))
            self.objective_value_ = 0.5 * float(np.mean(np.sum((F - X_dot) ** 2, axis=1)))
        else:
            self.objective_value_ = -float(np.mean(gmm_log_likelihood(
                np.hstack([X, X_dot]), p.weights, self.joint_means_, self.joint_covariances_)))
        self.n_iter_ = int(n_iter)
        self.converged_ = bool(result.converged)
        self.fit_info_ = {"n_iter": int(n_iter), "stop_reason": result.stop_reason,
                          "message": result.message, "objective_value": self.objective_value_}
        self._set_mixture(p.weights, mu_x, cov_x, A, b, attractor, off_data_field(
            X, X_dot, attractor, margin=self.margin_, demos=demos)
            if self.off_data == "contract" else None, temperature=tau)

    @property
    def n_components_(self) -> int:
        """Learned components K (the arrays hold one more row when ``far_field_``)."""
        check_is_fitted(self, self._state_attributes)
        return int(len(self.weights_)) - int(bool(self.far_field_))

    def _check_state(self) -> None:
        super()._check_state()
        check_option(self.objective, "objective", OBJECTIVES)
        state_array(self, "margin_", shape=())
        state_array(self, "margins_", shape=self.weights_.shape)
        if float(self.margin_) <= 0 or np.any(self.margins_ < float(self.margin_)):
            raise ModelFileError(f"SEDS field 'margin_' must be > 0 and no larger than any of "
                                 f"'margins_'; got {float(self.margin_)!r}.")
        K, d = self.means_.shape
        state_array(self, "joint_means_", shape=(K, 2 * d))
        state_array(self, "joint_covariances_", shape=(K, 2 * d, 2 * d))
        check_spd_field(self, "joint_covariances_")
        state_array(self, "objective_value_", shape=())
        for name in ("far_field_", "converged_"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ModelFileError(f"SEDS field {name!r} must be true or false; got "
                                     f"{getattr(self, name)!r}.")
        n_iter = self.n_iter_
        if isinstance(n_iter, bool) or not isinstance(n_iter, (int, np.integer)) or n_iter < 0:
            raise ModelFileError(f"SEDS field 'n_iter_' must be a non-negative integer; got "
                                 f"{n_iter!r}.")
        scores = self.bic_scores_
        if not isinstance(scores, dict) or not all(
                str(k).isdigit() and isinstance(v, (int, float)) and not isinstance(v, bool)
                for k, v in scores.items()):
            raise ModelFileError("SEDS field 'bic_scores_' must map component counts to "
                                 f"numbers; got {str(scores)[:60]!r}.")

    def _after_load(self) -> None:
        super()._after_load()
        self.bic_scores_ = {int(k): float(v) for k, v in dict(self.bic_scores_).items()}

    def stability_certificate(self) -> StabilityCertificate:
        """QLF certificate V(x) = ‖x − x*‖², recomputed from ``A_``, ``b_``, ``attractor_`` and
        the off-data field (:meth:`~stableds.ds.base.LinearMixtureDS.field_systems`)."""
        check_is_fitted(self, self._state_attributes)
        return certify_linear_mixture(*self.field_systems(), self.attractor_, P=None,
                                      margin=float(self.margin_))

    def log_likelihood(self, X: Any, X_dot: Any) -> np.ndarray:
        """log p(x_n, ẋ_n) under the joint GMM, shape (n,).

        Parameters
        ----------
        X, X_dot : array-like (n, d)
        """
        check_is_fitted(self, self._state_attributes)
        d = self.attractor_.shape[0]
        Xa = as_float_array(X, "X", ndim=2)
        Va = as_float_array(X_dot, "X_dot", ndim=2)
        if Xa.shape != Va.shape or Xa.shape[1] != d:
            raise DataError(f"X and X_dot must both have shape (n, {d}); got {Xa.shape} and "
                            f"{Va.shape}.")
        return gmm_log_likelihood(np.hstack([Xa, Va]), self.weights_, self.joint_means_,
                                  self.joint_covariances_)


def _mixture(result: SedsResult, far: FarField | None, attractor: np.ndarray, sx: float,
             sv: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The scheduling mixture and systems of a solve in data units (the far field last):
    weights (K',), means (K', d), covariances (K', d, d), A (K', d, d), b (K', d)."""
    p = with_far_field(result.params, far)
    A = (sv / sx) * p.A
    return p.weights, attractor + sx * p.means, sx ** 2 * p.cov_x, A, -A @ attractor


def _thinning_step(n: int, d: int, k_max: int, select_points: int) -> int:
    """Keep every m-th point: about ``select_points`` points, never fewer than ``k_max``
    components need."""
    return max(1, min(n // select_points, n // _points_needed(k_max, d)))


def _points_needed(k: int, d: int) -> int:
    """Points a K-component joint GMM in 2d dimensions needs (2d + 1 per component)."""
    return k * (2 * d + 1)


def _candidate_ks(n_components: Any, k_range: Any, n: int, d: int) -> list[int]:
    if isinstance(n_components, str):
        check_option(n_components, "n_components", K_RULES)
        try:
            lo, hi = (check_positive_int(v, "k_range") for v in k_range)
        except TypeError:
            raise TypeError(f"k_range must be a pair of integers (k_min, k_max); got "
                            f"{k_range!r}.") from None
        if lo > hi:
            raise ValueError(f"k_range must satisfy k_min <= k_max; got {tuple(k_range)}.")
        hi = min(hi, n // (2 * d + 1))
        if hi < lo:
            raise DataError(
                f"k_range starts at K={lo}, but {n} points in {d}-D support at most "
                f"K={n // (2 * d + 1)} ({2 * d + 1} points per component); lower k_range or "
                "add data.")
        return [hi] if n_components == "max" else list(range(lo, hi + 1))
    k = check_positive_int(n_components, "n_components")
    if n < _points_needed(k, d):
        raise DataError(
            f"n_components={k} needs at least {_points_needed(k, d)} points in {d}-D "
            f"({2 * d + 1} per component); got {n}. Use fewer components or more data.")
    return [k]
