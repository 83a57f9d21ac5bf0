"""Checkpoints: written atomically, loaded with `weights_only=True`, checked for format and config."""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import torch

from ud2e.config import RunConfig, _from_dict, config_to_dict

FORMAT = "ud2e-checkpoint-v1"


def save_checkpoint(path: str | Path, model, optimizer, step: int, tracker: dict, config: RunConfig) -> None:
    """Write model, optimizer, step, phase tracker and config; a crash never leaves a half file."""
    path = Path(path)
    payload = {
        "format": FORMAT,
        "step": int(step),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else {},
        "tracker": {k: (float(v) if isinstance(v, float) else v) for k, v in tracker.items()},
        "config": config_to_dict(config),
    }
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint; its "config" comes back as a RunConfig.

    Raises:
        ValueError: the file is missing, corrupt, or not a ud2e checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, zipfile.BadZipFile, EOFError, OSError) as err:
        raise ValueError(f"checkpoint {path} is corrupt or not a torch file: {str(err).splitlines()[0]}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"checkpoint {path} is not a ud2e checkpoint (expected format {FORMAT!r})")
    try:
        payload["config"] = _from_dict(RunConfig, payload["config"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"checkpoint {path} holds an unreadable config: {err}") from None
    return payload
