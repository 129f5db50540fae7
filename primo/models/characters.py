"""Built-in characters: deterministic, closed, genus-0, manifold surfaces with skeletons.

* :func:`armadillo_like` -- an Armadillo-like humanoid (+Y up, facing -Z, like
  the Stanford Armadillo): carapace torso, head with snout and tall ears, arms
  raised sideways with clawed hands, bent legs with big feet, a tail.
* :func:`hand_like` -- a hand (fingers along +Y, palm facing +Z) with five
  fingers close together (small gaps), 16 bones.

Both are implicit surfaces (smooth unions of round cones and ellipsoids, see
:mod:`primo.models._implicit`) meshed by marching cubes and brought to an exact
vertex count by isotropic remeshing plus quadric decimation.  Results are cached
in-process; every call returns fresh copies.

Skeletons are forests in the libigl sense: a bone's parent is the bone whose
child joint is its parent joint.  Limbs start at their own joints (shoulders,
hips, finger knuckles), so :func:`bone_parents` also knows the anatomical parent
of each built-in bone by name (arms and legs hang off the torso, fingers off
the palm).
"""
from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np

from . import _implicit as im
from ._implicit import Ellipsoid, Fan, RoundCone, Union, frame
from .model import Model
from .weights import point_segment_distances

__all__ = [
    "armadillo_like",
    "hand_like",
    "bone_parents",
    "write_model_pictures",
    "ARMADILLO_DEFAULT_VERTICES",
    "HAND_DEFAULT_VERTICES",
]

ARMADILLO_DEFAULT_VERTICES = 5000
HAND_DEFAULT_VERTICES = 6000


def _mirror(p, s):
    return (s * p[0], p[1], p[2])


# =========================================================================== armadillo
_TAIL_END = (0.0, 0.10, 0.77)


def _armadillo_joints():
    """Named joint positions (right side = +X, the figure's own right)."""
    J = {
        "pelvis": (0.0, 1.00, 0.02),
        "neck": (0.0, 1.70, -0.04),
        "head": (0.0, 1.93, -0.17),
        "tail_root": (0.0, 0.96, 0.14),
        "tail_tip": (0.0, 0.25, 0.64),
    }
    for side, s in (("r", 1.0), ("l", -1.0)):
        J[f"{side}_shoulder"] = _mirror((0.42, 1.60, 0.0), s)
        J[f"{side}_elbow"] = _mirror((0.68, 1.585, -0.165), s)
        J[f"{side}_wrist"] = _mirror((0.88, 1.70, -0.40), s)
        J[f"{side}_hand"] = _mirror((0.92, 1.84, -0.49), s)
        J[f"{side}_hip"] = _mirror((0.18, 0.95, 0.0), s)
        J[f"{side}_knee"] = _mirror((0.285, 0.56, -0.06), s)
        J[f"{side}_ankle"] = _mirror((0.33, 0.16, 0.04), s)
        J[f"{side}_toe"] = _mirror((0.35, 0.07, -0.18), s)
    return J


def _armadillo_shape():
    J = {k: np.asarray(v, float) for k, v in _armadillo_joints().items()}
    t = lambda v: tuple(float(x) for x in v)  # noqa: E731

    torso_parts = [
        Ellipsoid((0.0, 1.42, 0.02), (0.34, 0.36, 0.26)),                 # chest
        Ellipsoid((0.0, 1.46, 0.10), (0.38, 0.40, 0.27)),                 # carapace (back)
        Ellipsoid((0.0, 1.07, 0.03), (0.28, 0.25, 0.22)),                 # belly / pelvis
        Ellipsoid((0.12, 1.50, -0.15), (0.15, 0.12, 0.10)),               # right pectoral
        Ellipsoid((-0.12, 1.50, -0.15), (0.15, 0.12, 0.10)),              # left pectoral
        Ellipsoid((0.0, 1.22, -0.16), (0.17, 0.22, 0.09)),                # belly plate
        RoundCone((0.0, 1.55, -0.02), t(J["neck"] + (0, 0.05, -0.04)), 0.20, 0.12),  # neck
        Ellipsoid((0.0, 1.66, 0.12), (0.40, 0.12, 0.20)),                 # shoulder hump
    ]
    # transverse armour bands across the carapace
    for y, rz in ((1.22, 0.215), (1.35, 0.245), (1.48, 0.25), (1.61, 0.235)):
        torso_parts.append(Ellipsoid((0.0, y, 0.165), (0.35, 0.035, rz)))
    torso = Union(torso_parts, k=0.08)
    head = Union([
        Ellipsoid((0.0, 1.86, -0.12), (0.145, 0.13, 0.15)),               # cranium
        RoundCone((0.0, 1.84, -0.20), (0.0, 1.76, -0.42), 0.10, 0.055),    # snout
        Ellipsoid((0.0, 1.765, -0.43), (0.055, 0.045, 0.04)),             # nose pad
        Ellipsoid((0.075, 1.90, -0.22), (0.045, 0.03, 0.035)),            # right brow
        Ellipsoid((-0.075, 1.90, -0.22), (0.045, 0.03, 0.035)),           # left brow
        Ellipsoid((0.11, 2.04, -0.07), (0.16, 0.065, 0.04), frame((0.35, 1.0, 0.1), (0, 0, 1))),   # right ear
        Ellipsoid((-0.11, 2.04, -0.07), (0.16, 0.065, 0.04), frame((-0.35, 1.0, 0.1), (0, 0, 1))),  # left ear
    ], k=0.045)
    tail = Union([
        RoundCone(t(J["tail_root"]), t(0.5 * (J["tail_root"] + _TAIL_END)), 0.11, 0.065),
        RoundCone(t(0.5 * (J["tail_root"] + _TAIL_END)), t(_TAIL_END), 0.065, 0.03),
    ], k=0.04)
    parts = [Union([torso, head, tail], k=0.06)]
    for side, s in (("r", 1.0), ("l", -1.0)):
        sh, el, wr, ha = (J[f"{side}_{n}"] for n in ("shoulder", "elbow", "wrist", "hand"))
        palm_dir = (ha - wr) / np.linalg.norm(ha - wr)
        R = np.asarray(frame(palm_dir, hint=(s * 1.0, 0.0, 0.0)))
        side_axis, flat_axis = R[:, 1], R[:, 2]
        fingers = []
        for spread in (-1.0, -0.33, 0.33, 1.0):
            base = ha + 0.035 * palm_dir + 0.05 * spread * side_axis
            d = palm_dir + 0.45 * spread * side_axis
            d = d / np.linalg.norm(d)
            mid = base + 0.09 * d
            tip = mid + 0.07 * (d + 0.5 * flat_axis * s) / np.linalg.norm(d + 0.5 * flat_axis * s)
            fingers += [RoundCone(t(base), t(mid), 0.033, 0.026), RoundCone(t(mid), t(tip), 0.026, 0.012)]
        thumb_b = wr + 0.06 * palm_dir - 0.07 * side_axis * 1.0
        thumb_t = thumb_b + 0.10 * (-side_axis + 0.6 * palm_dir) / np.linalg.norm(-side_axis + 0.6 * palm_dir)
        fingers.append(RoundCone(t(thumb_b), t(thumb_t), 0.034, 0.015))
        arm = Union([
            RoundCone(t(sh - 0.05 * (el - sh)), t(el), 0.12, 0.092),        # upper arm
            RoundCone(t(el), t(0.4 * el + 0.6 * wr), 0.095, 0.10),          # forearm (muscle)
            RoundCone(t(0.4 * el + 0.6 * wr), t(wr), 0.10, 0.068),          # forearm (wrist)
            Ellipsoid(t(0.55 * wr + 0.45 * ha), (0.10, 0.085, 0.045), tuple(map(tuple, R))),  # palm
            *fingers,
            Ellipsoid(t(sh + (s * 0.02, 0.04, 0.02)), (0.15, 0.12, 0.15)),  # shoulder pad
        ], k=0.04)
        hp, kn, an, to = (J[f"{side}_{n}"] for n in ("hip", "knee", "ankle", "toe"))
        toes = []
        for dx in (-0.065, 0.0, 0.065):
            base = to + np.array([dx, -0.01, 0.04])
            tip = base + np.array([1.2 * dx, -0.03, -0.12])
            toes.append(RoundCone(t(base), t(tip), 0.042, 0.018))
        leg = Union([
            RoundCone(t(hp + (0, 0.05, 0)), t(kn), 0.17, 0.125),             # thigh
            Ellipsoid(t(kn + (s * 0.005, 0.01, -0.04)), (0.11, 0.10, 0.09)),   # knee cap
            RoundCone(t(kn), t(0.6 * kn + 0.4 * an), 0.12, 0.125),           # calf
            RoundCone(t(0.6 * kn + 0.4 * an), t(an), 0.125, 0.085),          # shin
            Ellipsoid(t(0.5 * (an + to) + (0, -0.04, 0.0)), (0.12, 0.065, 0.18)),  # foot
            *toes,
        ], k=0.045)
        parts += [arm, leg]
    return Union(parts, k=0.05)


_ARMADILLO_BONES = {
    "paper": [
        ("torso", "pelvis", "neck"),
        ("head", "neck", "head"),
        ("left_arm", "l_shoulder", "l_wrist"),
        ("right_arm", "r_shoulder", "r_wrist"),
        ("left_leg", "l_hip", "l_ankle"),
        ("right_leg", "r_hip", "r_ankle"),
    ],
    "full": [
        ("torso", "pelvis", "neck"),
        ("head", "neck", "head"),
        ("left_upper_arm", "l_shoulder", "l_elbow"),
        ("left_forearm", "l_elbow", "l_wrist"),
        ("right_upper_arm", "r_shoulder", "r_elbow"),
        ("right_forearm", "r_elbow", "r_wrist"),
        ("left_thigh", "l_hip", "l_knee"),
        ("left_shin", "l_knee", "l_ankle"),
        ("right_thigh", "r_hip", "r_knee"),
        ("right_shin", "r_knee", "r_ankle"),
        ("tail", "tail_root", "tail_tip"),
    ],
}


def _skeleton(joints: dict, bones):
    names = []
    for _, a, b in bones:
        for n in (a, b):
            if n not in names:
                names.append(n)
    C = np.array([joints[n] for n in names], dtype=np.float64)
    BE = np.array([[names.index(a), names.index(b)] for _, a, b in bones], dtype=np.int64)
    return C, BE, [b[0] for b in bones], names


@functools.lru_cache(maxsize=2)
def _dense(kind: str):
    """The marching-cubes mesh of a character (shared by all vertex counts)."""
    if kind == "armadillo":
        node, h = _armadillo_shape(), 0.014
    elif kind == "hand":
        node, h = _hand_shape(), _HAND_GRID
    else:  # pragma: no cover
        raise ValueError(kind)
    V, F = im.polygonize(node, h)
    V, F = im.largest_component(V, F)
    V.setflags(write=False)
    F.setflags(write=False)
    return V, F


@functools.lru_cache(maxsize=8)
def _surface(kind: str, n_vertices: int):
    V, F = _dense(kind)
    V, F = im.to_vertex_count(V, F, n_vertices)
    V.setflags(write=False)
    F.setflags(write=False)
    return V, F


def _check_n(n_vertices, default):
    if n_vertices is None:
        return default
    if isinstance(n_vertices, bool) or not isinstance(n_vertices, (int, np.integer)):
        raise TypeError(f"n_vertices must be an int or None, got {n_vertices!r}")
    n = int(n_vertices)
    if n < 500 or n > 100_000:
        raise ValueError(f"n_vertices must lie in [500, 100000], got {n}")
    return n


def armadillo_like(n_vertices: int | None = None, *, bones: str = "full") -> Model:
    """An Armadillo-like humanoid, +Y up, facing -Z, about 2.2 units tall (feet at y=0).

    Parameters
    ----------
    n_vertices : exact vertex count (faces = 2 n - 4); default 5,000.  The
        paper's sizes are 5,103 (Table 1) and 5,406 (its Armadillo).
    bones : ``"paper"`` -- six bones (torso, head, left_arm, right_arm,
        left_leg, right_leg; the tail belongs to the torso), or ``"full"`` --
        eleven bones, with elbows, knees and a tail bone.

    The surface is the same for both variants; only the skeleton differs.
    W is left ``None`` (automatic weights are computed elsewhere).
    """
    if bones not in _ARMADILLO_BONES:
        raise ValueError(f"bones must be one of {sorted(_ARMADILLO_BONES)}, got {bones!r}")
    n = _check_n(n_vertices, ARMADILLO_DEFAULT_VERTICES)
    V, F = _surface("armadillo", n)
    C, BE, names, _ = _skeleton(_armadillo_joints(), _ARMADILLO_BONES[bones])
    return Model(V=V.copy(), F=F.copy(), C=C, BE=BE, W=None, bone_names=names,
                 name=f"armadillo_like_{bones}_{n}")


# =========================================================================== hand
_FINGERS = ("thumb", "index", "middle", "ring", "pinky")
_HAND_GRID = 0.008
_FINGER_R = 0.085          # finger radius at the base (width 0.17)
_FINGER_GAP = 0.018        # ~ a tenth of a finger width
_FINGER_LEN = {"index": (0.40, 0.25, 0.20), "middle": (0.44, 0.28, 0.21),
               "ring": (0.41, 0.26, 0.20), "pinky": (0.32, 0.20, 0.17)}
_FINGER_RAD = {"index": 1.0, "middle": 1.02, "ring": 0.97, "pinky": 0.86}


def _hand_joints():
    """Joints: wrist, palm (knuckle line centre), and per finger 4 joints."""
    J = {"wrist": (0.0, 0.0, 0.0), "palm": (0.0, 0.78, 0.0)}
    # four fingers along +Y, side by side in X with a small gap; base on an arc
    order = ("index", "middle", "ring", "pinky")
    radii = [_FINGER_R * _FINGER_RAD[f] for f in order]
    # centres so that neighbouring (base) surfaces are _FINGER_GAP apart
    xs = [0.0]
    for i in range(1, 4):
        xs.append(xs[-1] - (radii[i - 1] + radii[i] + _FINGER_GAP))
    xs = np.array(xs) - np.mean(xs) + 0.04
    base_y = {"index": 0.80, "middle": 0.83, "ring": 0.80, "pinky": 0.74}
    for f, x, r in zip(order, xs, radii):
        y0 = base_y[f]
        l1, l2, l3 = _FINGER_LEN[f]
        # fingers slightly bent toward the palm side (+Z) and tapering
        J[f"{f}_0"] = (float(x), y0, 0.0)
        J[f"{f}_1"] = (float(x), y0 + l1, 0.015)
        J[f"{f}_2"] = (float(x), y0 + l1 + l2, 0.035)
        J[f"{f}_3"] = (float(x), y0 + l1 + l2 + l3 - 0.6 * r, 0.055)
    # thumb on the index side (+X), starting low on the palm, pointing up-out and forward
    J["thumb_0"] = (0.22, 0.22, 0.05)
    J["thumb_1"] = (0.40, 0.46, 0.11)
    J["thumb_2"] = (0.50, 0.68, 0.15)
    J["thumb_3"] = (0.56, 0.86, 0.17)
    return J


def _finger_radius_profile(f):
    r = _FINGER_R * _FINGER_RAD[f]
    return (r, 0.96 * r, 0.92 * r, 0.88 * r)


def _hand_shape():
    J = {k: np.asarray(v, float) for k, v in _hand_joints().items()}
    t = lambda v: tuple(float(x) for x in v)  # noqa: E731
    xs = [J[f"{f}_0"][0] for f in ("index", "middle", "ring", "pinky")]
    half_w = (max(xs) - min(xs)) / 2 + _FINGER_R * 1.05
    cx = (max(xs) + min(xs)) / 2
    palm = Union([
        Ellipsoid((cx, 0.45, -0.01), (half_w, 0.42, 0.12)),                 # palm body
        RoundCone((cx - 0.10, 0.74, -0.01), (cx + 0.13, 0.76, -0.01), 0.11, 0.11),  # knuckle ridge
        Ellipsoid((cx, 0.02, -0.01), (0.23, 0.15, 0.10)),                   # wrist
        RoundCone((cx, -0.05, -0.01), (cx, -0.30, -0.01), 0.20, 0.19),      # forearm stub
        Ellipsoid((0.15, 0.28, 0.05), (0.16, 0.17, 0.10)),                  # thenar pad
        Ellipsoid((cx - 0.22, 0.30, 0.04), (0.12, 0.22, 0.09)),             # hypothenar pad
    ], k=0.08)
    parts, ks = [], []
    for f in _FINGERS:
        r = _finger_radius_profile(f) if f != "thumb" else (0.10, 0.095, 0.088, 0.08)
        segs = [RoundCone(t(J[f"{f}_{i}"]), t(J[f"{f}_{i + 1}"]), r[i], r[i + 1]) for i in range(3)]
        if f != "thumb":
            # proximal phalanx continues into the palm a little (knuckle)
            segs.insert(0, RoundCone(t(J[f"{f}_0"] - (0, 0.12, 0.01)), t(J[f"{f}_0"]), r[0] * 1.02, r[0]))
            parts.append(Union(segs, k=0.02))
            ks.append(0.03)
        else:
            segs.insert(0, RoundCone(t(J["thumb_0"] + (-0.10, -0.08, -0.03)), t(J["thumb_0"]), 0.12, 0.11))
            parts.append(Union(segs, k=0.03))
            ks.append(0.07)
    # each finger blends with the palm only: neighbouring fingers never blend
    return Fan(palm, parts, ks)


_HAND_BONES = [("palm", "wrist", "palm")] + [
    (f"{f}_{i}", f"{f}_{i - 1}", f"{f}_{i}") for f in _FINGERS for i in (1, 2, 3)
]


def hand_like(n_vertices: int | None = None) -> Model:
    """A hand: palm facing +Z, fingers along +Y, thumb on the +X side.

    Five fingers close together (gaps ~ a tenth of a finger width, never
    touching); 16 bones: ``palm`` (wrist -> knuckle line) then
    ``thumb_1..3``, ``index_1..3``, ``middle_1..3``, ``ring_1..3``,
    ``pinky_1..3`` (1 = proximal).  Default 6,000 vertices.
    """
    n = _check_n(n_vertices, HAND_DEFAULT_VERTICES)
    V, F = _surface("hand", n)
    C, BE, names, _ = _skeleton(_hand_joints(), _HAND_BONES)
    return Model(V=V.copy(), F=F.copy(), C=C, BE=BE, W=None, bone_names=names,
                 name=f"hand_like_{n}")


# =========================================================================== helpers
_ANATOMICAL_PARENT = {
    "head": "torso", "left_arm": "torso", "right_arm": "torso", "left_leg": "torso",
    "right_leg": "torso", "left_upper_arm": "torso", "right_upper_arm": "torso",
    "left_forearm": "left_upper_arm", "right_forearm": "right_upper_arm",
    "left_thigh": "torso", "right_thigh": "torso", "left_shin": "left_thigh",
    "right_shin": "right_thigh", "tail": "torso",
    **{f"{f}_1": "palm" for f in _FINGERS},
    **{f"{f}_{i}": f"{f}_{i - 1}" for f in _FINGERS for i in (2, 3)},
}


def bone_parents(model: Model) -> np.ndarray:
    """Parent bone index per bone (-1 for roots).

    Joint sharing decides first (libigl's ``directed_edge_parents``); a bone
    with no such parent takes its anatomical parent by name when the name is a
    built-in one (e.g. ``left_arm`` -> ``torso``, ``index_1`` -> ``palm``).
    """
    BE = np.asarray(model.BE, dtype=np.int64)
    P = -np.ones(len(BE), dtype=np.int64)
    for i, (a, _) in enumerate(BE):
        hit = np.nonzero(BE[:, 1] == a)[0]
        if len(hit):
            P[i] = int(hit[0])
    names = list(model.bone_names)
    for i in range(len(BE)):
        if P[i] < 0 and i < len(names) and names[i] in _ANATOMICAL_PARENT:
            par = _ANATOMICAL_PARENT[names[i]]
            if par in names:
                P[i] = names.index(par)
    return P


def nearest_bone(V, C, BE) -> np.ndarray:
    """Index of the Euclidean-nearest bone segment per point (for pictures)."""
    D, _ = point_segment_distances(np.asarray(V, float), C[BE[:, 0]], C[BE[:, 1]])
    return np.argmin(D, axis=1)


def write_model_pictures(out_dir="results/models") -> list[Path]:
    """Render both built-ins (front and side, coloured by nearest bone, skeleton overlaid)."""
    from ..render import render_meshes_grid  # matplotlib: only for pictures

    out_dir = Path(out_dir)
    out = []
    arm_p = armadillo_like(bones="paper")
    arm_f = armadillo_like(bones="full")

    out.append(render_meshes_grid(
        out_dir / "armadillo_like.png",
        [(arm_f.V, arm_f.F, {"vertex_labels": nearest_bone(arm_f.V, arm_f.C, arm_f.BE),
                             "skeleton": (arm_f.C, arm_f.BE)}, "full skeleton (11 bones)"),
         (arm_p.V, arm_p.F, {"vertex_labels": nearest_bone(arm_p.V, arm_p.C, arm_p.BE),
                             "skeleton": (arm_p.C, arm_p.BE)}, "paper skeleton (6 bones)"),
         (arm_f.V, arm_f.F, {}, "shaded")],
        views=("front", "side"), ncols=3, size=(1500, 430),
        title=f"armadillo_like(): {arm_f.n_vertices} vertices, {len(arm_f.F)} triangles, "
              "colour = nearest bone"))
    hand = hand_like()
    out.append(render_meshes_grid(
        out_dir / "hand_like.png",
        [(hand.V, hand.F, {"vertex_labels": nearest_bone(hand.V, hand.C, hand.BE),
                           "skeleton": (hand.C, hand.BE)}, "16 bones"),
         # "front" = the palm side (+Z)
         (hand.V, hand.F, {}, "shaded")],
        views=("front", "side", "back"), ncols=2, size=(1200, 520), front=(0, 0, 1),
        title=f"hand_like(): {hand.n_vertices} vertices, {len(hand.F)} triangles, "
              "colour = nearest bone"))
    return out


if __name__ == "__main__":  # python -m primo.models.characters [out_dir]
    for p in write_model_pictures(sys.argv[1] if len(sys.argv) > 1 else "results/models"):
        print(p)


# ----------------------------------------------------------------------------- a synthetic chain

def uv_sphere(resolution: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Closed UV sphere of radius 1: ``2 r (r - 1) + 2`` vertices, ``4 r (r - 1)`` triangles, outward normals.

    Parameters
    ----------
    resolution : int, >= 3
        Rings between the poles and segments around are ``resolution`` and ``2 resolution``.

    Returns
    -------
    V : (m, 3) float64, F : (f, 3) int64
    """
    r = int(resolution)
    if r < 3:
        raise ValueError(f"resolution must be >= 3, got {resolution}")
    theta = np.pi * np.arange(1, r) / r                  # polar angles of the rings
    phi = 2 * np.pi * np.arange(2 * r) / (2 * r)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), st * np.sin(phi), np.broadcast_to(ct, (r - 1, 2 * r))], axis=-1).reshape(-1, 3)
    V = np.vstack([[0, 0, 1.0], ring, [0, 0, -1.0]])
    s = 2 * r
    north, south = 0, V.shape[0] - 1
    idx = 1 + np.arange((r - 1) * s).reshape(r - 1, s)
    nxt = np.roll(idx, -1, axis=1)
    faces = [np.column_stack([np.full(s, north), idx[0], nxt[0]])]
    a, b, c, d = idx[:-1], nxt[:-1], idx[1:], nxt[1:]
    faces += [np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)]
    faces += [np.column_stack([idx[-1], np.full(s, south), nxt[-1]])]
    return V, np.vstack(faces).astype(np.int64)


def capsule_model(
    resolution: int = 20, n_bones: int = 6, length: float = 4.0, blend: float = 0.35
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sphere stretched along z into a limb-like capsule, with ``n_bones`` bones in a chain along it.

    Weights are Gaussians of the distance along z to each bone's centre,
    normalised to sum to 1, so that every bone dominates one slab.

    Returns
    -------
    V : (m, 3) float64, F : (f, 3) int64, W : (m, n_bones) float64
    """
    V, F = uv_sphere(resolution)
    V = V * np.array([1.0, 0.8, length / 2])
    z = V[:, 2]
    centres = (np.arange(n_bones) + 0.5) / n_bones * length - length / 2
    W = np.exp(-(((z[:, None] - centres[None]) / (blend * length / n_bones)) ** 2))
    W /= W.sum(axis=1, keepdims=True)
    return V, F, W
