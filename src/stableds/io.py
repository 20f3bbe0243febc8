"""The package's filesystem code: model files, and the guards every read and write goes through.

* :func:`read_bytes` is the one input guard (a missing path, a folder); every reader of the
  package (demonstrations, model files, lpvDS YAML) goes through it.
* :func:`check_writable` (one file) and :func:`check_output_folder` (a folder of results) are
  the output guards: nothing that exists is replaced unless ``overwrite=True``.
* :func:`csv_text` is the one CSV writer; :func:`write_text`, :func:`save_figure` and
  :func:`save_rollout_csv` write through the guards.
* :func:`read_rosbag` reads one topic of a ROS bag (rosbag1, rosbag2, MCAP; needs the
  optional ``rosbags`` package) as arrays; :func:`rosbag_paths` finds the bags of a folder or
  list. Bags are folders or indexed files that ``rosbags`` opens itself, so they bypass
  :func:`read_bytes`.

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

import csv
import io
import json
import math
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._version import __version__
from .ds.base import DynamicalSystem
from .exceptions import DataError, ModelFileError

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
           "is_rosbag", "rosbag_paths", "read_rosbag", "ROSBAG_SUFFIXES", "ROSBAG_MESSAGE_TYPES"]


def _as_path(path: Any, name: str = "path") -> Path:
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{name} must be a str or os.PathLike; got {type(path).__name__}.")
    return Path(path).expanduser()


def read_bytes(path: str | os.PathLike[str], *, what: str = "file") -> tuple[Path, bytes]:
    """The one input guard: the content of the existing file ``path``.

    Parameters
    ----------
    path : str or path-like
    what : str
        What the file should be ("model file", "data file", ...), used in the messages.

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
    """
    file = _as_path(path)
    if not file.exists():
        where = "" if file.is_absolute() else f" (relative paths start at {Path.cwd()})"
        raise FileNotFoundError(f"{what} {file} does not exist; check the path{where}.")
    if file.is_dir():
        raise IsADirectoryError(f"{file} is a folder, not a {what}; pass the path of one "
                                f"{what}.")
    return file, file.read_bytes()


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


def _decode(value: Any) -> Any:
    if isinstance(value, dict):
        if value.get("__ndarray__"):
            try:
                arr = np.asarray(value["data"], dtype=np.dtype(value["dtype"]))
                return arr.reshape(value["shape"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ModelFileError(f"corrupted array in model file: {exc}") from None
        if "__float__" in value:
            return float(value["__float__"])
        return {k: _decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v) for v in value]
    return value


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


def model_from_json(text: str, *, source: str = "model data") -> DynamicalSystem:
    """Rebuild a model from :func:`model_to_json` text.

    Raises
    ------
    ModelFileError
        Not JSON, not a stableds model, a schema version that is not the integer 1 or
        ``SCHEMA_VERSION`` (``true`` is refused), a missing field, or a ``class`` that is not
        a concrete registered model (abstract bases such as ``LinearMixtureDS`` are refused),
        or a ``certificate`` summary that disagrees with the certificate recomputed from the
        stored matrices.
    """
    try:
        doc = json.loads(text)
    except RecursionError:
        raise ModelFileError(f"{source} nests too deeply to be a stableds model file.") from None
    except json.JSONDecodeError as exc:
        raise ModelFileError(
            f"{source} is not valid JSON ({exc.msg} at line {exc.lineno}); the file is "
            "corrupted or is not a stableds model. Re-create it with 'stableds fit'."
        ) from None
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
    data = {"class": doc["class"], "params": _decode(doc["params"]),
            "state": _decode(doc["state"])}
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


def load(path: str | Path) -> DynamicalSystem:
    """Read a model written by :func:`save`.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    IsADirectoryError
        ``path`` is a folder.
    ModelFileError
        The file is corrupted, of another format or of an unknown schema version, or it names
        a class that is not a concrete registered model.
    """
    path, data = read_bytes(path, what="model file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ModelFileError(f"{path} is not a text file; it cannot be a stableds model.") \
            from None
    return model_from_json(text, source=str(path))


def write_text(path: str | Path, text: str, *, overwrite: bool = False) -> Path:
    """Write a text file, refusing to replace an existing one unless ``overwrite``."""
    path = check_writable(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def _float_text(value: Any, float_format: str | None) -> str:
    return repr(float(value)) if float_format is None else format(float(value), float_format)


def save_figure(fig: Any, path: str | Path, *, overwrite: bool = False, dpi: int = 120) -> Path:
    """Write a matplotlib figure, refusing to replace an existing file unless ``overwrite``.

    Raises
    ------
    ValueError
        ``dpi`` outside 1–2400 (a larger one asks for gigabytes of memory).
    """
    if isinstance(dpi, bool) or not isinstance(dpi, (int, np.integer)) or not 1 <= dpi <= MAX_DPI:
        raise ValueError(f"dpi must be an integer from 1 to {MAX_DPI}; got {dpi!r}.")
    path = check_figure_path(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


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
    return write_text(path, csv_text(header, rows), overwrite=overwrite)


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
