"""Paper-style figures of generated actions: skeleton poses every 0.5 s, one row per sample.

    python -m t2a_model.render "a girl is dancing to the hip hop beat" --samples 3 --out fig.png [--gif fig.gif]
    python -m t2a_model.render --sentences "s1" "s2" "s3" --seed 4 --out fixed_z.png
    python -m t2a_model.render --sentences "s1" "s2" --samples 3 --out grid.png

The first form draws ``--samples`` samples of one sentence (one row per z); the second one
fixed z (``--seed``) across several sentences (one row per sentence); the third ``--samples``
rows per sentence, sample k under the same z for every sentence. Frames 0, 5, ..., 30
(0.0 to 3.0 s at 10 fps). The skeleton is :func:`t2a_model.pose.pose_to_joints` in the data's
frame (x forward, y left, z up), seen by an orthographic camera from the front (``--azim 0``)
or a 3/4 view (default ``--azim 30``); the right arm is red, the left arm blue.
``--gif`` animates all 32 frames of every row side by side.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from .pose import BONES, POSE_DIM, pose_to_joints

FRAMES = tuple(range(0, 32, 5))  #: every 0.5 s at 10 fps
FPS = 10
RIGHT, LEFT, HEAD = "#c0392b", "#2e6fba", "#333333"
BONE_COLORS = (HEAD, RIGHT, RIGHT, RIGHT, LEFT, LEFT, LEFT)  # v1 .. v7


def project(joints: np.ndarray, azim_deg: float = 30.0, elev_deg: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic view of (..., 3) points from a camera at azimuth ``azim_deg`` (0: in front of
    the person, on +x; positive: toward the person's left, +y) and elevation ``elev_deg``.

    Returns screen coordinates (..., 2) (u to the viewer's right, v up) and depth (...,), larger
    is farther from the camera.
    """
    a, e = np.radians(azim_deg), np.radians(elev_deg)
    cam = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])  # unit vector toward the camera
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    up = np.cross(cam, right)
    p = np.asarray(joints, np.float64)
    return np.stack([p @ right, p @ up], axis=-1), -(p @ cam)


def _draw(ax, uv: np.ndarray, depth: np.ndarray, lw: float = 2.2) -> list:
    """One skeleton (8 joints) on a 2-D axis, far bones first; returns the artists."""
    arts = []
    order = sorted(range(len(BONES)), key=lambda k: -depth[list(BONES[k])].mean())
    for k in order:
        i, j = BONES[k]
        (line,) = ax.plot(uv[[i, j], 0], uv[[i, j], 1], color=BONE_COLORS[k], lw=lw, solid_capstyle="round")
        arts.append(line)
    arts.append(ax.scatter(uv[:, 0], uv[:, 1], s=8, color="k", zorder=3))
    arts.append(ax.scatter(uv[0, 0], uv[0, 1], s=90, facecolor="white", edgecolor=HEAD, lw=1.5, zorder=4))  # head
    return arts


def _limits(uv: np.ndarray, margin: float = 0.25) -> tuple[tuple[float, float], tuple[float, float]]:
    lo, hi = uv.reshape(-1, 2).min(0) - margin, uv.reshape(-1, 2).max(0) + margin
    c, half = (lo + hi) / 2, (hi - lo).max() / 2
    return (c[0] - half, c[0] + half), (c[1] - half, c[1] + half)


def _check_rows(rows) -> list[tuple[str, np.ndarray]]:
    out = []
    for label, act in rows:
        act = np.asarray(act)
        if act.ndim != 2 or act.shape[1] != POSE_DIM or len(act) < 1:
            raise ValueError(f"row {label!r}: an action must be (T, {POSE_DIM}), got {act.shape}")
        if not np.all(np.isfinite(act)):
            raise ValueError(f"row {label!r}: the action contains NaN or inf")
        out.append((str(label), act))
    if not out:
        raise ValueError("nothing to draw")
    return out


def render_png(rows: Sequence[tuple[str, np.ndarray]], out, title: str = "", frames: Sequence[int] = FRAMES,
               azim: float = 30.0, elev: float = 10.0) -> Path:
    """A grid: one row per (label, (T, 24) action), one column per frame of ``frames``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _check_rows(rows)
    T = min(len(a) for _, a in rows)
    frames = [f for f in frames if f < T]
    uv, depth = project(np.stack([pose_to_joints(a[:T]) for _, a in rows]), azim, elev)  # (R, T, 8, 2)
    # each row centred on its own shown poses, one scale for all rows (so sizes and motions compare)
    shown = uv[:, frames]
    lo, hi = shown.min(axis=(1, 2)), shown.max(axis=(1, 2))  # (R, 2)
    centre, half = (lo + hi) / 2, float(((hi - lo).max(axis=1) / 2).max()) + 0.25
    fig, axes = plt.subplots(len(rows), len(frames), figsize=(1.35 * len(frames) + 1.6, 1.5 * len(rows) + 0.6),
                             squeeze=False)
    for r, (label, _) in enumerate(rows):
        for c, f in enumerate(frames):
            ax = axes[r, c]
            _draw(ax, uv[r, f], depth[r, f])
            ax.set_xlim(centre[r, 0] - half, centre[r, 0] + half)
            ax.set_ylim(centre[r, 1] - half, centre[r, 1] + half)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            for s in ax.spines.values():
                s.set_color("#dddddd")
            if r == 0:
                ax.set_title(f"{f / FPS:.1f} s", fontsize=9)
        axes[r, 0].set_ylabel(_wrap(label), fontsize=8, rotation=0, ha="right", va="center", labelpad=6)
    top = 1.0 - 0.45 / fig.get_figheight() if title else 1.0
    if title:
        fig.suptitle(title, fontsize=10, y=0.998)
    fig.tight_layout(rect=(0, 0, 1, top))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def render_gif(rows: Sequence[tuple[str, np.ndarray]], out, title: str = "", azim: float = 30.0,
               elev: float = 10.0) -> Path:
    """All frames, every row side by side, at 10 fps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    rows = _check_rows(rows)
    T = min(len(a) for _, a in rows)
    uv, depth = project(np.stack([pose_to_joints(a[:T]) for _, a in rows]), azim, elev)
    xlim, ylim = _limits(uv)
    fig, axes = plt.subplots(1, len(rows), figsize=(2.4 * len(rows), 3.0), squeeze=False)
    axes = axes[0]
    if title:
        fig.suptitle(title, fontsize=9)

    def frame(t):
        for r, ax in enumerate(axes):
            ax.clear()
            _draw(ax, uv[r, t], depth[r, t])
            ax.set_xlim(*xlim)
            ax.set_ylim(*ylim)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{_wrap(rows[r][0], 28)}\n{t / FPS:.1f} s", fontsize=8)
        return []

    anim = FuncAnimation(fig, frame, frames=T, blit=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(out), writer=PillowWriter(fps=FPS))
    plt.close(fig)
    return out


def _wrap(text: str, width: int = 18) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width)) or text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m t2a_model.render", description=__doc__.split("\n\n")[0])
    ap.add_argument("sentence", nargs="?", help="one sentence: a row per z sample")
    ap.add_argument("--sentences", nargs="+", help="several sentences under one fixed z (--seed): a row per sentence")
    ap.add_argument("--samples", type=int, help="z samples per sentence (default 3 for one sentence, 1 for --sentences)")
    ap.add_argument("--seed", type=int, default=0, help="z seed (default 0)")
    ap.add_argument("--model", default=None, help="default: the retrieval-augmented GAN where $T2A_DATA holds the dataset, else the paper's GAN; 'retrieval' (needs $T2A_DATA), 'gan', 'baseline' or a model folder")
    ap.add_argument("--out", help="PNG of poses every 0.5 s")
    ap.add_argument("--gif", help="animated GIF of all frames")
    ap.add_argument("--azim", type=float, default=30.0, help="camera azimuth in degrees (0: front view; default 30)")
    ap.add_argument("--elev", type=float, default=10.0, help="camera elevation in degrees (default 10)")
    args = ap.parse_args(argv)
    if (args.sentence is None) == (args.sentences is None):
        ap.error("give either one sentence or --sentences S1 S2 ...")
    if not (args.out or args.gif):
        ap.error("give --out PNG and/or --gif GIF")
    import torch

    from .checkpoint import ModelFileError
    from .sample import Text2Action

    torch.set_num_threads(1)
    try:
        model = Text2Action.load(args.model)
        if getattr(model, "fallback", None):
            print(f"warning: {model.fallback}", file=sys.stderr)
        if args.sentence is not None:
            acts = model.generate(args.sentence, args.samples or 3, seed=args.seed)
            rows = [(f"z #{k + 1}", a) for k, a in enumerate(acts)]
            title = f"{args.sentence!r} ({model.kind}, seed {args.seed})"
        elif not args.samples or args.samples == 1:
            # one call per sentence with the same seed: the same z for every sentence
            rows = [(s, model.generate(s, 1, seed=args.seed)[0]) for s in args.sentences]
            title = f"one z (seed {args.seed}) across sentences ({model.kind})"
        else:
            rows = [(f"{s} (z #{k + 1})", a) for s in args.sentences
                    for k, a in enumerate(model.generate(s, args.samples, seed=args.seed))]
            title = f"{args.samples} z (seed {args.seed}) for each sentence ({model.kind})"
        written = []
        if args.out:
            written.append(render_png(rows, args.out, title, azim=args.azim, elev=args.elev))
        if args.gif:
            written.append(render_gif(rows, args.gif, title, azim=args.azim, elev=args.elev))
    except (ValueError, ModelFileError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
