"""The length unit of demonstrations (issue 17, item 5): carried by the data, kept through
preprocessing and model files, and the step of the fit's smoothness check (1 mm when known)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stableds import GMRDS, LPVDS, Demonstrations
from stableds.app.cli import main
from stableds.data import load_builtin, load_data, load_demos, load_lasa
from stableds.demos import (
    LENGTH_UNITS,
    limit_samples,
    shift_to_attractor,
    smooth,
    subsample,
    train_test_split,
    trim_to_attractor,
)
from stableds.ds import base
from stableds.ds.base import TURN_LIMIT_DEG, TURN_STEP_FRACTION, corner_steps, turn_step
from stableds.ds.gmr import tempered_systems
from stableds.exceptions import DataError, ModelFileError
from stableds.io import model_from_json, model_to_json
from stableds.metrics import field_turn_along, path_turn
from stableds.pose import PoseDemonstrations


def _csv_bytes() -> bytes:
    rows = ["demo,x,y"]
    s = np.linspace(0.0, 1.0, 60)
    for m in range(3):
        for t in s:
            rows.append(f"{m},{(1 - t) * (30 + 2 * m)},{np.sin(3 * t) * (1 - t) * 10}")
    return ("\n".join(rows) + "\n").encode()


@pytest.mark.parametrize("name, unit", [
    ("lasa:Worm", "mm"), ("builtin:thesis3d", "cm"), ("builtin:pose6d", "m"),
    ("builtin:robottasks-pouring", "m"), ("builtin:spiral2d", None)])
def test_named_sets_carry_their_unit(name, unit):
    demos = load_data(name)
    assert demos.length_unit == unit
    if isinstance(demos, PoseDemonstrations):
        assert demos.position_demos().length_unit == unit
        assert demos.subset([0]).length_unit == unit


def test_the_unit_survives_preprocessing_and_slicing():
    demos = load_lasa("Worm", subsample=3)
    assert demos.length_unit == "mm"
    derived = [subsample(demos, 2), smooth(demos), trim_to_attractor(demos),
               shift_to_attractor(demos), demos.subset([0, 2]), demos.with_attractor([1.0, 0.0]),
               *train_test_split(demos, random_state=0),
               limit_samples(demos, max_samples=300)[0]]
    assert [d.length_unit for d in derived] == ["mm"] * len(derived)
    assert "length_unit='mm'" in repr(demos)
    # Unknown stays unknown.
    plain = Demonstrations.from_arrays(list(demos.positions), dt=0.01)
    assert plain.length_unit is None and smooth(plain).length_unit is None


def test_files_take_the_unit_as_an_option_and_bad_units_are_refused():
    assert load_demos(_csv_bytes(), format="csv").length_unit is None
    assert load_demos(_csv_bytes(), format="csv", length_unit="CM").length_unit == "cm"
    assert load_data(_csv_bytes(), format="csv", length_unit="m").length_unit == "m"
    with pytest.raises(DataError, match="length_unit must be one of mm, cm, m.*'inch'"):
        load_demos(_csv_bytes(), format="csv", length_unit="inch")
    with pytest.raises(DataError, match="length_unit"):
        Demonstrations.from_arrays([np.zeros((3, 2)) + np.arange(3)[:, None]], length_unit=1e-3)
    # A named set's own unit may be repeated, not contradicted.
    assert load_data("lasa:Worm", length_unit="mm").length_unit == "mm"
    with pytest.raises(DataError, match="lasa:Worm is in mm; length_unit='cm'"):
        load_data("lasa:Worm", length_unit="cm")
    pose = PoseDemonstrations.from_poses(
        [np.column_stack([np.linspace(1, 0, 5), np.zeros((5, 2)), np.ones(5), np.zeros((5, 3))])],
        length_unit="m")
    assert pose.position_demos().length_unit == "m"


def test_turn_step_is_one_millimetre_when_the_unit_is_known():
    path = np.column_stack([np.linspace(0.0, 6.0, 200), np.zeros(200)])  # 6 units long
    assert turn_step([path], "mm") == pytest.approx(1.0)
    assert turn_step([path], "cm") == pytest.approx(0.1)
    assert turn_step([path], "m") == pytest.approx(1e-3)
    assert turn_step([path], None) == pytest.approx(TURN_STEP_FRACTION * 6.0)
    # Bounded cost: a 100 km "recording" in m is checked at 100 km / TURN_MAX_POINTS.
    assert turn_step([path * 1e5 / 6], "m") == pytest.approx(1e5 / base.TURN_MAX_POINTS)
    with pytest.raises(DataError, match="length_unit"):
        turn_step([path], "inch")


@pytest.mark.parametrize("unit, scale", [("mm", 1.0), ("cm", 0.1), (None, 1.0)])
def test_the_fit_checks_the_field_at_the_step_of_the_data_unit(monkeypatch, unit, scale):
    """The rule's paths are resampled at 1 mm in the data's unit (1 % of the length without)."""
    worm = load_lasa("Worm", subsample=5)
    demos = Demonstrations.from_arrays([p * scale for p in worm.positions],
                                       [v * scale for v in worm.velocities], list(worm.times),
                                       attractor=worm.attractor * scale, length_unit=unit)
    steps = []
    real = base.field_turn_excess

    def spy(field, paths, attractor, **kw):
        steps.append(float(np.linalg.norm(paths[0][1] - paths[0][0])))
        return real(field, paths, attractor, **kw)

    monkeypatch.setattr(base, "field_turn_excess", spy)
    model = GMRDS(n_components=3).fit(demos)
    assert model.length_unit_ == unit
    expected = (1e-3 / LENGTH_UNITS[unit] if unit else TURN_STEP_FRACTION * np.mean(
        [np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)) for p in demos.positions]))
    assert steps and np.allclose(steps, expected, rtol=1e-2)  # chords of a curved path


def test_the_model_file_keeps_the_unit_and_old_files_load_without_one():
    demos = load_lasa("Worm", subsample=10)
    model = GMRDS(n_components=2).fit(demos)
    assert model.length_unit_ == "mm"
    doc = json.loads(model_to_json(model))
    assert doc["state"]["length_unit_"] == "mm"
    assert model_from_json(json.dumps(doc)).length_unit_ == "mm"
    del doc["state"]["length_unit_"]  # a file written before the unit existed
    old = model_from_json(json.dumps(doc))
    assert old.length_unit_ is None
    np.testing.assert_array_equal(old.predict(demos.X[:5]), model.predict(demos.X[:5]))
    doc["state"]["length_unit_"] = "inch"
    with pytest.raises(ModelFileError, match="length_unit_"):
        model_from_json(json.dumps(doc))
    # From arrays there is no unit.
    assert GMRDS(n_components=2).fit(demos.X, demos.X_dot,
                                     attractor=demos.attractor).length_unit_ is None


def test_cli_unit_option(tmp_path, capsys):
    data = tmp_path / "demos.csv"
    data.write_bytes(_csv_bytes())
    out = tmp_path / "m.json"
    assert main(["fit", str(data), "--method", "gmr", "-k", "2", "--unit", "cm",
                 "-o", str(out)]) == 0
    assert json.loads(out.read_text())["state"]["length_unit_"] == "cm"
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["fit", "lasa:Worm", "--unit", "cm", "-o", str(tmp_path / "w.json")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Drop --unit" in err and "in mm" in err


# -- GMR under tempered weights ----------------------------------------------------------------
def test_tempered_systems_fit_the_data_at_least_as_well_as_gmrs_own():
    rng = np.random.default_rng(0)
    N, K, d = 300, 3, 2
    X = rng.normal(size=(N, d)) * 5.0
    V = np.column_stack([np.sin(X[:, 0] / 3), -X[:, 1] / 4]) + 0.05 * rng.normal(size=(N, d))
    gamma = rng.dirichlet(np.ones(K), size=N)
    means = rng.normal(size=(K, d)) * 3.0
    covs = np.stack([np.eye(d) * 4.0] * K)
    A0, b0 = rng.normal(size=(K, d, d)), rng.normal(size=(K, d))

    def sq_error(A, b):
        f = np.einsum("nk,nkd->nd", gamma, np.einsum("kde,ne->nkd", A, X) + b[None])
        return float(np.sum((f - V) ** 2))

    A, b = tempered_systems(X, V, gamma, A0, b0, means, covs)
    assert sq_error(A, b) < sq_error(A0, b0)
    # λ → ∞: GMR's systems; λ → 0 with one-hot weights: each component's own least squares.
    A_inf, b_inf = tempered_systems(X, V, gamma, A0, b0, means, covs, ridge=1e12)
    np.testing.assert_allclose(A_inf, A0, atol=1e-6)
    np.testing.assert_allclose(b_inf, b0, atol=1e-6)
    labels = rng.integers(0, K, size=N)
    hard = np.eye(K)[labels]
    A_h, b_h = tempered_systems(X, V, hard, A0, b0, means, covs, ridge=1e-12)
    for k in range(K):
        Z = np.hstack([X[labels == k], np.ones((np.sum(labels == k), 1))])
        theta = np.linalg.lstsq(Z, V[labels == k], rcond=None)[0]
        np.testing.assert_allclose(A_h[k], theta[:d].T, atol=1e-6)
        np.testing.assert_allclose(b_h[k], theta[d], atol=1e-6)


def _worst_turn_outside_corners(model, demos) -> float:
    """The benchmark's check (benchmarks/field_turn.py): the field's largest turn over a 1 mm
    step along every demo, the demos' own corners (> 20° within 2 mm) and the last 2 mm left out."""
    mm = 1e-3 / LENGTH_UNITS[demos.length_unit]
    worst = 0.0
    for p in demos.positions:
        a = field_turn_along(model, p, step=mm, exclude_radius=2 * mm)[0]
        own = path_turn(p, step=mm, target=demos.attractor, exclude_radius=2 * mm)
        a = np.where(corner_steps(own, len(a), window=2), np.nan, a)
        worst = max(worst, float(np.nanmax(a)))
    return worst


def test_lpvds_on_worm_turns_at_most_20_degrees_per_mm_along_the_demos():
    # Before the unit: 23.2° over one 1 mm step (the rule checked 0.61 mm steps on Worm);
    # the plain posterior's > 25° is asserted in test_scheduling_temperature.py.
    demos = load_lasa("Worm", subsample=2)
    assert _worst_turn_outside_corners(LPVDS().fit(demos), demos) <= TURN_LIMIT_DEG


def test_gmr_turns_at_most_20_degrees_per_mm_along_the_demos():
    demos = load_lasa("Angle", subsample=2)
    plain = GMRDS(temperature=1.0).fit(demos)  # the default before: 23.7°
    assert _worst_turn_outside_corners(plain, demos) > TURN_LIMIT_DEG
    auto = GMRDS().fit(demos)
    assert auto.temperature_ > 1.0
    assert _worst_turn_outside_corners(auto, demos) <= TURN_LIMIT_DEG
    # Within the budget: the re-fitted systems' training error ≤ 5 % above plain GMR's.
    err = [float(np.mean(np.linalg.norm(m.predict(demos.X) - demos.X_dot, axis=1)))
           for m in (plain, auto)]
    assert err[1] <= (1 + base.TEMPERATURE_ERROR_BUDGET) * err[0]
    # Tempering the weights alone (GMR's own systems) would cost more than the budget here.
    alone = base.mixture_velocity(demos.X, base.mixture_cache(
        plain.weights_, plain.means_, plain.covariances_, plain.A_, plain.b_,
        temperature=auto.temperature_))
    assert np.mean(np.linalg.norm(alone - demos.X_dot, axis=1)) > err[1]


def test_thesis_and_pose_sets_fit_with_their_units():
    thesis = load_builtin("thesis3d")
    assert LPVDS(n_components=3).fit(subsample(thesis, 4)).length_unit_ == "cm"
