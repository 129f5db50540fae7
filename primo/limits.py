"""The bounds primo puts on its input, in one place.

Every count and magnitude a user can give is bounded by what makes sense, so
that a typo (``frames = 1000000000``) or a hostile file (``element vertex
10000000000``) ends in a one-line error naming the bound, not in a hang, a
MemoryError or a crash inside compiled code.
"""
from __future__ import annotations

#: Largest model file read (bytes); anything bigger is refused before parsing
#: (a text mesh of that size is already ~10M vertices, parsed in memory).
MAX_FILE_BYTES = 512 * 1024**2
#: Most vertices (and twice as many triangles) of a mesh.
MAX_VERTICES = 5_000_000
#: Largest accepted coordinate magnitude. Compiled geometry code (winding
#: numbers, float32 ray casting) overflows or crashes long before 1e150; 1e9
#: leaves room for any model, even a building in millimetres.
MAX_COORDINATE = 1e9
#: Smallest accepted bounding-box diagonal, absolute and relative to the
#: coordinates' size (below it float64 cannot tell the vertices apart).
MIN_EXTENT = 1e-6
MIN_RELATIVE_EXTENT = 1e-9
#: Most bones a skeleton may have (per-vertex, per-bone arrays grow with it).
MAX_BONES = 256
#: Most entries of a DMAT matrix (a 100k-vertex, 256-bone weight matrix is 25.6M).
MAX_DMAT_ENTRIES = 200_000_000

#: Largest scene file read; a scene is a page of settings, not data.
MAX_SCENE_BYTES = 1024 * 1024
#: Longest scene name (it titles pictures and names the default output folder).
MAX_NAME = 100
#: Longest list in a scene (key frames, targets, pictures, inline joints).
MAX_LIST = 10_000
#: Frames of an animation (each is a full solve and, by default, a mesh file).
MAX_FRAMES = 10_000
#: Cells along the longest axis of the cage (100 is already ~80,000 cells, ~500,000 unknowns, on the Armadillo).
MAX_CELLS = 100
#: RBF centres.
MAX_CENTRES = 20_000
#: Seam-smoothing iterations and seam band rings.
MAX_SMOOTHING_ITERATIONS = 1_000
MAX_BAND = 100
#: Solver iterations per frame.
MAX_ITERATIONS = 10_000
#: Largest absolute rotation angle of a key, in degrees (ten turns).
MAX_DEGREES = 3600.0
#: Seeds are unsigned 32-bit integers (what every random generator accepts).
MAX_SEED = 2**32 - 1
