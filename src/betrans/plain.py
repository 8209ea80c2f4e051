"""Plain data for checkpoints: what ``torch.load(..., weights_only=True)`` reads back.

A checkpoint holds only tensors and plain values (dict, list, tuple, str, int, float, bool,
None), so loading one never runs code from the file. ``encode`` turns the numpy parts of a
training state into such data and ``decode`` turns them back, exactly:

* a numpy array becomes ``{"__ndarray__": tensor, "dtype": "<f4", "shape": [...]}`` (a copy;
  dtypes torch has no tensor type for are kept as raw bytes), decoded to an array of the
  same dtype, shape and values;
* a numpy scalar becomes the Python scalar of the same value (``np.float64`` -> ``float``);
* dicts, lists and tuples are walked; tensors and plain values are kept as they are.

Anything else (a generator, a dataclass, an object) raises ``TypeError`` naming where it
is: give its owner a ``state_dict()`` instead. (Importing this module imports no torch.)
"""

from __future__ import annotations

from typing import Any

import numpy as np

ARRAY = "__ndarray__"
_PLAIN = (str, int, float, bool, type(None))


def encode(obj: Any, where: str = "state") -> Any:
    """``obj`` with every numpy array and scalar replaced by plain data (see the module)."""
    import torch  # here: the envs use this module's generator helpers without torch

    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError(f"{where}: a numpy array of Python objects cannot be checkpointed")
        arr = np.array(obj, copy=True, order="C")
        try:
            tensor = torch.from_numpy(arr)
        except TypeError:  # a dtype torch has no tensor type for: its bytes
            tensor = torch.from_numpy(arr.reshape(-1).view(np.uint8))
        return {ARRAY: tensor, "dtype": arr.dtype.str, "shape": list(arr.shape)}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (torch.Tensor, *_PLAIN)):
        return obj
    if isinstance(obj, dict):
        if ARRAY in obj:
            raise TypeError(f"{where}: the key {ARRAY!r} is reserved")
        return {k: encode(v, f"{where}[{k!r}]") for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        items = [encode(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        return items if isinstance(obj, list) else tuple(items)
    raise TypeError(
        f"{where}: a {type(obj).__module__}.{type(obj).__qualname__} cannot be checkpointed "
        "(only tensors, numpy arrays and plain values; give its owner a state_dict())"
    )


def decode(obj: Any) -> Any:
    """The inverse of ``encode``: numpy arrays back where they were."""
    if isinstance(obj, dict):
        if ARRAY in obj:
            dtype = np.dtype(obj["dtype"])
            arr = obj[ARRAY].numpy()
            if arr.dtype != dtype:
                arr = arr.view(dtype)
            return arr.reshape(obj["shape"])
        return {k: decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(decode(v) for v in obj)
    return obj


def generator_state(rng: np.random.Generator | None) -> dict[str, Any] | None:
    """A numpy Generator's state as plain data (None stays None)."""
    return None if rng is None else rng.bit_generator.state


def generator_from_state(state: dict[str, Any] | None) -> np.random.Generator | None:
    """A numpy Generator in the state ``generator_state`` recorded."""
    if state is None:
        return None
    bit_generator = getattr(np.random, state["bit_generator"], None)
    if not (isinstance(bit_generator, type) and issubclass(bit_generator, np.random.BitGenerator)):
        raise ValueError(f"unknown numpy bit generator {state['bit_generator']!r}")
    bg = bit_generator()
    bg.state = state
    return np.random.Generator(bg)


def without_moments(optimizer_state: dict[str, Any]) -> dict[str, Any]:
    """A ``torch.optim`` state dict with its per-parameter moments dropped (its param groups
    kept): what a robot that only acts ships instead (loads as a fresh optimizer)."""
    return {"state": {}, "param_groups": optimizer_state["param_groups"]}
