"""Evaluation metrics on constructed data with known answers, the contrastive matcher, the
evaluator's command line on fixture data, and (with T2A_DATA) the shipped matcher on real pairs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from t2a_model.data import Clip
from t2a_model.metrics import (asymmetry, diversity, draw_distractors, frechet_distance, multimodality, r_precision,
                               sentence_groups)
from t2a_model.matching import TINY, Matcher, info_nce, train_matcher
from test_data import write_clip

REPO = Path(__file__).resolve().parents[1]


# -- FID ---------------------------------------------------------------------------------
def test_fid_of_identical_sets_is_zero():
    a = np.random.default_rng(0).normal(size=(300, 16))
    assert frechet_distance(a, a) < 1e-6


def test_fid_of_shifted_set_is_squared_shift():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(400, 6)) @ rng.normal(size=(6, 6))  # correlated features
    shift = np.array([1.0, -2.0, 0.5, 0.0, 0.0, 3.0])
    # same samples shifted: covariances identical, so exactly |shift|^2
    assert frechet_distance(a, a + shift) == pytest.approx(shift @ shift, rel=1e-6)
    # independent Gaussian samples: |shift|^2 up to sampling noise
    b = rng.normal(size=(20000, 6)) + shift
    c = rng.normal(size=(20000, 6))
    assert frechet_distance(b, c) == pytest.approx(shift @ shift, abs=0.1)


def test_fid_sees_covariance():
    a = np.random.default_rng(2).normal(size=(500, 5))
    a -= a.mean(0)  # so that 2a has the same (zero) mean
    # b = 2a: tr(S + 4S - 2 * 2S) = tr(S)
    assert frechet_distance(a, 2 * a) == pytest.approx(np.trace(np.cov(a, rowvar=False)), rel=1e-6)


def test_fid_rank_deficient_covariances_stay_finite():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(20, 64)), rng.normal(size=(20, 64))  # fewer samples than dimensions
    f = frechet_distance(a, b)
    assert np.isfinite(f) and f > 0
    assert frechet_distance(a, a) < 1e-5


def test_fid_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        frechet_distance(np.full((5, 3), np.nan), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="differ"):
        frechet_distance(np.zeros((5, 3)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match="N >= 2"):
        frechet_distance(np.zeros((1, 3)), np.zeros((5, 3)))


# -- R-precision and matching distance ------------------------------------------------------
def _one_hot_setup(S=64, N=6000, seed=0):
    rng = np.random.default_rng(seed)
    texts = np.eye(S)
    groups = [frozenset([i]) for i in range(S)]
    true = rng.integers(S, size=N)
    return rng, texts, groups, true


def test_perfect_matcher_has_r_precision_one():
    rng, texts, groups, true = _one_hot_setup()
    motion = texts[true]  # each motion's feature is its caption's one-hot vector
    r = r_precision(motion, texts, true, draw_distractors(true, groups, rng))
    assert r["r_precision_top1"] == r["r_precision_top2"] == r["r_precision_top3"] == 1.0
    assert r["matching_distance"] == 0.0


def test_shuffled_captions_give_chance_r_precision():
    rng, texts, groups, true = _one_hot_setup(N=20000)
    motion = texts[rng.permutation(true)]  # perfect features, captions shuffled
    r = r_precision(motion, texts, true, draw_distractors(true, groups, rng))
    for k in (1, 2, 3):
        assert r[f"r_precision_top{k}"] == pytest.approx(k / 32, abs=0.01), r
    assert r["matching_distance"] == pytest.approx(np.sqrt(2) * (1 - 1 / 64), abs=0.02)
    # continuous features, no ties: unrelated motion and caption features
    f = rng.normal(size=(64, 16))
    r = r_precision(rng.normal(size=(20000, 16)), f, true, draw_distractors(true, groups, rng))
    for k in (1, 2, 3):
        assert r[f"r_precision_top{k}"] == pytest.approx(k / 32, abs=0.01), r


def test_distractors_skip_the_captions_of_the_same_group():
    groups = [frozenset([0]), frozenset([0, 1])] + [frozenset([2 + i // 4]) for i in range(40)]
    d = draw_distractors(np.array([0, 1, 5] * 20), groups, np.random.default_rng(0), n=31)
    assert d.shape == (60, 31)
    assert not np.isin(d[0::3], [0, 1]).any()
    assert not np.isin(d[2::3], [2, 3, 4, 5]).any()
    assert all(len(set(row)) == 31 for row in d)
    with pytest.raises(ValueError, match="distractors"):
        draw_distractors(np.array([0]), groups[:20], np.random.default_rng(0), n=31)
    with pytest.raises(ValueError, match="own caption"):
        r_precision(np.eye(3), np.eye(3), np.array([0, 1, 2]), np.array([[0], [0], [1]]))


# -- diversity, multimodality, asymmetry -------------------------------------------------------
def test_diversity_and_multimodality_known_values():
    two = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert diversity(two, pairs=50) == pytest.approx(5.0)
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # pairwise 1, 1, sqrt 2
    same = np.zeros((4, 2))
    assert multimodality([tri, same, np.ones((1, 2))]) == pytest.approx(((2 + np.sqrt(2)) / 3 + 0.0) / 2)
    with pytest.raises(ValueError, match="two or more"):
        multimodality([np.ones((1, 2))])


def test_spread_and_novelty_known_values():
    from t2a_model.metrics import novelty, sentence_spread

    rng = np.random.default_rng(3)
    train = rng.normal(size=(50, 32, 24))
    assert np.allclose(novelty(train[:7], train), 0.0, atol=1e-6)  # a copy of a training clip
    shifted = train[:5] + 0.25  # every value 0.25 away from its source: RMS 0.25 (nothing nearer)
    np.testing.assert_allclose(novelty(shifted, train), 0.25, rtol=1e-6)
    two = np.stack([np.zeros((2, 32, 24)), np.stack([np.zeros((32, 24)), np.full((32, 24), 0.5)])])
    np.testing.assert_allclose(sentence_spread(two), [0.0, 0.5 * np.sqrt(32 * 24)])
    with pytest.raises(ValueError, match="differ in shape"):
        novelty(train[:2, :10], train)


def test_asymmetry_zero_for_mirrored_arms():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 32, 8, 3))
    x[..., 5:8, :] = x[..., 2:5, :] * np.array([1.0, -1.0, 1.0])
    assert asymmetry(x.reshape(3, 32, 24)) < 1e-12
    x[..., 7, 0] += 1.0
    assert asymmetry(x.reshape(3, 32, 24)) == pytest.approx(1.0 / 3)  # one of three arm bones off by 1


# -- the matcher ----------------------------------------------------------------------------------
def test_info_nce_does_not_use_same_group_as_negative():
    torch.manual_seed(0)
    t, m = torch.nn.functional.normalize(torch.randn(4, 8), dim=1), torch.nn.functional.normalize(torch.randn(4, 8), dim=1)
    groups = torch.tensor([0, 0, 1, 2])
    loss = info_nce(t, m, groups, 0.1)
    logits = (t @ m.T / 0.1).numpy()
    allowed = ~((groups[:, None] == groups[None, :]).numpy() & ~np.eye(4, dtype=bool))

    def ce(L):
        return np.mean([np.log(np.exp(L[i][allowed[i]]).sum()) - L[i, i] for i in range(4)])

    assert float(loss) == pytest.approx(0.5 * (ce(logits) + ce(logits.T)), rel=1e-5)
    # with all groups distinct it is plain symmetric InfoNCE: larger, as more negatives count
    assert float(info_nce(t, m, torch.arange(4), 0.1)) > float(loss)


VERBS = ["waves", "drinks", "dances", "claps", "points", "lifts", "kicks", "bows", "shakes", "throws"]
THINGS = ["hand", "cup", "arm", "ball", "head", "box", "flag", "hat", "stick", "rope"]
SUBJECTS = ["a man", "a woman", "someone", "a boy", "a girl", "the person", "a dancer", "an old man",
            "a child", "the teacher", "a player", "the singer"]


def synthetic_action(g: int, rng) -> np.ndarray:
    """(32, 24) unit-bone action whose arm motion depends on the group's verb and thing."""
    t = np.linspace(0, 2 * np.pi, 32)[:, None]
    base = np.array([[0, 0, 0], [0.25, 0.04, 0.93], [-0.11, -0.84, -0.37], [0.06, -0.39, -0.81],
                     [0.52, 0.19, -0.32], [-0.05, 0.84, -0.40], [0.04, 0.39, -0.81], [0.56, -0.18, -0.27]])
    x = np.tile(base.ravel(), (32, 1)) + rng.normal(scale=0.03, size=(32, 24))
    v, o = g % len(VERBS), g // len(VERBS)
    x[:, 9:12] += 0.8 * np.sin((v + 1) * t + o) * np.array([1.0, 0.3, 0.5])
    x[:, 18:21] += 0.5 * np.cos((o + 1) * t) * np.array([0.4, -0.2, 1.0])
    bones = x.reshape(32, 8, 3)
    bones[:, 1:] /= np.linalg.norm(bones[:, 1:], axis=-1, keepdims=True)
    return bones.reshape(32, 24).astype(np.float32)


def captions_of(g: int, n: int = 12) -> list[str]:
    v, o = VERBS[g % len(VERBS)], THINGS[g // len(VERBS) % len(THINGS)]
    return [f"{SUBJECTS[k]} {v} the {o}" + (" again" if k % 2 else "") for k in range(n)]


def synthetic_clips(groups: int, per_group: int, seed: int = 0) -> list[Clip]:
    rng = np.random.default_rng(seed)
    return [Clip(f"{g:03d}{k}", synthetic_action(g, rng), tuple(captions_of(g)), g)
            for g in range(groups) for k in range(per_group)]


def test_matcher_training_loss_falls_and_round_trips(tmp_path):
    torch.set_num_threads(1)
    clips = synthetic_clips(40, 3)
    train, val = [c for c in clips if c.group % 8], [c for c in clips if c.group % 8 == 0]
    m, hist = train_matcher(train, val, TINY, epochs=12, patience=100, batch=16, lr=3e-3, embedding_epochs=5)
    losses = [h["loss"] for h in hist]
    assert len(losses) == 12 and losses[-1] < 0.8 * losses[0], losses
    assert max(h["val_r_precision_top3"] for h in hist) > 2 * 3 / 32  # it ranks unseen groups above chance
    # the saved checkpoint (float16) gives the same features up to rounding
    m.save(tmp_path / "matcher")
    m2 = Matcher.load(tmp_path / "matcher")
    sentences, _ = sentence_groups(val)
    acts = np.stack([c.action for c in val])
    np.testing.assert_allclose(m2.text_features(sentences), m.text_features(sentences), atol=2e-2)
    np.testing.assert_allclose(m2.motion_features(acts), m.motion_features(acts), atol=2e-2)
    np.testing.assert_allclose(np.linalg.norm(m2.motion_features(acts), axis=1), 1.0, atol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        m2.motion_features(np.zeros((2, 31, 24)))
    with pytest.raises(ValueError, match="no usable word"):
        m2.text_features(["?!"])
    with pytest.raises(RuntimeError, match="has no"):
        Matcher.load(tmp_path / "nothing")
    (tmp_path / "matcher" / "matcher.safetensors").write_bytes(b"garbage" * 8)
    with pytest.raises(RuntimeError, match="not usable"):
        Matcher.load(tmp_path / "matcher")


# -- the command line on fixture data (tiny GAN, baseline and matcher) -------------------------------
@pytest.fixture(scope="module")
def eval_fixture(tmp_path_factory):
    """100 caption groups of 2 clips (5 test and 5 val groups), tiny models trained on them."""
    root = tmp_path_factory.mktemp("t2a_eval")
    rng = np.random.default_rng(0)
    data = root / "data"
    n = 1
    for g in range(100):
        for _ in range(2):
            write_clip(data, n, captions_of(g), rng, pose=synthetic_action(g, rng).T.astype(np.float64))
            n += 1
    env = {**os.environ, "T2A_CACHE": str(root / "cache"), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "t2a_model.train", "--data", str(data), "--run-dir", str(root / "run"), "--tiny",
           "--schedule", "cpu", "--epochs1", "2", "--epochs2", "1", "--checkpoint-every", "1", "--threads", "1",
           "--export", str(root / "models")]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    res = subprocess.run([sys.executable, "-m", "t2a_model.matching", "--data", str(data), "--out", str(root / "matcher"),
                          "--tiny", "--epochs", "3"], capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    return root, data, env


def test_evaluate_cli_writes_all_metrics(eval_fixture):
    root, data, env = eval_fixture
    out = root / "eval"
    cmd = [sys.executable, "-m", "t2a_model.evaluate", "--data", str(data), "--out", str(out), "--samples", "3",
           "--fid-repeats", "2", "--fid-seeds", "2", "--gan", str(root / "models" / "t2a_gan"),
           "--baseline", str(root / "models" / "t2a_baseline"), "--matcher", str(root / "matcher")]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    r = json.loads((out / "metrics.json").read_text())
    assert r["split"] == "test" and set(r["splits"]) == {"test", "val"}
    keys = ("fid", "r_precision_top1", "r_precision_top2", "r_precision_top3", "matching_distance", "diversity",
            "multimodality", "motion_energy", "asymmetry", "spread", "spread_ratio", "novelty", "novelty_ratio")
    for split in ("test", "val"):
        for row in ("retrieval", "gan", "baseline", "real", "random"):  # retrieval: the shipped model on this data
            d = r["splits"][split][row]
            assert all(np.isfinite(d[k]) for k in keys), (split, row, d)
            assert 0 <= d["r_precision_top1"] <= d["r_precision_top2"] <= d["r_precision_top3"] <= 1
    assert r["gan"] == r["splits"]["test"]["gan"]
    for split in ("test", "val"):  # FID at seeds 0 and 1: the first is the row's own, the mean of both
        for row in ("retrieval", "gan", "nearest", "real", "random"):
            d = r["splits"][split][row]
            assert len(d["fid_seeds"]) == 2 and d["fid_seeds"][0] == d["fid"], (split, row, d["fid_seeds"])
            assert d["fid_seed_mean"] == pytest.approx(np.mean(d["fid_seeds"]))
        assert r["splits"][split]["gan"]["fid_seeds"][1] != r["splits"][split]["gan"]["fid_seeds"][0]  # other draws
    assert r["settings"]["fid_seeds"] == [0, 1] and "| FID at evaluator seed | 0 | 1 | mean |" in res.stdout
    assert r["real"]["motion_energy_ratio"] == 1.0
    assert r["baseline"]["multimodality"] < 1e-6  # the baseline ignores z: one motion per caption
    assert r["baseline"]["spread"] < 1e-6 and r["gan"]["spread"] > 1e-3
    assert r["random"]["novelty"] < 1e-6 and r["real"]["novelty"] > 0  # random rows are training clips
    assert r["retrieval"]["novelty"] > 0 and r["retrieval"]["spread"] > 0
    assert r["gan"]["multimodality"] > 1e-3
    assert "| gan |" in (out / "metrics.md").read_text() and "| gan |" in res.stdout
    assert (out / "metrics_test.png").stat().st_size > 5000 and (out / "metrics_val.png").stat().st_size > 5000
    assert "gan" in json.loads((out / "quality.json").read_text())


def test_evaluate_cli_clear_errors(eval_fixture, tmp_path):
    root, data, env = eval_fixture
    res = subprocess.run([sys.executable, "-m", "t2a_model.evaluate", "--data", str(data), "--out", str(tmp_path),
                          "--matcher", str(tmp_path / "none")], capture_output=True, text=True, env=env)
    assert res.returncode == 2 and "t2a_model.matching" in res.stderr and "Traceback" not in res.stderr
    res = subprocess.run([sys.executable, "-m", "t2a_model.evaluate", "--data", str(tmp_path / "nodata"),
                          "--out", str(tmp_path)], capture_output=True, text=True, env=env)
    assert res.returncode == 2 and "does not exist" in res.stderr


# -- the shipped matcher on the authors' data ------------------------------------------------------
def test_shipped_matcher_ranks_real_pairs_above_chance(real_data):
    from t2a_model.data import load_dataset
    from t2a_model.evaluate import evaluate_split

    path = REPO / "models" / "t2a_matcher"
    if not (path / "matcher.safetensors").is_file():
        pytest.skip("models/t2a_matcher is not trained yet (python -m t2a_model.matching)")
    torch.set_num_threads(1)
    r = evaluate_split(load_dataset(real_data), "test", Matcher.load(path), {}, samples=4, fid_repeats=3)
    assert r["real"]["r_precision_top3"] > 2 * 3 / 32, r["real"]
    assert r["random"]["r_precision_top3"] < r["real"]["r_precision_top3"]
    assert r["random"]["r_precision_top3"] == pytest.approx(3 / 32, abs=0.05)
    assert r["real"]["fid"] < r["random"]["fid"]


def test_evaluate_models_keeps_the_raw_action_figures(eval_fixture):
    from t2a_model import Text2Action
    from t2a_model.data import load_dataset
    from t2a_model import metrics
    from t2a_model.evaluate import generate_all, quality

    root, data, env = eval_fixture
    ds = load_dataset(data, cache_dir=env["T2A_CACHE"])
    clips = ds.split("test")
    sentences = sorted({s for c in clips for s in c.captions})
    models = {"gan": Text2Action.load(root / "models" / "t2a_gan"), "baseline": Text2Action.load(root / "models" / "t2a_baseline")}
    r = quality(clips, {k: generate_all(m, sentences, 3, 0) for k, m in models.items()},
                metrics.within_group_distance(ds.clips))
    for k in ("real", "gan", "baseline"):
        assert {"diversity", "motion_energy", "asymmetry"} <= set(r[k])
    assert r["baseline"]["diversity"] < 1e-4 < r["gan"]["diversity"]  # the baseline ignores z
    assert r["gan"]["motion_energy_ratio"] == pytest.approx(r["gan"]["motion_energy"] / r["real"]["motion_energy"])


def test_r_precision_group_bootstrap_std():
    rng, texts, groups, true = _one_hot_setup(N=2000)
    d = draw_distractors(true, groups, rng)
    r = r_precision(texts[true], texts, true, d, item_groups=true % 8)
    assert r["r_precision_top1_std"] == 0.0  # every group is perfect: no spread
    motion = texts[true].copy()
    motion[true % 8 >= 4] = texts[(true[true % 8 >= 4] + 1) % 64]  # half of the groups always wrong
    r = r_precision(motion, texts, true, d, item_groups=true % 8)
    assert r["r_precision_top1"] == pytest.approx(0.5, abs=0.05)
    assert 0.08 < r["r_precision_top1_std"] < 0.3  # ~ sqrt(0.25 / 8) for 8 groups
