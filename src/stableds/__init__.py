"""stableds: learn provably stable dynamical-system motion policies from demonstrations."""

from . import metrics
from ._progress import Progress
from ._version import __version__
from .data import builtin_names, lasa_names, load_builtin, load_data, load_demos, load_lasa
from .demos import Demonstrations
from .ds import GMRDS, LPVDS, SEDS, DiffeoDS, DynamicalSystem, PoseDS, QuaternionDS
from .io import load, save
from .math.lyapunov import StabilityCertificate
from .pose import PoseDemonstrations
from .rollout import Force, Hold, MovingTarget, Push, RolloutResult, RolloutStatus, rollout

__all__ = [
    "__version__",
    "Demonstrations",
    "DynamicalSystem",
    "GMRDS",
    "SEDS",
    "LPVDS",
    "DiffeoDS",
    "QuaternionDS",
    "PoseDS",
    "PoseDemonstrations",
    "Progress",
    "StabilityCertificate",
    "RolloutResult",
    "RolloutStatus",
    "Push",
    "Force",
    "Hold",
    "MovingTarget",
    "builtin_names",
    "lasa_names",
    "load",
    "load_builtin",
    "load_data",
    "load_demos",
    "load_lasa",
    "metrics",
    "rollout",
    "save",
]
