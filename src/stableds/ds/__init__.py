"""Dynamical-system models: GMR (baseline), SEDS, LPV-DS, diffeomorphic DS, orientation and
pose DS."""

from .base import DynamicalSystem, LinearMixtureDS, model_class, registered_models
from .diffeo import DiffeoDS
from .gmr import GMRDS
from .lpvds import LPVDS
from .pose import PoseCertificate, PoseDS
from .quaternion import QuaternionDS
from .seds import SEDS
from .spaces import PoseSpace, QuaternionSpace

__all__ = ["DynamicalSystem", "LinearMixtureDS", "GMRDS", "SEDS", "LPVDS", "DiffeoDS",
           "QuaternionDS", "PoseDS", "PoseCertificate", "QuaternionSpace", "PoseSpace",
           "model_class", "registered_models"]
