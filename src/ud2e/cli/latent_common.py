"""Helpers shared by the latent-space commands (retrieve, transfer, interpolate): options, model, meshes."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from ud2e.cli.common import UsageError, pick_device, set_threads


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Options every latent-space command takes: output folder, checkpoint, seed, device, threads."""
    p.add_argument("-o", "--out", required=True, help="output folder (created)")
    p.add_argument("--checkpoint", default=None, help="trained checkpoint (default: the package's default one)")
    p.add_argument("--seed", type=int, default=0, help="seed of the randomized mesh hierarchy of every shape")
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=None, help="torch threads")


def resolve_checkpoint(value: str | None) -> Path:
    """The checkpoint a command uses: --checkpoint, else the bundled default when it exists."""
    if value is not None:
        return Path(value)
    from ud2e.match import default_checkpoint

    path = Path(default_checkpoint())
    if not path.is_file():
        raise UsageError(f"no default checkpoint at {path}; pass --checkpoint CKPT")
    return path


def open_model(args: argparse.Namespace):
    """(model, config, checkpoint path) from the common arguments."""
    from ud2e.apps import load_model

    set_threads(args.threads)
    path = resolve_checkpoint(args.checkpoint)
    model, config = load_model(path, pick_device(args.device))
    return model, config, path


def read_mesh(path: str):
    """(file mesh, mesh fixed for the network): the output keeps the file's faces and vertex order."""
    from ud2e.mesh.io import load_mesh
    from ud2e.mesh.validate import validate_mesh

    mesh = load_mesh(path)
    fixed, _ = validate_mesh(mesh.verts, mesh.faces, name=Path(path).name)
    return mesh, fixed


def network_scale(verts) -> float:
    """Factor to the network's units (human size in metres), as `ud2e match` picks it; 1 for meshes in metres."""
    from ud2e.match import human_scale

    return human_scale(verts)


def write_json(path: Path, data: dict) -> None:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)
