"""The studio's web layer: Flask routes over :class:`stableds.app.studio.session.Studio`.

Flask is imported only when an app is built, so ``import stableds`` (and building the command
line parser) works without it; :func:`create_app` then raises :class:`StudioUnavailableError`
with the install hint.

Every request is checked first (:mod:`stableds.app.studio.security`): ``Host`` must be the
studio's own address, a state-changing request must come from the studio's own page
(``Origin`` / ``Referer``), and ``/api/`` requests must carry this launch's token, which the
page receives injected into its HTML; otherwise HTTP 403. Sizes are limited
(:class:`stableds.app.studio.limits.StudioLimits`): request bodies here, the content of uploads
by the reader stack (:class:`stableds.io.Limits`; a reader's
:class:`~stableds.exceptions.LimitError` is HTTP 413 with its message), JSON bodies by
:func:`stableds.io.parse_json` (HTTP 400).

Routes (all JSON unless noted; errors are ``{"error": "..."}``, one line, with status 400 for
a malformed request, 403 for a refused one, 404 for an unknown id, 405 for a method a route
does not take, 409 for cancelling a job that has ended, 413 for a request over a size limit,
422 for data or settings the library refuses, 429 when too many fits are waiting, 500 for
anything else, with a generic message and the traceback in the server log)

============================  ================================================================
``GET /``                     the page (``static/index.html``; scripts and styles are served from
                              ``/static/``; nothing is loaded from the network)
``GET /api/methods``          ``{"methods": [{name, description, takes_k}]}``
``GET /api/datasets``         ``{"builtin": [...], "lasa": [...], "lasa_error": str | null}``
``GET /api/dataset``          ``?spec=builtin:NAME|lasa:NAME`` → demos payload
``POST /api/upload``          multipart ``file`` (.csv/.npy/.npz/.mat) → demos payload
``POST /api/fit``             demos, ``method``, ``k``, optional ``box`` → 202 ``{"job": id}``
``GET /api/job/<id>``         state, elapsed, progress; ``result`` once fitted (metrics at the end)
``DELETE /api/job/<id>``      cancel a queued or running fit → ``{"job", "state": "cancelled"}``
``POST /api/rollout``         ``{model, start, target_offset}`` → the integrated path
``POST /api/field``           ``{model, box}`` → the field on another box
``GET /api/model/<id>.json``  model file (attachment)
``GET /api/model/<id>.yaml``  lpvDS-lib YAML of an LPV-DS model (attachment)
``POST /api/demos.csv``       demos payload → long-form CSV ``demo,t,x,y`` (attachment)
============================  ================================================================
"""

from __future__ import annotations

import argparse
import logging
import socket
import webbrowser
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...exceptions import LimitError, SolverError, StableDSError
from . import datasets as _datasets
from . import fitting as _fitting
from . import payloads as _payloads
from .errors import BusyError, ConflictError, RequestError, TooLargeError, UnknownIdError
from .limits import (
    MIB,
    StudioLimits,
    check_filename,
    parse_body,
    reader_limits,
    studio_message,
)
from .security import TOKEN_HEADER, Guard, new_token, refusal
from .session import MAX_PENDING_JOBS, Studio

__all__ = ["create_app", "serve", "make_studio_server", "add_studio_command",
           "StudioUnavailableError", "STATIC_DIR", "DEFAULT_PORT"]

STATIC_DIR = Path(__file__).resolve().parent / "static"
DEFAULT_PORT = 8050
HOST = "127.0.0.1"
#: Where the page receives the token (index.html carries this placeholder).
_TOKEN_PLACEHOLDER = "__STABLEDS_TOKEN__"
_log = logging.getLogger("stableds.app.studio")


class StudioUnavailableError(StableDSError, ImportError):
    """Flask, which the studio needs, is not installed."""


def _flask() -> Any:
    try:
        import flask
    except ImportError:
        raise StudioUnavailableError(
            "the studio needs Flask, which is not installed; install it with "
            "pip install 'stableds[studio]' (or pip install 'flask>=3')."
        ) from None
    return flask


def create_app(studio: Studio | None = None, *, port: int = DEFAULT_PORT,
               token: str | None = None, limits: StudioLimits | None = None) -> Any:
    """The Flask application of the studio.

    Parameters
    ----------
    studio : Studio, optional
        The state to serve (a new one by default); ``app.config["STUDIO"]`` holds it.
    port : int
        The port the app is served on (``Host`` and ``Origin`` must name it);
        :func:`make_studio_server` sets the bound one.
    token : str, optional
        The API token (default: a new random one); ``app.config["STUDIO_GUARD"]`` holds it
        with the address (:class:`~stableds.app.studio.security.Guard`).
    limits : StudioLimits, optional
        Size limits (default :class:`~stableds.app.studio.limits.StudioLimits()`);
        ``app.config["STUDIO_LIMITS"]``.

    Returns
    -------
    flask.Flask
        ``app.test_client()`` acts as the studio's own page (its ``Host``, ``Origin`` and
        token); ``app.test_client(as_page=False)`` sends none of them.

    Raises
    ------
    StudioUnavailableError
        Flask is not installed.
    """
    flask = _flask()
    from werkzeug.exceptions import HTTPException

    limits = limits if limits is not None else StudioLimits()
    app = flask.Flask("stableds.app.studio", static_folder=str(STATIC_DIR),
                      static_url_path="/static")
    app.config.update(MAX_CONTENT_LENGTH=limits.max_request_bytes, SEND_FILE_MAX_AGE_DEFAULT=0,
                      STUDIO=studio if studio is not None else Studio(),
                      STUDIO_GUARD=Guard(port=port, token=token or new_token()),
                      STUDIO_LIMITS=limits)
    app.json.sort_keys = False
    app.test_client_class = _page_client_class()

    def state() -> Studio:
        return app.config["STUDIO"]

    def body() -> Any:
        request = flask.request
        if request.mimetype != "application/json":
            raise RequestError(f"the request body must be JSON (Content-Type: application/json); "
                               f"got {_payloads.shown(request.mimetype or 'no Content-Type')}.")
        return parse_body(request.get_data(cache=False), app.config["STUDIO_LIMITS"])

    @app.before_request
    def _guard() -> Any:
        request = flask.request
        why = refusal(app.config["STUDIO_GUARD"], method=request.method, path=request.path,
                      headers=request.headers, cookies=request.cookies)
        if why is not None:
            _log.warning("studio refused %s %s: %s", request.method, request.path, why)
            return error(why, 403)
        return None

    @app.after_request
    def _headers(response: Any) -> Any:
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        response.headers.setdefault("X-Frame-Options", "DENY")
        response.headers.setdefault("Content-Security-Policy", "frame-ancestors 'none'")
        response.headers.setdefault("Referrer-Policy", "same-origin")
        return response

    def error(message: str, status: int) -> Any:
        return flask.jsonify({"error": " ".join(message.splitlines())}), status

    def attachment(text: str, mimetype: str, filename: str) -> Any:
        return flask.Response(text, mimetype=mimetype,
                              headers={"Content-Disposition": f'attachment; filename="{filename}"'})

    # One status per kind of refusal, the most specific class first (by the exception's MRO,
    # as Flask picks handlers): LimitError, a ValueError, gets 413, other ValueErrors 422. The
    # message is the exception's; a reader limit's names the studio's flag.
    statuses = {RequestError: 400, TooLargeError: 413, LimitError: 413, UnknownIdError: 404,
                ConflictError: 409, BusyError: 429, ValueError: 422, SolverError: 422}

    def refused(exc: Exception) -> Any:
        status = next(statuses[c] for c in type(exc).__mro__ if c in statuses)
        return error(studio_message(exc) if isinstance(exc, LimitError) else str(exc), status)

    for kind in statuses:
        app.register_error_handler(kind, refused)

    @app.errorhandler(HTTPException)
    def _http(exc: HTTPException) -> Any:
        if exc.code == 413:
            return error(f"the request is larger than the studio accepts "
                         f"({app.config['STUDIO_LIMITS'].max_request_bytes / MIB:g} MiB; "
                         "stableds studio --max-request-mb changes it).", 413)
        return error(f"{exc.name}: {exc.description}", exc.code or 500)

    @app.errorhandler(Exception)
    def _internal(exc: Exception) -> Any:
        _log.exception("studio request %s failed", flask.request.path)
        return error(f"internal error ({type(exc).__name__}); see the server log.", 500)

    page = (STATIC_DIR / "index.html").read_text(encoding="utf-8")

    @app.get("/")
    def index() -> Any:
        guard = app.config["STUDIO_GUARD"]
        response = flask.Response(page.replace(_TOKEN_PLACEHOLDER, guard.token),
                                  mimetype="text/html")
        response.headers["Cache-Control"] = "no-store"
        response.set_cookie(guard.cookie, guard.token, httponly=True, samesite="Strict",
                            path="/api/")
        return response

    @app.get("/api/methods")
    def methods() -> Any:
        return flask.jsonify({"methods": _fitting.method_catalog()})

    @app.get("/api/datasets")
    def datasets() -> Any:
        return flask.jsonify(_datasets.dataset_catalog())

    @app.get("/api/dataset")
    def dataset() -> Any:
        spec = flask.request.args.get("spec")
        if not spec:
            raise RequestError("give the dataset as ?spec=builtin:NAME or ?spec=lasa:NAME.")
        return flask.jsonify(_datasets.load_dataset(spec))

    @app.post("/api/upload")
    def upload() -> Any:
        if flask.request.mimetype != "multipart/form-data":
            raise RequestError("upload the file as multipart/form-data in the form field 'file'.")
        file = flask.request.files.get("file")
        if file is None:
            raise RequestError("upload a file in the form field 'file'.")
        name, content = file.filename or "upload.csv", file.read()
        limits = app.config["STUDIO_LIMITS"]
        check_filename(name, limits)
        return flask.jsonify(_datasets.load_upload(name, content, limits=limits.reader))

    @app.post("/api/fit")
    def fit() -> Any:
        job = state().submit_fit(body())
        return flask.jsonify({"job": job.id}), 202

    @app.get("/api/job/<job_id>")
    def job(job_id: str) -> Any:
        found = state().job(job_id)
        snap = found.snapshot()
        if snap["state"] == "failed":
            return flask.jsonify(snap), found.error_status or 500
        return flask.jsonify(snap)

    @app.delete("/api/job/<job_id>")
    def cancel_job(job_id: str) -> Any:
        return flask.jsonify(state().cancel(job_id).snapshot())

    @app.post("/api/rollout")
    def rollout() -> Any:
        return flask.jsonify(state().run_rollout(body()))

    @app.post("/api/field")
    def field() -> Any:
        data = body()
        if not isinstance(data, dict) or not isinstance(data.get("model"), str):
            raise RequestError("give the model id as 'model' and the region as 'box'.")
        return flask.jsonify(state().field(data["model"], data.get("box")))

    @app.get("/api/model/<model_id>.json")
    def model_json(model_id: str) -> Any:
        entry = state().model(model_id)
        return attachment(state().model_json(model_id), "application/json",
                          f"stableds-{entry.method}-{model_id}.json")

    @app.get("/api/model/<model_id>.yaml")
    def model_yaml(model_id: str) -> Any:
        entry = state().model(model_id)
        return attachment(state().model_yaml(model_id), "application/x-yaml",
                          f"lpvds-{entry.method}-{model_id}.yaml")

    @app.post("/api/demos.csv")
    def demos_csv() -> Any:
        data = body()
        _payloads.require(data, "demos", list, "a list of demonstrations")
        demos = _payloads.parse_demos({**data, "smooth": False})
        return attachment(_payloads.demos_csv(demos), "text/csv", "demos.csv")

    return app


def make_studio_server(port: int = DEFAULT_PORT, *, studio: Studio | None = None,
                       limits: StudioLimits | None = None) -> tuple[Any, str]:
    """A threaded WSGI server for the studio on 127.0.0.1, listening but not yet serving.

    Call ``server.serve_forever()`` to serve (``server.shutdown()`` from another thread stops
    it). Used by :func:`serve` and by the end-to-end tests.

    Parameters
    ----------
    port : int
        TCP port; 0 picks a free one.
    studio : Studio, optional
    limits : StudioLimits, optional
        Size limits (:class:`~stableds.app.studio.limits.StudioLimits`).

    Returns
    -------
    (server, url)
        The werkzeug server (``server.app.config["STUDIO"]`` is the state) and its address
        ``http://127.0.0.1:PORT/``.

    Raises
    ------
    ValueError
        A port outside 0..65535.
    OSError
        The port is taken (the message says to pick another).
    StudioUnavailableError
        Flask is not installed.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"--port must be an integer from 0 to 65535; got {port!r}.")
    app = create_app(studio, port=port, limits=limits)
    from werkzeug.serving import make_server

    _check_port_free(port)
    try:
        server = make_server(HOST, port, app, threaded=True)
    except (OSError, SystemExit) as exc:  # werkzeug exits (and prints) when the port is taken
        raise _port_error(port, exc) from None
    guard = app.config["STUDIO_GUARD"]
    app.config["STUDIO_GUARD"] = Guard(port=server.server_port, token=guard.token, host=HOST)
    return server, f"http://{HOST}:{server.server_port}/"


def _port_error(port: int, exc: BaseException) -> OSError:
    reason = getattr(exc, "strerror", None) or "the address is in use"
    return OSError(f"cannot listen on {HOST}:{port} ({reason}); pass --port with another "
                   "number, or --port 0 for any free port.")


def _check_port_free(port: int) -> None:
    """Fail with a clear message if ``port`` is taken (werkzeug itself would exit)."""
    if port == 0:
        return
    probe = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind((HOST, port))
    except OSError as exc:
        raise _port_error(port, exc) from None
    finally:
        probe.close()


def serve(*, port: int = DEFAULT_PORT, report: Callable[[str], Any],
          open_browser: bool = False, quiet: bool = True, limits: StudioLimits | None = None,
          max_pending: int = MAX_PENDING_JOBS) -> None:
    """Serve the studio on ``http://127.0.0.1:PORT/`` until interrupted (Ctrl-C).

    Parameters
    ----------
    port : int
        TCP port; 0 picks a free one. The server binds to 127.0.0.1 only.
    report : callable
        Receives the line with the address once the server listens (the CLI passes ``print``).
    open_browser : bool
        Also open the page in the default web browser.
    quiet : bool
        Do not log every request.
    limits : StudioLimits, optional
        Size limits (:class:`~stableds.app.studio.limits.StudioLimits`).
    max_pending : int
        Most fits queued or running at once (more get HTTP 429).

    Raises
    ------
    ValueError, OSError, StudioUnavailableError
        See :func:`make_studio_server`.
    """
    server, url = make_studio_server(port, studio=Studio(max_pending=max_pending),
                                     limits=limits)
    if quiet:
        logging.getLogger("werkzeug").setLevel(logging.WARNING)
    report(f"stableds studio: open {url} in a web browser (Ctrl-C to stop)")
    if open_browser:
        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        server.app.config["STUDIO"].close()


def add_studio_command(subparsers: Any, *, report: Callable[[str], Any]) -> argparse.ArgumentParser:
    """Add the ``studio`` subcommand to a command line's subparsers.

    Parameters
    ----------
    subparsers : the object returned by ``ArgumentParser.add_subparsers``
    report : callable
        Where the address line goes (the CLI passes ``print``).

    Returns
    -------
    argparse.ArgumentParser
        The subcommand's parser (its ``func`` default runs the server).
    """
    text = ("draw demonstrations in the browser, learn a stable field and push the robot "
            "around (serves http://127.0.0.1:PORT/ until Ctrl-C; needs stableds[studio])")
    p = subparsers.add_parser("studio", help=text, description=text)
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"TCP port on 127.0.0.1 (default {DEFAULT_PORT}; 0 = any free port)")
    p.add_argument("--open", action="store_true", dest="open_browser",
                   help="also open the page in the default web browser")
    defaults = StudioLimits()
    p.add_argument("--max-request-mb", type=int, default=defaults.max_request_bytes // MIB,
                   metavar="MB", help="largest request body or upload as sent, in MiB "
                   f"(default {defaults.max_request_bytes // MIB})")
    p.add_argument("--max-inflated-mb", type=int, default=defaults.reader.max_inflated_bytes // MIB,
                   metavar="MB", help="largest inflated content of an .npz/.npy/.mat upload, "
                   f"in MiB (default {defaults.reader.max_inflated_bytes // MIB})")
    p.add_argument("--max-jobs", type=int, default=MAX_PENDING_JOBS, metavar="N",
                   help=f"most fits queued or running at once (default {MAX_PENDING_JOBS}; "
                   "more are refused with HTTP 429)")
    p.set_defaults(func=lambda args: serve(port=args.port, report=report,
                                           open_browser=args.open_browser,
                                           limits=_limits_from_flags(args),
                                           max_pending=_positive(args.max_jobs, "--max-jobs")))
    return p


def _positive(value: int, flag: str) -> int:
    if value < 1:
        raise ValueError(f"{flag} must be a positive integer; got {value}.")
    return value


def _limits_from_flags(args: argparse.Namespace) -> StudioLimits:
    request = _positive(args.max_request_mb, "--max-request-mb") * MIB
    inflated = _positive(args.max_inflated_mb, "--max-inflated-mb") * MIB
    return StudioLimits(max_request_bytes=request,
                        reader=reader_limits(inflated, max_file_bytes=request))


def _page_client_class() -> type:
    """Flask's test client acting as the studio's own page: it sends the app's ``Host``,
    ``Origin`` and token unless built with ``as_page=False`` (tests of refused requests)."""
    from flask.testing import FlaskClient

    class PageClient(FlaskClient):
        def __init__(self, *args: Any, as_page: bool = True, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.as_page = as_page

        def open(self, *args: Any, **kwargs: Any) -> Any:
            if self.as_page and not (len(args) == 1 and not isinstance(args[0], str)):
                guard = self.application.config["STUDIO_GUARD"]
                kwargs.setdefault("base_url", guard.origin + "/")
                headers = {"Origin": guard.origin, TOKEN_HEADER: guard.token}
                headers.update(kwargs.get("headers") or {})
                kwargs["headers"] = headers
            return super().open(*args, **kwargs)

    return PageClient
