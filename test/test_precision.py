"""Training precision: bf16 autocast only where this machine runs it, fp32 elsewhere.

The CPUs of this project differ (an Intel Sapphire Rapids runs nn.LSTM under bf16 autocast, an AMD
EPYC raises inside oneDNN), so the tests run the real training under every precision the probe finds
here, and make the probe say "unsupported" to test the other kind of CPU on this one."""

import csv
import json
import logging
import math

import numpy as np
import pytest
import torch

from t2a_model import precision, train
from test_data import write_clip

PROBE = precision.bf16_probe("cpu")


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    """Three verbs, four clips each, a distinct motion per verb."""
    root = tmp_path_factory.mktemp("prec") / "data"
    rng = np.random.default_rng(1)
    t = np.linspace(0, 2 * np.pi, 32)
    n = 1
    for g, w in enumerate(["wave", "drink", "dance"]):
        for _ in range(4):
            pose = np.tile(rng.normal(size=(24, 1)) * 0.1, (1, 32))
            pose[6:9] += np.sin(t * (g + 1)) * 0.5
            write_clip(root, n, [f"a man is going to {w} now", f"someone will {w}"], rng, pose=pose)
            n += 1
    return root


def _train(data, run, *flags):
    return train.main(["--data", str(data), "--run-dir", str(run), "--tiny", "--schedule", "cpu", "--epochs1", "2",
                       "--epochs2", "2", "--checkpoint-every", "1", "--batch", "4", "--matcher", "none", *flags])


def test_the_probe_answers_once_with_its_reason():
    assert precision.bf16_probe("cpu") is PROBE  # found out once per process
    assert PROBE.detail, "the probe must say what it saw"
    assert precision.resolve("fp32").name == precision.resolve("none").name == "fp32"
    auto = precision.resolve("auto")
    assert auto.name == ("bf16" if PROBE.supported else "fp32")
    assert PROBE.detail in auto.reason and precision.cpu_name() in auto.reason
    if PROBE.supported:
        assert precision.resolve("bf16").name == "bf16"
        with auto.autocast("cpu"):
            assert torch.nn.Linear(4, 4)(torch.randn(2, 4)).dtype == torch.bfloat16
    else:
        with pytest.raises(ValueError, match="bf16 autocast does not work on cpu"):
            precision.resolve("bf16")
    with pytest.raises(ValueError, match="precision must be one of"):
        precision.resolve("fp16")


@pytest.mark.parametrize("name", ["fp32", "bf16"])
def test_stage1_and_stage2_train_in_each_precision_this_cpu_runs(small_data, tmp_path, caplog, name):
    if name == "bf16" and not PROBE.supported:
        pytest.skip(f"the probe says this CPU ({precision.cpu_name()}) cannot run bf16 autocast: {PROBE.detail}")
    run = tmp_path / "run"
    with caplog.at_level(logging.INFO, logger="t2a_model.train"):
        assert _train(small_data, run, "--amp", name) == 0
    assert f"precision: {precision.resolve(name).reason}" in caplog.text
    info = json.loads((run / "train_info_stageall.json").read_text())
    assert info["precision"] == name and info["cpu"] == precision.cpu_name()
    rows = list(csv.DictReader(open(run / "losses.csv")))
    s1 = [float(r["loss"]) for r in rows if r["stage"] == "1"]
    s2 = [r for r in rows if r["stage"] == "2"]
    assert len(s1) == 2 and all(math.isfinite(v) for v in s1), s1
    assert len(s2) == 2 and all(math.isfinite(float(r[k])) for r in s2 for k in ("d_loss", "g_loss", "rec_loss")), s2
    assert all(math.isfinite(float(r["val_loss"])) for r in rows if r["stage"] == "1")


def test_a_cpu_without_bf16_trains_in_fp32(small_data, tmp_path, caplog, capsys, monkeypatch):
    """What an AMD EPYC does, on any CPU: the cpu schedule (--amp auto) falls back to fp32 and says so;
    an explicit --amp bf16 is refused with the probe's reason."""
    seen = precision.Probe(False, "RuntimeError: could not create a primitive descriptor for the LSTM forward "
                                  "propagation primitive (made up by the test)")
    monkeypatch.setattr(precision, "bf16_probe", lambda device_type="cpu": seen)
    autocasts = []
    real_autocast = torch.autocast
    monkeypatch.setattr(torch, "autocast", lambda *a, **k: autocasts.append((a, k)) or real_autocast(*a, **k))
    run = tmp_path / "run"
    with caplog.at_level(logging.INFO, logger="t2a_model.train"):
        assert _train(small_data, run) == 0
    assert "precision: fp32: bf16 autocast does not work on cpu" in caplog.text and seen.detail in caplog.text
    info = json.loads((run / "train_info_stageall.json").read_text())
    assert info["amp"] == "auto" and info["precision"] == "fp32" and seen.detail in info["precision_reason"]
    assert autocasts == [], "fp32 training entered an autocast region"
    rows = list(csv.DictReader(open(run / "losses.csv")))
    assert [r["stage"] for r in rows] == ["1", "1", "2", "2"]
    assert _train(small_data, tmp_path / "run2", "--amp", "bf16") == 2
    err = capsys.readouterr().err
    assert "bf16 autocast does not work on cpu" in err and seen.detail in err and "--amp auto" in err
