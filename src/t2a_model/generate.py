"""Generate actions for a sentence from the command line.

    python -m t2a_model.generate "a woman drinks a coffee" --samples 3 --out poses.npy
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m t2a_model.generate", description=__doc__.split("\n\n")[0])
    ap.add_argument("sentence")
    ap.add_argument("--samples", type=int, default=1, help="samples under different z (default 1)")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--model", default=None, help="default: the retrieval-augmented GAN where $T2A_DATA holds the dataset, else the paper's GAN; 'retrieval' (needs $T2A_DATA), 'gan', 'baseline' or a model folder")
    ap.add_argument("--out", help="write the (samples, 32, 24) float32 array here (.npy)")
    args = ap.parse_args(argv)
    from .checkpoint import ModelFileError
    from .sample import Text2Action

    try:
        model = Text2Action.load(args.model)
        res = model.generate_with_info(args.sentence, args.samples, args.seed)
    except (ValueError, ModelFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if getattr(model, "fallback", None):
        print(f"warning: {model.fallback}", file=sys.stderr)
    if res.oov[0]:
        print(f"warning: words in no vocabulary, left out: {', '.join(res.oov[0])}", file=sys.stderr)
    if args.out:
        np.save(args.out, res.actions)
        print(f"wrote {args.out}: {res.actions.shape} float32 ({model.kind} model)")
    else:
        print(f"{model.kind} model: {res.actions.shape} actions for {args.sentence!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
