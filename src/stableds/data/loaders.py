"""Read demonstrations from files: CSV, NumPy ``.npy`` / ``.npz`` and MATLAB ``.mat``.

Accepted layouts
----------------
``.csv`` (long form, one row per sample)
    A header row, then numbers. Columns:

    * ``demo`` (required): the demonstration id of the row (any text or number). Demos are
      numbered in order of first appearance; their rows need not be contiguous.
    * ``t`` or ``time`` (optional): time stamps. Rows of each demo are sorted by them.
      Without a time column the rows keep their file order and ``dt`` spaces them.
    * velocity columns (optional): for a position column ``x`` the velocity column is one of
      ``dx``, ``vx``, ``xdot`` or ``x_dot`` (case-insensitive). Give one for every position
      column or none; missing velocities are computed by finite differences.
    * every other column is a position coordinate, in header order.

    Blank lines and lines starting with ``#`` are skipped.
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

Keyword arguments of :func:`load_demos` take precedence over values stored in the file; ``dt``
is only used where the file has no time stamps.
"""

from __future__ import annotations

import csv
import os
import re
import warnings
import zipfile
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.io import loadmat
from scipy.io.matlab import MatReadError, mat_struct

from .._validation import check_option
from ..demos import MIN_SAMPLES, VELOCITY_METHODS, Demonstrations
from ..exceptions import DataError

__all__ = ["load_demos", "SUPPORTED_EXTENSIONS", "VELOCITY_COLUMN_PATTERNS"]

SUPPORTED_EXTENSIONS = (".csv", ".npy", ".npz", ".mat")
VELOCITY_COLUMN_PATTERNS = ("d{}", "v{}", "{}dot", "{}_dot")
TIME_COLUMNS = ("t", "time")
DEMO_COLUMN = "demo"
_NPY_MAGIC = (b"\x93NUMPY",)
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip with members, an empty zip
_PER_DEMO_KEY = re.compile(r"^(demo|pos|vel|t)_(\d+)$")


@dataclass(frozen=True)
class _RawDemos:
    """What a reader found in a file, before validation by :class:`Demonstrations`."""

    layout: str
    positions: list[np.ndarray] | np.ndarray
    velocities: list[np.ndarray] | np.ndarray | None = None
    times: list[np.ndarray] | np.ndarray | None = None
    dt: float | None = None
    attractor: np.ndarray | None = None


def load_demos(path: str | os.PathLike[str], *, dt: float | None = None, attractor: Any = None,
               velocity_method: str = "forward", kind: str = "position") -> Any:
    """Read demonstrations from a ``.csv``, ``.npy``, ``.npz`` or ``.mat`` file.

    The accepted layouts are described in the module docstring.

    Parameters
    ----------
    path : str or path-like
        The file; its extension selects the reader.
    dt : float, optional
        Sampling period in seconds, used when the file has no time stamps (default: the file's
        ``dt`` if it has one, else 1.0).
    attractor : array-like (d,), optional
        Target of the motion; overrides the file's. Default: the origin for LASA ``.mat`` files,
        the file's ``attractor`` / ``att`` entry if present, else the mean of the last points.
    velocity_method : {"forward", "central"}
        Finite-difference scheme for files without velocities.
    kind : {"position", "pose"}
        ``"pose"`` reads position + orientation demonstrations (columns ``qw,qx,qy,qz`` beside
        ``x,y,z``, or ``(M, T, 7)`` arrays) with :func:`stableds.data.pose.load_pose_demos`
        and returns :class:`~stableds.pose.PoseDemonstrations`; ``attractor`` is then the
        target pose ``(7,)``. Without it, 7-column arrays stay 7-D positions (e.g. joints).

    Returns
    -------
    Demonstrations or PoseDemonstrations
        Named after the file stem; ``metadata`` holds ``source`` (the path) and ``layout``.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    DataError
        Unknown extension, unreadable, corrupt or empty file, a layout that is not recognised,
        NaN/inf values, demos of different dimension, a demo with fewer than 3 points, a CSV
        without a ``demo`` column or without position columns. The message names the file.
    """
    check_option(velocity_method, "velocity_method", VELOCITY_METHODS)
    if check_option(kind, "kind", ("position", "pose")) == "pose":
        from .pose import load_pose_demos

        return load_pose_demos(path, dt=dt, target=attractor, velocity_method=velocity_method)
    file = _check_file(path)
    raw = _READERS[file.suffix.lower()](file)
    step = dt if dt is not None else raw.dt
    target = attractor if attractor is not None else raw.attractor
    try:
        demos = Demonstrations.from_arrays(raw.positions, raw.velocities, raw.times, dt=step,
                                           attractor=target, velocity_method=velocity_method,
                                           name=file.stem)
    except DataError as exc:
        raise DataError(f"{file}: {exc}") from None
    return replace(demos, metadata={"source": str(file), "layout": raw.layout})


# -- file checks -------------------------------------------------------------------------------
def _check_file(path: Any) -> Path:
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike; got {type(path).__name__}.")
    file = Path(path).expanduser()
    if not file.exists():
        where = "" if file.is_absolute() else f" (relative paths start at {Path.cwd()})"
        raise FileNotFoundError(f"{file}: no such file. Check the path{where}.")
    if file.is_dir():
        raise DataError(f"{file}: is a folder, not a file; pass the path of one data file.")
    if file.suffix.lower() not in SUPPORTED_EXTENSIONS:
        raise DataError(
            f"{file}: unknown extension {file.suffix!r}; supported are "
            f"{', '.join(SUPPORTED_EXTENSIONS)}. Convert the file or rename it if it is one of "
            "these formats."
        )
    if file.stat().st_size == 0:
        raise DataError(f"{file}: the file is empty (0 bytes); write the demonstrations to it.")
    return file


def _unreadable(file: Path, kind: str, exc: BaseException | str) -> DataError:
    return DataError(
        f"{file}: cannot be read as {kind} ({exc}). The file may be corrupt or in another "
        "format; re-export it."
    )


def _numeric(file: Path, value: Any, what: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.number) or arr.dtype.kind == "c":
        raise DataError(
            f"{file}: {what} has dtype {arr.dtype}; expected numbers. Store it as a float array."
        )
    return arr.astype(float)


def _scalar(file: Path, value: Any, what: str) -> float:
    arr = _numeric(file, value, what)
    if arr.size != 1:
        raise DataError(f"{file}: {what} must be a single number; got shape {arr.shape}.")
    return float(arr.ravel()[0])


# -- CSV ---------------------------------------------------------------------------------------
def _read_csv(file: Path) -> _RawDemos:
    try:
        with open(file, newline="", encoding="utf-8-sig") as fh:
            comments: list[tuple[int, list[str]]] = []
            rows = list(_csv_rows(fh, comments))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise _unreadable(file, "UTF-8 CSV text", exc) from None
    if not rows:
        raise DataError(f"{file}: the file has no header and no data (only blank or # lines).")
    header = [h.strip() for h in rows[0][1]]
    if all(_is_number(h) for h in header):
        raise DataError(
            f"{file}: line {rows[0][0]} ({','.join(header)}) is numbers, not a header; the "
            "first line that is not blank or a # comment must name the columns (demo, t, x, ...)."
        )
    _warn_commented_rows(file, comments, rows[0][0], len(header))
    columns = _csv_columns(file, header)
    if len(rows) == 1:
        raise DataError(f"{file}: the file has a header but no data rows; add the samples.")
    values = _csv_values(file, header, rows[1:])
    ids = [row[header.index(columns["demo"])].strip() for _, row in rows[1:]]
    return _csv_group(file, header, columns, values, ids)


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


def _warn_commented_rows(file: Path, comments: list[tuple[int, list[str]]], header_line: int,
                         n_fields: int) -> None:
    """Warn when # lines after the header have the header's field count: data, or comments?"""
    skipped = [line for line, row in comments if line > header_line and len(row) == n_fields]
    if skipped:
        warnings.warn(
            f"{file}: {len(skipped)} line(s) starting with '#' after the header were skipped as "
            f"comments (first: line {skipped[0]}); if they are samples of a demo whose id starts "
            "with '#', rename that id.", UserWarning, stacklevel=4)


def _csv_rows(fh: Any, comments: list[tuple[int, list[str]]]) -> Any:
    """(line number, cells) of every non-blank row; # rows go to ``comments`` instead."""
    reader = csv.reader(fh)
    for row in reader:
        if not row or all(not cell.strip() for cell in row):
            continue
        if row[0].lstrip().startswith("#"):
            comments.append((reader.line_num, row))
            continue
        yield reader.line_num, row


def _csv_columns(file: Path, header: list[str]) -> dict[str, Any]:
    lower = [h.lower() for h in header]
    if len(set(lower)) != len(lower):
        dup = sorted({h for h in lower if lower.count(h) > 1})
        raise DataError(f"{file}: duplicate column name(s) {dup}; give every column its own name.")
    if DEMO_COLUMN not in lower:
        raise DataError(
            f"{file}: no 'demo' column in the header {header}; add a column named 'demo' holding "
            "the demonstration id of each row (a constant such as 0 for a single demonstration)."
        )
    times = [h for h in header if h.lower() in TIME_COLUMNS]
    if len(times) > 1:
        raise DataError(f"{file}: several time columns {times}; keep one of them.")
    rest = [h for h in header if h.lower() != DEMO_COLUMN and h.lower() not in TIME_COLUMNS]
    by_lower = {h.lower(): h for h in rest}
    vel_of = {}
    for p in rest:
        found = [by_lower[n] for n in (pat.format(p.lower()) for pat in VELOCITY_COLUMN_PATTERNS)
                 if n in by_lower]
        if len(found) > 1:
            raise DataError(
                f"{file}: position column {p!r} has several velocity columns {found}; keep one."
            )
        if found:
            vel_of[p] = found[0]
    positions = [h for h in rest if h not in vel_of.values()]
    if not positions:
        raise DataError(
            f"{file}: no position columns in the header {header}; besides 'demo' (and 't') the "
            "file needs one column per coordinate, e.g. x,y."
        )
    if vel_of and any(p not in vel_of for p in positions):
        missing = [p for p in positions if p not in vel_of]
        raise DataError(
            f"{file}: velocity columns {list(vel_of.values())} were found but none for position "
            f"column(s) {missing}; add them (named d<col>, v<col>, <col>dot or <col>_dot) or drop "
            "all velocity columns to compute velocities by finite differences."
        )
    return {"demo": header[lower.index(DEMO_COLUMN)], "time": times[0] if times else None,
            "positions": positions, "velocities": [vel_of[p] for p in positions] if vel_of
            else None}


def _csv_values(file: Path, header: list[str], rows: list[tuple[int, list[str]]]) -> np.ndarray:
    demo_idx = [h.lower() for h in header].index(DEMO_COLUMN)
    out = np.empty((len(rows), len(header)))
    out[:, demo_idx] = 0.0
    for r, (line, row) in enumerate(rows):
        if len(row) != len(header):
            raise DataError(
                f"{file}: line {line} has {len(row)} field(s) but the header has {len(header)}; "
                "every row needs one value per column."
            )
        for c, cell in enumerate(row):
            if c == demo_idx:
                continue
            try:
                out[r, c] = _number(cell)
            except ValueError:
                raise DataError(
                    f"{file}: line {line}, column {header[c]!r}: {cell.strip()!r} is not a number."
                ) from None
            if not np.isfinite(out[r, c]):
                raise DataError(
                    f"{file}: line {line}, column {header[c]!r} is {cell.strip()!r}; NaN or "
                    "infinite values are not allowed. Remove or interpolate them."
                )
    return out


def _csv_group(file: Path, header: list[str], columns: dict[str, Any], values: np.ndarray,
               ids: list[str]) -> _RawDemos:
    col = {h: i for i, h in enumerate(header)}
    pos_idx = [col[p] for p in columns["positions"]]
    vel_idx = [col[v] for v in columns["velocities"]] if columns["velocities"] else None
    order = list(dict.fromkeys(ids))
    id_arr = np.array(ids, dtype=object)
    positions, velocities, times = [], [], []
    for demo_id in order:
        block = values[id_arr == demo_id]
        if len(block) < MIN_SAMPLES:
            raise DataError(
                f"{file}: demo {demo_id!r} has {len(block)} row(s); each demonstration needs at "
                f"least {MIN_SAMPLES}. Remove it or record a longer demonstration."
            )
        if columns["time"] is not None:
            block = block[np.argsort(block[:, col[columns["time"]]], kind="stable")]
            times.append(block[:, col[columns["time"]]])
        positions.append(block[:, pos_idx])
        if vel_idx is not None:
            velocities.append(block[:, vel_idx])
    return _RawDemos("csv", positions, velocities if vel_idx is not None else None,
                     times if columns["time"] is not None else None)


# -- NumPy -------------------------------------------------------------------------------------
def _magic(file: Path, signatures: tuple[bytes, ...], kind: str) -> None:
    with open(file, "rb") as fh:
        head = fh.read(max(len(s) for s in signatures))
    if not any(head.startswith(s) for s in signatures):
        raise _unreadable(file, kind, "the file does not start with the format's signature")


def _object_array_error(file: Path, what: str) -> DataError:
    return DataError(
        f"{file}: {what} is a NumPy object array (e.g. demonstrations of different lengths), "
        "which is only readable with pickle and is refused for safety. Save one array per "
        "demonstration in an .npz file instead: np.savez(path, demo_0=a0, demo_1=a1, ...)."
    )


def _read_npy(file: Path) -> _RawDemos:
    _magic(file, _NPY_MAGIC, "a NumPy .npy file")
    try:
        arr = np.load(file, allow_pickle=False)
    except ValueError as exc:
        if "Object arrays" in str(exc):
            raise _object_array_error(file, "the array") from None
        raise _unreadable(file, "a NumPy .npy file", exc) from None
    except (OSError, EOFError) as exc:
        raise _unreadable(file, "a NumPy .npy file", exc) from None
    arr = _numeric(file, arr, "the array")
    if arr.ndim not in (2, 3):
        raise DataError(
            f"{file}: expected an array of shape (M, T, d) or (T, d); got shape {arr.shape}. "
            "Reshape it, e.g. one demo as (n_samples, n_dims)."
        )
    return _RawDemos("npy", arr)


def _read_npz(file: Path) -> _RawDemos:
    _magic(file, _ZIP_MAGIC, "a NumPy .npz archive")
    try:
        with np.load(file, allow_pickle=False) as npz:
            arrays = {key: _npz_array(file, npz, key) for key in npz.files}
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise _unreadable(file, "a NumPy .npz archive", exc) from None
    if not arrays:
        raise DataError(f"{file}: the archive holds no arrays; save at least 'positions'.")
    extra = {}
    if "dt" in arrays:
        extra["dt"] = _scalar(file, arrays.pop("dt"), "'dt'")
    if "attractor" in arrays:
        extra["attractor"] = arrays.pop("attractor")
    if "positions" in arrays:
        return _npz_stacked(file, arrays, extra)
    return _npz_per_demo(file, arrays, extra)


def _npz_array(file: Path, npz: Any, key: str) -> np.ndarray:
    try:
        arr = npz[key]
    except ValueError as exc:
        if "Object arrays" in str(exc):
            raise _object_array_error(file, f"key {key!r}") from None
        raise _unreadable(file, "a NumPy .npz archive", exc) from None
    return _numeric(file, arr, f"key {key!r}")


def _npz_stacked(file: Path, arrays: dict[str, np.ndarray], extra: dict[str, Any]) -> _RawDemos:
    if "times" in arrays and "t" in arrays:
        raise DataError(f"{file}: both 'times' and 't' are present; keep one of them.")
    unknown = sorted(set(arrays) - {"positions", "velocities", "times", "t"})
    if unknown:
        raise _unknown_keys(file, unknown)
    positions, times = arrays["positions"], arrays.get("times", arrays.get("t"))
    if times is not None and times.ndim == 1 and positions.ndim == 3:
        times = np.tile(times, (len(positions), 1))  # one time vector shared by all demos
    return _RawDemos("npz", positions, arrays.get("velocities"), times, **extra)


def _npz_per_demo(file: Path, arrays: dict[str, np.ndarray], extra: dict[str, Any]) -> _RawDemos:
    groups: dict[str, dict[int, np.ndarray]] = {}
    for key, arr in arrays.items():
        match = _PER_DEMO_KEY.match(key)
        if match is None:
            raise _unknown_keys(file, [key])
        groups.setdefault(match.group(1), {})[int(match.group(2))] = arr
    if "demo" in groups and "pos" in groups:
        raise DataError(f"{file}: both demo_<i> and pos_<i> keys are present; use one prefix.")
    pos = groups.get("demo", groups.get("pos"))
    if pos is None:
        raise DataError(
            f"{file}: no 'positions' array and no demo_<i> / pos_<i> arrays (keys: "
            f"{sorted(arrays)}); save positions=(M, T, d) or demo_0=(T_0, d), demo_1=..."
        )
    index = sorted(pos)
    lists = {}
    for prefix in ("vel", "t"):
        if prefix in groups:
            if sorted(groups[prefix]) != index:
                raise DataError(
                    f"{file}: {prefix}_<i> keys {sorted(groups[prefix])} do not match the demo "
                    f"indices {index}; give one per demonstration or none."
                )
            lists[prefix] = [groups[prefix][i] for i in index]
    return _RawDemos("npz", [pos[i] for i in index], lists.get("vel"), lists.get("t"), **extra)


def _unknown_keys(file: Path, keys: list[str]) -> DataError:
    return DataError(
        f"{file}: unrecognised key(s) {keys}; accepted are 'positions', 'velocities', 'times' "
        "or 't', 'attractor', 'dt', or per-demo demo_<i> / pos_<i>, vel_<i>, t_<i>."
    )


# -- MATLAB ------------------------------------------------------------------------------------
def _read_mat(file: Path) -> _RawDemos:
    try:
        mat = loadmat(file, squeeze_me=False, struct_as_record=False)
    except NotImplementedError as exc:
        raise DataError(
            f"{file}: MATLAB v7.3 (HDF5) files are not supported ({exc}); re-save it in MATLAB "
            "with save(name, ..., '-v7')."
        ) from None
    except (ValueError, TypeError, OSError, EOFError, IndexError, MatReadError) as exc:
        raise _unreadable(file, "a MATLAB .mat file", exc) from None
    variables = {k: v for k, v in mat.items() if not k.startswith("__")}
    dt = _scalar(file, variables["dt"], "variable 'dt'") if "dt" in variables else None
    if "demos" in variables:
        return _mat_lasa(file, variables["demos"], dt)
    if "data" in variables:
        att = variables.get("att")
        att = _numeric(file, att, "variable 'att'").ravel() if att is not None else None
        return _mat_physgmm(file, variables["data"], dt, att)
    raise DataError(
        f"{file}: neither a 'demos' cell/struct array (LASA layout) nor a 'data' cell array "
        f"(phys-gmm / ds-opt layout) was found; variables are {sorted(variables)}."
    )


def _cells(value: Any) -> list[Any]:
    """Flatten nested MATLAB cell/struct arrays (column-major, as MATLAB indexes them)."""
    if isinstance(value, np.ndarray) and value.dtype == object:
        return [leaf for item in value.ravel(order="F") for leaf in _cells(item)]
    return [value]


def _mat_lasa(file: Path, demos: Any, dt: float | None) -> _RawDemos:
    items = _cells(demos)
    if not items:
        raise DataError(f"{file}: 'demos' is empty; it needs at least one demonstration.")
    positions, velocities, times = [], [], []
    for m, item in enumerate(items):
        if not isinstance(item, mat_struct) or "pos" not in item._fieldnames:
            raise DataError(
                f"{file}: demos{{{m + 1}}} is not a struct with a field 'pos' (d x T); the LASA "
                "layout needs fields pos, and optionally vel and t."
            )
        positions.append(_numeric(file, item.pos, f"demos{{{m + 1}}}.pos").T)
        if "vel" in item._fieldnames:
            velocities.append(_numeric(file, item.vel, f"demos{{{m + 1}}}.vel").T)
        if "t" in item._fieldnames:
            times.append(_numeric(file, item.t, f"demos{{{m + 1}}}.t").ravel())
    for field, got in (("vel", velocities), ("t", times)):
        if got and len(got) != len(positions):
            raise DataError(
                f"{file}: only {len(got)} of {len(positions)} demos have the field {field!r}; "
                "give it to every demo or to none."
            )
    return _RawDemos("lasa-mat", positions, velocities or None, times or None, dt,
                     np.zeros(positions[0].shape[1]))


def _mat_physgmm(file: Path, data: Any, dt: float | None, att: np.ndarray | None) -> _RawDemos:
    items = _cells(data)
    positions, velocities = [], []
    for m, item in enumerate(items):
        block = _numeric(file, item, f"data{{{m + 1}}}")
        if block.ndim != 2 or block.shape[0] % 2:
            raise DataError(
                f"{file}: data{{{m + 1}}} has shape {block.shape}; the phys-gmm layout stores "
                "each demo as a (2d, T) matrix, positions in the first d rows and velocities in "
                "the last d rows, so the row count must be even."
            )
        d = block.shape[0] // 2
        positions.append(block[:d].T)
        velocities.append(block[d:].T)
    if not positions:
        raise DataError(f"{file}: 'data' is empty; it needs at least one demonstration.")
    return _RawDemos("physgmm-mat", positions, velocities, None, dt, att)


_READERS = {".csv": _read_csv, ".npy": _read_npy, ".npz": _read_npz, ".mat": _read_mat}
