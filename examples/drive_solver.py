"""Drive the PriMO solver from your own code: a cage from a mesh, handle cells with
rigid motions, one solve, then read back the cell motions and move points with them.

A bar (a stretched sphere) is held at its left end while its right end turns
40 degrees about z and rises; the cells between bend as rigidly as they can.
"""
import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from primo import PrimoSolver, cells_in_box, rigid_handle_motion, rigid_transform_points, voxelize

sphere = o3d.geometry.TriangleMesh.create_sphere(resolution=16)
V, F = np.asarray(sphere.vertices), np.asarray(sphere.triangles)
V = V * [3.0, 0.6, 0.6]                                # a closed bar along x, 6 long
cage = voxelize(V, F, cells_per_axis=16)                      # cubic cells, face-connected
left = cells_in_box(cage, hi=[-2.2, np.inf, np.inf])   # cells with centre x < -2.2
right = cells_in_box(cage, lo=[2.2, -np.inf, -np.inf])
handles = np.concatenate([left, right])

R = Rotation.from_euler("z", 40, degrees=True).as_matrix()
R_left, t_left = rigid_handle_motion(cage, left)      # identity: held in place
R_right, t_right = rigid_handle_motion(cage, right, R=R, t=[0.0, 0.5, 0.0], pivot=[2.2, 0.0, 0.0])

solver = PrimoSolver(cage, handles)                    # precompute once per handle set
res = solver.solve(np.concatenate([R_left, R_right]), np.concatenate([t_left, t_right]))
print(f"{cage.n_cells} cells, {len(handles)} handle cells: {res.iterations} iterations, "
      f"stop {res.stop_reason}, converged {res.converged}, energy {res.energy:.3g}")

# res.R (n, 3, 3), res.t (n, 3): every cell's rigid motion, T_i(x) = R_i (x - c_i) + c_i + t_i
P = rigid_transform_points(cage, res.R, res.t, V)      # surface vertices moved with their cell
tip = np.argmax(V[:, 0])
expect = (V[tip] - [2.2, 0.0, 0.0]) @ R.T + [2.2, 0.5, 0.0]
print(f"tip moved from {V[tip].round(3)} to {P[tip].round(3)}")
assert res.converged
assert np.allclose(res.R[right], R) and np.allclose(res.R[left], np.eye(3))   # handles obey exactly
assert np.allclose(P[tip], expect)
