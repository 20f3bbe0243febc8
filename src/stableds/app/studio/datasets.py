"""Demonstrations for the page: the dataset catalog, built-in / LASA sets and uploaded files."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

from ...demos import Demonstrations
from ...exceptions import DataError
from .errors import RequestError
from .payloads import demos_payload, shown

__all__ = ["load_dataset", "load_upload", "dataset_catalog"]


def load_dataset(spec: Any) -> dict[str, Any]:
    """A built-in set or a LASA shape (``builtin:NAME`` / ``lasa:NAME``) as a demos payload.

    Raises
    ------
    RequestError
        ``spec`` is not such a string (files are uploaded, not named).
    DataError
        Unknown name, LASA not installed, a 3-D set.
    """
    from ...data import load_data

    if not isinstance(spec, str) or spec.partition(":")[0].lower() not in ("builtin", "lasa") \
            or len(spec) > 200:
        raise RequestError(f"dataset must be 'builtin:NAME' or 'lasa:NAME'; got {shown(spec)}.")
    demos = load_data(spec)
    if not isinstance(demos, Demonstrations):
        raise DataError(f"{spec} holds {type(demos).__name__}, not position demonstrations; the "
                        "studio draws 2-D position demonstrations only. Pick a 2-D dataset.")
    return demos_payload(demos)


def load_upload(filename: str, content: bytes, *, limits: Any = None) -> dict[str, Any]:
    """An uploaded demonstration file (.csv, .npy, .npz, .mat) as a demos payload.

    The bytes go to the loader directly, checked against ``limits`` (a
    :class:`stableds.io.Limits`; the studio passes its ``StudioLimits.reader``) before
    anything is inflated; messages name the file by ``filename``.

    Raises
    ------
    LimitError
        A cap of ``limits`` is exceeded (HTTP 413).
    DataError
        Unsupported extension or any other error of :func:`stableds.data.load_demos`.
    """
    from ...data import load_demos
    from ...data.loaders import SUPPORTED_EXTENSIONS

    suffix = Path(filename or "upload.csv").suffix.lower()
    if suffix not in SUPPORTED_EXTENSIONS:
        raise DataError(f"{filename!r}: the studio reads {', '.join(SUPPORTED_EXTENSIONS)} "
                        "files; pick one of those.")
    name = f"{Path(filename).stem or 'upload'}{suffix}"
    return demos_payload(load_demos(content, name=name, limits=limits))


@functools.lru_cache(maxsize=1)
def _planar_builtin_names() -> tuple[str, ...]:
    """The built-in sets that are 2-D position demonstrations (others are 3-D, or poses)."""
    from ...data import builtin_names, load_data

    out = []
    for name in builtin_names():
        demos = load_data(f"builtin:{name}")
        if isinstance(demos, Demonstrations) and demos.n_dims == 2:
            out.append(f"builtin:{name}")
    return tuple(out)


def dataset_catalog() -> dict[str, Any]:
    """Names of the 2-D built-in sets and the LASA shapes (or why LASA is unavailable)."""
    from ...data import lasa_names
    from ...exceptions import StableDSError

    builtin = list(_planar_builtin_names())
    try:
        lasa, lasa_error = [f"lasa:{n}" for n in lasa_names()], None
    except StableDSError as exc:
        lasa, lasa_error = [], str(exc)
    return {"builtin": builtin, "lasa": lasa, "lasa_error": lasa_error}
