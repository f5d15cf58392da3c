"""The shipped models in models/: they load with no training data present, and the GAN
meets the quality targets of the model card on the held-out test caption groups."""

import json

import numpy as np
import pytest

from t2a_model import metrics
from t2a_model.sample import models_dir

MODELS = models_dir()
pytestmark = pytest.mark.skipif(not (MODELS / "t2a_gan" / "model.safetensors").is_file(),
                                reason=f"no shipped model in {MODELS}")
SENTENCES = ["a woman drinks a coffee", "a man is waving his hand", "a girl is dancing to the hip hop beat",
             "a person plays the violin", "a man is throwing a ball"]


@pytest.fixture(scope="module")
def gan():
    from t2a_model import Text2Action

    return Text2Action.load("gan")


@pytest.fixture(scope="module")
def baseline():
    from t2a_model import Text2Action

    return Text2Action.load("baseline")


def test_models_are_small_and_pickle_free():
    total = 0
    for name in ("t2a_gan", "t2a_baseline", "t2a_retrieval"):
        d = MODELS / name
        assert sorted(p.name for p in d.iterdir()) == ["config.json", "model.safetensors", "vocabulary.txt"]
        json.loads((d / "config.json").read_text())
        total += sum(p.stat().st_size for p in d.iterdir())
    assert total < 20e6, f"shipped models take {total / 1e6:.1f} MB"


def test_each_model_knows_its_training_captions_words_and_flags_other_languages(gan, real_data):
    """vocabulary.txt beside each model is the words of its training split's captions; a sentence most of
    whose words are in none of them (French: GloVe knows every word) is flagged, an English one with one
    new word is not. The lookup flags the same way from its own captions."""
    from t2a_model import Text2Action
    from t2a_model.data import caption_vocabulary, load_dataset
    from t2a_model.request import mostly_unfamiliar

    for name in ("t2a_gan", "t2a_baseline", "t2a_retrieval"):
        seed = json.loads((MODELS / name / "config.json").read_text())["provenance"].get("split_seed", 0)
        words = (MODELS / name / "vocabulary.txt").read_text().split()
        assert words == caption_vocabulary(load_dataset(real_data, seed=seed).split("train")), name
    for model in (gan, Text2Action.load("nearest", data=real_data)):
        fr = model.generate_with_info("un homme mange une pomme", 1, seed=0)
        assert fr.oov == [[]], "GloVe knows the French words: nothing is left out"
        assert fr.unfamiliar == [["un", "homme", "mange", "une", "pomme"]]
        assert mostly_unfamiliar(fr.tokens[0], fr.unfamiliar[0])
        en = model.generate_with_info("a woman drinks a coffee", 1, seed=0)
        assert en.unfamiliar == [["drinks"]] and not mostly_unfamiliar(en.tokens[0], en.unfamiliar[0])


def test_gan_samples_differ_under_z(gan):
    acts = gan.generate(SENTENCES, num_samples=8, seed=0)
    assert acts.shape == (5, 8, 32, 24) and np.all(np.isfinite(acts))
    div = metrics.sample_diversity(acts)
    floor = metrics.DIVERSITY_FRACTION * metrics.REAL_WITHIN_GROUP_DISTANCE
    assert div >= floor, f"diversity {div:.2f} below {metrics.DIVERSITY_FRACTION:.0%} of the real within-group distance"


def test_baseline_is_deterministic(baseline):
    acts = baseline.generate(SENTENCES[:2], num_samples=3, seed=0)
    assert metrics.sample_diversity(acts) < 1e-3


def test_gan_motion_energy_close_to_real_on_test_groups(gan, baseline, real_data):
    from t2a_model.data import load_dataset

    ds = load_dataset(real_data)
    test = ds.split("test")
    sentences = sorted({s for c in test for s in c.captions})
    real = metrics.motion_energy(np.stack([c.action for c in test]))
    fake = gan.generate(sentences, num_samples=4, seed=1)
    ratio = metrics.motion_energy(fake.reshape(-1, 32, 24)) / real
    assert 0.7 <= ratio <= 1.3, f"GAN motion energy is {ratio:.2f} x the real test clips'"
    base = baseline.generate(sentences, num_samples=1, seed=1)
    assert metrics.motion_energy(base.reshape(-1, 32, 24)) / real < ratio  # the paper: the baseline is less dynamic


#: the six sentences of the model card's figure (docs/action_grid.png)
FIGURE = {"drink": "a woman drinks a coffee", "wave": "a man is waving his hand", "throw": "a man is throwing a ball",
          "dance": "a girl is dancing to the hip hop beat", "cook": "a chef is cooking in the kitchen",
          "exercise": "a man is doing exercise"}
#: sentences (none of them a caption of the dataset) whose action is plain to see in the data
CONTRASTS = {"violin": "a man plays the violin", "weights": "a man lifts weights in the gym",
             "teeth": "a woman brushes her teeth", "dance": FIGURE["dance"], "cook": FIGURE["cook"],
             "phone": "a man is talking on the phone"}


def _figures(gan, sentences):
    acts = {k: gan.generate(s, num_samples=32, seed=0) for k, s in sentences.items()}
    head = {k: float(np.median(metrics.hand_to_head(a))) for k, a in acts.items()}
    raise_ = {k: float(np.median(metrics.hand_raise(a))) for k, a in acts.items()}
    energy = {k: metrics.motion_energy(a) for k, a in acts.items()}
    return head, raise_, energy


def test_gan_actions_follow_the_sentence(gan):
    """What a reader sees, measured over 32 samples of each sentence: playing the violin and
    dancing raise a hand above the shoulder, cooking and phoning do not; lifting weights and
    brushing teeth bring a hand nearer the head than cooking; dancing moves more than cooking."""
    head, raise_, energy = _figures(gan, CONTRASTS)
    assert min(raise_["violin"], raise_["dance"]) > 0.0 > max(raise_["cook"], raise_["phone"]), raise_
    assert max(head["weights"], head["teeth"]) < head["cook"] - 0.3, head
    assert energy["dance"] > 1.5 * energy["cook"], energy


def test_the_default_model_follows_the_sentence(real_data):
    """The retrieval-augmented GAN (the default with the dataset) on the same unseen sentences: violin and
    dance raise a hand above the shoulder, cooking and phoning do not; lifting weights brings a hand nearer
    the head than cooking; dancing moves more than cooking. (Brushing teeth is left out: no clip of the
    dataset brushes teeth, and the retrieval brings cooking clips for it, as the lookup does;
    models/MODEL_CARD.md.)"""
    from t2a_model import Text2Action

    head, raise_, energy = _figures(Text2Action.load("retrieval", data=real_data), CONTRASTS)
    assert min(raise_["violin"], raise_["dance"]) > 0.0 > max(raise_["cook"], raise_["phone"]), raise_
    assert head["weights"] < head["cook"] - 0.3, head
    assert energy["dance"] > 1.5 * energy["cook"], energy


def test_gan_samples_change_with_the_sentence_more_than_with_z(gan):
    """Text-blind generators fail this: the spread between sentences' mean actions is larger
    than what z changes for one sentence would predict by chance."""
    acts = gan.generate(list(FIGURE.values()), num_samples=16, seed=0)  # (6, 16, 32, 24)
    means = acts.mean(1).reshape(6, -1)
    between = np.mean([np.linalg.norm(means[i] - means[j]) for i in range(6) for j in range(i + 1, 6)])
    # the same figure for 6 groups drawn by shuffling the samples across sentences
    rng = np.random.default_rng(0)
    flat = acts.reshape(96, -1)
    null = []
    for _ in range(50):
        m = flat[rng.permutation(96)].reshape(6, 16, -1).mean(1)
        null.append(np.mean([np.linalg.norm(m[i] - m[j]) for i in range(6) for j in range(i + 1, 6)]))
    assert between > 2.0 * np.max(null), (between, max(null))


def test_retrieval_model_edits_real_clips_of_similar_sentences(real_data, monkeypatch):
    """The retrieval-augmented GAN reads its exemplars from the dataset: without it, a clear error; with it,
    samples of one sentence start from distinct training clips and are none of them (novelty), and they
    differ from one another about as much as a caption group's real clips."""
    from t2a_model import Text2Action
    from t2a_model.data import load_dataset

    monkeypatch.delenv("T2A_DATA", raising=False)
    with pytest.raises(ValueError, match="read from the dataset"):
        Text2Action.load("retrieval")
    model = Text2Action.load("retrieval", data=real_data)
    assert model.kind == "retrieval" and model.cfg.k_exemplars == 3
    # the candidates it was trained with: each sample's exemplars are among that many clips of the best captions
    assert model.bank.n_candidates == model.cfg.candidates == len(model.bank.candidates("a woman drinks a coffee"))
    acts = model.generate("a woman drinks a coffee", num_samples=8, seed=0)
    assert acts.shape == (8, 32, 24) and np.all(np.isfinite(acts))
    np.testing.assert_array_equal(acts, model.generate("a woman drinks a coffee", num_samples=8, seed=0))
    train = np.stack([c.action for c in load_dataset(real_data).split("train")])
    nov = metrics.novelty(acts, train)
    assert nov.min() > 0.03, f"a sample is (nearly) a training clip: novelty {nov.round(3)}"
    spread = metrics.sentence_spread(acts[None])[0] / metrics.REAL_WITHIN_GROUP_DISTANCE
    assert spread > 0.4, f"the samples of one sentence vary {spread:.2f} x as much as real clips of one group"


def test_the_default_is_the_retrieval_model_with_the_dataset_and_the_gan_without(real_data, monkeypatch):
    """Text2Action.load() (the language node's model 'default'): the retrieval-augmented GAN where the
    dataset is found; without it the paper's GAN, saying why, instead of failing."""
    from t2a_model import DEFAULT_MODEL, Text2Action

    monkeypatch.setenv("T2A_DATA", str(real_data))
    model = Text2Action.load()
    assert model.kind == "retrieval" and model.fallback is None
    assert Text2Action.load(DEFAULT_MODEL).kind == "retrieval"
    monkeypatch.delenv("T2A_DATA")
    model = Text2Action.load()
    assert model.kind == "gan" and "dataset" in model.fallback and "T2A_DATA" in model.fallback, model.fallback
    assert model.generate("a man is waving his hand", 2, seed=0).shape == (2, 32, 24)
