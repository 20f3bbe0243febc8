"""Issue 19: the studio obeys only its own page, refuses oversized and malformed requests with a
4xx and a one-line message, cancels fits and bounds its queue.

Each case the issue found is kept here (a foreign ``Origin`` starting a fit, a cross-origin
multipart upload, ``Host: evil.example``, a 622 KB upload inflating to 640 MB, deeply nested
JSON, points as strings, K = inf, a very long file name, DELETE on a running fit), with a
fuzz test over every endpoint. The real-browser versions are in test_studio_browser.py.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import threading
import time
import zipfile

import numpy as np
import pytest

pytest.importorskip("flask")
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from stableds.app.studio import RequestError, Studio, create_app  # noqa: E402
from stableds.app.studio import datasets as studio_datasets  # noqa: E402
from stableds.app.studio import session as studio_session  # noqa: E402
from stableds.app.studio.jobs import Job, JobStore  # noqa: E402
from stableds.app.studio.limits import (  # noqa: E402
    MIB,
    StudioLimits,
    parse_body,
    reader_limits,
)
from stableds.app.studio.security import TOKEN_HEADER, Guard, refusal  # noqa: E402
from stableds.data import load_demos  # noqa: E402
from stableds.data import loaders as data_loaders  # noqa: E402
from stableds.exceptions import LimitError  # noqa: E402
from stableds.io import Limits  # noqa: E402

PORT = 8050
ORIGIN = f"http://127.0.0.1:{PORT}"
PTS = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]
T = np.linspace(0.0, 1.0, 12)
DEMOS = [{"points": np.column_stack([10 - 10 * T, 5 - 5 * T ** 2]).tolist(), "times": T.tolist()},
         {"points": np.column_stack([-8 + 8 * T, 6 - 6 * T]).tolist(), "times": T.tolist()}]


def wait_until(predicate, timeout=60.0):
    t0 = time.perf_counter()
    while not predicate():
        assert time.perf_counter() - t0 < timeout, "timed out"
        time.sleep(0.02)


def one_line_error(resp):
    """The response is JSON with a one-line, non-empty error message."""
    assert resp.mimetype == "application/json", (resp.status_code, resp.data[:200])
    message = resp.json["error"]
    assert isinstance(message, str) and message and "\n" not in message
    assert "Traceback" not in message
    return message


def blocked(studio):
    """Occupy the studio's one worker until the returned event is set."""
    event = threading.Event()
    studio._executor.submit(event.wait)
    return event


@pytest.fixture
def app():
    studio = Studio()
    app = create_app(studio, port=PORT, token="launch-token")
    yield app
    studio.close()


@pytest.fixture
def page(app):
    return app.test_client()                 # the studio's own page: Host, Origin, token


@pytest.fixture
def bare(app):
    return app.test_client(as_page=False)    # no Origin, no token; Host given per request


# -- who may drive the studio --------------------------------------------------------------------
GUARD = Guard(port=PORT, token="secret")
OWN = {"Host": f"127.0.0.1:{PORT}", "Origin": ORIGIN, TOKEN_HEADER: "secret"}


def check(method="POST", path="/api/fit", cookies=None, **headers):
    given_headers = {k: v for k, v in {**OWN, **headers}.items() if v is not None}
    return refusal(GUARD, method=method, path=path, headers=given_headers, cookies=cookies or {})


def test_refusal_rules():
    assert check() is None
    assert check(Host=f"localhost:{PORT}", Origin=f"http://localhost:{PORT}") is None
    assert "Host 'evil.example' is not this studio's address" in check(Host="evil.example")
    assert "Host" in check(Host=f"127.0.0.1:{PORT + 1}")
    assert "Host" in check(method="GET", path="/", Host="evil.example:8050")  # the page too
    assert "from 'http://evil.example'" in check(Origin="http://evil.example")
    assert "another web page" in check(Origin=f"http://127.0.0.1:{PORT + 1}")  # another port
    assert "another web page" in check(Origin="null")                           # sandboxed
    assert check(Origin=None, Referer=f"{ORIGIN}/") is None
    assert "referred by" in check(Origin=None, Referer=f"{ORIGIN}.evil.example/")
    assert "neither Origin nor Referer" in check(Origin=None)
    assert "lacks the studio's token" in check(**{TOKEN_HEADER: None})
    assert "wrong studio token" in check(**{TOKEN_HEADER: "guess"})
    # GET (downloads are navigations): the cookie may stand in for the header; never for POST
    cookie = {GUARD.cookie: "secret"}
    assert check("GET", "/api/model/x.json", cookie, Origin=None, **{TOKEN_HEADER: None}) is None
    assert "token" in check("POST", "/api/fit", cookie, **{TOKEN_HEADER: None})
    assert "token" in check("GET", "/api/methods", {"stableds_studio_1": "secret"},
                            **{TOKEN_HEADER: None})            # another port's cookie
    # the page and its scripts need no token, only the right Host
    assert check("GET", "/", Origin=None, **{TOKEN_HEADER: None}) is None
    assert check("GET", "/static/main.js", Origin=None, **{TOKEN_HEADER: None}) is None


def test_foreign_origin_cannot_start_a_fit(app, bare):
    studio = app.config["STUDIO"]
    body = {"demos": DEMOS, "method": "gmr", "k": 1}
    host = {"Host": f"127.0.0.1:{PORT}", TOKEN_HEADER: "launch-token"}
    for origin in ("http://evil.example", f"http://127.0.0.1:{PORT + 1}", "null"):
        resp = bare.post("/api/fit", json=body, headers={**host, "Origin": origin})
        assert resp.status_code == 403
        assert one_line_error(resp).startswith("refused: a request from")
    assert len(studio._jobs) == 0
    resp = bare.post("/api/fit", json=body, headers={**host, "Origin": ORIGIN})
    assert resp.status_code == 202


def test_cross_origin_multipart_upload_is_not_processed(app, bare, monkeypatch):
    calls = []
    monkeypatch.setattr(studio_datasets, "load_upload", lambda *a, **k: calls.append(a) or {})
    csv = b"demo,x,y\n0,1,2\n0,2,3\n0,3,4\n"
    for headers in ({"Origin": "http://evil.example"}, {},   # a form from elsewhere / no origin
                    {"Referer": "http://evil.example/page.html"}):
        resp = bare.post("/api/upload", data={"file": (io.BytesIO(csv), "d.csv")},
                         content_type="multipart/form-data",
                         headers={"Host": f"127.0.0.1:{PORT}", **headers,
                                  TOKEN_HEADER: "launch-token"})
        assert resp.status_code == 403 and "refused" in one_line_error(resp)
    assert calls == []


def test_dns_rebinding_host_is_refused(bare, page):
    for path in ("/", "/api/methods", "/static/main.js"):
        resp = bare.get(path, headers={"Host": "evil.example"})
        assert resp.status_code == 403 and "DNS rebinding" in one_line_error(resp), path
    resp = page.get("/api/methods", headers={"Host": "evil.example:8050"})
    assert resp.status_code == 403


def test_token_is_required_and_per_launch(app, bare):
    host = {"Host": f"127.0.0.1:{PORT}"}
    assert bare.get("/api/methods", headers=host).status_code == 403
    wrong = bare.get("/api/methods", headers={**host, TOKEN_HEADER: "old-launch"})
    assert wrong.status_code == 403 and "reload the page" in one_line_error(wrong)
    assert bare.get("/api/methods", headers={**host, TOKEN_HEADER: "launch-token"}).status_code \
        == 200
    page_html = bare.get("/", headers=host)
    assert page_html.status_code == 200
    assert '<meta name="stableds-token" content="launch-token">' in page_html.text
    assert page_html.headers["Cache-Control"] == "no-store"
    cookie = page_html.headers["Set-Cookie"]
    assert cookie.startswith(f"stableds_studio_{PORT}=launch-token;")
    assert "SameSite=Strict" in cookie and "HttpOnly" in cookie
    # the cookie the page received lets GET requests (download links) through, not POSTs
    assert bare.get("/api/methods", headers=host).status_code == 200
    resp = bare.post("/api/demos.csv", json={"demos": DEMOS}, headers={**host, "Origin": ORIGIN})
    assert resp.status_code == 403 and "X-Stableds-Token header" in one_line_error(resp)
    # a new launch has a new token
    other = create_app(Studio(workers=1), port=PORT)
    token = other.config["STUDIO_GUARD"].token
    assert token != "launch-token" and len(token) >= 40
    other.config["STUDIO"].close()


def test_preflight_from_another_origin_is_refused(bare):
    resp = bare.options("/api/fit", headers={
        "Host": f"127.0.0.1:{PORT}", "Origin": "http://evil.example",
        "Access-Control-Request-Method": "POST",
        "Access-Control-Request-Headers": "content-type"})
    assert resp.status_code == 403
    assert "Access-Control-Allow-Origin" not in resp.headers


def test_responses_forbid_framing(page):
    resp = page.get("/")
    assert resp.headers["X-Frame-Options"] == "DENY"
    assert "frame-ancestors 'none'" in resp.headers["Content-Security-Policy"]
    assert resp.headers["X-Content-Type-Options"] == "nosniff"


def test_bound_port_is_the_checked_one():
    from stableds.app.studio import make_studio_server

    server, url = make_studio_server(0)
    try:
        guard = server.app.config["STUDIO_GUARD"]
        assert guard.port == server.server_port and url == guard.origin + "/"
    finally:
        server.server_close()
        server.app.config["STUDIO"].close()


# -- size limits ---------------------------------------------------------------------------------
def zip_bomb(n_bytes: int) -> bytes:
    """An .npz whose one member inflates to ``n_bytes`` of zeros (a valid float64 array)."""
    from numpy.lib import format as npy_format

    out = io.BytesIO()
    header = io.BytesIO()
    npy_format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                               "shape": ((n_bytes - 128) // 16, 2)})
    chunk = bytes(4 * MIB)
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as archive, \
            archive.open("positions.npy", "w", force_zip64=True) as fh:
        fh.write(header.getvalue())
        left = (n_bytes - 128) // 16 * 16
        while left > 0:
            fh.write(chunk[:min(left, len(chunk))])
            left -= len(chunk)
    return out.getvalue()


def upload(client, content: bytes, name: str):
    return client.post("/api/upload", data={"file": (io.BytesIO(content), name)},
                       content_type="multipart/form-data")


def test_zip_bomb_is_refused_before_inflating(page, monkeypatch):
    """The issue's case: 622 KB that inflates to 640 MB, refused from the zip directory."""
    bomb = zip_bomb(640 * MIB)
    assert len(bomb) < MIB
    monkeypatch.setattr(data_loaders, "read_npz_member",
                        lambda *a, **k: pytest.fail("a member of a zip bomb was inflated"))
    resp = upload(page, bomb, "bomb.npz")
    assert resp.status_code == 413
    assert one_line_error(resp) == (
        f"bomb.npz: the archive's inflated size (1 member(s), {len(bomb):,} bytes compressed) "
        "is 640.0 MiB, above the limit of 64.0 MiB; stableds studio --max-inflated-mb "
        "changes it.")


def npy_bytes(shape, payload: bytes = b"") -> bytes:
    from numpy.lib import format as npy_format

    out = io.BytesIO()
    npy_format.write_array_header_1_0(out, {"descr": "<f8", "fortran_order": False,
                                            "shape": shape})
    return out.getvalue() + payload


def test_array_headers_that_claim_too_much_are_refused(page):
    claims = npy_bytes((10 ** 11, 2), bytes(64))          # a header claiming 1e11 rows
    resp = upload(page, claims, "big.npy")
    assert resp.status_code == 413 and one_line_error(resp) == (
        "big.npy: the array shape (100000000000, 2) (elements) is 200,000,000,000, above the "
        "limit of 8,388,608; stableds studio --max-inflated-mb changes it.")
    small = io.BytesIO()                                  # ... inside a small archive member
    with zipfile.ZipFile(small, "w") as archive:
        archive.writestr("positions.npy", claims)
    resp = upload(page, small.getvalue(), "big.npz")
    assert resp.status_code == 413 and "'positions.npy': the array shape (100000000000, 2)" \
        in one_line_error(resp)
    short = npy_bytes((1000, 2), bytes(64))               # under the caps, but truncated
    for content, name in [(short, "short.npy"), (_zipped(short), "short.npz")]:
        resp = upload(page, content, name)
        assert resp.status_code == 422 and "the header declares 16,000 bytes of data " \
            "(shape (1000, 2), float64) but only 64 follow"  in one_line_error(resp), resp.json


def _zipped(member: bytes) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as archive:
        archive.writestr("positions.npy", member)
    return out.getvalue()


def test_archive_members_are_counted():
    many = io.BytesIO()
    with zipfile.ZipFile(many, "w") as archive:
        for i in range(5):
            archive.writestr(f"demo_{i}.npy", npy_bytes((3, 2), bytes(48)))
    with pytest.raises(LimitError, match="the number of archive members is 5, above the limit "
                       "of 4"):
        data_loaders.check_archive(many.getvalue(), label="m.npz",
                                   limits=Limits(max_archive_members=4))
    data_loaders.check_archive(many.getvalue(), label="m.npz",
                               limits=Limits(max_archive_members=5)).close()
    assert reader_limits().max_archive_members == 1024            # the studio's cap


def test_archive_member_cap_is_413_in_the_studio():
    many = io.BytesIO()
    with zipfile.ZipFile(many, "w") as archive:
        for i in range(3):
            archive.writestr(f"demo_{i}.npy", npy_bytes((3, 2), bytes(48)))
    studio = Studio()
    reader = Limits(max_archive_members=2, max_inflated_bytes=MIB)
    client = create_app(studio, limits=StudioLimits(reader=reader)).test_client()
    try:
        resp = upload(client, many.getvalue(), "m.npz")
        assert resp.status_code == 413
        assert one_line_error(resp) == ("m.npz: the number of archive members is 3, above the "
                                        "limit of 2; save fewer arrays in the archive.")
    finally:
        studio.close()


def mat_file(arrays: dict, compress: bool) -> bytes:
    from scipy.io import savemat

    out = io.BytesIO()
    savemat(out, arrays, do_compression=compress)
    return out.getvalue()


@pytest.mark.parametrize("compress", [False, True])
def test_mat_uploads_are_limited_too(page, compress):
    """MATLAB v5 files: compressed variables are inflated only up to the limit."""
    demos = np.empty((1, 2), dtype=object)
    for i in range(2):
        demos[0, i] = np.vstack([10 - 10 * T + i, 5 - 5 * T, -10 * np.ones_like(T),
                                 -5 * np.ones_like(T)])
    small = mat_file({"data": demos, "dt": 0.1}, compress)
    resp = upload(page, small, "physgmm.mat")
    assert resp.status_code == 200 and len(resp.json["demos"]) == 2, resp.json
    with pytest.raises(LimitError, match="physgmm.mat: the inflated size of the variables"):
        load_demos(small, name="physgmm.mat", limits=Limits(max_inflated_bytes=len(small) // 2))
    big = mat_file({"data": np.zeros((2000, 1100))}, compress)   # 16.8 MiB inflated
    with pytest.raises(LimitError, match=r"above the limit of 16\.0 MiB"):
        load_demos(big, name="big.mat", limits=Limits(max_inflated_bytes=16 * MIB))
    studio = Studio()                                    # ... and in the studio, HTTP 413
    limits = StudioLimits(max_request_bytes=32 * MIB,
                          reader=reader_limits(16 * MIB, max_file_bytes=32 * MIB))
    try:
        resp = upload(create_app(studio, limits=limits).test_client(), big, "big.mat")
    finally:
        studio.close()
    assert resp.status_code == 413
    assert one_line_error(resp).startswith("big.mat: the inflated size of the variables")
    assert one_line_error(resp).endswith("above the limit of 16.0 MiB; stableds studio "
                                         "--max-inflated-mb changes it.")


def test_ordinary_npz_upload_still_works(page):
    out = io.BytesIO()
    np.savez_compressed(out, positions=np.stack([np.column_stack([10 - 10 * T, 5 - 5 * T])] * 2),
                        dt=0.1)
    resp = upload(page, out.getvalue(), "two.npz")
    assert resp.status_code == 200, resp.json
    assert len(resp.json["demos"]) == 2 and resp.json["name"] == "two"


def test_request_body_limit_is_413():
    studio = Studio()
    client = create_app(studio, limits=StudioLimits(max_request_bytes=64 * 1024)).test_client()
    try:
        resp = client.post("/api/demos.csv", json={"demos": DEMOS, "pad": "x" * 70_000})
        assert resp.status_code == 413
        assert one_line_error(resp) == ("the request is larger than the studio accepts (0.0625 "
                                        "MiB; stableds studio --max-request-mb changes it).")
        resp = upload(client, b"demo,x,y\n" + b"0,1,2\n" * 20_000, "long.csv")
        assert resp.status_code == 413
        assert client.post("/api/demos.csv", json={"demos": DEMOS}).status_code == 200
    finally:
        studio.close()


def test_json_parsing_limits():
    limits = StudioLimits(reader=Limits(max_json_depth=4))
    assert parse_body(b'{"a": [[1, 2]]}', limits) == {"a": [[1, 2]]}
    deep = ("the request body: the JSON nesting depth is 5, above the limit of 4; the studio's "
            "payloads nest 5 deep.")
    with pytest.raises(RequestError) as info:
        parse_body(b'{"a": [[[[1]]]]}', limits)
    assert str(info.value) == deep
    with pytest.raises(RequestError, match="the JSON nesting depth is 100,000"):
        parse_body(b"[" * 100_000 + b"]" * 100_000, limits)       # past the recursion limit
    for text, reason in [(b'{"k": NaN}', "the number NaN is outside the range"),
                         (b'{"k": -Infinity}', "the number -Infinity is outside the range"),
                         (b'{"k": 1e400}', "the number 1e400 is outside the range"),
                         (b'{"k": ' + b"9" * 5000 + b"}", "the number 9999"),
                         (b"\xff\xfe", "not valid JSON"), (b"{", "not valid JSON")]:
        with pytest.raises(RequestError, match=reason):
            parse_body(text, limits)
    with pytest.raises(ValueError, match="max_json_depth must be a positive integer"):
        Limits(max_json_depth=0)
    with pytest.raises(ValueError, match="max_filename_chars must be a positive integer"):
        StudioLimits(max_filename_chars=0)
    with pytest.raises(TypeError, match="reader must be a stableds.io.Limits"):
        StudioLimits(reader={"max_json_depth": 4})


# -- malformed payloads: 4xx with one line -------------------------------------------------------
BAD_REQUESTS = [
    ("deeply nested JSON", "/api/fit", {"data": "[" * 5000 + "]" * 5000}, 400,
     "the JSON nesting depth is 5,000, above the limit of 32"),
    ("points as strings", "/api/fit",
     {"json": {"demos": [{"points": [["a", "b"]] * 3}], "method": "gmr"}}, 400,
     "demos[0].points must be a numeric array"),
    ("points as one string", "/api/fit", {"json": {"demos": [{"points": "abc"}], "method": "gmr"}},
     400, "'points' must be"),
    ("ragged points", "/api/fit", {"json": {"demos": [{"points": [[0, 0], [1], [2, 2, 2]]}],
                                            "method": "gmr"}}, 400, "of equal length"),
    ("K = inf (1e400)", "/api/fit", {"data": '{"demos": [{"points": [[0,0],[1,1],[2,2]]}], '
                                             '"method": "gmr", "k": 1e400}'}, 400,
     "the number 1e400 is outside the range"),
    ("K = Infinity", "/api/fit", {"data": '{"demos": [], "method": "gmr", "k": Infinity}'}, 400,
     "the number Infinity is outside the range"),
    ("K = NaN", "/api/fit", {"data": '{"demos": [], "method": "gmr", "k": NaN}'}, 400,
     "the number NaN is outside the range"),
    ("K negative", "/api/fit", {"json": {"demos": [{"points": PTS}], "method": "gmr", "k": -3}},
     400, "'k' must be"),
    ("K huge", "/api/fit", {"json": {"demos": [{"points": PTS}], "method": "gmr", "k": 10 ** 30}},
     400, "the number 1000000000000000000000000000000 is outside the range"),
    ("K a list", "/api/fit", {"json": {"demos": [{"points": PTS}], "method": "gmr",
                                       "k": list(range(1000))}}, 400, "'k' must be"),
    ("attractor as text", "/api/fit", {"json": {"demos": [{"points": PTS}], "method": "gmr",
                                                "attractor": "x"}}, 400, "attractor must be"),
    ("times as text", "/api/fit", {"json": {"demos": [{"points": PTS, "times": "abc"}],
                                            "method": "gmr"}}, 400, "times must be"),
    ("name an object", "/api/fit", {"json": {"demos": [{"points": PTS}], "method": "gmr",
                                             "name": {"a": 1}}}, 400, "'name' must be a text"),
    ("missing field", "/api/fit", {"json": {"demos": [{"points": PTS}]}}, 400,
     "lacks the field 'method'"),
    ("body a list", "/api/demos.csv", {"json": [1, 2]}, 400, "must be a JSON object"),
    ("wrong content type", "/api/fit", {"data": "a=b",
                                        "content_type": "application/x-www-form-urlencoded"},
     400, "must be JSON (Content-Type: application/json)"),
    ("JSON to the upload", "/api/upload", {"json": {"file": "x"}}, 400, "multipart/form-data"),
    ("very long filename", "/api/upload",
     {"data": {"file": (io.BytesIO(b"demo,x,y\n0,1,2\n"), "a" * 5000 + ".csv")},
      "content_type": "multipart/form-data"}, 400, "the file name has 5004 characters"),
    ("unknown method PATCH", "/api/fit", {"method": "PATCH", "json": {}}, 405,
     "Method Not Allowed"),
    ("unknown method on the page", "/", {"method": "PUT"}, 405, "Method Not Allowed"),
    ("very long dataset name", f"/api/dataset?spec=lasa:{'x' * 5000}", {"method": "GET"}, 400,
     "dataset must be"),
]


@pytest.mark.parametrize("what, path, kwargs, status, message", BAD_REQUESTS,
                         ids=[case[0] for case in BAD_REQUESTS])
def test_malformed_requests_are_4xx_with_a_message(page, what, path, kwargs, status, message):
    kwargs = dict(kwargs)
    method = kwargs.pop("method", "POST")
    if "data" in kwargs and isinstance(kwargs["data"], str):
        kwargs.setdefault("content_type", "application/json")
    resp = page.open(path, method=method, **kwargs)
    assert resp.status_code == status, (what, resp.json)
    assert message in one_line_error(resp), what


# -- fuzz: every endpoint, any JSON --------------------------------------------------------------
JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                 max_size=5),
    max_leaves=30)
NUMBER = st.integers(-10 ** 6, 10 ** 6) | st.floats(allow_nan=False, allow_infinity=False)
POINT = st.lists(NUMBER, min_size=0, max_size=3) | JSON
POINTS = st.lists(POINT, min_size=0, max_size=6) | JSON
DEMO = st.fixed_dictionaries({"points": POINTS}, optional={"times": POINTS | st.lists(NUMBER),
                                                           "velocities": POINTS}) | JSON
DEMOS_FIELD = st.lists(DEMO, max_size=3) | JSON
BOX = st.lists(st.lists(NUMBER, max_size=3), max_size=3) | JSON
K = st.sampled_from([None, "auto", "bic", "aic", 0, 1, 3, 21, -1, 2.5, 1e300, "x", True]) | JSON


def payloads(model_ids):
    model = st.sampled_from(model_ids) | JSON
    fit = st.fixed_dictionaries(
        {}, optional={"demos": DEMOS_FIELD, "method": st.sampled_from(["gmr", "seds", "magic"])
                      | JSON, "k": K, "box": BOX, "seed": JSON | st.integers(),
                      "attractor": POINT, "dt": JSON | NUMBER, "smooth": JSON,
                      "name": JSON})
    rollout = st.fixed_dictionaries(
        {}, optional={"model": model, "start": POINT, "target_offset": POINT,
                      "duration": JSON | NUMBER})
    field = st.fixed_dictionaries({}, optional={"model": model, "box": BOX})
    csv = st.fixed_dictionaries({}, optional={"demos": DEMOS_FIELD, "smooth": JSON})
    return st.one_of(
        st.tuples(st.just("/api/fit"), fit | JSON),
        st.tuples(st.just("/api/rollout"), rollout | JSON),
        st.tuples(st.just("/api/field"), field | JSON),
        st.tuples(st.just("/api/demos.csv"), csv | JSON),
    )


@pytest.fixture(scope="module")
def fuzz_client():
    """A studio with one fitted GMR model whose worker is then kept busy: fits the fuzzer
    gets accepted are queued (202) or refused (429), never run."""
    studio = Studio(max_pending=4)
    client = create_app(studio).test_client()
    resp = client.post("/api/fit", json={"demos": DEMOS, "method": "gmr", "k": 1})
    job = studio.job(resp.json["job"])
    wait_until(lambda: job.finished)
    assert job.state == "done", job.snapshot()
    release = blocked(studio)
    yield client, job.result["model"]
    release.set()
    studio.close()


def assert_clean(resp):
    assert resp.status_code < 500, (resp.status_code, resp.data[:300])
    if resp.status_code >= 400:
        one_line_error(resp)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fuzz_json_endpoints(fuzz_client, data):
    client, model_id = fuzz_client
    path, body = data.draw(payloads([model_id]))
    assert_clean(client.post(path, data=json.dumps(body), content_type="application/json"))


@settings(max_examples=100, deadline=None)
@given(raw=st.binary(max_size=200) | st.text(max_size=200).map(str.encode),
       path=st.sampled_from(["/api/fit", "/api/rollout", "/api/field", "/api/demos.csv",
                             "/api/upload"]),
       content_type=st.sampled_from(["application/json", "text/plain", "multipart/form-data",
                                     "application/x-www-form-urlencoded", ""]))
def test_fuzz_raw_bodies(fuzz_client, raw, path, content_type):
    client, _ = fuzz_client
    assert_clean(client.post(path, data=raw, content_type=content_type))


@settings(max_examples=100, deadline=None)
@given(name=st.text(min_size=0, max_size=300), content=st.binary(max_size=300),
       suffix=st.sampled_from([".csv", ".npy", ".npz", ".mat", ".txt", ""]))
def test_fuzz_uploads(fuzz_client, name, content, suffix):
    client, _ = fuzz_client
    assert_clean(upload(client, content, name + suffix))


@settings(max_examples=100, deadline=None)
@given(method=st.sampled_from(["GET", "DELETE", "PUT", "PATCH", "POST"]),
       path=st.sampled_from(["/api/job/", "/api/model/", "/api/dataset?spec=", "/api/",
                             "/static/"]),
       tail=st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=40))
def test_fuzz_paths_and_methods(fuzz_client, method, path, tail):
    client, _ = fuzz_client
    from urllib.parse import quote

    assert_clean(client.open(path + quote(tail, safe=""), method=method))


# -- cancellation and the queue ------------------------------------------------------------------
def test_cancel_a_queued_fit(app, page):
    studio = app.config["STUDIO"]
    release = blocked(studio)
    try:
        job_id = page.post("/api/fit", json={"demos": DEMOS, "method": "gmr", "k": 1}).json["job"]
        resp = page.delete(f"/api/job/{job_id}")
        assert resp.status_code == 200 and resp.json["state"] == "cancelled"
        assert resp.json["error"] == "the fit was cancelled (while queued)."
        again = page.delete(f"/api/job/{job_id}")
        assert again.status_code == 409 and "has ended already (cancelled)" in one_line_error(again)
        assert page.delete("/api/job/nope").status_code == 404
    finally:
        release.set()
    studio.close()                                       # the queued fit never ran
    assert page.get(f"/api/job/{job_id}").json["state"] == "cancelled"
    assert len(studio._models._models) == 0


def test_cancel_during_clustering_stops_at_the_next_sweep(app, page, sweeps_wait_for_cancel):
    """DAMM reports every sweep; a cancelled fit stops at the next one (of 40)."""
    studio = app.config["STUDIO"]
    data = page.get("/api/dataset?spec=builtin:sshape2d").json
    body = {"demos": [{"points": d["points"], "times": d["times"]} for d in data["demos"]],
            "method": "lpvds-damm-pqlf"}
    job = studio.job(page.post("/api/fit", json=body).json["job"])
    wait_until(lambda: job.progress.get("iteration", 0) >= 1 or job.finished)
    resp = page.delete(f"/api/job/{job.id}")
    assert resp.status_code == 200 and resp.json["state"] == "cancelled", resp.json
    wait_until(lambda: not job.busy)
    snap = page.get(f"/api/job/{job.id}").json
    assert snap["state"] == "cancelled" and "result" not in snap
    assert job.progress["iteration"] <= 2 < job.progress["n_iter"] == 40
    assert len(studio._models._models) == 0


def test_cancel_during_an_uninterruptible_stage_keeps_nothing(app, page, monkeypatch):
    studio = app.config["STUDIO"]
    inside, go_on = threading.Event(), threading.Event()
    real_fit = studio_session.fit_with_progress

    def slow_fit(*args):            # a stage that reports nothing (an EM, an SDP solve)
        inside.set()
        go_on.wait(30)
        real_fit(*args)

    monkeypatch.setattr(studio_session, "fit_with_progress", slow_fit)
    job = studio.job(page.post("/api/fit", json={"demos": DEMOS, "method": "gmr", "k": 1})
                     .json["job"])
    assert inside.wait(30)
    assert page.delete(f"/api/job/{job.id}").json["state"] == "cancelled"
    assert job.active                           # the worker still runs it: it holds its slot
    go_on.set()
    wait_until(lambda: not job.active)
    assert job.state == "cancelled" and job.result is None
    assert len(studio._models._models) == 0     # the fitted model was not kept


def test_cancelled_jobs_hold_their_slot_until_the_worker_lets_go():
    store = JobStore(max_finished=5, max_pending=2)
    a, b = Job(id="a", method="gmr"), Job(id="b", method="gmr")
    store.add(a)
    store.add(b)
    a.set_busy(True)
    assert a.cancel() and not a.cancel()
    assert not a.update(state="done")           # nothing changes a cancelled job
    with pytest.raises(RuntimeError, match="2 fits are waiting already"):
        store.add(Job(id="c", method="gmr"))
    a.set_busy(False)
    store.add(Job(id="c", method="gmr"))


def test_default_queue_is_eight_fits(page, app):
    studio = app.config["STUDIO"]
    release = blocked(studio)
    try:
        codes = [page.post("/api/fit", json={"demos": DEMOS, "method": "gmr", "k": 1}).status_code
                 for _ in range(studio_session.MAX_PENDING_JOBS + 1)]
        assert studio_session.MAX_PENDING_JOBS == 8
        assert codes == [202] * 8 + [429]
        resp = page.post("/api/fit", json={"demos": DEMOS, "method": "gmr", "k": 1})
        assert "the studio queues at most 8" in one_line_error(resp)
        first = next(iter(studio._jobs._jobs))
        assert page.delete(f"/api/job/{first}").status_code == 200   # cancelling frees a place
        assert page.post("/api/fit", json={"demos": DEMOS, "method": "gmr", "k": 1}).status_code \
            == 202
    finally:
        release.set()


def test_command_line_limits():
    import argparse

    from stableds.app.studio import add_studio_command
    from stableds.app.studio.server import _limits_from_flags

    parser = argparse.ArgumentParser(prog="stableds")
    add_studio_command(parser.add_subparsers(dest="command"), report=print)
    args = parser.parse_args(["studio", "--max-request-mb", "2", "--max-inflated-mb", "5",
                              "--max-jobs", "3"])
    limits = _limits_from_flags(args)
    assert limits == StudioLimits(max_request_bytes=2 * MIB,
                                  reader=reader_limits(5 * MIB, max_file_bytes=2 * MIB))
    assert limits.reader.max_inflated_bytes == 5 * MIB
    assert limits.reader.max_elements == 5 * MIB // 8
    assert args.max_jobs == 3
    out = subprocess.run([sys.executable, "-m", "stableds", "studio", "--port", "0",
                          "--max-jobs", "0"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        "stableds: error: --max-jobs must be a positive integer; got 0."]


def test_readme_states_the_real_limits():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    studio = " ".join(text.split("`stableds studio` serves", 1)[1].split("\n\n", 1)[0].split())
    defaults = StudioLimits()
    assert f"limited to {defaults.max_request_bytes // MIB} MiB (`--max-request-mb`)" in studio
    inflated = defaults.reader.max_inflated_bytes // MIB
    assert f"upload to {inflated} MiB (`--max-inflated-mb`" in studio
    assert f"At most {studio_session.MAX_PENDING_JOBS} fits are queued" in studio
    assert "DELETE /api/job/<id>" in studio and "HTTP 403" in studio and "HTTP 413" in studio
