"""The built-in characters by name, rigged: what ``--character`` and a scene's ``character`` key accept."""
from __future__ import annotations

from primo.errors import InputError
from primo.models.model import Model

#: Names accepted everywhere a built-in model can be asked for. The
#: ``stanford-*`` and ``table1`` models read ../shared/data and fall back to
#: the built-in Armadillo-like character when it is absent.
CHARACTERS = ("armadillo", "armadillo-paper", "hand", "stanford-armadillo", "stanford-armadillo-paper", "table1")


def _build(name: str, n_vertices: int | None) -> Model:
    # each builder's module loads when its character is named: ``primo --help`` imports this catalogue
    bones = "paper" if name.endswith("paper") else "full"
    if name in ("armadillo", "armadillo-paper"):
        from primo.models.paper import builtin_armadillo

        return builtin_armadillo(n_vertices, bones=bones)
    if name == "hand":
        from primo.models.characters import hand_like
        from primo.models.rig import rigged

        return rigged(hand_like(n_vertices))
    if name in ("stanford-armadillo", "stanford-armadillo-paper"):
        from primo.models.paper import paper_armadillo

        return paper_armadillo(n_vertices, bones=bones)
    from primo.models.paper import table1_model

    return table1_model()


def _input_file(name: str, n_vertices: int | None):
    """The shared file a Stanford model is made from (``None``: absent, or a model with no input file)."""
    if name.startswith("stanford-") or name == "table1":
        from primo.data import shared_file

        n = 5103 if name == "table1" else n_vertices
        return shared_file("armadillo_5k.obj" if n in (None, 5406) else "armadillo.obj")
    return None


def character_model(name: str, n_vertices: int | None = None, *, cache: bool = True) -> Model:
    """The built-in model ``name`` with its skeleton and weights (bone heat where none ship).

    Built once per code version and parameters, then read from the on-disk
    cache of :mod:`primo.models.cache` (building the Armadillo-like character
    takes seconds, reading it milliseconds).

    Parameters
    ----------
    name : one of :data:`CHARACTERS`
    n_vertices : exact vertex count (ignored by ``table1``, which is 5,103 by definition)
    cache : read and write the disk cache (``False``: always build)
    """
    if name not in CHARACTERS:
        raise InputError(f"unknown character {name!r}; choose one of {', '.join(CHARACTERS)}")
    if name == "table1":
        n_vertices = None
    if not cache:
        return _build(name, n_vertices)
    from primo.models.cache import cached_model, file_digest

    exact = isinstance(n_vertices, int) and not isinstance(n_vertices, bool)
    params = {"name": name, "n_vertices": n_vertices if n_vertices is None or exact else repr(n_vertices),
              "input": file_digest(_input_file(name, n_vertices))}
    return cached_model(name, params, lambda: _build(name, n_vertices))
