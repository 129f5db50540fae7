"""Skeletal skinning baselines: linear blend skinning (LBS) and dual quaternion skinning (DQS).

Both take the same pose as the rest of the project: one rigid transform per
bone, ``x' = R_b x + t_b`` in world coordinates, ``R`` (b, 3, 3) and ``t``
(b, 3), and skinning weights ``W`` (n, b) whose rows sum to 1.

DQS (Kavan, Collins, Zara, O'Sullivan, "Skinning with dual quaternions", 2007):
each bone's transform becomes a unit dual quaternion ``q_r + eps q_d`` with
``q_d = 1/2 (0, t) q_r``; per vertex the dual quaternions are blended with the
weights, each first flipped onto the hemisphere of the vertex's
largest-weight bone (antipodality), then normalised by the real part's norm,
and the rigid transform they represent is applied. Quaternions are stored
(w, x, y, z) internally. Everything is vectorised over vertices.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from primo.errors import InputError

__all__ = ["lbs", "dqs", "pose_dual_quaternions"]


def _check(V, W, R, t):
    V = np.asarray(V, dtype=np.float64)
    W = np.asarray(W, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError(f"skinning: points must be (n, 3), got {V.shape}")
    if R.ndim != 3 or R.shape[1:] != (3, 3) or t.shape != (R.shape[0], 3):
        raise InputError(f"skinning: pose must be R (b, 3, 3) and t (b, 3), got {R.shape} and {t.shape}")
    if W.shape != (V.shape[0], R.shape[0]):
        raise InputError(f"skinning: weights must be ({V.shape[0]}, {R.shape[0]}), got {W.shape}")
    return V, W, R, t


def lbs(V: np.ndarray, W: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear blend skinning: ``v' = sum_b w_b (R_b v + t_b)``.

    Parameters
    ----------
    V : (n, 3) rest points, W : (n, b) weights, R : (b, 3, 3), t : (b, 3)

    Returns
    -------
    (n, 3) deformed points
    """
    V, W, R, t = _check(V, W, R, t)
    # blend the 3x4 matrices first: n x 12 instead of n x b x 3
    A = np.einsum("nb,bij->nij", W, R)
    return np.einsum("nij,nj->ni", A, V) + W @ t


def pose_dual_quaternions(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit dual quaternions of rigid transforms: real parts (b, 4) and dual parts (b, 4), (w, x, y, z)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    q = Rotation.from_matrix(R).as_quat()  # (x, y, z, w)
    qr = np.concatenate([q[:, 3:], q[:, :3]], axis=1)
    # q_d = 1/2 (0, t) * q_r
    w, v = qr[:, 0], qr[:, 1:]
    qd = 0.5 * np.concatenate([(-(t * v).sum(1))[:, None], w[:, None] * t + np.cross(t, v)], axis=1)
    return qr, qd


def dqs(V: np.ndarray, W: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Dual quaternion skinning of points ``V`` with weights ``W`` and a pose ``(R, t)``.

    Parameters
    ----------
    V : (n, 3) rest points, W : (n, b) weights, R : (b, 3, 3), t : (b, 3)

    Returns
    -------
    (n, 3) deformed points. A vertex whose bones all move alike moves by
    exactly that rigid motion.
    """
    V, W, R, t = _check(V, W, R, t)
    qr, qd = pose_dual_quaternions(R, t)
    # antipodality: flip every bone's quaternion onto the hemisphere of the
    # vertex's dominant bone (>= 0 keeps a 180-degree pair on one side)
    pivot = np.argmax(W, axis=1)
    sign = np.where(qr[pivot] @ qr.T >= 0.0, 1.0, -1.0)  # (n, b)
    Ws = W * sign
    br = Ws @ qr
    bd = Ws @ qd
    norm = np.linalg.norm(br, axis=1)
    if (norm < 1e-12).any():
        raise InputError("dqs: blended rotation vanishes at some vertex (weights or pose degenerate)")
    br /= norm[:, None]
    bd /= norm[:, None]
    w, r = br[:, :1], br[:, 1:]
    wd, d = bd[:, :1], bd[:, 1:]
    # rotation of v by the unit quaternion (w, r): v + 2 r x (r x v + w v)
    Vr = V + 2.0 * np.cross(r, np.cross(r, V) + w * V)
    # translation 2 (q_d conj(q_r)).vec (the part of the blended q_d along q_r
    # that makes it non-unit contributes nothing to this expression)
    T = 2.0 * (w * d - wd * r + np.cross(r, d))
    return Vr + T
