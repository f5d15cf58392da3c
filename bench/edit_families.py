"""Which edits of a retrieved real clip keep the lookup's realism? The measurement behind the composing G
(models/MODEL_CARD.md): exemplars edited by noise, offsets, blends, re-timings and mirroring, scored by the
evaluator on both splits. Usage: T2A_DATA=DIR python bench/edit_families.py"""
import sys, json, numpy as np
from scipy.ndimage import gaussian_filter1d
from t2a_model.data import load_dataset
from t2a_model.matching import Matcher
from t2a_model.sample import models_dir
from t2a_model.retrieval import ExemplarBank
from t2a_model.pose import normalize_pose
from t2a_model.evaluate import evaluate_split

ds = load_dataset(None)
bank = ExemplarBank(ds.split("train"))
matcher = Matcher.load(models_dir() / "t2a_matcher")

def mirror(a):
    a = a.reshape(*a.shape[:-1], 8, 3).copy()
    a[..., 1] *= -1
    a[..., [2, 3, 4, 5, 6, 7], :] = a[..., [5, 6, 7, 2, 3, 4], :]
    return a.reshape(*a.shape[:-2], 24)

def warp(a, rng):
    T = a.shape[0]
    s = rng.uniform(0.75, 1.33); off = rng.uniform(-0.25, 0.25) * T
    t = np.clip((np.arange(T) - T / 2) * s + T / 2 + off, 0, T - 1)
    i0 = np.floor(t).astype(int); i1 = np.minimum(i0 + 1, T - 1); f = (t - i0)[:, None]
    return a[i0] * (1 - f) + a[i1] * f

class Edited:
    def __init__(self, kind, eps):
        self.kind, self.eps = kind, eps
    def generate(self, sentences, K, seed=0):
        rng = np.random.default_rng(seed)
        out = []
        for s in sentences:
            ex = bank.exemplars(s, K, 2, rng)  # (K, 2, T, 24)
            a, b = ex[:, 0].copy(), ex[:, 1]
            k, e = self.kind, self.eps
            if k == "iid":
                a = a + rng.normal(0, e, a.shape)
            elif k == "smooth":
                n = gaussian_filter1d(rng.normal(0, 1, a.shape), 4, axis=1); n *= e / n.std()
                a = a + n
            elif k == "offset":
                a = a + rng.normal(0, e, (K, 1, 24))
            elif k == "blend":
                w = rng.uniform(0, e, (K, 1, 1)); a = (1 - w) * a + w * b
            elif k == "warp":
                a = np.stack([warp(x, rng) for x in a])
            elif k == "mirror":
                a = mirror(a)
            elif k == "warpblend":
                w = rng.uniform(0, e, (K, 1, 1)); a = np.stack([warp(x, rng) for x in (1 - w) * a + w * b])
            out.append(normalize_pose(a))
        return np.stack(out).astype(np.float32)

rows = [("id", 0)] + [(k, e) for k in ("iid", "smooth", "offset") for e in (0.05, 0.1)] + \
       [("blend", 0.5), ("blend", 1.0), ("warp", 0), ("mirror", 0), ("warpblend", 0.5)]
models = {f"{k}{e}": Edited(k, e) for k, e in rows}
for sp in ("val", "test"):
    r = evaluate_split(ds, sp, matcher, models, samples=10, seed=0, fid_repeats=10)
    print(sp, "real nov", round(r["real"]["novelty"], 3))
    for n in list(models) + ["random"]:
        x = r[n]
        print(f"{sp} {n:12s} fid {x['fid']:.3f} top3 {x['r_precision_top3']:.3f} nov {x['novelty_ratio']:.2f} "
              f"spread {x['spread_ratio']:.2f} min {x['spread_min_ratio']:.2f} energy {x['motion_energy_ratio']:.2f}", flush=True)
