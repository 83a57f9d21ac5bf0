"""Helpers shared by the latent-space commands (retrieve, transfer, interpolate): options, model, meshes."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from ud2e.cli.common import (UsageError, add_device_argument, add_threads_argument, pick_device, print_warnings,
                             set_threads)


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Options every latent-space command takes: output folder, checkpoint, seed, device, threads."""
    p.add_argument("-o", "--out", required=True, help="output folder (created; it must not exist or be empty)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a folder that already holds files (an earlier result): only the files this "
                        "command writes are replaced, nothing else is touched")
    p.add_argument("--checkpoint", default=None, help="trained checkpoint (default: the bundled model)")
    p.add_argument("--seed", type=int, default=0, help="seed of the randomized mesh hierarchy of every shape")
    p.add_argument("--frame", choices=("estimate", "given"), default="estimate",
                   help="estimate: each mesh is turned into the network's frame (Y up, facing +Z) by the bundled "
                        "frame estimator before it is encoded, so meshes may come in any orientation; outputs "
                        "keep their mesh's orientation; given: the meshes are in that frame already")
    add_device_argument(p)
    add_threads_argument(p)


class NetworkFrame:
    """Turns meshes into the network's frame about their own centroids (`--frame`), and shapes back.

    With "estimate", each mesh takes the bundled frame estimator's rotation (`ud2e.core.frame_estimator`);
    an estimate below `ud2e.match.frames.FRAME_DOUBT` keeps the mesh as it is, with a warning on stderr (there is
    no route here to judge alternatives by). Centroids stay where they are, so positions keep their meaning.
    """

    def __init__(self, mode: str, command: str, *, quiet: bool = False):
        self.mode, self.command, self.quiet = mode, command, quiet

    def rotation(self, verts, faces, name: str):
        """The rotation that turns this mesh into the network's frame (the identity for --frame given)."""
        import numpy as np

        if self.mode == "given":
            return np.eye(3)
        from ud2e.match.frames import FRAME_DOUBT

        from ud2e.core.frame_estimator import bundled_frame_estimator

        estimate = bundled_frame_estimator().estimate(verts, faces)
        if estimate.confidence < FRAME_DOUBT:
            print_warnings(self.command, [f"{name}: its estimated frame is uncertain (confidence "
                                          f"{estimate.confidence:.2f} < {FRAME_DOUBT}); it is used as it is (--frame "
                                          "given)"], quiet=self.quiet)
            return np.eye(3)
        return estimate.rotation

    @staticmethod
    def turn(verts, rotation):
        """`verts` turned by `rotation` about their centroid."""
        center = verts.mean(axis=0)
        return (verts - center) @ rotation.T + center

    @staticmethod
    def turn_back(verts, rotation):
        """`verts` turned back by `rotation` about their centroid (the inverse of `turn`)."""
        center = verts.mean(axis=0)
        return (verts - center) @ rotation + center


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
