"""The package's filesystem code: model files, and the guards every read and write goes through.

* :func:`read_bytes` is the one input guard (a missing path, a folder); every reader of the
  package (demonstrations, model files, lpvDS YAML) goes through it.
* :func:`check_writable` (one file) and :func:`check_output_folder` (a folder of results) are
  the output guards: nothing that exists is replaced unless ``overwrite=True``.
* :func:`csv_text` is the one CSV writer; :func:`write_text`, :func:`save_figure` and
  :func:`save_rollout_csv` write through the guards.
* :func:`write_bytes` is the one writer: every file the package writes goes through it
  (directly or through :func:`write_text` / :func:`save_figure` / :func:`write_files`).
  It writes a temporary file in the target's folder, flushes and fsyncs it, renames it over the
  target with :func:`os.replace` and fsyncs the folder, so a reader (or a run killed with
  ``kill -9``) sees the old file or the complete new one, never a truncated file. A write that
  fails (a full disk, a read-only file system, no permission) removes its temporary file and
  raises :class:`~stableds.exceptions.WriteError` with the reason.
* :func:`write_files` writes several files as one output (e.g. a rollout CSV and its figure):
  every file is staged before any is renamed into place. :func:`staging_folder` and
  :func:`commit_folder` do the same for a folder of results (``stableds bench``): the results
  are written into a hidden folder beside the target, which then replaces the target in one
  atomic exchange (``renameat2(RENAME_EXCHANGE)`` on Linux), so no file of an earlier run stays.
* :func:`read_rosbag` reads one topic of a ROS bag (rosbag1, rosbag2, MCAP; needs the
  optional ``rosbags`` package) as arrays; :func:`rosbag_paths` finds the bags of a folder or
  list. Bags are folders or indexed files that ``rosbags`` opens itself, so they bypass
  :func:`read_bytes`.

Limits on what is read (:class:`Limits`)
----------------------------------------
Files are read from strangers (downloads, uploads to the studio), so every reader checks sizes
before it allocates anything. The defaults, each a keyword of :class:`Limits`:

===========================  ==============  ===========================================
``max_file_bytes``           1 GiB           size of a file read (stat before reading)
``max_elements``             10⁸             numbers in one array (a ``.npy`` header, an
                                             ``.npz`` member, a model file's array)
``max_inflated_bytes``       1 GiB           sum of an ``.npz`` archive's uncompressed
                                             members, read from its zip directory first
``max_archive_members``      10 000          members of an ``.npz`` archive (zip directory)
``max_json_depth``           64              nesting of a model file's JSON
``max_components``           10 000          mixture components K of a model file
``max_dims``                 1 000           state dimension d of a model file
===========================  ==============  ===========================================

Pass ``limits=Limits(max_file_bytes=...)`` to :func:`load`, :func:`model_from_json`,
:func:`read_bytes` and :func:`stableds.data.load_demos`, or set the process default with
:func:`use_limits` (a context manager). The command line reads the environment variables
``STABLEDS_MAX_FILE_BYTES``, ``STABLEDS_MAX_ELEMENTS``, ``STABLEDS_MAX_INFLATED_BYTES``,
``STABLEDS_MAX_ARCHIVE_MEMBERS``, ``STABLEDS_MAX_JSON_DEPTH``, ``STABLEDS_MAX_COMPONENTS`` and
``STABLEDS_MAX_DIMS``
(:meth:`Limits.from_env`). Numbers in a model file must be finite float64 values (integers
below 2⁶³), checked while the JSON is parsed.

Model files are versioned JSON that loads without running code (no pickle).

Layout (schema version 2)::

    {
      "format": "stableds-model",
      "schema_version": 2,
      "stableds_version": "0.1.0",
      "class": "GMRDS",
      "params": {...},                       # the settings given to __init__
      "state": {"weights_": {"__ndarray__": true, "dtype": "float64",
                             "shape": [K], "data": [...]}, ...},
      "certificate": {"kind": "none", "holds": false, "rate": null}   # optional
    }

``certificate`` is a summary for whoever reads the file (kind, holds, the guaranteed rate in
1/s); it is never trusted: loading recomputes the certificate from the stored matrices and
refuses a file whose summary disagrees (an edited rate, or edited matrices).

Arrays are stored as nested lists of floats written with ``repr`` precision, so a round trip
reproduces ``predict`` exactly.

Files of schema version 1 (stableds before the names were unified) still load: their names
are migrated on load (:data:`V1_RENAMES`), in nested models (the parts of a pose model) too.
"""

from __future__ import annotations

import contextlib
import contextvars
import csv
import ctypes
import ctypes.util
import dataclasses
import errno
import hashlib
import io
import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._version import __version__
from .ds.base import DynamicalSystem
from .exceptions import DataError, LimitError, ModelFileError, WriteError

FORMAT = "stableds-model"
SCHEMA_VERSION = 2
#: Schema 1 -> 2: renamed settings and learned state, per class ("*": every class).
V1_RENAMES: dict[str, dict[str, dict[str, str]]] = {
    "*": {"params": {}, "state": {"priors_": "weights_"}},
    "SEDS": {"params": {"epsilon": "margin"}, "state": {"epsilon_": "margin_"}},
    "LPVDS": {"params": {"eps": "margin"}, "state": {}},
    "PCGMM": {"params": {"n_sweeps": "n_iter"}, "state": {}},
}
#: Largest figure resolution written (a 6x5 inch figure at 2400 dpi is ~170 Mpixel).
MAX_DPI = 2400

__all__ = ["save", "load", "model_to_json", "model_from_json", "SCHEMA_VERSION",
           "read_bytes", "check_writable", "check_output_folder", "check_figure_path",
           "write_text", "csv_text", "save_figure", "save_rollout_csv", "certificate_summary",
           "is_rosbag", "rosbag_paths", "read_rosbag", "ROSBAG_SUFFIXES", "ROSBAG_MESSAGE_TYPES",
           "Limits", "DEFAULT_LIMITS", "current_limits", "use_limits", "check_file_size",
           "parse_json", "write_bytes", "write_files", "figure_bytes", "staging_folder",
           "commit_folder", "remove_folder", "TEMP_MARK", "sha256_file", "rollout_csv_text",
           "json_depth", "limit_error"]


def _as_path(path: Any, name: str = "path") -> Path:
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{name} must be a str or os.PathLike; got {type(path).__name__}.")
    return Path(path).expanduser()


@dataclass(frozen=True)
class Limits:
    """Caps on what a reader accepts, checked before anything large is allocated.

    The defaults and what each caps are in the module docstring; every reader of the package
    takes ``limits=`` (default: :func:`current_limits`). Raise a cap for a file you trust,
    e.g. ``load_demos(path, limits=Limits(max_file_bytes=8 << 30))``.

    Attributes
    ----------
    max_file_bytes : int
        Largest file (bytes) read.
    max_elements : int
        Most numbers in one array.
    max_inflated_bytes : int
        Largest total uncompressed size of an ``.npz`` (zip) archive's members (and of a
        ``.mat`` file's variables).
    max_archive_members : int
        Most members of an ``.npz`` (zip) archive.
    max_json_depth : int
        Deepest nesting of ``[`` / ``{`` in a model file.
    max_components : int
        Most mixture components in a model file.
    max_dims : int
        Largest state dimension in a model file.
    """

    max_file_bytes: int = 1 << 30
    max_elements: int = 100_000_000
    max_inflated_bytes: int = 1 << 30
    max_archive_members: int = 10_000
    max_json_depth: int = 64
    max_components: int = 10_000
    max_dims: int = 1_000

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"Limits.{f.name} must be a positive integer; got {value!r}.")

    #: Environment variable of each field (read by :meth:`from_env`).
    ENV_PREFIX = "STABLEDS_"

    @classmethod
    def from_env(cls, environ: Mapping[str, str]) -> Limits:
        """The default limits with the ``STABLEDS_MAX_*`` variables of ``environ`` applied.

        ``STABLEDS_MAX_FILE_BYTES=4000000000`` raises ``max_file_bytes``, and so on for every
        field (the variable is the field's name in capitals after ``STABLEDS_``); ``_`` digit
        separators and exponents such as ``1e9`` are accepted.

        Raises
        ------
        ValueError
            A variable that is not a positive integer (the message names it).
        """
        values = {}
        for f in dataclasses.fields(cls):
            name = cls.ENV_PREFIX + f.name.upper()
            text = environ.get(name)
            if text is None or not text.strip():
                continue
            try:
                number = float(text.replace("_", ""))
            except ValueError:
                number = float("nan")
            if not (math.isfinite(number) and number >= 1 and number == int(number)):
                raise ValueError(f"environment variable {name} must be a positive integer "
                                 f"(e.g. {getattr(cls, f.name)}); got {text!r}.")
            values[f.name] = int(number)
        return cls(**values)


DEFAULT_LIMITS = Limits()
_LIMITS: contextvars.ContextVar[Limits] = contextvars.ContextVar("stableds_limits",
                                                                 default=DEFAULT_LIMITS)


def current_limits(limits: Limits | None = None) -> Limits:
    """``limits`` if given, else the limits set by :func:`use_limits` (default
    :data:`DEFAULT_LIMITS`).

    Raises
    ------
    TypeError
        ``limits`` is not a :class:`Limits`.
    """
    if limits is None:
        return _LIMITS.get()
    if not isinstance(limits, Limits):
        raise TypeError(f"limits must be a stableds.io.Limits; got {type(limits).__name__}.")
    return limits


@contextlib.contextmanager
def use_limits(limits: Limits) -> Iterator[Limits]:
    """Make ``limits`` the default of every reader inside the ``with`` block (this thread or
    task only)."""
    token = _LIMITS.set(current_limits(limits))
    try:
        yield limits
    finally:
        _LIMITS.reset(token)


def _size_text(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} bytes"  # pragma: no cover


def limit_error(label: str, what: str, value: float, field: str, cap: int,
                unit: str = "") -> LimitError:
    """The one message of a cap that a file exceeds: what, how much, the cap and how to raise
    it (the keyword and the environment variable).

    The error's ``field`` is the :class:`Limits` field and its ``summary`` the message without
    the fix, for callers that set the limits themselves and say how to raise them (the
    studio names its command line flags)."""
    shown = (lambda v: _size_text(v)) if unit == "bytes" else (lambda v: f"{v:,.0f}")
    summary = f"{label}: {what} is {shown(value)}, above the limit of {shown(cap)}"
    error = LimitError(
        f"{summary} (Limits.{field}); the file is refused before it is read further. If you "
        f"trust it, raise the limit: limits=Limits({field}=...) or the environment variable "
        f"{Limits.ENV_PREFIX}{field.upper()}.")
    error.field, error.summary = field, summary
    return error


def check_file_size(n_bytes: int, *, label: str = "file", limits: Limits | None = None) -> None:
    """Refuse ``n_bytes`` above ``limits.max_file_bytes`` (for files, uploads, streams).

    Raises
    ------
    LimitError
    """
    cap = current_limits(limits).max_file_bytes
    if n_bytes > cap:
        raise limit_error(label, "the file size", n_bytes, "max_file_bytes", cap, "bytes")


def read_bytes(path: str | os.PathLike[str], *, what: str = "file",
               limits: Limits | None = None) -> tuple[Path, bytes]:
    """The one input guard: the content of the existing file ``path``.

    Parameters
    ----------
    path : str or path-like
    what : str
        What the file should be ("model file", "data file", ...), used in the messages.
    limits : Limits, optional
        ``max_file_bytes`` is checked (from the file's size) before the file is read.

    Returns
    -------
    (Path, bytes)
        The expanded path and the file's bytes.

    Raises
    ------
    TypeError
        ``path`` is not a str or path-like.
    FileNotFoundError
        Nothing at ``path``.
    IsADirectoryError
        ``path`` is a folder.
    LimitError
        The file is larger than ``limits.max_file_bytes``.
    """
    file = _as_path(path)
    if not file.exists():
        where = "" if file.is_absolute() else f" (relative paths start at {Path.cwd()})"
        raise FileNotFoundError(f"{what} {file} does not exist; check the path{where}.")
    if file.is_dir():
        raise IsADirectoryError(f"{file} is a folder, not a {what}; pass the path of one "
                                f"{what}.")
    cap = current_limits(limits).max_file_bytes
    check_file_size(file.stat().st_size, label=str(file), limits=limits)
    with open(file, "rb") as fh:
        data = fh.read(cap + 1)  # a file that grew since stat is caught too
    check_file_size(len(data), label=str(file), limits=limits)
    return file, data


def check_writable(path: str | os.PathLike[str], overwrite: bool) -> Path:
    """The one file output guard: refuse an existing ``path`` unless ``overwrite``.

    Also refuses a path that cannot be written (its folder is read-only), so that a command
    can check its outputs before any work.

    Raises
    ------
    IsADirectoryError
        ``path`` is a folder.
    FileExistsError
        ``path`` exists and ``overwrite`` is False.
    PermissionError, NotADirectoryError
        ``path``'s folder cannot be written into (see :func:`_check_can_create_in`).
    """
    path = _as_path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; pass a file name to write to.")
    if path.exists() and not overwrite:
        raise FileExistsError(
            f"{path} already exists; choose another path or pass overwrite=True."
        )
    _check_can_create_in(path.parent)
    return path


def check_output_folder(path: str | os.PathLike[str], overwrite: bool) -> Path:
    """The one folder output guard: ``path`` may be new or empty, or non-empty with ``overwrite``.

    Files inside the folder are checked again, one by one, by :func:`check_writable` when they
    are written.

    Raises
    ------
    FileExistsError
        ``path`` is a file, or a non-empty folder and ``overwrite`` is False.
    PermissionError, NotADirectoryError
        No file can be created in ``path`` (see :func:`_check_can_create_in`).
    """
    path = _as_path(path)
    if path.exists() and not path.is_dir():
        raise FileExistsError(f"{path} is a file; results are written into a folder. Choose a "
                              "folder name.")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise FileExistsError(
            f"{path} already exists and is not empty; choose another folder or pass "
            "overwrite=True to overwrite its files."
        )
    _check_can_create_in(path)
    return path


def _check_can_create_in(folder: Path) -> None:
    """Refuse a ``folder`` that a file cannot be created in (or under, once the missing
    folders are made): a temporary file is created in its nearest existing ancestor and
    removed, so read-only folders, read-only mounts and ACLs are all caught.

    Raises
    ------
    NotADirectoryError
        The nearest existing ancestor is a file.
    PermissionError
        No file can be created there (the message says where and why).
    """
    existing = Path(os.path.abspath(folder))
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():
        raise NotADirectoryError(f"cannot write into {folder}: {existing} is a file, not a "
                                 "folder. Choose another output path.")
    try:
        handle, probe = tempfile.mkstemp(prefix=".stableds-write-check-", dir=existing)
    except OSError as exc:
        raise PermissionError(f"cannot write into {existing} ({exc.strerror or exc}); choose "
                              "another output path or make the folder writable.") from None
    os.close(handle)
    os.unlink(probe)


def csv_text(header: Sequence[str], rows: Iterable[Sequence[Any]], *,
             float_format: str | None = None) -> str:
    """The one CSV writer: a header row, then one row per item of ``rows``.

    Floats (Python or NumPy) are written with ``repr`` (the shortest text that reads back to
    the same float) or with ``format(value, float_format)`` (e.g. ``".10g"``); other values
    with ``str``; cells are quoted where the CSV format needs it. The layout of demonstrations
    that :func:`stableds.data.load_demos` reads is described in :mod:`stableds.data.loaders`.

    Raises
    ------
    ValueError
        A row whose length differs from the header's.
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise ValueError(f"CSV row {i} has {len(row)} cells; the header has {len(header)}.")
        writer.writerow([_float_text(v, float_format)
                         if isinstance(v, (float, np.floating)) else v for v in row])
    return buffer.getvalue()


FIGURE_FORMATS = ("png", "pdf", "svg", "jpg", "jpeg", "eps", "ps", "tif", "tiff", "webp")


def check_figure_path(path: str | Path, overwrite: bool) -> Path:
    """:func:`check_writable` plus a file extension matplotlib can write.

    Raises
    ------
    ValueError
        No extension, or one that is not in ``FIGURE_FORMATS``.
    """
    path = check_writable(path, overwrite)
    ext = path.suffix.lower().lstrip(".")
    if ext not in FIGURE_FORMATS:
        raise ValueError(f"figure {path} has extension {path.suffix or '(none)'!r}; use one of "
                         f"{', '.join('.' + f for f in FIGURE_FORMATS)}.")
    return path


def _encode(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "fiub":
            raise TypeError(f"cannot store an array of dtype {value.dtype} in a model file")
        return {"__ndarray__": True, "dtype": str(value.dtype), "shape": list(value.shape),
                "data": value.ravel().tolist()}
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _encode(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_encode(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return {"__float__": repr(value)}
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    raise TypeError(f"cannot store a value of type {type(value).__name__} in a model file")


def _decode(value: Any, limits: Limits | None = None, where: str = "model file") -> Any:
    """Decoded JSON values back to arrays and non-finite floats. An array's ``shape`` is
    checked against ``limits.max_elements`` and against its data before it is built."""
    if isinstance(value, dict):
        if value.get("__ndarray__"):
            return _decode_array(value, current_limits(limits), where)
        if "__float__" in value:
            return float(value["__float__"])
        return {k: _decode(v, limits, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, limits, where) for v in value]
    return value


def _decode_array(value: dict, limits: Limits, where: str) -> np.ndarray:
    shape, data = value.get("shape"), value.get("data")
    if not (isinstance(shape, list) and all(isinstance(n, int) and not isinstance(n, bool)
                                            and n >= 0 for n in shape)
            and isinstance(data, list)):
        raise ModelFileError(f"corrupted array in model file at {where}: 'shape' must be a list "
                             "of non-negative integers and 'data' a list of numbers.")
    n = math.prod(shape)
    if n > limits.max_elements:
        raise limit_error(where, "the number of array elements", n, "max_elements",
                          limits.max_elements)
    if len(data) != n:
        raise ModelFileError(f"corrupted array in model file at {where}: shape {shape} needs "
                             f"{n} numbers in 'data'; got {len(data)} values.")
    try:
        return np.asarray(data, dtype=np.dtype(value["dtype"])).reshape(shape)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ModelFileError(f"corrupted array in model file at {where}: {exc}") from None


#: Largest integer magnitude accepted in a model file (float64 and int64 hold it).
MAX_JSON_INT = 2**63 - 1
_JSON_STRINGS = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)


def parse_json(text: str | bytes, *, source: str = "JSON", limits: Limits | None = None,
               fix: str = "the file was edited or is corrupted") -> Any:
    """Parse JSON with the caps of :class:`Limits`: nesting depth (checked on the text before
    parsing, so no ``RecursionError``), integers of magnitude ≤ 2⁶³−1 and finite floats
    (``1e400`` and ``NaN`` are refused, so no ``OverflowError`` later).

    ``source`` names the text in messages and ``fix`` ends those about its content (the
    studio parses request bodies with its own wording).

    Raises
    ------
    ModelFileError
        Not JSON (the message gives the line).
    LimitError
        Nested deeper than ``limits.max_json_depth``, or a number out of range.
    """
    lim = current_limits(limits)
    raw = text.encode("utf-8", "surrogatepass") if isinstance(text, str) else bytes(text)
    depth = json_depth(raw)
    if depth > lim.max_json_depth:
        raise limit_error(source, "the JSON nesting depth", depth, "max_json_depth",
                          lim.max_json_depth)

    def number_error(literal: str) -> LimitError:
        return LimitError(f"{source}: the number {literal[:40]}{'...' if len(literal) > 40 else ''}"
                          " is outside the range stableds reads from JSON (finite float64, "
                          f"integers of magnitude ≤ 2⁶³−1; no NaN or Infinity); {fix}.")

    def parse_int(literal: str) -> int:
        if len(literal) > 20 or abs(int(literal)) > MAX_JSON_INT:
            raise number_error(literal)
        return int(literal)

    def parse_float(literal: str) -> float:
        value = float(literal)
        if not math.isfinite(value):
            raise number_error(literal)
        return value

    def parse_constant(literal: str) -> float:
        raise number_error(literal)

    try:
        return json.loads(raw, parse_int=parse_int, parse_float=parse_float,
                          parse_constant=parse_constant)
    except RecursionError:  # pragma: no cover - the depth check comes first
        raise limit_error(source, "the JSON nesting depth", depth, "max_json_depth",
                          lim.max_json_depth) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        where = f" ({exc.msg} at line {exc.lineno})" if isinstance(exc, json.JSONDecodeError) \
            else ""
        raise ModelFileError(f"{source} is not valid JSON{where}; {fix}.") from None


def json_depth(raw: bytes) -> int:
    """The deepest nesting of ``[`` and ``{`` in JSON text (brackets inside strings are not
    counted); linear time, no recursion."""
    skeleton = np.frombuffer(_JSON_STRINGS.sub(b'""', raw), dtype=np.uint8)
    step = (np.isin(skeleton, (ord("["), ord("{"))).astype(np.int64)
            - np.isin(skeleton, (ord("]"), ord("}"))))
    return int(np.cumsum(step).max(initial=0))


def _stored_shape(value: Any) -> list | None:
    """The shape of an encoded array (``{"__ndarray__": true, "shape": [...]}``)."""
    if isinstance(value, dict) and value.get("__ndarray__") and isinstance(value.get("shape"),
                                                                           list):
        shape = value["shape"]
        return shape if all(isinstance(n, int) for n in shape) else None
    return None


def _check_model_size(data: Any, limits: Limits, source: str) -> None:
    """Refuse, before any array is built, a model description (or one nested in it) whose
    mixture has more than ``max_components`` components or whose state has more than
    ``max_dims`` dimensions (read from the stored shapes)."""
    if isinstance(data, list):
        for v in data:
            _check_model_size(v, limits, source)
        return
    if not isinstance(data, dict):
        return
    for v in data.values():
        _check_model_size(v, limits, source)
    state = data.get("state")
    if not (isinstance(data.get("class"), str) and isinstance(state, dict)):
        return
    for name, axis, field, what in (("weights_", 0, "max_components", "number of components"),
                                    ("priors_", 0, "max_components", "number of components"),
                                    ("means_", 0, "max_components", "number of components"),
                                    ("attractor_", -1, "max_dims", "state dimension"),
                                    ("means_", -1, "max_dims", "state dimension")):
        shape = _stored_shape(state.get(name))
        if shape:
            n, cap = shape[axis], getattr(limits, field)
            if n > cap:
                raise limit_error(f"{source} ({data['class']} field {name!r})", f"the {what}",
                                  n, field, cap)


def _migrate_v1(value: Any) -> Any:
    """Schema-1 names to schema-2 names (:data:`V1_RENAMES`) in a decoded model description
    ``{"class", "params", "state"}`` and in every model description nested in it."""
    if isinstance(value, list):
        return [_migrate_v1(v) for v in value]
    if not isinstance(value, dict):
        return value
    out = {k: _migrate_v1(v) for k, v in value.items()}
    if isinstance(out.get("class"), str) and isinstance(out.get("params"), dict):
        for part in ("params", "state"):
            if not isinstance(out.get(part), dict):
                continue
            renames = {**V1_RENAMES["*"][part],
                       **V1_RENAMES.get(out["class"], V1_RENAMES["*"])[part]}
            out[part] = {renames.get(k, k): v for k, v in out[part].items()}
    return out


def model_to_json(model: DynamicalSystem) -> str:
    """The model file text of a fitted model."""
    data = model.to_dict()
    doc = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "stableds_version": __version__,
           "class": data["class"], "params": _encode(data["params"]),
           "state": _encode(data["state"])}
    summary = certificate_summary(model)
    if summary is not None:
        doc["certificate"] = summary
    return json.dumps(doc, indent=1, allow_nan=False)


def certificate_summary(model: DynamicalSystem) -> dict | None:
    """What a model file says of the model's certificate: kind, holds and the rate.

    Only for the reader's information: :func:`model_from_json` recomputes the certificate
    from the stored matrices and refuses a file whose summary disagrees with it. ``None`` for
    models without a certificate method; a NaN rate (no certificate) is stored as null.
    """
    certify = getattr(model, "stability_certificate", None)
    if certify is None:
        return None
    cert = certify()
    rate = float(cert.rate)
    return {"kind": str(cert.kind), "holds": bool(cert.holds),
            "rate": rate if math.isfinite(rate) else None}


#: Relative tolerance between a file's stored rate and the one recomputed from its matrices
#: (the JSON keeps every float exactly, so only a changed file or matrix moves it).
RATE_RTOL = 1e-6


def _check_certificate_summary(model: DynamicalSystem, stored: Any, source: str) -> None:
    """Refuse a file whose certificate summary disagrees with its recomputed certificate."""
    if not isinstance(stored, dict):
        raise ModelFileError(f"{source}: the field 'certificate' must be an object with kind, "
                             f"holds and rate; got {type(stored).__name__}. Remove the field "
                             "or re-save the model.")
    fresh = certificate_summary(model)
    if fresh is None:
        return
    old_rate = stored.get("rate")
    new_rate = fresh["rate"]
    same_rate = (old_rate is None and new_rate is None) or (
        isinstance(old_rate, (int, float)) and not isinstance(old_rate, bool)
        and new_rate is not None and math.isfinite(float(old_rate))
        and abs(float(old_rate) - new_rate) <= RATE_RTOL * max(abs(new_rate), 1e-300))
    if not same_rate or stored.get("holds") != fresh["holds"]:
        raise ModelFileError(
            f"{source}: the stored certificate (holds={stored.get('holds')!r}, rate="
            f"{old_rate!r}) disagrees with the one recomputed from the model's matrices "
            f"(holds={fresh['holds']}, rate={new_rate!r}); the file was edited or corrupted. "
            "Certificates are never trusted from a file: refit the model, or remove the "
            "'certificate' field to load the matrices as they are.")


def model_from_json(text: str, *, source: str = "model data", limits: Limits | None = None
                    ) -> DynamicalSystem:
    """Rebuild a model from :func:`model_to_json` text.

    Every field is validated by the model class before the model is used (shapes, finite
    values, symmetric positive-definite covariances, weights ≥ 0 summing to 1, ...); see each
    class's ``_check_state``.

    Parameters
    ----------
    text : str
    source : str
        The file as messages name it.
    limits : Limits, optional
        Caps on the text's size, JSON depth, numbers, array elements, components and
        dimensions (default :func:`current_limits`).

    Raises
    ------
    LimitError
        A cap of ``limits`` is exceeded (checked before the arrays are built).
    ModelFileError
        Not JSON, not a stableds model, a schema version that is not the integer 1 or
        ``SCHEMA_VERSION`` (``true`` is refused), a missing field, or a ``class`` that is not
        a concrete registered model (abstract bases such as ``LinearMixtureDS`` are refused),
        or a ``certificate`` summary that disagrees with the certificate recomputed from the
        stored matrices.
    """
    lim = current_limits(limits)
    check_file_size(len(text), label=source, limits=lim)
    doc = parse_json(text, source=source, limits=lim)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFileError(f"{source} is not a stableds model file (no format={FORMAT!r}).")
    version = doc.get("schema_version")
    if isinstance(version, bool) or version not in (1, SCHEMA_VERSION):  # true == 1 in Python
        raise ModelFileError(
            f"{source} has schema_version {version!r}; this stableds ({__version__}) reads "
            f"versions 1 to {SCHEMA_VERSION}. Refit the model or use a matching stableds "
            "version."
        )
    for key in ("class", "params", "state"):
        if key not in doc:
            raise ModelFileError(f"{source} lacks the field {key!r}; the file is incomplete.")
    _check_model_size(doc, lim, source)
    data = {"class": doc["class"], "params": _decode(doc["params"], lim, "params"),
            "state": _decode(doc["state"], lim, "state")}
    model = DynamicalSystem.from_dict(_migrate_v1(data) if version == 1 else data)
    if "certificate" in doc:
        _check_certificate_summary(model, doc["certificate"], source)
    return model


def save(model: DynamicalSystem, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a fitted model to ``path`` as versioned JSON.

    Raises
    ------
    FileExistsError
        ``path`` exists and ``overwrite`` is False.
    """
    if not isinstance(model, DynamicalSystem):
        raise TypeError(f"model must be a fitted stableds model; got {type(model).__name__}.")
    text = model_to_json(model)
    return write_text(path, text, overwrite=overwrite)


def load(path: str | Path, *, limits: Limits | None = None) -> DynamicalSystem:
    """Read a model written by :func:`save`.

    Parameters
    ----------
    path : str or path-like
    limits : Limits, optional
        Caps checked before the model is built (see :class:`Limits`; default
        :func:`current_limits`).

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    IsADirectoryError
        ``path`` is a folder.
    LimitError
        The file exceeds a cap of ``limits`` (size, JSON depth, number range, array elements,
        components, dimensions).
    ModelFileError
        The file is corrupted, of another format or of an unknown schema version, it names
        a class that is not a concrete registered model, or a field fails validation (the
        message names the field).
    """
    path, data = read_bytes(path, what="model file", limits=limits)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ModelFileError(f"{path} is not a text file; it cannot be a stableds model.") \
            from None
    return model_from_json(text, source=str(path), limits=limits)


# -- writing -----------------------------------------------------------------------------------
#: Marks the temporary files and folders of a write in progress (``.NAME.XXXX.stableds-tmp``);
#: one left behind by a killed process is never a result and may be deleted.
TEMP_MARK = ".stableds-tmp"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()


def _write_error(path: Path, exc: OSError, doing: str = "write") -> WriteError:
    reason = exc.strerror or str(exc)
    name = errno.errorcode.get(exc.errno or -1)
    hint = {errno.ENOSPC: "free some space or choose another folder",
            errno.EDQUOT: "free some space or choose another folder",
            errno.EROFS: "the file system is read-only; choose another folder",
            errno.EACCES: "make the folder writable or choose another one",
            errno.EPERM: "make the folder writable or choose another one"}.get(
        exc.errno or -1, "check the folder and try again")
    return WriteError(f"cannot {doing} {path}: {reason}{f' ({name})' if name else ''}; "
                      f"{hint}. Nothing was written.")


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:  # some file systems refuse fsync on folders
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF, errno.EACCES):
            raise
    finally:
        os.close(fd)


def _stage_file(path: Path, data: bytes) -> Path:
    """Write ``data`` to a new temporary file beside ``path``, flushed and fsynced; the
    temporary file is removed if anything fails."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_MARK, dir=path.parent)
    tmp = Path(name)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp creates 0600; results keep the usual mode
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def write_bytes(path: str | os.PathLike[str], data: bytes, *, overwrite: bool = False) -> Path:
    """The one writer: ``data`` to ``path`` atomically (old file or complete new file).

    A temporary file in ``path``'s folder is written, flushed and fsynced, renamed over
    ``path`` (:func:`os.replace`) and the folder is fsynced.

    Raises
    ------
    FileExistsError, IsADirectoryError, PermissionError, NotADirectoryError
        As :func:`check_writable` (an existing ``path`` without ``overwrite``, ...).
    WriteError
        The write failed (a full disk, a read-only file system, ...); the message names the
        file and the reason, and no temporary file is left.
    """
    return write_files([(path, data)], overwrite=overwrite)[0]


def write_files(items: Sequence[tuple[str | os.PathLike[str], bytes]], *,
                overwrite: bool = False) -> list[Path]:
    """Write several files as one output: every file is staged (written and fsynced beside
    its target) before any is renamed into place, so a failure while writing any of them
    leaves none of the new files and every old one.

    A process killed between the renames (microseconds) leaves some files new and some old,
    each complete.

    Raises
    ------
    As :func:`write_bytes`.
    """
    targets = [check_writable(p, overwrite) for p, _ in items]
    staged: list[Path] = []
    try:
        for target, (_, data) in zip(targets, items, strict=True):
            try:
                staged.append(_stage_file(target, bytes(data)))
            except OSError as exc:
                raise _write_error(target, exc) from None
        for target, tmp in zip(targets, staged, strict=True):
            try:
                os.replace(tmp, target)
            except OSError as exc:
                raise _write_error(target, exc, "replace") from None
        for folder in dict.fromkeys(t.parent for t in targets):
            _fsync_folder(folder)
    finally:
        for tmp in staged:
            tmp.unlink(missing_ok=True)
    return targets


def write_text(path: str | Path, text: str, *, overwrite: bool = False) -> Path:
    """Write a UTF-8 text file atomically (:func:`write_bytes`), refusing to replace an
    existing one unless ``overwrite``.

    Raises
    ------
    As :func:`write_bytes`.
    """
    return write_bytes(path, text.encode("utf-8"), overwrite=overwrite)


def sha256_file(path: str | os.PathLike[str]) -> str:
    """The SHA-256 hex digest of a file (what :func:`commit_folder` manifests record)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def staging_folder(target: str | os.PathLike[str], *, keep: bool = False) -> Path:
    """The hidden folder beside ``target`` in which a folder of results is written before
    :func:`commit_folder` moves it into place: ``.<name>.stableds-tmp``.

    Its name is fixed, so a run that was killed can be resumed from what it staged
    (``keep=True``); otherwise whatever an earlier, interrupted run left there is removed.

    Raises
    ------
    WriteError
        The folder cannot be created.
    """
    target = Path(os.path.abspath(_as_path(target)))
    stage = target.parent / f".{target.name}{TEMP_MARK}"
    try:
        if stage.exists() and not keep:
            shutil.rmtree(stage) if stage.is_dir() else stage.unlink()
        stage.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _write_error(stage, exc, "create") from None
    return stage


def remove_folder(folder: str | os.PathLike[str]) -> None:
    """Remove a staging folder of :func:`staging_folder` (and what it holds); only folders
    named ``.<name>.stableds-tmp`` are removed.

    Raises
    ------
    ValueError
        ``folder`` is not a staging folder.
    """
    folder = Path(folder)
    if not (folder.name.startswith(".") and folder.name.endswith(TEMP_MARK)):
        raise ValueError(f"{folder} is not a stableds staging folder; it is not removed.")
    shutil.rmtree(folder, ignore_errors=True)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``); False where
    the system or file system does not offer it."""
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        return False
    try:
        libc = ctypes.CDLL(libc_name, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def commit_folder(stage: str | os.PathLike[str], target: str | os.PathLike[str]) -> Path:
    """Move the complete folder ``stage`` into ``target``'s place; the old content of
    ``target`` (every file, also those of earlier runs) is removed.

    Files in ``stage`` are fsynced first. ``target`` missing: one rename. Otherwise the two
    folders are exchanged atomically where the system allows it (Linux), so a reader or a
    killed process sees the old folder or the new one; elsewhere ``target`` is renamed aside
    first (a kill in between leaves the complete old folder beside as
    ``.<name>.old.stableds-tmp``).

    Raises
    ------
    WriteError
        A rename failed (the message names the folder and the reason).
    """
    stage, target = Path(stage), Path(os.path.abspath(_as_path(target)))
    try:
        for file in stage.rglob("*"):
            if file.is_file():
                with open(file, "rb") as fh:
                    os.fsync(fh.fileno())
        _fsync_folder(stage)
        if not target.exists():
            os.rename(stage, target)
        elif _exchange(stage, target):
            shutil.rmtree(stage)
        else:
            old = target.parent / f".{target.name}.old{TEMP_MARK}"
            if old.exists():
                shutil.rmtree(old)
            os.rename(target, old)
            os.rename(stage, target)
            shutil.rmtree(old)
        _fsync_folder(target.parent)
    except OSError as exc:
        raise _write_error(target, exc, "move the results into") from None
    return target


def _float_text(value: Any, float_format: str | None) -> str:
    return repr(float(value)) if float_format is None else format(float(value), float_format)


def _check_dpi(dpi: Any) -> None:
    if isinstance(dpi, bool) or not isinstance(dpi, (int, np.integer)) or not 1 <= dpi <= MAX_DPI:
        raise ValueError(f"dpi must be an integer from 1 to {MAX_DPI}; got {dpi!r}.")


def figure_bytes(fig: Any, path: str | Path, *, dpi: int = 120) -> bytes:
    """A matplotlib figure rendered in memory in the format of ``path``'s extension (nothing is
    written), for :func:`write_files`.

    Raises
    ------
    ValueError
        ``dpi`` outside 1–2400, or an extension that is not in ``FIGURE_FORMATS``.
    """
    _check_dpi(dpi)
    ext = Path(path).suffix.lower().lstrip(".")
    if ext not in FIGURE_FORMATS:
        raise ValueError(f"figure {path} has extension {Path(path).suffix or '(none)'!r}; use one "
                         f"of {', '.join('.' + f for f in FIGURE_FORMATS)}.")
    buffer = io.BytesIO()
    fig.savefig(buffer, format=ext, dpi=dpi)
    return buffer.getvalue()


def save_figure(fig: Any, path: str | Path, *, overwrite: bool = False, dpi: int = 120) -> Path:
    """Write a matplotlib figure atomically (rendered in memory, then :func:`write_bytes`),
    refusing to replace an existing file unless ``overwrite``.

    Raises
    ------
    ValueError
        ``dpi`` outside 1–2400 (a larger one asks for gigabytes of memory).
    WriteError
        As :func:`write_bytes`.
    """
    _check_dpi(dpi)
    path = check_figure_path(path, overwrite)
    return write_bytes(path, figure_bytes(fig, path, dpi=dpi), overwrite=overwrite)


def save_rollout_csv(result: Any, path: str | os.PathLike[str], *, overwrite: bool = False
                     ) -> Path:
    """Write a rollout as long-form CSV: ``demo, t, x0..x{d-1}, dx0..dx{d-1}, status``.

    One row per step; ``demo`` is the index of the start and ``status`` its outcome. This is
    the layout :func:`stableds.data.load_demos` reads (``status`` is a text column it skips), so
    the file loads back as demonstrations with the rollout's times, positions and velocities.
    A pose rollout (7-column states, 6-column twists) is written with the pose columns
    ``x, y, z, qw, qx, qy, qz, vx, vy, vz, wx, wy, wz`` and reads back with ``kind="pose"``.

    Raises
    ------
    FileExistsError
        ``path`` exists and ``overwrite`` is False.
    """
    return write_text(path, rollout_csv_text(result), overwrite=overwrite)


def rollout_csv_text(result: Any) -> str:
    """The text :func:`save_rollout_csv` writes (for :func:`write_files`)."""
    d, m = result.positions[0].shape[1], result.velocities[0].shape[1]
    if (d, m) == (7, 6):
        state = ["x", "y", "z", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "wx", "wy", "wz"]
    else:
        state = [f"x{i}" for i in range(d)] + [f"dx{i}" for i in range(m)]
    header = ["demo", "t", *state, "status"]
    rows = (
        [i, float(t[j]), *map(float, x[j]), *map(float, v[j]), getattr(status, "value", status)]
        for i, (t, x, v, status) in enumerate(zip(result.times, result.positions,
                                                  result.velocities, result.status, strict=True))
        for j in range(len(t))
    )
    return csv_text(header, rows)


# -- ROS bags ------------------------------------------------------------------------------------
#: File endings of ROS bags: rosbag1, and rosbag2's MCAP and sqlite3 storage files (a rosbag2
#: recording is usually a folder holding ``metadata.yaml`` and one of these).
ROSBAG_SUFFIXES = (".bag", ".mcap", ".db3")
#: Message types :func:`read_rosbag` reads, and the state each gives.
ROSBAG_MESSAGE_TYPES = {
    "geometry_msgs/PoseStamped": "pose",
    "geometry_msgs/PoseWithCovarianceStamped": "pose",
    "geometry_msgs/TransformStamped": "pose",
    "tf2_msgs/TFMessage": "pose (one child frame)",
    "nav_msgs/Odometry": "pose",
    "sensor_msgs/JointState": "joint positions",
}
_ROS_HINT = "pip install 'stableds[ros]' (the rosbags package)"


def is_rosbag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a ROS bag: a ``.bag`` / ``.mcap`` / ``.db3`` file, or a rosbag2
    folder (one holding ``metadata.yaml``). The path need not exist for the file endings."""
    path = _as_path(path)
    if path.suffix.lower() in ROSBAG_SUFFIXES:
        return True
    return path.is_dir() and (path / "metadata.yaml").is_file()


def rosbag_paths(source: Any) -> list[Path]:
    """The bags a source names: one bag, a list of bags, or a folder of bags.

    Parameters
    ----------
    source : path or sequence of paths
        A bag (:func:`is_rosbag`), a folder whose entries include bags (sorted by name), or a
        list of bags (kept in order).

    Returns
    -------
    list of Path

    Raises
    ------
    FileNotFoundError
        A path that does not exist.
    DataError
        A path that is not a bag, or a folder without bags.
    """
    if isinstance(source, (list, tuple)):
        if not source:
            raise DataError("the list of bags is empty; pass at least one .bag, .mcap or "
                            "rosbag2 folder.")
        paths = [_as_path(p, "bag path") for p in source]
    else:
        paths = [_as_path(source)]
    out: list[Path] = []
    for path in paths:
        if not path.exists():
            where = "" if path.is_absolute() else f" (relative paths start at {Path.cwd()})"
            raise FileNotFoundError(f"ROS bag {path} does not exist; check the path{where}.")
        if is_rosbag(path):
            out.append(path)
        elif path.is_dir() and len(paths) == 1:
            inner = sorted(p for p in path.iterdir() if is_rosbag(p))
            if not inner:
                raise DataError(f"{path} is a folder without ROS bags (.bag, .mcap, .db3 files "
                                "or rosbag2 folders holding metadata.yaml).")
            out.extend(inner)
        else:
            raise DataError(f"{path} is not a ROS bag; expected a {', '.join(ROSBAG_SUFFIXES)} "
                            "file or a rosbag2 folder holding metadata.yaml.")
    return out


def read_rosbag(path: str | os.PathLike[str], topic: str | None = None, *,
                child_frame: str | None = None) -> dict[str, Any]:
    """The messages of one topic of one ROS bag as arrays (rosbag1, rosbag2 sqlite3 or MCAP).

    Read with the ``rosbags`` package (no ROS installation needed), imported on first use.

    Parameters
    ----------
    path : str or path-like
        A ``.bag`` file (rosbag1), a rosbag2 folder, or a bare ``.mcap`` / ``.db3`` file.
    topic : str, optional
        Default: the bag's only topic of a type in :data:`ROSBAG_MESSAGE_TYPES`.
    child_frame : str, optional
        ``tf2_msgs/TFMessage`` topics (``/tf``): the child frame whose transforms are read
        (default: the only one). For ``TransformStamped`` and ``Odometry`` topics, messages of
        other child frames are skipped.

    Returns
    -------
    dict
        ``msgtype`` (e.g. ``"geometry_msgs/PoseStamped"``), ``topic``, ``bag_time`` (n,) int64
        ns (when the recorder received each message), ``header_time`` (n,) int64 ns (the
        messages' header stamps), and ``position`` (n, 3) with ``orientation`` (n, 4) as
        (w, x, y, z) for poses, or ``position`` (n, J) with ``joint_names`` (tuple of J) for
        ``JointState`` (joints reordered by name to the first message's order).

    Raises
    ------
    ImportError
        ``rosbags`` is not installed (with the install command).
    FileNotFoundError
        Nothing at ``path``.
    DataError
        Not a readable bag, the topic is not in the bag (the message lists the bag's topics),
        a message type that is not supported (the supported ones are listed), a topic without
        messages, a TF topic with several child frames and no ``child_frame``, or joint
        states whose names change.
    """
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise ImportError(f"reading ROS bags needs the rosbags package: {_ROS_HINT}.") from None
    bag = _as_path(path)
    if not bag.exists():
        raise FileNotFoundError(f"ROS bag {bag} does not exist; check the path.")
    try:
        with AnyReader([bag]) as reader:
            conns = list(reader.connections)
            found = _rosbag_topic(bag, conns, topic)
            messages = [(t, reader.deserialize(raw, c.msgtype))
                        for c, t, raw in reader.messages(connections=found)]
    except DataError:
        raise
    except Exception as exc:  # rosbags raises its own errors, KeyError, struct.error, ...
        raise DataError(f"{bag}: cannot be read as a ROS bag ({type(exc).__name__}: {exc}). The "
                        "file may be corrupt or still being recorded; re-record or reindex "
                        "it.") from None
    name = found[0].topic
    msgtype = _short_msgtype(found[0].msgtype)
    if not messages:
        raise DataError(f"{bag}: topic {name} ({msgtype}) has no messages; record the motion "
                        "on it or pick another topic.")
    out = _rosbag_arrays(bag, name, msgtype, messages, child_frame)
    out.update(msgtype=msgtype, topic=name)
    return out


def _short_msgtype(msgtype: str) -> str:
    return msgtype.replace("/msg/", "/")


def _rosbag_topic(bag: Path, conns: list[Any], topic: str | None) -> list[Any]:
    """The connections of ``topic`` (or of the bag's only supported topic)."""
    topics = {c.topic: _short_msgtype(c.msgtype) for c in conns}
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
    supported = ", ".join(ROSBAG_MESSAGE_TYPES)
    if topic is None:
        usable = sorted(t for t, m in topics.items() if m in ROSBAG_MESSAGE_TYPES)
        if len(usable) != 1:
            raise DataError(f"{bag}: pass topic=; the bag has {len(usable) or 'no'} topic(s) of "
                            f"a supported type. Its topics: {listing}. Supported types: "
                            f"{supported}.")
        topic = usable[0]
    if topic not in topics:
        raise DataError(f"{bag}: no topic {topic!r} in the bag; its topics are {listing}.")
    if topics[topic] not in ROSBAG_MESSAGE_TYPES:
        raise DataError(f"{bag}: topic {topic} has message type {topics[topic]}, which is not "
                        f"supported; supported are {supported}.")
    return [c for c in conns if c.topic == topic]


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _rosbag_arrays(bag: Path, topic: str, msgtype: str, messages: list[tuple[int, Any]],
                   child_frame: str | None) -> dict[str, Any]:
    if msgtype == "sensor_msgs/JointState":
        return _joint_arrays(bag, topic, messages)
    if msgtype == "tf2_msgs/TFMessage":
        items = [(t, tf) for t, msg in messages for tf in msg.transforms]
        frames = sorted({tf.child_frame_id for _, tf in items})
        if child_frame is None and len(frames) > 1:
            raise DataError(f"{bag}: topic {topic} holds the transforms of several child frames "
                            f"({', '.join(frames)}); pass child_frame= to pick one.")
    else:
        items = messages
    if child_frame is not None:
        kept = [(t, m) for t, m in items if getattr(m, "child_frame_id", child_frame)
                == child_frame]
        if not kept:
            frames = sorted({getattr(m, "child_frame_id", "") for _, m in items})
            raise DataError(f"{bag}: topic {topic} has no message of child frame "
                            f"{child_frame!r}; its child frames are {', '.join(frames)}.")
        items = kept
    poses = [_pose_of(m, msgtype) for _, m in items]
    pos = np.array([[p.x, p.y, p.z] for p, _ in poses], dtype=float)
    quat = np.array([[q.w, q.x, q.y, q.z] for _, q in poses], dtype=float)
    return {"bag_time": np.array([t for t, _ in items], dtype=np.int64),
            "header_time": np.array([_stamp(m.header) for _, m in items], dtype=np.int64),
            "position": pos, "orientation": quat}


def _pose_of(msg: Any, msgtype: str) -> tuple[Any, Any]:
    """(position, orientation) of a pose-carrying message."""
    if msgtype in ("geometry_msgs/TransformStamped", "tf2_msgs/TFMessage"):
        return msg.transform.translation, msg.transform.rotation
    pose = msg.pose.pose if msgtype != "geometry_msgs/PoseStamped" else msg.pose
    return pose.position, pose.orientation


def _joint_arrays(bag: Path, topic: str, messages: list[tuple[int, Any]]) -> dict[str, Any]:
    names = tuple(messages[0][1].name)
    rows = []
    for i, (_, msg) in enumerate(messages):
        position = np.asarray(msg.position, dtype=float)
        if tuple(msg.name) != names:
            if sorted(msg.name) != sorted(names) or len(position) != len(names):
                raise DataError(f"{bag}: joint state {i} on {topic} names the joints "
                                f"{list(msg.name)}, the first one {list(names)}; record the "
                                "same joints in every message.")
            position = position[[list(msg.name).index(n) for n in names]]
        if len(position) != len(names):
            raise DataError(f"{bag}: joint state {i} on {topic} has {len(position)} positions "
                            f"for {len(names)} joint names.")
        rows.append(position)
    return {"bag_time": np.array([t for t, _ in messages], dtype=np.int64),
            "header_time": np.array([_stamp(m.header) for _, m in messages], dtype=np.int64),
            "position": np.array(rows, dtype=float).reshape(len(rows), len(names)),
            "joint_names": names}
