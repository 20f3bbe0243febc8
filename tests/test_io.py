"""Model files: exact round trips and clear errors for bad files."""

import json
from pathlib import Path

import numpy as np
import pytest

from stableds import GMRDS, Demonstrations
from stableds.exceptions import ModelFileError
from stableds.io import SCHEMA_VERSION, _migrate_v1, load, model_from_json, model_to_json, save


@pytest.fixture(scope="module")
def model():
    t = np.linspace(0, 1, 150)
    demos = Demonstrations.from_arrays([np.c_[np.cos(3 * t) * (1 - t), np.sin(3 * t) * (1 - t)]],
                                       dt=0.01, attractor=[0, 0])
    return GMRDS(n_components=3, random_state=4).fit(demos)


def test_round_trip_is_exact(model, tmp_path):
    path = save(model, tmp_path / "m.json")
    again = load(path)
    X = np.random.default_rng(0).normal(size=(200, 2))
    np.testing.assert_array_equal(model.predict(X), again.predict(X))
    assert again.get_params() == model.get_params()
    doc = json.loads(path.read_text())
    assert doc["schema_version"] == SCHEMA_VERSION and doc["class"] == "GMRDS"


def test_save_refuses_to_overwrite(model, tmp_path):
    path = save(model, tmp_path / "m.json")
    with pytest.raises(FileExistsError, match="already exists"):
        save(model, path)
    save(model, path, overwrite=True)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.pop("state"), "lacks the field 'state'"),
        (lambda d: d.update(schema_version=99), "schema_version 99"),
        (lambda d: d.update(format="other"), "not a stableds model file"),
        (lambda d: d.update({"class": "Nope"}), "unknown model class 'Nope'"),
        (lambda d: d["state"].pop("A_"), r"state lacks the field\(s\) \['A_'\]"),
        (lambda d: d["state"]["A_"].update(shape=[7, 7]), "corrupted array"),
    ],
)
def test_bad_files_give_clear_errors(model, mutate, message):
    doc = json.loads(model_to_json(model))
    mutate(doc)
    with pytest.raises(ModelFileError, match=message):
        model_from_json(json.dumps(doc))


def test_corrupted_and_missing_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "stableds-model", "sche')
    with pytest.raises(ModelFileError, match="not valid JSON"):
        load(bad)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load(tmp_path / "missing.json")


def _array(values):
    arr = np.asarray(values, dtype=float)
    return {"__ndarray__": True, "dtype": "float64", "shape": list(arr.shape),
            "data": arr.ravel().tolist()}


def _transposed_means(d):
    m = np.asarray(d["state"]["means_"]["data"]).reshape(d["state"]["means_"]["shape"])
    d["state"]["means_"] = _array(m.T)


def _negative_prior(d):
    p = np.asarray(d["state"]["weights_"]["data"])
    p[0] = -p[0]
    d["state"]["weights_"] = _array(p)


def _nan_in_A(d):
    d["state"]["A_"]["data"][0] = None


def _indefinite_covariance(d):
    c = d["state"]["covariances_"]
    c["data"][0] = -abs(c["data"][0]) - 1.0


@pytest.mark.parametrize(
    "mutate, message",
    [
        (_transposed_means, r"GMRDS field 'means_' must have shape \(3, 2\); got shape \(2, 3\)"),
        (lambda d: d["state"].update(attractor_=None), "GMRDS field 'attractor_' must be numeric"),
        (lambda d: d["state"].update(attractor_="abc"), "GMRDS field 'attractor_' must be numeric"),
        (_negative_prior, "'weights_' must be K ≥ 1 non-negative weights summing to 1"),
        (_nan_in_A, "field 'A_' .*NaN, infinite or missing"),
        (_indefinite_covariance, "'covariances_' holds a matrix that is not positive definite"),
    ],
)
def test_edited_state_is_refused_on_load(model, mutate, message):
    doc = json.loads(model_to_json(model))
    mutate(doc)
    with pytest.raises(ModelFileError, match=message):
        model_from_json(json.dumps(doc))


@pytest.fixture(scope="module")
def lpv_model():
    from stableds import LPVDS

    t = np.linspace(0, 1, 120)
    demos = Demonstrations.from_arrays([np.c_[np.cos(2 * t) * (1 - t), np.sin(2 * t) * (1 - t)]],
                                       dt=0.01, attractor=[0, 0])
    return LPVDS(constraint="pqlf", n_components=2).fit(demos)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d["params"].update(constraint="zzz"), "constraint must be one of"),
        (lambda d: d["state"].update(P_=_array(np.eye(4)[:1])),
         r"LPVDS field 'P_' must have shape \(2, 2\); got shape \(1, 4\)"),
    ],
)
def test_edited_lpvds_file_is_refused(lpv_model, mutate, message):
    doc = json.loads(model_to_json(lpv_model))
    mutate(doc)
    with pytest.raises(ModelFileError, match=message):
        model_from_json(json.dumps(doc))


def test_deeply_nested_json_and_folders(model, tmp_path):
    with pytest.raises(ModelFileError, match="nesting depth is 100,000, above the limit of 64"):
        model_from_json("[" * 100000 + "]" * 100000)
    with pytest.raises(IsADirectoryError, match="is a folder, not a model file"):
        load(tmp_path)
    with pytest.raises(IsADirectoryError, match="is a folder; pass a file name"):
        save(model, tmp_path, overwrite=True)
    with pytest.raises(TypeError, match="model must be a fitted stableds model; got str"):
        save("abc", tmp_path / "m.json")


def test_save_creates_missing_folders(model, tmp_path):
    path = save(model, tmp_path / "new" / "deeper" / "m.json")
    np.testing.assert_array_equal(load(path).predict(np.ones(2)), model.predict(np.ones(2)))


# -- schema 1 files (written by stableds before the names were unified) -----------------------
DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("name, margin_owner", [("seds", "SEDS"), ("lpvds", "LPVDS"),
                                                ("pose", "PoseDS")])
def test_schema_1_files_load_migrated_and_predict_as_when_written(name, margin_owner):
    """``tests/data/<name>_v1.json`` were written by the schema-1 code (SEDS(epsilon=...),
    LPVDS(eps=...), ``priors_``, ``epsilon_``; the pose model nests a SEDS position part and
    an LPV-DS orientation part), with ``v1_predictions.json`` the predictions it made."""
    doc = json.loads((DATA / f"{name}_v1.json").read_text())
    assert doc["schema_version"] == 1 and SCHEMA_VERSION == 2
    old = load(DATA / f"{name}_v1.json")
    expected = json.loads((DATA / "v1_predictions.json").read_text())[name]
    X = np.asarray(expected["X"])
    np.testing.assert_allclose(old.predict(X), expected["predict"], rtol=1e-12, atol=1e-12)
    fresh = model_from_json(model_to_json(old))          # a v2 round trip of the migrated model
    np.testing.assert_array_equal(fresh.predict(X), old.predict(X))
    text = model_to_json(old)
    assert json.loads(text)["schema_version"] == 2
    for stale in ('"epsilon"', '"epsilon_"', '"eps"', '"priors_"', '"n_sweeps"'):
        assert stale not in text
    assert old.stability_certificate().holds and fresh.stability_certificate().holds
    parts = [old] if name != "pose" else [old.position_, old.orientation_.learner_]
    for part in parts:
        assert part.weights_.sum() == pytest.approx(1.0)
        assert part.margin_ > 0 and part.get_params()["margin"] == 0.05
    if name == "seds":
        assert np.all(old.margins_ >= old.margin_)


def test_migration_renames_nested_specs_and_refuses_unknown_versions():
    v1 = {"class": "PoseDS", "params": {"position_learner": {
              "class": "SEDS", "params": {"epsilon": 0.1}}, "orientation_learner": "lpvds-qlf"},
          "state": {"position_state_": {"class": "LPVDS", "params": {"eps": 0.2},
                                        "state": {"priors_": [1.0], "margin_": 0.3}},
                    "orientation_state_": {"class": "PCGMM", "params": {"n_sweeps": 5}}}}
    out = _migrate_v1(v1)
    assert out["params"]["position_learner"]["params"] == {"margin": 0.1}
    assert out["params"]["orientation_learner"] == "lpvds-qlf"
    assert out["state"]["position_state_"]["params"] == {"margin": 0.2}
    assert out["state"]["position_state_"]["state"] == {"weights_": [1.0], "margin_": 0.3}
    assert out["state"]["orientation_state_"]["params"] == {"n_iter": 5}
    doc = json.loads((DATA / "seds_v1.json").read_text())
    for version in (0, 3, True):
        doc["schema_version"] = version
        with pytest.raises(ModelFileError, match="reads versions 1 to 2"):
            model_from_json(json.dumps(doc))


def test_model_files_carry_the_certificate_rate_and_it_is_recomputed(lpv_model):
    doc = json.loads(model_to_json(lpv_model))
    cert = lpv_model.stability_certificate()
    assert doc["certificate"] == {"kind": "pqlf", "holds": True, "rate": cert.rate}
    assert cert.rate > 0
    assert model_from_json(json.dumps(doc)).stability_certificate().rate == cert.rate
    # A rate edited in the file is refused, with both numbers.
    doc["certificate"]["rate"] = cert.rate * 10
    with pytest.raises(ModelFileError, match=r"disagrees with the one recomputed.*rate="):
        model_from_json(json.dumps(doc))
    # Matrices edited so that the rate changes (still certified) are refused as well.
    doc = json.loads(model_to_json(lpv_model))
    A = np.asarray(doc["state"]["A_"]["data"], dtype=float) * 2.0
    doc["state"]["A_"]["data"] = A.tolist()
    b = np.asarray(doc["state"]["b_"]["data"], dtype=float) * 2.0
    doc["state"]["b_"]["data"] = b.tolist()
    with pytest.raises(ModelFileError, match="never trusted"):
        model_from_json(json.dumps(doc))
    # Without the summary the matrices load as they are (the certificate is recomputed).
    del doc["certificate"]
    assert model_from_json(json.dumps(doc)).stability_certificate().rate == pytest.approx(
        2 * cert.rate)
    doc["certificate"] = "fast"
    with pytest.raises(ModelFileError, match="'certificate' must be an object"):
        model_from_json(json.dumps(doc))


def test_uncertified_model_files_store_a_null_rate(model):
    doc = json.loads(model_to_json(model))
    assert doc["certificate"] == {"kind": "none", "holds": False, "rate": None}
    assert isinstance(model_from_json(json.dumps(doc)), GMRDS)
