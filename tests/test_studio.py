"""The studio's JSON API, through Flask's test client (no browser, no network)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

pytest.importorskip("flask")

from stableds.app.studio import Studio, add_studio_command, create_app, make_studio_server  # noqa: E402
from stableds.app.studio import fitting as studio_fitting  # noqa: E402
from stableds.app.studio import session as studio_session  # noqa: E402
from stableds.app.studio import views as studio_views  # noqa: E402
from stableds.data import builtin_names, load_demos  # noqa: E402
from stableds.formats import load_lpvds_yaml  # noqa: E402
from stableds.io import model_from_json  # noqa: E402
from stableds.methods import METHODS, make_model  # noqa: E402
from stableds.rollout import MovingTarget, rollout  # noqa: E402

BOX = [[-40.0, -10.0], [40.0, 50.0]]


def wait_job(client, job_id: str, timeout: float = 60.0):
    """Poll a job until it is done or failed; return the last response."""
    t0 = time.perf_counter()
    while True:
        resp = client.get(f"/api/job/{job_id}")
        if resp.json["state"] in ("done", "failed"):
            return resp
        assert time.perf_counter() - t0 < timeout, f"job still {resp.json['state']}"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def app():
    studio = Studio()
    yield create_app(studio)
    studio.close()


@pytest.fixture(scope="module")
def client(app):
    return app.test_client()


@pytest.fixture(scope="module")
def sshape(client):
    """builtin:sshape2d as the page receives it, thinned to 50 points per demo."""
    data = client.get("/api/dataset?spec=builtin:sshape2d").json
    demos = [{"points": d["points"][::4], "times": d["times"][::4]} for d in data["demos"]]
    return {"demos": demos, "attractor": data["attractor"]}


@pytest.fixture(scope="module")
def lpv_fit(client, sshape):
    resp = client.post("/api/fit", json={**sshape, "method": "lpvds-qlf", "k": 3, "box": BOX})
    assert resp.status_code == 202, resp.json
    done = wait_job(client, resp.json["job"])
    assert done.status_code == 200 and done.json["state"] == "done", done.json
    return done.json["result"]


def stored(app, model_id: str):
    return app.config["STUDIO"].model(model_id)


# -- catalogues ------------------------------------------------------------------------------------
def test_import_does_not_need_flask():
    code = ("import sys; sys.modules['flask'] = None; import stableds.app.studio as s\n"
            "try:\n    s.create_app()\nexcept ImportError as e:\n    print('ERR', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "ERR the studio needs Flask" in out.stdout
    assert "pip install 'stableds[studio]'" in out.stdout


def test_methods_match_make_model(client):
    methods = client.get("/api/methods").json["methods"]
    from stableds.methods import POSE_METHODS

    assert [m["name"] for m in methods] == [m for m in METHODS if m not in POSE_METHODS]
    for m in methods:
        if m["takes_k"]:
            make_model(m["name"], n_components=3)
        else:
            with pytest.raises(ValueError, match="infers the number of components"):
                make_model(m["name"], n_components=3)
    assert {m["name"]: m["takes_k"] for m in methods}["lpvds-damm-pqlf"] is False


def test_datasets_are_two_dimensional(client):
    data = client.get("/api/datasets").json
    assert "builtin:sshape2d" in data["builtin"] and "builtin:spiral2d" in data["builtin"]
    assert "builtin:thesis3d" not in data["builtin"]
    assert data["lasa_error"] is not None or "lasa:Sshape" in data["lasa"]


def test_dataset_payload_is_subsampled(client):
    data = client.get("/api/dataset?spec=builtin:sshape2d").json
    assert data["subsample"] == 2 and len(data["demos"]) == 6
    assert all(len(d["points"]) == 200 for d in data["demos"])
    pts = np.concatenate([d["points"] for d in data["demos"]])
    lower, upper = np.array(data["box"])
    assert np.all(pts >= lower - 1e-12) and np.all(pts <= upper + 1e-12)
    assert np.allclose(data["attractor"], 0.0)


def test_dataset_errors(client):
    resp = client.get("/api/dataset?spec=builtin:thesis3d")
    assert resp.status_code == 422 and "2-D demonstrations only" in resp.json["error"]
    if "pose6d" in builtin_names():
        resp = client.get("/api/dataset?spec=builtin:pose6d")
        assert resp.status_code == 422 and "2-D position demonstrations only" in resp.json["error"]
    resp = client.get("/api/dataset?spec=builtin:nope")
    assert resp.status_code == 422 and "sshape2d" in resp.json["error"]
    resp = client.get("/api/dataset?spec=/etc/passwd")
    assert resp.status_code == 400 and "builtin:NAME" in resp.json["error"]
    assert client.get("/api/dataset").status_code == 400


# -- fitting -----------------------------------------------------------------------------------
def test_lpvds_fit_result(app, lpv_fit, sshape):
    assert lpv_fit["certificate"]["holds"] is True and lpv_fit["certificate"]["kind"] == "qlf"
    # The badge's rate and arrival bound come from the certificate, not from a rollout.
    assert lpv_fit["certificate"]["rate"] > 0 and lpv_fit["certificate"]["time_bound_ratio"] > 0
    assert lpv_fit["model_class"] == "LPVDS" and lpv_fit["n_components"] == 3
    assert lpv_fit["yaml"] is True and lpv_fit["fit_time"] > 0
    assert len(lpv_fit["gaussians"]) == 3
    assert all(r["status"] == "converged" for r in lpv_fit["reproductions"])
    assert set(lpv_fit["metrics"]) >= {"rmse", "edot", "dtwd", "converged_fraction"}
    assert lpv_fit["metrics"]["converged_fraction"] == 1.0
    model = stored(app, lpv_fit["model"]).model
    field = lpv_fit["field"]
    xs, ys = np.array(field["xs"]), np.array(field["ys"])
    assert xs[0] == BOX[0][0] and xs[-1] == BOX[1][0] and ys[0] == BOX[0][1]
    assert len(xs) == 64 and len(ys) == 48          # the longer side gets 64 points
    j, i = 7, 23
    f = model.predict(np.array([xs[i], ys[j]]))
    assert field["u"][j][i] == pytest.approx(f[0], rel=1e-12)
    assert field["v"][j][i] == pytest.approx(f[1], rel=1e-12)
    # QLF: V = |x - x*|^2, computed here independently
    e = np.array([xs[i], ys[j]]) - model.attractor_
    assert field["lyapunov"][j][i] == pytest.approx(float(e @ e), rel=1e-12)
    assert lpv_fit["attractor"] == sshape["attractor"]


def test_gaussian_ellipses_match_covariances(app, lpv_fit):
    model = stored(app, lpv_fit["model"]).model
    for g, cov in zip(lpv_fit["gaussians"], model.covariances_, strict=True):
        c, s = np.cos(g["angle"]), np.sin(g["angle"])
        R = np.array([[c, -s], [s, c]])
        rebuilt = R @ np.diag(np.square(g["radii"])) @ R.T
        assert np.allclose(rebuilt, cov, rtol=1e-9, atol=1e-12)


def test_seds_far_field_is_not_drawn_as_a_gaussian():
    from stableds.data import load_builtin

    model = make_model("seds", n_components=3).fit(load_builtin("sshape2d"))
    assert model.far_field_ and len(model.weights_) == 4
    ellipses = studio_views.gaussian_ellipses(model)
    assert len(ellipses) == 3
    assert [e["mean"] for e in ellipses] == model.means_[:3, :2].tolist()


def test_rollout_matches_library(app, client, lpv_fit):
    entry = stored(app, lpv_fit["model"])
    resp = client.post("/api/rollout", json={"model": lpv_fit["model"], "start": [30.0, 30.0],
                                             "target_offset": [5.0, -3.0]})
    assert resp.status_code == 200, resp.json
    path = resp.json
    ref = rollout(entry.model, np.array([30.0, 30.0]), method="rk4",
                  perturbations=[MovingTarget(start=0.0, duration=0.0, offset=[5.0, -3.0])],
                  **entry.rollout)
    assert np.allclose(path["points"], ref.positions[0]) and path["status"] == "converged"
    moved = np.asarray(entry.model.attractor_) + [5.0, -3.0]
    assert np.allclose(path["target"], moved)
    assert np.linalg.norm(np.array(path["points"][-1]) - moved) <= ref.tol * 1.0000001
    still = client.post("/api/rollout", json={"model": lpv_fit["model"], "start": [30, 30]}).json
    assert np.allclose(still["target"], entry.model.attractor_)


def test_field_endpoint_on_shifted_box(app, client, lpv_fit):
    resp = client.post("/api/field", json={"model": lpv_fit["model"],
                                           "box": [[-10, 0], [10, 10]]})
    assert resp.status_code == 200
    f = resp.json
    model = stored(app, lpv_fit["model"]).model
    assert np.allclose(f["u"][0][0], model.predict(np.array([-10.0, 0.0]))[0])
    bad = client.post("/api/field", json={"model": lpv_fit["model"], "box": [[1, 1], [0, 2]]})
    assert bad.status_code == 400 and "xmin < xmax" in bad.json["error"]


def test_downloads(app, client, lpv_fit, tmp_path):
    model = stored(app, lpv_fit["model"]).model
    resp = client.get(f"/api/model/{lpv_fit['model']}.json")
    assert resp.status_code == 200 and "attachment" in resp.headers["Content-Disposition"]
    back = model_from_json(resp.get_data(as_text=True))
    X = np.array([[3.0, 20.0], [-15.0, 7.5]])
    assert np.array_equal(back.predict(X), model.predict(X))
    resp = client.get(f"/api/model/{lpv_fit['model']}.yaml")
    assert resp.status_code == 200
    doc = yaml.safe_load(resp.get_data(as_text=True))
    assert doc["K"] == 3 and doc["M"] == 2
    path = tmp_path / "m.yaml"
    path.write_bytes(resp.data)
    assert np.allclose(load_lpvds_yaml(path).predict(X), _mixture_field(model, X))


def _mixture_field(model, X):
    """The model's mixture without its off-data blend (issue 14), which has no lpvDS-lib form:
    what a YAML download holds."""
    from stableds.ds.base import mixture_cache, mixture_velocity
    return mixture_velocity(X, mixture_cache(model.weights_, model.means_, model.covariances_,
                                             model.A_, model.b_,
                                             temperature=float(model.temperature_)))


def test_gmr_has_no_certificate_and_no_yaml(client, sshape):
    drawn = {"demos": sshape["demos"]}          # no attractor: the mean of the last points
    resp = client.post("/api/fit", json={**drawn, "method": "gmr", "k": 2, "box": BOX})
    done = wait_job(client, resp.json["job"]).json
    assert done["state"] == "done", done
    result = done["result"]
    ends = np.mean([d["points"][-1] for d in sshape["demos"]], axis=0)
    assert np.allclose(result["attractor"], ends, rtol=0, atol=1e-12)
    assert result["certificate"]["holds"] is False and result["certificate"]["kind"] == "none"
    cert = result["certificate"]
    assert cert["rate"] is None and cert["time_bound_ratio"] is None
    assert result["field"]["lyapunov"] is None and result["yaml"] is False
    yaml_resp = client.get(f"/api/model/{result['model']}.yaml")
    assert yaml_resp.status_code == 400
    assert "for LPV-DS and SEDS models; this one is a GMRDS" in yaml_resp.json["error"]


def test_seds_exports_lpvds_yaml(app, client, sshape, tmp_path):
    # SEDS has the lpvDS form (A_k, b_k = -A_k x*): the page offers its YAML, which reloads exactly.
    resp = client.post("/api/fit", json={**sshape, "method": "seds", "k": 2, "box": BOX})
    done = wait_job(client, resp.json["job"]).json
    assert done["state"] == "done", done
    assert done["result"]["yaml"] is True
    model = stored(app, done["result"]["model"]).model
    yaml_resp = client.get(f"/api/model/{done['result']['model']}.yaml")
    assert yaml_resp.status_code == 200
    path = tmp_path / "seds.yaml"
    path.write_bytes(yaml_resp.data)
    X = np.array([[3.0, 20.0], [-15.0, 7.5], [-300.0, 400.0]])
    assert np.allclose(load_lpvds_yaml(path).predict(X), _mixture_field(model, X), rtol=1e-9,
                       atol=1e-12)


def test_damm_reports_sweeps_and_saves(app, client, sshape):
    thin = {"demos": [{"points": d["points"][::2], "times": d["times"][::2]}
                      for d in sshape["demos"]]}
    resp = client.post("/api/fit", json={**thin, "method": "lpvds-damm-pqlf"})   # default box
    job = app.config["STUDIO"].job(resp.json["job"])
    done = wait_job(client, resp.json["job"]).json
    assert done["state"] == "done", done
    progress = job.progress
    assert progress["stage"] == "clustering" and progress["iteration"] == progress["n_iter"]
    assert done["result"]["certificate"]["holds"] is True
    entry = stored(app, done["result"]["model"])
    assert entry.model.clustering == "damm"
    lower, upper = entry.demos.bounding_box()
    xs, ys = done["result"]["field"]["xs"], done["result"]["field"]["ys"]
    assert xs[0] < lower[0] and xs[-1] > upper[0] and ys[0] < lower[1] and ys[-1] > upper[1]
    assert client.get(f"/api/model/{done['result']['model']}.json").status_code == 200


# -- errors ------------------------------------------------------------------------------------
def test_too_few_points_is_422(client):
    resp = client.post("/api/fit", json={"demos": [{"points": [[1, 2], [3, 4]]}],
                                         "method": "lpvds-qlf", "box": BOX})
    assert resp.status_code == 422
    assert resp.json == {"error": "demonstration 1 has 2 point(s); each needs at least 3. Draw a "
                                  "longer stroke or undo this one."}


@pytest.mark.parametrize("body, status, message", [
    ({"demos": [], "method": "gmr", "box": BOX}, 400, "there are no demonstrations"),
    ({"method": "gmr", "box": BOX}, 400, "lacks the field 'demos'"),
    ({"demos": [{"points": [[0, 0], [1, 1], [2, 2]]}], "box": BOX}, 400,
     "lacks the field 'method'"),
    ({"demos": [{"points": [[0, 0], [1, 1], [2, 2]]}], "method": "gmr", "box": [[0, 0]]}, 400,
     "'box' must be [[xmin, ymin], [xmax, ymax]]"),
    ({"demos": [{"points": [[0, 0], [1, 1], [2, 2]]}], "method": "magic", "box": BOX}, 422,
     "method must be one of gmr"),
    ({"demos": [{"points": [[0, 0], [1, 1], [2, 2]]}], "method": "lpvds-damm-pqlf", "k": 3,
      "box": BOX}, 422, "infers the number of components"),
    ({"demos": [{"points": [[0, 0], [1, 1], [2, 2]]}], "method": "gmr", "k": 0, "box": BOX},
     400, "'k' must be 'auto'"),
    ({"demos": [{"points": [[0, 0], [1, 1], [2, 2]], "times": [0, 0.1, 0.1]}], "method": "gmr",
      "box": BOX}, 422, "increas"),
    ({"demos": [{"points": [[0, 0, 0], [1, 1, 1], [2, 2, 2]]}], "method": "gmr", "box": BOX}, 422,
     "2-D demonstrations"),
])
def test_fit_request_errors(client, body, status, message):
    resp = client.post("/api/fit", json=body)
    assert resp.status_code == status, resp.json
    assert message in resp.json["error"]


def test_non_json_body_is_400(client):
    resp = client.post("/api/fit", data="demos", content_type="text/plain")
    assert resp.status_code == 400 and "must be JSON" in resp.json["error"]


def test_failed_fit_reports_reason(client):
    # SEDS refuses demos whose ends are far apart (no attractor can be inferred).
    t = np.linspace(0, 1, 20)
    demos = [{"points": np.column_stack([t * 50, t * 10]).tolist(), "times": t.tolist()},
             {"points": np.column_stack([t * 10, 80 - t * 60]).tolist(), "times": t.tolist()}]
    resp = client.post("/api/fit", json={"demos": demos, "method": "seds", "k": 1, "box": BOX})
    assert resp.status_code == 202
    done = wait_job(client, resp.json["job"])
    assert done.status_code == 422 and done.json["state"] == "failed"
    assert done.json["error"].startswith("the fit failed: ")
    assert "Traceback" not in done.json["error"]


def test_internal_errors_are_generic_500(client, sshape, monkeypatch, caplog):
    def broken(*args, **kwargs):
        raise RuntimeError("secret detail")

    monkeypatch.setattr(studio_session, "result_payload", broken)
    resp = client.post("/api/fit", json={**sshape, "method": "gmr", "k": 1, "box": BOX})
    done = wait_job(client, resp.json["job"])
    assert done.status_code == 500
    assert done.json["error"] == ("internal error while fitting (RuntimeError); see the server "
                                  "log.")
    monkeypatch.setattr(studio_fitting, "method_catalog", broken)
    resp = client.get("/api/methods")
    assert resp.status_code == 500
    assert resp.json == {"error": "internal error (RuntimeError); see the server log."}


def test_unknown_ids_are_404(client):
    assert client.get("/api/job/nope").status_code == 404
    resp = client.get("/api/model/nope.json")
    assert resp.status_code == 404 and "press Fit again" in resp.json["error"]
    resp = client.post("/api/rollout", json={"model": "nope", "start": [0, 0]})
    assert resp.status_code == 404
    assert client.get("/api/nothing").status_code == 404


def test_rollout_errors(client, lpv_fit):
    resp = client.post("/api/rollout", json={"model": lpv_fit["model"], "start": [1.0]})
    assert resp.status_code == 422 and "starts must have 2 columns" in resp.json["error"]
    resp = client.post("/api/rollout", json={"model": lpv_fit["model"]})
    assert resp.status_code == 400 and "'start'" in resp.json["error"]


# -- demonstration files -------------------------------------------------------------------------
def test_demos_csv_round_trip(client, tmp_path):
    t = [0.0, 0.016, 0.035, 0.049]
    demos = [{"points": [[1.5, 2.0], [2.0, 2.5], [3.25, 2.0], [4.0, 1.0]], "times": t},
             {"points": [[9.0, 9.0], [7.0, 6.0], [5.0, 3.0]], "times": t[:3]}]
    resp = client.post("/api/demos.csv", json={"demos": demos, "smooth": True})
    assert resp.status_code == 200 and resp.mimetype == "text/csv"
    text = resp.get_data(as_text=True)
    assert text.splitlines()[0] == "demo,t,x,y"
    path = tmp_path / "demos.csv"
    path.write_text(text)
    back = load_demos(path)
    assert back.n_demos == 2
    for m, demo in enumerate(demos):
        assert np.array_equal(back.positions[m], demo["points"])   # smoothing is not applied
        assert np.array_equal(back.times[m], demo["times"])


def test_upload(client):
    csv = "demo,t,x,y\n" + "\n".join(f"{m},{0.1 * i},{i + m},{2 * i}" for m in range(2)
                                     for i in range(5))
    resp = client.post("/api/upload", data={"file": (_bytes(csv), "mine.csv")},
                       content_type="multipart/form-data")
    assert resp.status_code == 200, resp.json
    assert resp.json["name"] == "mine" and len(resp.json["demos"]) == 2
    assert resp.json["demos"][1]["points"][2] == [3.0, 4.0]
    resp = client.post("/api/upload", data={"file": (_bytes("demo,x\n0,1\n"), "bad.csv")},
                       content_type="multipart/form-data")
    assert resp.status_code == 422 and resp.json["error"].startswith("bad.csv: ")
    assert "stableds-studio" not in resp.json["error"]
    resp = client.post("/api/upload", data={"file": (_bytes("x"), "notes.txt")},
                       content_type="multipart/form-data")
    assert resp.status_code == 422 and ".csv" in resp.json["error"]
    assert client.post("/api/upload", data={}).status_code == 400


def _bytes(text: str):
    import io

    return io.BytesIO(text.encode())


# -- page and command ----------------------------------------------------------------------------
def test_page_and_assets_are_local(client):
    """The page is ES modules served from /static/ (no bundler): every module reached from
    main.js by its imports is served as JavaScript, imports only relative paths and names
    nothing on the network; every module in static/ is used."""
    import posixpath
    import re

    from stableds.app.studio.server import STATIC_DIR

    page = client.get("/")
    assert page.status_code == 200
    html = page.get_data(as_text=True)
    assert 'id="cert-badge"' in html
    assert '<script type="module" src="/static/main.js"></script>' in html
    assert "http://" not in html and "https://" not in html      # nothing from the network
    seen, todo = set(), ["/static/main.js"]
    while todo:
        asset = todo.pop()
        if asset in seen:
            continue
        seen.add(asset)
        resp = client.get(asset)
        assert resp.status_code == 200, asset
        assert "javascript" in resp.mimetype, (asset, resp.mimetype)
        text = resp.get_data(as_text=True)
        resp.close()
        assert "http://" not in text and "https://" not in text, asset
        for spec in re.findall(r'^import .* from "([^"]+)";$', text, flags=re.M):
            assert spec.startswith(("./", "../")), (asset, spec)
            todo.append(posixpath.normpath(posixpath.join(posixpath.dirname(asset), spec)))
    on_disk = {"/static/" + p.relative_to(STATIC_DIR).as_posix() for p in STATIC_DIR.rglob("*.js")}
    assert seen == on_disk
    css = client.get("/static/style.css")
    assert css.status_code == 200 and "https://" not in css.get_data(as_text=True)
    css.close()


def test_command_line_parser_and_server():
    parser = argparse.ArgumentParser(prog="stableds")
    sub = parser.add_subparsers(dest="command")
    lines = []
    add_studio_command(sub, report=lines.append)
    args = parser.parse_args(["studio", "--port", "0"])
    assert args.port == 0 and args.open_browser is False and callable(args.func)
    with pytest.raises(ValueError, match="--port must be an integer from 0 to 65535; got 70000"):
        make_studio_server(70000)
    server, url = make_studio_server(0)
    try:
        assert url == f"http://127.0.0.1:{server.server_port}/"
        with pytest.raises(OSError, match="pass --port with another number"):
            make_studio_server(server.server_port)
    finally:
        server.server_close()
        server.app.config["STUDIO"].close()


def test_job_snapshot_is_json(client, sshape):
    studio = client.application.config["STUDIO"]
    resp = client.post("/api/fit", json={**sshape, "method": "gmr", "k": 2, "box": BOX})
    job = studio.job(resp.json["job"])
    json.dumps(job.snapshot(), allow_nan=False)
    wait_job(client, job.id)
    json.dumps(job.snapshot(), allow_nan=False)


def _blocked_studio(**kw):
    """A studio whose one worker is busy until ``release`` is called (which also cancels
    the fits still queued, so none runs)."""
    import threading

    studio = Studio(**kw)
    event = threading.Event()
    studio._executor.submit(event.wait)

    def release():
        studio._executor.shutdown(wait=False, cancel_futures=True)
        event.set()
        studio.close()

    return studio, release


def test_queued_jobs_are_never_forgotten(sshape):
    """Issue 20: with more than 4 x max_models jobs submitted, the first ones are still known
    while queued (they used to answer 404)."""
    studio, release = _blocked_studio(max_models=1, max_pending=100)
    client = create_app(studio).test_client()
    body = {**sshape, "method": "gmr", "k": 1, "box": BOX}
    try:
        ids = [client.post("/api/fit", json=body).json["job"] for _ in range(7)]
        for job_id in ids:  # 7 > 4 * 1 queued jobs: all still answer
            resp = client.get(f"/api/job/{job_id}")
            assert resp.status_code == 200 and resp.json["state"] == "queued", resp.json
    finally:
        release()


def test_job_store_bounds_finished_jobs_only():
    from stableds.app.studio.jobs import Job, JobStore

    store = JobStore(max_finished=2, max_pending=10)
    jobs = [Job(id=f"j{i}", method="gmr") for i in range(6)]
    for job in jobs:
        store.add(job)
    jobs[0].update(state="fitting")
    jobs[1].update(state="evaluating")
    for job in jobs[2:]:
        job.update(state="done" if job.id != "j3" else "failed")
    store.prune()
    assert len(store) == 4                    # 2 running + the 2 newest finished
    assert [store.get(j).id for j in ("j0", "j1", "j4", "j5")] == ["j0", "j1", "j4", "j5"]
    for gone in ("j2", "j3"):
        with pytest.raises(KeyError, match=f"no fit job '{gone}'"):
            store.get(gone)


def test_too_many_pending_fits_are_refused(sshape):
    studio, release = _blocked_studio(max_pending=3)
    client = create_app(studio).test_client()
    body = {**sshape, "method": "gmr", "k": 1, "box": BOX}
    try:
        assert [client.post("/api/fit", json=body).status_code for _ in range(3)] == [202] * 3
        resp = client.post("/api/fit", json=body)
        assert resp.status_code == 429 and "3 fits are waiting" in resp.json["error"]
    finally:
        release()


def test_rollout_duration_gives_the_start_of_the_path(client, lpv_fit):
    """``duration`` (the page's requests while the target is dragged) truncates the same path."""
    body = {"model": lpv_fit["model"], "start": [-30.0, 40.0], "target_offset": [2.0, 1.0]}
    whole = client.post("/api/rollout", json=body).json
    dt = whole["dt"]
    part = client.post("/api/rollout", json={**body, "duration": 20 * dt}).json
    assert whole["status"] == "converged" and part["status"] == "max_steps"
    assert len(part["points"]) == 21 and len(whole["points"]) > 21
    np.testing.assert_allclose(part["points"], whole["points"][:21], rtol=0, atol=1e-9)
    for bad in (0, -1.0, "1", True, 1e400):      # 1e400 is sent as Infinity, not JSON
        resp = client.post("/api/rollout", json={**body, "duration": bad})
        assert resp.status_code == 400, bad
        assert "'duration' must be" in resp.json["error"] if bad != 1e400 \
            else "the number Infinity is outside the range" in resp.json["error"], resp.json

