"""The contract every learner keeps: the scikit-learn estimator protocol and the project's own.

Parametrized over every registered method (``stableds.methods.method_names()``) and every
registered model class (``stableds.ds.registered_models()``), so a learner added later is
checked without editing this file. Data are small and iteration caps low (a few seconds in
all); ``FAST`` only lowers work, it never changes what is asserted.
"""

from __future__ import annotations

import json
import pickle
import warnings

import numpy as np
import pytest
import sklearn.exceptions
from sklearn.base import clone
from sklearn.metrics import r2_score
from sklearn.utils.estimator_checks import check_estimator
from sklearn.utils.validation import check_is_fitted

from stableds import Demonstrations, PoseDemonstrations
from stableds._progress import Progress
from stableds.data.pose import POSE_ATTRACTOR, make_pose_dataset
from stableds.ds import registered_models
from stableds.ds.base import velocity_r2
from stableds.ds.learners import METHODS
from stableds.ds.quaternion import _PoseDataDS
from stableds.exceptions import DataError, ModelFileError, NotFittedError
from stableds.io import model_from_json, model_to_json
from stableds.methods import make_model, method_names

#: Settings that keep each fit small; a method (or class) not listed fits with its defaults.
FAST = {
    "gmr": {"n_components": 2},
    "seds": {"n_components": 2, "max_iter": 50},
    "seds-likelihood": {"n_components": 2, "max_iter": 50},
    "lpvds-qlf": {"n_components": 2},
    "lpvds-pqlf": {"n_components": 2},
    "lpvds-pqlf-joint": {"n_components": 2, "max_joint_iter": 2},
}


def _arc_demos(end_fraction: float = 1.0, attractor=None) -> Demonstrations:
    """Three bent 2-D demos from radius 10 towards the origin, dt = 0.05 s; with
    ``end_fraction < 1`` they stop short of it, in three directions (their ends spread)."""
    pos = []
    for ang in (0.3, 1.2, 2.4):
        s = np.linspace(0.0, end_fraction, 30)[:, None]
        start = 10.0 * np.array([np.cos(ang), np.sin(ang)])
        bend = 3.0 * np.array([-np.sin(ang), np.cos(ang)])
        pos.append(start * (1 - s) ** 1.5 + bend * np.sin(np.pi * s) * (1 - s))
    return Demonstrations.from_arrays(pos, dt=0.05, attractor=attractor)


POSITIONS = _arc_demos()
POSES = make_pose_dataset(n_demos=2, n_samples=40)


def _is_pose(cls: type) -> bool:
    return issubclass(cls, _PoseDataDS)


def _cases() -> list[str]:
    """Every method name, then every registered class that no method names (by class name)."""
    named = {spec["class"] for spec, _ in METHODS.values()}
    return method_names() + sorted(c for c in registered_models() if c not in named)


CASES = _cases()


def _unfitted(case: str):
    if case in METHODS:
        model = make_model(case)
    else:
        model = registered_models()[case]()
    return model.set_params(**FAST.get(case, {}))


def _data(model):
    return POSES if _is_pose(type(model)) else POSITIONS


def _training_arrays(model):
    """Stacked states, velocities and the target in the model's own input form: the last m
    pose columns and k twist columns of a pose-data model (m = 4, k = 3 for orientations)."""
    data = _data(model)
    if isinstance(data, PoseDemonstrations):
        m, k = type(model)._state[1], type(model)._velocity[1]
        return data.X[:, 7 - m:], data.twists[:, 6 - k:], data.attractor[7 - m:]
    return data.X, data.X_dot, data.attractor


def _queries(model) -> np.ndarray:
    """Points inside and around the data (poses for pose models)."""
    X = _training_arrays(model)[0]
    rng = np.random.default_rng(1)
    pts = X[rng.choice(len(X), 12, replace=False)]
    if _is_pose(type(model)):
        pts = pts.copy()
        pts[:, :-4] += rng.normal(scale=0.02, size=(12, pts.shape[1] - 4))
        return pts
    return pts + rng.normal(scale=1.0, size=pts.shape)


_FITTED: dict[str, object] = {}


def _fitted(case: str):
    """The case's model fitted once per session on its small data (fit must return self)."""
    if case not in _FITTED:
        model = _unfitted(case)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # iteration caps are low on purpose
            out = model.fit(_data(model))
        assert out is model
        _FITTED[case] = model
    return _FITTED[case]


# -- scikit-learn protocol ----------------------------------------------------------------------
@pytest.mark.parametrize("case", CASES)
def test_clone_gives_an_unfitted_copy_with_the_same_settings(case):
    model = _fitted(case)
    copy = clone(model)
    assert type(copy) is type(model) and copy is not model
    assert repr(copy.get_params(deep=False)) == repr(model.get_params(deep=False))
    with pytest.raises(NotFittedError):
        copy.predict(_queries(model))


@pytest.mark.parametrize("name", sorted(registered_models()))
def test_init_takes_keyword_only_settings_and_stores_them_unchanged(name):
    import inspect

    cls = registered_models()[name]
    params = [p for p in inspect.signature(cls.__init__).parameters.values()
              if p.name != "self"]
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params), params
    marker = object()
    for p in params:
        model = cls(**{p.name: marker})
        assert getattr(model, p.name) is marker and vars(model).keys() == {
            q.name for q in params}


@pytest.mark.parametrize("case", CASES)
def test_get_params_set_params_round_trip_and_unknown_names(case):
    model = _unfitted(case)
    params = model.get_params(deep=True)
    fresh = type(model)()
    assert fresh.set_params(**{k: v for k, v in params.items() if "__" not in k}) is fresh
    assert repr(fresh.get_params(deep=True)) == repr(params)
    assert repr(fresh) == repr(model)
    with pytest.raises(ValueError, match="no setting 'not_a_setting'; valid settings are") as err:
        fresh.set_params(not_a_setting=1)
    for name in model.get_params(deep=False):
        assert name in str(err.value)


def test_set_params_reaches_into_a_nested_learner():
    pose = make_model("pose").set_params(position_learner=make_model("seds"))
    assert "position_learner__max_iter" in pose.get_params(deep=True)
    pose.set_params(position_learner__max_iter=7)
    assert pose.position_learner.max_iter == 7
    assert clone(pose).position_learner.max_iter == 7
    with pytest.raises(ValueError, match="no setting 'orientation_learner__max_iter'"):
        pose.set_params(orientation_learner__max_iter=7)  # a method name, not an estimator


@pytest.mark.parametrize("case", CASES)
def test_not_fitted_error_before_fit_is_sklearns(case):
    model = _unfitted(case)
    X = _queries(_fitted(case))
    assert not hasattr(model, "n_features_in_")
    for call in (lambda: model.predict(X), lambda: model.to_dict(),
                 lambda: model.stability_certificate(), lambda: model.score(_data(model))):
        with pytest.raises(sklearn.exceptions.NotFittedError):
            call()
    with pytest.raises(sklearn.exceptions.NotFittedError):
        check_is_fitted(model)
    check_is_fitted(_fitted(case))


@pytest.mark.parametrize("case", CASES)
def test_n_features_in_and_predict_shapes(case):
    model = _fitted(case)
    X = _queries(model)
    d = X.shape[1]
    assert model.n_features_in_ == d
    batch = model.predict(X)
    k = 6 if d == 7 else 3 if d == 4 else d
    assert batch.shape == (len(X), k)
    single = model.predict(X[3])
    assert single.shape == (k,)
    np.testing.assert_allclose(single, batch[3], rtol=1e-10, atol=1e-12)
    # scikit-learn's invariances: order and subsets of the queries do not change predictions
    order = np.random.default_rng(2).permutation(len(X))
    np.testing.assert_allclose(model.predict(X[order]), batch[order], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(model.predict(X[:5]), batch[:5], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("case", CASES)
def test_score_is_the_velocity_r2(case):
    model = _fitted(case)
    data = _data(model)
    X, y, _ = _training_arrays(model)
    score = model.score(X, y)
    assert score == model.score(data)
    pred = model.predict(X)
    if type(model)._score_blocks:
        expected = 0.5 * (r2_score(y[:, :3], pred[:, :3], multioutput="variance_weighted")
                          + r2_score(y[:, 3:], pred[:, 3:], multioutput="variance_weighted"))
    else:
        expected = r2_score(y, pred, multioutput="variance_weighted")
    assert score == pytest.approx(expected, rel=1e-12)
    assert 0.5 < score <= 1.0  # every method fits its own training data well
    noisy = y + np.random.default_rng(3).normal(scale=y.std(), size=y.shape)
    assert model.score(X, noisy) < score
    with pytest.raises(DataError, match="needs the demonstrated velocities y"):
        model.score(X)
    other = POSITIONS if _is_pose(type(model)) else POSES
    with pytest.raises(DataError, match="score it on"):
        model.score(other)


def test_velocity_r2_edge_cases_and_weights():
    y = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]])
    assert velocity_r2(y, y) == 1.0
    assert velocity_r2(y, np.tile(y.mean(axis=0), (3, 1))) == pytest.approx(0.0, abs=1e-15)
    const = np.ones((3, 2))
    assert velocity_r2(const, const) == 1.0 and velocity_r2(const, 0 * const) == 0.0
    pred = y + np.array([[0.1, 0.0], [0.0, 0.0], [0.0, 0.5]])
    w = np.array([1.0, 2.0, 0.5])
    assert velocity_r2(y, pred, sample_weight=w) == pytest.approx(
        r2_score(y, pred, sample_weight=w, multioutput="variance_weighted"))
    with pytest.raises(DataError, match="sample_weight"):
        velocity_r2(y, pred, sample_weight=[1.0, -1.0, 1.0])


# -- the project's own contract -----------------------------------------------------------------
@pytest.mark.parametrize("case", CASES)
def test_to_dict_from_dict_and_file_are_exact(case):
    model = _fitted(case)
    X = _queries(model)
    expected = model.predict(X)
    back = type(model).from_dict(model.to_dict())
    assert np.array_equal(back.predict(X), expected)
    assert back.n_features_in_ == model.n_features_in_
    loaded = model_from_json(model_to_json(model))
    assert type(loaded) is type(model) and np.array_equal(loaded.predict(X), expected)
    assert np.array_equal(pickle.loads(pickle.dumps(model)).predict(X), expected)


@pytest.mark.parametrize("case", CASES)
def test_certificate_is_recomputed_on_load_and_a_tampered_one_refused(case):
    model = _fitted(case)
    doc = json.loads(model_to_json(model))
    summary = doc["certificate"]
    assert summary["holds"] is bool(model.stability_certificate().holds)
    for edit in ({"holds": not summary["holds"]},
                 {"rate": 2.0 * summary["rate"] if summary["rate"] else 1.0}):
        tampered = {**doc, "certificate": {**summary, **edit}}
        with pytest.raises(ModelFileError, match="disagrees with the one recomputed"):
            model_from_json(json.dumps(tampered))
    if not summary["holds"]:
        return
    # matrices edited, summary kept: refused; summary removed: loads, certificate fails
    state = json.loads(json.dumps(doc["state"]))
    if not _negate_matrices_encoded(state):
        pytest.skip(f"{case} stores no A_ matrices to tamper with")
    with pytest.raises(ModelFileError, match="disagrees with the one recomputed"):
        model_from_json(json.dumps({**doc, "state": state}))
    bare = {k: v for k, v in doc.items() if k != "certificate"}
    loaded = model_from_json(json.dumps({**bare, "state": state}))
    assert not loaded.stability_certificate().holds


def _negate_matrices_encoded(node) -> bool:
    """Turn every stored A_ into −A_ and b_ into −b_ (keeping b = −A x*) in the encoded state
    of a model file, nested models' included: a stable mixture becomes an unstable one. True
    when something was changed."""
    changed = False
    if isinstance(node, dict):
        for key in ("A_", "b_"):
            if key in node:
                node[key] = _negated(node[key])
                changed = True
        for key, value in node.items():
            if key not in ("A_", "b_"):
                changed |= _negate_matrices_encoded(value)
    elif isinstance(node, list):
        for value in node:
            changed |= _negate_matrices_encoded(value)
    return changed


def _negated(value):
    if isinstance(value, dict):  # a tagged array (stableds.io): negate its data list
        return {**value, "data": _negated(value["data"])}
    if isinstance(value, list):
        return [_negated(v) for v in value]
    return -value


@pytest.mark.parametrize("case", CASES)
def test_fit_with_sklearn_arrays_and_the_attractor_keyword(case):
    model = clone(_unfitted(case))
    X, y, target = _training_arrays(model)
    if type(model)._needs_paths:  # learners of whole paths refuse stacked samples, clearly
        with pytest.raises(DataError, match="needs Demonstrations"):
            model.fit(X, y, attractor=target)
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert model.fit(X, y, attractor=target) is model
    np.testing.assert_allclose(model.attractor_, target, atol=1e-12)
    assert model.n_features_in_ == X.shape[1]
    assert model.predict(X).shape == y.shape
    with pytest.raises(DataError, match="attractor"):
        clone(model).fit(X, y)


@pytest.mark.parametrize("case", CASES)
def test_the_attractor_the_demonstrations_carry_is_used(case):
    model = _unfitted(case)
    if _is_pose(type(model)):
        goal = POSE_ATTRACTOR.copy()
        goal[:3] += [0.01, -0.01, 0.005]  # not the mean end point: must be taken as given
        data = PoseDemonstrations.from_poses(list(POSES.poses), list(POSES.times),
                                             attractor=goal)
    else:
        goal = np.array([0.3, -0.2])
        inferred = _arc_demos(end_fraction=0.65)
        with pytest.raises(DataError, match="cannot infer the attractor"):
            clone(model).fit(inferred)
        data = _arc_demos(end_fraction=0.65, attractor=goal)
        assert data.attractor_given and not inferred.attractor_given
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(data)
    np.testing.assert_allclose(model.attractor_[:2], goal[-len(model.attractor_):][:2],
                               atol=1e-12)


def test_preprocessing_keeps_whether_the_attractor_was_given():
    from stableds.demos import shift_to_attractor, smooth, subsample, trim_to_attractor

    for demos in (_arc_demos(), _arc_demos(attractor=[0.0, 0.0])):
        for step in (subsample, smooth, trim_to_attractor, shift_to_attractor):
            assert step(demos).attractor_given is demos.attractor_given
    assert _arc_demos().with_attractor([1.0, 0.0]).attractor_given
    ids = POSITIONS.demo_ids
    assert ids.shape == (POSITIONS.n_samples,) and list(np.unique(ids)) == [0, 1, 2]
    for m, p in enumerate(POSITIONS.positions):
        np.testing.assert_array_equal(POSITIONS.X[ids == m], p)


# -- progress -------------------------------------------------------------------------------------
@pytest.mark.parametrize("case, stage", [("seds", "SEDS K=2"),
                                         ("lpvds-damm-pqlf", "DAMM sampler"),
                                         ("lpvds-pcgmm-pqlf", "PCGMM sampler")])
def test_fit_reports_progress_to_a_callback(case, stage):
    records: list[Progress] = []
    model = _unfitted(case)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(POSITIONS, progress=records.append)
    mine = [r for r in records if r.stage == stage]
    assert mine, {r.stage for r in records}
    done = [r.done for r in mine]
    assert done == sorted(done) and done[0] == 1 and done[-1] <= mine[0].total
    if case == "seds":
        assert done[-1] == model.n_iter_
    with pytest.raises(TypeError, match="progress must be a callable"):
        _unfitted(case).fit(POSITIONS, progress="yes")


# -- scikit-learn's own checks --------------------------------------------------------------------
#: Why each of scikit-learn's generic checks that fit on generic data cannot apply: they pass
#: a target y of shape (n,) or (n, 1) (a DS maps positions in ℝ^d to velocities in ℝ^d, so
#: y must have X's shape) and no attractor (the target every DS converges to, which a fit
#: from arrays needs as a keyword). The project's equivalents are the tests above (fit
#: returns self, n_features_in_, predict shapes, order/subset invariance, pickling, exact
#: round trips, NotFittedError).
_NEEDS_DS_DATA = ("fits on generic regression data: y of shape (n,) or (n, 1), not velocities "
                  "of X's shape, and no attractor")
EXPECTED_FAILED = {name: _NEEDS_DS_DATA for name in (
    "check_fit_score_takes_y", "check_estimators_overwrite_params",
    "check_dont_overwrite_parameters", "check_estimators_fit_returns_self",
    "check_readonly_memmap_input", "check_n_features_in_after_fitting",
    "check_positive_only_tag_during_fit", "check_estimators_dtypes", "check_dtype_object",
    "check_pipeline_consistency", "check_estimators_nan_inf", "check_estimators_pickle",
    "check_f_contiguous_array_estimator", "check_regressors_train",
    "check_regressor_multioutput", "check_regressors_no_decision_function",
    "check_regressors_int", "check_non_transformer_estimators_n_iter",
    "check_methods_sample_order_invariance", "check_methods_subset_invariance",
    "check_fit2d_1sample", "check_fit2d_1feature", "check_dict_unchanged",
    "check_fit_idempotent", "check_fit_check_is_fitted", "check_n_features_in",
    "check_fit2d_predict1d", "check_requires_y_none", "check_estimator_sparse_tag",
    "check_estimator_sparse_array", "check_estimator_sparse_matrix", "check_complex_data",
    "check_estimators_empty_data_messages", "check_regressor_data_not_an_array",
    "check_supervised_y_2d", "check_sample_weight_equivalence_on_dense_data",
    "check_sample_weights_not_an_array", "check_sample_weights_list",
    "check_sample_weights_shape", "check_sample_weights_not_overwritten",
    "check_sample_weight_equivalence_on_sparse_data", "check_sample_weights_invariance",
    "check_fit_non_negative")}
#: Checks that must pass for every model (no generic data is fitted).
MUST_PASS = ("check_estimator_cloneable", "check_estimator_tags_renamed",
             "check_valid_tag_types", "check_estimator_repr", "check_no_attributes_set_in_init",
             "check_estimators_unfitted", "check_do_not_raise_errors_in_init_or_set_params",
             "check_mixin_order", "check_parameters_default_constructible",
             "check_get_params_invariance", "check_set_params")


@pytest.mark.parametrize("name", sorted(registered_models()))
def test_sklearn_check_estimator_where_it_applies(name):
    model = registered_models()[name]()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = check_estimator(model, expected_failed_checks=EXPECTED_FAILED, on_fail=None)
    status = {}
    for r in results:
        status.setdefault(r["check_name"], set()).add(r["status"])
    failed = {k: v for k, v in status.items() if "failed" in v}
    assert not failed, failed
    for check in MUST_PASS:
        assert status.get(check) == {"passed"}, (check, status.get(check))


def test_grid_search_example_picks_k_by_whole_demo_folds(capsys, monkeypatch, tmp_path):
    import runpy
    from pathlib import Path

    monkeypatch.setenv("STABLEDS_EXAMPLES_OUT", str(tmp_path))  # its figure, not in the checkout

    path = Path(__file__).resolve().parents[1] / "examples" / "grid_search_seds.py"
    search = runpy.run_path(str(path))["main"]()
    out = capsys.readouterr().out
    assert "best: SEDS(" in out
    scores = search.cv_results_["mean_test_score"]
    assert search.best_params_["n_components"] in (1, 2, 3, 4)
    assert scores.max() > 0.9 and scores.min() < scores.max()  # K matters on held-out demos
    assert search.best_estimator_.stability_certificate().holds
    assert (tmp_path / "grid_search_seds.png").is_file()
