"""The on-disk cache of built models: hits, keys, damaged entries, unwritable folders, the umask."""
import os
import stat

import numpy as np
import pytest

from primo.models import cache
from primo.models.model import Model


def _model(seed=0, name="toy"):
    rng = np.random.default_rng(seed)
    return Model(V=rng.normal(size=(6, 3)), F=np.array([[0, 1, 2], [3, 4, 5]]), C=rng.normal(size=(3, 3)),
                 BE=np.array([[0, 1], [1, 2]]), W=rng.random((6, 2)), bone_names=["a", "b"], name=name)


class Builder:
    def __init__(self, model):
        self.model, self.calls = model, 0

    def __call__(self):
        self.calls += 1
        return self.model


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("PRIMO_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("PRIMO_CACHE", raising=False)
    return tmp_path / "cache" / "models"


def _same(a: Model, b: Model):
    for k in ("V", "F", "C", "BE", "W"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        assert getattr(a, k).dtype == getattr(b, k).dtype
    assert a.bone_names == b.bone_names and a.name == b.name


def test_built_once_then_read_back_exactly(folder):
    b = Builder(_model())
    first = cache.cached_model("toy", {"n": 1}, b)
    second = cache.cached_model("toy", {"n": 1}, b)
    assert b.calls == 1
    _same(first, second)
    assert second.V.flags.writeable
    assert len(list(folder.glob("toy-*.npz"))) == 1
    assert not list(folder.glob(".*"))  # no temporary file left behind


def test_parameters_and_code_version_are_in_the_key(folder, monkeypatch):
    b = Builder(_model())
    cache.cached_model("toy", {"n": 1}, b)
    cache.cached_model("toy", {"n": 2}, b)
    assert b.calls == 2
    monkeypatch.setattr(cache, "code_version", lambda extra=(): "another version of the code")
    cache.cached_model("toy", {"n": 1}, b)
    assert b.calls == 3
    assert len(list(folder.glob("toy-*.npz"))) == 3


def test_code_version_hashes_the_generating_sources():
    names = {p.name for p in (cache._PRIMO / "models").glob("*.py")}
    assert {"characters.py", "_implicit.py", "paper.py", "weights.py", "catalogue.py"} <= names
    assert len(cache.code_version()) == 64


@pytest.mark.parametrize("damage", ["flip_byte", "truncate", "empty", "garbage", "other_key", "bad_faces"])
def test_damaged_entry_is_rebuilt_not_trusted(folder, capsys, damage):
    good = _model(0)
    cache.cached_model("toy", {"n": 1}, Builder(good))
    (path,) = folder.glob("toy-*.npz")
    data = bytearray(path.read_bytes())
    if damage == "flip_byte":
        data[len(data) // 2] ^= 0x01
    elif damage == "truncate":
        data = data[: len(data) // 3]
    elif damage == "empty":
        data = b""
    elif damage == "garbage":
        data = b"not a cache entry at all"
    elif damage == "other_key":  # a well-formed entry written for another key: its checksum holds, its key does not
        data = cache._encode(_model(1), "toy-someotherkey")
    else:  # checksum and key hold, but the faces name vertices that do not exist
        key = path.stem
        broken = _model(0)
        broken.F = broken.F + 10
        data = cache._encode(broken, key)
    path.write_bytes(bytes(data))
    b = Builder(_model(0))
    got = cache.cached_model("toy", {"n": 1}, b)
    assert b.calls == 1, "a damaged entry must be rebuilt"
    _same(got, good)
    assert "damaged" in capsys.readouterr().err
    # and the rebuilt entry is intact again
    b2 = Builder(_model(5))
    _same(cache.cached_model("toy", {"n": 1}, b2), good)
    assert b2.calls == 0


def test_cache_off_and_unwritable_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PRIMO_CACHE", "0")
    b = Builder(_model())
    cache.cached_model("toy", {}, b)
    cache.cached_model("toy", {}, b)
    assert b.calls == 2
    monkeypatch.delenv("PRIMO_CACHE")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    monkeypatch.setenv("PRIMO_CACHE_DIR", str(blocker / "cache"))  # a folder inside a file cannot exist
    _same(cache.cached_model("toy", {}, b), _model())
    assert "cannot write the model cache" in capsys.readouterr().err


def test_default_folder_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv("PRIMO_CACHE_DIR", raising=False)
    monkeypatch.delenv("PRIMO_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache.cache_dir() == tmp_path / "primo"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/path")  # the XDG spec says to ignore relative paths
    assert cache.cache_dir() == cache.Path.home() / ".cache" / "primo"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache.cache_dir() == cache.Path.home() / ".cache" / "primo"


def test_entries_respect_the_umask(folder):
    old = os.umask(0o077)
    try:
        cache.cached_model("toy", {"umask": 1}, Builder(_model()))
    finally:
        os.umask(old)
    (path,) = folder.glob("toy-*.npz")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    old = os.umask(0o022)
    try:
        cache.cached_model("toy", {"umask": 2}, Builder(_model()))
    finally:
        os.umask(old)
    modes = sorted(stat.S_IMODE(p.stat().st_mode) for p in folder.glob("toy-*.npz"))
    assert modes == [0o600, 0o644]


def test_character_from_cache_equals_a_fresh_build(folder):
    from primo.models.catalogue import character_model

    built = character_model("armadillo", 1500)
    assert list(folder.glob("armadillo-*.npz"))
    again = character_model("armadillo", 1500)
    fresh = character_model("armadillo", 1500, cache=False)
    _same(again, built)
    _same(again, fresh)
    assert again.W.shape == (1500, 11)


def test_least_recently_used_entries_are_pruned(folder, monkeypatch):
    monkeypatch.setattr(cache, "MAX_ENTRIES", 3)
    b = Builder(_model())
    stranger = folder / "notes.txt"
    folder.mkdir(parents=True)
    stranger.write_text("not an entry")
    for n in range(3):
        cache.cached_model("toy", {"n": n}, b)
    first = next(p for p in folder.glob("toy-*.npz") if p.name.startswith(cache.entry_key("toy", {"n": 0})))
    os.utime(first, (1, 1))  # the oldest...
    cache.cached_model("toy", {"n": 0}, b)  # ...until it is read again
    assert b.calls == 3
    cache.cached_model("toy", {"n": 3}, b)  # a fourth entry: the least recently used (n=1) goes
    names = {p.name for p in folder.glob("toy-*.npz")}
    assert len(names) == 3
    assert f"{cache.entry_key('toy', {'n': 0})}.npz" in names and f"{cache.entry_key('toy', {'n': 1})}.npz" not in names
    assert stranger.read_text() == "not an entry"


def test_prune_never_touches_a_link_or_folder_named_like_an_entry(tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    target = tmp_path / "precious.npz"
    target.write_bytes(b"mine")
    (folder / ("toy-" + "0" * 32 + ".npz")).symlink_to(target)
    (folder / ("toy-" + "1" * 32 + ".npz")).mkdir()
    assert cache.prune(folder, keep=0) == []
    assert target.read_bytes() == b"mine" and len(list(folder.iterdir())) == 2


def test_prune_keeps_a_users_file_named_like_an_entry(tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    theirs = folder / ("toy-" + "2" * 32 + ".npz")
    theirs.write_bytes(b"PK\x03\x04 a user's own archive")
    ours = folder / ("toy-" + "3" * 32 + ".npz")
    ours.write_bytes(b"a" * 64 + b"\n" + b"body")  # the shape of every entry: its checksum line first
    assert cache.prune(folder, keep=0) == [ours]
    assert theirs.read_bytes().startswith(b"PK") and not ours.exists()


def test_rbf_centres_are_sampled_once_per_mesh_count_and_seed(folder, monkeypatch):
    # a second run on the same mesh reads its centres back (open3d, whose import alone costs ~0.6 s, is
    # not needed); another seed, count or mesh samples again; a damaged entry is resampled, not trusted
    from embedding.sampling import poisson_disk_centres
    from primo import deformers
    from primo.models.characters import uv_sphere
    from primo.scene import EmbeddingSpec

    calls = []

    def counted(*a, **k):
        calls.append(k.get("seed"))
        return poisson_disk_centres(*a, **k)

    monkeypatch.setattr(deformers, "poisson_disk_centres", counted)
    V, F = uv_sphere(20)
    m = Model(V=V, F=F)
    spec = EmbeddingSpec(centres=40, seed=3)
    a = deformers.rbf_centres(m, spec)
    b = deformers.rbf_centres(m, spec)
    assert calls == [3]
    for k in ("C", "fid", "B"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    np.testing.assert_array_equal(a.C, poisson_disk_centres(V, F, 40, seed=3).C)
    deformers.rbf_centres(m, EmbeddingSpec(centres=40, seed=4))
    deformers.rbf_centres(m, EmbeddingSpec(centres=41, seed=3))
    deformers.rbf_centres(Model(V=V * 2.0, F=F), spec)
    assert calls == [3, 4, 3, 3]
    entries = sorted(folder.glob("centres-*.npz"))
    assert len(entries) == 4
    for e in entries:
        e.write_bytes(e.read_bytes()[:-7] + b"garbage")
    c = deformers.rbf_centres(m, spec)
    assert calls == [3, 4, 3, 3, 3]
    np.testing.assert_array_equal(c.C, a.C)


def test_rbf_centres_without_a_cache_are_sampled_every_time(monkeypatch, tmp_path):
    from embedding.sampling import poisson_disk_centres
    from primo import deformers
    from primo.models.characters import uv_sphere
    from primo.scene import EmbeddingSpec

    monkeypatch.setenv("PRIMO_CACHE", "0")
    monkeypatch.setenv("PRIMO_CACHE_DIR", str(tmp_path / "c"))
    n = []
    monkeypatch.setattr(deformers, "poisson_disk_centres", lambda *a, **k: n.append(1) or poisson_disk_centres(*a, **k))
    V, F = uv_sphere(16)
    for _ in range(2):
        deformers.rbf_centres(Model(V=V, F=F), EmbeddingSpec(centres=20, seed=0))
    assert len(n) == 2 and not (tmp_path / "c").exists()


def test_prune_neither_opens_nor_removes_a_fifo_named_like_an_entry(tmp_path):
    # reading a FIFO would block the run until someone writes to it; removing it would destroy it
    folder = tmp_path / "models"
    folder.mkdir()
    fifo = folder / ("toy-" + "4" * 32 + ".npz")
    os.mkfifo(fifo)
    assert cache.prune(folder, keep=0) == []
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
