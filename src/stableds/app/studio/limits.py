"""The studio's size limits: what is specific to HTTP, plus the reader's limits for content.

A request body over :attr:`StudioLimits.max_request_bytes` is refused by the web layer before
it is read (HTTP 413, Flask's ``MAX_CONTENT_LENGTH``); an upload's file name is checked by
:func:`check_filename`. Everything about what a file or a JSON body *holds* is checked by the
reader stack with :attr:`StudioLimits.reader`, a :class:`stableds.io.Limits`: an upload goes
to :func:`stableds.data.load_demos` (an ``.npz`` archive refused from its zip directory before
any member is inflated, ``.npy`` headers before the data is read, a ``.mat`` file's compressed
variables inflated into a counter only up to the cap), JSON bodies to
:func:`stableds.io.parse_json` (``NaN`` / ``Infinity`` and deep nesting refused).
:func:`studio_message` rewords a :class:`~stableds.exceptions.LimitError` with the studio's
flag that raises the cap.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from ...exceptions import LimitError, ModelFileError
from ...io import Limits, parse_json
from .errors import RequestError

__all__ = ["StudioLimits", "reader_limits", "check_filename", "parse_body", "studio_message",
           "MIB"]

MIB = 1024 * 1024
DEFAULT_INFLATED_BYTES = 64 * MIB


def reader_limits(max_inflated_bytes: int = DEFAULT_INFLATED_BYTES, *,
                  max_file_bytes: int = 16 * MIB) -> Limits:
    """The reader's limits the studio applies to uploads and JSON bodies.

    ``max_inflated_bytes`` caps the inflated content of an upload (an ``.npz`` archive's
    members, a ``.mat`` file's variables) and, at 8 bytes a number, the elements an ``.npy``
    header may declare; an archive has at most 1024 members, a JSON body nests at most 32
    deep (the studio's payloads nest 5 deep).

    Raises
    ------
    ValueError
        A limit that is not a positive integer.
    """
    return Limits(max_file_bytes=max_file_bytes, max_elements=max(1, max_inflated_bytes // 8),
                  max_inflated_bytes=max_inflated_bytes, max_archive_members=1024,
                  max_json_depth=32)


@dataclass(frozen=True)
class StudioLimits:
    """The studio's size limits (defaults in brackets); ``stableds studio`` flags change them.

    Attributes
    ----------
    max_request_bytes : int
        Largest request body, as sent (compressed, for an ``.npz`` upload) [16 MiB;
        ``--max-request-mb``].
    max_filename_chars : int
        Longest upload file name [255].
    reader : stableds.io.Limits
        Limits on the content of uploads and JSON bodies [:func:`reader_limits`: 64 MiB
        inflated, ``--max-inflated-mb``].

    Raises
    ------
    ValueError
        A limit that is not a positive integer.
    TypeError
        ``reader`` is not a :class:`stableds.io.Limits`.
    """

    max_request_bytes: int = 16 * MIB
    max_filename_chars: int = 255
    reader: Limits = field(default_factory=reader_limits)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "reader":
                if not isinstance(value, Limits):
                    raise TypeError(f"reader must be a stableds.io.Limits; got "
                                    f"{type(value).__name__}.")
            elif isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{f.name} must be a positive integer; got {value!r}.")


def check_filename(filename: str, limits: StudioLimits) -> None:
    """Refuse an upload file name longer than ``limits.max_filename_chars``.

    Raises
    ------
    RequestError
    """
    if len(filename) > limits.max_filename_chars:
        raise RequestError(f"the file name has {len(filename)} characters; the studio accepts "
                           f"at most {limits.max_filename_chars}. Rename the file.")


_HINTS = {"max_inflated_bytes": "stableds studio --max-inflated-mb changes it",
          "max_elements": "stableds studio --max-inflated-mb changes it",
          "max_file_bytes": "stableds studio --max-request-mb changes it",
          "max_archive_members": "save fewer arrays in the archive",
          "max_json_depth": "the studio's payloads nest 5 deep"}


def studio_message(exc: LimitError) -> str:
    """A reader's :class:`~stableds.exceptions.LimitError` reworded with the studio's fix (its
    flags, not the library's ``limits=`` keyword the studio sets itself)."""
    summary, name = getattr(exc, "summary", None), getattr(exc, "field", None)
    if summary is None or name not in _HINTS:
        return str(exc)
    return f"{summary}; {_HINTS[name]}."


def parse_body(data: bytes, limits: StudioLimits) -> Any:
    """The JSON value of a request body, parsed by :func:`stableds.io.parse_json` with
    ``limits.reader``.

    Raises
    ------
    RequestError
        Not JSON, ``NaN`` / ``Infinity`` or a number out of range, nesting deeper than
        ``limits.reader.max_json_depth`` (HTTP 400: the request is malformed).
    """
    try:
        return parse_json(data, source="the request body", limits=limits.reader,
                          fix="send standard JSON with finite numbers")
    except LimitError as exc:
        raise RequestError(studio_message(exc)) from None
    except ModelFileError as exc:
        raise RequestError(str(exc)) from None
