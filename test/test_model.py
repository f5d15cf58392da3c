"""The Text2Action networks, training and sampling: shapes, masking, a tiny real training
run on fixture data, checkpoint round trip, determinism and bad input."""

import json
import logging
import subprocess
import sys

import numpy as np
import pytest
import torch

from t2a_model.model import (Attention, Autoencoder, Discriminator, Generator, T2AConfig, TextEncoder,
                             autoencoder_loss)
from test_data import write_clip

TINY = T2AConfig(n=32, n_x_proj=32, n_e_proj=16, n_e=16)


def test_shapes():
    torch.manual_seed(0)
    E, G, D = TextEncoder(TINY), Generator(TINY), Discriminator(TINY)
    e = torch.randn(3, 7, TINY.n_e)
    mask = torch.ones(3, 7, dtype=torch.bool)
    h = E(e)
    assert h.shape == (3, 7, TINY.n)
    x = G(h, mask, torch.randn(3, TINY.T_o, TINY.n_z))
    assert x.shape == (3, 32, 24)
    assert D(x, h, mask).shape == (3,)
    ae = Autoencoder(TINY)
    xh, eh = ae(e, mask)
    assert xh.shape == (3, 32, 24) and eh.shape == e.shape


def test_attention_masks_padding():
    torch.manual_seed(0)
    att = Attention(8, 8, 8)
    h = torch.randn(2, 5, 8)
    mask = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.bool)
    c, alpha = att(torch.randn(2, 8), h, att.keys(h), mask)
    assert torch.all(alpha[0, 3:] == 0)
    torch.testing.assert_close(alpha.sum(-1), torch.ones(2))
    # padding content cannot leak into the generated action
    E, G = TextEncoder(TINY), Generator(TINY)
    e = torch.randn(1, 4, TINY.n_e)
    padded = torch.cat([e, 100 * torch.randn(1, 3, TINY.n_e)], dim=1)
    m4, m7 = torch.ones(1, 4, dtype=torch.bool), torch.tensor([[1, 1, 1, 1, 0, 0, 0]], dtype=torch.bool)
    torch.testing.assert_close(G(E(e), m4), G(E(padded), m7))


def test_autoencoder_loss_ignores_padded_words():
    e = torch.randn(2, 4, 3)
    eh = e.clone()
    eh[:, 3] += 10.0
    mask = torch.tensor([[1, 1, 1, 0], [1, 1, 1, 0]], dtype=torch.bool)
    x = torch.randn(2, 32, 24)
    L, lx, le = autoencoder_loss(x, x, e, eh, mask)
    assert float(L) == 0.0
    L, lx, le = autoencoder_loss(x, x + 1.0, e, e, mask)
    assert abs(float(lx) - 24.0) < 1e-4 and abs(float(L) - 24.0) < 1e-4


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A real two-stage run of the training script on fixture data with a tiny network."""
    root = tmp_path_factory.mktemp("t2a_fixture")
    rng = np.random.default_rng(0)
    data = root / "data"
    words = ["wave", "drink", "dance", "clap", "point", "lift"]
    n = 1
    t = np.linspace(0, 2 * np.pi, 32)
    for g, w in enumerate(words):
        for k in range(6):
            pose = np.tile(rng.normal(size=(24, 1)) * 0.1, (1, 32))
            pose[6:9] += np.sin(t * (g + 1)) * 0.5  # a distinct motion per verb
            write_clip(data, n, [f"a man is going to {w} now", f"someone will {w}"], rng, pose=pose)
            n += 1
    run = root / "run"
    cmd = [sys.executable, "-m", "t2a_model.train", "--data", str(data), "--run-dir", str(run), "--tiny",
           "--schedule", "cpu", "--epochs1", "12", "--epochs2", "2", "--checkpoint-every", "4",
           "--batch", "8", "--lr1", "3e-3", "--export", str(root / "models")]
    res = subprocess.run(cmd, capture_output=True, text=True, env={**__import__("os").environ, "T2A_CACHE": str(root / "cache")})
    assert res.returncode == 0, res.stderr[-3000:]
    return root, run, res


def test_tiny_training_stage1_loss_falls(tiny_run):
    root, run, _ = tiny_run
    import csv

    rows = list(csv.DictReader(open(run / "losses.csv")))
    s1 = [float(r["loss"]) for r in rows if r["stage"] == "1"]
    assert len(s1) == 12
    assert s1[-1] < 0.7 * s1[0], s1
    s2 = [r for r in rows if r["stage"] == "2"]
    assert len(s2) == 2 and all(float(r["d_loss"]) > 0 for r in s2)
    assert (run / "losses.png").stat().st_size > 1000
    for f in ("stage1.pt", "stage1_best.pt", "stage2.pt", "stage2_best.pt"):
        assert (run / f).is_file()


def test_resume_continues_from_checkpoint(tiny_run, tmp_path, monkeypatch, caplog):
    root, run, _ = tiny_run
    import shutil

    from t2a_model import train

    run2 = tmp_path / "run"
    shutil.copytree(run, run2)
    monkeypatch.setenv("T2A_CACHE", str(root / "cache"))
    with caplog.at_level(logging.INFO, logger="t2a_model.train"):  # the script in this process
        assert train.main(["--data", str(root / "data"), "--run-dir", str(run2), "--tiny", "--schedule", "cpu",
                           "--epochs1", "14", "--epochs2", "3", "--checkpoint-every", "1", "--batch", "8", "--resume"]) == 0
    assert "stage 1: resumed at epoch 12" in caplog.text and "stage 2: resumed at epoch 2" in caplog.text
    import csv

    rows = list(csv.DictReader(open(run2 / "losses.csv")))
    assert [int(r["epoch"]) for r in rows if r["stage"] == "1"] == list(range(1, 15))


def test_stage2_loss_terms():
    """Best-of-K pulls only the sample closest to the real action; the edit band is zero inside its band and
    grows with the distance outside it; G's matching loss is D's on the K samples of each sentence."""
    from t2a_model import losses

    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.normal(size=(3, 32, 24)).astype(np.float32))
    fk = torch.stack([x + 1.0, x + 0.1, x - 2.0], 1)  # (B, K = 3, T, 24): the second sample is the closest
    fk.requires_grad_(True)
    rec = losses.best_of_k(fk, x)
    assert abs(rec.item() - 24 * 0.01) < 1e-4
    rec.backward()
    assert fk.grad[:, 1].abs().sum() > 0 and fk.grad[:, [0, 2]].abs().sum() == 0
    edit = x + 0.1  # RMS edit 0.1
    assert losses.edit_band(edit, x, 0.05, 0.2).item() == 0.0
    assert abs(losses.edit_band(edit, x, 0.15).item() - 0.05) < 1e-5  # too close to the clip
    assert abs(losses.edit_band(edit, x, 0.0, 0.03).item() - 0.07) < 1e-5  # too far from it
    torch.manual_seed(0)
    D = Discriminator(TINY)
    h, mask = torch.randn(3, 5, TINY.n), torch.ones(3, 5, dtype=torch.bool)
    groups = torch.tensor([0, 1, 2])
    amp = lambda: torch.autocast("cpu", enabled=False)  # noqa: E731  (fp32)
    d = losses.d_matching(D, x, h, mask, groups, amp)
    g = losses.g_matching(D, x.repeat_interleave(2, 0), h, mask, groups, amp)  # two copies of each action
    assert torch.isfinite(d) and abs(d.item() - g.item()) < 1e-5


def test_removed_stage2_options_are_refused():
    """--cls, --rec-mode, --ema, --fm, --lr-e and --spread (off in every schedule) were removed after 0705fbd."""
    from t2a_model import train

    for flag in ("--cls", "--rec-mode", "--ema", "--fm", "--lr-e", "--spread"):
        with pytest.raises(SystemExit) as exc:
            train.parse_args(["--schedule", "cpu", flag, "1"])
        assert exc.value.code == 2
    assert not {"cls", "rec_mode", "ema", "fm", "lr_e", "spread"} & {k for s in train.SCHEDULES.values() for k in s}


def test_a_stage2_checkpoint_of_a_removed_option_resumes_and_exports(tiny_run, tmp_path, monkeypatch, caplog):
    """A run from before the removal (its stage2.pt holding G's running average and a stage-2 E) resumes without
    them and says so; its export carries the stage-2 E that its best checkpoint holds."""
    import shutil

    from safetensors.torch import load_file

    from t2a_model import train

    root, run, _ = tiny_run
    run2 = tmp_path / "run"
    shutil.copytree(run, run2)
    s2, best = torch.load(run2 / "stage2.pt", weights_only=True), torch.load(run2 / "stage2_best.pt", weights_only=True)
    E = {k[2:]: v + 0.5 for k, v in torch.load(run2 / "stage1_best.pt", weights_only=True)["model"].items()
         if k.startswith("E.")}
    torch.save({**s2, "G_ema": s2["G"], "E": E}, run2 / "stage2.pt")
    torch.save({**best, "E": E}, run2 / "stage2_best.pt")
    monkeypatch.setenv("T2A_CACHE", str(root / "cache"))
    with caplog.at_level(logging.INFO, logger="t2a_model.train"):
        assert train.main(["--data", str(root / "data"), "--run-dir", str(run2), "--tiny", "--schedule", "cpu",
                           "--epochs2", "2", "--batch", "8", "--stage", "2", "--resume",
                           "--matcher", "none", "--export", str(tmp_path / "models")]) == 0
    assert "stage 2: resumed at epoch 2" in caplog.text and "--ema and --lr-e were removed" in caplog.text
    exported = load_file(str(tmp_path / "models" / "t2a_gan" / "model.safetensors"))
    assert all(torch.allclose(exported[f"E.{k}"].float(), v.float(), atol=1e-2) for k, v in E.items())


def test_retrieval_schedule_trains_exports_and_samples_from_its_exemplars(tiny_run, tmp_path, monkeypatch):
    """--schedule retrieval from stage 1 of the tiny run: stage 2 starts G as the lookup (its edit layers zero),
    trains with the novelty band, exports t2a_retrieval; the exported model reads its exemplars from the data and
    returns edited clips, none of them a training clip."""
    import shutil

    from t2a_model import Text2Action, metrics
    from t2a_model.data import load_dataset

    root, run, _ = tiny_run
    run2 = tmp_path / "run"
    shutil.copytree(run, run2)
    for f in ("stage2.pt", "stage2_best.pt"):
        (run2 / f).unlink()
    from t2a_model import train

    monkeypatch.setenv("T2A_CACHE", str(root / "cache"))
    assert train.main(["--data", str(root / "data"), "--run-dir", str(run2), "--tiny", "--schedule", "retrieval",
                       "--epochs2", "2", "--checkpoint-every", "1", "--batch", "8", "--stage", "2", "--resume",
                       "--export", str(tmp_path / "models")]) == 0
    info = json.loads((run2 / "train_info_stage2.json").read_text())
    assert info["k_exemplars"] == 3 and info["novelty_max"] == 0.13
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == ["t2a_retrieval"]
    model = Text2Action.load(tmp_path / "models" / "t2a_retrieval", data=root / "data")
    assert model.kind == "retrieval" and model.bank is not None and model.cfg.compose
    words = (tmp_path / "models" / "t2a_retrieval" / "vocabulary.txt").read_text().split()
    assert words == sorted(set(words)) and "man" in words and model.vocabulary == set(words)
    acts = model.generate("a man is going to dance now", num_samples=4, seed=0)
    assert acts.shape == (4, 32, 24) and np.all(np.isfinite(acts))
    train = np.stack([c.action for c in load_dataset(root / "data").split("train")])
    assert metrics.novelty(acts, train).min() > 1e-3, "a sample is a training clip unchanged"


def test_exported_model_round_trip_and_determinism(tiny_run):
    from t2a_model import Text2Action

    root, _, _ = tiny_run
    gan = Text2Action.load(root / "models" / "t2a_gan")
    a = gan.generate("a man is going to wave now", num_samples=3, seed=7)
    b = gan.generate("a man is going to wave now", num_samples=3, seed=7)
    assert a.shape == (3, 32, 24) and a.dtype == np.float32
    # same seed, same z: equal up to the last bits of multi-threaded BLAS sums
    np.testing.assert_allclose(a, b, atol=1e-5)
    assert not np.allclose(a[0], a[1], atol=1e-3), "different z gave identical samples"
    bones = a.reshape(3, 32, 8, 3)[..., 1:, :]
    np.testing.assert_allclose(np.linalg.norm(bones, axis=-1), 1.0, atol=1e-5)
    many = gan.generate(["someone will clap", "someone will dance"], num_samples=2, seed=1)
    assert many.shape == (2, 2, 32, 24)
    base = Text2Action.load(root / "models" / "t2a_baseline")
    assert base.kind == "baseline"
    s = base.generate("someone will clap", num_samples=2, seed=3)
    np.testing.assert_allclose(s[0], s[1], atol=1e-5)  # the likelihood baseline ignores z
    meta = json.loads((root / "models" / "t2a_gan" / "config.json").read_text())
    assert meta["kind"] == "gan" and "provenance" in meta


def test_unknown_words_are_reported_and_left_out(tiny_run):
    from t2a_model import Text2Action

    root, _, _ = tiny_run
    gan = Text2Action.load(root / "models" / "t2a_gan")
    res = gan.generate_with_info("someone will qzxwv clap zzkvtq", num_samples=1, seed=0)
    assert res.tokens[0] == ["someone", "will", "qzxwv", "clap", "zzkvtq"]
    assert res.oov[0] == ["qzxwv", "zzkvtq"]
    assert res.actions.shape == (1, 32, 24) and np.all(np.isfinite(res.actions))
    # the unknown words are left out: the same action as the sentence without them
    np.testing.assert_allclose(res.actions, gan.generate("someone will clap", 1, seed=0), atol=1e-6)
    # words the training captions never used still have pretrained vectors (GloVe)
    res = gan.generate_with_info("a robot juggles flaming torches", num_samples=1, seed=0)
    assert res.oov[0] == []


def test_pretrained_vectors_share_meaning_across_words(tiny_run):
    from t2a_model import Text2Action

    root, _, _ = tiny_run
    emb = Text2Action.load(root / "models" / "t2a_gan").embedding
    cos = lambda a, b: float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))  # noqa: E731
    v = {w: emb.word_vector(w) for w in ("coffee", "tea", "drinks", "drinking", "violin")}
    assert cos(v["coffee"], v["tea"]) > cos(v["coffee"], v["violin"]) + 0.2
    assert cos(v["drinks"], v["drinking"]) > 0.3
    assert emb.word_vector("qzxwv") is None


@pytest.mark.parametrize("sentence, message", [
    ("", "empty"), ("   \t ", "empty"), ("x" * 1001, "limit"), ("?!,. ...", "no English word"),
    ("qzxwv zzkvtq", "no known word: 'qzxwv', 'zzkvtq' are in no vocabulary"), ("\u4f60\u597d\u4e16\u754c", "no English word"),
    ("a man\x00 waves", "control characters"), (" ".join(["wave"] * 41), "words"), (None, "string"),
])
def test_bad_sentences_raise_clear_errors(tiny_run, sentence, message):
    from t2a_model import Text2Action

    root, _, _ = tiny_run
    gan = Text2Action.load(root / "models" / "t2a_gan")
    with pytest.raises(ValueError, match=message):
        gan.generate(sentence)


def test_bad_num_samples_and_missing_model(tiny_run, tmp_path):
    from t2a_model import Text2Action
    from t2a_model.checkpoint import ModelFileError

    root, _, _ = tiny_run
    gan = Text2Action.load(root / "models" / "t2a_gan")
    with pytest.raises(ValueError, match="num_samples"):
        gan.generate("someone will clap", num_samples=0)
    with pytest.raises(ModelFileError, match="does not exist"):
        Text2Action.load(tmp_path / "nothing")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text((root / "models" / "t2a_gan" / "config.json").read_text())
    (bad / "model.safetensors").write_bytes(b"garbage" * 10)
    with pytest.raises(ModelFileError, match="safetensors"):
        Text2Action.load(bad)


def test_generate_cli(tiny_run, tmp_path):
    root, _, _ = tiny_run
    out = tmp_path / "poses.npy"
    env = {**__import__("os").environ, "T2A_MODELS": str(root / "models")}
    res = subprocess.run([sys.executable, "-m", "t2a_model.generate", "someone will dance", "--samples", "3",
                          "--seed", "1", "--out", str(out)], capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr
    assert np.load(out).shape == (3, 32, 24)
    res = subprocess.run([sys.executable, "-m", "t2a_model.generate", "   "], capture_output=True, text=True, env=env)
    assert res.returncode == 2 and "empty" in res.stderr and "Traceback" not in res.stderr


def test_fast_numpy_decoder_matches_the_torch_generator():
    from t2a_model.fastgen import FastEncoder, FastGenerator
    from t2a_model.model import sample_z

    torch.manual_seed(3)
    cfg = T2AConfig(n=32, n_x_proj=24, n_e_proj=16, n_e=16, z_rho=0.5)
    E, G = TextEncoder(cfg), Generator(cfg)
    G.x0.copy_(torch.randn(24))
    e = torch.randn(3, 6, cfg.n_e)
    mask = torch.tensor([[1] * 6, [1] * 4 + [0] * 2, [1] * 2 + [0] * 4], dtype=torch.bool)
    fast = FastGenerator(G)
    with torch.no_grad():
        h = E(e)
        np.testing.assert_allclose(FastEncoder(E)(e.numpy()), h.numpy(), atol=1e-6, rtol=1e-5)
        # one sample per sentence; 16 samples of one sentence (states shared); 8 of each of two
        for S, reps in ((3, 1), (1, 16), (2, 8)):
            z = sample_z(S * reps, cfg, torch.Generator().manual_seed(reps))
            hs, ms = h[-S:], mask[-S:]
            for zz in (z, None):
                ref = G(hs.repeat_interleave(reps, 0), ms.repeat_interleave(reps, 0), zz).numpy()
                out = fast(hs.numpy(), ms.numpy(), None if zz is None else zz.numpy(), reps=reps)
                assert out.shape == ref.shape == (S * reps, cfg.T_o, cfg.n_x)
                np.testing.assert_allclose(out, ref, atol=1e-5, rtol=1e-5)
                if zz is not None:  # distinct z (and sentences): distinct actions
                    assert not np.allclose(out[0], out[-1], atol=1e-3)


@pytest.mark.parametrize("compose,extra", [(False, {}), (True, {}),
                                           (True, dict(blend_gain=0.5, warp_speed=1.4, warp_offset=6.0))],
                         ids=["first exemplar", "composed", "composed, energy-keeping blend, wider warp"])
def test_fast_numpy_decoder_matches_the_retrieval_augmented_generator(compose, extra):
    """The NumPy twin of a retrieval-augmented G (exemplars per sample) equals the torch module; with its
    edit layers zero (as training starts) G returns its first exemplar unchanged, or for a composing G the
    plan's starting blend of its exemplars, not re-timed."""
    from t2a_model.fastgen import FastGenerator
    from t2a_model.model import ExemplarPlan, sample_z

    torch.manual_seed(4)
    cfg = T2AConfig(n=32, n_x_proj=24, n_e_proj=16, n_e=16, z_rho=0.9, k_exemplars=3, compose=compose, **extra)
    E, G = TextEncoder(cfg), Generator(cfg)
    e = torch.randn(2, 5, cfg.n_e)
    mask = torch.tensor([[1] * 5, [1] * 3 + [0] * 2], dtype=torch.bool)
    with torch.no_grad():
        h = E(e)
        ex = torch.randn(2 * 4, 3, cfg.T_o, cfg.n_x)
        z = sample_z(8, cfg, torch.Generator().manual_seed(1))
        G.make_residual()
        start = ex[:, 0]
        if compose:
            w = torch.softmax(torch.tensor([ExemplarPlan.FIRST_LOGIT, 0.0, 0.0]), 0)
            start = (w[None, :, None, None] * ex).sum(1)
            if cfg.blend_gain:
                mean = start.mean(1, keepdim=True)
                start = mean + (start - mean) * (w * w).sum().pow(-cfg.blend_gain)
        torch.testing.assert_close(G(h.repeat_interleave(4, 0), mask.repeat_interleave(4, 0), z, ex), start)
        for p in (G.W_x.weight, G.W_x.bias, G.W_r.weight, *(G.plan.parameters() if compose else ())):
            p.copy_(torch.randn_like(p) * 0.3)
        ref = G(h.repeat_interleave(4, 0), mask.repeat_interleave(4, 0), z, ex).numpy()
        out = FastGenerator(G)(h.numpy(), mask.numpy(), z.numpy(), reps=4, exemplars=ex.numpy())
        np.testing.assert_allclose(out, ref, atol=3e-5, rtol=1e-5)
        assert not np.allclose(out, ex[:, 0].numpy(), atol=1e-2)  # the edit is not nothing
        with pytest.raises(ValueError, match="exemplars"):
            G(h, mask, z[:2])
        with pytest.raises(ValueError, match="exemplars"):
            FastGenerator(G)(h.numpy(), mask.numpy(), z[:2].numpy())


def test_energy_keeping_blend_keeps_the_motion_of_uncorrelated_clips():
    """A plain blend of motions that do not move together moves less than they do (its variance about the
    mean posture is sum_j w_j^2 of theirs); the gain 0.5 gives it back, and leaves the mean posture and a
    single clip alone."""
    from t2a_model.model import compose_exemplars

    g = torch.Generator().manual_seed(0)
    ex = torch.randn(64, 3, 200, 6, generator=g)  # uncorrelated "motions"
    w = torch.tensor([0.6, 0.3, 0.1]).expand(64, 3)
    tau = torch.arange(200, dtype=torch.float32).expand(64, 200)
    plain, kept = compose_exemplars(ex, w, tau), compose_exemplars(ex, w, tau, 0.5)
    var = lambda x: x.var(1).mean().item()  # noqa: E731
    assert var(plain) == pytest.approx(var(ex[:, 0]) * 0.46, rel=0.05)
    assert var(kept) == pytest.approx(var(ex[:, 0]), rel=0.05)
    torch.testing.assert_close(kept.mean(1), plain.mean(1))
    one = torch.tensor([1.0, 0.0, 0.0]).expand(64, 3)
    torch.testing.assert_close(compose_exemplars(ex, one, tau, 0.5), ex[:, 0])


def test_composed_exemplars_blend_and_retime_real_clips():
    """compose_exemplars reads each exemplar at the warped times by linear interpolation and blends them: a
    warp by whole frames is a shift of the clip (held at its ends), the weights mix the clips, and the
    gradient reaches the warp and the weights (the plan learns from G's losses)."""
    from t2a_model.model import ExemplarPlan, compose_exemplars

    T = 8
    ex = torch.arange(2 * 3 * T * 2, dtype=torch.float32).reshape(2, 3, T, 2) ** 1.5
    one = torch.tensor([[1.0, 0, 0], [0, 0.25, 0.75]])
    same = compose_exemplars(ex, one, torch.arange(T, dtype=torch.float32).expand(2, T))
    torch.testing.assert_close(same[0], ex[0, 0])
    torch.testing.assert_close(same[1], 0.25 * ex[1, 1] + 0.75 * ex[1, 2])
    shift = (torch.arange(T, dtype=torch.float32) + 2).clamp(max=T - 1).expand(2, T)
    torch.testing.assert_close(compose_exemplars(ex, one, shift)[0], ex[0, 0, [2, 3, 4, 5, 6, 7, 7, 7]])
    half = torch.full((2, T), 2.5)
    torch.testing.assert_close(compose_exemplars(ex, one, half)[0], (0.5 * (ex[0, 0, 2] + ex[0, 0, 3])).expand(T, 2))
    tau = half.clone().requires_grad_(True)
    w = one.clone().requires_grad_(True)
    compose_exemplars(ex, w, tau).sum().backward()
    assert tau.grad.abs().sum() > 0 and w.grad.abs().sum() > 0
    # the plan's warp stays within its bounds, whatever its input
    cfg = T2AConfig(n=8, n_z=4, k_exemplars=3, compose=True, T_o=T, n_x=2)
    plan = ExemplarPlan(cfg)
    with torch.no_grad():
        for p in plan.parameters():
            p.copy_(torch.randn_like(p) * 50)
        w, tau = plan(torch.randn(5, 3, 8), torch.ones(5, 3, dtype=torch.bool), torch.randn(5, 4),
                      torch.randn(5, 3, T, 2))
    assert torch.allclose(w.sum(1), torch.ones(5)) and tau.min() >= 0 and tau.max() <= T - 1
    steps = tau.diff(dim=1)
    assert steps.min() >= 0 and steps.max() <= cfg.warp_speed + 1e-5


def test_sample_z_is_the_ar1_recursion_bit_for_bit():
    """Seeds keep giving the same z: sample_z equals the plain torch recursion exactly."""
    from t2a_model.model import sample_z

    for rho in (0.0, 0.5, 0.9):
        cfg = T2AConfig(z_rho=rho)
        for batch, seed in ((1, 0), (16, 7)):
            eps = torch.randn(batch, cfg.T_o, cfg.n_z, generator=torch.Generator().manual_seed(seed))
            ref = eps.clone()
            for t in range(1, cfg.T_o):
                ref[:, t] = rho * ref[:, t - 1] + (1.0 - rho * rho) ** 0.5 * eps[:, t] if rho else eps[:, t]
            z = sample_z(batch, cfg, torch.Generator().manual_seed(seed))
            assert z.dtype == torch.float32 and torch.equal(z, ref)


def test_fast_and_torch_sampling_paths_agree(tiny_run, monkeypatch):
    """generate() through the NumPy path (the default on a CPU) equals the PyTorch modules, same seed."""
    from t2a_model import Text2Action, sample

    root, _, _ = tiny_run
    gan = Text2Action.load(root / "models" / "t2a_gan")
    for sentences, n in (("someone will clap", 16), ("a man is going to wave now", 1),
                         (["someone will dance", "a man is going to lift now"], 8)):
        fast = gan.generate(sentences, n, seed=5)
        monkeypatch.setattr(sample, "FAST_MAX_BATCH", 0)
        ref = gan.generate(sentences, n, seed=5)
        monkeypatch.undo()
        np.testing.assert_allclose(fast, ref, atol=1e-5)
