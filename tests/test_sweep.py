"""primo sweep: every combination on a real local Dask cluster (two workers), resume, bad grids, output rules."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from meshes import ENV, write_bar_scene  # noqa: E402
from primo.errors import InputError  # noqa: E402
from primo.output import MARKER, output_lock  # noqa: E402
from primo.sweep import host_slot, load_sweep, parse_grid, run_sweep, work_dir  # noqa: E402



@pytest.fixture(scope="module")
def cluster():
    """A real local Dask cluster of two single-threaded worker processes, shared by this module's tests."""
    from distributed import LocalCluster

    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = ENV["PYTHONPATH"]  # the workers import this copy of primo
    try:
        c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40)
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH")
        else:
            os.environ["PYTHONPATH"] = old
    yield c.scheduler_address
    c.close()


@pytest.fixture
def scene(tmp_path) -> Path:
    return write_bar_scene(tmp_path, output='meshes = "none"')


def read_table(out: Path) -> list[dict]:
    with open(out / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_table_has_every_combination_in_order(scene, tmp_path, cluster):
    from primo.pipeline import pipeline_precompute
    from primo.scene import load_scene

    sw = load_sweep(scene, ["cage.cells=6,8", "embedding.centres=20,30"])
    out = tmp_path / "sweep"
    s = run_sweep(sw, out, scheduler=cluster, progress=False)
    rows = read_table(out)
    assert s["runs"] == 4 and s["rows"] == len(rows) == 4 * 2
    got = [(r["cage.cells"], r["embedding.centres"], r["repeat"], r["frame"]) for r in rows]
    assert got == [(c, k, "0", f) for c in ("6", "8") for k in ("20", "30") for f in ("0", "1")]
    assert {r["n_centres"] for r in rows if r["embedding.centres"] == "20"} == {"20"}
    assert len({r["worker"] for r in rows}) >= 1 and all(r["worker"].startswith("tcp://") for r in rows)
    assert all(np.isfinite(float(r["load_start"])) and float(r["load_start"]) >= 0 for r in rows)
    # the table agrees with the same combination run here, without Dask
    pipe = pipeline_precompute(load_scene(scene, {"cage.cells": 8, "embedding.centres": 30}))
    for f in range(2):
        r = pipe.frame(f)
        row = rows[6 + f]
        assert int(row["iterations"]) == r.iterations and row["converged"] == str(int(r.converged))
        assert float(row["energy"]) == pytest.approx(r.energy, rel=1e-6, abs=1e-24)
        assert int(row["n_cells"]) == pipe.cage.n_cells
    from primo.reproduce.measures import volume_change

    assert float(rows[7]["volume_change"]) == pytest.approx(volume_change(pipe.model.V, r.V, pipe.model.F), abs=1e-9)
    assert float(rows[0]["volume_change"]) == pytest.approx(0.0, abs=1e-9)  # frame 0 is the rest pose
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "sweep.csv", "sweep.json", "README.md",
                                                            "plot_cage_cells.png", "plot_embedding_centres.png"])
    assert not work_dir(out).exists()  # cleaned on success
    text = (out / "README.md").read_text()
    assert text.count("\n| 8 | 30 |") == 1 and "plot_cage_cells.png" in text
    assert json.loads((out / "sweep.json").read_text())["grid"] == {"cage.cells": [6, 8], "embedding.centres": [20, 30]}


def test_resume_runs_only_the_missing_ones(scene, tmp_path, cluster):
    sw = load_sweep(scene, ["cage.cells=6,7,8"], repeats=1)
    out = tmp_path / "sweep"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(sw, out, scheduler=cluster, progress=False, stop_after=1)
    assert not out.exists()  # nothing published that looks complete
    w = work_dir(out)
    saved = {p.stem: json.loads(p.read_text()) for p in w.glob("*.json") if not p.name.startswith(".")}
    assert len(saved) == 1
    (key, first), = saved.items()
    s = run_sweep(sw, out, scheduler=cluster, progress=False)
    assert s["resumed"] == 1 and s["runs"] == 3
    rows = read_table(out)
    assert [r["cage.cells"] for r in rows] == ["6", "6", "7", "7", "8", "8"]
    kept = [r for r in rows if r["run_key"] == key]
    assert len(kept) == 2 and all(float(r["started"]) == pytest.approx(first["facts"]["started"]) for r in kept)
    assert all(float(r["started"]) > first["facts"]["started"] for r in rows if r["run_key"] != key)
    # a changed scene reuses nothing
    sw2 = load_sweep(scene, ["cage.cells=6,7,8"], sets=["embedding.centres=25"])
    assert not {k for _, _, k in sw.runs()} & {k for _, _, k in sw2.runs()}


def test_a_combination_that_is_bad_input_is_named(scene, tmp_path, cluster):
    # found by trying a grid with one impossible value: the error named neither the run nor the cause
    sw = load_sweep(scene, ["embedding.centres=25,10000"])
    out = tmp_path / "bad"
    with pytest.raises(InputError, match=r"centres.*\(in the sweep's run embedding\.centres=10000\)$"):
        run_sweep(sw, out, scheduler=cluster, progress=False)
    assert not out.exists()


def test_timing_runs_do_not_overlap_on_a_host(scene, tmp_path, cluster):
    sw = load_sweep(scene, ["cage.cells=6,7,8"], timing=True)
    s = run_sweep(sw, tmp_path / "t", scheduler=cluster, progress=False, slot_dir=str(tmp_path))
    rows = read_table(tmp_path / "t")
    spans = sorted({(float(r["started"]), float(r["started"]) + float(r["run_s"])) for r in rows})
    assert len(spans) == s["runs"] == 3 and all(r["timing_exclusive"] == "1" for r in rows)
    assert all(a[1] <= b[0] + 1e-3 for a, b in zip(spans, spans[1:])), spans


def test_host_slot_is_exclusive(tmp_path):
    inside, peak, lock = [0], [0], threading.Lock()

    def job():
        with host_slot(1, poll_s=0.005, base=tmp_path):
            with lock:
                inside[0] += 1
                peak[0] = max(peak[0], inside[0])
            time.sleep(0.05)
            with lock:
                inside[0] -= 1

    ts = [threading.Thread(target=job) for _ in range(4)]
    [t.start() for t in ts]
    [t.join() for t in ts]
    assert peak[0] == 1
    peak[0] = 0

    def job2():
        with host_slot(2, poll_s=0.005, base=tmp_path):
            with lock:
                inside[0] += 1
                peak[0] = max(peak[0], inside[0])
            time.sleep(0.1)
            with lock:
                inside[0] -= 1

    ts = [threading.Thread(target=job2) for _ in range(4)]
    [t.start() for t in ts]
    [t.join() for t in ts]
    assert peak[0] == 2


def test_parse_grid():
    assert parse_grid("cage.cells=16,24") == ("cage.cells", [16, 24])
    assert parse_grid("embedding.smoothing=positions,displacements") == (
        "embedding.smoothing", ["positions", "displacements"])
    assert parse_grid('animation.fixed=["a","b"],["c"]') == ("animation.fixed", [["a", "b"], ["c"]])
    assert parse_grid('scene.name="a,b",c') == ("scene.name", ["a,b", "c"])
    for bad in ("cage.cells", "cells=1,2", "cage.cells=1,,2", "cage.cells="):
        with pytest.raises(InputError, match="--grid"):
            parse_grid(bad)


def test_bad_grids_name_the_key(scene):
    with pytest.raises(InputError, match=r"cels: unknown key \(did you mean 'cells'\?\)"):
        load_sweep(scene, ["cage.cels=6,8"])
    with pytest.raises(InputError, match=r"unknown section"):
        load_sweep(scene, ["cag.cells=6,8"])
    with pytest.raises(InputError, match=r"cage.cells='x'.*cells"):
        load_sweep(scene, ["cage.cells=6,x"])
    with pytest.raises(InputError, match="given twice"):
        load_sweep(scene, ["cage.cells=6,8", "cage.cells=9"])
    with pytest.raises(InputError, match="value is given twice"):
        load_sweep(scene, ["cage.cells=6,6"])
    with pytest.raises(InputError, match="nothing to sweep"):
        load_sweep(scene, [])
    with pytest.raises(InputError, match="--repeats"):
        load_sweep(scene, ["cage.cells=6"], repeats=0)


def test_sweep_file(scene, tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[sweep]\nscene = "bar.toml"\nout = "res"\nrepeats = 2\ntiming = true\n'
                 '[sweep.set]\n"animation.frames" = 1\n[sweep.grid]\n"cage.cells" = [6, 8]\n'
                 '[sweep.grid.embedding]\ncentres = [20]\n')
    sw = load_sweep(f)
    assert sw.scene == scene.resolve() and sw.out == (tmp_path / "res").resolve() and sw.repeats == 2 and sw.timing
    assert sw.grid == {"cage.cells": [6, 8], "embedding.centres": [20]} and sw.fixed == {"animation.frames": 1}
    assert len(sw.runs()) == 4 and len({k for _, _, k in sw.runs()}) == 4
    f.write_text('[sweep]\nscene = "bar.toml"\nrepeat = 2\n')
    with pytest.raises(InputError, match=r"\[sweep\] repeat: unknown key"):
        load_sweep(f)
    f.write_text('[sweep]\nscene = "nope.toml"\n')
    with pytest.raises(InputError, match="nope.toml: no such scene file"):
        load_sweep(f)
    f.write_text('[sweep]\nscene = "bar.toml"\n[sweep.grid]\n"cage.cells" = 6\n')
    with pytest.raises(InputError, match=r"cage.cells: expected a non-empty list"):
        load_sweep(f)


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "primo.cli", "sweep", *map(str, args)], capture_output=True,
                          text=True, env=ENV, timeout=300)


def test_cli_errors_are_one_line(scene, tmp_path):
    r = cli(scene, "--grid", "cage.cels=6,8", "--out", tmp_path / "o")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "cels" in r.stderr, r.stderr
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    r = cli(scene, "--grid", "cage.cells=6,8", "--out", foreign)
    assert r.returncode == 2 and "holds files primo did not write" in r.stderr
    assert (foreign / "notes.txt").read_text() == "keep me"
    (tmp_path / "f").write_text("a file")
    r = cli(scene, "--grid", "cage.cells=6,8", "--out", tmp_path / "f")
    assert r.returncode == 2 and "not a folder" in r.stderr
    # a work folder primo did not make is never used nor removed
    w = work_dir(tmp_path / "o2")
    w.mkdir()
    (w / "x.json").write_text("{}")
    r = cli(scene, "--grid", "cage.cells=6,8", "--out", tmp_path / "o2", "--workers", "1")
    assert r.returncode == 2 and "not a primo sweep's work folder" in r.stderr and (w / "x.json").exists()
    r = cli(scene, "--grid", "cage.cells=6,8", "--out", tmp_path / "o4", "--scheduler", "tcp://127.0.0.1:1")
    assert r.returncode == 2 and r.stderr.startswith("primo: error: --scheduler tcp://127.0.0.1:1: cannot connect")
    assert r.stderr.count("\n") == 1 and not work_dir(tmp_path / "o4").exists() and not (tmp_path / "o4").exists()
    # a sweep already writing there
    with output_lock(tmp_path / "o3", wait=False):
        r = cli(scene, "--grid", "cage.cells=6,8", "--out", tmp_path / "o3")
    assert r.returncode == 2 and "another primo run" in r.stderr


def test_cli_sweep_replaces_its_own_output(scene, tmp_path, cluster):
    out = tmp_path / "o"
    for _ in range(2):  # the second run replaces the folder the first one wrote
        r = cli(scene, "--grid", "cage.cells=6,8", "--set", "animation.frames=1", "--out", out,
                "--scheduler", cluster)
        assert r.returncode == 0, r.stderr
        assert "2/2 runs done" in r.stdout and len(read_table(out)) == 2
    assert json.loads((out / MARKER).read_text())["command"].startswith("sweep ")
