"""Helpers shared by the latent-space commands (retrieve, transfer, interpolate): options, model, meshes."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from ud2e.cli.common import UsageError, add_device_argument, add_threads_argument, pick_device, set_threads


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Options every latent-space command takes: output folder, checkpoint, seed, device, threads."""
    p.add_argument("-o", "--out", required=True, help="output folder (created; it must not exist or be empty)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a folder that already holds files (an earlier result): only the files this "
                        "command writes are replaced, nothing else is touched")
    p.add_argument("--checkpoint", default=None, help="trained checkpoint (default: the bundled model)")
    p.add_argument("--seed", type=int, default=0, help="seed of the randomized mesh hierarchy of every shape")
    add_device_argument(p)
    add_threads_argument(p)


def check_out(args: argparse.Namespace) -> Path:
    """The output folder, checked before any work (a file in the way, files already there without
    --overwrite, no permission, read-only)."""
    from ud2e.outputs import check_output_folder

    out = Path(args.out)
    check_output_folder(out, overwrite=args.overwrite, option="-o")
    return out


def make_out(out: Path) -> None:
    """Create the output folder (normal permissions), naming it in any error."""
    from ud2e.outputs import output_errors

    with output_errors(out):
        out.mkdir(parents=True, exist_ok=True)


def resolve_checkpoint(value: str | None) -> Path:
    """The checkpoint a command uses: --checkpoint, else the bundled default when it exists."""
    if value is not None:
        return Path(value)
    from ud2e.match.matcher import default_checkpoint

    path = Path(default_checkpoint())
    if not path.is_file():
        raise UsageError(f"no default checkpoint at {path}; pass --checkpoint CKPT")
    return path


def open_model(args: argparse.Namespace):
    """(model, config, checkpoint path) from the common arguments."""
    from ud2e.apps.latent import load_model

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
    from ud2e.mesh.frame import human_scale

    return human_scale(verts)


def write_json(path: Path, data: dict) -> None:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(data, indent=2) + "\n")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
