"""The fitted models one studio server keeps, by id (a bounded store, oldest forgotten first)."""

from __future__ import annotations

import threading
import uuid
from collections import OrderedDict
from dataclasses import dataclass

from ...demos import Demonstrations
from ...ds.base import DynamicalSystem
from .errors import UnknownIdError
from .payloads import shown

__all__ = ["FittedModel", "ModelStore", "MAX_MODELS"]

#: Most fitted models kept in memory (oldest dropped first).
MAX_MODELS = 32


@dataclass
class FittedModel:
    """A fitted model kept by the studio, with the data it was fitted on."""

    id: str
    method: str
    model: DynamicalSystem
    demos: Demonstrations
    rollout: dict[str, float | int]



class ModelStore:
    """The last ``max_models`` fitted models, by id.

    Parameters
    ----------
    max_models : int
        Models kept; the oldest is forgotten first.
    """

    def __init__(self, *, max_models: int = MAX_MODELS) -> None:
        self._models: OrderedDict[str, FittedModel] = OrderedDict()
        self.max_models = max_models
        self._lock = threading.Lock()

    def add(self, method: str, model: DynamicalSystem, demos: Demonstrations,
            rollout: dict[str, float | int]) -> FittedModel:
        """Keep a fitted model under a new id."""
        entry = FittedModel(id=uuid.uuid4().hex[:12], method=method, model=model, demos=demos,
                            rollout=rollout)
        with self._lock:
            self._models[entry.id] = entry
            while len(self._models) > self.max_models:
                self._models.popitem(last=False)
        return entry

    def get(self, model_id: str) -> FittedModel:
        """A fitted model by id.

        Raises
        ------
        UnknownIdError
            Unknown (or forgotten) id.
        """
        with self._lock:
            if model_id not in self._models:
                raise UnknownIdError(
                    f"no fitted model {shown(model_id)}: the studio keeps the last "
                    f"{self.max_models} models of this server run; press Fit again.")
            return self._models[model_id]
