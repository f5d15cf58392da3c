"""Where the GAN's FID gap to the nearest-caption lookup comes from: posture or motion.

    python bench/probe_gan_fid.py [--data DIR] [--samples 10]

Scores, with the evaluation's matcher and metrics (:func:`t2a_model.evaluate.evaluate_split`),
the shipped GAN, the lookup, and transplants between them, on val and test:

* ``gan motion on random posture``: each GAN sample minus its own mean posture, plus the
  mean posture of a random training clip;
* ``gan + half a random offset``: each GAN sample shifted by half of a random training clip's
  mean posture minus the global mean posture;
* ``gan motion on lookup posture``: each GAN sample minus its mean posture, plus the mean
  posture of the lookup's clip for the same sentence and sample;
* ``lookup motion on gan posture``: the other way round.

Then the GAN on the training split itself: FID of one sample of one caption of each of 600
training clips against the clips, beside one half of those clips against the other.
Prints FID (mean over the evaluation's halvings) and R-precision top-3 per row.
"""

from __future__ import annotations

import argparse
import os

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.environ.get("T2A_DATA"))
    ap.add_argument("--samples", type=int, default=10)
    args = ap.parse_args(argv)

    import torch

    from t2a_model.data import load_dataset
    from t2a_model.evaluate import evaluate_split
    from t2a_model.matching import Matcher
    from t2a_model.metrics import frechet_distance
    from t2a_model.pose import normalize_pose
    from t2a_model.sample import Text2Action, models_dir

    torch.set_num_threads(2)
    ds = load_dataset(args.data)
    matcher = Matcher.load(models_dir() / "t2a_matcher")
    gan, near = Text2Action.load(), Text2Action.load("nearest")
    train = np.stack([c.action for c in ds.split("train")])
    mu, postures = train.mean((0, 1)), train.mean(1)  # global mean pose; each clip's mean posture

    class Transplant:
        def __init__(self, mode: str):
            self.mode = mode

        def generate(self, sentences, n=1, seed=None):
            a = gan.generate(sentences, n, seed)
            own = a.mean(-2, keepdims=True)
            rng = np.random.default_rng(seed)
            if self.mode == "gan motion on random posture":
                a = a - own + postures[rng.integers(len(postures), size=a.shape[:2])][:, :, None]
            elif self.mode == "gan + half a random offset":
                a = a + 0.5 * (postures[rng.integers(len(postures), size=a.shape[:2])][:, :, None] - mu)
            elif self.mode == "gan motion on lookup posture":
                a = a - own + near.generate(sentences, n, seed).mean(-2, keepdims=True)
            elif self.mode == "lookup motion on gan posture":
                b = near.generate(sentences, n, seed)
                a = b - b.mean(-2, keepdims=True) + own
            return normalize_pose(a).astype(np.float32)

    rows = {"gan": gan, "nearest": near}
    rows.update({m: Transplant(m) for m in ("gan motion on random posture", "gan + half a random offset",
                                            "gan motion on lookup posture", "lookup motion on gan posture")})
    print(f"{'row':32s} {'val FID':>8s} {'top-3':>6s} {'test FID':>9s} {'top-3':>6s}")
    res = {sp: evaluate_split(ds, sp, matcher, rows, samples=args.samples, seed=0, fid_repeats=10) for sp in ("val", "test")}
    for name in ["random", *rows]:
        v, t = res["val"][name], res["test"][name]
        print(f"{name:32s} {v['fid']:8.3f} {v['r_precision_top3']:6.3f} {t['fid']:9.3f} {t['r_precision_top3']:6.3f}")

    rng = np.random.default_rng(0)
    clips = [ds.split("train")[i] for i in rng.permutation(len(ds.split("train")))[:600]]
    real = np.stack([c.action for c in clips])
    caps = [c.captions[rng.integers(len(c.captions))] for c in clips]
    gen = np.concatenate([gan.generate(caps[i:i + 32], 1, seed=i)[:, 0] for i in range(0, len(caps), 32)])
    fr, fg = matcher.motion_features(real), matcher.motion_features(gen)
    idx = rng.permutation(len(real))
    a, b = idx[::2], idx[1::2]
    print(f"training split, 600 clips: real half A vs half B FID {frechet_distance(fr[a], fr[b]):.3f}; "
          f"GAN (captions of A) vs half B {frechet_distance(fg[a], fr[b]):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
