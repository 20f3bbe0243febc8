"""Who may drive the studio: its own page, on its own address, with this launch's token.

The studio listens on 127.0.0.1, but any web page the user visits can still send requests
there (a form POST needs no CORS preflight), and a hostile DNS name that resolves to 127.0.0.1
makes the browser treat the studio as that name's origin (DNS rebinding). So every request is
checked by :func:`refusal` before any route runs:

* ``Host`` must be the address the server is bound to, ``127.0.0.1:PORT`` (or
  ``localhost:PORT``) — on every request, the page included (DNS rebinding).
* Every state-changing request (any method but GET and HEAD: POST, PUT, DELETE, OPTIONS, ...)
  must come from the studio's own origin: ``Origin`` must be ``http://127.0.0.1:PORT`` (or
  ``http://localhost:PORT``); without ``Origin``, ``Referer`` must start with it; with neither
  the request is refused (CSRF, including simple multipart POSTs that skip the preflight).
* Every ``/api/`` request must carry this launch's random token (:func:`new_token`). The page
  gets it injected into its HTML (``<meta name="stableds-token">``) and sends it in the
  ``X-Stableds-Token`` header; the page also receives it as a cookie (``SameSite=Strict``,
  ``HttpOnly``) that GET and HEAD requests may use instead, so that the model download links
  (plain ``<a href>`` navigations, which cannot carry a header) work. State-changing requests
  need the header: a foreign page can neither read the token nor set a custom header without a
  CORS preflight, which the studio never grants.

A refused request gets HTTP 403 with a one-line JSON message. Scripts that drive the API send
``Origin: http://127.0.0.1:PORT`` and the token, which the server prints nowhere but the page.
"""

from __future__ import annotations

import hmac
import secrets
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["Guard", "refusal", "new_token", "TOKEN_HEADER", "SAFE_METHODS"]

#: The request header that carries the token.
TOKEN_HEADER = "X-Stableds-Token"
#: Methods that change nothing (only these may use the cookie instead of the header).
SAFE_METHODS = ("GET", "HEAD")


def new_token() -> str:
    """A fresh random token for one launch (256 bits, URL-safe text)."""
    return secrets.token_urlsafe(32)


@dataclass(frozen=True)
class Guard:
    """The studio's own address and this launch's token.

    Parameters
    ----------
    port : int
        The port the server is bound to.
    token : str
        This launch's API token (:func:`new_token`).
    host : str
        The bound address (the studio binds to 127.0.0.1 only).
    """

    port: int
    token: str
    host: str = "127.0.0.1"

    @property
    def names(self) -> tuple[str, ...]:
        """Host names that reach this server: the bound address and ``localhost``."""
        return (self.host, "localhost") if self.host != "localhost" else (self.host,)

    @property
    def hosts(self) -> tuple[str, ...]:
        """Accepted ``Host`` header values (``name:port``)."""
        return tuple(f"{name}:{self.port}" for name in self.names)

    @property
    def origins(self) -> tuple[str, ...]:
        """Accepted ``Origin`` values: the page's own origin(s)."""
        return tuple(f"http://{host}" for host in self.hosts)

    @property
    def origin(self) -> str:
        """The origin the server prints (``http://127.0.0.1:PORT``)."""
        return self.origins[0]

    @property
    def cookie(self) -> str:
        """Name of the token cookie (per port: cookies do not tell ports apart)."""
        return f"stableds_studio_{self.port}"


def refusal(guard: Guard, *, method: str, path: str, headers: Mapping[str, str],
            cookies: Mapping[str, str]) -> str | None:
    """Why a request must be refused (HTTP 403), or ``None`` when it may proceed.

    Parameters
    ----------
    guard : Guard
    method : str
        The HTTP method.
    path : str
        The request path (``/api/...`` needs the token).
    headers : mapping
        Request headers (case-insensitive lookup as werkzeug's ``Headers``; a plain dict must
        use the canonical capitalisation ``Host``, ``Origin``, ``Referer``).
    cookies : mapping
        Request cookies by name.

    Returns
    -------
    str or None
        A one-line message naming what was expected and what was received.
    """
    host = (headers.get("Host") or "").strip().lower()
    if host not in guard.hosts:
        return (f"refused: Host {host[:200] or '(none)'!r} is not this studio's address; open "
                f"{guard.origin}/ directly (requests through another host name are refused "
                "against DNS rebinding).")
    state_changing = method.upper() not in SAFE_METHODS
    if state_changing:
        why = _foreign_origin(guard, headers)
        if why is not None:
            return why
    if not path.startswith("/api/"):
        return None
    given = headers.get(TOKEN_HEADER)
    if given is None and not state_changing:
        given = cookies.get(guard.cookie)
    if given is None:
        where = "" if state_changing else ", or on a GET the page's cookie"
        return (f"refused: the request lacks the studio's token (the {TOKEN_HEADER} header"
                f"{where}); use the page at {guard.origin}/, which sends it.")
    if not hmac.compare_digest(given.encode("utf-8", "replace"), guard.token.encode()):
        return (f"refused: wrong studio token; this launch of the studio has a new one — "
                f"reload the page at {guard.origin}/.")
    return None


def _foreign_origin(guard: Guard, headers: Mapping[str, str]) -> str | None:
    origin = headers.get("Origin")
    if origin is not None:
        if origin.strip().lower().rstrip("/") in guard.origins:
            return None
        return (f"refused: a request from {origin[:200]!r} (another web page); the studio accepts "
                f"changes only from its own page at {guard.origin}/.")
    referer = headers.get("Referer")
    if referer is not None:
        if any(referer.lower().startswith(o + "/") or referer.lower() == o
               for o in guard.origins):
            return None
        return (f"refused: a request referred by {referer[:200]!r} (another web page); the "
                f"studio accepts changes only from its own page at {guard.origin}/.")
    return (f"refused: the request has neither Origin nor Referer; the studio accepts changes "
            f"only from its own page at {guard.origin}/ (scripts send "
            f"'Origin: {guard.origin}').")
