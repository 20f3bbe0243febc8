"""lpvDS-lib YAML export / import, SEDS in the lpvDS form, lpvDS-lib's arithmetic."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy.stats import multivariate_normal

from stableds.app.cli import main
from stableds.demos import Demonstrations
from stableds.ds.gmr import GMRDS
from stableds.ds.lpvds import LPVDS
from stableds.ds.seds import SEDS
from stableds.exceptions import ModelFileError
from stableds.formats import (
    FAR_WEIGHT,
    LPVDS_LIB_UNDERFLOW,
    export_lpvds_yaml,
    load_lpvds_yaml,
    lpvds_lib_predict,
    lpvds_lib_weights,
    lpvds_yaml_text,
    model_from_lpvds_yaml,
)
from stableds.io import save


@pytest.fixture(scope="module")
def model():
    demos = []
    for m in range(2):
        s = np.linspace(0, 1, 120)
        demos.append(np.column_stack([(1 - s) * (3 + m) * np.cos(2 * s),
                                      (1 - s) * 2 * np.sin(5 * s) + (1 - s)]) + [1.0, -2.0])
    data = Demonstrations.from_arrays(demos, dt=0.02, attractor=[1.0, -2.0])
    # off_data="mixture": lpvDS-lib's format holds the mixture's field only.
    return LPVDS(constraint="pqlf", n_components=3, n_init=1, off_data="mixture").fit(data), data


@pytest.fixture(scope="module")
def seds(model):
    _, data = model
    with pytest.warns(Warning):  # a short solve: ConvergenceWarning at max_iter
        return SEDS(n_components=3, max_iter=60, off_data="mixture").fit(data)


def test_yaml_round_trip_is_exact(model, tmp_path):
    m, data = model
    path = export_lpvds_yaml(m, tmp_path / "ds.yml", name="test", x0_all=data.starts, dt=0.02)
    back = load_lpvds_yaml(path)
    X = np.random.default_rng(0).normal(size=(50, 2)) * 3
    # Floats are written in repr form and b_k = -A_k x* is recomputed by the same function,
    # so every parameter and therefore every prediction is bit-identical.
    assert np.array_equal(back.predict(X), m.predict(X))
    np.testing.assert_array_equal(back.P_, m.P_)
    assert back.stability_certificate().holds
    assert back.margin_ == m.margin_


def test_yaml_layout_is_column_major(model, tmp_path):
    m, _ = model
    doc = yaml.safe_load(export_lpvds_yaml(m, tmp_path / "ds.yml").read_text())
    assert doc["K"] == 3 and doc["M"] == 2
    assert doc["Mu"][:2] == list(m.means_[0])  # μ_1 is the first column of the M×K matrix
    assert doc["A"][:4] == [m.A_[0, 0, 0], m.A_[0, 1, 0], m.A_[0, 0, 1], m.A_[0, 1, 1]]
    assert len(doc["Sigma"]) == 12 and doc["attractor"] == [1.0, -2.0]


def test_yaml_without_P_is_a_qlf_model(model, tmp_path):
    m, _ = model
    path = export_lpvds_yaml(m, tmp_path / "ds.yml")
    doc = yaml.safe_load(path.read_text())
    for key in ("P", "margin", "constraint"):
        doc.pop(key)
    path.write_text(yaml.safe_dump(doc))
    back = load_lpvds_yaml(path)
    assert back.constraint == "qlf"
    np.testing.assert_array_equal(back.P_, np.eye(2))
    cert = back.stability_certificate()
    assert cert.kind == "qlf"  # recomputed with P = I: holds only if the A_k are QLF-stable
    assert cert.holds == bool(np.all(np.linalg.eigvalsh(back.A_ + np.swapaxes(back.A_, 1, 2))
                                     .max(axis=1) < 0))


def test_refuses_to_overwrite(model, tmp_path):
    m, _ = model
    path = export_lpvds_yaml(m, tmp_path / "ds.yml")
    with pytest.raises(FileExistsError, match=r"already exists; choose another path or pass "
                                              r"overwrite=True\.$"):
        export_lpvds_yaml(m, path)
    export_lpvds_yaml(m, path, overwrite=True)


def test_missing_key_and_wrong_size(model, tmp_path):
    m, _ = model
    path = export_lpvds_yaml(m, tmp_path / "ds.yml")
    doc = yaml.safe_load(path.read_text())
    bad = dict(doc)
    bad.pop("Sigma")
    (tmp_path / "a.yml").write_text(yaml.safe_dump(bad))
    with pytest.raises(ModelFileError, match="lacks the key"):
        load_lpvds_yaml(tmp_path / "a.yml")
    bad = dict(doc, A=doc["A"][:-1])
    (tmp_path / "b.yml").write_text(yaml.safe_dump(bad))
    with pytest.raises(ModelFileError, match="A has 11 numbers; K=3, M=2 need 12"):
        load_lpvds_yaml(tmp_path / "b.yml")
    (tmp_path / "c.yml").write_text("K: [1\n")
    with pytest.raises(ModelFileError, match="not a valid YAML"):
        load_lpvds_yaml(tmp_path / "c.yml")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_lpvds_yaml(tmp_path / "none.yml")


def test_export_rejects_other_models(model, tmp_path):
    with pytest.raises(TypeError, match="model must be a fitted LPVDS or SEDS"):
        export_lpvds_yaml(object(), tmp_path / "x.yml")
    _, data = model
    with pytest.raises(TypeError, match="got GMRDS"):  # b_k is free in GMR: no lpvDS form
        lpvds_yaml_text(GMRDS(n_components=2).fit(data))
    m = LPVDS(constraint="qlf", n_components=2, n_init=1).fit(data)
    # The default off-data blend (issue 14) has no lpvDS-lib form: the mixture is written.
    text = lpvds_yaml_text(m)
    assert "off_data='contract'" in text.split("\nname:")[0]
    back = model_from_lpvds_yaml(text)
    speed = np.sqrt(np.mean(np.sum(data.X_dot ** 2, axis=1)))   # β ≤ 2.5e-3 on the data
    np.testing.assert_allclose(back.predict(data.X), m.predict(data.X), rtol=0,
                               atol=5e-3 * speed)
    assert back.off_data == "mixture" and back.stability_certificate().holds
    m.b_ = m.b_ + 1e-3
    with pytest.raises(ValueError, match=r"not b_k = −A_k x\*"):
        lpvds_yaml_text(m)


def test_yaml_text_is_what_the_file_holds(model, tmp_path):
    """The studio serves the text without a temporary file: it must equal the exported file."""
    lpv, data = model
    path = export_lpvds_yaml(lpv, tmp_path / "m.yaml", name="n", x0_all=data.starts, dt=0.01)
    text = lpvds_yaml_text(lpv, name="n", x0_all=data.starts, dt=0.01)
    assert path.read_text(encoding="utf-8") == text
    assert yaml.safe_load(text)["name"] == "n"
    with pytest.raises(TypeError, match="LPVDS"):
        lpvds_yaml_text(object())


# -- SEDS in the lpvDS form ------------------------------------------------------------------
def test_seds_export_is_seds_predict_on_and_off_data(seds, model, tmp_path):
    """SEDS' f(x) = Σ h_k(x)(A_k x + b_k) with b_k = −A_k x* is the lpvDS form exactly."""
    _, data = model
    assert np.allclose(seds.b_, -np.einsum("kij,j->ki", seds.A_, seds.attractor_), rtol=0,
                       atol=1e-12)
    path = export_lpvds_yaml(seds, tmp_path / "seds.yml", name="seds", x0_all=data.starts)
    back = load_lpvds_yaml(path)
    assert back.constraint == "qlf" and back.n_components_ == len(seds.weights_)
    far = np.random.default_rng(1).normal(size=(400, 2)) * 50  # off the data (extent ~5)
    for X in (data.X, far):
        np.testing.assert_array_equal(back.predict(X), seds.predict(X))
    cert = back.stability_certificate()
    assert cert.holds and cert.kind == "qlf" and back.margin_ == seds.margin_
    doc = yaml.safe_load(path.read_text())
    assert doc["source_class"] == "SEDS" and doc["P"] == [1.0, 0.0, 0.0, 1.0]
    # SEDS' far field keeps lpvDS-lib's densities from underflowing near the data.
    np.testing.assert_allclose(lpvds_lib_predict(path.read_text(), data.X), seds.predict(data.X),
                               rtol=1e-9, atol=1e-12)


def test_cli_exports_seds(seds, tmp_path, capsys):
    model_file = save(seds, tmp_path / "seds.json")
    out = tmp_path / "seds.yml"
    assert main(["export", str(model_file), "-o", str(out)]) in (0, None)
    assert "wrote" in capsys.readouterr().out
    X = np.random.default_rng(2).normal(size=(30, 2)) * 10
    np.testing.assert_array_equal(load_lpvds_yaml(out).predict(X), seds.predict(X))


# -- the files lpvDS-lib ships ---------------------------------------------------------------
def _matlab_style(text: str) -> str:
    """The text as MATLAB/Java write it: K and M as floats, priors that sum to 1/2 (lpvDS-lib's
    own files do), numbers as 1.0e-03 / 8.6E-4 / 1e-3."""
    doc = yaml.safe_load(text)
    forms = ["{:.17e}", "{:.17E}", "{!r}"]
    lines = [f"name: {doc['name']}", f"K: {float(doc['K'])}", f"M: {float(doc['M'])}"]
    for key in ("Priors", "Mu", "Sigma", "A", "attractor"):
        values = [v / 2 for v in doc[key]] if key == "Priors" else doc[key]
        cells = [forms[i % 3].format(v) for i, v in enumerate(values)]
        cells = [c.replace("e-0", "e-") if i % 3 == 0 else c for i, c in enumerate(cells)]
        lines.append(f"{key}: [{', '.join(cells)}]")
    return "\n".join(lines) + "\ndt: 0.01\n"


def test_imports_matlab_style_files(model):
    m, data = model
    text = _matlab_style(lpvds_yaml_text(m))
    assert "K: 3.0" in text and "E-" in text and "e-" in text
    back = model_from_lpvds_yaml(text)
    assert back.n_components_ == 3 and back.constraint == "qlf"  # no P: the identity
    assert np.isclose(back.weights_.sum(), 1.0)
    X = np.vstack([data.X, np.random.default_rng(3).normal(size=(100, 2)) * 10])
    np.testing.assert_allclose(back.predict(X), m.predict(X), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("bad, message", [
    ("K: 3.5", "K must be a positive integer"), ("K: true", "K must be a positive integer"),
    ("M: 0.0", "M must be a positive integer")])
def test_counts_must_be_integers(model, bad, message):
    text = lpvds_yaml_text(model[0]).splitlines()
    key = bad.split(":")[0]
    text = [bad if line.startswith(f"{key}:") else line for line in text]
    with pytest.raises(ModelFileError, match=message):
        model_from_lpvds_yaml("\n".join(text))


def test_negative_priors_are_refused(model):
    doc = yaml.safe_load(lpvds_yaml_text(model[0]))
    doc["Priors"][0] = -doc["Priors"][0]
    with pytest.raises(ModelFileError, match="Priors must be non-negative"):
        model_from_lpvds_yaml(yaml.safe_dump(doc))


def test_header_names_the_fallback(model):
    text = lpvds_yaml_text(model[0])
    head = [line for line in text.splitlines() if line.startswith("#")]
    assert any("equal weights" in line for line in head)
    assert any("lpvds_lib_predict" in line for line in head)
    assert yaml.safe_load(text)["K"] == 3  # the comments do not disturb the YAML


# -- lpvDS-lib's arithmetic ------------------------------------------------------------------
def _lib_reference(text: str, X: np.ndarray) -> np.ndarray:
    """lpvDS-lib's compute_f written out point by point: densities without logarithms
    (scipy's pdf), equal weights where their weighted sum is below 1e-100."""
    doc = yaml.safe_load(text)
    K, M = int(doc["K"]), int(doc["M"])
    pri = np.array(doc["Priors"])
    mu = np.array(doc["Mu"]).reshape(K, M)
    cov = [np.array(c).reshape(M, M).T for c in np.array(doc["Sigma"]).reshape(K, M * M)]
    A = [np.array(a).reshape(M, M).T for a in np.array(doc["A"]).reshape(K, M * M)]
    att = np.array(doc["attractor"])
    out = []
    for x in X:
        g = np.array([pri[k] * multivariate_normal(mu[k], cov[k]).pdf(x) for k in range(K)])
        g = np.full(K, 1.0 / K) if g.sum() < 1e-100 else g / g.sum()
        out.append(sum(g[k] * A[k] for k in range(K)) @ (x - att))
    return np.array(out)


def _fallback(model, X):
    """Where Σ_k π_k N(x | k) < 1e-100, from the log-weights (no underflow)."""
    logw = np.log(model.weights_) + np.column_stack([
        multivariate_normal(mu, S).logpdf(X)
        for mu, S in zip(model.means_, model.covariances_, strict=True)])
    top = logw.max(axis=1)
    return top + np.log(np.exp(logw - top[:, None]).sum(axis=1)) < np.log(LPVDS_LIB_UNDERFLOW)


def test_lpvds_lib_predict_matches_the_reference_and_differs_only_in_the_fallback(model):
    m, data = model
    text = lpvds_yaml_text(m)
    g = np.linspace(-1, 1, 25)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2) * 120 + m.attractor_
    X = np.vstack([data.X, grid])
    lib = lpvds_lib_predict(text, X)
    np.testing.assert_allclose(lib, _lib_reference(text, X), rtol=1e-9, atol=1e-9)
    fallback = _fallback(m, X)
    assert not fallback[:len(data.X)].any()      # on the data the sum never underflows ...
    assert 0.2 < fallback.mean() < 0.999          # ... on a wide grid it does
    ours = m.predict(X)
    differ = np.linalg.norm(ours - lib, axis=1) > 1e-6 * np.linalg.norm(ours, axis=1) + 1e-9
    np.testing.assert_array_equal(differ, fallback)  # they differ exactly in the fallback
    np.testing.assert_array_equal(lpvds_lib_weights(text, X)[1], fallback)
    mean_A = m.A_.mean(axis=0)
    np.testing.assert_allclose(lib[fallback], (X[fallback] - m.attractor_) @ mean_A.T,
                               rtol=1e-12)
    np.testing.assert_allclose(lpvds_lib_predict(text, X[0]), lib[0])  # (M,) -> (M,)


def test_lpvds_lib_predict_one_component_and_attractor(model):
    m, _ = model
    doc = yaml.safe_load(lpvds_yaml_text(m))
    one = dict(doc, K=1, Priors=[1.0], Mu=doc["Mu"][:2], Sigma=doc["Sigma"][:4], A=doc["A"][:4])
    text = yaml.safe_dump(one)
    X = np.random.default_rng(4).normal(size=(20, 2)) * 1e3  # far: K = 1 never falls back
    A = np.array(doc["A"][:4]).reshape(2, 2).T
    np.testing.assert_allclose(lpvds_lib_predict(text, X), (X - m.attractor_) @ A.T, rtol=1e-12)
    np.testing.assert_allclose(lpvds_lib_predict(text, X, attractor=[0.0, 0.0]), X @ A.T,
                               rtol=1e-12)


def test_far_field_export_removes_the_difference(model, tmp_path, capsys):
    m, data = model
    text = lpvds_yaml_text(m, far_field=True)
    written = model_from_lpvds_yaml(text)
    assert written.n_components_ == 4 and yaml.safe_load(text)["far_field"] is True
    assert written.weights_[-1] == FAR_WEIGHT and written.stability_certificate().holds
    g = np.linspace(-1, 1, 25)
    X = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2) * 1e4 + m.attractor_
    X = np.vstack([data.X, X, [[1e9, -1e9]]])   # the last point underflows every density
    assert _fallback(written, X)[-1]
    np.testing.assert_allclose(lpvds_lib_predict(text, X), written.predict(X), rtol=1e-9,
                               atol=1e-9)
    np.testing.assert_allclose(written.predict(data.X), m.predict(data.X), rtol=1e-8,
                               atol=1e-10)
    model_file = save(m, tmp_path / "lpv.json")
    out = tmp_path / "far.yml"
    main(["export", str(model_file), "--far-field", "-o", str(out)])
    assert out.read_text().count("\n") and load_lpvds_yaml(out).n_components_ == 4
    capsys.readouterr()
