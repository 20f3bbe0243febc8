"""``stableds studio``: draw demonstrations in the browser, learn a stable field, push it around.

A small local web application (Flask, bound to 127.0.0.1) over the library's public API. Flask
is imported only when the server is built; ``pip install 'stableds[studio]'`` installs it.
Only the studio's own page can drive it (:mod:`~stableds.app.studio.security`: ``Host``,
``Origin`` and a per-launch token); request and upload sizes are limited
(:class:`~stableds.app.studio.limits.StudioLimits`; the content of
uploads by the reader stack's :class:`stableds.io.Limits`); fits are queued (at most
:data:`~stableds.app.studio.session.MAX_PENDING_JOBS`) and can be cancelled.

>>> from stableds.app.studio import create_app   # doctest: +SKIP
>>> app = create_app()                        # a Flask app; app.test_client() acts as its page
"""

from .errors import BusyError, ConflictError, RequestError, TooLargeError, UnknownIdError
from .limits import StudioLimits
from .server import (
    DEFAULT_PORT,
    StudioUnavailableError,
    add_studio_command,
    create_app,
    make_studio_server,
    serve,
)
from .session import Studio

__all__ = [
    "create_app",
    "serve",
    "make_studio_server",
    "add_studio_command",
    "Studio",
    "RequestError",
    "UnknownIdError",
    "BusyError",
    "ConflictError",
    "TooLargeError",
    "StudioLimits",
    "StudioUnavailableError",
    "DEFAULT_PORT",
]
