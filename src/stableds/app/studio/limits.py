"""Size limits of the studio's requests: bodies, uploads (compressed and inflated), JSON.

A request body over :attr:`Limits.max_request_bytes` is refused by the web layer before it is
read (HTTP 413, Flask's ``MAX_CONTENT_LENGTH``). An upload is then checked by
:func:`check_upload` *before* any of it is inflated: an ``.npz`` (zip) archive by its
directory (the inflated size every member declares, and the number of members) and by the
header of every ``.npy`` member (the bytes its declared shape and dtype need, which NumPy
would allocate), a bare ``.npy`` by its header, a MATLAB v5 ``.mat`` file by inflating its
compressed variables only up to the limit (their inflated size is stored nowhere). JSON
bodies are parsed by :func:`parse_json`, which refuses non-standard constants (``NaN``,
``Infinity``) and nesting deeper than :attr:`Limits.max_json_depth`.

These checks are the studio's own, written in the style of the reader stack
(:mod:`stableds.data.loaders`); the loaders do not cap sizes themselves yet.
"""

from __future__ import annotations

import json
import math
import sys
import zipfile
import zlib
from dataclasses import dataclass, fields
from io import BytesIO
from typing import Any

import numpy as np

from .errors import RequestError, TooLargeError

__all__ = ["Limits", "parse_json", "check_upload", "MIB"]

MIB = 1024 * 1024
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_MAGIC = b"\x93NUMPY"
_MAT5_MAGIC = b"MATLAB 5.0 MAT-file"
_MAT_COMPRESSED = 15  # miCOMPRESSED: a zlib stream holding one variable


@dataclass(frozen=True)
class Limits:
    """The studio's size limits (defaults in brackets); ``stableds studio`` flags change them.

    Attributes
    ----------
    max_request_bytes : int
        Largest request body, as sent (compressed, for an ``.npz`` upload) [16 MiB;
        ``--max-request-mb``].
    max_inflated_bytes : int
        Largest inflated content of an upload: the sum of the sizes the members of an
        ``.npz`` archive declare, the bytes the arrays declared in ``.npy`` headers need, the
        inflated variables of a ``.mat`` file [64 MiB; ``--max-inflated-mb``].
    max_archive_members : int
        Most members of an ``.npz`` archive [1024].
    max_json_depth : int
        Deepest nesting of a JSON body (the studio's payloads nest 5 deep) [32].
    max_filename_chars : int
        Longest upload file name [255].

    Raises
    ------
    ValueError
        A limit that is not a positive integer.
    """

    max_request_bytes: int = 16 * MIB
    max_inflated_bytes: int = 64 * MIB
    max_archive_members: int = 1024
    max_json_depth: int = 32
    max_filename_chars: int = 255

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{f.name} must be a positive integer; got {value!r}.")


def _size(n_bytes: int) -> str:
    return f"{n_bytes / MIB:.1f} MiB" if n_bytes >= MIB else f"{n_bytes} bytes"


def parse_json(data: bytes, limits: Limits) -> Any:
    """The JSON value of a request body.

    Raises
    ------
    RequestError
        Not UTF-8 JSON, ``NaN`` / ``Infinity`` (not JSON), an integer too long to convert,
        nesting deeper than ``limits.max_json_depth``.
    """
    try:
        value = json.loads(data, parse_constant=_no_constant)
    except RecursionError:
        raise _too_deep(limits) from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, int digits limit
        reason = str(exc).splitlines()[0][:200]
        if "integer string conversion" in reason:
            reason = f"an integer has more than {sys.get_int_max_str_digits()} digits"
        raise RequestError(f"the request body is not valid JSON ({reason}).") from None
    depth, todo = 0, [(value, 1)]
    while todo:
        item, level = todo.pop()
        if isinstance(item, (list, dict)):
            depth = max(depth, level)
            if depth > limits.max_json_depth:
                raise _too_deep(limits)
            todo.extend((v, level + 1) for v in (item.values() if isinstance(item, dict)
                                                 else item))
    return value


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number; send finite numbers only")


def _too_deep(limits: Limits) -> RequestError:
    return RequestError(f"the request body nests deeper than {limits.max_json_depth} levels; "
                        "the studio's payloads nest 5 deep.")


def check_upload(filename: str, content: bytes, limits: Limits) -> None:
    """Refuse an upload whose name is too long or whose content would inflate too far.

    Nothing is inflated but the ``.npy`` headers of archive members. Content that is not a
    readable archive or ``.npy`` passes: the reader then says what is wrong with it.

    Raises
    ------
    RequestError
        A file name longer than ``limits.max_filename_chars``.
    TooLargeError
        An archive with more members than ``limits.max_archive_members``, or whose members or
        arrays declare more than ``limits.max_inflated_bytes``.
    """
    if len(filename) > limits.max_filename_chars:
        raise RequestError(f"the file name has {len(filename)} characters; the studio accepts "
                           f"at most {limits.max_filename_chars}. Rename the file.")
    label = filename if len(filename) <= 80 else filename[:77] + "..."
    if content.startswith(_ZIP_MAGIC):
        _check_archive(label, content, limits)
    elif content.startswith(_NPY_MAGIC):
        _check_inflated(label, "its array", _npy_bytes(BytesIO(content)) or 0, limits)
    elif content.startswith(_MAT5_MAGIC):
        _check_mat(label, content, limits)


def _check_mat(label: str, content: bytes, limits: Limits) -> None:
    """Walk the variables of a MATLAB v5 file, inflating compressed ones up to the limit."""
    order = "<" if content[126:128] == b"IM" else ">"
    offset, total = 128, 0
    while offset + 8 <= len(content):
        mdtype, n_bytes = np.frombuffer(content, dtype=f"{order}u4", count=2, offset=offset)
        start, end = offset + 8, offset + 8 + int(n_bytes)
        if int(mdtype) == _MAT_COMPRESSED:
            stream = zlib.decompressobj()
            data = content[start:end]
            while data and not stream.eof:
                try:
                    total += len(stream.decompress(data, 64 * 1024))
                except zlib.error:
                    return  # corrupt: the reader reports it
                data = stream.unconsumed_tail
                if total > limits.max_inflated_bytes:  # stop inflating here
                    _check_inflated(label, "its variables", total, limits, more=True)
            offset = end
        else:
            total += int(n_bytes)
            offset = start + -(-int(n_bytes) // 8) * 8  # uncompressed data is 8-byte padded
        _check_inflated(label, "its variables", total, limits)


def _check_archive(label: str, content: bytes, limits: Limits) -> None:
    try:
        archive = zipfile.ZipFile(BytesIO(content))
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return
    with archive:
        members = archive.infolist()
        if len(members) > limits.max_archive_members:
            raise TooLargeError(f"{label}: the archive has {len(members)} members; the studio "
                                f"reads at most {limits.max_archive_members}.")
        _check_inflated(label, "its members", sum(m.file_size for m in members), limits)
        declared = 0
        for member in members:
            try:
                with archive.open(member) as fh:
                    declared += _npy_bytes(fh) or 0
            except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError,
                    RuntimeError):
                continue  # unreadable member: the reader reports it
            _check_inflated(label, "its arrays", declared, limits)


def _npy_bytes(fh: Any) -> int | None:
    """Bytes of the array an ``.npy`` header declares (None if it is no readable header)."""
    from numpy.lib import format as npy_format

    if fh.read(len(_NPY_MAGIC)) != _NPY_MAGIC:
        return None
    try:
        version = (fh.read(1)[0], fh.read(1)[0])
        read = npy_format.read_array_header_1_0 if version == (1, 0) \
            else npy_format.read_array_header_2_0
        shape, _, dtype = read(fh)
    except (ValueError, IndexError, TypeError, SyntaxError, OSError, EOFError):
        return None
    if not isinstance(dtype, np.dtype):
        return None
    return math.prod(int(n) for n in shape) * dtype.itemsize


def _check_inflated(label: str, what: str, n_bytes: int, limits: Limits, *,
                    more: bool = False) -> None:
    if n_bytes > limits.max_inflated_bytes:
        size = f"more than {_size(limits.max_inflated_bytes)}" if more else _size(n_bytes)
        raise TooLargeError(f"{label}: {what} inflate to {size}; the studio reads at "
                            f"most {_size(limits.max_inflated_bytes)} of inflated data "
                            "(stableds studio --max-inflated-mb changes it).")
