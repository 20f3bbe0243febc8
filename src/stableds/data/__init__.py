"""Demonstration data: file loaders, the LASA handwriting dataset and generated datasets.

``load_data("lasa:Sshape")``, ``load_data("builtin:thesis3d")`` or ``load_data("demos.csv")``
cover the three sources; files may also be given as bytes or file objects. See
:mod:`stableds.data.loaders` for the accepted file layouts (one reader stack for position and
pose demonstrations).
"""

from .builtin import (
    builtin_names,
    lasa_names,
    lasa_single_pattern_names,
    length_unit,
    load_builtin,
    load_data,
    load_lasa,
)
from .loaders import load_demos, read_raw

__all__ = [
    "load_demos",
    "read_raw",
    "load_lasa",
    "lasa_names",
    "lasa_single_pattern_names",
    "builtin_names",
    "load_builtin",
    "load_data",
    "length_unit",
]
