"""The GAN against the likelihood baseline on held-out caption groups (Guo et al. 2022 metrics).

    python -m t2a_model.evaluate --data DIR --out OUT [--split test|val|both] [--samples 10]

Motion and text features come from the contrastive matcher of :mod:`t2a_model.matching`
(``models/t2a_matcher``, trained on the training split only). For each split, rows:

* ``gan``, ``baseline``: ``--samples`` samples (different z) of every distinct caption of the split;
* ``nearest``: as many training clips of the most similar training captions (:mod:`t2a_model.nearest`),
  the yardstick a generative model should beat;
* ``real``: the split's real clips (the ceiling);
* ``random``: for every caption, clips drawn at random from the **training** split (other
  caption groups, so unrelated to the caption) -- the floor.

Metrics (Guo et al. 2022, adapted to this dataset's caption groups):

* ``fid``: Frechet distance between motion features of a candidate set and real clips.
  To give every row the same sample size and caption mix, the real clips are halved (by clip,
  inside each caption group); the reference is half B, the candidates stand in for half A:
  A itself (real), one sample of a caption of each A clip (models), a random training clip
  (random). Mean (and ``fid_std``) over ``--fid-repeats`` random halvings. With few clips in a
  128-dim space FID is biased upward for every row alike; compare rows, not papers. One seed's FID
  moves by 0.01-0.04 with its draws (samples, halvings, captions), as much as rows differ: each row's
  ``fid_seeds`` are its FIDs at ``--fid-seeds`` seeds (``--seed``, ``--seed`` + 1, ...; every row
  sees the same draws at each) and ``fid_seed_mean`` their mean.
* ``r_precision_top1/2/3``: each motion ranked by feature distance against its caption and 31
  captions of the same split drawn from caption groups the caption does not occur in
  (chance: 1/32, 2/32, 3/32); real: every (clip, caption line) pair.
* ``matching_distance``: mean feature distance between a motion and its caption.
* ``diversity``: mean feature distance of 300 random pairs of the row's motions.
* ``multimodality``: mean pairwise feature distance among the samples of one caption
  (real: among the clips of one caption group), averaged over captions.
* ``motion_energy``, ``asymmetry`` (see :func:`asymmetry`), and their ratios to the real clips'.
* ``spread``: raw-pose (flattened 32 x 24) mean pairwise distance of one caption's samples, averaged
  over captions (``spread_min_ratio``: the lowest caption's); real: the within-group distance of the
  split's clips. ``spread_ratio`` = spread / real's.
* ``novelty``: raw RMS distance of each motion to its nearest training clip, averaged (0 for the
  lookup and the random clips, which are training clips); ``novelty_ratio`` = / the real held-out clips'.

Writes ``OUT/metrics.json`` (top-level rows: the first split evaluated, test by default;
all splits under ``splits``), ``OUT/metrics.md``, ``OUT/metrics_<split>.png`` and
``OUT/quality.json`` (raw-action sample diversity, motion energy, asymmetry).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from . import metrics
from .metrics import (asymmetry, diversity, draw_distractors, frechet_distance, multimodality, r_precision,
                      real_pairs, sentence_groups)
from .data import DatasetError, load_dataset
from .pose import NUM_FRAMES, POSE_DIM

log = logging.getLogger("t2a_model.evaluate")

ROWS = ("real", "retrieval", "gan", "baseline", "nearest", "random")
METRICS = ("fid", "r_precision_top1", "r_precision_top2", "r_precision_top3", "matching_distance",
           "diversity", "multimodality", "motion_energy", "asymmetry", "spread", "novelty")


# -- the evaluation of one split ------------------------------------------------------------
def generate_all(model, sentences: Sequence[str], samples: int, seed: int) -> np.ndarray:
    """(S, samples, 32, 24) actions; sentences in chunks of 32, chunk i with seed + i."""
    return np.concatenate([model.generate(list(sentences[i:i + 32]), samples, seed=seed + i)
                           for i in range(0, len(sentences), 32)])


def _halvings(clips, repeats: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random halvings of clip indices, alternating inside each caption group."""
    by_group: dict[int, list[int]] = {}
    for i, c in enumerate(clips):
        by_group.setdefault(c.group, []).append(i)
    out = []
    for _ in range(repeats):
        a, b = [], []
        for g in sorted(by_group):
            idx = rng.permutation(by_group[g])
            first, second = (a, b) if rng.random() < 0.5 else (b, a)  # odd groups: the extra clip goes either way
            first.extend(idx[0::2])
            second.extend(idx[1::2])
        out.append((np.array(a), np.array(b)))
    return out


def evaluate_split(ds, split: str, matcher, models: dict, samples: int = 10, seed: int = 0,
                   fid_repeats: int = 10, diversity_pairs: int = 300) -> dict:
    """All metrics of all rows on one split; ``models`` maps row name -> Text2Action."""
    if samples < 2:
        raise ValueError("samples must be at least 2 (multimodality needs two samples of a caption)")
    if fid_repeats < 1:
        raise ValueError(f"fid_repeats must be at least 1, got {fid_repeats}")
    clips, pool = ds.split(split), ds.split("train")
    if len(clips) < 4:
        raise ValueError(f"the {split} split has {len(clips)} clips; the evaluation needs at least 4")
    sentences, groups_of = sentence_groups(clips)
    S, K = len(sentences), samples
    sindex = {s: i for i, s in enumerate(sentences)}
    rng = np.random.default_rng(seed)
    tf = matcher.text_features(sentences)
    real = np.stack([c.action for c in clips])
    mf = matcher.motion_features(real)

    # shared draws: every row sees the same distractors, halvings and caption choices
    gen_true = np.repeat(np.arange(S), K)
    gen_distr = draw_distractors(gen_true, groups_of, rng)
    gen_groups = np.array([min(groups_of[s]) for s in gen_true])  # a caption in two groups counts for the first
    pair_clip, pair_sent = real_pairs(clips, sentences)
    pair_distr = draw_distractors(pair_sent, groups_of, rng)
    halves = _halvings(clips, fid_repeats, rng)
    caption_of = [np.array([sindex[clips[c].captions[rng.integers(len(clips[c].captions))]] for c in a])
                  for a, _ in halves]
    random_clip = rng.integers(len(pool), size=(S, K))
    e_real, a_real = metrics.motion_energy(real), asymmetry(real)
    pool_actions = np.stack([c.action for c in pool])
    try:
        spread_real = metrics.within_group_distance(clips)
    except ValueError:  # no caption group of the split has two clips
        spread_real = float("nan")
    novelty_real = float(metrics.novelty(real, pool_actions).mean())

    def claims(actions: np.ndarray) -> dict:
        e, a = metrics.motion_energy(actions), asymmetry(actions)
        nov = float(metrics.novelty(actions, pool_actions).mean())
        return {"motion_energy": e, "asymmetry": a, "motion_energy_ratio": e / e_real, "asymmetry_ratio": a / a_real,
                "novelty": nov, "novelty_ratio": nov / novelty_real}

    def spread(actions: np.ndarray) -> dict:  # actions (S, K, 32, 24)
        per = metrics.sentence_spread(actions)
        return {"spread": float(per.mean()), "spread_ratio": float(per.mean() / spread_real),
                "spread_min_ratio": float(per.min() / spread_real)}

    out = {"split": split, "clips": len(clips), "captions": S, "caption_groups": len({c.group for c in clips}),
           "samples_per_caption": K, "fid_half_size": int(len(halves[0][0]))}
    fids = [frechet_distance(mf[a], mf[b]) for a, b in halves]
    groups = {}
    for i, c in enumerate(clips):
        groups.setdefault(c.group, []).append(i)
    out["real"] = {"fid": float(np.mean(fids)), "fid_std": float(np.std(fids)),
                   **r_precision(mf[pair_clip], tf, pair_sent, pair_distr,
                                 item_groups=np.array([clips[c].group for c in pair_clip])),
                   "diversity": diversity(mf, diversity_pairs, seed),
                   "multimodality": multimodality([mf[g] for g in groups.values()]), **claims(real),
                   "spread": spread_real, "spread_ratio": 1.0, "spread_min_ratio": float("nan")}

    def sample_row(actions: np.ndarray) -> dict:  # actions (S, K, 32, 24)
        f = matcher.motion_features(actions.reshape(S * K, NUM_FRAMES, POSE_DIM)).reshape(S, K, -1)
        fids = [frechet_distance(f[cap, r % K], mf[b]) for r, ((_, b), cap) in enumerate(zip(halves, caption_of))]
        return {"fid": float(np.mean(fids)), "fid_std": float(np.std(fids)),
                **r_precision(f.reshape(S * K, -1), tf, gen_true, gen_distr, item_groups=gen_groups),
                "diversity": diversity(f.reshape(S * K, -1), diversity_pairs, seed),
                "multimodality": multimodality(list(f)), **claims(actions.reshape(S * K, NUM_FRAMES, POSE_DIM)),
                **spread(actions)}

    generated = {}
    for name, model in models.items():
        t0 = time.perf_counter()
        generated[name] = generate_all(model, sentences, K, seed)
        out[name] = sample_row(generated[name])
        log.info("%s/%s: %d x %d samples evaluated in %.1f s", split, name, S, K, time.perf_counter() - t0)
    out["random"] = sample_row(pool_actions[random_clip])
    out["_generated"] = generated  # for quality(); removed before writing
    return out


def quality(clips, generated: dict, real_group_distance: float) -> dict:
    """Raw-action figures (``quality.json``): sample diversity of flattened actions, motion energy and
    its ratio to the real clips', asymmetry; the diversity target is a fraction of
    ``real_group_distance``, the within-group distance of every real clip of the dataset."""
    real = np.stack([c.action for c in clips])
    e_real = metrics.motion_energy(real)
    out = {"real": {"diversity": metrics.within_group_distance(clips), "motion_energy": e_real,
                    "asymmetry": asymmetry(real)}}
    for name, acts in generated.items():
        e = metrics.motion_energy(acts.reshape(-1, *acts.shape[2:]))
        out[name] = {"diversity": metrics.sample_diversity(acts), "motion_energy": e,
                     "motion_energy_ratio": e / e_real, "asymmetry": asymmetry(acts.reshape(-1, *acts.shape[2:]))}
    out["targets"] = {"diversity_min": metrics.DIVERSITY_FRACTION * real_group_distance,
                      "motion_energy_ratio_range": [0.7, 1.3]}
    return out


# -- reporting ----------------------------------------------------------------------------------
def add_fid_seeds(r: dict, more: Sequence[dict]) -> None:
    """Each row of the split result ``r`` gets ``fid_seeds`` (its FID, then its FID in each result of
    ``more``, the same split at other seeds) and ``fid_seed_mean``."""
    for k in ROWS:
        if k in r:
            fids = [r[k]["fid"], *(m[k]["fid"] for m in more)]
            r[k]["fid_seeds"], r[k]["fid_seed_mean"] = fids, float(np.mean(fids))


def fid_seed_table(r: dict, seeds: Sequence[int]) -> str:
    rows = ["| FID at evaluator seed | " + " | ".join(str(s) for s in seeds) + " | mean |",
            "| --- |" + " ---: |" * (len(seeds) + 1)]
    for k in ROWS:
        if k in r and "fid_seeds" in r[k]:
            rows.append(f"| {k} | " + " | ".join(f"{f:.3f}" for f in r[k]["fid_seeds"]) + f" | {r[k]['fid_seed_mean']:.3f} |")
    return "\n".join(rows)


def markdown_table(r: dict) -> str:
    head = ("| | FID ↓ | R-prec. top-1 ↑ | top-2 ↑ | top-3 ↑ | matching dist. ↓ | diversity → | "
            "multimodality | motion energy (× real) | asymmetry (× real) | spread (× real) | novelty (× real) |")
    rows = [head, "| --- |" + " ---: |" * 11]
    for k in ROWS:
        if k not in r:
            continue
        d = r[k]
        rows.append(f"| {k} | {d['fid']:.3f} ± {d['fid_std']:.3f} | {d['r_precision_top1']:.3f} ± "
                    f"{d['r_precision_top1_std']:.3f} | {d['r_precision_top2']:.3f} | {d['r_precision_top3']:.3f} ± "
                    f"{d['r_precision_top3_std']:.3f} | {d['matching_distance']:.3f} | "
                    f"{d['diversity']:.3f} | {d['multimodality']:.3f} | {d['motion_energy']:.4f} "
                    f"({d['motion_energy_ratio']:.2f}) | {d['asymmetry']:.3f} ({d['asymmetry_ratio']:.2f}) | "
                    f"{d['spread']:.2f} ({d['spread_ratio']:.2f}) | {d['novelty']:.3f} ({d['novelty_ratio']:.2f}) |")
    return "\n".join(rows)


LEGEND = ("FID and matching distance: lower is better; R-precision: higher (chance 0.031 / 0.063 / 0.094); "
          "diversity: closer to real is better; multimodality: spread across z for one caption (0: z is ignored; "
          "real: spread across the clips of one caption group); motion energy and asymmetry: the value and, in "
          "brackets, its ratio to the real clips'. Features: models/t2a_matcher (128-dim, unit length). "
          "FID: mean ± std over random halvings of the real clips (same sample size for every row); "
          "R-precision ± std over bootstrap resamplings of the caption groups. "
          "Spread: mean pairwise raw-pose distance of one caption's samples (real: of one caption group's clips), "
          "averaged over captions; novelty: RMS raw-pose distance of a motion to its nearest training clip "
          "(0: a copy; real: the held-out clips').")


def plot_metrics(r: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [k for k in ROWS if k in r]
    colors = {"real": "#4c72b0", "retrieval": "#c44e52", "gan": "#dd8452", "baseline": "#55a868", "nearest": "#8172b3", "random": "#8c8c8c"}
    fig, axes = plt.subplots(3, 4, figsize=(14, 9))
    for ax, m in zip(axes.flat, METRICS):
        vals = [r[k][m] for k in names]
        err = [r[k]["fid_std"] for k in names] if m == "fid" else None
        ax.bar(names, vals, yerr=err, color=[colors[k] for k in names], capsize=3)
        if m.startswith("r_precision"):
            ax.axhline(int(m[-1]) / 32, color="k", ls=":", lw=1, label="chance")
            ax.legend(fontsize=7)
        ax.set_title(m.replace("_", " "), fontsize=10)
        ax.tick_params(axis="x", labelsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes.flat[-1].axis("off")
    axes.flat[-1].text(0, 0.5, f"{r['split']} split\n{r['caption_groups']} caption groups\n{r['clips']} clips\n"
                       f"{r['captions']} captions\n{r['samples_per_caption']} samples / caption", fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def _shown(path) -> str:
    """A path relative to the working directory when it lies below it (for files to commit)."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m t2a_model.evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", help="dataset folder (default: $T2A_DATA)")
    ap.add_argument("--out", default="out/eval")
    ap.add_argument("--split", default="both", choices=("test", "val", "both"))
    ap.add_argument("--samples", type=int, default=10, help="samples (z draws) per caption (default 10)")
    ap.add_argument("--gan", default="gan", help="'gan' (the shipped GAN) or a model folder")
    ap.add_argument("--baseline", default="baseline", help="'baseline' (the shipped baseline) or a model folder")
    ap.add_argument("--retrieval", default="retrieval", help="'retrieval' (the shipped retrieval-augmented GAN, "
                    "when models/t2a_retrieval exists), a model folder, or 'none'")
    ap.add_argument("--matcher", help="matcher folder (default: models/t2a_matcher)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fid-repeats", type=int, default=10)
    ap.add_argument("--fid-seeds", type=int, default=4,
                    help="seeds (--seed, --seed + 1, ...) that FID is also taken at, and averaged (default 4; 1: --seed only)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import torch

    from .checkpoint import ModelFileError
    from .matching import Matcher
    from .sample import Text2Action, models_dir

    torch.set_num_threads(args.threads)
    splits = ("test", "val") if args.split == "both" else (args.split,)
    if args.fid_seeds < 1:
        print(f"error: --fid-seeds must be at least 1, got {args.fid_seeds}", file=sys.stderr)
        return 2
    seeds = [args.seed + i for i in range(args.fid_seeds)]
    try:
        ds = load_dataset(args.data)
        matcher_path = Path(args.matcher) if args.matcher else models_dir() / "t2a_matcher"
        matcher = Matcher.load(matcher_path)
        from .nearest import NearestCaptions

        models = {"gan": Text2Action.load(args.gan), "baseline": Text2Action.load(args.baseline),
                  "nearest": NearestCaptions(ds.split("train"))}
        if args.retrieval != "none" and (args.retrieval != "retrieval" or (models_dir() / "t2a_retrieval").is_dir()):
            models = {"retrieval": Text2Action.load(args.retrieval, data=args.data), **models}
        results = {sp: evaluate_split(ds, sp, matcher, models, args.samples, args.seed, args.fid_repeats)
                   for sp in splits}
        for sp in splits:
            more = [evaluate_split(ds, sp, matcher, models, args.samples, s, args.fid_repeats) for s in seeds[1:]]
            add_fid_seeds(results[sp], more)
    except (DatasetError, ValueError, RuntimeError, ModelFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = []
    for sp, r in results.items():
        gen = r.pop("_generated")
        q = {"split": sp, "sentences": r["captions"], "clips": r["clips"], "samples_per_sentence": args.samples,
             **quality(ds.split(sp), gen, metrics.within_group_distance(ds.clips))}
        if sp == splits[0]:
            (out / "quality.json").write_text(json.dumps(q, indent=1))
        plot_metrics(r, out / f"metrics_{sp}.png")
        md.append(f"### {sp} split ({r['caption_groups']} caption groups, {r['clips']} clips, {r['captions']} captions, "
                  f"{args.samples} samples per caption)\n\n{markdown_table(r)}\n\n{fid_seed_table(r, seeds)}\n")
    md.append(LEGEND + "\n")
    first = results[splits[0]]
    doc = {**{k: first[k] for k in ROWS if k in first}, "split": splits[0], "splits": results,
           "settings": {"samples": args.samples, "seed": args.seed, "fid_repeats": args.fid_repeats, "fid_seeds": seeds,
                        "candidates": 32, "diversity_pairs": 300, "matcher": _shown(matcher_path),
                        "matcher_val": matcher.meta.get("val_saved_checkpoint"),
                        **{k: _shown(models[k].path) for k in ("retrieval", "gan", "baseline") if k in models},
                        "nearest": {"k": models["nearest"].k, "glove_weight": models["nearest"].glove_weight}}}
    (out / "metrics.json").write_text(json.dumps(doc, indent=1))
    text = "\n".join(md)
    (out / "metrics.md").write_text(text)
    print(text)
    print(f"wrote {out / 'metrics.json'}, {out / 'metrics.md'}, " + ", ".join(str(out / f"metrics_{s}.png") for s in splits))
    return 0


if __name__ == "__main__":
    sys.exit(main())
