"""The paper's models: the Stanford Armadillo of ../shared/data, rigged.

The Armadillo ships without skeleton or weights. This module gives it a
skeleton placed by hand on the shared file's coordinates (+Y up, facing -Z,
arms out to +-X), computes bone-heat weights, and, for the paper's Table 1,
decimates it to 5,103 vertices. When the shared data is absent, the built-in
Armadillo-like character stands in at the same size.
"""
from __future__ import annotations

import functools

import numpy as np

from primo.data import shared_file
from primo.errors import InputError
from primo.models.characters import armadillo_like
from primo.models.io import read_mesh
from primo.models.model import Model
from primo.models.rig import rigged
from primo.models.weights import bone_heat_weights

# Joints of the shared armadillo_5k.obj / armadillo.obj, read off slices of
# the surface (centroids of cross-sections of each limb). Right = +X. The
# model is not mirror-symmetric: its left leg stands about 9 units further out.
_JOINTS = {
    "pelvis": (0.0, 12.0, 12.0),
    "neck": (0.0, 64.0, 14.0),
    "head": (0.0, 70.0, -28.0),
    "r_shoulder": (22.0, 58.0, 8.0),
    "r_elbow": (40.0, 57.0, -5.0),
    "r_hand": (57.0, 71.0, -26.0),
    "l_shoulder": (-22.0, 58.0, 8.0),
    "l_elbow": (-40.0, 58.0, -6.0),
    "l_hand": (-57.0, 66.0, -33.0),
    "r_hip": (16.0, 10.0, 13.0),
    "r_knee": (25.0, -22.0, 12.0),
    "r_ankle": (23.0, -43.0, 18.0),
    "l_hip": (-18.0, 10.0, 13.0),
    "l_knee": (-32.0, -22.0, 10.0),
    "l_ankle": (-33.0, -42.0, 13.0),
    "tail_base": (0.0, -3.0, 37.0),
    "tail_tip": (-3.0, -7.0, 56.0),
}
# (name, parent joint, child joint, paper bone it belongs to); the names and
# order are those of the built-in armadillo_like(bones="full").
_BONES = [
    ("torso", "pelvis", "neck", "torso"),
    ("head", "neck", "head", "head"),
    ("left_upper_arm", "l_shoulder", "l_elbow", "left_arm"),
    ("left_forearm", "l_elbow", "l_hand", "left_arm"),
    ("right_upper_arm", "r_shoulder", "r_elbow", "right_arm"),
    ("right_forearm", "r_elbow", "r_hand", "right_arm"),
    ("left_thigh", "l_hip", "l_knee", "left_leg"),
    ("left_shin", "l_knee", "l_ankle", "left_leg"),
    ("right_thigh", "r_hip", "r_knee", "right_leg"),
    ("right_shin", "r_knee", "r_ankle", "right_leg"),
    ("tail", "tail_base", "tail_tip", "torso"),
]
PAPER_BONES = ["torso", "head", "left_arm", "right_arm", "left_leg", "right_leg"]


def stanford_armadillo_skeleton(bones: str = "full") -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Skeleton of the shared Stanford Armadillo.

    Parameters
    ----------
    bones : {"full", "paper"}
        ``"full"``: 11 bones (torso, head, upper arms, forearms, thighs, shins,
        tail). ``"paper"``: the paper's six (torso, head, two arms, two legs),
        each limb one segment from its root joint to its end joint.

    Returns
    -------
    C : (j, 3) joints, BE : (b, 2) bones, names : list of b bone names
    """
    names = list(_JOINTS)
    C = np.array([_JOINTS[n] for n in names], dtype=np.float64)
    idx = {n: k for k, n in enumerate(names)}
    if bones == "full":
        BE = np.array([(idx[a], idx[b]) for _, a, b, _ in _BONES], dtype=np.int64)
        return C, BE, [n for n, *_ in _BONES]
    if bones == "paper":
        ends = {
            "torso": ("pelvis", "neck"), "head": ("neck", "head"),
            "left_arm": ("l_shoulder", "l_hand"), "right_arm": ("r_shoulder", "r_hand"),
            "left_leg": ("l_hip", "l_ankle"), "right_leg": ("r_hip", "r_ankle"),
        }
        BE = np.array([(idx[ends[n][0]], idx[ends[n][1]]) for n in PAPER_BONES], dtype=np.int64)
        return C, BE, list(PAPER_BONES)
    raise InputError(f"bones must be 'full' or 'paper', not {bones!r}")


def group_weights(W_full: np.ndarray) -> np.ndarray:
    """Sum the full skeleton's weight columns into the paper's six bones."""
    group = [PAPER_BONES.index(g) for *_, g in _BONES]
    out = np.zeros((W_full.shape[0], len(PAPER_BONES)))
    np.add.at(out.T, np.asarray(group), W_full.T)
    return out


def decimate(V: np.ndarray, F: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation of a closed genus-0 mesh to exactly ``n_vertices``.

    The settings are the ones that made the shared ``armadillo_5k.obj``
    (``SOURCES.md``); a closed genus-0 mesh with V vertices has 2V - 4 faces.
    """
    import pymeshlab  # heavy (MeshLab): only when a model is decimated

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=2 * n_vertices - 4, qualitythr=0.3, preserveboundary=True,
        preservenormal=True, preservetopology=True, optimalplacement=True,
        planarquadric=False, autoclean=True,
    )
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    Vd = np.asarray(m.vertex_matrix(), dtype=np.float64)
    Fd = np.asarray(m.face_matrix(), dtype=np.int64)
    if len(Vd) != n_vertices:
        raise InputError(f"decimation reached {len(Vd)} vertices, not the {n_vertices} asked for")
    return Vd, Fd


@functools.lru_cache(maxsize=8)
def _paper_armadillo(n_vertices: int | None, bones: str) -> Model:
    if n_vertices is None or n_vertices == 5406:
        path = shared_file("armadillo_5k.obj")
        V, F = read_mesh(path)
    else:
        path = shared_file("armadillo.obj")
        V, F = read_mesh(path)
        V, F = decimate(V, F, n_vertices)
    C, BE, names = stanford_armadillo_skeleton("full")
    W = bone_heat_weights(V, F, C, BE)
    if bones == "paper":
        C, BE, names = stanford_armadillo_skeleton("paper")
        W = group_weights(W)
    return Model(V=V, F=F, C=C, BE=BE, W=W, bone_names=names, name=f"armadillo_{len(V)}")


def paper_armadillo(n_vertices: int | None = None, *, bones: str = "paper") -> Model:
    """The Stanford Armadillo of ../shared/data, rigged, or the built-in stand-in.

    Parameters
    ----------
    n_vertices : int, optional
        ``None`` or 5,406: the shared ``armadillo_5k.obj`` as it is. Any other
        count: the 50k ``armadillo.obj`` decimated to exactly that many.
    bones : {"paper", "full"}
        The paper's six bones, or the full 11-bone skeleton.

    Returns
    -------
    Model
        With bone-heat weights (the paper's six bones get the sums of their
        sub-bones' weights, so the domains follow the full skeleton's joints).
    """
    if bones not in ("paper", "full"):
        raise InputError(f"bones must be 'full' or 'paper', not {bones!r}")
    needed = "armadillo_5k.obj" if n_vertices in (None, 5406) else "armadillo.obj"
    if shared_file(needed) is None:
        return builtin_armadillo(n_vertices, bones=bones)
    m = _paper_armadillo(n_vertices, bones)
    return Model(V=m.V.copy(), F=m.F.copy(), C=m.C.copy(), BE=m.BE.copy(), W=m.W.copy(),
                 bone_names=list(m.bone_names), name=m.name)


def builtin_armadillo(n_vertices: int | None = None, *, bones: str = "full") -> Model:
    """The built-in Armadillo-like character with bone-heat weights.

    The ``"paper"`` variant's weights are the full skeleton's, summed into the
    six bones (as for the Stanford model), so that the tail, the elbows and
    the knees get the domains of the torso, the arms and the legs.
    """
    full = rigged(armadillo_like(n_vertices, bones="full"))
    if bones == "full":
        return full
    six = armadillo_like(n_vertices, bones="paper")
    six.W = group_weights(full.W)
    return six


def table1_model() -> Model:
    """The model of the paper's Table 1: 5,103 vertices, 10,202 triangles, six bones."""
    return paper_armadillo(5103, bones="paper")
