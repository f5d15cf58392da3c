"""Reading the Text2Action dataset in its authors' format.

A dataset folder holds ``pose/data_NNNN.mat`` (variable ``pred_vector``, shape (24, 32):
24 pose values by 32 frames) and ``script/script_NNNN.txt`` (one caption a line).
The folder comes from ``--data`` or the ``T2A_DATA`` environment variable.

* :func:`load_dataset` reads it (through a cache, so the second read is fast) into a
  :class:`Dataset` of :class:`Clip` objects, each a (32, 24) float32 action with its
  captions; broken files are skipped, counted and logged by name, never fatal.
* The train/val/test split is made **by caption group**: clips whose caption files are
  identical (consecutive cuts of one video) form one group and never straddle splits.
  It is reproducible from a seed and saved beside the cache (``split_seed<S>.json``),
  so training and evaluation use the same one.
* :func:`tokenize` is the one tokenizer used downstream (lower case, punctuation
  stripped).

``python -m t2a_model.data --data DIR`` prints a summary.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from .pose import NUM_FRAMES, POSE_DIM

log = logging.getLogger("t2a_model.data")

SPLITS = ("train", "val", "test")
DEFAULT_FRACTIONS = (0.90, 0.05, 0.05)
CACHE_VERSION = 1

_POSE_RE = re.compile(r"^data_(\d+)\.mat$")
_TOKEN_RE = re.compile(r"[a-z0-9]+")


class DatasetError(ValueError):
    """The dataset folder cannot be used at all (missing, empty, nothing valid)."""


def tokenize(sentence: str) -> list[str]:
    """Lower-case words with punctuation stripped: ``"A man's hand!" -> ['a', 'mans', 'hand']``.

    Apostrophes are dropped inside words (``man's`` -> ``mans``); every other
    non-alphanumeric character separates words.
    """
    if not isinstance(sentence, str):
        raise TypeError(f"sentence must be str, got {type(sentence).__name__}")
    return _TOKEN_RE.findall(sentence.lower().replace("'", "").replace("\u2019", ""))


def caption_vocabulary(clips) -> list[str]:
    """The words of the clips' captions (sorted, :func:`tokenize`'s words): what a model trained on them
    has read. GloVe knows far more words (French ones too), so knowing a word's vector does not mean
    that the model was trained on it."""
    return sentence_vocabulary(s for c in clips for s in c.captions)


def sentence_vocabulary(sentences) -> list[str]:
    """The sorted words (:func:`tokenize`'s) of ``sentences``."""
    return sorted({w for s in sentences for w in tokenize(s)})


@dataclass(frozen=True)
class Clip:
    clip_id: str  #: the file number, e.g. "0003"
    action: np.ndarray  #: (32, 24) float32, frame-major
    captions: tuple[str, ...]
    group: int  #: caption group index (identical caption files share one)


@dataclass
class Dataset:
    root: Path
    clips: list[Clip]
    skipped: list[tuple[str, str]] = field(default_factory=list)  #: (file, problem)
    seed: int = 0
    split_groups: dict[str, list[int]] = field(default_factory=dict)
    split_path: Path | None = None

    # -- views ---------------------------------------------------------------
    @property
    def num_groups(self) -> int:
        return len({c.group for c in self.clips})

    def split(self, name: str) -> list[Clip]:
        """The clips of one split ("train", "val" or "test")."""
        if name not in SPLITS:
            raise ValueError(f"unknown split {name!r}; choose one of {SPLITS}")
        groups = set(self.split_groups[name])
        return [c for c in self.clips if c.group in groups]

    def pairs(self, split: str | None = None) -> Iterator[tuple[str, np.ndarray]]:
        """(sentence, (32, 24) float32 action) for every caption line of every clip."""
        clips = self.clips if split is None else self.split(split)
        for clip in clips:
            for sentence in clip.captions:
                yield sentence, clip.action

    def actions(self, split: str | None = None) -> np.ndarray:
        clips = self.clips if split is None else self.split(split)
        return np.stack([c.action for c in clips]) if clips else np.zeros((0, NUM_FRAMES, POSE_DIM), np.float32)

    def vocabulary(self, split: str | None = None) -> list[str]:
        clips = self.clips if split is None else self.split(split)
        return caption_vocabulary(clips)

    def mean_first_pose(self, split: str = "train") -> np.ndarray:
        """The paper's x_0: the mean of the first frame over a split's clips, (24,)."""
        return mean_first_pose(self.split(split))

    def summary(self) -> dict:
        sentences = {s for c in self.clips for s in c.captions}
        out = {
            "root": str(self.root),
            "clips": len(self.clips),
            "pairs": sum(len(c.captions) for c in self.clips),
            "distinct_sentences": len(sentences),
            "vocabulary": len(self.vocabulary()),
            "groups": self.num_groups,
            "skipped": len(self.skipped),
            "seed": self.seed,
            "split": {},
        }
        for name in SPLITS:
            clips = self.split(name)
            out["split"][name] = {
                "groups": len(self.split_groups[name]),
                "clips": len(clips),
                "pairs": sum(len(c.captions) for c in clips),
            }
        return out


# -- locating ----------------------------------------------------------------------
def mean_first_pose(clips: Sequence[Clip]) -> np.ndarray:
    """The mean of the clips' first frames, (24,): the paper's x_0 over the training clips."""
    if not clips:
        raise DatasetError("no clips to take a mean first pose of")
    return np.stack([c.action[0] for c in clips]).mean(axis=0).astype(np.float32)


def resolve_data_dir(data: str | os.PathLike | None = None) -> Path:
    """The dataset folder: ``data`` if given, else ``$T2A_DATA``; must exist."""
    if data is None:
        data = os.environ.get("T2A_DATA")
        if not data:
            raise DatasetError(
                "no dataset folder given: pass --data DIR or set T2A_DATA to the folder "
                "holding pose/ and script/ (the authors' Text2Action data)"
            )
    root = Path(data).expanduser()
    if not root.is_dir():
        raise DatasetError(f"dataset folder {root} does not exist or is not a folder")
    if not (root / "pose").is_dir():
        raise DatasetError(f"dataset folder {root} has no pose/ subfolder")
    if not (root / "script").is_dir():
        raise DatasetError(f"dataset folder {root} has no script/ subfolder")
    return root


def default_cache_dir() -> Path:
    env = os.environ.get("T2A_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "t2a_baxter"


# -- reading one file ----------------------------------------------------------------
def read_pose_file(path: Path) -> np.ndarray:
    """One ``data_NNNN.mat`` as a (32, 24) float32 action; ValueError naming the problem."""
    import scipy.io

    try:
        mat = scipy.io.loadmat(str(path))
    except Exception as exc:  # scipy raises several types for corrupt files
        raise ValueError(f"not a readable MATLAB file ({type(exc).__name__}: {exc})") from None
    if "pred_vector" not in mat:
        names = sorted(k for k in mat if not k.startswith("__"))
        raise ValueError(f"no variable 'pred_vector' (has {names})")
    arr = np.asarray(mat["pred_vector"])
    if arr.shape != (POSE_DIM, NUM_FRAMES):
        raise ValueError(f"pred_vector has shape {arr.shape}, expected ({POSE_DIM}, {NUM_FRAMES})")
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"pred_vector has non-numeric dtype {arr.dtype}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("pred_vector contains NaN or inf")
    return np.ascontiguousarray(arr.T, dtype=np.float32)


def read_caption_file(path: Path) -> tuple[str, ...]:
    """One ``script_NNNN.txt``: its non-blank lines, stripped and lower-cased."""
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"not valid UTF-8 (byte {exc.start})") from None
    lines = tuple(line.strip().lower() for line in text.splitlines() if line.strip())
    if not lines:
        raise ValueError("caption file is empty")
    return lines


# -- the whole folder ------------------------------------------------------------------
def _fingerprint(root: Path) -> tuple[str, list[Path]]:
    files = sorted((root / "pose").glob("*.mat")) + sorted((root / "script").glob("*.txt"))
    h = hashlib.sha256(f"v{CACHE_VERSION}:{root.resolve()}".encode())
    for f in files:
        st = f.stat()
        h.update(f"{f.parent.name}/{f.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()[:16], files


def _read_folder(root: Path) -> tuple[list[tuple[str, np.ndarray, tuple[str, ...]]], list[tuple[str, str]]]:
    items, skipped = [], []

    def skip(path: Path, problem: str) -> None:
        rel = f"{path.parent.name}/{path.name}"
        skipped.append((rel, problem))
        log.warning("skipping %s: %s", rel, problem)

    for pose_path in sorted((root / "pose").iterdir()):
        if pose_path.suffix != ".mat":
            continue
        m = _POSE_RE.match(pose_path.name)
        if not m:
            skip(pose_path, "file name is not data_NNNN.mat")
            continue
        number = m.group(1)
        cap_path = root / "script" / f"script_{number}.txt"
        if not cap_path.is_file():
            skip(pose_path, f"no caption file script/{cap_path.name}")
            continue
        try:
            action = read_pose_file(pose_path)
        except ValueError as exc:
            skip(pose_path, str(exc))
            continue
        try:
            captions = read_caption_file(cap_path)
        except (ValueError, OSError) as exc:
            skip(cap_path, str(exc))
            continue
        items.append((number, action, captions))
    return items, skipped


def _assign_groups(items) -> list[int]:
    first_seen: dict[tuple[str, ...], int] = {}
    groups = []
    for _, _, captions in items:
        groups.append(first_seen.setdefault(captions, len(first_seen)))
    return groups


def make_split(num_groups: int, seed: int, fractions: Sequence[float] = DEFAULT_FRACTIONS) -> dict[str, list[int]]:
    """A random partition of group indices 0..num_groups-1 into train/val/test."""
    if len(fractions) != 3 or abs(sum(fractions) - 1.0) > 1e-6 or min(fractions) < 0:
        raise ValueError(f"split fractions must be three non-negative numbers summing to 1, got {fractions}")
    order = np.random.default_rng(seed).permutation(num_groups)
    n_val = int(round(fractions[1] * num_groups))
    n_test = int(round(fractions[2] * num_groups))
    if num_groups >= 3:
        n_val, n_test = max(n_val, 1), max(n_test, 1)
    n_train = num_groups - n_val - n_test
    return {
        "train": sorted(int(g) for g in order[:n_train]),
        "val": sorted(int(g) for g in order[n_train:n_train + n_val]),
        "test": sorted(int(g) for g in order[n_train + n_val:]),
    }


def load_dataset(
    data: str | os.PathLike | None = None,
    *,
    seed: int = 0,
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
) -> Dataset:
    """Read a dataset folder (``data`` or ``$T2A_DATA``) into a :class:`Dataset`.

    The parsed arrays are cached in ``cache_dir`` (default ``$T2A_CACHE`` or
    ``~/.cache/t2a_baxter``) under a key made of the folder's file names, sizes and
    modification times, so an edited folder is re-read. The split for ``seed`` is
    stored beside the cache and reused on later loads.
    """
    root = resolve_data_dir(data)
    key, _ = _fingerprint(root)
    cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache_file = cdir / f"t2a_{key}.npz"
    items = skipped = None
    if use_cache and cache_file.is_file():
        try:
            with np.load(cache_file, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                actions = z["actions"]
            items = [(n, actions[i], tuple(caps)) for i, (n, caps) in enumerate(zip(meta["ids"], meta["captions"]))]
            skipped = [tuple(s) for s in meta["skipped"]]
            for rel, problem in skipped:
                log.warning("skipping %s: %s (cached)", rel, problem)
        except Exception as exc:  # a damaged cache is rebuilt, never fatal
            log.warning("ignoring unreadable cache %s: %s", cache_file, exc)
            items = None
    if items is None:
        items, skipped = _read_folder(root)
        if use_cache and items:
            try:
                cdir.mkdir(parents=True, exist_ok=True)
                meta = {"ids": [n for n, _, _ in items], "captions": [list(c) for _, _, c in items], "skipped": skipped}
                tmp = cache_file.with_suffix(".tmp.npz")
                np.savez(tmp, actions=np.stack([a for _, a, _ in items]), meta=np.array(json.dumps(meta)))
                os.replace(tmp, cache_file)
            except OSError as exc:
                log.warning("could not write cache %s: %s", cache_file, exc)
    if not items:
        raise DatasetError(f"no valid clips in {root} ({len(skipped)} files skipped)")

    groups = _assign_groups(items)
    clips = [Clip(n, a, c, g) for (n, a, c), g in zip(items, groups)]
    num_groups = max(groups) + 1
    split_path = cdir / f"t2a_{key}_split_seed{seed}.json"
    split = None
    if use_cache and split_path.is_file():
        try:
            saved = json.loads(split_path.read_text())
            if saved.get("num_groups") == num_groups and saved.get("seed") == seed:
                split = {k: [int(g) for g in saved[k]] for k in SPLITS}
        except (OSError, ValueError, KeyError) as exc:
            log.warning("ignoring unreadable split file %s: %s", split_path, exc)
    if split is None:
        split = make_split(num_groups, seed)
        if use_cache:
            try:
                cdir.mkdir(parents=True, exist_ok=True)
                clip_ids = {name: [c.clip_id for c in clips if c.group in set(split[name])] for name in SPLITS}
                split_path.write_text(json.dumps({"seed": seed, "num_groups": num_groups, **split, "clip_ids": clip_ids}))
            except OSError as exc:
                log.warning("could not write split file %s: %s", split_path, exc)
    return Dataset(root=root, clips=clips, skipped=list(skipped), seed=seed, split_groups=split,
                   split_path=split_path if use_cache else None)


def format_summary(s: dict) -> str:
    lines = [
        f"dataset: {s['root']}",
        f"clips: {s['clips']}",
        f"pairs: {s['pairs']}",
        f"distinct sentences: {s['distinct_sentences']}",
        f"vocabulary: {s['vocabulary']} words",
        f"caption groups: {s['groups']}",
        f"skipped files: {s['skipped']}",
        f"split (seed {s['seed']}, by caption group):",
    ]
    for name in SPLITS:
        d = s["split"][name]
        lines.append(f"  {name:5s}: {d['groups']:4d} groups {d['clips']:5d} clips {d['pairs']:6d} pairs")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m t2a_model.data", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", help="dataset folder (default: $T2A_DATA)")
    ap.add_argument("--seed", type=int, default=0, help="split seed (default 0)")
    ap.add_argument("--cache-dir", help="cache folder (default: $T2A_CACHE or ~/.cache/t2a_baxter)")
    ap.add_argument("--no-cache", action="store_true", help="read every file, write no cache")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    t0 = time.perf_counter()
    try:
        ds = load_dataset(args.data, seed=args.seed, cache_dir=args.cache_dir, use_cache=not args.no_cache)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    s = ds.summary()
    s["load_seconds"] = round(time.perf_counter() - t0, 3)
    print(json.dumps(s, indent=2) if args.json else format_summary(s) + f"\nread in {s['load_seconds']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
