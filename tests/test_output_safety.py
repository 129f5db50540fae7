"""Outputs never destroy what primo did not write, and every failure says so.

User folders, files, links, FIFOs and sockets as ``--out``; signals and
SIGKILL mid-run; concurrent runs and publishes; a full disk; a read-only
folder; strict JSON; ``--strict``; internal errors.
"""
from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from meshes import BAR_SCENE, ENV, ROOT, write_bar_scene
from primo.cli import main
from primo.output import MARKER, atomic_dir, atomic_write_json, check_output_dir, clean_leftovers, OutputError



@pytest.fixture
def scene(tmp_path) -> Path:
    """A two-frame bent bar (a second or two to run)."""
    return write_bar_scene(tmp_path, output='meshes = "ply"\npictures = [1]')


def run(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "primo.cli", *map(str, args)], capture_output=True, text=True,
                          env=ENV, timeout=300)


def start(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "primo.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)


def tree(p: Path) -> dict:
    """Every file under ``p`` with its bytes (to show that nothing changed)."""
    return {str(q.relative_to(p)): q.read_bytes() for q in sorted(p.rglob("*")) if q.is_file()}


def beside(out: Path) -> list[str]:
    """Hidden names primo may leave beside ``out`` (temporary folders, old results, the lock)."""
    return sorted(n for n in os.listdir(out.parent) if n.startswith(f".{out.name}."))


def one_line_error(err: str, *words) -> None:
    assert err.count("\n") == 1 and err.startswith("primo: error: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in err, err


def wait_for(cond, timeout=120.0, what="condition"):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.fixture
def no_setup(monkeypatch):
    """Fail the test if set-up work starts (the output must be refused before)."""
    import primo.pipeline
    import primo.run

    def boom(*a, **k):
        raise AssertionError("set-up started before the output folder was checked")

    monkeypatch.setattr(primo.pipeline, "pipeline_precompute", boom)
    monkeypatch.setattr(primo.run, "pipeline_precompute", boom)


# ----------------------------------------------------------------------- user folders


def test_a_folder_with_notes_survives(scene, tmp_path, capsys, no_setup):
    v = tmp_path / "v"
    v.mkdir()
    (v / "notes.txt").write_text("my notes\n")
    assert main(["run", str(scene), "--out", str(v), "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, str(v), "notes.txt", "--force")
    assert tree(v) == {"notes.txt": b"my notes\n"}
    assert beside(v) == []


def test_out_dot_in_a_folder_with_other_files_is_refused(scene, tmp_path, capsys, monkeypatch, no_setup):
    monkeypatch.chdir(tmp_path)
    before = tree(tmp_path)
    for extra in ([], ["--force"]):
        assert main(["run", str(scene), "--out", ".", "--quiet", *extra]) == 2
        one_line_error(capsys.readouterr().err, "current folder")
    assert tree(tmp_path) == before
    monkeypatch.chdir(tmp_path.parent)  # seen from outside: a folder primo did not write
    assert main(["run", str(scene), "--out", tmp_path.name, "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, "primo did not write", "bar.obj")
    assert tree(tmp_path) == before


def test_the_current_folder_is_never_replaced(scene, tmp_path, capsys, monkeypatch, no_setup):
    here = tmp_path / "empty"
    here.mkdir()
    monkeypatch.chdir(here)
    for out in (".", ".."):
        assert main(["run", str(scene), "--out", out, "--quiet", "--force"]) == 2
        one_line_error(capsys.readouterr().err, "current folder")
    assert here.is_dir() and Path.cwd() == here


def test_a_file_as_out_is_refused_even_with_force(scene, tmp_path, capsys, no_setup):
    f = tmp_path / "results.txt"
    f.write_text("precious")
    for extra in ([], ["--force"]):
        assert main(["run", str(scene), "--out", str(f), "--quiet", *extra]) == 2
        one_line_error(capsys.readouterr().err, str(f), "is a file, not a folder")
        assert f.read_text() == "precious"
    assert main(["run", str(scene), "--out", str(f / "sub"), "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, f"{f} is a file")
    assert f.read_text() == "precious" and beside(f) == []


def _fifo(p: Path) -> None:
    os.mkfifo(p)


def _socket(p: Path) -> None:
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(p))
    s.close()


@pytest.mark.parametrize("make,kind", [(_fifo, "a FIFO"), (_socket, "a socket")])
def test_non_directories_are_refused(scene, tmp_path, capsys, no_setup, make, kind):
    p = tmp_path / "node"
    make(p)
    mode = os.lstat(p).st_mode
    assert main(["run", str(scene), "--out", str(p), "--quiet", "--force"]) == 2
    one_line_error(capsys.readouterr().err, str(p), kind)
    assert os.lstat(p).st_mode == mode


def test_a_symlink_is_refused_and_its_target_kept(scene, tmp_path, capsys, no_setup):
    target = tmp_path / "mine"
    target.mkdir()
    (target / "data.csv").write_text("1,2\n")
    link = tmp_path / "link"
    link.symlink_to(target)
    assert main(["run", str(scene), "--out", str(link), "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, str(link), "symbolic link")
    assert link.is_symlink() and tree(target) == {"data.csv": b"1,2\n"}


def test_force_replaces_the_link_never_its_target(scene, tmp_path, capsys):
    target = tmp_path / "mine"
    target.mkdir()
    (target / "data.csv").write_text("1,2\n")
    link = tmp_path / "link"
    link.symlink_to(target)
    assert main(["run", str(scene), "--out", str(link), "--quiet", "--force"]) == 0
    assert not link.is_symlink() and (link / "summary.json").is_file()
    assert tree(target) == {"data.csv": b"1,2\n"}
    assert beside(link) == []


def test_force_replaces_a_folder_primo_did_not_write(scene, tmp_path):
    v = tmp_path / "v"
    v.mkdir()
    (v / "notes.txt").write_text("x")
    assert main(["run", str(scene), "--out", str(v), "--quiet", "--force"]) == 0
    assert not (v / "notes.txt").exists() and (v / "summary.json").is_file()


def test_rerun_replaces_primo_folder_but_not_files_added_to_it(scene, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    marker = json.loads((out / MARKER).read_text())
    assert marker["written_by"] == "primo" and "summary.json" in marker["entries"]
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0  # its own folder: replaced
    assert json.loads((out / MARKER).read_text())["run"] != marker["run"]
    (out / "my_plot.png").write_bytes(b"mine")
    capsys.readouterr()
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, "my_plot.png")
    assert (out / "my_plot.png").read_bytes() == b"mine"
    assert beside(out) == []


def test_empty_folder_is_used(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("a")
    assert (out / "a.txt").read_text() == "a"


@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_permissions_follow_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        out = tmp_path / "o"
        with atomic_dir(out) as tmp:
            (tmp / "sub").mkdir()
            atomic_write_json(tmp / "s.json", {"a": 1})
            (tmp / "sub" / "f.txt").write_text("x")
    finally:
        os.umask(old)
    for p in [out, out / "sub"]:
        assert stat.S_IMODE(p.stat().st_mode) == 0o777 & ~mask
    for p in [out / "s.json", out / "sub" / "f.txt", out / MARKER]:
        assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask


def test_path_too_long_fails_before_setup(scene, tmp_path, capsys, no_setup):
    assert main(["run", str(scene), "--out", str(tmp_path / ("a" * 250)), "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, "too long")
    deep = tmp_path.joinpath(*(["d" * 200] * 25))
    assert main(["run", str(scene), "--out", str(deep), "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, "too long")


def test_rig_reproduce_and_bench_refuse_a_foreign_folder(tmp_path, capsys):
    v = tmp_path / "v"
    v.mkdir()
    (v / "notes.txt").write_text("x")
    assert main(["rig", "--out", str(v)]) == 2
    one_line_error(capsys.readouterr().err, "notes.txt")
    assert main(["reproduce", "fig2", "--out", str(v)]) == 2
    one_line_error(capsys.readouterr().err, "notes.txt")
    f = tmp_path / "f"
    f.write_text("x")
    assert main(["bench", "--out", str(f / "b")]) == 2
    one_line_error(capsys.readouterr().err, f"{f} is a file")
    assert tree(v) == {"notes.txt": b"x"} and f.read_text() == "x"


def test_scene_output_dir_is_checked_too(scene, tmp_path, capsys, no_setup):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "thesis.tex").write_text("x")
    assert main(["run", str(scene), "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, "thesis.tex")


# ----------------------------------------------------------------------- leftovers


def test_leftovers_of_a_killed_run_are_cleaned(tmp_path):
    out = tmp_path / "o"
    with atomic_dir(out) as tmp:
        (tmp / "a").write_text("1")
    dead_tmp = tmp_path / ".o.999999-0123abcd.tmp"  # what a killed run leaves: its folder, provisionally marked
    dead_tmp.mkdir()
    (dead_tmp / MARKER).write_text('{"written_by": "primo", "finished": null, "entries": []}')
    (dead_tmp / "half.ply").write_text("half")
    (tmp_path / ".o.lock").write_text("999999\n")
    with atomic_dir(out) as tmp:
        (tmp / "a").write_text("2")
    assert (out / "a").read_text() == "2"
    assert beside(out) == []


def test_things_merely_named_like_leftovers_are_left_alone(tmp_path):
    out = tmp_path / "o"
    with atomic_dir(out) as tmp:
        (tmp / "a").write_text("1")
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "keep.txt").write_text("mine")
    (tmp_path / ".o.999999-0123abcd.tmp").write_text("a user's file")
    (tmp_path / ".o.999998-0123abcd.tmp").symlink_to(theirs)
    (tmp_path / ".o.old-999997").symlink_to(theirs)
    unmarked = tmp_path / ".o.999996-0123abcd.tmp"
    unmarked.mkdir()
    (unmarked / "keep.txt").write_text("mine")
    (tmp_path / ".o.old-999995").mkdir()  # a previous result replaced with --force: no marker
    os.mkfifo(tmp_path / ".o.999994-0123abcd.tmp")
    notes = clean_leftovers(out)
    assert len(notes) == 6 and all(n.startswith("left alone") for n in notes), notes
    assert (tmp_path / ".o.999999-0123abcd.tmp").read_text() == "a user's file"
    assert (tmp_path / ".o.999998-0123abcd.tmp").is_symlink() and (tmp_path / ".o.old-999997").is_symlink()
    assert (theirs / "keep.txt").read_text() == "mine" and (unmarked / "keep.txt").read_text() == "mine"
    assert (tmp_path / ".o.old-999995").is_dir() and (out / "a").read_text() == "1"
    # with the output gone, a moved-aside result of primo's goes back in its place (moving, replacing nothing);
    # neither an unmarked folder of that name (a user's, even one replaced with --force) nor a link is moved
    shutil.rmtree(out)
    _moved_aside(tmp_path, "999993")
    notes = clean_leftovers(out)
    assert out.is_dir() and not out.is_symlink() and (out / "a").read_text() == "old"
    assert (tmp_path / ".o.old-999995").is_dir() and (tmp_path / ".o.old-999997").is_symlink()
    assert any(".o.old-999995" in n and "move it back" in n for n in notes), notes
    # and a run beside them publishes, touching none of them
    with atomic_dir(out) as tmp:
        (tmp / "a").write_text("2")
    assert (out / "a").read_text() == "2" and (theirs / "keep.txt").read_text() == "mine"
    assert len(beside(out)) == 6


def test_the_lock_file_is_removed_only_if_it_is_still_the_one_held(tmp_path):
    from primo.output import _lock_path, output_lock

    out = tmp_path / "o"
    lp = _lock_path(out)
    target = tmp_path / "target"
    target.write_text("keep")
    with output_lock(out, wait=False):
        os.unlink(lp)
        lp.symlink_to(target)  # someone put a link in its place meanwhile
    assert lp.is_symlink() and target.read_text() == "keep"


def _moved_aside(tmp_path, n):
    """A result of primo's moved aside as ``.o.old-N``, as a publish killed half-way leaves it (holds a = old)."""
    with atomic_dir(tmp_path / "p") as tmp:
        (tmp / "a").write_text("old")
    old = tmp_path / f".o.old-{n}"
    os.rename(tmp_path / "p", old)
    return old


@pytest.mark.parametrize("marker", ["link", "fifo"])
def test_a_folder_whose_marker_is_a_link_or_a_fifo_is_not_primos(tmp_path, marker):
    """A marker is primo's only as a regular file: a link to a real marker does not make a folder primo's
    (it would be removed as a leftover), and a FIFO is not waited on (the run would hang)."""
    from primo.output import MARKER, read_marker

    with atomic_dir(tmp_path / "real") as tmp:
        (tmp / "a").write_text("1")
    old = tmp_path / ".o.old-999991"
    old.mkdir()
    (old / "mine.txt").write_text("keep")
    if marker == "link":
        (old / MARKER).symlink_to(tmp_path / "real" / MARKER)
    else:
        os.mkfifo(old / MARKER)
    assert read_marker(old) is None
    os.mkdir(tmp_path / "o")  # out exists: a marked leftover would be removed
    notes = clean_leftovers(tmp_path / "o")
    assert len(notes) == 1 and notes[0].startswith("left alone"), notes
    assert (old / "mine.txt").read_text() == "keep"


def test_a_leftover_swapped_while_it_is_restored_is_put_back(tmp_path, monkeypatch):
    import primo.output as output

    out = tmp_path / "o"
    old = _moved_aside(tmp_path, "999990")
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "mine.txt").write_text("keep")
    move = output._move_to_absent

    def swap_then_move(src, dst):  # another program swaps its folder in under the checked name first
        if Path(src) == old and not (tmp_path / "swapped").exists():
            (tmp_path / "swapped").write_text("")
            os.rename(old, tmp_path / "was-old")
            os.rename(theirs, old)
        return move(src, dst)

    monkeypatch.setattr(output, "_move_to_absent", swap_then_move)
    notes = clean_leftovers(out)
    monkeypatch.undo()
    assert not out.exists() and (old / "mine.txt").read_text() == "keep", notes
    assert len(notes) == 1 and "replaced while primo checked it" in notes[0]


def test_a_previous_result_moved_aside_is_restored(tmp_path):
    out = tmp_path / "o"
    with atomic_dir(out) as tmp:
        (tmp / "a").write_text("1")
    os.rename(out, tmp_path / ".o.old-999999")  # what a publish killed half-way leaves
    notes = clean_leftovers(out)
    assert (out / "a").read_text() == "1" and "restored" in notes[0]
    assert beside(out) == []


# ----------------------------------------------------------------------- signals and concurrency


def _long_scene(scene: Path, frames: int = 3000) -> Path:
    """Beside ``scene``: the bar on a finer cage swinging back and forth over ``frames`` frames, every frame
    moving (10-20 s a run). The bar's own two frames held for 3,000 frames took 0.6 s after the first ones
    were written: a signal sent then could arrive after the run had finished and published."""
    keys = list(range(0, frames, 250)) + [frames - 1]
    rot = ", ".join("[0, 0, 30]" if k % 2 else "[0, 0, 0]" for k in range(len(keys)))
    text = BAR_SCENE.format(output='meshes = "ply"').replace("frames = 2\n", f"frames = {frames}\n").replace(
        "cells = 8\n", "cells = 20\n").replace(
        "frames = [0, 1]\nrotations = [[0, 0, 0], [0, 0, 30]]", f"frames = {keys}\nrotations = [{rot}]")
    assert f"frames = {keys}" in text
    folder = scene.parent / "long"
    folder.mkdir(exist_ok=True)
    return write_bar_scene(folder, text)


def _long_run(scene: Path, out: Path) -> subprocess.Popen:
    p = start("run", _long_scene(scene), "--out", out, "--quiet")
    wait_for(lambda: any(out.parent.glob(f".{out.name}.*.tmp/meshes/frame_0001.ply")) or p.poll() is not None,
             what="the run's first frames")
    assert p.poll() is None, p.communicate()
    return p


def _previous(out: Path) -> None:
    """A previous result in ``out``, as primo writes it."""
    with atomic_dir(out) as tmp:
        (tmp / "summary.json").write_text('{"previous": true}\n')
        (tmp / "meshes").mkdir()
        (tmp / "meshes" / "frame_0000.ply").write_bytes(b"ply")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_signal_mid_run_keeps_previous_result(scene, tmp_path, sig):
    out = tmp_path / "o"
    _previous(out)
    before = tree(out)
    p = _long_run(scene, out)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 128 + sig, err
    assert err.count("\n") == 1 and "unfinished output removed" in err and "Traceback" not in err
    assert tree(out) == before
    assert beside(out) == []


def test_sigkill_mid_run_then_next_run_cleans_leftovers(scene, tmp_path):
    out = tmp_path / "o"
    _previous(out)
    before = tree(out)
    p = _long_run(scene, out)
    p.kill()
    p.communicate(timeout=60)
    assert tree(out) == before  # the previous result is intact
    left = beside(out)
    assert any(n.endswith(".tmp") for n in left), left
    r = run("run", scene, "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    assert "removed" in r.stdout and "left by a killed run" in r.stdout
    assert beside(out) == []


def test_second_concurrent_run_refuses_at_once(scene, tmp_path):
    out = tmp_path / "o"
    p = _long_run(scene, out)
    try:
        r = run("run", scene, "--out", out, "--quiet")
        assert r.returncode == 2
        one_line_error(r.stderr, str(out), "another primo run", f"pid {p.pid}")
    finally:
        p.terminate()
        p.communicate(timeout=60)
    assert p.returncode == 128 + signal.SIGTERM
    assert not out.exists() and beside(out) == []


PUBLISHER = """
import sys
from primo.output import atomic_dir
out, n, me = sys.argv[1], int(sys.argv[2]), sys.argv[3]
failures = 0
for i in range(n):
    try:
        with atomic_dir(out) as tmp:
            (tmp / "who.txt").write_text(f"{me} {i}")
            (tmp / "sub").mkdir()
            (tmp / "sub" / "data.bin").write_bytes(bytes(4096))
    except Exception as exc:
        failures += 1
        print(type(exc).__name__, exc, file=sys.stderr)
print(failures)
"""


def test_200_concurrent_publishes_from_two_processes(tmp_path):
    out = tmp_path / "o"
    procs = [subprocess.Popen([sys.executable, "-c", PUBLISHER, str(out), "100", str(k)], env=ENV,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for k in range(2)]
    # a reader meanwhile: once published, the result is always there and complete (one atomic exchange)
    wait_for(lambda: out.exists() or any(p.poll() is not None for p in procs), what="the first publish")
    gaps = 0
    while any(p.poll() is None for p in procs):
        try:
            gaps += not (out / "who.txt").is_file() or (out / "sub" / "data.bin").stat().st_size != 4096
        except FileNotFoundError:
            gaps += 1
    results = [p.communicate(timeout=300) for p in procs]
    assert gaps == 0
    for p, (o, e) in zip(procs, results):
        assert p.returncode == 0 and o.strip() == "0", e
    assert beside(out) == []
    assert sorted(os.listdir(out)) == [MARKER, "sub", "who.txt"]
    assert (out / "sub" / "data.bin").stat().st_size == 4096


# ----------------------------------------------------------------------- file-system faults


@pytest.fixture
def small_disk(tmp_path):
    """A 512 KiB tmpfs mounted in tmp_path (root only), unmounted afterwards."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root and mount(8)")
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"this machine does not allow mounting a tmpfs: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_full_disk_is_one_line_and_keeps_the_previous_result(scene, small_disk):
    out = small_disk / "o"
    with atomic_dir(out) as tmp:
        (tmp / "summary.json").write_text('{"previous": true}\n')
    before = tree(out)
    r = run("run", scene, "--out", out, "--quiet", "--frames", "40")  # ~40 x 20 kB of meshes: more than fits
    assert r.returncode == 2, r.stderr
    one_line_error(r.stderr, str(out), "No space left on device", "previous result is intact")
    assert tree(out) == before
    assert beside(out) == []
    assert shutil.disk_usage(small_disk).used < 64 * 1024  # nothing half-written left behind


@pytest.fixture
def read_only_folder(tmp_path):
    """A folder nobody can write into, root included (chattr +i), made writable again afterwards."""
    d = tmp_path / "ro"
    d.mkdir()
    with atomic_dir(d / "o") as tmp:
        (tmp / "summary.json").write_text("{}\n")
    if shutil.which("chattr") is None:
        pytest.skip("chattr is not installed: cannot make a folder read-only for root")
    r = subprocess.run(["chattr", "+i", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"chattr +i is not supported here: {r.stderr.strip()}")
    try:
        yield d
    finally:
        subprocess.run(["chattr", "-i", str(d)], check=False)


def test_read_only_folder_is_one_line(scene, read_only_folder, capsys, no_setup):
    out = read_only_folder / "o"
    before = tree(out)
    for target in (out, read_only_folder / "new"):
        assert main(["run", str(scene), "--out", str(target), "--quiet"]) == 2
        one_line_error(capsys.readouterr().err, str(target), "not writable")
    assert tree(out) == before and beside(out) == []


def test_unreadable_scene_is_one_line(tmp_path, monkeypatch, capsys):
    p = tmp_path / "s.toml"
    p.write_text("[scene]\n")
    if os.geteuid() != 0:
        p.chmod(0)
    else:  # root reads anything: the reader fails as it would for a user
        import primo.scene

        def denied(path, overrides=None):
            raise PermissionError(13, "Permission denied", str(path))

        monkeypatch.setattr(primo.scene, "load_scene", denied)
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys.readouterr().err, str(p), "Permission denied")


def test_bad_out_is_refused_in_a_real_process_without_setup(scene, tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    r = run("run", ROOT / "scenes" / "default.toml", "--out", f)
    assert r.returncode == 2 and "setting up" not in r.stdout
    one_line_error(r.stderr, str(f))


# ----------------------------------------------------------------------- reporting


def test_summary_json_is_strict(tmp_path):
    p = atomic_write_json(tmp_path / "s.json", {"a": float("nan"), "b": [float("inf"), 1.5], "c": {"d": -float("inf")}})

    def no_constants(x):
        raise AssertionError(f"non-standard JSON token {x}")

    assert json.loads(p.read_text(), parse_constant=no_constants) == {"a": None, "b": [None, 1.5], "c": {"d": None}}


def test_run_reports_convergence_and_strict_exits_non_zero(scene, tmp_path, capsys, monkeypatch):
    out = tmp_path / "o"
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--strict"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] is True and s["unconverged_frames"] == [] and s["worst_unconverged"] is None
    assert "all 2 frames converged" in capsys.readouterr().out

    import dataclasses

    import primo.pipeline as pl

    solve = pl.Pipeline.frame
    monkeypatch.setattr(pl.Pipeline, "frame",  # frame 1's solver says: not converged
                        lambda self, f: dataclasses.replace(solve(self, f), converged=f != 1))
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text(), parse_constant=lambda x: 1 / 0)
    assert s["converged"] is False and s["unconverged_frames"] == [1]
    assert s["worst_unconverged"]["frame"] == 1
    o = capsys.readouterr().out
    assert "1 of 2 frames did not converge; worst: frame 1" in o
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--strict"]) == 3
    c = capsys.readouterr()
    assert "--strict: 1 frame(s) did not converge" in c.err and (out / "summary.json").is_file()


def test_a_bug_is_an_internal_error_exit_1_with_a_log(scene, tmp_path, capsys, monkeypatch):
    import primo.run

    def bug(*a, **k):
        raise ValueError("operands could not be broadcast together")  # a numpy-like bug, not bad input

    monkeypatch.setattr(primo.run, "run_scene", bug)
    assert main(["run", str(scene), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("primo: internal error: ValueError: operands")
    log = Path(err.split("traceback in ")[1].split(";")[0])
    try:
        text = log.read_text()
        assert "Traceback" in text and "operands could not be broadcast" in text
    finally:
        log.unlink()
    with pytest.raises(ValueError):
        main(["--debug", "run", str(scene), "--out", str(tmp_path / "o"), "--quiet"])
    assert not (tmp_path / "o").exists() and beside(tmp_path / "o") == []


def test_check_output_dir_returns_absolute_path_without_resolving_links(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert check_output_dir("new/o") == tmp_path / "new" / "o"
    with pytest.raises(OutputError):
        check_output_dir("/")


def test_an_input_error_inside_the_body_is_not_blamed_on_the_output(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(FileNotFoundError):
        with atomic_dir(out):
            open(tmp_path / "missing-input.obj")
    with pytest.raises(OutputError, match="cannot write the results"):
        with atomic_dir(out) as tmp:
            raise OSError(28, "No space left on device", str(tmp / "frame_0001.ply"))
    assert not out.exists() and beside(out) == []


# ------------------------------------------------ writers that add files to a folder (bench, Table 1)


def test_write_into_keeps_a_users_files_and_never_follows_a_link(tmp_path):
    from primo.output import check_files_into, output_lock, read_marker, write_into

    d = tmp_path / "d"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    (d / "bench.csv").write_text("my own table")
    target = tmp_path / "target.txt"
    target.write_text("precious")
    (d / "bench.md").symlink_to(target)
    with pytest.raises(OutputError, match=r"bench\.csv: a file primo did not write"):
        check_files_into(d, ["bench.csv"])
    with pytest.raises(OutputError, match=r"bench\.md: is a symbolic link"):
        write_into(d, "bench.md", b"x")
    os.mkfifo(d / "scaling.png")
    with pytest.raises(OutputError, match=r"scaling\.png: is a FIFO"):
        check_files_into(d, ["scaling.png"], force=True)  # never, even with --force
    with output_lock(d, wait=False):
        write_into(d, "table.csv", b"1,2\n")
        write_into(d, "table.csv", b"3,4\n")  # primo's own file: replaced
        write_into(d, "bench.md", b"new", force=True)  # --force replaces the link itself
    assert (d / "table.csv").read_bytes() == b"3,4\n"
    assert target.read_text() == "precious" and not (d / "bench.md").is_symlink()
    assert (d / "notes.txt").read_text() == "mine" and (d / "bench.csv").read_text() == "my own table"
    assert set(read_marker(d)["entries"]) == {"table.csv", "bench.md"}
    assert stat.S_IMODE((d / "table.csv").stat().st_mode) == 0o666 & ~_umask()
    assert sorted(p.name for p in d.iterdir() if p.name.endswith(".tmp")) == []


def _umask() -> int:
    u = os.umask(0)
    os.umask(u)
    return u


def test_solver_bench_refuses_a_users_file_before_any_work(tmp_path):
    out = tmp_path / "b"
    out.mkdir()
    (out / "bench.csv").write_text("my own table")
    t = time.perf_counter()
    r = run("bench", "--cells", "8", "--scaling", "8", "10", "--out", out)
    assert r.returncode == 2, r.stderr
    one_line_error(r.stderr, str(out / "bench.csv"), "primo did not write")
    assert time.perf_counter() - t < 30  # refused at the check, not after the solves
    assert (out / "bench.csv").read_text() == "my own table"


def test_a_lock_name_in_the_way_is_never_truncated_or_removed(tmp_path):
    from primo.output import output_lock

    out = tmp_path / "o"
    target = tmp_path / "target.txt"
    target.write_text("precious")
    (tmp_path / ".o.lock").symlink_to(target)
    with pytest.raises(OutputError, match="symbolic link, not primo's lock file"):
        with output_lock(out, wait=False):
            pass
    assert target.read_text() == "precious"
    (tmp_path / ".o.lock").unlink()
    (tmp_path / ".o.lock").write_text("my notes\n")
    with pytest.raises(OutputError, match="not primo's lock file"):
        with output_lock(out, wait=False):
            pass
    assert (tmp_path / ".o.lock").read_text() == "my notes\n"
    (tmp_path / ".o.lock").write_text("12345\n")  # a stale lock of a killed primo: taken and removed
    with output_lock(out, wait=False):
        pass
    assert not (tmp_path / ".o.lock").exists()


def test_an_empty_file_or_a_fifo_of_the_lock_name_is_not_taken_for_primo_s_lock(tmp_path):
    # primo writes its process id into a lock file it creates at once, so an empty file there is not one
    # of primo's: it is refused and left as it was, never given a pid nor removed
    from primo.output import output_lock

    out = tmp_path / "o"
    lp = tmp_path / ".o.lock"
    lp.write_bytes(b"")
    with pytest.raises(OutputError, match="not primo's lock file"):
        with output_lock(out, wait=False):
            pass
    assert lp.read_bytes() == b""
    lp.unlink()
    os.mkfifo(lp)
    with pytest.raises(OutputError, match="not primo's lock file"):
        with output_lock(out, wait=False):
            pass
    assert stat.S_ISFIFO(os.lstat(lp).st_mode)
    lp.unlink()
    with output_lock(out, wait=False):  # the lock it creates holds its pid from the start
        assert lp.read_text() == f"{os.getpid()}\n"
    assert not lp.exists()


def test_a_moved_aside_result_someone_added_to_is_left_alone(tmp_path):
    out = tmp_path / "o"
    with atomic_dir(out) as tmp:
        (tmp / "a").write_text("1")
    old = _moved_aside(tmp_path, "999993")  # a result moved aside by a publish killed half-way ...
    (old / "notes.txt").write_text("mine")  # ... that its owner has since written into
    notes = clean_leftovers(out)
    assert len(notes) == 1 and notes[0].startswith("left alone") and "notes.txt" in notes[0], notes
    assert (old / "notes.txt").read_text() == "mine" and (old / "a").read_text() == "old"


def test_what_is_swapped_in_while_or_after_the_publish_checks_is_never_removed(tmp_path, monkeypatch):
    import primo.output as output

    out = tmp_path / "o"
    with atomic_dir(out) as tmp:
        (tmp / "a").write_text("first")

    def swap():  # a non-primo process replaces the checked result by a folder of its own
        os.rename(out, tmp_path / f"first-{len(list(tmp_path.glob('first-*')))}")
        out.mkdir()
        (out / "mine.txt").write_text("theirs")

    checked, calls = output.check_output_dir, []

    def check_then_swap(p, **kw):
        r = checked(p, **kw)
        calls.append(p)
        if len(calls) == 2:  # inside the check under the lock, just before the publish
            swap()
        return r

    monkeypatch.setattr(output, "check_output_dir", check_then_swap)
    with pytest.raises(OutputError, match="changed while primo checked it"):
        with atomic_dir(out) as tmp:
            (tmp / "a").write_text("second")
    monkeypatch.undo()
    assert (out / "mine.txt").read_text() == "theirs"
    shutil.rmtree(out)
    os.rename(tmp_path / "first-0", out)

    rename2, done = output._rename2, []

    def swap_then_rename(a, b, flags):  # after the checks, right before the exchange
        if not done:
            done.append(1)
            swap()
        return rename2(a, b, flags)

    monkeypatch.setattr(output, "_rename2", swap_then_rename)
    with pytest.raises(OutputError, match="changed while primo published the results.*put back"):
        with atomic_dir(out) as tmp:
            (tmp / "a").write_text("second")
    monkeypatch.undo()
    # theirs is back under its own name: neither removed nor hidden under one of primo's names
    assert (out / "mine.txt").read_text() == "theirs" and not (out / "a").exists()
    assert beside(out) == [] and [p.read_text() for p in tmp_path.rglob("mine.txt")] == ["theirs"]


@pytest.mark.parametrize("present", [False, True])
def test_without_renameat2_nothing_appearing_at_out_is_replaced_or_hidden(tmp_path, monkeypatch, present):
    """Where renameat2 is missing (old C libraries, some file systems) the publish falls back on plain renames,
    which replace an empty folder: one made at ``out`` after the checks must survive, under its name."""
    import primo.output as output

    out = tmp_path / "o"
    if present:
        with atomic_dir(out) as tmp:
            (tmp / "a").write_text("first")
    swapped = []

    def no_renameat2(a, b, flags):
        if not swapped:  # right after the checks: a non-primo process makes an empty folder of its own there
            swapped.append(1)
            if present:
                os.rename(out, tmp_path / "first")
            out.mkdir()
        return False

    monkeypatch.setattr(output, "_rename2", no_renameat2)
    with pytest.raises(OutputError, match="changed while primo published the results"):
        with atomic_dir(out) as tmp:
            (tmp / "a").write_text("second")
    assert out.is_dir() and os.listdir(out) == [] and beside(out) == []
    os.rmdir(out)
    if present:
        os.rename(tmp_path / "first", out)
    with atomic_dir(out) as tmp:  # and with nobody else writing there, the fallback publishes
        (tmp / "a").write_text("third")
    monkeypatch.undo()
    assert (out / "a").read_text() == "third" and beside(out) == [] and not (tmp_path / "first").exists()


def test_a_folder_swapped_in_after_its_check_is_not_emptied(tmp_path):
    from primo.output import _identity_or_none, _remove_tree

    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    (ours / "sub").mkdir(parents=True)
    (ours / "sub" / "f").write_text("primo")
    ident = _identity_or_none(ours)
    theirs.mkdir()
    (theirs / "mine.txt").write_text("theirs")
    os.rename(ours, tmp_path / "elsewhere")
    os.rename(theirs, ours)  # under the checked name now
    assert _remove_tree(ours, ident) is False
    assert (ours / "mine.txt").read_text() == "theirs"
    assert _remove_tree(tmp_path / "elsewhere", _identity_or_none(tmp_path / "elsewhere"))
    assert not (tmp_path / "elsewhere").exists()


def test_an_empty_folder_swapped_in_after_the_tree_was_emptied_is_not_removed(tmp_path, monkeypatch):
    """Between emptying primo's folder through its handle and removing the name, another (empty) folder put
    under the name is left alone."""
    import primo.output as output

    ours = tmp_path / "ours"
    (ours / "sub").mkdir(parents=True)
    (ours / "sub" / "f").write_text("primo")
    ident = output._identity_or_none(ours)
    real_close, swapped = os.close, []

    def close_then_swap(fd):
        real_close(fd)
        if not swapped:  # the folder's handle, closed once it is emptied
            swapped.append(True)
            os.rename(ours, tmp_path / "emptied")
            os.mkdir(ours)  # theirs, empty

    monkeypatch.setattr(output.os, "close", close_then_swap)
    assert output._remove_tree(ours, ident) is False
    monkeypatch.undo()
    assert swapped and ours.is_dir() and (tmp_path / "emptied").is_dir()
    assert list((tmp_path / "emptied").iterdir()) == []


def test_a_leftover_replaced_while_it_is_checked_is_left_alone(tmp_path, monkeypatch):
    import primo.output as output

    out = tmp_path / "o"
    old = _moved_aside(tmp_path, "999992")
    os.mkdir(out)  # out exists: the moved-aside result would be removed ...
    with atomic_dir(tmp_path / "q") as tmp:
        (tmp / "a").write_text("q")
    read = output.read_marker

    def read_then_swap(p):  # ... but someone puts another folder of that name there while it is checked
        m = read(p)
        if Path(p) == old and not (tmp_path / "checked").exists():
            (tmp_path / "checked").write_text("")
            os.rename(old, tmp_path / "was-old")
            os.rename(tmp_path / "q", old)
        return m

    monkeypatch.setattr(output, "read_marker", read_then_swap)
    notes = clean_leftovers(out)
    monkeypatch.undo()
    assert any(n.startswith("left alone") and "replaced" in n for n in notes), notes
    assert (old / "a").read_text() == "q"


def test_without_renameat2_a_folder_put_in_place_of_the_one_just_made_is_not_removed(tmp_path, monkeypatch):
    """The fallback move makes an empty folder at the destination first; when the rename then fails, only
    that folder is removed again, not an (empty) folder another program put under the name meanwhile."""
    import primo.output as output

    src, dst = tmp_path / "src", tmp_path / "dst"
    (src / "sub").mkdir(parents=True)
    real_rename, theirs = os.rename, []

    def swap_then_fail(a, b, *args, **kw):
        if Path(b) == dst:  # after the mkdir: another program's empty folder under the name, then a failure
            real_rename(dst, tmp_path / "made")  # kept, so that its inode number is not reused
            os.mkdir(dst)
            theirs.append(output._identity_or_none(dst))
            raise OSError(errno.EIO, "simulated", str(dst))
        return real_rename(a, b, *args, **kw)

    monkeypatch.setattr(output, "_rename2", lambda a, b, flags: False)
    monkeypatch.setattr(output.os, "rename", swap_then_fail)
    with pytest.raises(OSError, match="simulated"):
        output._move_to_absent(src, dst)
    monkeypatch.undo()
    assert theirs and output._identity_or_none(dst) == theirs[0]  # theirs kept
    assert (src / "sub").is_dir()
    os.rmdir(tmp_path / "made")

    def fail(a, b, *args, **kw):  # and with nobody else there, the folder made is removed again
        raise OSError(errno.EIO, "simulated", str(b))

    os.rmdir(dst)
    monkeypatch.setattr(output, "_rename2", lambda a, b, flags: False)
    monkeypatch.setattr(output.os, "rename", fail)
    with pytest.raises(OSError, match="simulated"):
        output._move_to_absent(src, dst)
    monkeypatch.undo()
    assert not dst.exists() and (src / "sub").is_dir()


def test_a_file_added_inside_a_subfolder_primo_wrote_is_kept(scene, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    assert "meshes/frame_0000.ply" in json.loads((out / MARKER).read_text())["tree"]
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0  # all primo's, subfolder included
    (out / "meshes" / "mine.txt").write_text("my notes")
    (out / "meshes" / "mine").mkdir()
    capsys.readouterr()
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, "meshes/mine")
    assert (out / "meshes" / "mine.txt").read_text() == "my notes" and (out / "meshes" / "mine").is_dir()
    assert beside(out) == []


def test_a_marker_of_an_older_primo_tells_later_files_from_its_own(scene, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / MARKER).read_text())
    del m["tree"]  # as an older primo wrote it: top-level entries only
    atomic_write_json(out / MARKER, m)
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0  # written before its marker: primo's
    m = json.loads((out / MARKER).read_text())
    del m["tree"]
    atomic_write_json(out / MARKER, m)
    time.sleep(0.01)
    (out / "meshes" / "mine.txt").write_text("my notes")  # after the marker: not primo's
    capsys.readouterr()
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 2
    one_line_error(capsys.readouterr().err, "meshes/mine.txt")
    assert (out / "meshes" / "mine.txt").read_text() == "my notes"


def test_removing_a_folder_never_enters_another_file_system_mounted_in_it(tmp_path):
    from primo.output import _identity_or_none, _remove

    gone = tmp_path / "gone"
    (gone / "sub" / "mnt").mkdir(parents=True)
    (gone / "sub" / "a.ply").write_bytes(b"a")
    (gone / "b.ply").write_bytes(b"b")
    mnt = gone / "sub" / "mnt"
    r = subprocess.run(["mount", "-t", "tmpfs", "primo-test", str(mnt)], capture_output=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {r.stderr.decode(errors='replace').strip()}")
    try:
        (mnt / "theirs.txt").write_text("on another file system")
        assert _remove(gone, _identity_or_none(gone)) is False  # not all of it was primo's to remove
        assert (mnt / "theirs.txt").read_text() == "on another file system"
        assert not (gone / "b.ply").exists() and not (gone / "sub" / "a.ply").exists()
    finally:
        subprocess.run(["umount", str(mnt)], check=True)
    assert _remove(gone, _identity_or_none(gone)) is True and not gone.exists()
