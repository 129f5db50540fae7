"""Embed your own deformation with the multi-domain RBF (no PriMO, no cage).

Input: a rest surface (V, F), per-vertex skinning weights W (one column per bone),
centres on the surface, and where your deformation puts those centres.
Output: the deformed surface. Here the upper half of a sphere (bone 1) is lifted and
turned while the lower half (bone 0) stays; any deformation of the centres works.
"""
import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from embedding import multi_domain_rbf_precompute, poisson_disk_centres

sphere = o3d.geometry.TriangleMesh.create_sphere(resolution=16)
V, F = np.asarray(sphere.vertices), np.asarray(sphere.triangles)  # rest surface: (482, 3), (960, 3)
W = np.stack([V[:, 2] < 0, V[:, 2] >= 0], axis=1).astype(float)  # (m, 2): lower and upper bone
S = poisson_disk_centres(V, F, 80, seed=0)             # centres S.C on triangles S.fid, barycentrics S.B
emb = multi_domain_rbf_precompute(V, F, W, S.C, S.fid, S.B)   # once per surface and centres

R = Rotation.from_euler("x", 20, degrees=True).as_matrix()
top = emb.partition.vertex_domain[np.argmax(V[:, 2])]  # the domain of the upper bone
upper = emb.partition.centre_domain == top
C_new = S.C.copy()
C_new[upper] = S.C[upper] @ R.T + [0.0, 0.0, 0.3]      # your deformation of the centres
V_new = emb.deform(C_new - S.C).V                      # per frame: (m, 3) deformed surface

# a rigid motion lies in each domain's affine part, so vertices away from the
# seam band follow it exactly
far = (emb.partition.vertex_domain == top) & (V[:, 2] > 0.6)
err = np.abs(V_new[far] - (V[far] @ R.T + [0.0, 0.0, 0.3])).max()
print(f"{emb.partition.n_domains} domains, {len(S)} centres; max error of the rigid part: {err:.2e}")
assert err < 1e-8, err
assert np.isfinite(V_new).all()
