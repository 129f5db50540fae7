"""Table 1 writer on a synthetic skinned capsule (the paper's model is another engineer's)."""
import csv

import numpy as np

from embedding.sampling import poisson_disk_centres
from primo.models.characters import capsule_model
from primo.output import MARKER, read_marker
from primo.reproduce.table1 import PAPER, lbs_centre_frames, table1


def test_frames_are_a_real_progressive_bend():
    V, F, W = capsule_model(14)
    s = poisson_disk_centres(V, F, 60, seed=0)
    U = lbs_centre_frames(V, F, W, s.C, s.fid, s.B, 10)
    size = np.abs(U).reshape(10, -1).max(axis=1)
    assert size[0] > 0 and (np.diff(size) > 0).all()
    assert (np.abs(U[-1]).max(axis=1) < 1e-12).sum() > 10  # the far end of the chain does not move


def test_table1_writes_csv_md_png(tmp_path):
    V, F, W = capsule_model(14)
    rows = table1(tmp_path, V, F, W, samples=(40, 80), frames=4, init_repeats=2, model_name="capsule")
    with open(tmp_path / "table1.csv") as fh:
        got = list(csv.DictReader(fh))
    assert list(got[0]) == ["samples", "method", "init_ms", "runtime_ms", "total_ms"]
    assert [(r["samples"], r["method"]) for r in got] == [
        (str(n), m) for n in (40, 80) for m in ("single", "multi", "scipy")
    ]
    for r in got:
        i, t, tot = float(r["init_ms"]), float(r["runtime_ms"]), float(r["total_ms"])
        assert t > 0 and abs(i + t - tot) < 1e-3
        assert (i == 0) == (r["method"] == "scipy")
    assert rows[0]["method"] == "single"
    md = (tmp_path / "table1.md").read_text()
    assert f"{PAPER['init']['multi'][0]:.2f}" in md and "os.cpu_count()" in md
    assert "5 cotangent Laplacian iterations on a band of 2 rings" in md and "mean nearest-neighbour" in md
    assert "| fused | unfused |" in md and "fused and unfused agree to" in md
    assert (tmp_path / "table1.png").read_bytes()[:4] == b"\x89PNG"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".") and p.name != MARKER]  # no temporaries left
    assert set(read_marker(tmp_path)["entries"]) == {"table1.csv", "table1.md", "table1.png", "smoothing.png"}  # a re-run may replace them
