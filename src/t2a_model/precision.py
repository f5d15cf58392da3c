"""Which precision training runs in on this machine: bfloat16 autocast where it works, fp32 elsewhere.

Support is not a property of the instruction set one could read off ``lscpu``: on an AMD EPYC
(AVX2, no AVX-512) with torch 2.13.0+cpu, ``nn.LSTM`` under ``torch.autocast("cpu", torch.bfloat16)``
raises "could not create a primitive descriptor for the LSTM forward propagation primitive", while
``nn.LSTMCell`` and ``nn.Linear`` run; on an Intel Sapphire Rapids (AMX-BF16) all of them run.
So the probe tries it: a forward and a backward pass, under the autocast, of every kind of layer the
networks use (:func:`bf16_probe`), once per process and device type.

``--amp auto`` (the ``cpu`` schedule) takes bf16 where the probe passes and fp32 where it fails, and
the training log says which ran and why; ``--amp bf16`` asks for bf16 and is refused with the
probe's reason where it fails; ``--amp fp32`` (the paper) never uses autocast.
"""

from __future__ import annotations

import contextlib
import functools
import platform
from dataclasses import dataclass
from pathlib import Path

import torch

CHOICES = ("auto", "bf16", "fp32")
#: older spelling of fp32 (run folders and scripts of earlier releases)
ALIASES = {"none": "fp32"}


@dataclass(frozen=True)
class Probe:
    """The outcome of :func:`bf16_probe`: whether bf16 autocast ran, and what was seen."""

    supported: bool
    detail: str


@dataclass(frozen=True)
class Precision:
    """The precision a run uses (``name`` 'bf16' or 'fp32') and why (``reason``, for the log)."""

    name: str
    reason: str

    def autocast(self, device_type: str):
        """A context manager for the forward passes: bf16 autocast, or nothing for fp32."""
        if self.name == "bf16":
            return torch.autocast(device_type, dtype=torch.bfloat16)
        return contextlib.nullcontext()


@functools.lru_cache(maxsize=None)
def bf16_probe(device_type: str = "cpu") -> Probe:
    """Run a forward and backward pass of nn.LSTM, nn.LSTMCell and nn.Linear under bf16 autocast on
    ``device_type``; any exception, or a non-finite gradient, means unsupported. About 10 ms; cached."""
    try:
        device = torch.device(device_type)
        gen = torch.Generator().manual_seed(0)
        lstm = torch.nn.LSTM(8, 16, batch_first=True).to(device)
        cell = torch.nn.LSTMCell(8, 16).to(device)
        lin = torch.nn.Linear(16, 4).to(device)
        x = torch.randn(2, 3, 8, generator=gen).to(device)
        with torch.autocast(device_type, dtype=torch.bfloat16):
            y, _ = lstm(x)
            h, _ = cell(x[:, 0])
            out = lin(y[:, -1] + h)
        out.float().square().sum().backward()
        grads = [p.grad for m in (lstm, cell, lin) for p in m.parameters()]
        if any(g is None or not torch.isfinite(g).all() for g in grads):
            return Probe(False, "a gradient under bf16 autocast was missing or not finite")
        return Probe(True, f"nn.LSTM, nn.LSTMCell and nn.Linear ran forward and backward under bf16 autocast "
                           f"(output {out.dtype})")
    except Exception as exc:  # the probe's purpose: whatever torch raises means 'not here'
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return Probe(False, f"{type(exc).__name__}: {first}"[:300])


def resolve(requested: str, device_type: str = "cpu") -> Precision:
    """The precision for ``requested`` ('auto', 'bf16', 'fp32' or 'none') on ``device_type``.

    ValueError for an unknown name, and for 'bf16' where the probe fails (saying why)."""
    name = ALIASES.get(requested, requested)
    if name not in CHOICES:
        raise ValueError(f"precision must be one of {', '.join(CHOICES)}, got {requested!r}")
    if name == "fp32":
        return Precision("fp32", "fp32 asked for")
    probe = bf16_probe(device_type)
    where = f"{device_type} ({cpu_name()})" if device_type == "cpu" else device_type
    if probe.supported:
        return Precision("bf16", f"bf16 autocast works on {where}: {probe.detail}")
    if name == "bf16":
        raise ValueError(f"bf16 autocast does not work on {where}: {probe.detail}; use --amp auto or --amp fp32")
    return Precision("fp32", f"fp32: bf16 autocast does not work on {where} ({probe.detail})")


def cpu_name() -> str:
    """The CPU's model name as ``lscpu`` gives it (``/proc/cpuinfo``), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
