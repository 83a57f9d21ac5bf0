"""The default route's constants, each varied alone, on held-out synthetic pairs with their ground truth.

The constants: the anchor weight (`ud2e.mesh.zoomout.ANCHOR_WEIGHT`, at the default K and at two other K, since
the spectral rows grow with K while the anchor's do not), the refit's robust scale (`ud2e.deform.fit.
ROBUST_SCALE`), its iterations (`ud2e.core.route.FIT_ITERATIONS`) and its smoothness (`fit_to_goals`' default). Every
variant matches the same seeded pairs of synthetic test bodies (never trained on) with the bundled model; the
table gives the mean and median map error (cm: the distance between the target vertex the map gives each
ground-truth row and the true one) and the pairs above 10 cm, the default's row first.

With --point-cloud every target is 10,000 points drawn by area from its surface (no faces), the error measured
at the point the map gives against the true vertex, and the variants are the anchor weight and K.

    .venv/bin/python benchmarks/route_constants.py --data SYNTH_TEST [--pairs 30] [--seed 0] [--threads 1]
        [--point-cloud]
"""

from __future__ import annotations

import argparse
import functools
import time
from contextlib import contextmanager

import numpy as np
import torch
import trimesh

import ud2e.core.route
import ud2e.deform.fit
from ud2e.data.pairs import sample_pairs
from ud2e.data.spec import open_dataset
from ud2e.match import Matcher, MatchOptions, default_checkpoint
from ud2e.mesh.zoomout import ANCHOR_WEIGHT


@contextmanager
def patched(module, name, value):
    old = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, old)


@contextmanager
def fit_defaults(**changes):
    with patched(ud2e.core.route, "fit_to_goals", functools.partial(ud2e.deform.fit.fit_to_goals, **changes)):
        yield


@contextmanager
def nothing():
    yield


def variants(k: int) -> dict:
    """name -> (MatchOptions, context manager factory)."""
    out = {"default": (MatchOptions(picture=False), nothing)}
    for weight in (2.0, 8.0):
        out[f"anchor {weight:g}"] = (MatchOptions(picture=False, spectral_anchor=weight), nothing)
    for other in (40, 100):
        for weight in (ANCHOR_WEIGHT / 2, ANCHOR_WEIGHT, 2 * ANCHOR_WEIGHT):
            out[f"K {other}, anchor {weight:g}"] = (MatchOptions(picture=False, spectral_k=other,
                                                                 spectral_anchor=weight), nothing)
    for scale in (1.5, 6.0):
        out[f"robust scale {scale:g}"] = (MatchOptions(picture=False),
                                          functools.partial(patched, ud2e.deform.fit, "ROBUST_SCALE", scale))
    for iterations in (10, 20):
        out[f"fit iterations {iterations}"] = (
            MatchOptions(picture=False),
            functools.partial(patched, ud2e.core.route, "FIT_ITERATIONS", iterations))
    for smoothness in (0.3, 3.0):
        out[f"fit smoothness {smoothness:g}"] = (MatchOptions(picture=False),
                                                 functools.partial(fit_defaults, smoothness=smoothness))
    return out


def point_cloud_variants() -> dict:
    """name -> (MatchOptions, context manager factory) for point-cloud targets: the anchor weight and K."""
    out = {"default": (MatchOptions(picture=False), nothing)}
    for weight in (2.0, 8.0, 16.0):
        out[f"anchor {weight:g}"] = (MatchOptions(picture=False, spectral_anchor=weight), nothing)
    return out


def sampled_points(verts: np.ndarray, faces: np.ndarray, seed: int, count: int = 10_000) -> np.ndarray:
    points, _ = trimesh.sample.sample_surface(trimesh.Trimesh(verts, faces, process=False), count, seed=seed)
    return np.asarray(points, dtype=np.float64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="held-out synthetic bodies (ud2e synth --seed 1)")
    parser.add_argument("--pairs", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--point-cloud", action="store_true", help="targets as 10k sampled points")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = open_dataset(args.data)
    matcher = Matcher.from_checkpoint(args.checkpoint or default_checkpoint())
    pairs = sample_pairs(len(data), args.pairs, args.seed)
    errors: dict[str, list[float]] = {}
    clock = time.perf_counter()
    table = point_cloud_variants() if args.point_cloud else variants(MatchOptions().spectral_k)
    for i, j in pairs:
        a, b = data[i], data[j]
        target = sampled_points(b.verts, b.faces, seed=1000 * i + j) if args.point_cloud else (b.verts, b.faces)
        positions = target if args.point_cloud else b.verts
        for name, (options, context) in table.items():
            with context():
                result = matcher.match((a.verts, a.faces), target, options)
            # ground-truth row r: source vertex a.gt_index[r] should map to target vertex b.gt_index[r]
            wrong = positions[result.correspondence[a.gt_index]] - b.verts[b.gt_index]
            errors.setdefault(name, []).append(100 * float(np.linalg.norm(wrong, axis=1).mean()))
        print(f"pair {i} -> {j}: " + ", ".join(f"{name} {values[-1]:.2f}" for name, values in errors.items()),
              flush=True)
    kind = "point-cloud targets (10k points)" if args.point_cloud else "mesh targets"
    print(f"\n{len(pairs)} synthetic pairs ({args.data}, seed {args.seed}), {kind}, bundled model, "
          f"{time.perf_counter() - clock:.0f} s\n")
    print("| variant | mean map error (cm) | median | pairs above 10 cm |\n|---|---|---|---|")
    for name, values in errors.items():
        values = np.array(values)
        print(f"| {name} | {values.mean():.2f} | {np.median(values):.2f} | {int((values > 10).sum())} |")


if __name__ == "__main__":
    main()
