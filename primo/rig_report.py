"""The rig report: a model, its skeleton and weights, checked, pictured and summarised."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from embedding.surface import edge_use_counts, vertex_components
from primo.models.model import Model
from primo.output import atomic_dir, atomic_write_json, atomic_write_text


def model_facts(model: Model) -> dict:
    """Counts and topology of a rigged model, as plain JSON-able values."""
    V, F = model.V, model.F
    _, count, _ = edge_use_counts(F, len(V))
    n_comp, _ = vertex_components(F, len(V))
    euler = len(V) - len(count) + len(F)
    facts = {
        "name": model.name,
        "vertices": int(len(V)),
        "triangles": int(len(F)),
        "closed": bool((count == 2).all()),
        "components": int(n_comp),
        "genus": int((2 * n_comp - euler) // 2),
        "bounding_box": [np.round(V.min(0), 4).tolist(), np.round(V.max(0), 4).tolist()],
        "bones": model.n_bones,
        "bone_names": list(model.bone_names),
    }
    if model.W is not None:
        dom = np.argmax(model.W, axis=1)
        facts["domain_sizes"] = {
            (model.bone_names[b] if b < len(model.bone_names) else f"bone{b}"): int(n)
            for b, n in enumerate(np.bincount(dom, minlength=model.W.shape[1]))
        }
        facts["weights_min"] = float(model.W.min())
        facts["weights_row_sum_error"] = float(np.abs(model.W.sum(1) - 1).max())
    return facts


def write_rig_report(model: Model, out: str | Path, *, extra: dict | None = None, force: bool = False) -> dict:
    """Write ``model.png`` (domains and skeleton), ``report.json`` and ``report.md`` into ``out``.

    ``force`` lets a folder primo did not write be replaced (see :func:`primo.output.atomic_dir`).

    Returns the facts written to ``report.json``.
    """
    from primo.render import render_mesh  # matplotlib: only for the picture

    facts = model_facts(model)
    if extra:
        facts.update(extra)
    with atomic_dir(out, force=force) as tmp:
        t0 = time.perf_counter()
        labels = None if model.W is None else np.argmax(model.W, axis=1)
        skeleton = None if model.C is None else (model.C, model.BE)
        render_mesh(tmp / "model.png", model.V, model.F, vertex_labels=labels, skeleton=skeleton,
                    views=("front", "side", "back"), size=(1500, 600),
                    title=f"{model.name}: {facts['vertices']} vertices, {facts['bones']} bones, coloured by domain")
        facts["render_seconds"] = round(time.perf_counter() - t0, 3)
        atomic_write_json(tmp / "report.json", facts)
        lines = [f"# Rig report: {model.name}", "", "![domains](model.png)", "", "| fact | value |", "|---|---|"]
        for k, v in facts.items():
            if k != "domain_sizes":
                lines.append(f"| {k} | {v} |")
        if "domain_sizes" in facts:
            lines += ["", "| domain (bone) | vertices |", "|---|---|"]
            lines += [f"| {k} | {v} |" for k, v in facts["domain_sizes"].items()]
        atomic_write_text(tmp / "report.md", "\n".join(lines) + "\n")
    return facts
