"""Training checkpoints: one file, written atomically, loaded safely, validated with reasons.

A checkpoint holds everything a TD3 run needs to continue exactly: actor, critics and their
targets (``TD3Loss`` state), optimisers, exploration noise scale, replay buffer, RNG states
(torch, numpy, python), counters and the run's resolved config. It is a plain dict of
tensors and builtins, so ``torch.load(weights_only=True)`` reads it (no code runs on load).
"""

from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

FORMAT = "ttrl-td3-checkpoint"
VERSION = 1
FILENAME = "checkpoint.pt"
REQUIRED = ("format", "version", "agent", "obs_dim", "act_dim", "episodes", "config", "actor")


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt or does not match what is asked of it."""


def checkpoint_path(path: str | os.PathLike[str]) -> Path:
    """``path`` itself if a file, ``path/checkpoint.pt`` if a directory."""
    p = Path(path)
    return p / FILENAME if p.is_dir() else p


def save_checkpoint(path: str | os.PathLike[str], state: dict[str, Any]) -> Path:
    """Write ``state`` to ``path`` atomically (temp file in the same folder, fsync, rename):
    a killed run leaves the previous checkpoint intact, never a half-written one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=".pt", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save({"format": FORMAT, "version": VERSION, **state}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate a checkpoint file (or a run directory holding ``checkpoint.pt``).

    Raises:
        CheckpointError: missing file, unreadable/corrupt file, wrong format or version,
            or missing entries; the message says which.
    """
    p = checkpoint_path(path)
    if not p.is_file():
        where = f"{path} (no {FILENAME} inside)" if Path(path).is_dir() else str(path)
        raise CheckpointError(f"checkpoint not found: {where}")
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a damaged file
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"checkpoint {p} is corrupt or not a ttrl checkpoint ({msg})"
        ) from err
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {p} is not a ttrl TD3 checkpoint")
    if state.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {p} has version {state.get('version')}, this ttrl reads version {VERSION}"
        )
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {p} lacks {missing}")
    return state


def rng_state() -> dict[str, Any]:
    """The global RNG states (torch, numpy, python) as tensors and builtins."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "key": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached": float(np_state[4]),
        },
        "python": {"version": py_state[0], "state": list(py_state[1]), "gauss": py_state[2]},
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(
        ("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"])
    )
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))


def seed_everything(seed: int) -> None:
    """Seed torch, numpy and python's global generators."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)
