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

    check_skeleton_fits(model)
    model.W = bone_heat_weights(model.V, model.F, model.C, model.BE, heat=heat)
    return model


def check_skeleton_fits(model: Model, *, min_inside: float = 0.5) -> float:
    """Refuse a skeleton that mostly lies outside the surface; return the inside fraction.

    Bone heat needs bones inside the solid. Shipped rigs are not always exact
    (two of the elephant's 25 joints sit just outside its skin), so only a
    skeleton with most of its bone points (ends and midpoints) outside is
    taken for one that belongs to another model.
    """
    import igl
    import numpy as np

    A, B = model.C[model.BE[:, 0]], model.C[model.BE[:, 1]]
    P = np.concatenate([A, B, 0.5 * (A + B)])
    inside = float((np.asarray(igl.fast_winding_number(model.V, model.F, P)) > 0.5).mean())
    if inside < min_inside:
        raise InputError(
            f"{model.name}: the skeleton does not fit the mesh (only {100 * inside:.0f}% of its bone points lie inside the surface)"
        )
    return inside
