"""Server-side time of one `primo edit` drag update on the default scene (a benchmark, not a test).

A drag is replayed as gizmo events, each a small rotation of a driven bone
beyond the previous one; every event is applied synchronously through
Editor.update (key the local rotation, forward kinematics, warm-started PriMO
solve, embedding, new vertices into the page's messages), with a headless
Chromium connected when one is installed, so the messages really go out.
The baseline, in the same process, is the batch run's per-frame time of the
same scene (Pipeline.frame over its animation).

    PYTHONPATH=. python scripts/bench_edit.py [--out results/edit] [--no-browser] [--ab] [--screenshot PATH]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def _stats(x) -> dict:
    x = np.asarray(x, dtype=float)
    return {"median": round(float(np.median(x)), 2), "p90": round(float(np.percentile(x, 90)), 2),
            "max": round(float(x.max()), 2), "n": int(len(x))}


def drag(ed, bone: str, frame: int, step_deg: float, events: int, axis=(0, 0, 1)) -> list:
    s = ed.s
    b = s.pipe.model.bone_names.index(bone)
    ed.update({"frame": ("frame", frame)})
    R0, pos = s.bone_pose(b)
    rows = []
    for k in range(1, events + 1):
        q = Rotation.from_matrix(Rotation.from_rotvec(np.deg2rad(step_deg * k) * np.asarray(axis, float)).as_matrix()
                                 @ R0).as_quat(scalar_first=True)
        c0 = time.process_time()
        st = ed.update({f"/bone/{bone}": (("bone", b), q, pos)})
        rows.append([st.total_ms, st.primo_ms, st.embed_ms, st.iterations, (time.process_time() - c0) * 1e3])
    return rows


def markdown_table(out: dict) -> str:
    """The figures as a Markdown table (for results/edit/README.md)."""
    b = out["batch_frame_ms"]["median"]
    lines = ["| drag | update ms median / p90 / max | CPU ms median | PriMO ms median | embedding ms median | "
             "Newton iterations median / max | update / batch frame |", "|---|---|---|---|---|---|---|"]
    for k, v in out["drags"].items():
        u = v["update_ms"]
        lines.append(f"| {k} | {u['median']:.1f} / {u['p90']:.1f} / {u['max']:.1f} | {v['update_cpu_ms']['median']:.1f} | "
                     f"{v['primo_ms']['median']:.1f} | {v['embed_ms']['median']:.2f} | "
                     f"{v['iterations']['median']:.0f} / {v['iterations']['max']:.0f} | {u['median'] / b:.2f} |")
    lines.append(f"| batch frame (baseline) | {b:.1f} / {out['batch_frame_ms']['p90']:.1f} / "
                 f"{out['batch_frame_ms']['max']:.1f} | {out['batch_frame_cpu_ms']['median']:.1f} | | | | 1 |")
    lines.append(f"\nload average {' '.join(out['loadavg_before'])} before, {' '.join(out['loadavg_after'])} after; "
                 f"browser connected: {out['browser_connected']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=ROOT / "scenes" / "default.toml")
    ap.add_argument("--out", type=Path, default=None, help="write bench.json here")
    ap.add_argument("--no-browser", action="store_true")
    ap.add_argument("--screenshot", type=Path, help="also save a screenshot of the page (needs chromium)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ab", action="store_true",
                    help="also replay every drag without the mid-drag extrapolated warm start (interleaved)")
    args = ap.parse_args(argv)

    from browser import Browser, chromium_path, wait_for

    from primo.edit import EditSession, Editor, raw_scene
    from primo.scene import load_scene

    scene = load_scene(args.scene)
    load0 = open("/proc/loadavg").read().split()[:3]
    with threadpool_limits(1):
        session = EditSession(scene, raw_scene(args.scene))
        p = session.pipe
        # Baseline: the batch run's frames of the same scene, same process, one pass before each
        # repeat of the drags (interleaved, so that a change of machine load hits both).
        base, base_cpu = [], []

        def baseline_pass():
            p.reset()
            for f in range(p.n_frames):
                c0 = time.process_time()
                r = p.frame(f)
                base_cpu.append((time.process_time() - c0) * 1e3)
                base.append(r.primo_ms + r.embed_ms)
            p.reset()
        ed = Editor(session, port=8765)
        br = None
        if not args.no_browser and chromium_path() is not None:
            br = Browser(1000, 700)
            br.goto(ed.url)
            wait_for(lambda: (br.screenshot().std() > 20) or None, timeout=120, every=1.0)
            time.sleep(2)
        try:
            cases = {"slow drag, 1 deg per event (right_upper_arm, frame 12)": ("right_upper_arm", 12, 1.0, 40, (0, 0, 1)),
                     "fast drag, 4 deg per event (right_upper_arm, frame 12)": ("right_upper_arm", 12, 4.0, 15, (0, 0, 1)),
                     "knee, 2 deg per event (left_shin, frame 20)": ("left_shin", 20, 2.0, 20, (-1, 0, 0))}
            res = {}
            keys0 = {b: dict(k) for b, k in session.keys.items()}
            modes = [True, False] if args.ab else [True]
            for name, (bone, f, step, n, axis) in cases.items():
                rows = {m: [] for m in modes}
                for _ in range(args.repeats):
                    for mode in modes:  # interleaved, so that a change of load hits both
                        # Each repeat starts from the scene's own keys again (the settling solve is not counted).
                        session.keys = {b: dict(k) for b, k in keys0.items()}
                        session._repose()
                        session.extrapolate_drags = mode
                        if mode:
                            baseline_pass()
                        rows[mode] += drag(ed, bone, f, step, n, axis)
                session.extrapolate_drags = True
                for mode in modes:
                    A = np.asarray(rows[mode])
                    res[name if mode else name + " [no extrapolation]"] = {
                        "update_ms": _stats(A[:, 0]), "update_cpu_ms": _stats(A[:, 4]), "primo_ms": _stats(A[:, 1]),
                        "embed_ms": _stats(A[:, 2]), "iterations": _stats(A[:, 3])}
            if br is not None and args.screenshot:
                # The README's picture: mid-animation, the software-WebGL notice dismissed.
                session.keys = {b: dict(k) for b, k in keys0.items()}
                session._repose()
                ed.update({"frame": ("frame", 16)})
                ed._slider.value = 16
                ed.idle()
                for kind in ("mousePressed", "mouseReleased"):
                    br.call("Input.dispatchMouseEvent", type=kind, x=288, y=81, button="left", clickCount=1)
                time.sleep(5)
                args.screenshot.parent.mkdir(parents=True, exist_ok=True)
                br.screenshot_png(args.screenshot)
        finally:
            if br is not None:
                br.close()
            ed.close()
    load1 = open("/proc/loadavg").read().split()[:3]
    out = {"scene": str(args.scene.relative_to(ROOT)), "vertices": p.model.n_vertices, "cells": p.cage.n_cells,
           "centres": 0 if p.centres is None else len(p.centres), "browser_connected": br is not None,
           "blas_threads": 1, "repeats": args.repeats, "loadavg_before": load0, "loadavg_after": load1,
           "batch_frame_ms": _stats(base), "batch_frame_cpu_ms": _stats(base_cpu), "drags": res,
           "ratio_update_to_batch_frame": {k: round(v["update_ms"]["median"] / float(np.median(base)), 2)
                                           for k, v in res.items()}}
    print(json.dumps(out, indent=2))
    print(markdown_table(out))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bench.json").write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
