"""Screenshot of `primo edit --mesh` in headless Chromium: the Stanford Armadillo with no skeleton,
a sphere region around its right hand moved up and out and turned (a region gizmo), its feet held.

    PYTHONPATH=. python scripts/edit_mesh_screenshot.py [--out results/edit/editor_mesh.png]

Needs ../shared/data/armadillo_5k.obj and chromium.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", type=Path, default=ROOT.parent / "shared/data/armadillo_5k.obj")
    ap.add_argument("--out", type=Path, default=ROOT / "results/edit/editor_mesh.png")
    args = ap.parse_args(argv)
    import os

    from browser import Browser, chromium_path, wait_for

    from primo.edit import EditSession, Editor, mesh_scene
    from primo.scene import scene_from_dict

    if chromium_path() is None:
        print("chromium is not installed", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as d:
        os.chdir(d)  # Save (not pressed here) would write beside the working folder
        raw = mesh_scene(args.mesh, handles=["hand=sphere:56.3,71.6,-24.9,14"], fixed=["feet=box:-70,-60,-70,70,-42,70"])
        s = EditSession(scene_from_dict(raw, name=f"--mesh {args.mesh}"), raw, source=f"--mesh {args.mesh}")
        ed = Editor(s, port=8766, save_path=Path(d) / "armadillo_5k_edited.toml")
        br = Browser(1000, 700)
        try:
            br.goto(ed.url)
            wait_for(lambda: (br.screenshot().std() > 20) or None, timeout=120, every=1.0)
            R, pos = s.handle_pose(0)
            for k in range(1, 11):  # a drag, one update at a time: up and out by (20, 20, 0), turning 29 degrees
                ed.move_handle(0, Rotation.from_rotvec([0.0, 0.0, 0.05 * k]).as_quat(scalar_first=True),
                               pos + np.array([2.0, 2.0, 0.0]) * k)
                ed.idle(120)
            assert np.allclose(s.handle_pose(0)[1], pos + [20, 20, 0])
            for kind in ("mousePressed", "mouseReleased"):  # dismiss the software-WebGL notice
                br.call("Input.dispatchMouseEvent", type=kind, x=288, y=81, button="left", clickCount=1)
            time.sleep(5)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            br.screenshot_png(args.out)
            print(f"wrote {args.out}: {s.last_stats}")
        finally:
            br.close()
            ed.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
