"""End to end: the studio page in a real headless Chromium, driven by synthetic mouse events.

Needs Playwright for Python (``pip install playwright``; its wheel ships the driver, no
``playwright install``) and a Chromium binary (Debian's ``chromium`` at /usr/bin/chromium, or
``STABLEDS_CHROMIUM``). Skipped with the reason when either is missing.
"""

from __future__ import annotations

import http.server
import math
import os
import threading
from pathlib import Path

import pytest

pytest.importorskip("flask")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                               "(pip install playwright)")

from stableds.app.studio import make_studio_server  # noqa: E402

CHROMIUM = Path(os.environ.get("STABLEDS_CHROMIUM", "/usr/bin/chromium"))
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

pytestmark = pytest.mark.skipif(not CHROMIUM.is_file(),
                                reason=f"no Chromium at {CHROMIUM} (apt-get install chromium)")


@pytest.fixture(scope="module")
def studio_server():
    server, url = make_studio_server(0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server, url
    server.shutdown()
    thread.join(timeout=10)
    server.server_close()
    server.app.config["STUDIO"].close()


@pytest.fixture(scope="module")
def server_url(studio_server):
    return studio_server[1]


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, server_url):
    pg = browser.new_page(viewport={"width": 1280, "height": 900})
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.on("requestfailed", lambda req: errors.append(f"request failed: {req.url}"))
    external: list[str] = []
    pg.on("request", lambda req: None if req.url.startswith(server_url)
          or req.url.startswith(("data:", "blob:")) else external.append(req.url))
    pg.goto(server_url)
    pg.wait_for_selector("body[data-ready=true]")
    yield pg
    assert not errors, errors
    assert not external, f"the page loaded something from outside the studio: {external}"
    pg.close()


def draw_stroke(pg, box, start, end, bulge):
    """Press, move in 30 timed steps along a bent line, release (fractions of the canvas)."""
    x0, y0 = box["x"] + box["width"] * start[0], box["y"] + box["height"] * start[1]
    x1, y1 = box["x"] + box["width"] * end[0], box["y"] + box["height"] * end[1]
    pg.mouse.move(x0, y0)
    pg.mouse.down()
    for i in range(1, 31):
        a = i / 30
        pg.mouse.move(x0 + (x1 - x0) * a + bulge * math.sin(math.pi * a), y0 + (y1 - y0) * a)
        pg.wait_for_timeout(10)
    pg.mouse.up()


def fit_on_page(pg, method, k=None):
    """Pick the method (and K), press Fit and wait until the model is fitted."""
    pg.select_option("#method", method)
    if k is not None:
        pg.select_option("#k", k)
    pg.click("#fit")
    pg.wait_for_function("['evaluating', 'done', 'failed'].includes(window.studio.fitState)",
                         timeout=90_000)
    assert pg.evaluate("window.studio.fitState") != "failed", pg.inner_text("#message")


def world_to_page(pg, box, point):
    """Page pixel coordinates of a world point on the canvas."""
    view = pg.evaluate("window.studio.view")
    return (box["x"] + (point[0] - view["xmin"]) / (view["xmax"] - view["xmin"]) * box["width"],
            box["y"] + (view["ymax"] - point[1]) / (view["ymax"] - view["ymin"]) * box["height"])


def test_draw_fit_and_push(page, tmp_path):
    pg = page
    box = pg.locator("#canvas").bounding_box()

    pg.click("#fit")                               # nothing drawn yet: a message, no crash
    assert "no demonstrations" in pg.inner_text("#message")

    end = (0.72, 0.7)
    for start, bulge in [((0.12, 0.15), 150), ((0.3, 0.08), -110), ((0.1, 0.45), 90)]:
        draw_stroke(pg, box, start, end, bulge)
    demos = pg.evaluate("window.studio.demos.map(d => [d.points.length, d.times.at(-1)])")
    assert len(demos) == 3
    assert all(n >= 20 and duration > 0.2 for n, duration in demos), demos

    fit_on_page(pg, "lpvds-qlf")
    badge = pg.locator("#cert-badge")
    assert badge.inner_text() == "certified stable"
    assert badge.get_attribute("data-state") == "stable"
    pg.wait_for_function("window.studio.streamlineCount > 20", timeout=10_000)
    pg.wait_for_function("window.studio.fitState === 'done'", timeout=60_000)
    assert pg.locator("#metrics td[data-metric=rmse]").inner_text() not in ("", "—")
    assert pg.get_attribute("#download-json", "href").endswith(".json")
    assert pg.get_attribute("#download-yaml", "href").endswith(".yaml")

    # a click starts a server rollout, animated on the canvas
    pg.mouse.click(box["x"] + box["width"] * 0.2, box["y"] + box["height"] * 0.85)
    pg.wait_for_function("window.studio.rolloutCount >= 1 && window.studio.frames > 10",
                         timeout=20_000)
    first = pg.evaluate("window.studio.lastRollout")
    assert first["source"] == "server" and first["points"] > 10
    assert first["status"] == "converged", (first, demos)
    assert pg.get_attribute("#canvas", "data-rollouts") == "1"

    # drag the target to the right: the field is shifted and the next rollout ends there
    target = pg.evaluate("window.studio.result.attractor")
    view = pg.evaluate("window.studio.view")
    tx, ty = world_to_page(pg, box, target)
    pg.wait_for_function("!window.studio.robot || window.studio.robot.mode === 'done'",
                         timeout=30_000)
    pg.mouse.move(tx, ty)
    pg.mouse.down()
    for i in range(1, 11):
        pg.mouse.move(tx - 8 * i, ty - 6 * i)
        pg.wait_for_timeout(15)
    pg.mouse.up()
    offset = pg.evaluate("window.studio.targetOffset")
    assert offset[0] < 0 and offset[1] > 0
    pg.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.15)
    pg.wait_for_function("window.studio.rolloutCount >= 2", timeout=20_000)
    second = pg.evaluate("window.studio.lastRollout")
    moved = [target[0] + offset[0], target[1] + offset[1]]
    assert second["status"] == "converged"
    assert math.dist(second["target"], moved) < 1e-9
    assert math.dist(second["end"], moved) < 0.05 * (view["xmax"] - view["xmin"])
    pg.wait_for_timeout(600)

    shot = tmp_path / "studio.png"
    pg.screenshot(path=str(shot))
    assert shot.stat().st_size > 10_000


def test_short_stroke_and_bad_upload_messages(page, tmp_path):
    pg = page
    box = pg.locator("#canvas").bounding_box()
    pg.mouse.click(box["x"] + 50, box["y"] + 50)      # a click is not a demonstration
    assert "at least 3 points" in pg.inner_text("#message")
    assert pg.evaluate("window.studio.demos.length") == 0
    bad = tmp_path / "bad.csv"
    bad.write_text("demo,x\n0,1\n")
    pg.set_input_files("#upload", str(bad))
    pg.wait_for_function("document.getElementById('message').innerText.includes('bad.csv')")
    text = pg.inner_text("#message")
    assert text.startswith("Could not read bad.csv: ") and "Traceback" not in text
    pg.select_option("#dataset", "builtin:spiral2d")
    pg.click("#load")
    pg.wait_for_function("window.studio.demos.length === 6")
    assert "Loaded builtin:spiral2d" in pg.inner_text("#message")


def test_dragging_the_target_while_the_robot_moves_asks_the_server(page):
    """The page integrates nothing itself: while the target is dragged, the moving dot follows
    server rollouts from where it is with the current offset (one request at a time)."""
    pg = page
    box = pg.locator("#canvas").bounding_box()
    pg.select_option("#dataset", "builtin:sshape2d")
    pg.click("#load")
    pg.wait_for_function("window.studio.demos.length === 6")
    fit_on_page(pg, "lpvds-qlf", k="3")   # certified: it reaches a moved target too
    start = pg.evaluate("window.studio.result.reproductions[0].points[0]")
    pg.mouse.click(*world_to_page(pg, box, start))
    pg.wait_for_function("window.studio.rolloutCount === 1 && window.studio.robot.mode === 'path'",
                         timeout=20_000)
    tx, ty = world_to_page(pg, box, pg.evaluate("window.studio.result.attractor"))
    pg.mouse.move(tx, ty)
    pg.mouse.down()
    frames = pg.evaluate("window.studio.frames")
    for i in range(1, 21):
        pg.mouse.move(tx + 6 * i, ty - 3 * i)
        pg.wait_for_timeout(40)
    pg.wait_for_function("window.studio.rolloutCount >= 2", timeout=10_000)
    during = pg.evaluate("({n: window.studio.rolloutCount, mode: window.studio.robot.mode,"
                         " frames: window.studio.frames, last: window.studio.lastRollout})")
    assert during["mode"] in ("path", "pending") and during["frames"] > frames + 5  # it moved
    assert during["last"]["source"] == "server"
    pg.mouse.up()
    offset = pg.evaluate("window.studio.targetOffset")
    assert offset[0] > 0 and offset[1] > 0
    pg.wait_for_function(f"window.studio.rolloutCount > {during['n']}", timeout=20_000)
    pg.wait_for_function("window.studio.robot.mode === 'done'", timeout=60_000)
    final = pg.evaluate("window.studio.lastRollout")
    attractor = pg.evaluate("window.studio.result.attractor")
    moved = [a + d for a, d in zip(attractor, offset, strict=True)]
    assert math.dist(final["target"], moved) < 1e-9
    assert final["status"] == "converged" and math.dist(final["end"], moved) < 1.0


# -- issue 19: another web page cannot drive the studio ----------------------------------------
FOREIGN_PAGE = """<!DOCTYPE html><html><head><meta charset="utf-8"><title>elsewhere</title></head>
<body>
<form id="form" method="post" enctype="multipart/form-data" action="STUDIO/api/upload"
      target="sink"><input type="file" name="file" id="file"></form>
<iframe name="sink"></iframe>
<script>
const fit = JSON.stringify({demos: [{points: [[0, 0], [1, 1], [2, 2], [3, 3]]}],
                            method: "gmr", k: 1});
window.tryFetch = async () => {
  const out = {};
  try {   // a JSON POST: the browser asks first (CORS preflight), which the studio refuses
    const r = await fetch("STUDIO/api/fit", {method: "POST", body: fit,
                                              headers: {"Content-Type": "application/json"}});
    out.json = r.status;
  } catch (err) { out.json = "blocked"; }
  try {   // a simple POST (text/plain, no preflight): sent, refused by the studio
    const r = await fetch("STUDIO/api/fit", {method: "POST", mode: "no-cors", body: fit,
                                              headers: {"Content-Type": "text/plain"}});
    out.simple = r.type;
  } catch (err) { out.simple = "blocked"; }
  return out;
};
</script></body></html>"""


@pytest.fixture(scope="module")
def foreign_url(server_url):
    """A page served from another port of 127.0.0.1 (another origin, same site)."""
    html = FOREIGN_PAGE.replace("STUDIO/", server_url).encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - the http.server API
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(html)))
            self.end_headers()
            self.wfile.write(html)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_port}/"
    server.shutdown()
    thread.join(timeout=10)
    server.server_close()


def test_a_page_on_another_port_cannot_drive_the_studio(browser, studio_server, foreign_url,
                                                        tmp_path, monkeypatch, caplog):
    server, url = studio_server
    studio = server.app.config["STUDIO"]
    from stableds.app.studio import datasets as studio_datasets

    uploads = []
    monkeypatch.setattr(studio_datasets, "load_upload", lambda *a: uploads.append(a) or {})
    jobs_before = len(studio._jobs)
    context = browser.new_context()
    own = context.new_page()
    own.goto(url)                         # the user has the studio open: its cookie is set
    own.wait_for_selector("body[data-ready=true]")
    assert any(c["name"].startswith("stableds_studio_") for c in context.cookies())
    seen = []
    foreign = context.new_page()
    foreign.on("response", lambda r: seen.append((r.request.method, r.url, r.status))
               if r.url.startswith(url) else None)
    foreign.goto(foreign_url)
    result = foreign.evaluate("window.tryFetch()")
    assert result == {"json": "blocked", "simple": "opaque"}, result
    data = tmp_path / "d.csv"
    data.write_text("demo,x,y\n0,1,2\n0,2,3\n0,3,4\n")
    foreign.set_input_files("#file", str(data))
    with foreign.expect_response(lambda r: r.url.endswith("/api/upload")) as answer:
        foreign.evaluate("document.getElementById('form').submit()")
    assert answer.value.status == 403   # (the 403 is not shown: the studio forbids framing)
    refusals = [r.getMessage() for r in caplog.records if r.name == "stableds.app.studio"]
    why = f"refused: a request from '{foreign_url.rstrip('/')}' (another web page)"
    for request in ("OPTIONS /api/fit", "POST /api/fit", "POST /api/upload"):
        assert any(m.startswith(f"studio refused {request}: {why}") for m in refusals), refusals
    assert ("POST", f"{url}api/fit", 403) in seen, seen
    assert all(status == 403 for _, _, status in seen), seen
    assert len(studio._jobs) == jobs_before and uploads == []   # nothing was processed
    context.close()


def test_dns_rebinding_is_refused_in_the_browser(browser, studio_server):
    """A hostile name resolving to 127.0.0.1 (here by a host-resolver rule) gets a 403, the
    page included."""
    server, url = studio_server
    port = server.server_port
    other = browser.browser_type.launch(executable_path=str(CHROMIUM), args=[
        *ARGS, "--host-resolver-rules=MAP rebind.test 127.0.0.1"])
    try:
        pg = other.new_page()
        resp = pg.goto(f"http://rebind.test:{port}/")
        assert resp.status == 403
        assert "DNS rebinding" in pg.inner_text("body")
    finally:
        other.close()


def test_own_page_downloads_the_model_with_its_cookie(page, tmp_path):
    """The download links are plain navigations (no header): the page's SameSite=Strict
    cookie carries the token."""
    from stableds.io import model_from_json

    pg = page
    pg.select_option("#dataset", "builtin:sshape2d")
    pg.click("#load")
    pg.wait_for_function("window.studio.demos.length === 6")
    fit_on_page(pg, "gmr", k="2")
    with pg.expect_download() as download:
        pg.click("#download-json")
    path = tmp_path / "model.json"
    download.value.save_as(path)
    model = model_from_json(path.read_text())
    assert type(model).__name__ == "GMRDS"


def test_cancel_a_fit_from_the_page(page, studio_server, sweeps_wait_for_cancel):
    """Cancel (DELETE /api/job/<id> from the page itself) stops a DAMM fit between sweeps;
    the next fit then runs."""
    pg = page
    studio = studio_server[0].app.config["STUDIO"]
    pg.select_option("#dataset", "builtin:sshape2d")
    pg.click("#load")
    pg.wait_for_function("window.studio.demos.length === 6")
    pg.select_option("#method", "lpvds-damm-pqlf")
    pg.click("#fit")
    pg.wait_for_function("document.getElementById('progress-text').innerText"
                         ".startsWith('clustering: sweep')", timeout=60_000)
    pg.click("#cancel-fit")
    pg.wait_for_function("window.studio.fitState === 'cancelled'", timeout=10_000)
    assert pg.inner_text("#message") == ("Fit cancelled: the fit was cancelled (while "
                                         "fitting).")
    job = studio.job(pg.evaluate("window.studio.jobId"))
    assert job.state == "cancelled"
    fit_on_page(pg, "gmr", k="2")
    assert job.progress["iteration"] <= 2 < job.progress["n_iter"]
