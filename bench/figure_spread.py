"""Per-sentence spread of the figure sentences (docs/action_grid.png) for each model.

    python bench/figure_spread.py [--data DIR] [--samples 10] [--models gan retrieval nearest]

For each sentence: the mean pairwise raw-pose distance of ``--samples`` samples (t2a_model.metrics.sentence_spread),
as a fraction of real clips' within-group distance over the whole dataset (t2a_model.metrics.within_group_distance),
and each sample's novelty (RMS distance to its nearest training clip). The issue's target: no figure sentence
below 0.4 x; the dataset-wide figure is the yardstick because these sentences are in no split.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from t2a_model import metrics
from t2a_model.data import load_dataset

FIGURE = ["a woman drinks a coffee", "a man is waving his hand", "a man is throwing a ball",
          "a girl is dancing to the hip hop beat", "a chef is cooking in the kitchen", "a man is doing exercise"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data")
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--models", nargs="+", default=["gan", "retrieval", "nearest"])
    args = ap.parse_args()
    from t2a_model import Text2Action

    ds = load_dataset(args.data)
    real = metrics.within_group_distance(ds.clips)
    train = np.stack([c.action for c in ds.split("train")])
    print(f"real within-group distance (all clips): {real:.2f}; {args.samples} samples per sentence, seed {args.seed}")
    labels = [next(w for w in s.split()[2:] if w not in ("is", "a", "the"))[:8] for s in FIGURE]
    print(f"{'model':10s} " + " ".join(f"{w:>9s}" for w in labels) + "   min   novelty")
    for name in args.models:
        try:
            model = Text2Action.load(name, data=args.data)
        except Exception as exc:
            print(f"{name:10s} skipped ({exc})")
            continue
        acts = model.generate(FIGURE, args.samples, seed=args.seed)  # (6, K, 32, 24)
        ratio = metrics.sentence_spread(acts) / real
        nov = metrics.novelty(acts.reshape(-1, *acts.shape[2:]), train).mean()
        print(f"{Path(name).name[:10]:10s} " + " ".join(f"{r:9.2f}" for r in ratio) + f"  {ratio.min():.2f}   {nov:.3f}")


if __name__ == "__main__":
    main()
