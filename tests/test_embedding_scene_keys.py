"""The embedding's scene keys: sigma rule, min_centres, sampling, geodesics, smoothing modes, one sigma default."""
import numpy as np
import pytest

from embedding.domains import MIN_CENTRES
from embedding.sampling import poisson_disk_centres
from embedding.sigma import SIGMA_FACTOR, mean_nn_distance
from primo.models.characters import capsule_model
from primo.errors import InputError
from primo.models.model import Model
from primo.deformers import rbf_embedding
from primo.scene import EmbeddingSpec, load_scene


def _scene(tmp_path, embedding: str):
    p = tmp_path / "s.toml"
    p.write_text(f'[model]\ncharacter = "hand"\n[embedding]\n{embedding}\n[animation]\nfixed = ["palm"]\n')
    return load_scene(p)


def test_defaults_come_from_the_library(tmp_path):
    e = _scene(tmp_path, "").embedding
    assert e.sigma == "spacing" and e.sigma_factor is None and e.min_centres == MIN_CENTRES
    assert e.sampling == "poisson" and e.geodesics == "heat" and e.smoothing == "displacements"
    e = _scene(tmp_path, 'sigma = "paper"\nmin_centres = 12\nsampling = "quota"\nsmoothing = "rest-corrected"').embedding
    assert (e.sigma, e.min_centres, e.sampling, e.smoothing) == ("paper", 12, "quota", "rest-corrected")
    assert _scene(tmp_path, "loo_sigma = true").embedding.sigma == "loo"


@pytest.mark.parametrize("text, key", [
    ("min_centres = 3", "min_centres"),
    ('sigma = "widest"', "sigma"),
    ('sigma = "paper"\nloo_sigma = true', "loo_sigma"),
    ('geodesics = "fast"', "geodesics"),
    ("sigma_factor = -1.0", "sigma_factor"),
])
def test_bad_keys_are_input_errors(tmp_path, text, key):
    with pytest.raises(InputError, match=key):
        _scene(tmp_path, text)


def _model():
    V, F, W = capsule_model(14)
    return Model(V=V, F=F, C=np.zeros((7, 3)), BE=np.array([[i, i + 1] for i in range(6)]), W=W,
                 bone_names=[f"seg{k}" for k in range(6)])


def _e(**kw):
    return EmbeddingSpec(**{"centres": 120, "seed": 0, **kw})  # every other key at its one default


def test_rbf_embedding_follows_the_keys():
    m = _model()
    c = poisson_disk_centres(m.V, m.F, 120, seed=0)
    emb = rbf_embedding(m, c, _e())
    d0 = emb.partition.centre_domain == 0
    assert emb.sigmas[0] == pytest.approx(SIGMA_FACTOR * mean_nn_distance(c.C[d0]))  # the one default factor
    assert "paper" in rbf_embedding(m, c, _e(sigma="paper")).sigma_rule
    assert rbf_embedding(m, c, _e(sigma_factor=1.0)).sigmas[0] == pytest.approx(mean_nn_distance(c.C[d0]))
    assert rbf_embedding(m, c, _e(min_centres=30)).partition.min_centres == 30
    assert rbf_embedding(m, c, _e(smoothing="rest-corrected")).smoothing.mode == "rest-corrected"
    single = rbf_embedding(m, c, _e(method="single"))
    assert single.smoothing._G.shape[0] == 3 * 6  # local linear parts per domain, not one global fit
    with pytest.raises(InputError, match="loo"):
        rbf_embedding(m, c, _e(method="single", sigma="loo"))
