"""The ``nearest`` model: the training clips of the most similar training captions, loaded
wherever a model name is accepted, with the GAN's generate contract."""

import numpy as np
import pytest

from t2a_model.nearest import NearestCaptions
from test_evaluate import synthetic_clips


@pytest.fixture(scope="module")
def clips():
    return synthetic_clips(24, 3)


def test_returns_clips_of_the_most_similar_captions(clips):
    nn = NearestCaptions(clips, k=3)
    target = clips[4]  # a clip of group 1
    sentence = target.captions[0] + " slowly"  # an unseen sentence close to group 1's captions
    acts = nn.generate(sentence, num_samples=3, seed=0)
    assert acts.shape == (3, 32, 24) and acts.dtype == np.float32
    group1 = np.stack([c.action for c in clips if c.group == target.group])
    for a in acts:  # every sample is one of group 1's clips (bone vectors renormalised)
        assert np.min(np.abs(group1 - a).max(axis=(1, 2))) < 1e-5
    # the same seed gives the same samples; the k candidates are all used before any repeats
    np.testing.assert_array_equal(acts, nn.generate(sentence, num_samples=3, seed=0))
    assert len({a.tobytes() for a in acts}) == 3


def test_glove_finds_related_captions_without_shared_words():
    from t2a_model.data import Clip

    rng = np.random.default_rng(0)
    caps = [("a man drinks a cup of tea",), ("a woman plays the violin",), ("a boy kicks a football",)]
    clips = [Clip(str(i), rng.normal(size=(32, 24)).astype(np.float32), c, i) for i, c in enumerate(caps)]
    nn = NearestCaptions(clips, k=1)
    best = lambda s: nn.sentences[int(np.argmax(nn.similarity(s)))]  # noqa: E731
    assert best("someone sipping coffee") == "a man drinks a cup of tea"
    assert best("guitarist strumming music") == "a woman plays the violin"
    nn_tfidf = NearestCaptions(clips, k=1, glove_weight=0.0)
    assert np.all(nn_tfidf.similarity("someone sipping coffee") == 0)  # no shared token: TF-IDF alone is blind


def test_rejects_like_the_gan(clips):
    nn = NearestCaptions(clips)
    with pytest.raises(ValueError, match="no known word"):
        nn.generate("qzxwv zzkvtq")
    with pytest.raises(ValueError, match="no English word"):
        nn.generate("?!")
    with pytest.raises(ValueError, match="num_samples"):
        nn.generate("a man waves", num_samples=0)
    res = nn.generate_with_info("a man waves qzxwv", 2, seed=1)
    assert res.oov == [["qzxwv"]] and res.actions.shape == (2, 32, 24)
    assert nn.generate(["a man waves", "a girl dances"], 2, seed=1).shape == (2, 2, 32, 24)


def test_loads_by_name_from_the_dataset(real_data, monkeypatch):
    from t2a_model import Text2Action

    monkeypatch.setenv("T2A_DATA", str(real_data))
    nn = Text2Action.load("nearest")
    assert nn.kind == "nearest" and len(nn.actions) == 2108  # the training split only
    drink = nn.generate("a woman drinks a coffee", num_samples=4, seed=0)
    assert drink.shape == (4, 32, 24) and np.all(np.isfinite(drink))
    top = [nn.sentences[i] for i in np.argsort(-nn.similarity("a man is playing the violin"))[:5]]
    assert all("violin" in s for s in top), top


def test_nearest_needs_the_dataset(monkeypatch, tmp_path):
    from t2a_model import Text2Action
    from t2a_model.data import DatasetError

    monkeypatch.setenv("T2A_DATA", str(tmp_path / "absent"))
    with pytest.raises(DatasetError):
        Text2Action.load("nearest")
