"""Partition a skinned surface into domains by dominant bone; seams, seam bands, merging small domains."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ._validate import as_domain_inputs
from .sampling import barycentric_interpolate
from .surface import adjacency, unique_edges

#: Default least number of centres a domain keeps before it is merged into a neighbour.
#: Four affinely independent centres determine the linear part alone and leave the
#: Gaussian part nothing to fit; with ten, the domain has six kernel degrees of freedom
#: beyond the affine ones, so one bad (nearly coplanar) quadruple cannot make its
#: system singular and the leave-one-out choice of sigma has data to work with.
MIN_CENTRES = 10


def _bones(bones: tuple[int, ...], names: list[str] | None) -> str:
    """Bones by name when names are known (``[upper_arm (3), forearm (4)]``), else by index."""
    if not names:
        return str(list(bones))
    return "[" + ", ".join(f"{names[b]} ({b})" if 0 <= b < len(names) else str(b) for b in bones) + "]"


@dataclass(frozen=True)
class Merge:
    """One domain folded into its neighbour.

    Attributes
    ----------
    source : tuple of int
        Bones of the domain that was too small.
    target : tuple of int
        Bones of the neighbour it joined (before the merge).
    n_centres : int
        Centres the source domain had.
    seam_length : float
        Length of the seam the two shared (the longest among the source's neighbours).
    reason : str
    bone_names : tuple of str, optional
        Names of all bones (weight columns), to name them in messages.
    """

    source: tuple[int, ...]
    target: tuple[int, ...]
    n_centres: int
    seam_length: float
    reason: str
    bone_names: tuple[str, ...] | None = None

    def __str__(self) -> str:
        names = list(self.bone_names) if self.bone_names else None
        return (
            f"merged domain of bones {_bones(self.source, names)} ({self.n_centres} centres, {self.reason}) into "
            f"bones {_bones(self.target, names)} across a seam of length {self.seam_length:.4g}"
        )


@dataclass
class DomainPartition:
    """Domains of a surface and its centres.

    Attributes
    ----------
    vertex_domain : (m,) int64
        Domain of every vertex, ``0 .. n_domains - 1``.
    centre_domain : (n,) int64
        Domain of every centre.
    domain_bones : list of tuple of int
        Bones (weight columns) that make up each domain.
    merges : list of Merge
        Domains merged because they had too few centres, in the order done.
    notes : list of str
        Other decisions worth reporting (e.g. a small domain kept for want of a neighbour).
    seam : (m,) bool
        Vertices with a one-ring neighbour in another domain.
    band_mask : (m,) bool
        ``seam`` grown by ``rings`` rings.
    rings : int
    min_centres : int
    """

    vertex_domain: np.ndarray
    centre_domain: np.ndarray
    domain_bones: list[tuple[int, ...]]
    merges: list[Merge]
    notes: list[str]
    seam: np.ndarray
    band_mask: np.ndarray
    rings: int
    min_centres: int
    centres_per_domain: np.ndarray = field(default=None)  # type: ignore[assignment]
    vertices_per_domain: np.ndarray = field(default=None)  # type: ignore[assignment]
    bone_names: list[str] | None = None

    @property
    def n_domains(self) -> int:
        return len(self.domain_bones)

    def report(self) -> str:
        """A printable summary: domains, their sizes, the merges done."""
        lines = [f"{self.n_domains} domains (at least {self.min_centres} centres each), seam band of {self.rings} rings:"]
        for d, bones in enumerate(self.domain_bones):
            lines.append(
                f"  domain {d}: bones {_bones(bones, self.bone_names)}, {int(self.vertices_per_domain[d])} vertices, "
                f"{int(self.centres_per_domain[d])} centres"
            )
        lines += [f"  {m}" for m in self.merges] or ["  no merges"]
        lines += [f"  {note}" for note in self.notes]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.report()


def dominant_bone(W: np.ndarray) -> np.ndarray:
    """Index of each row's largest weight.

    Parameters
    ----------
    W : (m, b) float array

    Returns
    -------
    (m,) int64
    """
    return np.asarray(W).argmax(axis=1).astype(np.int64)


def seam_vertices(F: np.ndarray, labels: np.ndarray, E: np.ndarray | None = None) -> np.ndarray:
    """Vertices that have a one-ring neighbour with another label.

    Parameters
    ----------
    F : (f, 3) int array
    labels : (m,) int array

    Returns
    -------
    (m,) bool
    """
    labels = np.asarray(labels)
    E = unique_edges(F) if E is None else E
    cut = labels[E[:, 0]] != labels[E[:, 1]]
    seam = np.zeros(labels.shape[0], dtype=bool)
    seam[E[cut].ravel()] = True
    return seam


def grow_rings(
    F: np.ndarray, mask: np.ndarray, rings: int, E: np.ndarray | None = None, A: sp.csr_matrix | None = None
) -> np.ndarray:
    """Grow a vertex set by ``rings`` one-ring steps.

    Parameters
    ----------
    F : (f, 3) int array
    mask : (m,) bool
    rings : int, >= 0

    Returns
    -------
    (m,) bool
    """
    if rings < 0:
        raise ValueError(f"rings must be >= 0, got {rings}")
    mask = np.asarray(mask, dtype=bool).copy()
    if rings == 0 or not mask.any():
        return mask
    if E is None and A is not None:
        # a vertex joins when one of its neighbours is in the set: one gather per ring on the CSR arrays
        A = sp.csr_matrix(A)
        rows = np.repeat(np.arange(mask.shape[0]), np.diff(A.indptr))
        for _ in range(int(rings)):
            hit = mask[A.indices]
            before = int(mask.sum())
            mask[rows[hit]] = True
            if int(mask.sum()) == before:  # the set stopped growing: more rings change nothing
                break
        return mask
    E = unique_edges(F) if E is None else E
    a, b = E[:, 0], E[:, 1]
    for _ in range(int(rings)):  # one ring: both ends of every edge that touches the set
        ma, mb = mask[a], mask[b]
        before = int(mask.sum())
        mask[b[ma]] = True
        mask[a[mb]] = True
        if int(mask.sum()) == before:  # the set stopped growing: more rings change nothing
            break
    return mask


def _affine_rank_ok(C: np.ndarray, rtol: float = 1e-6) -> bool:
    # a linear polynomial in 3-D needs 4 affinely independent centres
    if C.shape[0] < 4:
        return False
    s = np.linalg.svd(C - C.mean(axis=0), compute_uv=False)
    return bool(s[0] > 0 and s[2] > rtol * s[0])


def _affine_rank_ok_groups(C: np.ndarray, labels: np.ndarray, groups: list[int], rtol: float = 1e-6) -> np.ndarray:
    """:func:`_affine_rank_ok` for the centres of every label in ``groups`` at once.

    The singular values of the centred coordinates are the square roots of the
    eigenvalues of their 3x3 scatter matrix, so one batched ``eigvalsh`` replaces
    an SVD per group; the test ``s3 > rtol s1`` becomes ``l3 > rtol^2 l1``
    (eigenvalues of the scatter matrix are accurate to ~1e-16 l1, four orders
    below the threshold).
    """
    if not groups:
        return np.zeros(0, dtype=bool)
    S = np.empty((len(groups), 3, 3))
    enough = np.empty(len(groups), dtype=bool)
    for k, g in enumerate(groups):
        X = C[labels == g]
        enough[k] = X.shape[0] >= 4
        X = X - X.mean(axis=0) if X.shape[0] else np.zeros((1, 3))
        S[k] = X.T @ X
    ev = np.linalg.eigvalsh(S)  # ascending
    return enough & (ev[:, 2] > 0) & (ev[:, 0] > rtol * rtol * ev[:, 2])


def seam_band(F: np.ndarray, W: np.ndarray, rings: int, between: tuple | None = None) -> np.ndarray:
    """Vertices within ``rings`` one-rings of a seam between dominant-bone domains.

    Parameters
    ----------
    F : (f, 3) int array
    W : (m, b) float array
        Skinning weights; a vertex's domain is its dominant bone.
    rings : int, >= 0
    between : (bones_a, bones_b), optional
        Only the seam between the domains of the bones ``bones_a`` and those of ``bones_b``
        (vertices of one group with a one-ring neighbour in the other); default every seam.

    Returns
    -------
    (m,) bool
    """
    if between is None:
        return grow_rings(F, seam_vertices(F, dominant_bone(W)), rings)
    bones_a, bones_b = between
    F = np.asarray(F, dtype=np.int64)
    lab = dominant_bone(W)
    in_a = np.isin(lab, list(bones_a))
    in_b = np.isin(lab, list(bones_b))
    A = adjacency(F, len(lab)).astype(np.float64)
    seam = (in_a & (A @ in_b.astype(float) > 0)) | (in_b & (A @ in_a.astype(float) > 0))
    if not seam.any():
        raise ValueError(f"between: bones {list(bones_a)} and {list(bones_b)} share no seam")
    return grow_rings(F, seam, rings)


def partition_domains(
    V: np.ndarray,
    F: np.ndarray,
    W: np.ndarray,
    C: np.ndarray,
    fid: np.ndarray,
    B: np.ndarray,
    *,
    min_centres: int = MIN_CENTRES,
    rings: int = 2,
    centre_bone: np.ndarray | None = None,
    surface=None,
    bone_names: list[str] | None = None,
) -> DomainPartition:
    """Split vertices and centres into domains by dominant bone; merge domains with too few centres.

    A vertex belongs to the bone of its largest weight. A centre belongs to the
    bone with the largest weight barycentrically interpolated at its surface
    point, among the bones that own vertices (a bone that dominates no vertex
    makes no domain). A domain with fewer than ``min_centres`` centres, or
    whose centres are not affinely independent, is merged into the neighbouring
    domain with which it shares the longest seam (sum of the lengths of edges
    joining the two), smallest first, until every domain is large enough.

    Parameters
    ----------
    V : (m, 3) float array
    F : (f, 3) int array
    W : (m, b) float array
        Skinning weights, one column per bone.
    C : (n, 3) float array
        Centre positions.
    fid : (n,) int array
        Triangle of every centre.
    B : (n, 3) float array
        Barycentric coordinates of every centre in its triangle.
    min_centres : int
        Least number of centres per domain (>= 4); see :data:`MIN_CENTRES`.
    rings : int
        Width of the seam band in one-rings around the seam vertices.
    centre_bone : (n,) int array, optional
        Bone of every centre, overriding the interpolated-weight rule.
    surface : embedding.surface.Surface, optional
        Edges and adjacency of ``(V, F)`` computed beforehand.
    bone_names : list of str, optional
        One name per weight column: merges, notes and errors name the bones.

    Returns
    -------
    DomainPartition

    Raises
    ------
    ValueError
        On malformed input, a centre outside every domain, or a domain that has
        vertices but too few centres and no neighbour to merge with.
    """
    V, F, W, C, fid, B = as_domain_inputs(V, F, W, C, fid, B)
    return _partition(V, F, W, C, fid, B, min_centres=min_centres, rings=rings, centre_bone=centre_bone, surface=surface,
                      bone_names=bone_names)


def _partition(V, F, W, C, fid, B, *, min_centres, rings, centre_bone, surface, bone_names=None) -> DomainPartition:
    """:func:`partition_domains` on inputs already validated by the caller."""
    n = C.shape[0]
    if not isinstance(min_centres, (int, np.integer)) or min_centres < 4:
        raise ValueError(f"min_centres must be an integer >= 4 (a linear polynomial needs 4 centres), got {min_centres}")
    if not isinstance(rings, (int, np.integer)) or rings < 0:
        raise ValueError(f"rings must be a non-negative integer, got {rings}")
    nb = W.shape[1]
    if bone_names is not None:
        bone_names = [str(x) for x in bone_names]
        if len(bone_names) != nb:
            raise ValueError(f"bone_names has {len(bone_names)} names for {nb} weight columns")
    names = bone_names

    vbone = dominant_bone(W)
    owned = np.bincount(vbone, minlength=nb) > 0
    if centre_bone is None:
        Wc = barycentric_interpolate(W, F, fid, B)
        Wc[:, ~owned] = -np.inf
        cbone = Wc.argmax(axis=1).astype(np.int64)
    else:
        cbone = np.asarray(centre_bone)
        if cbone.shape != (n,) or not np.issubdtype(cbone.dtype, np.integer):
            raise ValueError(f"centre_bone must be an integer array of shape ({n},), got shape {cbone.shape}")
        cbone = cbone.astype(np.int64)
    outside = (cbone < 0) | (cbone >= nb)
    outside[~outside] = ~owned[cbone[~outside]]
    if outside.any():
        k = int(np.flatnonzero(outside)[0])
        raise ValueError(
            f"centre {k} lies outside every domain: its bone {int(cbone[k])} dominates no vertex "
            f"({int(outside.sum())} such centres)"
        )

    # labels are bone ids until the end; a merged domain takes its target's label
    group = np.arange(nb)
    members: dict[int, tuple[int, ...]] = {int(b): (int(b),) for b in np.flatnonzero(owned)}
    if surface is not None:
        E, elen = surface.E, surface.edge_length
    else:
        E = unique_edges(F)
        elen = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    merges: list[Merge] = []
    notes: list[str] = []
    kept_small: set[int] = set()
    while True:
        vl, cl = group[vbone], group[cbone]
        counts = np.bincount(cl, minlength=nb)
        small = []
        check = []
        for d in members:
            if d in kept_small:
                continue
            if counts[d] < min_centres:
                small.append((counts[d], d, f"fewer than {min_centres}"))
            else:
                check.append(d)
        for d, ok in zip(check, _affine_rank_ok_groups(C, cl, check)):
            if not ok:
                small.append((counts[d], d, "not affinely independent"))
        if not small:
            break
        cnt, d, reason = min(small)
        a, b = vl[E[:, 0]], vl[E[:, 1]]
        touch = (a != b) & ((a == d) | (b == d))
        if not touch.any():
            if cnt >= 4 and _affine_rank_ok(C[cl == d]):
                notes.append(
                    f"kept domain of bones {_bones(members[d], names)} with {cnt} centres (< {min_centres}): it has no neighbour"
                )
                kept_small.add(d)
                continue
            raise ValueError(
                f"domain of bones {_bones(members[d], names)} has {int((vl == d).sum())} vertices but {cnt} centres "
                f"({reason}) and no neighbouring domain to merge with"
            )
        other = np.where(a[touch] == d, b[touch], a[touch])
        seam_len = np.bincount(other, weights=elen[touch], minlength=nb)
        t = int(seam_len.argmax())
        merges.append(Merge(members[d], members[t], int(cnt), float(seam_len[t]), reason,
                            None if names is None else tuple(names)))
        group[group == d] = t
        members[t] = tuple(sorted(members[t] + members.pop(d)))

    order = sorted(members, key=lambda d: members[d][0])
    relabel = np.full(nb, -1, dtype=np.int64)
    relabel[order] = np.arange(len(order))
    vdom = relabel[group[vbone]]
    cdom = relabel[group[cbone]]
    seam = seam_vertices(F, vdom, E)
    band = grow_rings(F, seam, rings, E, None if surface is None else surface.A)
    return DomainPartition(
        vertex_domain=vdom,
        centre_domain=cdom,
        domain_bones=[members[d] for d in order],
        merges=merges,
        notes=notes,
        seam=seam,
        band_mask=band,
        rings=int(rings),
        min_centres=int(min_centres),
        centres_per_domain=np.bincount(cdom, minlength=len(order)),
        vertices_per_domain=np.bincount(vdom, minlength=len(order)),
        bone_names=names,
    )
