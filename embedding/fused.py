"""The whole per-frame map of an RBF embedding, interpolation and seam smoothing, as one affine operator.

Every smoothing mode of :mod:`embedding.smoothing` is affine in the centre
displacements ``U``, and so is the interpolation, so a frame is

    X = X0 + T z,        z = U  (plus the kernel coefficients of unfolded blocks)

``X0`` the rest surface (in ``positions`` mode, with the band's rest positions
smoothed). A row of ``T`` outside the seam band is its domain's folded row
``M_d = K_d inv(A_d)[:, :n_d]`` (:mod:`embedding.rbf`); a band row is the
smoothing's composed stencil applied to the folded rows of its support, minus,
in ``displacements`` mode, the blended local linear parts: dense over the few
domains its stencil reaches. Rows are grouped by the set of columns they read
(one domain, or the domains across a seam or a junction); each group is one
dense row-major block, all in one buffer, and a frame is one compiled pass
over the groups (:func:`_apply_rows`): gather the group's centre
displacements, three dot products per row, written straight into mesh order.

Columns are ``z``'s rows: the first ``n`` are the centres (``z = U``); a
block of :data:`embedding.rbf.LU_SOLVE_MIN` centres or more (the single-RBF
baselines) is not folded, so its columns are its ``n_d + 4`` kernel and
polynomial coefficients, appended after the centres and solved for every
frame; its rows outside the band are its kernel values ``K_d`` as given (not
copied), applied by one BLAS product before the compiled pass.

The band rows are built at init by running the smoothing's Jacobi iterations
on the folded rows themselves (:func:`_iterate_rows`), each row stored only
over the blocks of columns its stencil reaches at some iteration (a block
reached only on the way ends as zeros; on the Table 1 model there are none).
The buffer holds first every folded domain's rows outside the band, folded in
place, then the band rows by group, where the last iteration leaves them.

Cost, Table 1 model at 350 centres (6 domains, 1,174 band vertices, 5
iterations): 3.2 MB of operator (the unfused block operator: 2.4 MB) in 21
groups; a frame reads it once. The folding of the band costs about 4.7 M
multiply-adds at init.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

try:
    import numba
except ImportError as exc:  # numba is a dependency of the package; say what to do
    raise ImportError("embedding.fused needs numba (pip install 'numba>=0.68')") from exc

from .kernels import Factored
from .smoothing import SeamSmoothing

# fastmath: the dot products are reassociated (vectorised); the rounding stays at a few ulps of the sums
_jit = numba.njit(cache=True, nogil=True, boundscheck=False)
_fast = numba.njit(cache=True, nogil=True, boundscheck=False, fastmath=True)


@_fast
def _apply_rows(T, toff, rows, roff, cols, coff, X0, z, X):  # pragma: no cover - compiled
    """``X[rows_g] = X0[rows_g] + T_g z[cols_g]`` for every group g (row-major blocks in one buffer)."""
    ng = toff.shape[0] - 1
    zt = np.empty((3, cols.shape[0]))
    for g in range(ng):
        c0 = coff[g]
        nc = coff[g + 1] - c0
        for j in range(nc):
            c = cols[c0 + j]
            zt[0, j] = z[c, 0]
            zt[1, j] = z[c, 1]
            zt[2, j] = z[c, 2]
        # views with known non-negative indices: no wraparound checks, so the loops vectorise
        z0 = zt[0, :nc]
        z1 = zt[1, :nc]
        z2 = zt[2, :nc]
        r0 = roff[g]
        nr = roff[g + 1] - r0
        Tg = T[toff[g] : toff[g + 1]].reshape((nr, nc))
        i = 0
        while i + 2 <= nr:  # two rows at a time: each gathered displacement is loaded once for both
            t = Tg[i]
            s = Tg[i + 1]
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            b0 = 0.0
            b1 = 0.0
            b2 = 0.0
            for j in range(nc):
                u0 = z0[j]
                u1 = z1[j]
                u2 = z2[j]
                a0 += t[j] * u0
                a1 += t[j] * u1
                a2 += t[j] * u2
                b0 += s[j] * u0
                b1 += s[j] * u1
                b2 += s[j] * u2
            r = rows[r0 + i]
            X[r, 0] = X0[r, 0] + a0
            X[r, 1] = X0[r, 1] + a1
            X[r, 2] = X0[r, 2] + a2
            r = rows[r0 + i + 1]
            X[r, 0] = X0[r, 0] + b0
            X[r, 1] = X0[r, 1] + b1
            X[r, 2] = X0[r, 2] + b2
            i += 2
        if i < nr:
            t = Tg[i]
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            for j in range(nc):
                a0 += t[j] * z0[j]
                a1 += t[j] * z1[j]
                a2 += t[j] * z2[j]
            r = rows[r0 + i]
            X[r, 0] = X0[r, 0] + a0
            X[r, 1] = X0[r, 1] + a1
            X[r, 2] = X0[r, 2] + a2


@_fast
def _iterate_rows(row_at, row_w, ptr, dst, src, wid, weight, cur, nxt, iterations):  # pragma: no cover - compiled
    """Jacobi iterations on rows stored compactly, as sums of neighbours' pieces; returns the result's buffer.

    Band row ``r`` is ``nxt[row_at[r]:][:row_w[r]]``; term ``c`` in ``ptr[r]:ptr[r + 1]`` adds
    ``weight[c] * cur[src[c]:][:wid[c]]`` at ``dst[c]`` within it: a neighbour's whole row when it stores the
    same blocks (the same layout), else one block they both store. Rows outside the band are the same in
    ``cur`` and ``nxt``; a neighbour's block that a row does not store is zero whenever it is read. Summed
    into a scratch row that cannot overlap ``cur`` (so the loops vectorise), then copied.
    """
    acc = np.empty(row_w.max() if row_w.shape[0] else 0)
    for _ in range(iterations):
        for r in range(row_at.shape[0]):
            wr = row_w[r]
            a = acc[:wr]
            for k in range(wr):
                a[k] = 0.0
            for c in range(ptr[r], ptr[r + 1]):
                w = weight[c]
                wb = wid[c]
                s = cur[src[c] : src[c] + wb]
                d = a[dst[c] : dst[c] + wb]
                for k in range(wb):
                    d[k] += w * s[k]
            out = nxt[row_at[r] : row_at[r] + wr]
            for k in range(wr):
                out[k] = a[k]
        cur, nxt = nxt, cur
    return cur


@_jit
def _reach(indptr, indices, nb, dom, words, iterations):  # pragma: no cover - compiled
    """Blocks each support row reads at some iteration, as bit sets (ns, words) uint64: its domain's block,
    spread along the stencil (block b is bit b % 64 of word b // 64)."""
    ns = dom.shape[0]
    cur = np.zeros((ns, words), dtype=np.uint64)
    for j in range(ns):
        cur[j, dom[j] // 64] = np.uint64(1) << np.uint64(dom[j] % 64)
    seen = cur.copy()
    nxt = cur.copy()
    for _ in range(iterations):
        for i in range(nb):
            for w in range(words):
                acc = np.uint64(0)
                for p in range(indptr[i], indptr[i + 1]):
                    acc |= cur[indices[p], w]
                nxt[i, w] = acc
                seen[i, w] |= acc
        cur, nxt = nxt, cur
    return seen


@_jit
def _subtract_fits(Tb, off, pos, beta, M, gblk, gptr, gcoef):  # pragma: no cover - compiled
    """Band rows minus their blended local linear parts: row i, block of group g, ``-= M[i, 3g:3g+3] @ gcoef_g``."""
    for i in range(beta.shape[0]):
        for g in range(beta.shape[1]):
            if beta[i, g] <= 0.0:
                continue
            o = off[i] + pos[i, gblk[g]]
            m0 = M[i, 3 * g]
            m1 = M[i, 3 * g + 1]
            m2 = M[i, 3 * g + 2]
            for c in range(gptr[g + 1] - gptr[g]):
                q = gptr[g] + c
                Tb[o + c] -= m0 * gcoef[0, q] + m1 * gcoef[1, q] + m2 * gcoef[2, q]


@_jit
def _terms(indptr, indices, data, nb, bits, pos, off, rw, width):  # pragma: no cover - compiled
    """The sums :func:`_iterate_rows` runs, per band row: each neighbour whole when it stores the same blocks
    (``bits``, (ns, words) bit sets as :func:`_reach`), else block by block over the blocks both store.

    Returns ``row_at, row_w, ptr, dst, src, wid, weight`` as :func:`_iterate_rows` takes them.
    """
    words = bits.shape[1]
    nblk = width.shape[0]
    nterm = 0
    for i in range(nb):
        nterm += (indptr[i + 1] - indptr[i]) * nblk  # at most
    ptr = np.empty(nb + 1, dtype=np.int64)
    dst = np.empty(nterm, dtype=np.int64)
    src = np.empty(nterm, dtype=np.int64)
    wid = np.empty(nterm, dtype=np.int64)
    weight = np.empty(nterm)
    c = 0
    ptr[0] = 0
    for i in range(nb):
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            same = True
            for w in range(words):
                if bits[i, w] != bits[j, w]:
                    same = False
            if same:
                dst[c] = 0
                src[c] = off[j]
                wid[c] = rw[i]
                weight[c] = data[p]
                c += 1
                continue
            for b in range(nblk):
                if pos[i, b] >= 0 and pos[j, b] >= 0:
                    dst[c] = pos[i, b]
                    src[c] = off[j] + pos[j, b]
                    wid[c] = width[b]
                    weight[c] = data[p]
                    c += 1
        ptr[i + 1] = c
    return off[:nb].copy(), rw[:nb].copy(), ptr, dst[:c], src[:c], wid[:c], weight[:c]


@_jit
def _put_rows(dst, offs, src):  # pragma: no cover - compiled
    """``dst[offs[r]:][:w] = src[r]`` for every row of ``src`` (r, w)."""
    w = src.shape[1]
    for r in range(src.shape[0]):
        o = offs[r]
        d = dst[o : o + w]
        for k in range(w):
            d[k] = src[r, k]


@dataclass
class FusedOperator:
    """``X = X0 + T z`` for a frame, all domains, interpolation and smoothing in one pass.

    Attributes
    ----------
    n, m : int
        Centres and vertices.
    X0 : (m, 3) float64
        The surface for ``U = 0``.
    T : (nnz,) float64
        The row groups' dense blocks, row-major, one after the other.
    toff, roff, coff : (groups + 1,) int64
        Where each group's block, rows and columns start in ``T``, ``rows``, ``cols``.
    rows : (r,) int64
        Output vertex of every group row.
    cols : (c,) int64
        Row of ``z`` read by every group column.
    unfolded : list of (vertex indices, K, factors, centre indices, z offset)
        Blocks that solve every frame; their rows outside the band come from ``K @ coefficients``.
    nz : int
        Rows of ``z``: ``n`` plus the coefficients of the unfolded blocks.
    """

    n: int
    m: int
    X0: np.ndarray
    T: np.ndarray
    toff: np.ndarray
    rows: np.ndarray
    roff: np.ndarray
    cols: np.ndarray
    coff: np.ndarray
    unfolded: list
    nz: int

    @property
    def n_groups(self) -> int:
        return int(self.toff.shape[0] - 1)

    def apply(self, U: np.ndarray) -> np.ndarray:
        """Deformed positions (m, 3) for checked, C-contiguous centre displacements ``U`` (n, 3)."""
        X = np.empty((self.m, 3))
        if self.unfolded:
            z = np.empty((self.nz, 3))
            z[: self.n] = U
            for vidx, K, fac, cidx, at in self.unfolded:
                rhs = np.zeros((fac.n + 4, 3), order="F")
                rhs[: fac.n] = U[cidx]
                coef = fac.solve(rhs)
                z[at : at + fac.n + 4] = coef
                X[vidx] = self.X0[vidx] + K @ coef  # band rows are overwritten by the pass below
        else:
            z = U
        _apply_rows(self.T, self.toff, self.rows, self.roff, self.cols, self.coff, self.X0, z, X)
        return X

    def dense(self) -> np.ndarray:
        """``T`` as a dense (m, nz) matrix (tests and inspection; rows of unfolded blocks outside the band included)."""
        out = np.zeros((self.m, self.nz))
        for vidx, K, fac, cidx, at in self.unfolded:
            out[np.ix_(vidx, np.arange(at, at + fac.n + 4))] = K
        for g in range(self.n_groups):
            r = self.rows[self.roff[g] : self.roff[g + 1]]
            c = self.cols[self.coff[g] : self.coff[g + 1]]
            out[np.ix_(r, c)] = self.T[self.toff[g] : self.toff[g + 1]].reshape(r.size, c.size)
        return out


def fused_operator(
    V: np.ndarray,
    blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, Factored]],
    smoothing: SeamSmoothing | None,
) -> FusedOperator:
    """Fold every block and the seam smoothing into one :class:`FusedOperator`.

    Parameters
    ----------
    V : (m, 3) rest positions
    blocks : per domain ``(centre indices, vertex indices, K, G or None, factors)``
        ``K`` (m_d, n_d + 4) the kernel and polynomial values at the domain's vertices (in the order of its
        vertex indices), ``G = inv(A_d)[:, :n_d]`` (None: the block solves every frame). The domains
        partition the vertices and the centres.
    smoothing : SeamSmoothing or None

    Returns
    -------
    FusedOperator
    """
    m = V.shape[0]
    n = sum(b[0].size for b in blocks)
    vdom = np.empty(m, dtype=np.int64)
    vloc = np.empty(m, dtype=np.int64)  # row of every vertex in its domain's K
    for d, (_, vidx, _, _, _) in enumerate(blocks):
        vdom[vidx] = d
        vloc[vidx] = np.arange(vidx.size)

    # column blocks of z: each domain's (its centres, or its coefficients), then the smoothing's groups'
    # centres for the local linear parts where they are not a domain's block already
    bcols: list[np.ndarray] = []
    unfolded, at = [], n
    for cidx, vidx, K, G, fac in blocks:
        if G is None:
            bcols.append(np.arange(at, at + fac.n + 4))
            unfolded.append((vidx, K, fac, cidx, at))
            at += fac.n + 4
        else:
            bcols.append(np.asarray(cidx, dtype=np.int64))
    nz = at
    smooth = smoothing is not None and smoothing.band_vertices.size > 0 and smoothing.iterations > 0
    X0 = V
    inband = np.zeros(m, dtype=bool)
    if smooth:
        inband[smoothing.band_vertices] = True
    # T's layout: every folded domain's rows outside the band (one group each, folded straight into place;
    # a prefix of the domain's rows when the caller sorted them so, as the multi-domain precompute does),
    # then the band rows grouped by the blocks they read, where the iterations leave them
    keeps = [np.flatnonzero(~inband[vidx]) if G is not None else None for _, vidx, _, G, _ in blocks]
    head = sum(k.size * b[0].size for k, b in zip(keeps, blocks) if k is not None)
    groups = [(blocks[d][1][k], bcols[d]) for d, k in enumerate(keeps) if k is not None]

    if smooth:
        sm = smoothing
        band, support, nb = sm.band_vertices, sm.support, sm.band_vertices.size
        X0b = sm.rest_band(V)
        if X0b is not None:
            X0 = V.copy()
            X0[band] = X0b
        gblk = []  # block of every smoothing group's centres (displacements mode)
        if sm.mode == "displacements":
            for g in range(sm._beta.shape[1]):
                k = np.flatnonzero(sm._cgroups == g)
                same = [b for b, c in enumerate(bcols) if c.size == k.size and np.array_equal(c, k)]
                if same:
                    gblk.append(same[0])
                else:
                    gblk.append(len(bcols))
                    bcols.append(k)
        nblk = len(bcols)
        width = np.array([c.size for c in bcols], dtype=np.int64)
        indptr, indices = sm.S.indptr.astype(np.int64), sm.S.indices.astype(np.int64)
        # which blocks each support row reads at some iteration: a neighbour's row after t iterations reads
        # no block that this row does not read after t + 1 (the stencils need not grow monotonically)
        words = (nblk + 63) // 64
        bits = _reach(indptr, indices, nb, vdom[support], words, sm.iterations)
        reach = np.unpackbits(bits.astype("<u8").view(np.uint8), axis=1, bitorder="little")[:, :nblk].astype(bool)
        for g, b in enumerate(gblk):
            reach[:nb, b] |= sm._beta[:, g] > 0
        # band rows sorted by the blocks they read: each group's rows are contiguous
        keys = np.packbits(reach[:nb], axis=1, bitorder="little")
        kview = np.ascontiguousarray(keys).view(np.dtype((np.void, keys.shape[1])))[:, 0]
        ukeys, kid = np.unique(kview, return_inverse=True)
        border = np.argsort(kid, kind="stable")
        pos = np.where(reach, np.cumsum(np.where(reach, width, 0), axis=1) - width, -1).astype(np.int64)
        rw = np.where(reach, width, 0).sum(axis=1)
        off = np.empty(support.size, dtype=np.int64)  # every support row's place in the band region
        start = np.concatenate([[0], np.cumsum(rw[:nb][border])]).astype(np.int64)
        off[border] = start[:-1]
        band_end = int(start[-1])
        off[nb:] = band_end + np.concatenate([[0], np.cumsum(rw[nb:])])[:-1]  # the fixed rows, after the band's
        region = band_end + int(rw[nb:].sum())
    else:
        band, band_end, region = np.zeros(0, dtype=np.int64), 0, 0

    buf = np.empty(head + region)
    at = 0
    views = {}
    for d, keep in enumerate(keeps):
        if keep is None:
            continue
        _, vidx, K, G, _ = blocks[d]
        view = buf[at : at + keep.size * G.shape[1]].reshape(keep.size, G.shape[1])
        prefix = keep.size == 0 or keep[-1] == keep.size - 1
        np.matmul(K[: keep.size] if prefix else K[keep], G, out=view)
        views[d] = (view, keep)
        at += view.size

    if smooth:
        # Jacobi needs two buffers; the one the iterations end in is T's band region
        mine = buf[head:]
        other = np.zeros(region)
        first, second = (mine, other) if sm.iterations % 2 == 0 else (other, mine)
        if first is mine:  # (other is zeros already)
            first[:band_end] = 0.0
        sdom = vdom[support]
        for d, (_, vidx, K, G, _) in enumerate(blocks):  # every support row's folded row, in place
            js = np.flatnonzero(sdom == d)
            if js.size == 0:
                continue
            jb, jo = js[js < nb], js[js >= nb]
            if jb.size:
                Kb = K[vloc[support[jb]]]
                _put_rows(first, off[jb] + pos[jb, d], Kb if G is None else Kb @ G)
            if jo.size:  # rows outside the band: already folded into the head (or kernel values, unfolded)
                if G is None:
                    Mo = K[vloc[support[jo]]]
                else:
                    view, keep = views[d]
                    Mo = view[np.searchsorted(keep, vloc[support[jo]])]
                _put_rows(first, off[jo] + pos[jo, d], Mo)
                _put_rows(second, off[jo] + pos[jo, d], Mo)
        if gblk:  # with the group blocks added above
            packed = np.packbits(reach, axis=1, bitorder="little")
            bits = np.zeros((support.size, 8 * words), dtype=np.uint8)
            bits[:, : packed.shape[1]] = packed
            bits = bits.view("<u8").astype(np.uint64)
        terms = _terms(indptr, indices, sm.S.data, nb, bits, pos, off, rw.astype(np.int64), width)
        Tb = _iterate_rows(*terms, first, second, sm.iterations)
        assert Tb is mine or np.shares_memory(Tb, mine)
        if sm.mode == "displacements":  # minus the blended local linear parts, sum_g beta_ig A_g delta_i
            gptr = np.concatenate([[0], np.cumsum([bcols[b].size for b in gblk])]).astype(np.int64)
            gcoef = np.concatenate([sm._G[3 * g : 3 * g + 3][:, bcols[b]] for g, b in enumerate(gblk)], axis=1)
            _subtract_fits(mine, off, pos, sm._beta, sm._M, np.array(gblk, dtype=np.int64), gptr, gcoef)
        bounds = np.searchsorted(kid[border], np.arange(ukeys.size + 1))
        for q in range(ukeys.size):
            rr = border[bounds[q] : bounds[q + 1]]
            groups.append((band[rr], np.concatenate([bcols[b] for b in np.flatnonzero(reach[rr[0]])])))

    T = buf[: head + band_end]
    sizes = [r.size * c.size for r, c in groups]
    toff = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    assert toff[-1] == T.size
    # load the compiled frame loop now (from numba's disk cache, or compile it): the first frame does not wait
    i0, x0 = np.zeros(1, dtype=np.int64), np.zeros((1, 3))
    _apply_rows(np.zeros(0), i0, i0[:0], i0, i0[:0], i0, x0, x0, np.empty((1, 3)))
    cat = lambda parts: np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)  # noqa: E731
    offs = lambda parts: np.concatenate([[0], np.cumsum([p.size for p in parts])]).astype(np.int64)  # noqa: E731
    return FusedOperator(
        n=n, m=m, X0=np.ascontiguousarray(X0), T=T, toff=toff,
        rows=cat([g[0] for g in groups]), roff=offs([g[0] for g in groups]),
        cols=cat([g[1] for g in groups]), coff=offs([g[1] for g in groups]),
        unfolded=unfolded, nz=nz,
    )
