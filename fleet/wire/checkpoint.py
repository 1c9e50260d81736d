"""The agent's checkpoint file: everything to continue exactly where it was (DESIGN §12).

One msgpack map, written atomically (temporary file, fsync, rename): a reader sees the old file
or the new one, never half. numpy arrays travel as ``{"__nd__": dtype, "shape", "data"}``, and
integers wider than 64 bits (the PCG64 generator's state) as ``{"__int__": text}``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import msgpack
import numpy as np


def _pack(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return {"__nd__": str(obj.dtype), "shape": list(obj.shape), "data": obj.tobytes()}
    if isinstance(obj, dict):
        return {k: _pack(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_pack(v) for v in obj]
    if isinstance(obj, np.integer | np.bool_):
        return obj.item()
    if isinstance(obj, int) and not isinstance(obj, bool) and not -(1 << 63) <= obj < (1 << 64):
        return {"__int__": str(obj)}  # the PCG64 state is 128 bits wide
    return obj


def _unpack(obj: Any) -> Any:
    if isinstance(obj, dict):
        if "__nd__" in obj:
            a = np.frombuffer(obj["data"], dtype=np.dtype(obj["__nd__"]))
            return a.reshape(obj["shape"]).copy()
        if "__int__" in obj:
            return int(obj["__int__"])
        return {k: _unpack(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unpack(v) for v in obj]
    return obj


def write_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` atomically: a reader sees the old file or the new one, never half."""
    data = msgpack.packb(_pack(state), use_bin_type=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_checkpoint(path: Path) -> dict[str, Any]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"checkpoint {path} does not exist") from None
    try:
        state = _unpack(msgpack.unpackb(raw, raw=False, strict_map_key=False))
    except Exception as exc:
        raise ValueError(f"checkpoint {path} is unreadable: {exc}") from None
    if not isinstance(state, dict) or "learner" not in state:
        raise ValueError(f"checkpoint {path} is not a dynafleet agent checkpoint")
    return state
