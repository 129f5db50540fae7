"""Fixtures shared by several test modules."""
import pytest

from embedding.sampling import poisson_disk_centres
from primo.models.characters import capsule_model


@pytest.fixture(scope="module")
def model():
    """The built-in capsule character (14 segments) and 120 Poisson-disk centres on it: ``(V, F, W, S)``.

    Module scope: every test module gets its own copy, as when each defined it."""
    V, F, W = capsule_model(14)
    return V, F, W, poisson_disk_centres(V, F, 120, seed=0)
