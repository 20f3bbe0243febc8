"""Read demonstrations from files: CSV, NumPy ``.npy`` / ``.npz``, MATLAB ``.mat`` and ROS bags.

One reader stack for every kind of demonstration: :func:`read_raw` turns a file (a path, a
binary or text file object, or bytes) into :class:`RawData`, the file's named columns (CSV) or
named arrays (NumPy, MATLAB), checked to be numbers but not interpreted; a schema per kind then
builds :class:`~stableds.demos.Demonstrations` (``kind="position"``) or
:class:`~stableds.pose.PoseDemonstrations` (``kind="pose"``) from them.

Position layouts (``kind="position"``)
--------------------------------------
``.csv`` (long form, one row per sample)
    A header row, then numbers. Columns:

    * ``demo`` (required): the demonstration id of the row (any text or number). Demos are
      numbered in order of first appearance; their rows need not be contiguous.
    * ``t`` or ``time`` (optional): time stamps. Rows of each demo are sorted by them.
      Without a time column the rows keep their file order and ``dt`` spaces them.
    * ``status`` (optional): a text label per row (the outcome column of
      :func:`stableds.io.save_rollout_csv`); it is skipped.
    * velocity columns (optional): for a position column ``x`` the velocity column is one of
      ``dx``, ``vx``, ``xdot`` or ``x_dot`` (case-insensitive). Give one for every position
      column or none; missing velocities are computed by finite differences.
    * every other column is a position coordinate, in header order.

    Blank lines and lines starting with ``#`` are skipped. Cells are read as Python floats,
    except that digit separators (``3_0``) are refused.
``.npy``
    A numeric array ``(M, T, d)`` (M demos of equal length) or ``(T, d)`` (one demo). Files are
    read with ``allow_pickle=False``, so object arrays (lists of unequal demos) are refused; store
    those as ``.npz``.
``.npz``
    Either ``positions`` ``(M, T, d)`` or ``(T, d)`` with optional ``velocities`` (same shape)
    and ``times`` or ``t`` (``(M, T)``, or ``(T,)`` shared by every demo); or one array per
    demo, ``demo_0, demo_1, ...`` (or ``pos_0, pos_1, ...``) each ``(T_m, d)``, with optional
    ``vel_<i>`` and ``t_<i>``.
    Both forms accept ``attractor`` ``(d,)`` and ``dt`` (a scalar). Other keys are refused so that
    a misspelt key is not silently ignored.
``.mat`` (MATLAB v5/v7)
    * LASA layout: a cell or struct array ``demos`` whose elements have fields ``pos`` ``(d, T)``,
      optional ``vel`` ``(d, T)`` and ``t`` ``(1, T)``; optional top-level ``dt``. The attractor
      defaults to the origin, as in the LASA handwriting dataset.
    * phys-gmm / ds-opt layout: a cell array ``data`` of ``(2d, T)`` matrices, the first ``d`` rows
      positions and the last ``d`` rows velocities; optional ``dt`` and ``att`` (the attractor).
      Without ``att`` the attractor is the mean of the demos' last points.

Pose layouts (``kind="pose"``)
------------------------------
Quaternions are (w, x, y, z), as in :mod:`stableds.math.quaternion`; a pose row is
``x, y, z, qw, qx, qy, qz``.

``.csv``
    As for positions (``demo``, ``t``/``time``, ``status``, the same cell rules), with the
    columns ``x, y, z, qw, qx, qy, qz`` (required); linear velocities (optional, all three or
    none) ``vx, vy, vz`` (also ``dx``, ``xdot``, ``x_dot``); angular velocities (optional, all
    three or none, world frame, rad/s) ``wx, wy, wz`` (also ``omega_x, omega_y, omega_z``).
    Any other column is an error, so that a misspelt column is never silently ignored.
``.npy``
    A numeric array ``(M, T, 7)`` or ``(T, 7)``.
``.npz``
    ``poses`` ``(M, T, 7)`` or ``(T, 7)`` with optional ``times`` / ``t`` ``(M, T)`` or
    ``(T,)``; or one array per demo ``pose_0, pose_1, ...`` ``(T_m, 7)`` with optional
    ``t_0, t_1, ...``. Both accept ``attractor`` ``(7,)`` (also spelt ``target``, as files
    written before the names were unified) and ``dt`` (a scalar); other keys are refused.

ROS bags (``kind="position"`` or ``"pose"``)
--------------------------------------------
A rosbag1 ``.bag`` file, a rosbag2 folder (``metadata.yaml`` + sqlite3 or MCAP storage), a bare
``.mcap`` / ``.db3`` file, a folder of such bags, or a list of them; read with the optional
``rosbags`` package (``pip install 'stableds[ros]'``, no ROS installation needed) through
:func:`stableds.io.read_rosbag`. ``topic=`` names the topic (default: the bag's only topic of a
supported type). Message types and the state they give:

* ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``, ``TransformStamped``,
  ``nav_msgs/Odometry`` and ``tf2_msgs/TFMessage`` (``/tf``; ``child_frame=`` picks the frame
  when it holds several): the position ``x, y, z`` (``kind="position"``) or the pose
  ``x, y, z`` + quaternion (``kind="pose"``; ROS' (x, y, z, w) is reordered to (w, x, y, z),
  signs are made continuous by :class:`~stableds.pose.PoseDemonstrations`).
* ``sensor_msgs/JointState``: the joint positions (``kind="position"`` only), joints in the
  order of the first message (later messages are reordered by name).

Time stamps are the messages' header stamps, or the time the recorder received them (the bag
time) when any header stamp of the bags is zero (unset); samples are sorted by them and times
start at 0 for each demonstration. Velocities are finite differences of the positions (and
quaternions), as for files without velocities. Demonstrations: one per bag; within a bag, a
new demonstration starts after a pause in the messages longer than ``gap`` (default
``"auto"``: ``BAG_GAP_FACTOR`` = 10 times the bag's median sample period; a number of seconds;
or ``None``, never split). Pieces of fewer than 3 samples between pauses are dropped with a
warning. Position demonstrations' metadata holds ``source``, ``layout`` (``"rosbag"``),
``topic``, ``msgtype``, ``time_source`` (``"header"`` or ``"bag"``) and, for joint states,
``joint_names``.

Keyword arguments of :func:`load_demos` take precedence over values stored in the file; ``dt``
is only used where the file has no time stamps.

Limits
------
Every source is checked against :class:`stableds.io.Limits` (keyword ``limits=``, default
:func:`stableds.io.current_limits`; the command line reads ``STABLEDS_MAX_*`` environment
variables) before anything large is allocated:

* ``max_file_bytes`` (1 GiB): the size of a path (from ``stat``), of bytes, or of what a file
  object's ``read`` returns (at most ``max_file_bytes + 1`` bytes are read).
* ``max_elements`` (10⁸): the shape in a ``.npy`` header, and in the header of every ``.npz``
  member, before its data is read (a header that claims 10¹¹ rows is refused at once); the
  cells of a CSV.
* ``max_archive_members`` (10 000): the members of an ``.npz`` archive, counted in its zip
  directory.
* ``max_inflated_bytes`` (1 GiB): the sum of an ``.npz`` archive's uncompressed member sizes,
  read from the zip directory before any member is inflated (a zip bomb is refused at once);
  a member that inflates to more than its directory entry claims is refused while it is read.
  For a MATLAB v5 ``.mat`` file, the sum of its variables' sizes, compressed ones inflated
  into a counter (stopped past the cap) before :func:`scipy.io.loadmat` reads the file.

:func:`check_archive` and :func:`check_npy_header` are the checks, usable on any bytes (e.g. an
upload).
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import re
import struct
import warnings
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from io import BytesIO, TextIOWrapper
from pathlib import Path
from typing import Any

import numpy as np
from scipy.io import loadmat
from scipy.io.matlab import MatReadError, mat_struct

from .._validation import check_option, is_auto
from ..demos import MIN_SAMPLES, VELOCITY_METHODS, Demonstrations, check_length_unit
from ..exceptions import DataError
from ..io import (
    Limits,
    check_file_size,
    current_limits,
    is_rosbag,
    limit_error,
    read_bytes,
    read_rosbag,
    rosbag_paths,
)
from ..pose import PoseDemonstrations

__all__ = ["load_demos", "read_raw", "check_archive", "check_npy_header", "read_npz_member",
           "RawData", "KINDS", "SUPPORTED_EXTENSIONS",
           "POSE_EXTENSIONS", "POSE_COLUMNS", "VELOCITY_COLUMN_PATTERNS", "BAG_GAP_FACTOR"]

KINDS = ("position", "pose")
SUPPORTED_EXTENSIONS = (".csv", ".npy", ".npz", ".mat")
POSE_EXTENSIONS = (".csv", ".npy", ".npz")
POSE_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
VELOCITY_COLUMN_PATTERNS = ("d{}", "v{}", "{}dot", "{}_dot")
TIME_COLUMNS = ("t", "time")
DEMO_COLUMN = "demo"
STATUS_COLUMN = "status"
#: CSV columns read as text; every other cell must be a number.
TEXT_COLUMNS = (DEMO_COLUMN, STATUS_COLUMN)
_NPY_MAGIC = (b"\x93NUMPY",)
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip with members, an empty zip
_UNNAMED = ("<bytes>", "<file object>")  # labels of sources without a name
_PER_DEMO_KEY = re.compile(r"^(demo|pos|vel|t)_(\d+)$")
_PER_POSE_KEY = re.compile(r"^(pose|t)_(\d+)$")
_LINEAR_ALIASES = {c: (f"v{c}", f"d{c}", f"{c}dot", f"{c}_dot") for c in "xyz"}
_ANGULAR_ALIASES = {c: (f"w{c}", f"omega_{c}") for c in "xyz"}
#: ``gap="auto"``: a ROS bag is split where consecutive samples are more than this many
#: median sample periods apart.
BAG_GAP_FACTOR = 10.0
_BAG_FORMAT = "rosbag"


@dataclass(frozen=True)
class RawData:
    """The named columns or arrays of one file, checked to be numbers but not interpreted.

    Attributes
    ----------
    source : str
        The file as messages name it (its path, or the name given with bytes / a file object).
    format : {"csv", "npy", "npz", "mat", "rosbag"}
    fields : dict
        ``csv``: column name (as in the header) -> ``(n_rows,)`` float array, or an object
        array of stripped strings for the text columns ``demo`` and ``status``. ``npy``:
        ``{"array": ndarray}``. ``npz``: key -> float array. ``mat``: variable -> value as
        :func:`scipy.io.loadmat` returns it (``squeeze_me=False``, ``struct_as_record=False``).
        ``rosbag``: ``bag`` (n,) int (the bag of each sample, in the order of ``bags``), ``t``
        (n,) float seconds from the first sample of its bag, sorted within each bag,
        ``position`` (n, d) and, for pose messages, ``orientation`` (n, 4) (w, x, y, z); and
        as text ``bags`` (tuple of str), ``topic``, ``msgtype``, ``time_source`` (``"header"``
        or ``"bag"``), ``joint_names`` (tuple, joint states only).
    lines : ndarray of int, optional
        ``csv``: the file line number of every row (for messages).
    """

    source: str
    format: str
    fields: dict[str, Any]
    lines: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True)
class _Source:
    label: str
    stem: str
    format: str
    data: bytes
    limits: Limits = field(default_factory=current_limits)


@dataclass(frozen=True)
class _RawDemos:
    """What a position schema found in a file, before validation by :class:`Demonstrations`."""

    layout: str
    positions: list[np.ndarray] | np.ndarray
    velocities: list[np.ndarray] | np.ndarray | None = None
    times: list[np.ndarray] | np.ndarray | None = None
    dt: float | None = None
    attractor: np.ndarray | None = None


def load_demos(source: Any, *, dt: float | None = None, attractor: Any = None,
               velocity_method: str = "forward", kind: str = "position",
               format: str | None = None, name: str | None = None, topic: str | None = None,
               child_frame: str | None = None, gap: float | str | None = "auto",
               length_unit: str | None = None, limits: Limits | None = None) -> Any:
    """Read demonstrations from a ``.csv``, ``.npy``, ``.npz`` or ``.mat`` file, or ROS bags.

    The accepted layouts are described in the module docstring.

    Parameters
    ----------
    source : str, path-like, bytes, file object, or a list of paths
        The file: a path (its extension selects the reader), the file's content as bytes, or
        an open binary or text file object (``read()`` is called once). ROS bags: a ``.bag`` /
        ``.mcap`` / ``.db3`` file, a rosbag2 folder, a folder of bags, or a list of bags.
    dt : float, optional
        Sampling period in seconds, used when the file has no time stamps (default: the file's
        ``dt`` if it has one, else 1.0).
    attractor : array-like (d,), optional
        Target of the motion; overrides the file's. Default: the origin for LASA ``.mat`` files,
        the file's ``attractor`` / ``att`` entry if present, else the mean of the last points.
        For ``kind="pose"`` the attractor pose ``(7,)`` (the file's ``attractor`` entry by default).
    velocity_method : {"forward", "central"}
        Finite-difference scheme for files without velocities.
    kind : {"position", "pose"}
        ``"pose"`` reads position + orientation demonstrations (columns ``qw,qx,qy,qz`` beside
        ``x,y,z``, or ``(M, T, 7)`` arrays) and returns
        :class:`~stableds.pose.PoseDemonstrations`. Without it, 7-column arrays stay 7-D
        positions (e.g. joints).
    format : {"csv", "npy", "npz", "mat"}, optional
        The file format; default: the extension of the path, or of ``name``, or of a file
        object's ``name``.
    name : str, optional
        Name of the demonstrations and of the file in messages; default: the path (or the file
        object's ``name``), the demonstrations named after its stem.
    topic : str, optional
        ROS bags: the topic to read (default: the bag's only topic of a supported type).
    child_frame : str, optional
        ROS bags: the child frame of ``tf2_msgs/TFMessage`` topics (and a filter for
        ``TransformStamped`` / ``Odometry``).
    gap : "auto", float or None, default "auto"
        ROS bags: a pause longer than this (seconds; ``"auto"``: ``BAG_GAP_FACTOR`` median
        sample periods) starts a new demonstration; ``None`` keeps one per bag.
    length_unit : {"mm", "cm", "m"}, optional
        The unit of the file's positions (files do not store one; None: not known). Carried
        by the result (``length_unit``); the learners' smoothness check then steps 1 mm along
        the demonstrations instead of 1 % of their length.
    limits : stableds.io.Limits, optional
        Caps on the file size, array elements and ``.npz`` inflation (module docstring,
        "Limits"); default :func:`stableds.io.current_limits`.

    Returns
    -------
    Demonstrations or PoseDemonstrations
        Named after the file stem; ``metadata`` of positions holds ``source`` and ``layout``
        (and, from ROS bags, ``topic``, ``msgtype``, ``time_source``, ``joint_names``).

    Raises
    ------
    TypeError
        ``source`` is not a path, bytes or a file object.
    FileNotFoundError
        ``source`` is a path that does not exist.
    IsADirectoryError
        ``source`` is a folder.
    DataError
        Unknown format, unreadable, corrupt or empty file, a layout that is not recognised,
        NaN/inf values or cells that are not numbers, demos of different dimension, a demo with
        fewer than 3 points, a CSV without a ``demo`` column or without position columns; for
        ROS bags a missing topic (the bag's topics are listed), an unsupported message type
        (the supported ones are listed), an empty topic, joint states with ``kind="pose"``.
        The message names the file.
    LimitError
        A cap of ``limits`` is exceeded (a subclass of DataError).
    ImportError
        A ROS bag without the ``rosbags`` package (the message gives the install command).
    """
    check_option(velocity_method, "velocity_method", VELOCITY_METHODS)
    kind = check_option(kind, "kind", KINDS)
    unit = check_length_unit(length_unit)
    return replace(_read_demos(source, kind=kind, dt=dt, attractor=attractor,
                               velocity_method=velocity_method, format=format, name=name,
                               topic=topic, child_frame=child_frame, gap=gap, limits=limits),
                   length_unit=unit)


def _read_demos(source: Any, *, kind: str, dt: float | None, attractor: Any,
                velocity_method: str, format: str | None, name: str | None,
                topic: str | None, child_frame: str | None, gap: float | str | None,
                limits: Limits | None) -> Any:
    if _is_bag_source(source, format):
        return _bag_demos(source, kind=kind, dt=dt, attractor=attractor,
                          velocity_method=velocity_method, name=name, topic=topic,
                          child_frame=child_frame, gap=gap)
    src = _open(source, format, name, POSE_EXTENSIONS if kind == "pose" else SUPPORTED_EXTENSIONS,
                " for pose demonstrations" if kind == "pose" else "", limits)
    raw = _parse(src)
    if kind == "pose":
        return _pose_demos(raw, src.stem, dt=dt, attractor=attractor,
                           velocity_method=velocity_method)
    found = _POSITION_SCHEMA[raw.format](raw)
    try:
        demos = Demonstrations.from_arrays(
            found.positions, found.velocities, found.times,
            dt=dt if dt is not None else found.dt,
            attractor=attractor if attractor is not None else found.attractor,
            velocity_method=velocity_method, name=src.stem)
    except DataError as exc:
        raise DataError(f"{raw.source}: {exc}") from None
    return replace(demos, metadata={"source": raw.source, "layout": found.layout})


def read_raw(source: Any, *, format: str | None = None, name: str | None = None,
             topic: str | None = None, child_frame: str | None = None,
             limits: Limits | None = None) -> RawData:
    """The named columns (CSV) or arrays (NumPy, MATLAB, ROS bags) of a file, not yet interpreted.

    Parameters
    ----------
    source, format, name, topic, child_frame, limits
        As in :func:`load_demos`.

    Returns
    -------
    RawData

    Raises
    ------
    TypeError, FileNotFoundError, IsADirectoryError
        As in :func:`load_demos`.
    DataError
        Unknown format, empty, unreadable or corrupt file, a CSV cell that is not a number, a
        CSV row with the wrong number of fields, NumPy object arrays; ROS bags as in
        :func:`load_demos`.
    ImportError
        A ROS bag without the ``rosbags`` package.
    """
    if _is_bag_source(source, format):
        return _read_bags(source, name, topic, child_frame)
    return _parse(_open(source, format, name, SUPPORTED_EXTENSIONS, "", limits))


# -- sources -----------------------------------------------------------------------------------
def _open(source: Any, format: str | None, name: str | None, formats: tuple[str, ...],
          what: str, limits: Limits | None = None) -> _Source:
    """Label, stem, format and bytes of a path, bytes or a file object (size-checked)."""
    lim = current_limits(limits)
    if isinstance(source, (str, os.PathLike)):
        path, data = read_bytes(source, what="data file", limits=lim)
        label = name if name is not None else str(path)
    elif isinstance(source, (bytes, bytearray, memoryview)):
        label = name if name is not None else _UNNAMED[0]
        check_file_size(len(source), label=label, limits=lim)
        data = bytes(source)
    elif callable(getattr(source, "read", None)):
        data = source.read(lim.max_file_bytes + 1)
        if isinstance(data, str):
            data = data.encode("utf-8")
        if not isinstance(data, bytes):
            raise TypeError(f"source.read() must return bytes or str; got "
                            f"{type(data).__name__}.")
        own = getattr(source, "name", None)
        label = name if name is not None else own if isinstance(own, str) else _UNNAMED[1]
        check_file_size(len(data), label=label, limits=lim)
    else:
        raise TypeError("source must be a path (str or os.PathLike), bytes or a file object; got "
                        f"{type(source).__name__}.")
    suffix = Path(label).suffix if format is None else "." + str(format).lower().lstrip(".")
    if suffix.lower() not in formats:
        given = f"format {format!r}" if format is not None else f"extension {suffix!r}"
        raise DataError(
            f"{label}: unknown {given}{what}; supported are {', '.join(formats)}. Convert "
            "the file, rename it if it is one of these formats, or pass format=."
        )
    if not data:
        raise DataError(f"{label}: the file is empty (0 bytes); write the demonstrations to it.")
    stem = "demos" if label in _UNNAMED else Path(label).stem or "demos"
    return _Source(label, stem, suffix.lower().lstrip("."), data, lim)


def _parse(src: _Source) -> RawData:
    return _READERS[src.format](src)


def _unreadable(label: str, kind: str, exc: BaseException | str) -> DataError:
    return DataError(
        f"{label}: cannot be read as {kind} ({exc}). The file may be corrupt or in another "
        "format; re-export it."
    )


def _numeric(label: str, value: Any, what: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.number) or arr.dtype.kind == "c":
        raise DataError(
            f"{label}: {what} has dtype {arr.dtype}; expected numbers. Store it as a float array."
        )
    return arr.astype(float)


def _scalar(label: str, value: Any, what: str) -> float:
    arr = _numeric(label, value, what)
    if arr.size != 1:
        raise DataError(f"{label}: {what} must be a single number; got shape {arr.shape}.")
    return float(arr.ravel()[0])


# -- CSV reader --------------------------------------------------------------------------------
#: CSV rows parsed per block: the rows of one block are Python lists of strings only while the
#: block is converted to float columns, which keeps memory at ~8 bytes per numeric cell.
CSV_BLOCK_ROWS = 65_536


def _read_csv(src: _Source) -> RawData:
    label = src.label
    cap = src.limits.max_elements
    cells = src.data.count(b",") + src.data.count(b"\n") + 1  # an upper bound, counted in C
    if cells > cap:
        raise limit_error(label, "the number of CSV cells (commas + lines)", cells,
                          "max_elements", cap)
    comments: list[tuple[int, list[str]]] = []
    try:
        # Decoded while read (a StringIO of the whole text would hold 4 bytes per character).
        text = TextIOWrapper(BytesIO(src.data), encoding="utf-8-sig", newline="")
        rows = _csv_rows(text, comments)
        first = next(rows, None)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise _unreadable(label, "UTF-8 CSV text", exc) from None
    if first is None:
        raise DataError(f"{label}: the file has no header and no data (only blank or # lines).")
    header = [h.strip() for h in first[1]]
    if all(_is_number(h) for h in header):
        raise DataError(
            f"{label}: line {first[0]} ({','.join(header)}) is numbers, not a header; the "
            "first line that is not blank or a # comment must name the columns (demo, t, x, ...)."
        )
    lower = [h.lower() for h in header]
    if len(set(lower)) != len(lower):
        dup = sorted({h for h in lower if lower.count(h) > 1})
        raise DataError(f"{label}: duplicate column name(s) {dup}; give every column its own "
                        "name.")
    blocks: list[list[Any]] = [[] for _ in header]
    line_blocks = []
    try:
        while block := list(itertools.islice(rows, CSV_BLOCK_ROWS)):
            lines = np.array([line for line, _ in block], dtype=int)
            for line, row in block:
                if len(row) != len(header):
                    raise DataError(
                        f"{label}: line {line} has {len(row)} field(s) but the header has "
                        f"{len(header)}; every row needs one value per column.")
            for c, cells in enumerate(zip(*(row for _, row in block), strict=True)):
                if lower[c] in TEXT_COLUMNS:
                    blocks[c].extend(cell.strip() for cell in cells)
                else:
                    blocks[c].append(_csv_numbers(label, header[c], cells, lines))
            line_blocks.append(lines)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise _unreadable(label, "UTF-8 CSV text", exc) from None
    _warn_commented_rows(label, comments, first[0], len(header))
    if not line_blocks:
        raise DataError(f"{label}: the file has a header but no data rows; add the samples.")
    fields = {column: (np.array(blocks[c], dtype=object) if lower[c] in TEXT_COLUMNS
                       else np.concatenate(blocks[c])) for c, column in enumerate(header)}
    return RawData(label, "csv", fields, np.concatenate(line_blocks))


def _csv_numbers(label: str, column: str, cells: Sequence[str], lines: np.ndarray
                 ) -> np.ndarray:
    """One column (or a block of it) as floats; the message names the first bad cell's line."""
    try:
        if "_" in "".join(cells):
            raise ValueError
        values = np.array(cells, dtype=float)
    except ValueError:
        for line, cell in zip(lines, cells, strict=True):
            if not _is_number(cell.strip()):
                raise DataError(
                    f"{label}: line {line}, column {column!r}: {cell.strip()!r} is not a number."
                ) from None
        raise  # pragma: no cover - numpy refused a cell float() accepts
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise DataError(
            f"{label}: line {lines[bad[0]]}, column {column!r} is {cells[bad[0]].strip()!r}; NaN "
            "or infinite values are not allowed. Remove or interpolate them."
        )
    return values


def _number(text: str) -> float:
    """float(text), refusing the digit separators Python accepts (it reads 3_0 as 30)."""
    if "_" in text:
        raise ValueError(text)
    return float(text)


def _is_number(text: str) -> bool:
    try:
        _number(text)
    except ValueError:
        return False
    return True


def _warn_commented_rows(label: str, comments: list[tuple[int, list[str]]], header_line: int,
                         n_fields: int) -> None:
    """Warn when # lines after the header have the header's field count: data, or comments?"""
    skipped = [line for line, row in comments if line > header_line and len(row) == n_fields]
    if skipped:
        warnings.warn(
            f"{label}: {len(skipped)} line(s) starting with '#' after the header were skipped as "
            f"comments (first: line {skipped[0]}); if they are samples of a demo whose id starts "
            "with '#', rename that id.", UserWarning, stacklevel=5)


def _csv_rows(fh: Any, comments: list[tuple[int, list[str]]]) -> Any:
    """(line number, cells) of every non-blank row; # rows go to ``comments`` instead."""
    reader = csv.reader(fh)
    for row in reader:
        if not row:
            continue
        head = row[0].lstrip()
        if not head and all(not cell.strip() for cell in row):
            continue
        if head.startswith("#"):
            comments.append((reader.line_num, row))
            continue
        yield reader.line_num, row


def _csv_demo_rows(raw: RawData, time_column: str | None) -> list[np.ndarray]:
    """Row indices of every demo, in order of first appearance, sorted by time if given.

    One pass over the ids (a dict of lists), so the grouping is linear in the number of rows.
    """
    ids = raw.fields[_csv_name(raw, DEMO_COLUMN)]
    groups: dict[str, list[int]] = {}
    for r, demo_id in enumerate(ids):
        groups.setdefault(demo_id, []).append(r)
    out = []
    for demo_id, members in groups.items():
        if len(members) < MIN_SAMPLES:
            raise DataError(
                f"{raw.source}: demo {demo_id!r} has {len(members)} row(s); each demonstration "
                f"needs at least {MIN_SAMPLES}. Remove it or record a longer demonstration."
            )
        idx = np.asarray(members)
        if time_column is not None:
            idx = idx[np.argsort(raw.fields[time_column][idx], kind="stable")]
        out.append(idx)
    return out


def _csv_name(raw: RawData, lower_name: str) -> str | None:
    """The header's spelling of a column, found case-insensitively."""
    return next((h for h in raw.fields if h.lower() == lower_name), None)


def _csv_require_demo(raw: RawData) -> None:
    if _csv_name(raw, DEMO_COLUMN) is None:
        raise DataError(
            f"{raw.source}: no 'demo' column in the header {list(raw.fields)}; add a column "
            "named 'demo' holding the demonstration id of each row (a constant such as 0 for a "
            "single demonstration)."
        )


def _csv_time(raw: RawData) -> str | None:
    times = [h for h in raw.fields if h.lower() in TIME_COLUMNS]
    if len(times) > 1:
        raise DataError(f"{raw.source}: several time columns {times}; keep one of them.")
    return times[0] if times else None


def _stack(raw: RawData, columns: list[str], rows: np.ndarray) -> np.ndarray:
    return np.column_stack([raw.fields[c][rows] for c in columns])


# -- position schema ---------------------------------------------------------------------------
def _position_csv(raw: RawData) -> _RawDemos:
    _csv_require_demo(raw)
    time = _csv_time(raw)
    header = list(raw.fields)
    rest = [h for h in header if h.lower() not in (*TEXT_COLUMNS, *TIME_COLUMNS)]
    by_lower = {h.lower(): h for h in rest}
    vel_of = {}
    for p in rest:
        found = [by_lower[n] for n in (pat.format(p.lower()) for pat in VELOCITY_COLUMN_PATTERNS)
                 if n in by_lower]
        if len(found) > 1:
            raise DataError(
                f"{raw.source}: position column {p!r} has several velocity columns {found}; "
                "keep one."
            )
        if found:
            vel_of[p] = found[0]
    positions = [h for h in rest if h not in vel_of.values()]
    if not positions:
        raise DataError(
            f"{raw.source}: no position columns in the header {header}; besides 'demo' (and "
            "'t') the file needs one column per coordinate, e.g. x,y."
        )
    if vel_of and any(p not in vel_of for p in positions):
        missing = [p for p in positions if p not in vel_of]
        raise DataError(
            f"{raw.source}: velocity columns {list(vel_of.values())} were found but none for "
            f"position column(s) {missing}; add them (named d<col>, v<col>, <col>dot or "
            "<col>_dot) or drop all velocity columns to compute velocities by finite differences."
        )
    groups = _csv_demo_rows(raw, time)
    velocities = [vel_of[p] for p in positions] if vel_of else None
    return _RawDemos(
        "csv", [_stack(raw, positions, g) for g in groups],
        [_stack(raw, velocities, g) for g in groups] if velocities else None,
        [raw.fields[time][g] for g in groups] if time is not None else None)


def _position_npy(raw: RawData) -> _RawDemos:
    arr = raw.fields["array"]
    if arr.ndim not in (2, 3):
        raise DataError(
            f"{raw.source}: expected an array of shape (M, T, d) or (T, d); got shape "
            f"{arr.shape}. Reshape it, e.g. one demo as (n_samples, n_dims)."
        )
    return _RawDemos("npy", arr)


def _position_npz(raw: RawData) -> _RawDemos:
    arrays = dict(raw.fields)
    extra = {}
    if "dt" in arrays:
        extra["dt"] = _scalar(raw.source, arrays.pop("dt"), "'dt'")
    if "attractor" in arrays:
        extra["attractor"] = arrays.pop("attractor")
    if "positions" in arrays:
        return _npz_stacked(raw.source, arrays, extra)
    return _npz_per_demo(raw.source, arrays, extra)


def _npz_stacked(label: str, arrays: dict[str, np.ndarray], extra: dict[str, Any]) -> _RawDemos:
    if "times" in arrays and "t" in arrays:
        raise DataError(f"{label}: both 'times' and 't' are present; keep one of them.")
    unknown = sorted(set(arrays) - {"positions", "velocities", "times", "t"})
    if unknown:
        raise _unknown_keys(label, unknown)
    positions, times = arrays["positions"], arrays.get("times", arrays.get("t"))
    if times is not None and times.ndim == 1 and positions.ndim == 3:
        times = np.tile(times, (len(positions), 1))  # one time vector shared by all demos
    return _RawDemos("npz", positions, arrays.get("velocities"), times, **extra)


def _npz_per_demo(label: str, arrays: dict[str, np.ndarray], extra: dict[str, Any]) -> _RawDemos:
    groups: dict[str, dict[int, np.ndarray]] = {}
    for key, arr in arrays.items():
        match = _PER_DEMO_KEY.match(key)
        if match is None:
            raise _unknown_keys(label, [key])
        groups.setdefault(match.group(1), {})[int(match.group(2))] = arr
    if "demo" in groups and "pos" in groups:
        raise DataError(f"{label}: both demo_<i> and pos_<i> keys are present; use one prefix.")
    pos = groups.get("demo", groups.get("pos"))
    if pos is None:
        raise DataError(
            f"{label}: no 'positions' array and no demo_<i> / pos_<i> arrays (keys: "
            f"{sorted(arrays)}); save positions=(M, T, d) or demo_0=(T_0, d), demo_1=..."
        )
    index = sorted(pos)
    lists = {}
    for prefix in ("vel", "t"):
        if prefix in groups:
            if sorted(groups[prefix]) != index:
                raise DataError(
                    f"{label}: {prefix}_<i> keys {sorted(groups[prefix])} do not match the demo "
                    f"indices {index}; give one per demonstration or none."
                )
            lists[prefix] = [groups[prefix][i] for i in index]
    return _RawDemos("npz", [pos[i] for i in index], lists.get("vel"), lists.get("t"), **extra)


def _unknown_keys(label: str, keys: list[str]) -> DataError:
    return DataError(
        f"{label}: unrecognised key(s) {keys}; accepted are 'positions', 'velocities', 'times' "
        "or 't', 'attractor', 'dt', or per-demo demo_<i> / pos_<i>, vel_<i>, t_<i>."
    )


def _position_mat(raw: RawData) -> _RawDemos:
    variables, label = raw.fields, raw.source
    dt = _scalar(label, variables["dt"], "variable 'dt'") if "dt" in variables else None
    if "demos" in variables:
        return _mat_lasa(label, variables["demos"], dt)
    if "data" in variables:
        att = variables.get("att")
        att = _numeric(label, att, "variable 'att'").ravel() if att is not None else None
        return _mat_physgmm(label, variables["data"], dt, att)
    raise DataError(
        f"{label}: neither a 'demos' cell/struct array (LASA layout) nor a 'data' cell array "
        f"(phys-gmm / ds-opt layout) was found; variables are {sorted(variables)}."
    )


def _cells(value: Any) -> list[Any]:
    """Flatten nested MATLAB cell/struct arrays (column-major, as MATLAB indexes them)."""
    if isinstance(value, np.ndarray) and value.dtype == object:
        return [leaf for item in value.ravel(order="F") for leaf in _cells(item)]
    return [value]


def _mat_lasa(label: str, demos: Any, dt: float | None) -> _RawDemos:
    items = _cells(demos)
    if not items:
        raise DataError(f"{label}: 'demos' is empty; it needs at least one demonstration.")
    positions, velocities, times = [], [], []
    for m, item in enumerate(items):
        if not isinstance(item, mat_struct) or "pos" not in item._fieldnames:
            raise DataError(
                f"{label}: demos{{{m + 1}}} is not a struct with a field 'pos' (d x T); the LASA "
                "layout needs fields pos, and optionally vel and t."
            )
        positions.append(_numeric(label, item.pos, f"demos{{{m + 1}}}.pos").T)
        if "vel" in item._fieldnames:
            velocities.append(_numeric(label, item.vel, f"demos{{{m + 1}}}.vel").T)
        if "t" in item._fieldnames:
            times.append(_numeric(label, item.t, f"demos{{{m + 1}}}.t").ravel())
    for name, got in (("vel", velocities), ("t", times)):
        if got and len(got) != len(positions):
            raise DataError(
                f"{label}: only {len(got)} of {len(positions)} demos have the field {name!r}; "
                "give it to every demo or to none."
            )
    return _RawDemos("lasa-mat", positions, velocities or None, times or None, dt,
                     np.zeros(positions[0].shape[1]))


def _mat_physgmm(label: str, data: Any, dt: float | None, att: np.ndarray | None) -> _RawDemos:
    items = _cells(data)
    positions, velocities = [], []
    for m, item in enumerate(items):
        block = _numeric(label, item, f"data{{{m + 1}}}")
        if block.ndim != 2 or block.shape[0] % 2:
            raise DataError(
                f"{label}: data{{{m + 1}}} has shape {block.shape}; the phys-gmm layout stores "
                "each demo as a (2d, T) matrix, positions in the first d rows and velocities in "
                "the last d rows, so the row count must be even."
            )
        d = block.shape[0] // 2
        positions.append(block[:d].T)
        velocities.append(block[d:].T)
    if not positions:
        raise DataError(f"{label}: 'data' is empty; it needs at least one demonstration.")
    return _RawDemos("physgmm-mat", positions, velocities, None, dt, att)


_POSITION_SCHEMA = {"csv": _position_csv, "npy": _position_npy, "npz": _position_npz,
                    "mat": _position_mat}


# -- pose schema -------------------------------------------------------------------------------
def _pose_demos(raw: RawData, stem: str, *, dt: float | None, attractor: Any,
                velocity_method: str) -> PoseDemonstrations:
    found = _POSE_SCHEMA[raw.format](raw)
    poses = found.pop("poses")
    step = dt if dt is not None else found.pop("dt", None)
    goal = attractor if attractor is not None else found.pop("attractor", None)
    try:
        return PoseDemonstrations.from_arrays(
            [p[:, :3] for p in poses], [p[:, 3:] for p in poses], found.get("linear"),
            found.get("angular"), found.get("times"), dt=step, attractor=goal,
            velocity_method=velocity_method, name=stem)
    except DataError as exc:
        raise DataError(f"{raw.source}: {exc}") from None


def _pose_arrays(label: str, arr: np.ndarray, what: str) -> list[np.ndarray]:
    if arr.ndim not in (2, 3) or arr.shape[-1] != 7:
        raise DataError(
            f"{label}: {what} must have shape (M, T, 7) or (T, 7) with columns "
            f"{', '.join(POSE_COLUMNS)}; got {arr.shape}."
        )
    return list(arr) if arr.ndim == 3 else [arr]


def _pose_npy(raw: RawData) -> dict[str, Any]:
    return {"poses": _pose_arrays(raw.source, raw.fields["array"], "the array")}


def _pose_npz(raw: RawData) -> dict[str, Any]:
    arrays, label = dict(raw.fields), raw.source
    out: dict[str, Any] = {}
    if "dt" in arrays:
        out["dt"] = _scalar(label, arrays.pop("dt"), "'dt'")
    if "attractor" in arrays and "target" in arrays:
        raise DataError(f"{label}: both 'attractor' and 'target' are present; keep one of them.")
    for key in ("attractor", "target"):
        if key in arrays:
            out["attractor"] = arrays.pop(key)
    if "poses" in arrays:
        out["poses"] = _pose_arrays(label, arrays.pop("poses"), "poses")
        if "times" in arrays and "t" in arrays:
            raise DataError(f"{label}: both 'times' and 't' are present; keep one of them.")
        times = arrays.pop("times", arrays.pop("t", None))
        if times is not None:
            out["times"] = list(times) if times.ndim == 2 else [times] * len(out["poses"])
    else:
        per = {k: _PER_POSE_KEY.match(k) for k in arrays}
        idx = sorted(int(m.group(2)) for m in per.values() if m and m.group(1) == "pose")
        if not idx:
            raise DataError(f"{label}: no 'poses' array and no 'pose_0', 'pose_1', ... arrays; "
                            f"found keys {sorted(arrays)}.")
        out["poses"] = [_pose_arrays(label, arrays.pop(f"pose_{i}"), f"pose_{i}")[0]
                        for i in idx]
        given = [i for i in idx if f"t_{i}" in arrays]
        if given and len(given) != len(idx):
            raise DataError(f"{label}: give t_<i> for every pose_<i> or for none.")
        if given:
            out["times"] = [arrays.pop(f"t_{i}") for i in idx]
    if arrays:
        raise DataError(f"{label}: unknown key(s) {sorted(arrays)}; accepted are poses, times "
                        "(or t), pose_<i>, t_<i>, attractor and dt.")
    return out


def _pose_csv(raw: RawData) -> dict[str, Any]:
    _csv_require_demo(raw)
    name_of = {h.lower(): h for h in raw.fields}
    missing = [c for c in POSE_COLUMNS if c not in name_of]
    if missing:
        raise DataError(f"{raw.source}: missing pose column(s) {missing}; a pose file needs "
                        f"{', '.join(POSE_COLUMNS)} (quaternions w, x, y, z).")
    time = _csv_time(raw)
    used = {*TEXT_COLUMNS, *POSE_COLUMNS, *TIME_COLUMNS}
    velocity: dict[str, list[str] | None] = {}
    for group, aliases in (("linear", _LINEAR_ALIASES), ("angular", _ANGULAR_ALIASES)):
        found = [next((a for a in names if a in name_of), None) for names in aliases.values()]
        present = [a for a in found if a is not None]
        if present and len(present) != 3:
            raise DataError(f"{raw.source}: {group} velocity columns must be given for x, y and "
                            f"z or not at all; found only {present}.")
        velocity[group] = [name_of[a] for a in present] or None
        used.update(present)
    unknown = [h for h in raw.fields if h.lower() not in used]
    if unknown:
        raise DataError(f"{raw.source}: unknown column(s) {unknown}; see stableds.data.loaders "
                        "for the accepted pose columns.")
    groups = _csv_demo_rows(raw, time)
    pose_names = [name_of[c] for c in POSE_COLUMNS]
    out: dict[str, Any] = {"poses": [_stack(raw, pose_names, g) for g in groups]}
    if time is not None:
        out["times"] = [raw.fields[time][g] for g in groups]
    for group, names in velocity.items():
        if names:
            out[group] = [_stack(raw, names, g) for g in groups]
    return out


_POSE_SCHEMA = {"csv": _pose_csv, "npy": _pose_npy, "npz": _pose_npz}


# -- NumPy readers -----------------------------------------------------------------------------
def _magic(src: _Source, signatures: tuple[bytes, ...], kind: str) -> None:
    if not any(src.data.startswith(s) for s in signatures):
        raise _unreadable(src.label, kind, "the file does not start with the format's signature")


def _object_array_error(label: str, what: str) -> DataError:
    return DataError(
        f"{label}: {what} is a NumPy object array (e.g. demonstrations of different lengths), "
        "which is only readable with pickle and is refused for safety. Save one array per "
        "demonstration in an .npz file instead: np.savez(path, demo_0=a0, demo_1=a1, ...)."
    )


def check_npy_header(data: bytes | Any, *, label: str = "<bytes>",
                     limits: Limits | None = None, size: int | None = None
                     ) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype from a ``.npy`` header, refused before any data is read if the shape
    holds more than ``limits.max_elements`` numbers, or more bytes than the file holds.

    Parameters
    ----------
    data : bytes or binary file object
        The ``.npy`` content, or a file positioned at its start (only the header is read; a
        file object must have ``tell``).
    size : int, optional
        Bytes of the whole ``.npy`` (default: ``len(data)`` for bytes; unchecked for a file
        object without it).

    Raises
    ------
    DataError
        Not a ``.npy`` header, or one that declares more data than the file holds (NumPy
        would allocate the declared array before finding it short).
    LimitError
        The header claims more than ``limits.max_elements`` elements.
    """
    fh = BytesIO(data) if isinstance(data, (bytes, bytearray, memoryview)) else data
    try:
        version = np.lib.format.read_magic(fh)
        reader = {(1, 0): np.lib.format.read_array_header_1_0,
                  (2, 0): np.lib.format.read_array_header_2_0}.get(version)
        if reader is None:
            header = np.lib.format._read_array_header(fh, version)  # 3.0: utf-8 names
        else:
            header = reader(fh)
        shape, _, dtype = header
    except (ValueError, OSError, EOFError, SyntaxError, TypeError) as exc:
        raise _unreadable(label, "a NumPy .npy file", exc) from None
    cap = current_limits(limits).max_elements
    n = math.prod(int(k) for k in shape)
    if n > cap:
        raise limit_error(label, f"the array shape {tuple(shape)} (elements)", n,
                          "max_elements", cap)
    if size is None and fh is not data:
        size = len(data)
    if size is not None and not dtype.hasobject and n * dtype.itemsize > size - fh.tell():
        raise _unreadable(label, "a NumPy .npy file",
                          f"the header declares {n * dtype.itemsize:,} bytes of data (shape "
                          f"{tuple(shape)}, {dtype}) but only {size - fh.tell():,} follow")
    return tuple(shape), dtype


def check_archive(data: bytes, *, label: str = "<bytes>", limits: Limits | None = None
                  ) -> zipfile.ZipFile:
    """Open a zip (``.npz``) archive after checking its directory: at most
    ``limits.max_archive_members`` members, whose uncompressed sizes sum to at most
    ``limits.max_inflated_bytes``. Nothing is inflated.

    Returns
    -------
    zipfile.ZipFile
        The open archive (members are read with :func:`read_npz_member`).

    Raises
    ------
    DataError
        Not a zip archive.
    LimitError
        More members than ``limits.max_archive_members``, or members that inflate to more
        than ``limits.max_inflated_bytes``.
    """
    lim = current_limits(limits)
    try:
        archive = zipfile.ZipFile(BytesIO(data))
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise _unreadable(label, "a NumPy .npz archive", exc) from None
    n_members = len(archive.infolist())
    if n_members > lim.max_archive_members:
        archive.close()
        raise limit_error(label, "the number of archive members", n_members,
                          "max_archive_members", lim.max_archive_members)
    inflated = sum(info.file_size for info in archive.infolist())
    if inflated > lim.max_inflated_bytes:
        archive.close()
        raise limit_error(label, f"the archive's inflated size ({len(archive.infolist())} "
                          f"member(s), {len(data):,} bytes compressed)", inflated,
                          "max_inflated_bytes", lim.max_inflated_bytes, "bytes")
    return archive


class _BoundedReader:
    """A member of a zip archive read through a byte budget (its directory size), so that a
    member whose stream inflates beyond what the directory claims is stopped."""

    def __init__(self, fh: Any, budget: int, label: str) -> None:
        self._fh, self._left, self._label, self._read = fh, budget, label, 0

    def tell(self) -> int:
        return self._read

    def read(self, n: int = -1) -> bytes:
        want = self._left + 1 if n is None or n < 0 else min(n, self._left + 1)
        chunk = self._fh.read(want)
        self._left -= len(chunk)
        self._read += len(chunk)
        if self._left < 0:
            raise DataError(f"{self._label} inflates to more than its zip directory says; the "
                            "archive is corrupt or hostile and is refused.")
        return chunk

    def readinto(self, buffer: Any) -> int:
        chunk = self.read(len(memoryview(buffer).cast("B")))
        memoryview(buffer).cast("B")[:len(chunk)] = chunk
        return len(chunk)


def read_npz_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, *, label: str,
                    limits: Limits | None = None) -> np.ndarray:
    """One ``.npy`` member of an archive opened by :func:`check_archive`: its header checked
    by :func:`check_npy_header` before the data is read, the data read within the directory's
    size, no pickle.

    Raises
    ------
    DataError, LimitError
    """
    what = f"{label}: member {info.filename!r}"
    with archive.open(info) as raw:
        fh = _BoundedReader(raw, info.file_size, what)
        shape, dtype = check_npy_header(fh, label=what, limits=limits, size=info.file_size)
        if dtype.hasobject:
            raise _object_array_error(label, f"key {info.filename.removesuffix('.npy')!r}")
        with archive.open(info) as again:
            return np.lib.format.read_array(_BoundedReader(again, info.file_size, what),
                                            allow_pickle=False)


def _read_npy(src: _Source) -> RawData:
    kind = "a NumPy .npy file"
    _magic(src, _NPY_MAGIC, kind)
    check_npy_header(src.data, label=src.label, limits=src.limits)
    try:
        arr = np.load(BytesIO(src.data), allow_pickle=False)
    except ValueError as exc:
        if "Object arrays" in str(exc):
            raise _object_array_error(src.label, "the array") from None
        raise _unreadable(src.label, kind, exc) from None
    except (OSError, EOFError) as exc:
        raise _unreadable(src.label, kind, exc) from None
    return RawData(src.label, "npy", {"array": _numeric(src.label, arr, "the array")})


def _read_npz(src: _Source) -> RawData:
    kind = "a NumPy .npz archive"
    _magic(src, _ZIP_MAGIC, kind)
    arrays = {}
    with check_archive(src.data, label=src.label, limits=src.limits) as archive:
        for info in archive.infolist():
            key = info.filename.removesuffix(".npy")
            try:
                arr = read_npz_member(archive, info, label=src.label, limits=src.limits)
            except ValueError as exc:
                if isinstance(exc, DataError):
                    raise
                if "Object arrays" in str(exc):
                    raise _object_array_error(src.label, f"key {key!r}") from None
                raise _unreadable(src.label, kind, exc) from None
            except (OSError, EOFError, zipfile.BadZipFile, zlib.error,
                    NotImplementedError) as exc:
                raise _unreadable(src.label, kind, exc) from None
            arrays[key] = _numeric(src.label, arr, f"key {key!r}")
    if not arrays:
        raise DataError(f"{src.label}: the archive holds no arrays; save at least one array.")
    return RawData(src.label, "npz", arrays)


# -- MATLAB reader -----------------------------------------------------------------------------
_MI_COMPRESSED = 15  # MATLAB v5 data element type of a zlib-compressed variable


def _inflated_size(body: bytes, budget: int) -> int:
    """Bytes a zlib stream inflates to, counted in 4 MiB pieces and stopped past ``budget``
    (nothing is kept)."""
    inflater, total, rest = zlib.decompressobj(), 0, body
    try:
        while rest and total <= budget and not inflater.eof:
            total += len(inflater.decompress(rest, 1 << 22))
            rest = inflater.unconsumed_tail
    except zlib.error:
        pass  # a corrupt stream: loadmat reports it
    return total


def _check_mat(src: _Source) -> None:
    """Refuse a MATLAB v5 file whose variables inflate beyond ``max_inflated_bytes``: the
    top-level data elements are walked and compressed ones inflated into a counter only."""
    data, cap = src.data, src.limits.max_inflated_bytes
    order = {b"IM": "<", b"MI": ">"}.get(data[126:128]) if len(data) >= 128 else None
    if order is None:
        return  # not v5 (v4 has no compression): loadmat decides
    pos, inflated = 128, 0
    while pos + 8 <= len(data):
        mtype, nbytes = struct.unpack(order + "II", data[pos:pos + 8])
        if mtype >> 16:  # a small element: type and size in 4 bytes, data in the other 4
            pos += 8
            continue
        if mtype == _MI_COMPRESSED:
            inflated += _inflated_size(data[pos + 8:pos + 8 + nbytes], cap - inflated)
            pos += 8 + nbytes
        else:
            inflated += nbytes
            pos += 8 + nbytes + (-nbytes) % 8
        if inflated > cap:
            raise limit_error(src.label, "the inflated size of the variables (counted until "
                              "past the limit)", inflated,
                              "max_inflated_bytes", cap, "bytes")


def _read_mat(src: _Source) -> RawData:
    _check_mat(src)
    try:
        mat = loadmat(BytesIO(src.data), squeeze_me=False, struct_as_record=False)
    except NotImplementedError as exc:
        raise DataError(
            f"{src.label}: MATLAB v7.3 (HDF5) files are not supported ({exc}); re-save it in "
            "MATLAB with save(name, ..., '-v7')."
        ) from None
    except (ValueError, TypeError, OSError, EOFError, IndexError, MatReadError) as exc:
        raise _unreadable(src.label, "a MATLAB .mat file", exc) from None
    return RawData(src.label, "mat", {k: v for k, v in mat.items() if not k.startswith("__")})


_READERS = {"csv": _read_csv, "npy": _read_npy, "npz": _read_npz, "mat": _read_mat}


# -- ROS bags ----------------------------------------------------------------------------------
def _is_bag_source(source: Any, format: str | None) -> bool:
    """A ROS bag, a folder holding bags, or a list of paths (``format="rosbag"`` forces it)."""
    if format is not None and str(format).lower().lstrip(".") == _BAG_FORMAT:
        return True
    if isinstance(source, (list, tuple)):
        return all(isinstance(p, (str, os.PathLike)) for p in source)
    if not isinstance(source, (str, os.PathLike)):
        return False
    path = Path(source).expanduser()
    return is_rosbag(path) or (path.is_dir() and any(is_rosbag(p) for p in path.iterdir()))


def _read_bags(source: Any, name: str | None, topic: str | None,
               child_frame: str | None) -> RawData:
    bags = rosbag_paths(source)
    parts = [read_rosbag(bag, topic, child_frame=child_frame) for bag in bags]
    first = parts[0]
    label = name if name is not None else (str(source) if not isinstance(source, (list, tuple))
                                           else ", ".join(map(str, bags)))
    for bag, part in zip(bags[1:], parts[1:], strict=True):
        if (part["msgtype"], part["position"].shape[1]) != (first["msgtype"],
                                                             first["position"].shape[1]):
            raise DataError(f"{bag}: topic {part['topic']} holds {part['msgtype']} of dimension "
                            f"{part['position'].shape[1]}, {bags[0]} {first['msgtype']} of "
                            f"dimension {first['position'].shape[1]}; give bags of one "
                            "recording setup.")
        if part.get("joint_names") != first.get("joint_names"):
            raise DataError(f"{bag}: joints {list(part['joint_names'])} differ from "
                            f"{bags[0]}'s {list(first['joint_names'])}.")
    header = all(np.all(p["header_time"] > 0) for p in parts)
    fields: dict[str, Any] = {"bag": [], "t": [], "position": []}
    if "orientation" in first:
        fields["orientation"] = []
    for i, part in enumerate(parts):
        stamps = part["header_time"] if header else part["bag_time"]
        order = np.argsort(stamps, kind="stable")
        fields["bag"].append(np.full(len(order), i))
        fields["t"].append((stamps[order] - stamps[order[0]]) / 1e9)
        for key in ("position", "orientation"):
            if key in fields:
                fields[key].append(part[key][order])
    fields = {k: np.concatenate(v) for k, v in fields.items()}
    fields.update(bags=tuple(map(str, bags)), topic=first["topic"], msgtype=first["msgtype"],
                  time_source="header" if header else "bag")
    if "joint_names" in first:
        fields["joint_names"] = first["joint_names"]
    return RawData(label, _BAG_FORMAT, fields)


def _bag_pieces(raw: RawData, gap: float | str | None) -> list[np.ndarray]:
    """Row indices of each demonstration: one per bag, split at pauses longer than ``gap``."""
    if (not is_auto(gap, "gap", otherwise="a positive number of seconds or None")
            and gap is not None and (isinstance(gap, bool) or not isinstance(gap, (int, float))
                                     or not np.isfinite(gap) or gap <= 0)):
        raise ValueError(f"gap must be 'auto', a positive number of seconds or None; got "
                         f"{gap!r}.")
    bag, t = raw.fields["bag"], raw.fields["t"]
    pieces: list[np.ndarray] = []
    dropped = []
    for i in range(len(raw.fields["bags"])):
        rows = np.flatnonzero(bag == i)
        steps = np.diff(t[rows])
        if gap is None or len(steps) == 0:
            cuts = np.array([], dtype=int)
        else:
            limit = BAG_GAP_FACTOR * float(np.median(steps)) if gap == "auto" else float(gap)
            cuts = np.flatnonzero(steps > limit) + 1
        for piece in np.split(rows, cuts):
            if len(piece) < MIN_SAMPLES and len(cuts):
                dropped.append((raw.fields["bags"][i], float(t[piece[0]]), len(piece)))
            else:
                pieces.append(piece)
    if dropped:
        what = ", ".join(f"{b} at {s:.3g} s ({n})" for b, s, n in dropped[:5])
        warnings.warn(f"{raw.source}: dropped {len(dropped)} piece(s) of fewer than {MIN_SAMPLES} "
                      f"samples between pauses: {what}.", UserWarning, stacklevel=4)
    if not pieces:
        raise DataError(f"{raw.source}: every piece between pauses has fewer than {MIN_SAMPLES} "
                        "samples; pass gap=None to keep each bag as one demonstration.")
    return pieces


def _bag_demos(source: Any, *, kind: str, dt: float | None, attractor: Any,
               velocity_method: str, name: str | None, topic: str | None,
               child_frame: str | None, gap: float | str | None) -> Any:
    raw = _read_bags(source, name, topic, child_frame)
    f = raw.fields
    pieces = _bag_pieces(raw, gap)
    times = [f["t"][p] - f["t"][p[0]] for p in pieces]
    stem = Path(raw.fields["bags"][0]).stem if name is None else Path(name).stem
    stem = stem or "demos"
    meta = {"source": raw.source, "layout": _BAG_FORMAT, "topic": f["topic"],
            "msgtype": f["msgtype"], "time_source": f["time_source"]}
    if "joint_names" in f:
        meta["joint_names"] = list(f["joint_names"])
    try:
        if kind == "pose":
            if "orientation" not in f:
                raise DataError(f"topic {f['topic']} holds {f['msgtype']} (joint positions), "
                                "not poses; read it with kind='position'.")
            return PoseDemonstrations.from_arrays(
                [f["position"][p] for p in pieces], [f["orientation"][p] for p in pieces],
                times=times, dt=dt, attractor=attractor, velocity_method=velocity_method,
                name=stem)
        demos = Demonstrations.from_arrays(
            [f["position"][p] for p in pieces], None, times, dt=dt, attractor=attractor,
            velocity_method=velocity_method, name=stem)
    except DataError as exc:
        raise DataError(f"{raw.source}: {exc}") from None
    return replace(demos, metadata=meta)
