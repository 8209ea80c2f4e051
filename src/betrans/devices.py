"""Where a run computes: ``--device cpu|cuda|cuda:N|auto`` (``TrainConfig.device``).

A run's networks (SAC's actor and critics, the latent source's encoder, transformer and
dynamics network) and the tensors of its hot path (SAC batches, encoder inputs, training
windows, the transformer's KV cache) live on the run's device. What stays on the CPU, on any
device: the game, the replay buffer and the latent store (numpy), and every random stream
(numpy generators and CPU ``torch.Generator``s; noise is drawn on the CPU and then moved),
so that a run draws the same random numbers on every device. Results cross back to numpy at
the seams: ``LatentSource.act`` returns numpy, ``sac_latents`` CPU tensors, ``act`` of the
SAC agents CPU actions.

Same seed, same device: same numbers. Across devices the numbers differ by float rounding
(other kernels), which is why ``device`` is part of a run's config (``config.json``) and a
run folder trained on one device is not resumed on another.

``auto`` is resolved when a run is configured (``resolve``: ``cuda`` if torch sees a GPU,
else ``cpu``), so a config always records the device that ran it.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import torch

#: what ``--device`` accepts
CHOICES = "cpu, cuda, cuda:N (N = 0, 1, ...) or auto"
_NAME = re.compile(r"cpu|cuda(:\d+)?")


def check_name(value: Any, name: str = "device") -> str:
    """``value`` if it names a concrete device (cpu, cuda, cuda:N); ValueError naming
    ``name`` otherwise (``auto`` is for ``resolve``)."""
    if isinstance(value, str) and _NAME.fullmatch(value):
        return value
    hint = " (resolve auto with betrans.devices.resolve first)" if value == "auto" else ""
    raise ValueError(f"{name} must be cpu, cuda or cuda:N (N >= 0), got {value!r}{hint}")


def check_available(device: str, name: str = "device") -> str:
    """``device`` if this machine has it; ValueError naming ``name`` and what is here."""
    check_name(device, name)
    if device == "cpu":
        return device
    if not torch.cuda.is_available():
        raise ValueError(
            f"{name} {device}: torch sees no CUDA GPU on this machine (torch "
            f"{torch.__version__}, torch.cuda.is_available() is False); use {name} cpu, or "
            f"{name} auto to take a GPU only where there is one"
        )
    index = int(device.split(":")[1]) if ":" in device else 0
    count = torch.cuda.device_count()
    if index >= count:
        raise ValueError(
            f"{name} {device}: this machine has {count} CUDA device(s), cuda:0..cuda:{count - 1}"
        )
    return device


def resolve(value: Any, name: str = "--device") -> str:
    """A concrete, available device for ``value`` (one of ``CHOICES``): ``auto`` is ``cuda``
    where torch sees a GPU, else ``cpu``. ValueError naming ``name`` for anything else, or
    for a GPU this machine does not have."""
    if value == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if not (isinstance(value, str) and _NAME.fullmatch(value)):
        raise ValueError(f"{name} must be {CHOICES}, got {value!r}")
    return check_available(value, name)


def usable(device: str) -> str:
    """``device`` where this machine has it, else ``cpu``: for reading a finished run
    (evaluation, probes, figures) trained on a GPU on a machine without one."""
    try:
        return check_available(device)
    except ValueError:
        return "cpu"


def to(x: np.ndarray, device: torch.device | str) -> torch.Tensor:
    """A numpy array as a tensor on ``device`` (no copy on the CPU)."""
    return torch.from_numpy(x).to(device)
