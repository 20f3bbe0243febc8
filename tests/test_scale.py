"""Scale (issue 19): long recordings are thinned by one rule, metrics above 3-D sample their
starts, and LPV-DS refuses a step 2 too costly in high dimension before it starts."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pytest

from stableds.app.cli import main
from stableds.demos import (
    MAX_FIT_SAMPLES,
    Demonstrations,
    SampleLimit,
    limit_samples,
    thinned_indices,
)
from stableds.ds.base import DynamicalSystem
from stableds.ds.gmr import GMRDS
from stableds.ds.lpvds import LPVDS
from stableds.ds.seds import SEDS
from stableds.exceptions import ConvergenceWarning, CostError, DataError
from stableds.io import load
from stableds.metrics import DESIGN_STARTS, evaluate, grid_convergence, grid_starts, grown_box
from stableds.optim.lpv import estimate_sdp_cost


def _curves(lengths, d=2, seed=0):
    """Smooth demonstrations of the given lengths, each converging to the origin in 2 s."""
    rng = np.random.default_rng(seed)
    pos, tim = [], []
    for n in lengths:
        s = np.linspace(0.0, 1.0, n)
        start = 10.0 + 5.0 * rng.random(d)
        bend = np.sin(np.pi * s)[:, None] * np.sin(3.0 * s[:, None] + rng.random(d))
        pos.append((1.0 - s)[:, None] * start + 2.0 * bend)
        tim.append(2.0 * s)
    return Demonstrations.from_arrays(pos, times=tim, attractor=np.zeros(d), name="curves")


class _Contracting(DynamicalSystem):
    """ẋ = −(x − x*): a model of any dimension for the metrics."""

    _state_attributes: ClassVar[tuple[str, ...]] = ("attractor_",)

    def __init__(self, *, attractor=None) -> None:
        self.attractor = attractor
        self.attractor_ = np.asarray(attractor, dtype=float)

    def _predict(self, X):
        return -(X - self.attractor_)


# -- the subsampling rule ------------------------------------------------------------------------
def test_thinned_indices_counts_endpoints_and_shares():
    lengths = [50_000, 30_000, 20_000]
    idx = thinned_indices(lengths, 10_000)
    assert [len(i) for i in idx] == [5_000, 3_000, 2_000]
    for n, i in zip(lengths, idx, strict=True):
        assert i[0] == 0 and i[-1] == n - 1
        assert np.all(np.diff(i) > 0)
        steps = np.diff(i)
        assert steps.min() >= 9 and steps.max() <= 11  # evenly spaced: every ~10th sample
    again = thinned_indices(lengths, 10_000)
    assert all(np.array_equal(a, b) for a, b in zip(idx, again, strict=True))
    assert [len(i) for i in thinned_indices(lengths, None)] == lengths
    assert [len(i) for i in thinned_indices([500, 400], 900)] == [500, 400]


def test_thinned_indices_keep_three_per_demo_and_never_exceed_the_cap():
    idx = thinned_indices([100_000, 5, 4], 1_000)
    assert [len(i) for i in idx] == [994, 3, 3]
    assert sum(len(i) for i in idx) == 1_000
    with pytest.raises(DataError, match="max_samples=5 .* pass at least 6"):
        thinned_indices([100, 100], 5)
    with pytest.raises(TypeError, match="max_samples must be an integer"):
        thinned_indices([100, 100], 10.5)
    with pytest.raises(ValueError, match="max_samples must be an integer >= 1"):
        thinned_indices([100, 100], 0)


def test_limit_samples_keeps_attractor_ends_durations_and_velocities():
    demos = _curves([12_000, 9_000, 9_000])
    thin, limit = limit_samples(demos, 3_000)
    assert limit == SampleLimit(30_000, 3_000, 3_000) and limit.applied
    assert limit.message.startswith("subsampled 30,000 -> 3,000 samples (rule:")
    assert [len(p) for p in thin.positions] == [1_200, 900, 900]
    assert np.array_equal(thin.attractor, demos.attractor)
    assert np.array_equal(thin.starts, demos.starts)
    for (p, v, t), (p0, v0, t0), i in zip(thin, demos, thinned_indices([12_000, 9_000, 9_000],
                                                                      3_000), strict=True):
        assert np.array_equal(p[-1], p0[-1]) and t[-1] == t0[-1]
        assert np.array_equal(p, p0[i]) and np.array_equal(t, t0[i])
        assert np.array_equal(v, v0[i])  # the full-rate velocities, not recomputed
    assert thin.longest_duration == demos.longest_duration
    same, limit = limit_samples(demos, None)
    assert same is demos and not limit.applied and limit.n_used == 30_000


def test_every_fit_applies_the_rule_and_reports_it():
    demos = _curves([15_000, 15_000])
    model = GMRDS(n_components=2, n_init=1).fit(demos)
    limit = model.fit_info_["subsampling"]
    assert (limit.n_given, limit.n_used, limit.max_samples) == (30_000, 10_000, MAX_FIT_SAMPLES)
    # One shared path: the fit equals a fit on the thinned demonstrations with no cap.
    thin, _ = limit_samples(demos)
    direct = GMRDS(n_components=2, n_init=1).fit(thin, max_samples=None)
    assert np.allclose(model.A_, direct.A_) and np.allclose(model.means_, direct.means_)
    assert not direct.fit_info_["subsampling"].applied
    # Stacked arrays are thinned as one sequence.
    arrays = GMRDS(n_components=2, n_init=1).fit(demos.X, demos.X_dot, attractor=np.zeros(2),
                                                  max_samples=4_000)
    assert arrays.fit_info_["subsampling"].n_used == 4_000
    with pytest.raises(DataError, match="max_samples=4 leaves fewer than 3"):
        GMRDS(n_components=2).fit(demos, max_samples=4)


def test_lasa_sized_data_are_never_thinned():
    """7 demos of 1000 samples (a LASA shape): the default cap changes nothing."""
    demos = _curves([1_000] * 7)
    capped = GMRDS(n_components=3, n_init=1).fit(demos)
    full = GMRDS(n_components=3, n_init=1).fit(demos, max_samples=None)
    assert not capped.fit_info_["subsampling"].applied
    assert np.array_equal(capped.A_, full.A_) and np.array_equal(capped.weights_, full.weights_)


def test_seds_fit_takes_max_samples():
    demos = _curves([3_000, 3_000])
    with pytest.warns(ConvergenceWarning, match="max_iter=30"):
        model = SEDS(n_components=1, max_iter=30).fit(demos, max_samples=600)
    assert model.fit_info_["subsampling"].n_used == 600
    assert model.fit_info_["n_iter"] >= 1  # SEDS's own entries are kept beside it


# -- metrics above 3-D -------------------------------------------------------------------------
@pytest.mark.parametrize("d", [5, 40])
def test_evaluate_above_3d_samples_the_grid_box(d):
    demos = _curves([150, 150, 150], d=d)
    starts = grid_starts(demos)
    assert starts.shape == (DESIGN_STARTS, d)
    lo, hi = grown_box(*demos.bounding_box())
    assert np.all(starts >= lo) and np.all(starts <= hi)
    # Quasi-random, not a corner grid: every coordinate takes many distinct values.
    assert all(len(np.unique(starts[:, k])) == DESIGN_STARTS for k in range(d))
    assert np.array_equal(starts, grid_starts(demos))  # seeded
    assert not np.array_equal(starts, grid_starts(demos, random_state=1))
    model = _Contracting(attractor=np.zeros(d))
    metrics = evaluate(model, demos)
    fraction, result = grid_convergence(model, demos, dt=demos.dt)
    assert result.n_starts == DESIGN_STARTS
    assert metrics["grid_converged_fraction"] == fraction == 1.0
    assert metrics["converged_fraction"] == 1.0 and metrics["rmse"] < 1e3


def test_grid_options_name_each_other():
    box = (np.zeros(5), np.ones(5))
    assert grid_starts(box, n_starts=7).shape == (7, 5)
    with pytest.raises(ValueError, match="pass n_starts= instead"):
        grid_starts(box, n_per_dim=3)
    with pytest.raises(ValueError, match="pass n_per_dim= instead"):
        grid_starts((np.zeros(2), np.ones(2)), n_starts=50)
    assert grid_starts((np.zeros(3), np.ones(3))).shape == (125, 3)  # 3-D: the grid, unchanged


# -- the command line on a long recording ---------------------------------------------------------
@pytest.fixture(scope="module")
def long_csv(tmp_path_factory):
    """One 10⁵-row recording: 2 demos of 50 000 samples at 25 kHz."""
    demos = _curves([50_000, 50_000], seed=3)
    rows = [np.column_stack([np.full(len(p), m), t, p]) for m, (p, _, t) in enumerate(demos)]
    path = tmp_path_factory.mktemp("scale") / "long.csv"
    np.savetxt(path, np.vstack(rows), delimiter=",", header="demo,t,x,y", comments="",
               fmt=["%d", "%.7f", "%.6f", "%.6f"])
    return path


def test_cli_fit_of_a_long_recording_says_it_subsampled(long_csv, tmp_path, capsys):
    out = tmp_path / "m.json"
    code = main(["fit", str(long_csv), "--method", "gmr", "-k", "2", "-o", str(out)])
    text = capsys.readouterr().out
    assert code == 0
    assert "subsampled 100,000 -> 10,000 samples (rule:" in text
    assert load(out).n_dims_ == 2
    code = main(["fit", str(long_csv), "--method", "gmr", "-k", "2", "-o", str(out), "--force",
                 "--max-samples", "5000"])
    assert code == 0 and "subsampled 100,000 -> 5,000 samples" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["fit", str(long_csv), "-o", str(out), "--force", "--max-samples", "0"])
    assert exc.value.code == 2
    assert "--max-samples must be a positive integer or 'all'" in capsys.readouterr().err


# -- high dimension: the cost is estimated before the solve -------------------------------------
def test_sdp_cost_estimate_grows_with_k_and_d():
    small = estimate_sdp_cost(2, 10, 7000, constraint="pqlf")
    assert small.seconds < 1e-2  # LASA-sized problems are never refused
    qlf = estimate_sdp_cost(50, 10, 2000, constraint="qlf")
    pqlf = estimate_sdp_cost(50, 10, 2000, constraint="pqlf")
    joint = estimate_sdp_cost(50, 10, 2000, constraint="pqlf-joint", max_joint_iter=10)
    assert qlf.p_seconds == 0 and pqlf.p_seconds > 100 and pqlf.a_seconds == qlf.a_seconds
    assert joint.a_seconds == pytest.approx(21 * qlf.a_seconds)
    assert qlf.n_unknowns == 10 * 50 ** 2
    assert estimate_sdp_cost(50, 5, 2000).seconds < pqlf.seconds
    assert estimate_sdp_cost(40, 10, 2000).seconds < pqlf.seconds


def test_lpvds_refuses_a_50d_pqlf_before_clustering():
    demos = _curves([400] * 5, d=50)
    with pytest.raises(CostError) as exc:
        LPVDS(constraint="pqlf").fit(demos)
    message = str(exc.value)
    assert "50-D" in message and "estimated at ~" in message
    assert "above max_sdp_seconds=120" in message and "max_sdp_seconds=None" in message
    assert "constraint='qlf'" in message
    assert not hasattr(LPVDS(), "A_")


def test_lpvds_refuses_after_clustering_and_names_the_k_that_fits():
    demos = _curves([100] * 5, d=12)
    with pytest.raises(CostError, match=r"K=12: .* fewer components \(n_components=8\)"):
        LPVDS(constraint="qlf", n_components=12, max_sdp_seconds=1.0).fit(demos)
    with pytest.raises(ValueError, match="max_sdp_seconds must be a finite number > 0"):
        LPVDS(max_sdp_seconds=0).fit(demos)


def test_cli_refuses_a_costly_fit_in_one_line(tmp_path, capsys):
    demos = _curves([400] * 5, d=50)  # 2000 samples: the P estimation alone is over budget
    rows = [np.column_stack([np.full(len(p), m), p]) for m, (p, _, _) in enumerate(demos)]
    path = tmp_path / "hd.csv"
    np.savetxt(path, np.vstack(rows), delimiter=",", comments="",
               header=",".join(["demo"] + [f"x{i}" for i in range(50)]))
    with pytest.raises(SystemExit) as exc:
        main(["fit", str(path), "--method", "lpvds-pqlf", "-o", str(tmp_path / "m.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1
    assert err[0].startswith("stableds: error: LPV-DS (constraint='pqlf') on 50-D data")
    assert not (tmp_path / "m.json").exists()
