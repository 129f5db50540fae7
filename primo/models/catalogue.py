"""The built-in characters by name, rigged: what ``--character`` and a scene's ``character`` key accept."""
from __future__ import annotations

from primo.errors import InputError
from primo.models.model import Model

#: Names accepted everywhere a built-in model can be asked for. The
#: ``stanford-*`` and ``table1`` models read ../shared/data and fall back to
#: the built-in Armadillo-like character when it is absent.
CHARACTERS = ("armadillo", "armadillo-paper", "hand", "stanford-armadillo", "stanford-armadillo-paper", "table1")


def character_model(name: str, n_vertices: int | None = None) -> Model:
    """The built-in model ``name`` with its skeleton and weights (bone heat where none ship).

    Parameters
    ----------
    name : one of :data:`CHARACTERS`
    n_vertices : exact vertex count (ignored by ``table1``, which is 5,103 by definition)
    """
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
    if name == "table1":
        from primo.models.paper import table1_model

        return table1_model()
    raise InputError(f"unknown character {name!r}; choose one of {', '.join(CHARACTERS)}")
