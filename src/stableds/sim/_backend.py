"""Lazy access to the optional robotics libraries of the ``robot`` extra.

``import stableds.sim`` never imports them; the first arm that needs kinematics or dynamics
does, and a missing library becomes an :class:`ImportError` that says how to install it.
"""

from __future__ import annotations

import importlib
from types import ModuleType

INSTALL_HINT = 'pip install "stableds[robot]"'

_CACHE: dict[str, ModuleType] = {}


def _load(module: str, distribution: str) -> ModuleType:
    if module not in _CACHE:
        try:
            _CACHE[module] = importlib.import_module(module)
        except ImportError as exc:
            raise ImportError(
                f"stableds.sim needs the package {distribution!r} (module {module!r}), which "
                f"could not be imported ({exc}). Install the robot extra: {INSTALL_HINT}"
            ) from None
    return _CACHE[module]


def rtb() -> ModuleType:
    """The ``roboticstoolbox`` module (roboticstoolbox-python)."""
    return _load("roboticstoolbox", "roboticstoolbox-python")


def spatialmath() -> ModuleType:
    """The ``spatialmath`` module (spatialmath-python, installed with roboticstoolbox)."""
    return _load("spatialmath", "spatialmath-python")



MUJOCO_HINT = 'pip install "stableds[mujoco]"'


def mujoco() -> ModuleType:
    """The ``mujoco`` module (DeepMind's MuJoCo bindings, the ``mujoco`` extra)."""
    if "mujoco" not in _CACHE:
        try:
            _CACHE["mujoco"] = importlib.import_module("mujoco")
        except ImportError as exc:
            raise ImportError(
                f"stableds.sim.MuJoCoPandaArm needs the package 'mujoco', which could not be "
                f"imported ({exc}). Install the mujoco extra: {MUJOCO_HINT}") from None
    return _CACHE["mujoco"]
