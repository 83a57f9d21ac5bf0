"""What the label-free functional-map terms cost in a training step of the `cpu` preset, measured in one run.

Rows: one pair, forward + objective + backward + Adam, data already prepared (as `ud2e train` has it from its
loader), with the terms off (the paper's objective) and on (orthogonality 1, commutativity 10, bijectivity 1,
the probe's weights); the extra time of "on" as a share of its step. Per-shape preparation of the eigenbasis
(once per shape, cached with it) is timed on its own row. Goal (issue 15): the terms cost at most 25% of a step.

    python benchmarks/fmap_cost.py [--threads 1] [--repeats 20]

Synthetic bodies from the shipped small body model (2757 vertices), decimated as the preset trains.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import torch

from ud2e.config import load_config
from ud2e.core.objective import compute_objective
from ud2e.data.posed import ShapeList, one_person_poses
from ud2e.mesh.spectral import laplace_beltrami_basis
from ud2e.nn.model import UD2ENet
from ud2e.train.pair_stream import PairStream

TERMS_ON = {"orthogonality": 1.0, "commutativity": 10.0, "bijectivity": 1.0}


def _median_ms(fn, repeats: int) -> float:
    fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(1000 * (time.perf_counter() - t0))
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as training runs)")
    parser.add_argument("--repeats", type=int, default=20, help="timed steps per row (default 20)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = load_config("cpu")
    shapes = ShapeList(one_person_poses(2, decimate_to=config.geometry.decimate_to))
    stream = PairStream(shapes, config.geometry, seed=0, network_prepare=UD2ENet.prepare, spectral=True)
    src, tgt = stream[0]
    torch.manual_seed(0)
    model = UD2ENet(config.model)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-5)
    rows = {}
    for label, weights in (("off (the paper's objective)", config.losses),
                           ("on (orth 1, comm 10, bij 1)", dataclasses.replace(config.losses, **TERMS_ON))):
        def step(weights=weights) -> None:
            out = model(src.inputs, tgt.inputs)
            total = compute_objective(out, src, tgt, weights, phase="cycle")["total"]
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()

        rows[label] = _median_ms(step, args.repeats)
    verts, faces = stream.mesh(0)
    basis_ms = _median_ms(lambda: laplace_beltrami_basis(verts, faces, config.geometry.spectral_k), 3)
    off, on = rows.values()
    print(f"cpu preset, {len(verts)}-vertex training meshes, {config.geometry.spectral_k} eigenfunctions, "
          f"{config.geometry.spectral_samples} samples; torch threads {args.threads}; median of {args.repeats}\n")
    print("| functional-map terms | training step, 1 pair (ms) |\n|---|---|")
    for label, ms in rows.items():
        print(f"| {label} | {ms:.0f} |")
    print(f"\nshare of the step with the terms on: {100 * (on - off) / on:.1f}% (goal <= 25%)")
    print(f"eigenbasis of one training mesh (once per shape, cached): {basis_ms:.0f} ms")


if __name__ == "__main__":
    main()
