"""Giving a model the weights it lacks."""
from __future__ import annotations

from primo.errors import InputError
from primo.models.model import Model


def rigged(model: Model, *, heat: float = 4.0) -> Model:
    """Return ``model`` with bone-heat weights when it has a skeleton but no weights.

    A model that already has weights is returned unchanged.
    """
    if model.W is not None:
        return model
    if model.C is None or model.BE is None:
        raise InputError(f"{model.name}: no skeleton, so no weights can be computed")
    from primo.models.weights import bone_heat_weights

    model.W = bone_heat_weights(model.V, model.F, model.C, model.BE, heat=heat)
    return model
