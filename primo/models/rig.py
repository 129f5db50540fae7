"""Giving a model the weights it lacks."""
from __future__ import annotations

import numpy as np

from primo.errors import InputError
from primo.models.io import compiled_stderr
from primo.models.model import Model
from primo.models.weights import DEFAULT_HEAT, bone_heat_weights


def rigged(model: Model, *, heat: float = DEFAULT_HEAT) -> Model:
    """Return ``model`` with bone-heat weights when it has a skeleton but no weights.

    A model that already has weights is returned unchanged. Errors name the
    mesh file (``model.source``) or, for built-in models, the model.
    """
    if model.W is not None:
        return model
    where = model.source or model.name
    if model.C is None or model.BE is None:
        raise InputError(f"{where}: no skeleton, so no weights can be computed")
    if model.source is not None:
        # A user's mesh and skeleton may not belong together; built-in
        # characters are made with their skeletons (coarse resamplings of
        # them may leave a bone tip just outside the skin, harmlessly).
        check_skeleton_fits(model)
    try:
        model.W = bone_heat_weights(model.V, model.F, model.C, model.BE, heat=heat)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    return model


#: A bone point may lie outside the surface by at most this fraction of the
#: model's bounding-box diagonal. The shipped rigs stay within 0.06% (two of
#: the elephant's 25 joints sit just outside its skin); the elephant's
#: skeleton on the Armadillo pokes 15% out of its head.
MAX_OUTSIDE = 0.02
#: At least this fraction of bone points (ends and seven points between) inside.
MIN_INSIDE = 0.8


def check_skeleton_fits(model: Model, *, min_inside: float = MIN_INSIDE, max_outside: float = MAX_OUTSIDE) -> float:
    """Refuse a skeleton that does not belong to the surface; return the inside fraction.

    Bone heat needs bones inside the solid. Nine points on every bone are
    tested: at least ``min_inside`` of them must lie inside the surface, and
    none further outside than ``max_outside`` times the bounding-box diagonal.
    """
    import igl  # libigl: heavy, loaded on first use

    where = model.source or model.name
    A, B = model.C[model.BE[:, 0]], model.C[model.BE[:, 1]]
    s = np.linspace(0.0, 1.0, 9)
    P = (A[:, None] * (1 - s)[None, :, None] + B[:, None] * s[None, :, None]).reshape(-1, 3)
    V = np.ascontiguousarray(model.V, dtype=np.float64)
    F = np.ascontiguousarray(model.F, dtype=np.int64)
    with compiled_stderr():
        inside = np.asarray(igl.fast_winding_number(V, F, P)).reshape(-1) > 0.5
    fraction = float(inside.mean())
    diag = float(np.linalg.norm(np.ptp(V, axis=0)))
    out = np.zeros(len(P))
    if (~inside).any():
        with compiled_stderr():
            d2 = igl.point_mesh_squared_distance(P[~inside], V, F)[0]
        out[~inside] = np.sqrt(np.asarray(d2).reshape(-1))
    worst = int(np.argmax(out))
    if fraction < min_inside or out[worst] > max_outside * diag:
        bone, p = worst // len(s), P[worst]
        raise InputError(
            f"{where}: the skeleton does not fit this mesh: {100 * fraction:.0f}% of its bone points lie inside "
            f"the surface (at least {100 * min_inside:.0f}% needed) and bone {bone} reaches "
            f"{100 * out[worst] / diag:.1f}% of the model's size outside it, at ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g}) "
            f"(at most {100 * max_outside:g}%); is it the skeleton of another model?"
        )
    return fraction
