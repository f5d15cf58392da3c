"""t2a_model.data on a fixture written in the authors' real format, and on the real data."""

import json
import logging
import subprocess
import sys
import time

import numpy as np
import pytest
import scipy.io

from t2a_model.data import DatasetError, load_dataset, make_split, tokenize


def write_clip(root, number, captions, rng, *, pose=None):
    (root / "pose").mkdir(parents=True, exist_ok=True)
    (root / "script").mkdir(parents=True, exist_ok=True)
    if pose is None:
        pose = rng.normal(size=(24, 32))
    scipy.io.savemat(root / "pose" / f"data_{number:04d}.mat", {"pred_vector": pose})
    if captions is not None:
        (root / "script" / f"script_{number:04d}.txt").write_text("\n".join(captions) + "\n")


@pytest.fixture
def fixture_data(tmp_path):
    """20 groups of 1-4 consecutive clips each, groups sharing one caption file."""
    rng = np.random.default_rng(0)
    root = tmp_path / "data"
    n = 3
    for g in range(20):
        caps = [f"a person does action {g} number {k}" for k in range(rng.integers(2, 6))]
        for _ in range(rng.integers(1, 5)):
            write_clip(root, n, caps, rng)
            n += 1
        n += int(rng.integers(0, 3))  # numbering gaps, like the real data
    return root


def test_reads_pairs_and_groups(fixture_data, tmp_path):
    ds = load_dataset(fixture_data, cache_dir=tmp_path / "cache")
    assert ds.num_groups == 20
    assert not ds.skipped
    pairs = list(ds.pairs())
    assert len(pairs) == sum(len(c.captions) for c in ds.clips)
    s, a = pairs[0]
    assert isinstance(s, str) and a.shape == (32, 24) and a.dtype == np.float32
    raw = scipy.io.loadmat(fixture_data / "pose" / "data_0003.mat")["pred_vector"]
    np.testing.assert_allclose(ds.clips[0].action, raw.T.astype(np.float32))  # frame t = column t


def test_split_by_group_disjoint_and_reproducible(fixture_data, tmp_path):
    ds = load_dataset(fixture_data, seed=3, cache_dir=tmp_path / "c1")
    sets = {k: set(v) for k, v in ds.split_groups.items()}
    assert sets["train"] | sets["val"] | sets["test"] == set(range(20))
    assert not (sets["train"] & sets["val"]) and not (sets["train"] & sets["test"]) and not (sets["val"] & sets["test"])
    assert len(sets["val"]) >= 1 and len(sets["test"]) >= 1
    # no caption text straddles splits
    caps = {k: {s for c in ds.split(k) for s in c.captions} for k in ("train", "val", "test")}
    assert not (caps["train"] & caps["test"]) and not (caps["train"] & caps["val"])
    again = load_dataset(fixture_data, seed=3, cache_dir=tmp_path / "c2", use_cache=False)
    assert again.split_groups == ds.split_groups
    other = load_dataset(fixture_data, seed=4, cache_dir=tmp_path / "c1")
    assert other.split_groups != ds.split_groups
    saved = json.loads(ds.split_path.read_text())
    assert saved["test"] == ds.split_groups["test"] and saved["clip_ids"]["test"] == [c.clip_id for c in ds.split("test")]


def test_split_fractions():
    s = make_split(303, 0)
    assert (len(s["train"]), len(s["val"]), len(s["test"])) == (273, 15, 15)
    with pytest.raises(ValueError, match="fractions"):
        make_split(10, 0, (0.5, 0.5, 0.5))


def test_cache_is_used_and_invalidated(fixture_data, tmp_path):
    cache = tmp_path / "cache"
    first = load_dataset(fixture_data, cache_dir=cache)
    assert len(list(cache.glob("t2a_*.npz"))) == 1
    t0 = time.perf_counter()
    second = load_dataset(fixture_data, cache_dir=cache)
    assert time.perf_counter() - t0 < 1.0
    np.testing.assert_array_equal(first.actions(), second.actions())
    write_clip(fixture_data, 500, ["a brand new caption"], np.random.default_rng(9))
    third = load_dataset(fixture_data, cache_dir=cache)
    assert len(third.clips) == len(first.clips) + 1


def test_tokenizer():
    assert tokenize("A Man's hand, WAVING!  twice") == ["a", "mans", "hand", "waving", "twice"]
    assert tokenize("   ") == []
    with pytest.raises(TypeError):
        tokenize(None)


def test_missing_folder_is_a_clear_error(tmp_path, monkeypatch):
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nope")
    (tmp_path / "x").mkdir()
    with pytest.raises(DatasetError, match="pose/"):
        load_dataset(tmp_path / "x")
    monkeypatch.delenv("T2A_DATA", raising=False)
    with pytest.raises(DatasetError, match="T2A_DATA"):
        load_dataset()


def test_bad_files_are_skipped_counted_and_named(fixture_data, tmp_path, caplog):
    rng = np.random.default_rng(5)
    scipy.io.savemat(fixture_data / "pose" / "data_0901.mat", {"other": np.zeros((24, 32))})
    (fixture_data / "script" / "script_0901.txt").write_text("caption a\n")
    write_clip(fixture_data, 902, ["caption b"], rng, pose=np.zeros((24, 31)))
    write_clip(fixture_data, 903, None, rng)  # no caption file
    write_clip(fixture_data, 904, ["x"], rng)
    (fixture_data / "script" / "script_0904.txt").write_text("  \n\n")  # empty captions
    write_clip(fixture_data, 905, ["x"], rng)
    (fixture_data / "script" / "script_0905.txt").write_bytes(b"caf\xe9 au lait\n")  # latin-1
    (fixture_data / "pose" / "data_0906.mat").write_bytes(b"not a mat file at all")
    (fixture_data / "script" / "script_0906.txt").write_text("caption c\n")
    bad = np.random.default_rng(1).normal(size=(24, 32))
    bad[3, 4] = np.nan
    write_clip(fixture_data, 907, ["caption d"], rng, pose=bad)
    with caplog.at_level(logging.WARNING, logger="t2a_model.data"):
        ds = load_dataset(fixture_data, cache_dir=tmp_path / "cache")
    problems = dict(ds.skipped)
    assert problems["pose/data_0901.mat"].startswith("no variable 'pred_vector'")
    assert "shape (24, 31)" in problems["pose/data_0902.mat"]
    assert "no caption file" in problems["pose/data_0903.mat"]
    assert "empty" in problems["script/script_0904.txt"]
    assert "UTF-8" in problems["script/script_0905.txt"]
    assert "not a readable MATLAB file" in problems["pose/data_0906.mat"]
    assert "NaN" in problems["pose/data_0907.mat"]
    assert len(ds.skipped) == 7
    for name in problems:
        assert name in caplog.text
    assert all(int(c.clip_id) < 900 for c in ds.clips)


def test_only_bad_files_is_an_error(tmp_path):
    root = tmp_path / "d"
    write_clip(root, 1, None, np.random.default_rng(0))
    with pytest.raises(DatasetError, match="no valid clips"):
        load_dataset(root, use_cache=False)


def test_cli_summary_on_fixture(fixture_data, tmp_path):
    out = subprocess.run([sys.executable, "-m", "t2a_model.data", "--data", str(fixture_data), "--cache-dir",
                          str(tmp_path / "c"), "--json"], capture_output=True, text=True, check=True)
    s = json.loads(out.stdout)
    assert s["groups"] == 20 and s["split"]["train"]["groups"] + s["split"]["val"]["groups"] + s["split"]["test"]["groups"] == 20
    bad = subprocess.run([sys.executable, "-m", "t2a_model.data", "--data", str(tmp_path / "none")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "does not exist" in bad.stderr and "Traceback" not in bad.stderr


def test_real_data_counts(real_data, tmp_path):
    ds = load_dataset(real_data, cache_dir=tmp_path / "cache")
    s = ds.summary()
    assert s["clips"] == 2337
    assert s["pairs"] == 31919
    assert s["distinct_sentences"] == 3313
    assert s["groups"] == 303
    assert s["skipped"] == 0
    assert s["split"]["train"]["groups"] == 273 and s["split"]["test"]["groups"] == 15
    mean0 = scipy.io.loadmat(real_data / "mean_pose.mat")["mean_vector"][:, 0]
    np.testing.assert_allclose(ds.actions()[:, 0].mean(axis=0), mean0, atol=1e-5)
