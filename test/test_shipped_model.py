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

    return Text2Action.load()


@pytest.fixture(scope="module")
def baseline():
    from t2a_model import Text2Action

    return Text2Action.load("baseline")


def test_models_are_small_and_pickle_free():
    total = 0
    for name in ("t2a_gan", "t2a_baseline"):
        d = MODELS / name
        assert sorted(p.name for p in d.iterdir()) == ["config.json", "model.safetensors"]
        json.loads((d / "config.json").read_text())
        total += sum(p.stat().st_size for p in d.iterdir())
    assert total < 20e6, f"shipped models take {total / 1e6:.1f} MB"


def test_gan_samples_differ_under_z(gan):
    acts = gan.generate(SENTENCES, num_samples=8, seed=0)
    assert acts.shape == (5, 8, 32, 24) and np.all(np.isfinite(acts))
    div = metrics.sample_diversity(acts)
    assert div >= 0.3 * 9.72, f"diversity {div:.2f} below 30% of the real within-group distance"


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
