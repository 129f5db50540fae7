"""Compiled (numba) loops of the coupling energy, its gradient, geometric stiffness and Gauss-Newton blocks.

The same quantities as the numpy reference in :class:`primo.energy.CouplingEnergy` (which stays the
oracle of the tests), computed face by face and cell by cell: numpy's batched 3x3 products call BLAS
once per small matrix, a loop does them in registers. Every function takes the precomputed arrays of
a :class:`~primo.energy.CouplingEnergy` and is compiled on first use; ``cache=True`` keeps the machine
code on disk (numba's ``__pycache__`` beside this file, or ``$NUMBA_CACHE_DIR``), so only the first run
on a machine pays the compilation.

Notation as in :mod:`primo.energy`: ``n`` cells, ``m`` coupled faces, ``s`` soft points; flat corner
indices ``8 * cell + corner`` into the cells' eight corners; ``scale`` and ``sscale`` the coupling and
soft weights.
"""
from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError as exc:  # numba is a dependency; say what to do rather than fail deep inside a solve
    raise ImportError("primo.assembly needs numba (pip install 'numba>=0.68'); "
                      "or pass compiled=False to CouplingEnergy for the numpy path") from exc

_jit = numba.njit(cache=True, nogil=True, boundscheck=False)
_inline = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")  # 3x3 helpers of the loops


@_jit
def value_gradient(R, t, centres, a, idx_i, idx_j, mass, scale, sc, sq, targets, sscale, want_grad, geometric):
    """Energy and, on request, gradient and geometric stiffness of cell motions.

    Parameters
    ----------
    R : (n, 3, 3) float64
    t : (n, 3) float64
    centres : (n, 3) float64
        Rest cell centres.
    a : (8, 3) float64
        Corner offsets from a cell centre.
    idx_i, idx_j : (4 m,) int64
        Flat corner index of every face corner on its lower and upper cell.
    mass : (4, 4) float64
        Bilinear mass matrix of the unit square.
    scale : float
    sc : (s,) int64
        Cell of every soft point.
    sq : (s, 3) float64
        Soft points' lever arms from their cell centre.
    targets : (s, 3) float64
    sscale : (s,) float64
        Each soft point's factor ``lambda_q / (s h^2)``.
    want_grad, geometric : bool
        Compute the gradient; the geometric stiffness too.

    Returns
    -------
    E : float
    g : (n, 6) float64
        Gradient w.r.t. ``(w_i, v_i)`` (zeros unless ``want_grad``).
    K : (n, 3, 3) float64
        Geometric stiffness rotation blocks (zeros unless ``geometric``).
    """
    n = R.shape[0]
    m = idx_i.shape[0] // 4
    b = np.empty((8 * n, 3))
    X = np.empty((8 * n, 3))
    for i in range(n):
        for c in range(8):
            for r in range(3):
                v = R[i, r, 0] * a[c, 0] + R[i, r, 1] * a[c, 1] + R[i, r, 2] * a[c, 2]
                b[8 * i + c, r] = v
                X[8 * i + c, r] = v + centres[i, r] + t[i, r]
    U = np.zeros((8 * n, 3))
    d = np.empty((4, 3))
    E = 0.0
    two = 2.0 * scale
    for f in range(m):
        for k in range(4):
            p, q = idx_i[4 * f + k], idx_j[4 * f + k]
            for r in range(3):
                d[k, r] = X[p, r] - X[q, r]
        for k in range(4):
            p, q = idx_i[4 * f + k], idx_j[4 * f + k]
            for r in range(3):
                md = mass[k, 0] * d[0, r] + mass[k, 1] * d[1, r] + mass[k, 2] * d[2, r] + mass[k, 3] * d[3, r]
                E += d[k, r] * md
                if want_grad:
                    U[p, r] += two * md
                    U[q, r] -= two * md
    E *= scale
    g = np.zeros((n, 6))
    K = np.zeros((n, 3, 3))
    if want_grad:
        for i in range(n):
            for c in range(8):
                u0, u1, u2 = U[8 * i + c, 0], U[8 * i + c, 1], U[8 * i + c, 2]
                b0, b1, b2 = b[8 * i + c, 0], b[8 * i + c, 1], b[8 * i + c, 2]
                g[i, 0] += b1 * u2 - b2 * u1
                g[i, 1] += b2 * u0 - b0 * u2
                g[i, 2] += b0 * u1 - b1 * u0
                g[i, 3] += u0
                g[i, 4] += u1
                g[i, 5] += u2
                if geometric:
                    K[i, 0, 0] += u0 * b0
                    K[i, 0, 1] += u0 * b1
                    K[i, 0, 2] += u0 * b2
                    K[i, 1, 0] += u1 * b0
                    K[i, 1, 1] += u1 * b1
                    K[i, 1, 2] += u1 * b2
                    K[i, 2, 0] += u2 * b0
                    K[i, 2, 1] += u2 * b1
                    K[i, 2, 2] += u2 * b2
    s = sc.shape[0]
    for k in range(s):
        i = sc[k]
        bs = np.empty(3)
        rr = np.empty(3)
        for r in range(3):
            bs[r] = R[i, r, 0] * sq[k, 0] + R[i, r, 1] * sq[k, 1] + R[i, r, 2] * sq[k, 2]
            rr[r] = bs[r] + centres[i, r] + t[i, r] - targets[k, r]
        E += sscale[k] * (rr[0] * rr[0] + rr[1] * rr[1] + rr[2] * rr[2])
        if want_grad:
            tw = 2.0 * sscale[k]
            g[i, 0] += tw * (bs[1] * rr[2] - bs[2] * rr[1])
            g[i, 1] += tw * (bs[2] * rr[0] - bs[0] * rr[2])
            g[i, 2] += tw * (bs[0] * rr[1] - bs[1] * rr[0])
            for r in range(3):
                g[i, 3 + r] += tw * rr[r]
            if geometric:
                for r in range(3):
                    for c in range(3):
                        K[i, r, c] += tw * rr[r] * bs[c]
    if geometric:
        for i in range(n):
            # sym(sum u b^T) - (sum u . b) I; the trace of the unsymmetrised sum is sum u . b
            tr = K[i, 0, 0] + K[i, 1, 1] + K[i, 2, 2]
            for r in range(3):
                for c in range(r + 1, 3):
                    v = 0.5 * (K[i, r, c] + K[i, c, r])
                    K[i, r, c] = v
                    K[i, c, r] = v
                K[i, r, r] -= tr
    return E, g, K


@_inline
def _add_block(B, C, bp, bq, cnt, transpose, f):
    """``B += f * [[tr(C) I - C', [bp]x], [-[bq]x, cnt I]]`` with ``C' = C^T`` if ``transpose`` else ``C``."""
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    for r in range(3):
        for c in range(3):
            v = C[c, r] if transpose else C[r, c]
            B[r, c] -= f * v
        B[r, r] += f * tr
        B[3 + r, 3 + r] += f * cnt
    # upper right [bp]x
    B[0, 4] -= f * bp[2]
    B[0, 5] += f * bp[1]
    B[1, 3] += f * bp[2]
    B[1, 5] -= f * bp[0]
    B[2, 3] -= f * bp[1]
    B[2, 4] += f * bp[0]
    # lower left -[bq]x
    B[4, 0] -= f * bq[2]
    B[5, 0] += f * bq[1]
    B[3, 1] += f * bq[2]
    B[5, 1] -= f * bq[0]
    B[3, 2] -= f * bq[1]
    B[4, 2] += f * bq[0]


@_inline
def _rcrt(Ra, C, Rb, out):
    """out = Ra C Rb^T for 3x3 matrices."""
    tmp = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            tmp[r, c] = Ra[r, 0] * C[0, c] + Ra[r, 1] * C[1, c] + Ra[r, 2] * C[2, c]
    for r in range(3):
        for c in range(3):
            out[r, c] = tmp[r, 0] * Rb[c, 0] + tmp[r, 1] * Rb[c, 1] + tmp[r, 2] * Rb[c, 2]


@_jit
def gn_blocks(R, Ksum, asum, count, fi, fj, Kij, abar_i, abar_j, scale, sc, sq, sscale):
    """Gauss-Newton blocks: per-cell diagonal (n, 6, 6) and per-face (i, j) block (m, 6, 6).

    Parameters
    ----------
    R : (n, 3, 3) float64
    Ksum : (n, 3, 3), asum : (n, 3), count : (n,) float64
        Per-cell sums over its faces of the lever arms' second moments, mean lever arms, and faces.
    fi, fj : (m,) int64
        The lower and upper cell of every face.
    Kij : (m, 3, 3), abar_i, abar_j : (m, 3) float64
        Per-face cross moments and mean lever arms.
    scale : float
    sscale : (s,) float64
        Each soft point's factor ``lambda_q / (s h^2)``.
    sc : (s,) int64, sq : (s, 3) float64
        Soft points' cells and lever arms.
    """
    n, m = R.shape[0], fi.shape[0]
    D = np.zeros((n, 6, 6))
    O = np.zeros((m, 6, 6))
    C = np.empty((3, 3))
    bp = np.empty(3)
    bq = np.empty(3)
    two = 2.0 * scale
    for i in range(n):
        _rcrt(R[i], Ksum[i], R[i], C)
        for r in range(3):
            bp[r] = R[i, r, 0] * asum[i, 0] + R[i, r, 1] * asum[i, 1] + R[i, r, 2] * asum[i, 2]
        _add_block(D[i], C, bp, bp, count[i], False, two)
    for f in range(m):
        i, j = fi[f], fj[f]
        _rcrt(R[i], Kij[f], R[j], C)
        for r in range(3):
            bp[r] = R[i, r, 0] * abar_i[f, 0] + R[i, r, 1] * abar_i[f, 1] + R[i, r, 2] * abar_i[f, 2]
            bq[r] = R[j, r, 0] * abar_j[f, 0] + R[j, r, 1] * abar_j[f, 1] + R[j, r, 2] * abar_j[f, 2]
        _add_block(O[f], C, bp, bq, 1.0, True, -two)
    for k in range(sc.shape[0]):
        i = sc[k]
        for r in range(3):
            bp[r] = R[i, r, 0] * sq[k, 0] + R[i, r, 1] * sq[k, 1] + R[i, r, 2] * sq[k, 2]
        for r in range(3):
            for c in range(3):
                C[r, c] = bp[r] * bp[c]
        _add_block(D[i], C, bp, bp, 1.0, False, 2.0 * sscale[k])
    return D, O


@_jit
def extrapolate_rotations(R1, R0):
    """``P(R1 R0^T R1)`` per cell, (n, 3, 3), with ``P`` one Newton-Schulz polar step ``X (3 I - X^T X) / 2``.

    Parameters
    ----------
    R1, R0 : (n, 3, 3) float64
        The last two frames' rotations.
    """
    n = R1.shape[0]
    out = np.empty((n, 3, 3))
    D = np.empty((3, 3))
    X = np.empty((3, 3))
    G = np.empty((3, 3))
    for i in range(n):
        for r in range(3):
            for c in range(3):
                D[r, c] = R1[i, r, 0] * R0[i, c, 0] + R1[i, r, 1] * R0[i, c, 1] + R1[i, r, 2] * R0[i, c, 2]
        for r in range(3):
            for c in range(3):
                X[r, c] = D[r, 0] * R1[i, 0, c] + D[r, 1] * R1[i, 1, c] + D[r, 2] * R1[i, 2, c]
        for r in range(3):
            for c in range(3):
                G[r, c] = -0.5 * (X[0, r] * X[0, c] + X[1, r] * X[1, c] + X[2, r] * X[2, c])
            G[r, r] += 1.5
        for r in range(3):
            for c in range(3):
                out[i, r, c] = X[r, 0] * G[0, c] + X[r, 1] * G[1, c] + X[r, 2] * G[2, c]
    return out


@_inline
def _put_block(data, s, C, bp, bq, cnt, transpose, f):
    """``data[s] += f * [[tr(C) I - C', [bp]x], [-[bq]x, cnt I]]``, ``C' = C^T`` if ``transpose`` else ``C``
    (:func:`_add_block` on a slot of the BSR data, written entry by entry: no views, no temporaries)."""
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    for r in range(3):
        for c in range(3):
            v = C[c, r] if transpose else C[r, c]
            data[s, r, c] -= f * v
        data[s, r, r] += f * tr
        data[s, 3 + r, 3 + r] += f * cnt
    data[s, 0, 4] -= f * bp[2]
    data[s, 0, 5] += f * bp[1]
    data[s, 1, 3] += f * bp[2]
    data[s, 1, 5] -= f * bp[0]
    data[s, 2, 3] -= f * bp[1]
    data[s, 2, 4] += f * bp[0]
    data[s, 4, 0] -= f * bq[2]
    data[s, 5, 0] += f * bq[1]
    data[s, 3, 1] += f * bq[2]
    data[s, 5, 1] -= f * bq[0]
    data[s, 3, 2] -= f * bq[1]
    data[s, 4, 2] += f * bq[0]


@_inline
def _set_block(data, s, C, bp, bq, cnt, transpose, f):
    """``data[s] = f * [[tr(C) I - C', [bp]x], [-[bq]x, cnt I]]``, every entry written (the zeros too); the
    same values, to the bit, as :func:`_put_block` into a cleared slot."""
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    for r in range(3):
        for c in range(3):
            v = C[c, r] if transpose else C[r, c]
            data[s, r, c] = -f * v
            data[s, 3 + r, 3 + c] = 0.0
        data[s, r, r] += f * tr
        data[s, 3 + r, 3 + r] = f * cnt
    data[s, 0, 3] = 0.0
    data[s, 0, 4] = -f * bp[2]
    data[s, 0, 5] = f * bp[1]
    data[s, 1, 3] = f * bp[2]
    data[s, 1, 4] = 0.0
    data[s, 1, 5] = -f * bp[0]
    data[s, 2, 3] = -f * bp[1]
    data[s, 2, 4] = f * bp[0]
    data[s, 2, 5] = 0.0
    data[s, 3, 0] = 0.0
    data[s, 3, 1] = f * bq[2]
    data[s, 3, 2] = -f * bq[1]
    data[s, 4, 0] = -f * bq[2]
    data[s, 4, 1] = 0.0
    data[s, 4, 2] = f * bq[0]
    data[s, 5, 0] = f * bq[1]
    data[s, 5, 1] = -f * bq[0]
    data[s, 5, 2] = 0.0


@_inline
def _rcrt_into(R, i, C, k, j, tmp, out):
    """out = R[i] C[k] R[j]^T (3x3), through the 3x3 buffer ``tmp``."""
    for r in range(3):
        for c in range(3):
            tmp[r, c] = R[i, r, 0] * C[k, 0, c] + R[i, r, 1] * C[k, 1, c] + R[i, r, 2] * C[k, 2, c]
    for r in range(3):
        for c in range(3):
            out[r, c] = tmp[r, 0] * R[j, c, 0] + tmp[r, 1] * R[j, c, 1] + tmp[r, 2] * R[j, c, 2]


@_jit
def gn_bsr(R, Ksum, asum, count, fi, fj, Kij, abar_i, abar_j, scale, sc, sq, sscale,
           fmap, ff, diag_slot, off_slot, offT_slot, nblocks, K, add_K, out):
    """The free cells' Gauss-Newton matrix written straight into BSR block data (nblocks, 6, 6).

    The same blocks as :func:`gn_blocks` restricted to the free cells (``D[free]``, ``O[ff]``) and placed
    as :meth:`primo.linalg.BlockPattern.fill_bsr` places them, without the two intermediate arrays over
    every cell and face.

    Parameters
    ----------
    R ... sscale
        As :func:`gn_blocks`.
    fmap : (n,) int64
        Free index of every cell, -1 for a handle cell.
    ff : (p,) int64
        Faces whose two cells are both free, in the pattern's pair order.
    diag_slot : (nf,) int64, off_slot, offT_slot : (p,) int64
        Where each free cell's diagonal block, each pair's (i, j) block and its transpose land.
    nblocks : int
    K : (nf, 3, 3) float64
        Added to the rotation-rotation part of the diagonal blocks when ``add_K`` (the geometric stiffness).
    add_K : bool
    out : (nblocks, 6, 6) float64, or any other shape
        Written into and returned when it has the data's shape (a buffer kept from call to call: a fresh
        array of tens of megabytes costs its page faults every time, as much as the assembly); else a new
        array is returned.
    """
    # every block is written whole below (each slot once: the pattern's pairs are distinct), so no clearing
    # pass over the tens of megabytes first
    if out.shape[0] == nblocks and out.shape[1] == 6 and out.shape[2] == 6:
        data = out
    else:
        data = np.empty((nblocks, 6, 6))
    C = np.empty((3, 3))
    tmp = np.empty((3, 3))
    bp = np.empty(3)
    bq = np.empty(3)
    two = 2.0 * scale
    _gn_diagonal(R, Ksum, asum, count, scale, sc, sq, sscale, fmap, diag_slot, K, add_K, data)
    for q in range(ff.shape[0]):
        f = ff[q]
        i, j = fi[f], fj[f]
        _rcrt_into(R, i, Kij, f, j, tmp, C)
        for r in range(3):
            bp[r] = R[i, r, 0] * abar_i[f, 0] + R[i, r, 1] * abar_i[f, 1] + R[i, r, 2] * abar_i[f, 2]
            bq[r] = R[j, r, 0] * abar_j[f, 0] + R[j, r, 1] * abar_j[f, 1] + R[j, r, 2] * abar_j[f, 2]
        _set_block(data, off_slot[q], C, bp, bq, 1.0, True, -two)
        _set_block(data, offT_slot[q], C, bq, bp, 1.0, False, -two)  # its transpose, the same values to the bit
    return data


@_inline
def _gn_diagonal(R, Ksum, asum, count, scale, sc, sq, sscale, fmap, diag_slot, K, add_K, data):
    """The free cells' diagonal blocks (faces, soft points and ``K`` if ``add_K``) into ``data[diag_slot]``."""
    C = np.empty((3, 3))
    tmp = np.empty((3, 3))
    bp = np.empty(3)
    two = 2.0 * scale
    for i in range(R.shape[0]):
        k = fmap[i]
        if k < 0:
            continue
        sd = diag_slot[k]
        _rcrt_into(R, i, Ksum, i, i, tmp, C)
        for r in range(3):
            bp[r] = R[i, r, 0] * asum[i, 0] + R[i, r, 1] * asum[i, 1] + R[i, r, 2] * asum[i, 2]
        _set_block(data, sd, C, bp, bp, count[i], False, two)
        if add_K:
            for r in range(3):
                for c in range(3):
                    data[sd, r, c] += K[k, r, c]
    for s in range(sc.shape[0]):
        i = sc[s]
        k = fmap[i]
        if k < 0:
            continue
        for r in range(3):
            bp[r] = R[i, r, 0] * sq[s, 0] + R[i, r, 1] * sq[s, 1] + R[i, r, 2] * sq[s, 2]
        for r in range(3):
            for c in range(3):
                C[r, c] = bp[r] * bp[c]
        _put_block(data, diag_slot[k], C, bp, bp, 1.0, False, 2.0 * sscale[s])


@_jit
def gn_pairs(R, Ksum, asum, count, fi, fj, Kij, abar_i, abar_j, scale, sc, sq, sscale, fmap, ff, K, add_K, D, Q):
    """The free cells' Gauss-Newton matrix as :class:`primo.linalg.PairMatrix` arrays, written into ``D`` and
    ``Q``: the diagonal blocks as :func:`gn_bsr` makes them, and each coupled pair's block as its 15
    parameters, a third of the bytes.

    Parameters
    ----------
    R ... ff, K, add_K
        As :func:`gn_bsr`.
    D : (nf, 6, 6) float64
        Written with the free cells' diagonal blocks.
    Q : (p, 15) float64
        Written with pair ``q``'s ``(C, p, q)``: ``C = R_i K_f R_j^T`` row by row, ``p = R_i abar_i``,
        ``q = R_j abar_j`` of its face ``f = ff[q]`` between cells ``i = fi[f]`` and ``j = fj[f]``. Its
        block is then ``f [[tr(C) I - C^T, [p]x], [-[q]x, I]]`` with ``f = -2 scale``, the block
        :func:`gn_bsr` writes at ``off_slot[q]``.
    """
    _gn_diagonal(R, Ksum, asum, count, scale, sc, sq, sscale, fmap, np.arange(D.shape[0]), K, add_K, D)
    tmp = np.empty((3, 3))
    C = np.empty((3, 3))
    for q in range(ff.shape[0]):
        f = ff[q]
        i, j = fi[f], fj[f]
        _rcrt_into(R, i, Kij, f, j, tmp, C)
        for r in range(3):
            for c in range(3):
                Q[q, 3 * r + c] = C[r, c]
            Q[q, 9 + r] = R[i, r, 0] * abar_i[f, 0] + R[i, r, 1] * abar_i[f, 1] + R[i, r, 2] * abar_i[f, 2]
            Q[q, 12 + r] = R[j, r, 0] * abar_j[f, 0] + R[j, r, 1] * abar_j[f, 1] + R[j, r, 2] * abar_j[f, 2]


@_jit
def blocks_to_dense(data, s, li, lj):
    """Dense (6 s, 6 s) matrix of 6 x 6 blocks: ``data[k]`` on the diagonal at ``k < s``, then ``data[s + q]``
    at block (li[q], lj[q]) and ``data[s + p + q]`` at (lj[q], li[q]) for the p pairs (summed where repeated)."""
    p = li.shape[0]
    H = np.zeros((6 * s, 6 * s))
    for k in range(s):
        for r in range(6):
            for c in range(6):
                H[6 * k + r, 6 * k + c] += data[k, r, c]
    for q in range(p):
        a, b = 6 * li[q], 6 * lj[q]
        for r in range(6):
            for c in range(6):
                H[a + r, b + c] += data[s + q, r, c]
                H[b + r, a + c] += data[s + p + q, r, c]
    return H


@_jit
def rotate_pairs(r, Q, transpose):
    """Per free cell, both 3-vectors of ``r`` (6 nf,) times ``Q_k`` (``v^T Q``, i.e. ``Q^T v``) or, with
    ``transpose``, times ``Q_k^T`` (``Q v``): the preconditioner's change of frame, (6 nf,)."""
    nf = Q.shape[0]
    out = np.empty(6 * nf)
    for k in range(nf):
        for h in range(2):
            o = 6 * k + 3 * h
            for c in range(3):
                if transpose:
                    out[o + c] = Q[k, c, 0] * r[o] + Q[k, c, 1] * r[o + 1] + Q[k, c, 2] * r[o + 2]
                else:
                    out[o + c] = r[o] * Q[k, 0, c] + r[o + 1] * Q[k, 1, c] + r[o + 2] * Q[k, 2, c]
    return out


@_jit
def step_cells(R, t, free, d, alpha):
    """The state moved by ``alpha d``: ``R_i <- exp([alpha w_k]_x) R_i``, ``t_i <- t_i + alpha v_k`` for the
    free cells ``i = free[k]`` (``d[k] = (w_k, v_k)``), the others copied; new (n, 3, 3) and (n, 3) arrays.
    The exponential is Rodrigues' formula, with its series below a rotation angle of 1e-8 as in
    :func:`primo.energy.rodrigues`."""
    Rn = R.copy()
    tn = t.copy()
    E = np.empty((3, 3))
    for k in range(free.shape[0]):
        i = free[k]
        w0, w1, w2 = alpha * d[k, 0], alpha * d[k, 1], alpha * d[k, 2]
        th2 = w0 * w0 + w1 * w1 + w2 * w2
        th = np.sqrt(th2)
        if th < 1e-8:
            a = 1.0 - th2 / 6.0
            b = 0.5 - th2 / 24.0
        else:
            a = np.sin(th) / th
            b = (1.0 - np.cos(th)) / th2
        # exp = I + a [w]x + b [w]x^2, [w]x^2 = w w^T - th2 I
        E[0, 0] = 1.0 + b * (w0 * w0 - th2)
        E[1, 1] = 1.0 + b * (w1 * w1 - th2)
        E[2, 2] = 1.0 + b * (w2 * w2 - th2)
        E[0, 1] = -a * w2 + b * w0 * w1
        E[1, 0] = a * w2 + b * w0 * w1
        E[0, 2] = a * w1 + b * w0 * w2
        E[2, 0] = -a * w1 + b * w0 * w2
        E[1, 2] = -a * w0 + b * w1 * w2
        E[2, 1] = a * w0 + b * w1 * w2
        for r in range(3):
            for c in range(3):
                Rn[i, r, c] = E[r, 0] * R[i, 0, c] + E[r, 1] * R[i, 1, c] + E[r, 2] * R[i, 2, c]
            tn[i, r] = t[i, r] + alpha * d[k, 3 + r]
    return Rn, tn


@_jit
def relative_rotations(R, Rref):
    """``Q_k = R_k Rref_k^T`` for (k, 3, 3) stacks: the preconditioner's frame change since its factorisation."""
    Q = np.empty_like(R)
    for k in range(R.shape[0]):
        for r in range(3):
            for c in range(3):
                Q[k, r, c] = R[k, r, 0] * Rref[k, c, 0] + R[k, r, 1] * Rref[k, c, 1] + R[k, r, 2] * Rref[k, c, 2]
    return Q


@_inline
def _psd_jacobi(A, V, out, k):
    """``out[k]`` = the PSD projection of the symmetric 3 x 3 ``A`` (overwritten) by cyclic Jacobi, to
    rounding; ``V`` a 3 x 3 buffer."""
    for r in range(3):
        for c in range(3):
            V[r, c] = 1.0 if r == c else 0.0
    for sweep in range(50):
        off = A[0, 1] * A[0, 1] + A[0, 2] * A[0, 2] + A[1, 2] * A[1, 2]
        diag = A[0, 0] * A[0, 0] + A[1, 1] * A[1, 1] + A[2, 2] * A[2, 2]
        if off <= 1e-36 * diag or off == 0.0:
            break
        for p in range(2):
            for q in range(p + 1, 3):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                tt = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                cs = 1.0 / np.sqrt(tt * tt + 1.0)
                sn = tt * cs
                for r in range(3):  # A <- A G (columns p, q)
                    arp, arq = A[r, p], A[r, q]
                    A[r, p] = cs * arp - sn * arq
                    A[r, q] = sn * arp + cs * arq
                for c in range(3):  # A <- G^T A (rows p, q)
                    apc, aqc = A[p, c], A[q, c]
                    A[p, c] = cs * apc - sn * aqc
                    A[q, c] = sn * apc + cs * aqc
                for r in range(3):
                    vrp, vrq = V[r, p], V[r, q]
                    V[r, p] = cs * vrp - sn * vrq
                    V[r, q] = sn * vrp + cs * vrq
    for r in range(3):
        for c in range(3):
            acc = 0.0
            for e in range(3):
                lam = A[e, e]
                if lam > 0.0:
                    acc += V[r, e] * lam * V[c, e]
            out[k, r, c] = acc


#: Relative eigenvalue gap below which :func:`psd_part` leaves the closed form for Jacobi sweeps.
PSD_GAP = 1e-3


@_inline
def _rayleigh(a00, a01, a02, a11, a12, a22, v):
    """``v^T A v`` for the symmetric ``A`` given by its upper entries and a unit ``v``."""
    x, y, z = v[0], v[1], v[2]
    return a00 * x * x + a11 * y * y + a22 * z * z + 2.0 * (a01 * x * y + a02 * x * z + a12 * y * z)


@_inline
def _null_vector(a00, a01, a02, a11, a12, a22, lam, v):
    """Unit ``v`` with ``(A - lam I) v = 0`` for a simple eigenvalue ``lam`` of the symmetric ``A``: the
    longest cross product of two rows of ``A - lam I`` (each is orthogonal to the null vector)."""
    r00, r11, r22 = a00 - lam, a11 - lam, a22 - lam
    c0, c1, c2 = a01 * a12 - a02 * r11, a02 * a01 - r00 * a12, r00 * r11 - a01 * a01  # row 0 x row 1
    d0, d1, d2 = a01 * r22 - a02 * a12, a02 * a02 - r00 * r22, r00 * a12 - a01 * a02  # row 0 x row 2
    e0, e1, e2 = r11 * r22 - a12 * a12, a12 * a02 - a01 * r22, a01 * a12 - r11 * a02  # row 1 x row 2
    nc, nd, ne = c0 * c0 + c1 * c1 + c2 * c2, d0 * d0 + d1 * d1 + d2 * d2, e0 * e0 + e1 * e1 + e2 * e2
    if nd > nc and nd >= ne:
        c0, c1, c2, nc = d0, d1, d2, nd
    elif ne > nc:
        c0, c1, c2, nc = e0, e1, e2, ne
    f = 1.0 / np.sqrt(nc)
    v[0], v[1], v[2] = c0 * f, c1 * f, c2 * f


@_jit
def psd_part(K):
    """Per block, the projection of symmetric (k, 3, 3) blocks onto the positive semidefinite cone,
    ``V max(L, 0) V^T`` from each block's eigen-decomposition ``V L V^T``, to rounding; a block with no
    negative eigenvalue is returned as it is.

    Each block's eigenvalues in closed form (the trigonometric solution of the characteristic cubic);
    the one eigenvector the projection needs (of the single negative or the single positive eigenvalue)
    from a cross product of two rows of ``A - lam I``, with ``lam`` refined once by the Rayleigh quotient
    in between. Where two eigenvalues are within ``PSD_GAP`` (relative) of each other, where the closed
    form loses digits, cyclic Jacobi instead."""
    out = np.empty_like(K)
    A = np.empty((3, 3))
    V = np.empty((3, 3))
    v = np.empty(3)
    for k in range(K.shape[0]):
        a00, a01, a02, a11, a12, a22 = K[k, 0, 0], K[k, 0, 1], K[k, 0, 2], K[k, 1, 1], K[k, 1, 2], K[k, 2, 2]
        # a definite (or semidefinite with a positive pivot chain) block needs no projection: leading minors
        d2 = a00 * a11 - a01 * a01
        d3 = a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02)
        if a00 > 0.0 and d2 > 0.0 and d3 > 0.0:
            for r in range(3):
                for c in range(3):
                    out[k, r, c] = K[k, r, c]
            continue
        q = (a00 + a11 + a22) / 3.0
        b00, b11, b22 = a00 - q, a11 - q, a22 - q
        p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)
        done = False
        if p2 > 0.0:
            pp = np.sqrt(p2 / 6.0)
            h = 0.5 * (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
                       + a02 * (a01 * a12 - b11 * a02)) / (pp * pp * pp)
            h = min(1.0, max(-1.0, h))
            phi = np.arccos(h) / 3.0
            l3 = q + 2.0 * pp * np.cos(phi)
            l1 = q + 2.0 * pp * np.cos(phi + 2.0 * np.pi / 3.0)
            l2 = 3.0 * q - l1 - l3
            scale = max(abs(l1), abs(l3))
            if l2 - l1 > PSD_GAP * scale and l3 - l2 > PSD_GAP * scale:  # three simple eigenvalues
                done = True
                if l1 >= 0.0:  # semidefinite, or negative only by rounding
                    for r in range(3):
                        for c in range(3):
                            out[k, r, c] = K[k, r, c]
                elif l3 <= 0.0:
                    for r in range(3):
                        for c in range(3):
                            out[k, r, c] = 0.0
                else:  # remove the one negative eigenvalue, or keep the one positive alone
                    one = l2 >= 0.0
                    _null_vector(a00, a01, a02, a11, a12, a22, l1 if one else l3, v)
                    lam = _rayleigh(a00, a01, a02, a11, a12, a22, v)
                    _null_vector(a00, a01, a02, a11, a12, a22, lam, v)
                    lam = _rayleigh(a00, a01, a02, a11, a12, a22, v)
                    for r in range(3):
                        for c in range(3):
                            out[k, r, c] = (K[k, r, c] if one else 0.0) - (1.0 if one else -1.0) * lam * v[r] * v[c]
        if not done:
            for r in range(3):
                for c in range(3):
                    A[r, c] = K[k, r, c]
            _psd_jacobi(A, V, out, k)
    return out

