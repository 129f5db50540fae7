"""The README's Python API examples and examples/*.py run, so that they cannot rot."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 900  # seconds per script: generous, the machine may be shared


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, *args], cwd=cwd, env=_env(), capture_output=True, text=True, timeout=TIMEOUT)
    assert r.returncode == 0, f"{args} failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


def readme_blocks() -> list[str]:
    """The ```python blocks of the README's "Python API" section."""
    text = (ROOT / "README.md").read_text()
    m = re.search(r"^## Python API\n(.*?)^## ", text, flags=re.S | re.M)
    assert m, "README.md has no '## Python API' section"
    return re.findall(r"^```python\n(.*?)^```", m.group(1), flags=re.S | re.M)


def test_readme_has_the_three_api_examples():
    blocks = readme_blocks()
    assert len(blocks) >= 3
    joined = "\n".join(blocks)
    for name in ("multi_domain_rbf_precompute", "PrimoSolver", "Scene.from_dict", "frames(pipe)"):
        assert name in joined


@pytest.mark.parametrize("index", range(len(readme_blocks())))
def test_readme_python_block_runs(index, tmp_path):
    """Each block on its own, in a fresh interpreter and an empty folder (so nothing lands in the checkout)."""
    script = tmp_path / f"readme_block_{index}.py"
    script.write_text(readme_blocks()[index])
    _run([str(script)], cwd=tmp_path)


EXAMPLES = sorted((ROOT / "examples").glob("*.py"))


def test_there_are_examples():
    assert 2 <= len(EXAMPLES) <= 6


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_runs(path, tmp_path):
    r = _run([str(path)], cwd=tmp_path)
    assert r.stdout.strip(), f"{path.name} printed nothing"
