"""Output folders that never destroy what primo did not write.

An output folder is written whole into a hidden temporary folder beside it
(``.NAME.PID-TOKEN.tmp``) and published by one atomic exchange of names, so an
interrupted run leaves the previous result as it was and nothing that looks
complete. primo replaces only a folder it wrote itself: every published folder
holds a marker, ``.primo-output.json``, naming the run and every path it
wrote, inside its subfolders too. A folder without a marker (or holding a path
the marker does not name) is refused unless the user passes ``--force``; files, devices, FIFOs and
sockets are always refused; a symbolic link is refused unless ``--force``,
which replaces the link (never its target).

Concurrency: a lock file ``.NAME.lock`` beside the folder. The command line
holds it for a whole run (a second run into the same folder refuses at once);
the publish step takes it, waiting, for the few renames, so simultaneous
publishes from several processes are serialised. The temporary folder of a
live writer is locked too, so the leftovers of a killed run (``.NAME.*.tmp``,
``.NAME.old-*``) are recognised as dead and removed by the next publish into
the same place.
"""
from __future__ import annotations

import contextlib
import ctypes
import datetime
import errno
import fcntl
import json
import math
import os
import re
import secrets
import signal
import stat
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from primo.errors import InputError

#: the marker file of a folder primo wrote
MARKER = ".primo-output.json"
#: characters a temporary name adds to the folder's name: ".", ".", PID (<= 10), "-", TOKEN (8), ".tmp"
_TMP_EXTRA = 1 + 1 + 10 + 1 + 8 + 4
_PATH_MAX = 4096

#: folders for which the user passed ``--force`` (see :func:`allow_replace`)
_FORCED: set[str] = set()
#: what the marker of a folder says wrote it, when the writer does not say (see :func:`run_identity`)
_IDENTITY: dict = {}


class OutputError(InputError):
    """An output location that cannot be written: one line naming the path."""


def _key(out: str | os.PathLike) -> str:
    return os.path.abspath(os.fspath(out))


def allow_replace(out: str | os.PathLike) -> None:
    """Record the user's ``--force`` for ``out``: its contents (or the link ``out`` itself) may be replaced."""
    _FORCED.add(_key(out))


def run_identity(facts: dict) -> None:
    """Facts (JSON-able, no machine paths) that markers written from now on carry, e.g. the command."""
    _IDENTITY.clear()
    _IDENTITY.update(facts)


def _forced(out: Path, force: bool) -> bool:
    return force or _key(out) in _FORCED


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISREG, "a file"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a folder"


def _reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def read_marker(folder: str | os.PathLike) -> dict | None:
    """The marker of a folder primo wrote, or None (absent, unreadable or not primo's)."""
    try:  # the marker itself: never through a link, and a FIFO or device is not waited on
        fd = os.open(Path(folder) / MARKER, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                return None
            m = json.loads(fh.read().decode("utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(m, dict) or m.get("written_by") != "primo" or not isinstance(m.get("entries"), list):
        return None
    return m


def written_tree(folder: str | os.PathLike) -> list[str]:
    """Every path under ``folder`` (relative, ``/``-separated; links listed, never followed), its marker aside:
    what a marker records so that a file added inside one of primo's subfolders is told from primo's own."""
    folder = os.fspath(folder)
    out = []
    for root, dirs, files in os.walk(folder):  # os.walk does not descend into a link to a folder
        rel = os.path.relpath(root, folder)
        for n in dirs + files:
            out.append(n if rel == "." else f"{rel}/{n}".replace(os.sep, "/"))
    return sorted(set(out) - {MARKER})


def foreign_entries(folder: str | os.PathLike) -> list[str]:
    """Entries of an existing folder that primo did not write (empty: the folder may be replaced), inside its
    subfolders too (``meshes/notes.txt``).

    The marker's ``tree`` lists everything primo wrote. A marker of an older primo lists the top-level
    entries only: below them, a file changed after the marker was written is not primo's.
    """
    names = sorted(set(os.listdir(folder)) - {MARKER})
    if not names:
        return []
    m = read_marker(folder)
    if m is None:
        return names
    ours = {str(x) for x in m["entries"]}
    foreign = sorted(set(names) - ours)
    tree = m.get("tree")
    if tree is not None:
        return foreign + sorted(set(written_tree(folder)) - {str(x) for x in tree} - set(names))
    marked = os.lstat(os.path.join(folder, MARKER)).st_mtime_ns
    for rel in written_tree(folder):
        if "/" in rel:
            st = os.lstat(os.path.join(folder, rel))
            if not stat.S_ISDIR(st.st_mode) and st.st_mtime_ns > marked:
                foreign.append(rel)
    return foreign


def _check_length(p: Path) -> None:
    raw = os.fsencode(str(p))
    if len(raw) + _TMP_EXTRA >= _PATH_MAX:
        raise OutputError(f"{p}: output path too long ({len(raw)} bytes; the limit is {_PATH_MAX - _TMP_EXTRA - 1})")
    for i, part in enumerate(p.parts[1:], start=1):
        limit = 255
        with contextlib.suppress(OSError, ValueError):
            parent = Path(*p.parts[:i])
            if parent.is_dir():
                limit = os.pathconf(parent, "PC_NAME_MAX")
        extra = _TMP_EXTRA if i == len(p.parts) - 1 else 0
        if len(os.fsencode(part)) + extra > limit:
            raise OutputError(f"{p}: folder name {part[:40]!r}... too long ({len(os.fsencode(part))} bytes; "
                              f"at most {limit - extra} here)")


def check_output_dir(out: str | os.PathLike, *, force: bool = False, into: bool = False) -> Path:
    """Check, touching nothing, that primo may write the folder ``out``.

    Parameters
    ----------
    out : path of the output folder
    force : the user's ``--force``: a non-empty folder primo did not write, or a
        symbolic link, may be replaced (files and devices never are)
    into : the caller writes files into ``out`` (keeping what is there) rather
        than replacing the folder; only location checks apply

    Returns
    -------
    Path
        ``out`` made absolute (symbolic links not resolved).

    Raises
    ------
    OutputError
        One line naming the path: not a folder, under a file, not writable,
        path too long, a mount point, a link, or a folder primo did not write.
    """
    p = Path(_key(out))
    if p.name in ("", ".", ".."):
        raise OutputError(f"{p}: the root folder cannot be an output folder")
    _check_length(p)
    anc = p.parent
    while True:
        try:
            st = os.stat(anc)
            break
        except FileNotFoundError:
            anc = anc.parent
        except NotADirectoryError:
            # some component above is a file: find it for the message
            q = anc
            while not q.exists():
                q = q.parent
            raise OutputError(f"{p}: cannot create the output folder: {q} is a file, not a folder") from None
        except OSError as exc:
            raise OutputError(f"{p}: cannot use the output folder: {anc}: {_reason(exc)}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{p}: cannot create the output folder: {anc} is {_kind(st.st_mode)}, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        ro = False
        with contextlib.suppress(OSError):
            ro = bool(os.statvfs(anc).f_flag & os.ST_RDONLY)
        why = "read-only file system" if ro else "permission denied"
        raise OutputError(f"{p}: cannot write the output folder: {anc} is not writable ({why})")
    try:
        lst = os.lstat(p)
    except FileNotFoundError:
        return p
    except OSError as exc:
        raise OutputError(f"{p}: cannot use the output folder: {_reason(exc)}") from None
    if stat.S_ISLNK(lst.st_mode):
        if into:
            if not p.is_dir():
                raise OutputError(f"{p}: is a symbolic link to {os.readlink(p)}, which is not a folder")
            return p
        if not _forced(p, force):
            raise OutputError(f"{p}: is a symbolic link (to {os.readlink(p)}); primo does not replace a link's "
                              "target: give the folder itself, or --force to replace the link (only the link) "
                              "by a new folder")
        return p
    if not stat.S_ISDIR(lst.st_mode):
        raise OutputError(f"{p}: is {_kind(lst.st_mode)}, not a folder; primo writes folders and never "
                          "replaces a file: choose another --out")
    if into:
        if not os.access(p, os.W_OK | os.X_OK):
            raise OutputError(f"{p}: the output folder is not writable")
        return p
    with contextlib.suppress(OSError):
        here = Path(os.getcwd())
        if p == here or p in here.parents:
            raise OutputError(f"{p}: is the current folder or holds it; primo replaces its output folder whole: "
                              "give a folder inside it")
    if lst.st_dev != os.stat(p.parent).st_dev:
        raise OutputError(f"{p}: is a mount point, which cannot be replaced by renaming: give a folder inside it")
    if not _forced(p, force):
        try:
            foreign = foreign_entries(p)
        except OSError as exc:
            raise OutputError(f"{p}: cannot list the output folder: {_reason(exc)}") from None
        if foreign:
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            raise OutputError(f"{p}: holds files primo did not write ({foreign[0]}{more}); move them, choose "
                              "another --out, or pass --force to delete everything in the folder")
    return p


# ----------------------------------------------------------------------- locks


class _Held:
    def __init__(self):
        self.rlock = threading.RLock()
        self.fd: int | None = None
        self.count = 0


_HELD: dict[str, _Held] = {}
_HELD_GUARD = threading.Lock()


def _lock_path(out: Path) -> Path:
    return out.with_name(f".{out.name}.lock")


def _lock_holder(path: Path) -> str:
    with contextlib.suppress(OSError, ValueError):
        pid = int(path.read_text().strip() or "x")
        return f" (pid {pid})"
    return ""


@contextlib.contextmanager
def output_lock(out: str | os.PathLike, *, wait: bool) -> Iterator[None]:
    """Hold the lock of the output folder ``out`` (re-entrant within a process).

    ``wait=False`` refuses at once (:class:`OutputError`) when another process
    holds it; ``wait=True`` waits. The lock file ``.NAME.lock`` beside ``out``
    exists only while held.
    """
    out = Path(_key(out))
    lp = _lock_path(out)
    key = str(lp)
    with _HELD_GUARD:
        held = _HELD.setdefault(key, _Held())
    if not held.rlock.acquire(blocking=wait):
        raise OutputError(f"{out}: another primo run in this process is writing there")
    try:
        if held.count == 0:
            held.fd = _acquire_file_lock(lp, out, wait)
        held.count += 1
        try:
            yield
        finally:
            held.count -= 1
            if held.count == 0:
                fd, held.fd = held.fd, None
                with contextlib.suppress(OSError):
                    a, b = os.fstat(fd), os.lstat(lp)  # lstat: a link put in its place is not ours
                    if (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino):
                        os.unlink(lp)
                os.close(fd)
    finally:
        held.rlock.release()


#: what primo's lock file holds: the holder's process id and a newline
_PID_LINE = re.compile(rb"\d+\n")
#: how long an empty lock file another process has just created may stay empty (it writes its pid at once)
_EMPTY_LOCK_WAIT_S, _EMPTY_LOCK_TRIES = 0.005, 20


def _open_lock_file(lp: Path, out: Path) -> tuple[int, bool]:
    """Open ``lp``, creating it if absent: ``(fd, created)``. A file found there is primo's only if it holds a
    process id (one this process or another primo run wrote); anything else is refused, never truncated."""
    for attempt in range(_EMPTY_LOCK_TRIES + 1):
        try:  # never through a link: a link of that name would have its target truncated
            fd = os.open(lp, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC | os.O_NOFOLLOW, 0o666)
        except FileExistsError:
            pass
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise OutputError(f"{out}: {lp} is a symbolic link, not primo's lock file; remove it") from None
            raise OutputError(f"{out}: cannot write beside the output folder ({lp.parent}: {_reason(exc)})") from None
        else:
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)  # at once: a file primo made is never seen empty for long
            return fd, True
        try:
            mode = os.lstat(lp).st_mode
            if stat.S_ISLNK(mode):
                raise OutputError(f"{out}: {lp} is a symbolic link, not primo's lock file; remove it")
            if not stat.S_ISREG(mode):  # a device or FIFO is not even opened
                break
            fd = os.open(lp, os.O_RDWR | os.O_CLOEXEC | os.O_NOFOLLOW | os.O_NONBLOCK)
        except FileNotFoundError:
            continue  # its holder removed it meanwhile: create it
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise OutputError(f"{out}: {lp} is a symbolic link, not primo's lock file; remove it") from None
            raise OutputError(f"{out}: cannot use {lp} ({_reason(exc)})") from None
        st = os.fstat(fd)
        head = os.pread(fd, 32, 0) if stat.S_ISREG(st.st_mode) else b"?"
        if stat.S_ISREG(st.st_mode) and _PID_LINE.fullmatch(head):
            return fd, False
        os.close(fd)
        if head == b"" and attempt < _EMPTY_LOCK_TRIES:
            time.sleep(_EMPTY_LOCK_WAIT_S)  # another run may have created it this instant
            continue
        break
    # someone else's file of that name: truncating or removing it would destroy it
    raise OutputError(f"{out}: {lp} is in the way and is not primo's lock file (a process id); "
                      "move it, or choose another --out")


def _acquire_file_lock(lp: Path, out: Path, wait: bool) -> int:
    lp.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd, _ = _open_lock_file(lp, out)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(fd)
            raise OutputError(f"{out}: another primo run{_lock_holder(lp)} is writing to this folder; "
                              "wait for it to finish or choose another --out") from None
        except BaseException:
            os.close(fd)
            raise
        # the previous holder may have removed the file between our open and our lock
        try:
            same = os.fstat(fd).st_ino == os.stat(lp).st_ino
        except FileNotFoundError:
            same = False
        if same:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd
        os.close(fd)


# ----------------------------------------------------------------------- renames

_RENAME_NOREPLACE, _RENAME_EXCHANGE, _AT_FDCWD = 1, 2, -100
try:
    _renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    _renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
except (AttributeError, OSError):  # not glibc >= 2.28
    _renameat2 = None


def _rename2(src: Path, dst: Path, flags: int) -> bool:
    """``renameat2(src, dst, flags)``; False when the system or file system does not offer it."""
    if _renameat2 is None:
        return False
    if _renameat2(_AT_FDCWD, os.fsencode(str(src)), _AT_FDCWD, os.fsencode(str(dst)), flags) == 0:
        return True
    e = ctypes.get_errno()
    if e in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(e, os.strerror(e), str(dst))


def _move_to_absent(src: Path, dst: Path) -> None:
    """Rename ``src`` to ``dst``, which must not exist: never replaces anything (FileExistsError if it is
    there). Without ``renameat2`` an empty folder is made at ``dst`` first (atomically, failing if anything
    is there), so the plain rename that follows can only replace that folder of primo's own."""
    if _rename2(src, dst, _RENAME_NOREPLACE):
        return
    os.mkdir(dst, 0o700)
    made = _identity_or_none(dst)
    try:
        os.rename(src, dst)
    except BaseException:
        with contextlib.suppress(OSError):
            if _identity_or_none(dst) == made:  # still the empty folder just made, not one put in its place
                os.rmdir(dst)
        raise


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP while names are exchanged (they are delivered afterwards)."""
    sigs = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _identity_or_none(path: Path) -> tuple[int, int] | None:
    """``(device, inode)`` of ``path`` itself (a link is not followed), None if nothing is there."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    return st.st_dev, st.st_ino


def _remove(path: Path, identity: tuple[int, int]) -> bool:
    """Remove a file, link or folder tree that is still what was checked, ``identity`` its ``(device,
    inode)``; what has already gone is fine. Something put in its place since is left alone, and False
    returned. A link is removed, never its target."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return True
    if (st.st_dev, st.st_ino) != tuple(identity):
        return False
    if stat.S_ISDIR(st.st_mode):
        return _remove_tree(path, (st.st_dev, st.st_ino))
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)
    return True


def _remove_tree(path: Path, identity: tuple[int, int]) -> bool:
    """Remove the folder ``path`` if it is still the one of ``identity``: its entries through a handle on that
    very folder (a folder swapped in under the name after the check is not emptied; nothing on another file
    system is touched, :func:`_empty_folder`), then the folder itself, which ``rmdir`` removes only while
    empty. False if the name holds another folder or something else, or if something in it was left."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return True
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.ENOTDIR):  # a link or a file there now: not the folder checked
            return False
        raise
    try:
        st = os.fstat(fd)
        if (st.st_dev, st.st_ino) != tuple(identity):
            return False
        if not _empty_folder(fd, st.st_dev):
            return False
    finally:
        os.close(fd)
    now = _identity_or_none(path)
    if now != tuple(identity):  # gone, or swapped for another (empty) folder since it was emptied
        return now is None
    try:
        os.rmdir(path)  # only while empty; the window between that check and this call remains (no compare-and-rmdir)
    except FileNotFoundError:
        pass
    except OSError as exc:
        if exc.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR):  # swapped for another since it was emptied
            return False
        raise
    return True


def _empty_folder(fd: int, dev: int) -> bool:
    """Remove every entry of the open folder ``fd``, depth first, each through a handle on its own folder (no
    link is followed: a link is removed, never its target). An entry on another file system than ``dev`` (a
    mount point) is left with everything under it, as is a folder swapped in under a name after its check
    (which ``shutil.rmtree`` does too, but not the former). True when the folder is empty now."""
    whole = True
    for name in os.listdir(fd):
        try:
            st = os.lstat(name, dir_fd=fd)
        except FileNotFoundError:
            continue
        if st.st_dev != dev:  # another file system mounted here: not part of what primo wrote
            whole = False
            continue
        if not stat.S_ISDIR(st.st_mode):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(name, dir_fd=fd)
            continue
        try:
            sub = os.open(name, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=fd)
        except FileNotFoundError:
            continue
        except OSError as exc:
            if exc.errno in (errno.ELOOP, errno.ENOTDIR):  # a link or a file put there since: not this folder
                whole = False
                continue
            raise
        try:
            sst = os.fstat(sub)
            emptied = (sst.st_dev, sst.st_ino) == (st.st_dev, st.st_ino) and _empty_folder(sub, dev)
        finally:
            os.close(sub)
        if not emptied:
            whole = False
            continue
        try:
            os.rmdir(name, dir_fd=fd)
        except FileNotFoundError:
            pass
        except OSError as exc:
            if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST, errno.EBUSY):
                raise
            whole = False
    return whole


# ----------------------------------------------------------------------- leftovers


def _leftover_re(name: str) -> re.Pattern:
    n = re.escape(name)
    return re.compile(rf"^\.{n}\.(?:(?P<tmp>\d+-[0-9a-z]+\.tmp)|(?P<old>old-\d+(?:-[0-9a-z]+)?)|"
                      rf"(?P<legacy>[A-Za-z0-9_]{{8}}\.tmp))$")


def _is_locked(path: Path) -> bool:
    """Whether a live writer holds ``path`` (a temporary folder) locked."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


def clean_leftovers(out: str | os.PathLike) -> list[str]:
    """Remove the leftovers of killed runs beside ``out`` (call with the output lock held).

    A temporary folder nobody holds locked is dead and removed. A ``.NAME.old-*``
    folder (the previous result, moved aside by a publish that was killed
    half-way) is moved back when ``out`` is missing, else removed. Only real
    folders that carry primo's marker (a regular file, not a link) are moved
    back or removed (a temporary folder gets a provisional one when it is
    made): a file, link, device or unmarked folder that merely has such a name
    is left alone, and said so.

    Returns
    -------
    list of str
        One line per leftover handled, for the console.
    """
    out = Path(_key(out))
    pat = _leftover_re(out.name)
    said = []
    try:
        names = sorted(os.listdir(out.parent))
    except OSError:
        return said
    for n in names:
        mt = pat.match(n)
        if mt is None:
            continue
        p = out.parent / n
        try:
            st = os.lstat(p)
        except OSError:
            continue
        is_dir, ident = stat.S_ISDIR(st.st_mode), (st.st_dev, st.st_ino)
        if not is_dir:
            said.append(f"left alone {p}: named like primo's leftovers but not a folder primo made")
            continue
        if not mt["old"] and _is_locked(p):
            continue
        if read_marker(p) is None:
            # unmarked: not primo's to move or remove (a folder replaced with --force and moved aside by a publish
            # killed half-way is the user's, and is said so)
            hint = (f"if it is the folder you replaced with --force, move it back to {out} yourself" if mt["old"]
                    else "remove it yourself")
            said.append(f"left alone {p}: it has no primo marker (a leftover of an older primo, or not primo's); "
                        f"{hint}")
            continue
        if mt["old"] and not os.path.lexists(out):
            try:
                _move_to_absent(p, out)  # moves the folder back; out is absent (checked under the lock)
            except OSError as exc:  # something appeared at out meanwhile: replace nothing
                said.append(f"left alone {p}: could not move it back to {out} ({_reason(exc)})")
                continue
            if _identity_or_none(out) != ident:  # swapped for another since it was checked: put it back
                with contextlib.suppress(OSError):
                    _move_to_absent(out, p)
                said.append(f"left alone {p}: it was replaced while primo checked it")
                continue
            said.append(f"restored the previous result {out} from {n} (left by a killed run)")
            continue
        if mt["old"]:
            try:
                added = foreign_entries(p)
            except OSError:
                added = ["?"]
            if added:  # a published result someone has added to since: theirs now, not a leftover
                said.append(f"left alone {p}: it holds entries primo did not write ({added[0]}); remove it yourself")
                continue
        if not _remove(p, ident):
            said.append(f"left alone {p}: it was replaced while primo checked it, or another file system is "
                        "mounted in it")
            continue
        said.append(f"removed {n}, left by a killed run")
    return said


# ----------------------------------------------------------------------- atomic folders


def _marker(tmp: Path, identity: dict | None) -> dict:
    return {
        "written_by": "primo",
        "run": secrets.token_hex(8),
        "finished": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        **(_IDENTITY if identity is None else identity),
        "entries": sorted(set(os.listdir(tmp)) - {MARKER}),
        "tree": written_tree(tmp),
    }


def _publish(tmp: Path, out: Path, force: bool) -> list[str]:
    with output_lock(out, wait=True):
        # what it leaves alone, atomic_dir has said already
        notes = [n for n in clean_leftovers(out) if not n.startswith("left alone")]
        before = _identity_or_none(out)
        check_output_dir(out, force=force)  # again, under the lock: the place may have changed
        checked = _identity_or_none(out)  # what was checked is all that may be removed below
        if checked != before:
            raise OutputError(f"{out}: changed while primo checked it (another program is writing there); "
                              "nothing was replaced")
        changed = OutputError(f"{out}: changed while primo published the results (another program is writing "
                              "there); it was put back, nothing was replaced")
        with _signals_deferred():
            if checked is None or not os.path.lexists(out):
                try:
                    _move_to_absent(tmp, out)
                except FileExistsError:  # something appeared there since the check
                    raise changed from None
                return notes
            if _rename2(tmp, out, _RENAME_EXCHANGE):
                gone = tmp  # now holds what was at out: the previous result, unless it was swapped meanwhile
                if _identity_or_none(gone) != checked:
                    _rename2(tmp, out, _RENAME_EXCHANGE)  # theirs back under its name, ours back in tmp
                    raise changed
            else:
                gone = out.with_name(f".{out.name}.old-{os.getpid()}-{secrets.token_hex(4)}")
                _move_to_absent(out, gone)
                if _identity_or_none(gone) != checked:
                    _move_to_absent(gone, out)
                    raise changed
                try:
                    _move_to_absent(tmp, out)
                except FileExistsError:  # between the two renames: the previous result stays aside
                    raise OutputError(f"{out}: changed while primo published the results (another program is "
                                      f"writing there); nothing was replaced, the previous result is in {gone}"
                                      ) from None
        try:  # published: failing to delete the previous result is worth a note, not a failure
            if not _remove(gone, checked):
                notes.append(f"left {gone} (the previous result, or what is left of it): something in it was not "
                             "primo's to remove (put there while primo removed it, or another file system mounted "
                             "in it); remove it yourself")
        except OSError as exc:
            notes.append(f"could not remove the previous result, moved to {gone}: {_reason(exc)}")
    return notes


@contextlib.contextmanager
def atomic_dir(out: str | os.PathLike, *, force: bool = False, identity: dict | None = None) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; on success it replaces ``out``.

    ``out`` must be absent, an empty folder, or a folder primo wrote (see the
    module doc; ``force`` or :func:`allow_replace` lifts the last condition).
    On an exception (Ctrl-C, SIGTERM) the temporary folder is removed and
    ``out``, if it existed, is left as it was. Errors of the file system (disk
    full, permission denied, read-only, name too long) become one-line
    :class:`OutputError` naming the path. Folders and files get the umask's
    permissions.

    Parameters
    ----------
    out : the output folder
    force : replace a folder primo did not write (deleting its contents) or a link
    identity : JSON-able facts written into the marker (e.g. the command)
    """
    out = check_output_dir(out, force=force)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot create the output folder ({_reason(exc)})") from None
    tmp = out.with_name(f".{out.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    # created and locked under the output lock, so that no clean_leftovers sees it unlocked
    with output_lock(out, wait=True):
        for note in clean_leftovers(out):
            print(f"primo: note: {note}", flush=True)
        try:
            os.mkdir(tmp, 0o777)  # the umask applies
            fd = os.open(tmp, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except OSError as exc:
            raise OutputError(f"{out}: cannot create the output folder ({_reason(exc)})") from None
        fcntl.flock(fd, fcntl.LOCK_EX)  # alive: clean_leftovers leaves it alone
        st = os.fstat(fd)
        made = (st.st_dev, st.st_ino)  # the folder made here: the only one ever removed under its name below
        try:  # a provisional marker: only a folder marked as primo's is ever removed as a leftover
            atomic_write_json(tmp / MARKER, {"written_by": "primo", "finished": None, "entries": []})
        except OSError as exc:
            os.close(fd)
            _remove(tmp, made)
            raise OutputError(f"{out}: cannot create the output folder ({_reason(exc)})") from None
    try:
        try:
            yield tmp
            atomic_write_json(tmp / MARKER, _marker(tmp, identity))
            notes = _publish(tmp, out, force)
        except OSError as exc:
            name = getattr(exc, "filename", None)
            if isinstance(name, str) and not {tmp, out} & {Path(_key(name)), *Path(_key(name)).parents}:
                raise  # not about writing the output (e.g. an input file): the caller's to report
            where = f" ({name})" if name is not None else ""
            raise OutputError(f"{out}: cannot write the results: {_reason(exc)}{where}; nothing was changed"
                              f"{', the previous result is intact' if os.path.lexists(out) else ''}") from None
        for n in notes:
            print(f"primo: note: {n}", flush=True)
    finally:
        with contextlib.suppress(OSError):  # after a publish by exchange the name holds something else: kept
            _remove(tmp, made)
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename (umask permissions)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def check_files_into(folder: str | os.PathLike, names, *, force: bool = False) -> Path:
    """Check, touching nothing, that primo may write the files ``names`` into ``folder``, keeping the rest.

    For writers that add files to a folder instead of replacing it (the solver
    benchmark, Table 1). A name already present must be a regular file that the
    folder's marker says primo wrote (``force``: any regular file or link, the
    link itself being replaced); a folder, device or other special file there is
    always refused.

    Returns
    -------
    Path
        ``folder`` made absolute.
    """
    folder = check_output_dir(folder, force=force, into=True)
    if not os.path.isdir(folder):
        return folder
    m = read_marker(folder)
    ours = set() if m is None else {str(x) for x in m["entries"]}
    for name in names:
        p = folder / name
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise OutputError(f"{p}: cannot use the output file: {_reason(exc)}") from None
        if stat.S_ISLNK(st.st_mode):
            if _forced(folder, force):
                continue
            raise OutputError(f"{p}: is a symbolic link; primo does not write through links: remove it, choose "
                              "another --out, or pass --force to replace the link (only the link)")
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{p}: is {'a folder' if stat.S_ISDIR(st.st_mode) else _kind(st.st_mode)}; primo "
                              "writes a file of that name there and never replaces anything else: choose another --out")
        if name not in ours and not _forced(folder, force):
            raise OutputError(f"{p}: a file primo did not write; move it, choose another --out, or pass --force "
                              "to replace it")
    return folder


def write_into(folder: str | os.PathLike, name: str, data: bytes, *, force: bool = False) -> Path:
    """Write the file ``name`` into ``folder`` atomically, keeping the folder's other entries.

    The file is checked as :func:`check_files_into` does, written through a
    fresh temporary name and a rename (a link of that name is replaced, never
    followed), and recorded in the folder's marker so that a later run may
    replace it. Call with the folder's :func:`output_lock` held.
    """
    folder = check_files_into(folder, [name], force=force)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        path = atomic_write_bytes(folder / name, data)
        m = read_marker(folder) or {"written_by": "primo", "run": secrets.token_hex(8), **_IDENTITY, "entries": []}
        m["entries"] = sorted({str(x) for x in m["entries"]} | {name})
        atomic_write_json(folder / MARKER, m)
    except OSError as exc:
        raise OutputError(f"{folder / name}: cannot write the result: {_reason(exc)}") from None
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file and a rename."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def portable_path(path: str | os.PathLike) -> str:
    """``path`` relative to the project's folder when inside it (results hold no machine's paths), else as is."""
    root = Path(__file__).resolve().parents[1]
    p = Path(os.path.abspath(path))
    try:
        return p.relative_to(root).as_posix()
    except ValueError:
        return str(p)


def strict_json(obj):
    """``obj`` with every non-finite float replaced by None, so that JSON stays strict."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    return obj


def atomic_write_json(path: str | os.PathLike, obj) -> Path:
    """Write ``obj`` as indented, strict JSON (NaN and infinities become null)."""
    return atomic_write_text(path, json.dumps(strict_json(obj), indent=2, sort_keys=False, allow_nan=False) + "\n")
