"""The ``primo`` command line.

Every command validates its input, and its output folder, before any work
starts. Exit statuses: 0 success; 2 bad input or an unusable output location
(one line on standard error naming the file, key or path); 1 an internal error
(a bug: one line, the traceback in a log file whose path is printed, or on the
terminal with ``--debug``); 3 ``run --strict`` with frames that did not
converge; 128 + n when stopped by signal n (SIGINT, SIGTERM, SIGHUP), after
removing the unfinished output.
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
import time
from pathlib import Path

from primo.errors import InputError

from primo.models.catalogue import CHARACTERS as BUILT_IN


def model_from_args(args: argparse.Namespace):
    """The model a command's ``--character`` or ``--mesh/--skeleton/--weights`` name, rigged
    (:func:`primo.models.load.load_model` of the ``[model]`` section they spell)."""
    from primo.models.load import load_model
    from primo.scene import ModelSpec

    if args.mesh is None and (args.skeleton is not None or args.weights is not None):
        given = "--skeleton" if args.skeleton is not None else "--weights"
        raise InputError(f"{given}: applies to --mesh; a built-in --character has its own skeleton and weights")
    if args.mesh is not None:
        if args.skeleton is None and args.weights is None:
            raise InputError(f"{args.mesh}: a mesh alone has no domains; give --skeleton (and optionally --weights)")
        return load_model(ModelSpec(mesh=Path(args.mesh), skeleton=args.skeleton, weights=args.weights,
                                    normalise_weights=args.normalise_weights), where="--mesh")
    try:
        return load_model(ModelSpec(character=args.character, vertices=args.vertices))
    except InputError as exc:
        raise InputError(f"--character: {exc}") from None


def cmd_rig(args: argparse.Namespace) -> int:
    with _output_folder(args.out, args.force, "rig"):
        return _rig(args)


def _rig(args: argparse.Namespace) -> int:
    from primo.rig_report import write_rig_report

    t0 = time.perf_counter()
    model = model_from_args(args)
    seconds = time.perf_counter() - t0
    extra = {"load_and_rig_seconds": round(seconds, 3)}
    if args.compare_weights and args.weights is not None:
        from primo.models.weights import bone_heat_weights, dominant_bone_agreement

        t1 = time.perf_counter()
        W = bone_heat_weights(model.V, model.F, model.C, model.BE)
        extra["bone_heat_seconds"] = round(time.perf_counter() - t1, 3)
        extra["bone_heat_dominant_agreement"] = round(dominant_bone_agreement(W, model.W), 4)
    out = Path(args.out)
    facts = write_rig_report(model, out, extra=extra, force=args.force)
    print(f"{facts['name']}: {facts['vertices']} vertices, {facts['triangles']} triangles, "
          f"{facts['bones']} bones, closed={facts['closed']}, genus {facts['genus']} "
          f"(loaded and rigged in {seconds:.2f} s)")
    if "bone_heat_dominant_agreement" in extra:
        print(f"bone heat agrees with the given weights on the dominant bone of "
              f"{100 * extra['bone_heat_dominant_agreement']:.1f}% of vertices")
    print(f"wrote {out / 'model.png'}, {out / 'report.md'}, {out / 'report.json'}")
    return 0


def _load_scene(args: argparse.Namespace):
    from primo.scene import load_scene, parse_override

    overrides = dict(parse_override(x) for x in (args.set or []))
    if getattr(args, "frames", None) is not None:
        overrides["animation.frames"] = args.frames
    if getattr(args, "out", None) is not None:
        overrides["output.dir"] = os.path.abspath(args.out)  # a link stays a link: check_output_dir decides
    if getattr(args, "export", None) is not None:
        from primo.export import parse_formats

        overrides["output.export"] = parse_formats(args.export)
    return load_scene(args.scene, overrides)


@contextlib.contextmanager
def _output_folder(out, force: bool, what: str, *, into: bool = False):
    """Check ``out`` (fast, before any set-up work) and hold its lock for the whole command."""
    from primo.output import allow_replace, check_output_dir, clean_leftovers, output_lock, run_identity

    out = check_output_dir(out, force=force, into=into)
    if force:
        allow_replace(out)
    run_identity({"command": what})
    with output_lock(out, wait=False):
        for note in clean_leftovers(out):  # before the set-up: a killed run's leftovers may fill the disk
            print(f"primo: note: {note}", flush=True)
        yield out


def cmd_run(args: argparse.Namespace) -> int:
    from primo.output import check_output_dir, portable_path

    if args.out is not None:
        check_output_dir(args.out, force=args.force)  # a bad --out fails before the scene is even read
    scene = _load_scene(args)
    with _output_folder(scene.output.dir, args.force, f"run {portable_path(scene.path)}") as out:
        from primo.run import convergence_line, run_scene

        t0 = time.perf_counter()
        s = run_scene(scene, progress=not args.quiet, force=args.force)
    print(f"{s['name']}: {s['frames']} frames, {s['vertices']} vertices, {s['cells']} cells, "
          f"{s['centres']} centres, {s['domains']['count']} domains in {time.perf_counter() - t0:.1f} s")
    print(f"  PriMO solve  median {s['primo_ms']['median']:8.2f} ms  p95 {s['primo_ms']['p95']:8.2f} ms "
          f"({s['iterations']['median']:.0f} iterations, back-end {s['solver_backend']})")
    print(f"  embedding    median {s['embed_ms']['median']:8.2f} ms  p95 {s['embed_ms']['p95']:8.2f} ms")
    for mg in s["domains"]["merges"]:
        print(f"  {mg}")
    print(f"wrote {out}/ (summary.json, timings.csv, frames.png, timings.png"
          f"{', meshes/' if scene.output.meshes != 'none' else ''})")
    if scene.output.export:
        print(f"  exported {', '.join(scene.output.export)} into {out}/")
    print(f"primo: {convergence_line(s)}")
    if args.strict and not s["converged"]:
        print(f"primo: error: --strict: {len(s['unconverged_frames'])} frame(s) did not converge", file=sys.stderr)
        return 3
    return 0


def cmd_edit(args: argparse.Namespace) -> int:
    from primo.edit import edit_main
    from primo.scene import parse_override

    overrides = dict(parse_override(x) for x in (args.set or []))
    if args.frames is not None:
        overrides["animation.frames"] = args.frames
    return edit_main(args.scene, overrides, host=args.host, port=args.port, up=args.up, save=args.save,
                     mesh=args.mesh, skeleton=args.skeleton, handles=args.handle or [], fixed=args.fixed or [])


def cmd_info(args: argparse.Namespace) -> int:
    from primo.pipeline import pipeline_precompute
    from primo.run import describe, format_info

    scene = _load_scene(args)
    print(format_info(describe(pipeline_precompute(scene, progress=False, solver=False))))  # no factorisation
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from primo.run import bench_scene, format_info

    scene = _load_scene(args)
    print(format_info(bench_scene(scene, repeats=args.repeats, progress=not args.quiet)))
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from primo.reproduce import REPRODUCTIONS, run_reproduction

    from primo.reproduce import RESULTS

    names = list(REPRODUCTIONS) if args.name == "all" else [args.name]
    if args.name != "all" and args.name not in REPRODUCTIONS:
        raise InputError(f"reproduce: unknown reproduction {args.name!r}; choose one of all, {', '.join(REPRODUCTIONS)}")
    outs = {}
    for name in names:
        if args.out is None:
            outs[name] = RESULTS / name
        else:
            outs[name] = Path(args.out) / name if args.name == "all" else Path(args.out)
    from primo.output import check_files_into, check_output_dir

    for name in names:  # every folder checked before the first reproduction starts
        if name in _WRITES_INTO:
            check_files_into(outs[name], _WRITES_INTO[name](), force=args.force)
        else:
            check_output_dir(outs[name], force=args.force)
    t_all = time.perf_counter()
    for name in names:
        t0 = time.perf_counter()
        print(f"primo: reproducing {name}: {REPRODUCTIONS[name][1]}", flush=True)
        with _output_folder(outs[name], args.force, f"reproduce {name}", into=name in _WRITES_INTO):
            run_reproduction(name, outs[name])
        print(f"primo: {name} done in {time.perf_counter() - t0:.1f} s", flush=True)
    if len(names) > 1:
        print(f"primo: reproduce all done in {time.perf_counter() - t_all:.1f} s")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from primo.output import check_output_dir, portable_path
    from primo.sweep import load_sweep, run_sweep

    if args.out is not None:
        check_output_dir(args.out, force=args.force)  # a bad --out fails before the sweep is even read
    sw = load_sweep(args.scene, args.grid, args.set, args.repeats, True if args.timing else None, args.per_host)
    if args.out is not None:
        out = Path(os.path.abspath(args.out))
    elif sw.out is not None:
        out = sw.out
    else:
        from primo.scene import load_scene

        d = Path(os.path.abspath(load_scene(sw.scene, sw.fixed).output.dir))
        out = d.with_name(d.name + "_sweep")
    with _output_folder(out, args.force, f"sweep {portable_path(args.scene)}") as out:
        t0 = time.perf_counter()
        s = run_sweep(sw, out, scheduler=args.scheduler, workers=args.workers, force=args.force,
                      progress=not args.quiet)
    print(f"primo: sweep: {s['runs']} runs ({s['resumed']} resumed), {s['rows']} rows in "
          f"{time.perf_counter() - t0:.1f} s; load average {s['load_min']:.1f}-{s['load_max']:.1f}")
    print(f"wrote {out}/ (sweep.csv, sweep.json, README.md, {', '.join(s['plots'])})")
    return 0


#: reproductions that write their files into the folder (keeping others) instead of replacing it
def _table1_files() -> tuple[str, ...]:
    from primo.reproduce.table1 import TABLE1_FILES

    return TABLE1_FILES


#: reproductions that write their files into a folder (keeping the rest), with the names they write
_WRITES_INTO = {"table1": _table1_files}

FORCE_HELP = ("replace the output folder even if primo did not write it: DELETES EVERYTHING IN IT; "
              "if it is a symbolic link, the link (never its target) is replaced by a new folder. "
              "Files and devices are never replaced")


def _add_scene_args(p: argparse.ArgumentParser, *, out: bool = True) -> None:
    p.add_argument("--frames", type=int, help="number of frames (overrides [animation] frames)")
    if out:
        p.add_argument("--out", help="output folder (overrides [output] dir); primo replaces only a folder it "
                                     "wrote itself (marked by .primo-output.json), see --force")
        p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override any scene key, e.g. --set embedding.centres=200 (repeatable)")


def _add_model_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model")
    g.add_argument("--character", default="armadillo", choices=BUILT_IN,
                   help="a built-in character (default: armadillo); stanford-armadillo and table1 "
                        "read ../shared/data and fall back to the built-in one")
    g.add_argument("--vertices", type=int, default=None, help="exact vertex count of a built-in character")
    g.add_argument("--mesh", type=Path, help="a closed triangle mesh (OBJ, PLY, OFF) instead of a character")
    g.add_argument("--skeleton", type=Path, help="its skeleton (libigl TGF)")
    g.add_argument("--weights", type=Path, help="its skinning weights (libigl DMAT); computed by bone heat when absent")
    g.add_argument("--normalise-weights", action="store_true", help="rescale weight rows to sum to 1")


def package_version() -> str:
    """The installed distribution's version; ``primo.__version__`` when primo runs from a folder not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("primo")
    except PackageNotFoundError:
        import primo

        return primo.__version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="primo",
        description="Volumetric PriMO deformation with multi-domain RBF surface embedding.",
    )
    parser.add_argument("--version", action="version", version=f"primo {package_version()}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors (internal errors "
                                                              "otherwise write theirs to a log file)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("rig", help="load a model, rig it, write a picture coloured by domain and a report",
                       description="Load a built-in character or mesh files, compute weights if missing, "
                                   "and write model.png, report.md and report.json.")
    _add_model_args(p)
    p.add_argument("--compare-weights", action="store_true",
                   help="with --weights: also compute bone-heat weights and report how often the dominant bone agrees")
    p.add_argument("--out", default="results/rig", help="output folder (default: results/rig); primo replaces "
                                                        "only a folder it wrote itself, see --force")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.set_defaults(func=cmd_rig)

    p = sub.add_parser("run", help="run a scene: deformed meshes, timings.csv, summary.json, pictures",
                       description="Run every frame of a scene file: the PriMO solve, the embedding and the seam "
                                   "smoothing, each timed. Results go to a temporary folder renamed at the end.")
    p.add_argument("scene", type=Path, help="the scene file (TOML), e.g. scenes/default.toml, or the name of a "
                                            "bundled scene: default, fig4, ... (an existing path wins)")
    _add_scene_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 3 when a frame's solve did not converge (the outputs are still written)")
    p.add_argument("--export", metavar="FORMATS",
                   help="also write the animation as pc2,gltf,obj,gif,mp4 (comma-separated; overrides [output] export)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("edit", help="edit a scene in the browser: drag bones and handles, PriMO follows",
                       description="Start a local web page (viser) showing the scene's deformed surface with a "
                                   "gizmo per driven bone and drag handle; dragging re-solves PriMO and the "
                                   "embedding. Save writes the edit as a scene file that primo run accepts.")
    p.add_argument("scene", type=Path, nargs="?", help="the scene file (or --mesh M instead)")
    _add_scene_args(p, out=False)
    g = p.add_argument_group("a mesh with no scene file (Save writes one)")
    g.add_argument("--mesh", type=Path, help="edit this mesh (OBJ, OFF, PLY, ...)")
    g.add_argument("--skeleton", type=Path, help="its skeleton (libigl .tgf): a rotation gizmo per bone")
    g.add_argument("--handle", action="append", metavar="REGION",
                   help="a region to move and turn: [NAME=]sphere:x,y,z,r, box:x0,y0,z0,x1,y1,z1 or "
                        "vertices:i,j,... (repeatable)")
    g.add_argument("--fixed", action="append", metavar="REGION", help="a region held in place (same forms; repeatable)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; the next free one if taken)")
    p.add_argument("--up", default="+y", help="up axis of the view: +y (default), +z, -y, ...")
    p.add_argument("--save", type=Path, help="where Save writes (default SCENE_edited.toml beside the scene, "
                                                "MESH_edited.toml in this folder with --mesh)")
    p.set_defaults(func=cmd_edit)

    p = sub.add_parser("info", help="what a scene would build (cells, domains, centres, merges), without solving")
    p.add_argument("scene", type=Path)
    _add_scene_args(p, out=False)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("bench", help="timing studies: a scene's stages, or (no scene) the PriMO solver benchmark",
                       description="With a scene: time its frames REPEATS times and print medians per stage. "
                                   "Without a scene: the PriMO solver benchmark (Armadillo arm raise at 24, 32 "
                                   "and 40 cells, back-ends, scaling plot) into results/primo_bench; its options: "
                                   "python -m primo.bench --help.")
    p.add_argument("scene", type=Path, help="a scene file; omit it for the solver benchmark")
    _add_scene_args(p, out=False)
    p.add_argument("--repeats", type=int, default=3, help="passes over the frames (default 3)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("sweep", help="run every combination of a grid of scene keys on Dask: one tidy table, plots",
                       description="Run a scene for every combination of --grid values (and --repeats) on a Dask "
                                   "cluster (a local one unless --scheduler); write sweep.csv (one row per run, "
                                   "repeat and frame), sweep.json and plots. Resumable: an interrupted sweep "
                                   "skips the runs already done. SCENE may be a sweep file with a [sweep] table.")
    p.add_argument("scene", type=Path, help="a scene file, or a sweep file ([sweep] scene, grid, set, ...)")
    p.add_argument("--grid", action="append", metavar="SECTION.KEY=V1,V2,...",
                   help="a swept key and its values (TOML), e.g. --grid cage.cells=16,24 (repeatable)")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="a fixed override of every run")
    p.add_argument("--repeats", type=int, default=None, help="runs of each combination (default 1)")
    p.add_argument("--timing", action="store_true",
                   help="timing runs: at most --per-host runs at a time per machine, one thread each")
    p.add_argument("--per-host", type=int, default=None, help="timing runs at a time per machine (default 1)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler (default: a local cluster)")
    p.add_argument("--workers", type=int, default=None, help="local cluster workers (default: one per core)")
    p.add_argument("--out", help="output folder (default: the scene's output dir + _sweep); see --force")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_sweep)

    from primo.reproduce import REPRODUCTIONS

    listing = "; ".join(f"{k}: {v[1]}" for k, v in REPRODUCTIONS.items())
    p = sub.add_parser("reproduce", help="the paper's tables and figures, written under results/NAME",
                       description=f"Reproductions: {listing}. 'all' runs every one.")
    p.add_argument("name", help="a reproduction name, or 'all'")
    p.add_argument("--out", help="output folder (default results/NAME; with 'all', one subfolder each)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.set_defaults(func=cmd_reproduce)
    return parser


def _is_solver_bench(argv: list[str]) -> bool:
    """``primo bench`` with no scene file is the solver benchmark, whose options are its own."""
    if not argv or argv[0] != "bench":
        return False
    from primo.data import scenes_dir

    rest = [a for a in argv[1:] if a not in ("--debug",)]
    scene = any(a.endswith(".toml") or (not a.startswith("-") and (scenes_dir() / f"{a}.toml").is_file())
                for a in rest)  # a scene file, or a bundled scene's name
    return not scene and not any(a in ("-h", "--help") for a in rest)


class Terminated(BaseException):
    """SIGTERM or SIGHUP, raised like KeyboardInterrupt so that unfinished outputs are removed."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


#: how long a signal may wait for numba's compiler or loader to return (seconds): raised inside them, the
#: exception could be lost; loading or compiling a kernel mid-run takes over a second on a busy host, and
#: only a stuck compiler reaches this bound.
_SIGNAL_DEFER_S = 30.0
_deferred_since: list[float] = []


def _in_compiled_code_loader(frame) -> bool:
    """Whether numba's compiler or LLVM's loader (llvmlite) is on the stack."""
    while frame is not None:
        name = frame.f_code.co_filename
        if f"{os.sep}llvmlite{os.sep}" in name or f"{os.sep}numba{os.sep}core{os.sep}" in name:
            return True
        frame = frame.f_back
    return False


def _on_signal(signum, frame):
    import time

    now = time.monotonic()
    if _in_compiled_code_loader(frame) and (not _deferred_since or now - _deferred_since[0] < _SIGNAL_DEFER_S):
        # An exception raised inside a callback from LLVM (numba compiling or
        # loading cached code) can crash the process: deliver the signal again
        # a moment later, once that code has returned (for at most _SIGNAL_DEFER_S).
        import threading

        _deferred_since[:1] = _deferred_since[:1] or [now]
        if os.environ.get("PRIMO_DEBUG_SIGNALS"):
            print(f"primo: signal {signum} deferred in {frame.f_code.co_filename}:{frame.f_lineno}", file=sys.stderr)
        timer = threading.Timer(0.05, os.kill, (os.getpid(), signum))
        timer.daemon = True
        timer.start()
        return
    for s in (signal.SIGTERM, signal.SIGHUP):  # a second signal must not interrupt the clean-up
        signal.signal(s, signal.SIG_IGN)
    raise Terminated(signum)


#: operating-system errors that are the environment's, not primo's: one line naming the path
_ENVIRONMENT_ERRNOS = {errno.ENOENT, errno.EACCES, errno.EPERM, errno.EISDIR, errno.ENOTDIR, errno.ENOSPC,
                       errno.EDQUOT, errno.EROFS, errno.ENAMETOOLONG, errno.EFBIG, errno.ELOOP, errno.EIO,
                       errno.EEXIST, errno.ENOTEMPTY, errno.EMFILE, errno.ENFILE}


def _internal_error(exc: BaseException, argv: list[str]) -> int:
    """A bug: say so in one line, with the traceback in a log file."""
    import datetime
    import tempfile
    import traceback

    text = "".join(traceback.format_exception(exc))
    first = (str(exc).splitlines() or [""])[0][:300]
    try:
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        fd, log = tempfile.mkstemp(prefix=f"primo-internal-error-{stamp}-", suffix=".log")
        with os.fdopen(fd, "w") as fh:
            fh.write(f"primo {' '.join(argv)}\npython {sys.version.split()[0]}\n\n{text}")
        where = f"traceback in {log}"
    except OSError:
        sys.stderr.write(text)
        where = "traceback above"
    print(f"primo: internal error: {type(exc).__name__}: {first} (this is a bug; {where}; "
          f"--debug shows it here)", file=sys.stderr)
    return 1


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and not isinstance(exc, InputError):
        name = exc.filename if exc.filename is not None else ""
        return f"{name}: {exc.strerror or type(exc).__name__}" if name else (exc.strerror or str(exc))
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return msg


def _dispatch(func, argv: list[str], debug: bool) -> int:
    """Run ``func()`` with primo's error taxonomy and signal handling (module doc)."""
    old = {}
    if threading_is_main():
        for s in (signal.SIGTERM, signal.SIGHUP):
            old[s] = signal.signal(s, _on_signal)
    try:
        return int(func() or 0)
    except InputError as exc:
        if debug:
            raise
        print(f"primo: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("primo: interrupted; unfinished output removed", file=sys.stderr)
        return 128 + signal.SIGINT
    except Terminated as t:
        print(f"primo: stopped by {signal.Signals(t.signum).name}; unfinished output removed", file=sys.stderr)
        return 128 + t.signum
    except BrokenPipeError:
        # The reader (e.g. `head`) closed the pipe: not an error of ours.
        with contextlib.suppress(Exception):
            sys.stderr.close()
        return 0
    except OSError as exc:
        if debug:
            raise
        if exc.errno in _ENVIRONMENT_ERRNOS:
            print(f"primo: error: {_one_line(exc)}", file=sys.stderr)
            return 2
        return _internal_error(exc, argv)
    except Exception as exc:  # noqa: BLE001 - everything else is a bug, and says so
        if debug:
            raise
        return _internal_error(exc, argv)
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def threading_is_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if _is_solver_bench(argv):
        rest = [a for a in argv[1:] if a != "--debug"]
        return _dispatch(lambda: _solver_bench(rest), argv, "--debug" in argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return _dispatch(lambda: args.func(args), argv, args.debug)


def _solver_bench(argv: list[str]) -> int:
    """``primo bench`` without a scene: check its --out (it writes files into the folder), then run it."""
    from primo.bench import BENCH_FILES, RESULTS, bench_main
    from primo.output import check_files_into, output_lock

    out = RESULTS
    for i, a in enumerate(argv):
        if a == "--out" and i + 1 < len(argv):
            out = argv[i + 1]
        elif a.startswith("--out="):
            out = a.split("=", 1)[1]
    if any(a in ("-h", "--help") for a in argv):
        return int(bench_main(argv) or 0)
    out = check_files_into(out, BENCH_FILES)
    with output_lock(out, wait=False):  # two benchmarks writing the same files would mix their tables
        return int(bench_main(argv) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
