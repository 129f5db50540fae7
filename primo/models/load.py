"""The model a scene describes: from a built-in character, from files, or already in memory.

:func:`load_model` is the one way from a ``[model]`` section
(:class:`primo.scene.ModelSpec`) or an in-memory :class:`~primo.models.model.Model`
to a rigged model (skeleton and weights; bone heat when none are given). ``primo run``,
``primo rig``, the editor and the reproductions all go through it.
"""
from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from primo.errors import InputError
from primo.models.catalogue import character_model
from primo.models.io import check_mesh, check_skeleton, check_weights, read_dmat, read_mesh, read_tgf
from primo.models.model import Model
from primo.models.rig import rigged
from primo.models.weights import DEFAULT_HEAT

if TYPE_CHECKING:  # primo.scene imports the model modules
    from primo.scene import ModelSpec

__all__ = ["load_model"]


def load_model(spec: ModelSpec | Model, *, where: str = "[model]", heat: float | None = None) -> Model:
    """A rigged model: skeleton and weights (bone heat when the spec gives none).

    Parameters
    ----------
    spec : ModelSpec or Model
        A validated ``[model]`` section, or a model in memory: ``V`` (m, 3), ``F`` (f, 3) and
        optionally ``C`` (j, 3), ``BE`` (b, 2), ``W`` (m, b). An in-memory model is checked
        (closed surface, skeleton, weights) and copied, never changed.
    where : str
        How messages name the source (e.g. ``scene.toml: [model]``).
    heat : float, optional
        Bone heat's constant for a model without weights (default: ``spec.heat``, or
        :data:`primo.models.weights.DEFAULT_HEAT` for a Model).

    Returns
    -------
    Model
        ``W`` is None only for a model with no skeleton (moved by region handles, :mod:`primo.handles`).
    """
    if isinstance(spec, Model):
        return _in_memory(spec, where, DEFAULT_HEAT if heat is None else heat)
    heat = spec.heat if heat is None else heat
    if spec.character is not None:
        model = character_model(spec.character, spec.vertices)
    else:
        V, F = read_mesh(spec.mesh)
        model = Model(V=V, F=F, name=spec.mesh.stem, source=str(spec.mesh))
        if spec.skeleton is not None:
            model.C, model.BE = read_tgf(spec.skeleton)
        elif spec.joints is not None:
            model.C = np.asarray(spec.joints, dtype=np.float64)
            model.BE = np.asarray(spec.bones, dtype=np.int64)
            check_skeleton(model.C, model.BE, name=f"{where} joints/bones")
        if spec.weights is not None:
            W = read_dmat(spec.weights)
            if spec.weight_rows is not None:
                W = W[: spec.weight_rows]
            model.W = check_weights(W, len(V), None if model.BE is None else len(model.BE), name=str(spec.weights),
                                    normalise=spec.normalise_weights)
        if model.BE is None and model.W is None:  # handles only: no skeleton, no weights (primo.handles gives domains)
            return model
    if spec.bone_names is not None:
        if len(spec.bone_names) != model.n_bones:
            raise InputError(f"{where} bone_names: {len(spec.bone_names)} names for {model.n_bones} bones")
        model.bone_names = list(spec.bone_names)
    if not model.bone_names:
        model.bone_names = [f"bone{k}" for k in range(model.n_bones)]
    return rigged(model, heat=heat)


def _in_memory(model: Model, where: str, heat: float) -> Model:
    """A checked copy of a model given in code (its arrays as float64 / int64)."""
    name = f"{where} ({model.name})"
    V, F, _ = check_mesh(model.V, model.F, name=name)
    out = dataclasses.replace(model, V=V, F=F, bone_names=list(model.bone_names))
    if (model.C is None) != (model.BE is None):
        raise InputError(f"{name}: C and BE go together (joints and bones)")
    if model.C is not None:
        out.C = np.asarray(model.C, dtype=np.float64)
        out.BE = np.asarray(model.BE, dtype=np.int64)
        check_skeleton(out.C, out.BE, name=f"{name} C/BE")
    if model.W is not None:
        out.W = check_weights(model.W, len(V), out.n_bones if out.C is not None else None, name=f"{name} W")
    if out.bone_names and len(out.bone_names) != out.n_bones:
        raise InputError(f"{name}: {len(out.bone_names)} bone_names for {out.n_bones} bones")
    if not out.bone_names:
        out.bone_names = [f"bone{k}" for k in range(out.n_bones)]
    if out.C is None:
        return out  # no skeleton: region handles give the domains (W may come with it, or not)
    return rigged(out, heat=heat)
