"""The wheel: version, packages, bundled scenes; opt-in, a fresh virtual environment.

The fresh-environment check downloads the dependencies (minutes): set
``PRIMO_WHEEL_CHECK=1`` to run it.
"""
from __future__ import annotations

import os
import subprocess
import shutil
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

import pytest

import primo

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _cli(*args, cwd=ROOT, **kw):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    return subprocess.run([sys.executable, "-m", "primo.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, **kw)


def test_version_has_one_source():
    assert PYPROJECT["project"]["dynamic"] == ["version"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "primo.__version__"}


def test_primo_version(tmp_path):
    from primo.cli import package_version

    r = _cli("--version", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == f"primo {package_version()}"
    assert package_version() == primo.__version__  # the installed metadata says what the code says


def test_package_list_covers_the_tree():
    """pyproject lists packages explicitly (for primo.scenes); a new subpackage must not be left out of the wheel."""
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for top in ("primo", "embedding")
             for p in (ROOT / top).rglob("__init__.py")}
    assert listed == found | {"primo.scenes"}
    assert PYPROJECT["tool"]["setuptools"]["package-dir"] == {"primo.scenes": "scenes"}


def _setuptools_ok() -> bool:
    try:
        import setuptools
    except ImportError:
        return False
    return int(setuptools.__version__.split(".")[0]) >= 77  # pyproject's build requirement


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    if not _setuptools_ok():
        pytest.skip("setuptools >= 77 not importable: cannot build without build isolation")
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(out), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    (whl,) = out.glob("primo-*.whl")
    return whl


def test_wheel_holds_both_packages_and_the_scenes(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    sources = {p.relative_to(ROOT).as_posix() for top in ("primo", "embedding") for p in (ROOT / top).rglob("*.py")}
    assert sources <= names, sorted(sources - names)[:5]
    scenes = {f"primo/scenes/{p.name}" for p in (ROOT / "scenes").glob("*.toml")}
    assert scenes and scenes <= names
    assert not any(n.startswith(("tests/", "results/", "scenes/", "examples/")) for n in names)
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "primo = primo.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


@pytest.mark.skipif(os.environ.get("PRIMO_WHEEL_CHECK") != "1",
                    reason="downloads every dependency into a fresh venv (minutes); set PRIMO_WHEEL_CHECK=1")
def test_wheel_in_a_fresh_venv(wheel):
    """``pip install`` of the wheel into a new venv, then the CLI from a folder that is not the checkout."""
    # its own folder, not tmp_path: other pytest sessions of the same user prune old base folders meanwhile
    with tempfile.TemporaryDirectory(prefix="primo-wheel-check-") as tmp:
        _fresh_venv_check(wheel, Path(tmp))


def _fresh_venv_check(wheel: Path, tmp_path: Path) -> None:
    wheel = Path(shutil.copy(wheel, tmp_path))
    venv = tmp_path / "venv"
    base = getattr(sys, "_base_executable", sys.executable)
    subprocess.run([base, "-m", "venv", str(venv)], check=True, timeout=600)
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", str(wheel)], capture_output=True, text=True,
                       timeout=3600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    work = tmp_path / "elsewhere"
    work.mkdir()
    primo_bin = str(venv / "bin" / "primo")

    def run(*args):
        return subprocess.run([primo_bin, *args], capture_output=True, text=True, cwd=work, env=env, timeout=1800)

    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"primo {primo.__version__}"
    r = run("reproduce", "--help")
    assert r.returncode == 0 and "fig4" in r.stdout
    r = run("run", "default", "--frames", "2", "--set", "cage.cells=12", "--quiet")
    assert r.returncode == 0, r.stderr[-3000:]
    assert (work / "primo-out" / "default" / "summary.json").is_file()
    site = subprocess.run([str(py), "-c", "import primo, pathlib; print(pathlib.Path(primo.__file__).parents[1])"],
                          capture_output=True, text=True, cwd=work, env=env, check=True).stdout.strip()
    assert site != str(ROOT) and not (Path(site) / "results").exists() and not (Path(site) / "primo" / "results").exists()
