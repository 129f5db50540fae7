"""Parameter sweeps: every combination of a grid of scene keys, run on Dask, one tidy table.

A sweep is a scene plus a grid ``{"section.key": [v1, v2, ...]}``; every
combination of the grid's values (and every repeat) is one *run*: the scene
built with :func:`primo.scene.load_scene` and the combination as overrides,
all its frames solved by :class:`primo.pipeline.Pipeline`. Runs are Dask tasks
(a :class:`distributed.LocalCluster` by default, or an existing scheduler).

Timings of runs that share cores are wrong, so a *timing* sweep runs at most
``per_host`` runs at a time on each machine (a file lock per slot in the
machine's temporary folder, whichever cluster or process holds it), each on
one BLAS thread. A quality sweep runs as many runs in parallel as the cluster
has threads. Every row records where it ran (host, worker) and under what load
(:func:`os.getloadavg` at the run's start and end).

Resuming: each finished run's rows go to ``KEY.json`` in a work folder beside
the output, ``.NAME.sweep-work`` (KEY hashes the scene file's text, the
overrides and the mode, so a changed scene never reuses stale results). An
interrupted sweep leaves the work folder; the next one skips the runs found
there. The work folder is removed once the table is published (see
:mod:`primo.output`).

A sweep file is TOML with one ``[sweep]`` table::

    [sweep]
    scene = "elephant.toml"      # relative to the sweep file
    out = "../results/elephant_sweep"
    repeats = 1
    timing = true
    [sweep.set]                  # fixed overrides of every run
    "animation.frames" = 20
    [sweep.grid]                 # the swept keys and their values
    "cage.cells" = [24, 28, 32]
"""
from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import io
import itertools
import json
import os
import platform
import shutil
import socket
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import embedding
import primo
from primo.errors import InputError
from primo.output import OutputError, atomic_dir, atomic_write_json, portable_path
from primo.pipeline import frames, pipeline_precompute
from primo.reproduce.measures import markdown_table, seam_measure, volume_change
from primo.run import TIMING_COLUMNS, frame_threads, timing_row
from primo.scene import load_scene, parse_override
from primo.threads import thread_limit

#: the marker of a work folder primo made (it removes only folders holding it)
WORK_MARKER = ".primo-sweep-work.json"
#: measured columns (besides the grid's, ``repeat`` and ``frame``), in table order
MEASURES = ["primo_ms", "embed_ms", "pose_ms", "solve_ms", "centres_ms", "interpolate_ms", "smooth_ms",
            "iterations", "energy", "stop_reason", "converged", "volume_change", "dihedral_change_max_deg",
            "dihedral_change_p99_deg"]
#: facts of a run, repeated on each of its rows
RUN_FACTS = ["n_cells", "n_centres", "setup_ms", "host", "worker", "pid", "load_start", "load_end",
             "timing_exclusive", "waited_s", "started", "run_s"]
#: what the plots show against each swept key (median over frames and repeats)
PLOTTED = ["primo_ms", "embed_ms", "iterations", "volume_change", "dihedral_change_p99_deg"]
SWEEP_KEYS = {"scene", "out", "repeats", "timing", "per_host", "set", "grid"}


@dataclass
class Sweep:
    """A validated sweep: the scene, its fixed overrides and the grid (in the user's order)."""

    scene: Path
    grid: dict[str, list] = field(default_factory=dict)
    fixed: dict[str, Any] = field(default_factory=dict)
    repeats: int = 1
    timing: bool = False
    per_host: int = 1
    out: Path | None = None

    def combinations(self) -> list[dict[str, Any]]:
        """Every combination of the grid's values, the last key varying fastest."""
        keys = list(self.grid)
        return [dict(zip(keys, vals)) for vals in itertools.product(*(self.grid[k] for k in keys))]

    def runs(self) -> list[tuple[dict, int, str]]:
        """``(combination, repeat, key)`` of every run, in table order.

        The key hashes the scene file, the overrides, the repeat, the mode and
        primo's own code, so a resumed sweep never mixes results of another scene or code.
        """
        text = self.scene.read_bytes()
        code = code_hash()
        out = []
        for combo in self.combinations():
            for rep in range(self.repeats):
                ident = json.dumps({"scene": hashlib.sha256(text).hexdigest(), "code": code, "fixed": self.fixed,
                                    "combo": combo, "repeat": rep, "timing": self.timing}, sort_keys=True)
                out.append((combo, rep, hashlib.sha256(ident.encode()).hexdigest()[:20]))
        return out


def code_hash() -> str:
    """SHA-256 of the Python sources of ``primo`` and ``embedding`` (the code that produces a run's numbers)."""
    h = hashlib.sha256()
    for pkg in (primo, embedding):
        root = Path(pkg.__file__).resolve().parent
        for p in sorted(root.rglob("*.py")):
            h.update(p.relative_to(root.parent).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def parse_grid(text: str) -> tuple[str, list]:
    """``"cage.cells=16,24"`` -> ``("cage.cells", [16, 24])``; each value is TOML (a bare word is a string)."""
    if "=" not in text:
        raise InputError(f"--grid {text!r}: expected section.key=v1,v2,...")
    key, values = text.split("=", 1)
    key = key.strip()
    parts, depth, quote, cur = [], 0, None, ""
    for ch in values:  # commas inside [..], {..} or quotes belong to one value
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0 and quote is None:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    if "." not in key or any(not p.strip() for p in parts):
        raise InputError(f"--grid {text!r}: expected section.key=v1,v2,... (no empty value)")
    return key, [parse_override(f"{key}={p}")[1] for p in parts]


def _flatten(d: dict, where: str, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, where, name + "."))
        else:
            out[name] = v
    return out


def load_sweep(path: str | os.PathLike, grid: list[str] | None = None, sets: list[str] | None = None,
               repeats: int | None = None, timing: bool | None = None, per_host: int | None = None) -> Sweep:
    """A sweep from a scene file (the grid from the command line) or a sweep file, validated.

    Every combination's scene is loaded (no work done) so that a bad key or
    value fails at once, naming it.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such scene or sweep file")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    sw = Sweep(scene=path.resolve())
    if "sweep" in raw:
        t = raw["sweep"]
        if set(raw) != {"sweep"} or not isinstance(t, dict):
            raise InputError(f"{path}: a sweep file holds only a [sweep] table (the scene goes in its own file)")
        for k in t:
            if k not in SWEEP_KEYS:
                raise InputError(f"{path}: [sweep] {k}: unknown key (expected one of {', '.join(sorted(SWEEP_KEYS))})")
        if not isinstance(t.get("scene"), str):
            raise InputError(f"{path}: [sweep] scene: required, the scene file (relative to the sweep file)")
        sw.scene = (path.resolve().parent / t["scene"]).resolve()
        if not sw.scene.is_file():
            raise InputError(f"{path}: [sweep] scene: {t['scene']}: no such scene file")
        if "out" in t:
            if not isinstance(t["out"], str):
                raise InputError(f"{path}: [sweep] out: expected a folder name")
            sw.out = Path(os.path.abspath(path.resolve().parent / t["out"]))
        for name, kind in (("repeats", int), ("timing", bool), ("per_host", int)):
            if name in t:
                if type(t[name]) is not kind:
                    raise InputError(f"{path}: [sweep] {name}: expected {kind.__name__}, got {t[name]!r}")
                setattr(sw, name, t[name])
        for name in ("set", "grid"):
            if not isinstance(t.get(name, {}), dict):
                raise InputError(f"{path}: [sweep] {name}: expected a table of section.key")
        sw.fixed = _flatten(t.get("set", {}), str(path))
        for k, v in _flatten(t.get("grid", {}), str(path)).items():
            if not isinstance(v, list) or not v:
                raise InputError(f"{path}: [sweep.grid] {k}: expected a non-empty list of values")
            sw.grid[k] = v
    for text in sets or []:
        k, v = parse_override(text)
        sw.fixed[k] = v
    for text in grid or []:
        k, vals = parse_grid(text)
        if k in sw.grid:
            raise InputError(f"--grid {k}: given twice")
        sw.grid[k] = vals
    if repeats is not None:
        sw.repeats = repeats
    if timing is not None:
        sw.timing = timing
    if per_host is not None:
        sw.per_host = per_host
    if not sw.grid:
        raise InputError(f"{path}: nothing to sweep: give --grid section.key=v1,v2,...")
    if sw.repeats < 1:
        raise InputError(f"--repeats: {sw.repeats}: must be at least 1")
    if sw.per_host < 1:
        raise InputError(f"--per-host: {sw.per_host}: must be at least 1")
    for k in sw.grid:
        if k in sw.fixed:
            raise InputError(f"--grid {k}: also fixed by --set or [sweep.set]")
        if k.startswith("output."):
            raise InputError(f"--grid {k}: a sweep writes no per-run output; sweep a key that changes the runs")
        if len({json.dumps(v, sort_keys=True) for v in sw.grid[k]}) != len(sw.grid[k]):
            raise InputError(f"--grid {k}: a value is given twice")
    for combo in sw.combinations():
        try:
            load_scene(sw.scene, {**sw.fixed, **combo})
        except InputError as exc:
            bad = ", ".join(f"{k}={v!r}" for k, v in combo.items())
            raise InputError(f"--grid ({bad}): {exc}") from None
    return sw


# ----------------------------------------------------------------------- one run (on a worker)


@contextlib.contextmanager
def host_slot(n_slots: int, poll_s: float = 0.05, base: Path | None = None):
    """Hold one of ``n_slots`` machine-wide slots (file locks in ``base``, by default the temporary folder).

    Yields the seconds waited for it.
    """
    base = Path(tempfile.gettempdir()) if base is None else Path(base)
    t0 = time.perf_counter()
    fds = []
    try:
        while True:
            for i in range(n_slots):
                fd = os.open(base / f"primo-sweep-timing-{i}.lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    os.close(fd)
                    continue
                fds.append(fd)
                break
            if fds:
                break
            time.sleep(poll_s)
        yield time.perf_counter() - t0
    finally:
        for fd in fds:
            os.close(fd)  # closing releases the lock


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return "local"


def run_one(scene_path: str, overrides: dict, timing: bool, per_host: int, slot_dir: str | None = None) -> dict:
    """Solve every frame of one combination; the run's facts and one row per frame (JSON-able)."""
    scene = load_scene(scene_path, overrides)
    slot = host_slot(per_host, base=slot_dir) if timing else contextlib.nullcontext(0.0)
    threads = thread_limit(1) if timing else frame_threads(scene)
    with slot as waited, threads:
        load_start = os.getloadavg()[0]
        started = time.time()
        t0 = time.perf_counter()
        pipe = pipeline_precompute(scene, progress=False)
        setup_ms = (time.perf_counter() - t0) * 1e3
        m = pipe.model
        rows = []
        for r in frames(pipe):
            row = dict(zip(TIMING_COLUMNS, timing_row(r)))
            sm = seam_measure(m.V, r.V, m.F)
            row.update(volume_change=volume_change(m.V, r.V, m.F), dihedral_change_max_deg=sm["max_deg"],
                       dihedral_change_p99_deg=sm["p99_deg"])
            rows.append(row)
        load_end = os.getloadavg()[0]
        run_s = time.perf_counter() - t0
    facts = {"n_cells": int(pipe.cage.n_cells), "n_centres": 0 if pipe.centres is None else len(pipe.centres),
             "setup_ms": setup_ms, "host": socket.gethostname(), "worker": _worker_name(), "pid": os.getpid(),
             "load_start": load_start, "load_end": load_end, "timing_exclusive": bool(timing), "waited_s": waited,
             "started": started, "run_s": run_s}
    return {"facts": facts, "rows": rows}


# ----------------------------------------------------------------------- the work folder


def work_dir(out: Path) -> Path:
    """The work folder of the sweep whose output folder is ``out``."""
    return out.with_name(f".{out.name}.sweep-work")


def open_work_dir(out: Path) -> Path:
    """Create (or reuse) the work folder; refuse one that primo did not make."""
    w = work_dir(out)
    if os.path.lexists(w):
        if w.is_symlink() or not w.is_dir() or not (w / WORK_MARKER).is_file():
            raise OutputError(f"{w}: exists but is not a primo sweep's work folder; move it away")
        return w
    w.parent.mkdir(parents=True, exist_ok=True)
    os.mkdir(w, 0o777)
    atomic_write_json(w / WORK_MARKER, {"written_by": "primo", "what": f"work folder of the sweep into {out.name}"})
    return w


def remove_work_dir(out: Path) -> None:
    w = work_dir(out)
    if w.is_dir() and not w.is_symlink() and (w / WORK_MARKER).is_file():
        for p in w.iterdir():  # only what primo writes there: the marker and KEY.json results
            if p.name != WORK_MARKER and not p.name.endswith(".json"):
                return
        shutil.rmtree(w)


def done_runs(w: Path) -> dict[str, dict]:
    """The results in the work folder, by key (unreadable files are ignored: they are run again)."""
    out = {}
    for p in sorted(w.glob("*.json")):
        if p.name == WORK_MARKER:
            continue
        with contextlib.suppress(OSError, ValueError):
            r = json.loads(p.read_text())
            if isinstance(r, dict) and isinstance(r.get("rows"), list) and isinstance(r.get("facts"), dict):
                out[p.stem] = r
    return out


# ----------------------------------------------------------------------- the sweep


def _client(scheduler: str | None, workers: int | None):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("primo sweep needs Dask: pip install 'dask[distributed]'") from None
    if scheduler is not None:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    n = workers or max(1, os.cpu_count() or 1)
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=50)  # a worker stopped mid-run (Ctrl-C) logs errors that are no news
    return Client(cluster), cluster


def run_sweep(sw: Sweep, out: Path, *, scheduler: str | None = None, workers: int | None = None,
              force: bool = False, progress: bool = True, stop_after: int | None = None,
              slot_dir: str | None = None) -> dict:
    """Run every missing run of ``sw`` on Dask, then publish the table and plots into ``out``.

    ``stop_after`` (tests): raise KeyboardInterrupt once that many new runs are done,
    as an interruption would. ``slot_dir`` (tests): where the per-machine timing
    slots live (default: the temporary folder, shared by every sweep on the machine).

    Returns
    -------
    dict
        ``runs``, ``resumed`` (runs found done), ``rows``, ``out``, the load range.
    """
    runs = sw.runs()
    w = open_work_dir(out)
    done = done_runs(w)
    todo = [(c, r, k) for c, r, k in runs if k not in done]
    resumed = len(runs) - len(todo)
    if progress:
        print(f"primo: sweep of {len(runs)} runs ({len(sw.combinations())} combinations x {sw.repeats} repeats"
              f"{', timing: one run at a time per machine' if sw.timing and sw.per_host == 1 else ''})"
              f"{f'; {resumed} already done' if resumed else ''}", flush=True)
    interrupted: list = []
    if todo:
        try:
            client, cluster = _client(scheduler, workers)
        except BaseException:
            if not done:
                remove_work_dir(out)  # nothing to resume: leave nothing behind
            raise
        try:
            from distributed import as_completed

            futs = {client.submit(run_one, str(sw.scene), {**sw.fixed, **c}, sw.timing, sw.per_host, slot_dir,
                                  key=f"primo-sweep-{k}", pure=False): k for c, r, k in todo}
            new = 0
            interrupted.append(lambda: f"primo: sweep stopped: {resumed + new} of {len(runs)} runs kept in {w}; "
                                       "the same command continues from there")
            combo = {k: c for c, r, k in todo}
            for fut in as_completed(list(futs)):
                try:
                    res = fut.result()
                except InputError as exc:  # one combination is bad input: say which
                    where = ", ".join(f"{key}={val!r}" for key, val in combo[futs[fut]].items())
                    raise InputError(f"{str(exc).splitlines()[0]} (in the sweep's run {where})") from None
                atomic_write_json(w / f"{futs[fut]}.json", res)
                done[futs[fut]] = res
                new += 1
                if progress:
                    print(f"primo: sweep: {resumed + new}/{len(runs)} runs done", flush=True)
                if stop_after is not None and new >= stop_after:
                    raise KeyboardInterrupt
        except BaseException:
            if interrupted and progress:
                print(interrupted[0](), file=sys.stderr, flush=True)
            raise
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    header, table = tidy_table(sw, runs, done)
    with atomic_dir(out, force=force) as tmp:
        buf = io.StringIO()
        wr = csv.writer(buf, lineterminator="\n")
        wr.writerow(header)
        wr.writerows(table)
        (tmp / "sweep.csv").write_text(buf.getvalue())
        plots = plot_sweep(tmp, sw, header, table)
        (tmp / "README.md").write_text(readme(sw, runs, done, plots))
        loads = [done[k]["facts"][c] for _, _, k in runs for c in ("load_start", "load_end")]
        summary = {"scene": _portable(sw.scene), "grid": sw.grid, "fixed": sw.fixed, "repeats": sw.repeats,
                   "timing": sw.timing, "per_host": sw.per_host, "runs": len(runs), "rows": len(table),
                   "resumed": resumed, "load_min": min(loads), "load_max": max(loads),
                   "hosts": sorted({done[k]["facts"]["host"] for _, _, k in runs}),
                   "workers": sorted({done[k]["facts"]["worker"] for _, _, k in runs}), "plots": plots}
        atomic_write_json(tmp / "sweep.json", summary)
    remove_work_dir(out)
    return {**summary, "out": str(out)}


def _portable(p: Path) -> str:
    return portable_path(p)


def _cell(v):
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return repr(round(v, 6)) if abs(v) >= 1e6 else f"{v:.10g}"  # e.g. a Unix time, to the microsecond
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return v


def tidy_table(sw: Sweep, runs: list, done: dict) -> tuple[list[str], list[list]]:
    """One row per run, repeat and frame, in the order of :meth:`Sweep.runs` then frames."""
    header = list(sw.grid) + ["repeat", "frame"] + MEASURES + RUN_FACTS + ["run_key"]
    table = []
    for combo, rep, key in runs:
        res = done[key]
        for row in res["rows"]:
            table.append([_cell(combo[k]) for k in sw.grid] + [rep, row["frame"]]
                         + [_cell(row[c]) for c in MEASURES] + [_cell(res["facts"][c]) for c in RUN_FACTS] + [key])
    return header, table


def combination_rows(sw: Sweep, runs: list, done: dict) -> list[dict]:
    """One row per combination: medians over its frames and repeats, and where and under what load it ran."""
    out = []
    for combo in sw.combinations():
        rs = [done[k] for c, _, k in runs if c == combo]
        frame_rows = [row for r in rs for row in r["rows"]]
        row = {k: _cell(v) for k, v in combo.items()}
        row.update(n_cells=rs[0]["facts"]["n_cells"], n_centres=rs[0]["facts"]["n_centres"], frames=len(frame_rows))
        for m in PLOTTED:
            row[m] = float(np.median([float(f[m]) for f in frame_rows]))
        row["converged"] = f"{sum(bool(f['converged']) for f in frame_rows)}/{len(frame_rows)}"
        row["setup_ms"] = float(np.median([r["facts"]["setup_ms"] for r in rs]))
        loads = [r["facts"][c] for r in rs for c in ("load_start", "load_end")]
        row["load"] = f"{min(loads):.1f}-{max(loads):.1f}"
        row["where"] = ", ".join(sorted({f"{r['facts']['host']} {r['facts']['worker']}" for r in rs}))
        out.append(row)
    return out


def readme(sw: Sweep, runs: list, done: dict, plots: list[str]) -> str:
    """The output folder's README: what was swept, medians per combination, and the load."""
    rows = combination_rows(sw, runs, done)
    cols = list(sw.grid) + ["n_cells", "n_centres", "frames"] + PLOTTED + ["converged", "setup_ms", "load", "where"]
    fixed = ", ".join(f"`{k} = {json.dumps(v)}`" for k, v in sw.fixed.items()) or "none"
    mode = (f"timing runs: at most {sw.per_host} run(s) at a time per machine, one BLAS thread each" if sw.timing
            else "quality runs: as many at a time as the cluster has threads (times measured under shared cores)")
    return (f"# Sweep of {_portable(sw.scene)}\n\n"
            f"Written by `primo sweep`. {len(runs)} runs ({len(sw.combinations())} combinations x {sw.repeats} "
            f"repeats); fixed overrides: {fixed}; {mode}. Machine: {platform.machine()}, {os.cpu_count()} cores.\n\n"
            "Medians over frames and repeats (`sweep.csv` has every frame; `load` is the 1-minute load average "
            "at the runs' start and end: above the core count, absolute times are inflated by other work):\n\n"
            + markdown_table(rows, cols) + "\n" + "".join(f"![{p}]({p})\n" for p in plots))


def plot_sweep(folder: Path, sw: Sweep, header: list[str], table: list[list]) -> list[str]:
    """``plot_KEY.png`` per swept key: each measure's median (frames, repeats) against the key's values,
    one line per combination of the other keys."""
    import matplotlib  # heavy: only for the figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    col = {h: i for i, h in enumerate(header)}
    keys = list(sw.grid)
    names = []
    for k in keys:
        others = [o for o in keys if o != k]
        xs = [_cell(v) for v in sw.grid[k]]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in sw.grid[k])
        fig, axes = plt.subplots(1, len(PLOTTED), figsize=(3.6 * len(PLOTTED), 3.4), dpi=100, squeeze=False)
        groups = sorted({tuple(r[col[o]] for o in others) for r in table}, key=str)
        for ax, meas in zip(axes[0], PLOTTED):
            for g in groups:
                ys = []
                for x in xs:
                    vals = [float(r[col[meas]]) for r in table
                            if r[col[k]] == x and tuple(r[col[o]] for o in others) == g]
                    ys.append(np.median(vals) if vals else np.nan)
                xv = [float(x) for x in xs] if numeric else list(range(len(xs)))
                label = ", ".join(f"{o}={v}" for o, v in zip(others, g)) or None
                ax.plot(xv, ys, "o-", label=label)
            if not numeric:
                ax.set_xticks(range(len(xs)), [str(x) for x in xs])
            ax.set_xlabel(k)
            ax.set_title(meas, fontsize=10)
            ax.grid(True, alpha=0.3)
        if others:
            axes[0][0].legend(fontsize=7)
        fig.suptitle(f"{sw.scene.stem}: median over frames and repeats against {k}", fontsize=10)
        fig.tight_layout()
        name = f"plot_{k.replace('.', '_')}.png"
        fig.savefig(folder / name)
        plt.close(fig)
        names.append(name)
    return names
