"""`ud2e retrieve`: template retrieval, the candidates whose global features are nearest to a query's.

Writes OUT/retrieval.json (ranked names and cosine similarities) and OUT/retrieval.png (the query, then the
top k). A candidate that cannot be read or prepared is skipped with a one-line warning on stderr (and listed
under "skipped" in retrieval.json); only when none is left does the command fail. With --cache the candidate features go to OUT/embeddings.npz and are reused by a later run with the
same checkpoint, candidate spec, candidate count, geometry settings and seed (delete the file after editing
candidate meshes in place).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from pathlib import Path

from ud2e.cli.common import UsageError, print_warnings
from ud2e.cli.latent_common import (NetworkFrame, add_common_arguments, check_out, make_out, network_scale, open_model,
                                   read_mesh)
from ud2e.cli.latent_common import write_json

CACHE_FORMAT = "ud2e-embeddings-v2"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("retrieve", help="nearest shapes to a query by cosine similarity of global features")
    p.add_argument("query", help="query mesh file")
    p.add_argument("--candidates", required=True, help="a folder of meshes or a dataset spec (faust:ROOT, ...)")
    p.add_argument("-k", type=int, default=5, help="how many shapes to return")
    p.add_argument("--cache", action="store_true", help="keep candidate features in OUT/embeddings.npz, reuse them")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no warnings on stderr")
    add_common_arguments(p)
    return p


def _fingerprint(checkpoint: Path, spec: str, count: int, config, seed: int, frame: str) -> str:
    digest = hashlib.sha256()
    with open(checkpoint, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    settings = {"spec": spec, "count": count, "geometry": config.geometry.__dict__, "seed": seed, "scale": "human",
                "frame": frame}
    digest.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return digest.hexdigest()


def _embed_candidates(model, config, dataset, args, frame) -> tuple[list[int], list[str], list, list[dict]]:
    """Global features of every candidate that can be read and prepared (each turned into the network's frame by
    `frame`); the others are skipped and listed."""
    from tqdm import tqdm

    from ud2e.apps.latent import global_embedding, prepare_mesh
    from ud2e.mesh.validate import validate_mesh

    indices, names, rows, skipped = [], [], [], []
    for i in tqdm(range(len(dataset)), desc="embedding candidates", disable=args.quiet, file=sys.stderr):
        try:
            shape = dataset[i]
            verts, faces = _shape_mesh(shape, dataset)
            fixed, _ = validate_mesh(verts, faces, name=shape.name)
            verts = fixed.verts * network_scale(fixed.verts)
            verts = frame.turn(verts, frame.rotation(verts, fixed.faces, f"candidate {i} ({shape.name})"))
            prepared = prepare_mesh(verts, fixed.faces, config.geometry, seed=args.seed)
        except (ValueError, OSError, RuntimeError, IndexError) as err:
            reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            skipped.append({"index": i, "reason": reason})
            continue
        rows.append(global_embedding(model, prepared))
        names.append(shape.name)
        indices.append(i)
    # after the progress bar, so that the lines stay whole
    print_warnings("retrieve", [f"skipped candidate {s['index']}: {s['reason']}" for s in skipped], quiet=args.quiet)
    return indices, names, rows, skipped


def _load_cache(path: Path, fingerprint: str):
    import numpy as np

    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["format"]) != CACHE_FORMAT or str(data["fingerprint"]) != fingerprint:
                return None
            indices = [int(i) for i in data["indices"]]
            return indices, [str(n) for n in data["names"]], data["features"].astype(np.float32)
    except (OSError, KeyError, ValueError):
        return None  # a damaged or foreign cache is recomputed, never trusted


def _save_cache(path: Path, fingerprint: str, indices: list[int], names: list[str], features) -> None:
    import numpy as np

    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    try:
        np.savez(tmp, format=CACHE_FORMAT, fingerprint=fingerprint, indices=np.array(indices, dtype=np.int64),
                 names=np.array(names), features=features)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _shape_mesh(shape, dataset):
    """A dataset shape in metres (its own or the dataset's factor; FAUST_r shapes are about 1 tall)."""
    import numpy as np

    scale = getattr(shape, "scale_to_metres", None) or getattr(dataset, "scale_to_metres", None) or 1.0
    return np.asarray(shape.verts, dtype=np.float64) * float(scale), shape.faces


def run(args: argparse.Namespace) -> int:
    import torch

    from ud2e.apps.latent import global_embedding, prepare_mesh, rank_by_similarity
    from ud2e.data.spec import open_dataset
    from ud2e.outputs import output_errors
    from ud2e.viz.render import Panel, position_colors, render_panels

    if args.k < 1:
        raise UsageError(f"-k must be >= 1, got {args.k}")
    out = check_out(args)
    query_mesh, query_fixed = read_mesh(args.query)
    query_verts = query_fixed.verts * network_scale(query_fixed.verts)
    dataset = open_dataset(args.candidates)
    if len(dataset) == 0:
        raise UsageError(f"--candidates {args.candidates} holds no shapes")
    model, config, ckpt = open_model(args)
    frame = NetworkFrame(args.frame, "retrieve", quiet=args.quiet)  # after every check: it is work
    query_verts = frame.turn(query_verts, frame.rotation(query_verts, query_fixed.faces, str(args.query)))
    make_out(out)

    cache_path = out / "embeddings.npz"
    fingerprint = _fingerprint(ckpt, str(args.candidates), len(dataset), config, args.seed, args.frame) if args.cache else ""
    cached = _load_cache(cache_path, fingerprint) if args.cache else None
    skipped: list[dict] = []
    if cached is not None:
        indices, names, features = cached
    else:
        indices, names, rows, skipped = _embed_candidates(model, config, dataset, args, frame)
        if not rows:
            raise UsageError(f"--candidates {args.candidates}: none of its {len(dataset)} shapes could be read")
        features = torch.stack(rows).numpy()
        if args.cache:
            with output_errors(out):
                _save_cache(cache_path, fingerprint, indices, names, features)

    query = prepare_mesh(query_verts, query_fixed.faces, config.geometry, seed=args.seed)
    result = rank_by_similarity(global_embedding(model, query), torch.as_tensor(features), args.k)
    ranked = [
        {"rank": r + 1, "index": indices[i], "name": names[i], "similarity": float(s)}
        for r, (i, s) in enumerate(zip(result.index, result.similarity))
    ]
    with output_errors(out):
        write_json(out / "retrieval.json", {
            "query": str(args.query), "candidates": str(args.candidates), "checkpoint": str(ckpt),
            "num_candidates": len(names), "k": len(ranked), "results": ranked, "skipped": skipped,
        })

    qv, qf = query_mesh.verts, query_mesh.faces
    panels = [Panel(qv, qf, position_colors(qv), f"query {Path(args.query).stem}")]
    for item in ranked:
        verts, faces = _shape_mesh(dataset[item["index"]], dataset)
        title = f"{item['rank']}. {item['name']}\ncos {item['similarity']:.4f}"
        panels.append(Panel(verts, faces, position_colors(verts), title))
    with output_errors(out):
        render_panels(panels, out / "retrieval.png", panel_size=2.5)
    best = ranked[0]
    print(f"best: {best['name']} (cos {best['similarity']:.4f}); wrote {out / 'retrieval.json'} and retrieval.png")
    return 0
