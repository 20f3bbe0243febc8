"""The studio's request errors (the web layer maps each to an HTTP status)."""

from __future__ import annotations

__all__ = ["RequestError", "TooLargeError", "UnknownIdError", "ConflictError", "BusyError"]


class RequestError(ValueError):
    """A request that is malformed (HTTP 400), as opposed to data that cannot be fitted (422)."""


class TooLargeError(RequestError):
    """A request or upload over one of the studio's size limits (HTTP 413)."""


class UnknownIdError(KeyError):
    """No job or model with the requested id (HTTP 404)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown id"


class ConflictError(RuntimeError):
    """A request that does not fit the job's state, e.g. cancelling a finished fit (HTTP 409)."""


class BusyError(RuntimeError):
    """Too many fits are waiting already (HTTP 429): the request is refused, not queued."""
