"""The paper's reproductions, one module per table or figure.

Each entry of :data:`REPRODUCTIONS` names a module whose ``run(out_dir)``
writes its pictures and numbers into ``out_dir`` (default ``results/NAME``).
"""
from __future__ import annotations

import importlib
from pathlib import Path

from primo.data import results_root

#: name -> (module, one-line description)
REPRODUCTIONS: dict[str, tuple[str, str]] = {
    "weights": ("primo.reproduce.weights", "automatic bone-heat weights: time on the Armadillo, agreement with shipped weights"),
    "table1": ("primo.reproduce.table1", "init and per-frame time of single and multi-domain RBF vs samples"),
    "fig2": ("primo.reproduce.fig2", "finger interplay: single Euclidean vs geodesic vs multi-domain RBF on the hand"),
    "fig3": ("primo.reproduce.fig3", "elbow twist and knee bend: 0/3/5 smoothing iterations, trilinear, LBS, DQS, seam measure"),
    "fig4": ("primo.reproduce.fig4", "Armadillo animation: volumetric PriMO + multi-domain embedding, time per stage"),
    "elephant": ("primo.reproduce.elephant", "elephant animation timing study, cells x centres sweep"),
}

RESULTS = results_root()  # <repo>/results in a checkout, ./primo-out when installed


def run_reproduction(name: str, out_dir: str | Path | None = None):
    """Run one reproduction into ``out_dir`` (default ``results/NAME``)."""
    from primo.errors import InputError

    if name not in REPRODUCTIONS:
        raise InputError(f"reproduce: unknown reproduction {name!r}; choose one of all, {', '.join(REPRODUCTIONS)}")
    module = importlib.import_module(REPRODUCTIONS[name][0])
    return module.run(Path(out_dir) if out_dir is not None else RESULTS / name)
