"""The solver benchmark: libigl's ARAP beside PriMO on the same handles, and the bench.csv columns."""
import csv

import numpy as np
import pytest

from primo.bench import arap_animation, arm_scene, bench_main
from primo.cage import point_cells, rigid_transform_points
from meshes import capsule_bar

igl = pytest.importorskip("igl")


def small_model():
    V, F = capsule_bar(length=3.0, radius=0.6, n_around=16, n_along=24)
    return V[:, [1, 0, 2]].copy(), F[:, ::-1].copy()  # upright: the "arm" is a side of its upper part


def test_arap_holds_the_handle_vertices_on_their_cells_motion():
    V, F = small_model()
    sc = arm_scene(V, F, 10, n_frames=3, angle_deg=30.0)
    r = arap_animation(V, F, sc, iterations=10)
    assert r["time"].shape == (3,) and r["n_handle_vertices"] > 0
    cells = point_cells(sc.cage, V)
    hv = np.flatnonzero(np.isin(cells, sc.handles))
    assert len(hv) == r["n_handle_vertices"]
    R = np.tile(np.eye(3), (sc.cage.n_cells, 1, 1))
    t = np.zeros((sc.cage.n_cells, 3))
    R[sc.handles], t[sc.handles] = sc.frames[-1]
    assert np.abs(r["U"][hv] - rigid_transform_points(sc.cage, R, t, V[hv], cells[hv])).max() < 1e-8
    free = np.setdiff1d(np.arange(len(V)), hv)
    assert np.abs(r["U"][free] - V[free]).max() > 1e-3  # the rest of the surface followed


def test_bench_csv_keeps_its_columns_and_adds_arap_and_cg(tmp_path, monkeypatch):
    V, F = small_model()
    monkeypatch.setattr("primo.bench.load_armadillo", lambda: (V, F, "test sphere"))
    code = bench_main(["--cells", "8", "10", "--scaling", "8", "10", "--frames", "2", "--repeats", "1",
                       "--backends", "pcg/splu", "--out", str(tmp_path), "--angle", "20"])
    assert code == 0
    rows = list(csv.DictReader(open(tmp_path / "bench.csv")))
    for col in ("table", "cells_per_axis", "n_cells", "ms_frame_median", "ms_frame_p90", "iters_median",
                "cg_median", "max_rel_energy_err", "ref_certified_minima", "arap_ms_frame_median", "cg_per_iter"):
        assert col in rows[0]
    for r in rows:
        if r["table"] in ("detail", "scaling"):
            assert float(r["arap_ms_frame_median"]) > 0 and float(r["cg_per_iter"]) >= 0
            assert float(r["cpu_ms_frame_median"]) > 0 and r["load_1min"]  # CPU time and load beside wall time
    md = (tmp_path / "bench.md").read_text()
    assert "PriMO / ARAP" in md and "Load average" in md


def test_bench_scaling_sizes_run_in_turn(tmp_path, monkeypatch):
    """The scaling fit is a ratio across sizes: its runs alternate between the sizes, round after round
    (forwards, then backwards), so that the host's drift reaches every size alike."""
    import primo.bench as B

    V, F = small_model()
    monkeypatch.setattr("primo.bench.load_armadillo", lambda: (V, F, "test sphere"))
    seen = []
    run = B.run_animation

    def spy(scene, s, *args, **kw):
        seen.append(scene.cage.n_cells)
        return run(scene, s, *args, **kw)

    monkeypatch.setattr(B, "run_animation", spy)
    code = bench_main(["--cells", "8", "--scaling", "8", "10", "12", "--scaling-repeats", "2", "--frames", "2",
                       "--repeats", "1", "--backends", "pcg/splu", "--out", str(tmp_path), "--angle", "20",
                       "--no-reference", "--no-arap"])
    assert code == 0
    rows = {r["cells_per_axis"]: int(r["n_cells"]) for r in csv.DictReader(open(tmp_path / "bench.csv"))
            if r["table"] == "scaling"}
    n8, n10, n12 = rows["8"], rows["10"], rows["12"]
    assert seen[-6:] == [n8, n10, n12, n12, n10, n8]
