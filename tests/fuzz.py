"""Shared machinery of the fuzz suites (tests/test_fuzz_scene.py, tests/test_fuzz_models.py).

Every case runs ``python -m primo.cli ...`` in a subprocess with a timeout and
is put in one class:

- ``error``: exit status 2 and exactly one stderr line, ``primo: error: ...``,
  naming the file (or the option) that is wrong (the command line gives
  status 2 to ``InputError`` only: any other exception is an internal error,
  status 1, and fails here as ``crash``);
- ``run``: exit status 0 and finite outputs (strict JSON without NaN or
  Infinity, finite mesh coordinates);
- anything else (``traceback``, ``crash``, ``hang``, ``bad-error``,
  ``bad-output``) is a failure.

By default only the cases marked fast run; ``PRIMO_FUZZ=all`` runs every
case. With ``PRIMO_FUZZ_LOG=FILE`` each case appends ``suite case class`` to
FILE, for the counts per class (see README).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FULL = os.environ.get("PRIMO_FUZZ", "") == "all"
TIMEOUT = float(os.environ.get("PRIMO_FUZZ_TIMEOUT", "120"))
OK_CLASSES = ("error", "run")


@dataclass
class Outcome:
    cls: str
    detail: str
    returncode: int | None
    stderr: str = ""
    stdout: str = ""


@dataclass
class Case:
    """One fuzz case: its id, whether it is in the fast subset, and what it must end as (None: either)."""

    id: str
    fast: bool = False
    expect: str | None = None
    data: dict = field(default_factory=dict)


def select(cases: list[Case]) -> list:
    """pytest parameters for the cases to run (all with PRIMO_FUZZ=all, else the fast ones)."""
    import pytest

    ids = [c.id for c in cases]
    dup = {i for i in ids if ids.count(i) > 1}
    assert not dup, f"duplicate fuzz case ids: {sorted(dup)}"
    chosen = cases if FULL else [c for c in cases if c.fast]
    return [pytest.param(c, id=c.id) for c in chosen]


def cli(args: list[str], cwd: Path, timeout: float = TIMEOUT) -> subprocess.CompletedProcess | None:
    """Run ``python -m primo.cli ARGS``; ``None`` when it outlives ``timeout``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"  # the machine is shared; the cases are small
    env["MPLBACKEND"] = "Agg"
    try:
        return subprocess.run([sys.executable, "-m", "primo.cli", *args], cwd=cwd, env=env, capture_output=True,
                              timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return None


def _strict_json(text: str):
    def refuse(token):
        raise ValueError(f"non-finite JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def _finite_json(obj) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(_finite_json(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite_json(v) for v in obj)
    return True


def _ply_vertices(path: Path) -> np.ndarray:
    """Vertex coordinates of a binary PLY written by primo (double x, y, z first)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    n = int(header.split("element vertex ")[1].split()[0])
    return np.frombuffer(data, dtype="<f8", count=3 * n, offset=end)


def check_outputs(out: Path | None, stdout: str) -> str | None:
    """Why the outputs of a successful command are not finite (None when they are)."""
    if out is None:  # `primo info`: JSON on stdout
        try:
            facts = _strict_json(stdout)
        except ValueError as exc:
            return f"stdout is not strict JSON: {exc}"
        return None if _finite_json(facts) else "non-finite number in the output"
    if not out.is_dir():
        return f"no output folder {out}"
    for name in ("summary.json", "report.json"):
        p = out / name
        if p.exists():
            try:
                facts = _strict_json(p.read_text())
            except ValueError as exc:
                return f"{name} is not strict JSON: {exc}"
            if not _finite_json(facts):
                return f"non-finite number in {name}"
    if not (out / "summary.json").exists() and not (out / "report.json").exists():
        return "neither summary.json nor report.json written"
    for p in sorted((out / "meshes").glob("*.ply")) if (out / "meshes").is_dir() else []:
        if not np.isfinite(_ply_vertices(p)).all():
            return f"non-finite coordinates in {p.name}"
    return None


def classify(r: subprocess.CompletedProcess | None, names: list[str], out: Path | None = None) -> Outcome:
    """Put a finished command in its class; ``names``: strings one of which the error line must contain."""
    if r is None:
        return Outcome("hang", f"no exit within {TIMEOUT:g} s", None)
    err = r.stderr.decode("utf-8", "replace")
    std = r.stdout.decode("utf-8", "replace")
    if "Traceback" in err:
        return Outcome("traceback", err.strip().splitlines()[-1][:300], r.returncode, err, std)
    if r.returncode == 2:
        lines = err.strip("\n").split("\n")
        if len(lines) != 1 or not lines[0].startswith("primo: error: "):
            return Outcome("bad-error", f"{len(lines)} stderr lines: {err[:300]!r}", 2, err, std)
        if not any(n in lines[0] for n in names):
            return Outcome("bad-error", f"names none of {names}: {lines[0][:300]}", 2, err, std)
        return Outcome("error", lines[0], 2, err, std)
    if r.returncode == 0:
        why = check_outputs(out, std)
        if why:
            return Outcome("bad-output", why, 0, err, std)
        return Outcome("run", "finite outputs", 0, err, std)
    return Outcome("crash", f"exit status {r.returncode}: {err.strip()[-300:]!r}", r.returncode, err, std)


def record(suite: str, case: Case, outcome: Outcome) -> None:
    log = os.environ.get("PRIMO_FUZZ_LOG")
    if log:
        with open(log, "a") as fh:
            fh.write(f"{suite}\t{case.id}\t{outcome.cls}\t{outcome.detail[:200]!r}\n")


def check(suite: str, case: Case, outcome: Outcome) -> None:
    """Record the outcome and assert it is a clean error or a correct run (and the expected one, if any)."""
    record(suite, case, outcome)
    assert outcome.cls in OK_CLASSES, f"{case.id}: {outcome.cls}: {outcome.detail}\n{outcome.stderr[-2000:]}"
    if case.expect is not None:
        assert outcome.cls == case.expect, f"{case.id}: expected {case.expect}, got {outcome.cls}: {outcome.detail}"
