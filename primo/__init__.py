"""primo: volumetric PriMO deformation with multi-domain RBF surface embedding.

The public names below are importable from ``primo`` directly (``from primo import
voxelize, PrimoSolver``); each loads its module on first use, so ``import primo``
(and ``primo --help``) stays fast. The README's "Python API" section shows them at work.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> module that defines it
_EXPORTS: dict[str, str] = {
    # the cage
    "Cage": "primo.cage", "voxelize": "primo.cage", "point_cells": "primo.cage",
    "cells_in_box": "primo.cage", "rigid_transform_points": "primo.cage", "cell_corners": "primo.cage",
    "TrilinearEmbedding": "primo.cage",
    # handles and the solver
    "rigid_handle_motion": "primo.constraints",
    "PrimoSolver": "primo.solver", "PrimoResult": "primo.solver", "primo_solve": "primo.solver",
    "STOP_RULES": "primo.solver",
    # models
    "Model": "primo.models", "armadillo_like": "primo.models.characters", "hand_like": "primo.models.characters",
    "load_model": "primo.models.load",
    # scenes and their run
    "Scene": "primo.scene", "load_scene": "primo.scene", "scene_from_dict": "primo.scene",
    "ModelSpec": "primo.scene", "CageSpec": "primo.scene", "EmbeddingSpec": "primo.scene",
    "AnimationSpec": "primo.scene", "OutputSpec": "primo.scene",
    "parse_override": "primo.scene", "bundled_scenes": "primo.scene",
    "Pipeline": "primo.pipeline", "FrameResult": "primo.pipeline", "pipeline_precompute": "primo.pipeline",
    "frames": "primo.pipeline",
    # surface transfer and handles
    "deformer_precompute": "primo.deformers", "RBFDeformer": "primo.deformers", "TrilinearDeformer": "primo.deformers",
    "bone_handle_cells": "primo.handles", "bone_handle_motion": "primo.handles",
    "run_scene": "primo.run",
    # animation files
    "write_pc2": "primo.export", "read_pc2": "primo.export", "write_glb": "primo.export",
    "InputError": "primo.errors",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'primo' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # next time, no __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
