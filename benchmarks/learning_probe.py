"""Learning probe: does an objective teach a small UD2E-Net correspondence at full articulation?

Eight gait poses of one synthetic person at full amplitude train a 0.1M-parameter network (500-vertex bodies,
one torch thread); four other poses of the same person are held out. Every variant trains from the same seed
on the same pairs; C_De (cm, full resolution, all ordered pairs within each set, eval mode) is printed for the
training poses and the held-out poses, next to the identity (the source centred on the target), and, with
`--every`, as a curve against the pairs seen.

    .venv/bin/python benchmarks/learning_probe.py                       # paper objective, 3000 steps
    .venv/bin/python benchmarks/learning_probe.py --variants paper,intrinsic --every 500

Variants are named `LossWeights` overrides (see VARIANTS); `--set key=value,...` adds one of your own.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ud2e.config import GeometryConfig, LossWeights, ModelConfig, RunConfig, TrainConfig
from ud2e.core.checkpoint import load_checkpoint
from ud2e.core.inference import predict_pair, prepare_shape
from ud2e.core.metrics import deformation_error
from ud2e.data.posed import ShapeList, one_person_poses
from ud2e.nn.model import UD2ENet
from ud2e.train.loop import train

MODEL = ModelConfig(channels=(16, 16, 32, 32), global_dim=64, canonical_dim=10, intrinsic_hidden=32,
                    extrinsic_hidden=(32, 32), decoder_channels=32, head_hidden=32, aligned_ei_ae=True)
GEOMETRY = GeometryConfig(decimate_to=500, levels=4)
VARIANTS: dict[str, dict[str, float]] = {
    "paper": {},
    "paper, no MMD, edge+lap x1000": {"mmd": 0.0, "edge": 5.0, "laplacian": 5.0},
    "paper + intrinsic": {"commutativity": 10.0, "orthogonality": 1.0, "bijectivity": 1.0},
    "paper + commutativity": {"commutativity": 10.0},
}


def probe_config(steps: int, weights: LossWeights, model: ModelConfig = MODEL, near_pairs: int = 0) -> RunConfig:
    """The probe's run: the paper's schedule shape with the cycle term kept throughout (as the cpu preset);
    with `near_pairs`, the pair curriculum widens from that many nearest shapes to all over half the steps."""
    train_cfg = TrainConfig(steps=steps, workers=0, val_every=steps, val_pairs=2, checkpoint_every=steps,
                            log_every=50, cycle_min_steps=steps, cycle_patience=3, cycle_max_fraction=1.0,
                            near_pairs=near_pairs, near_pairs_until=steps // 2 if near_pairs else 0)
    return RunConfig(name="probe", model=model, geometry=GEOMETRY, losses=weights, train=train_cfg)


def prepared_pairs(shapes) -> list:
    gen = torch.Generator().manual_seed(0)
    prepared = [prepare_shape(s.verts, s.faces, GEOMETRY, network_prepare=UD2ENet.prepare, generator=gen,
                              decimation=s.decimated) for s in shapes]
    return list(itertools.permutations(prepared, 2))


def mean_c_de(model: UD2ENet | None, pairs) -> float:
    """Mean C_De (m) over the pairs; None: the identity (source centred on the target)."""
    values = []
    for src, tgt in pairs:
        if model is None:
            deformed = src.verts - src.center + tgt.center
        else:
            deformed, _ = predict_pair(model, src, tgt)
        every = np.arange(len(src.verts))
        values.append(deformation_error(deformed, tgt.verts, every, every))
    return float(np.mean(values))


def run_variant(name: str, weights: LossWeights, steps: int, every: int, train_set, train_pairs, held_pairs,
                work: Path, model_config: ModelConfig = MODEL, near_pairs: int = 0) -> dict:
    out = work / name.replace(" ", "_").replace(",", "").replace("+", "").replace("(", "").replace(")", "")
    config = probe_config(steps, weights, model_config, near_pairs)
    torch.manual_seed(0)
    curve, t0 = [], time.perf_counter()
    marks = list(range(every, steps, every)) + [steps] if every else [steps]
    for k, until in enumerate(marks):
        train(config, train_set, out, until=until, resume=k > 0, progress=False)
        model = UD2ENet(model_config)
        model.load_state_dict(load_checkpoint(out / "checkpoint.pt")["model"])
        row = {"steps": until, "train_c_de": 100 * mean_c_de(model, train_pairs),
               "held_c_de": 100 * mean_c_de(model, held_pairs)}
        curve.append(row)
        print(f"  {name}: step {until}: training {row['train_c_de']:.2f} cm, held-out {row['held_c_de']:.2f} cm",
              flush=True)
    return {"name": name, "weights": dataclasses.asdict(weights), "curve": curve,
            "seconds": time.perf_counter() - t0}


def parse_set(text: str) -> dict[str, float]:
    pairs = [item.split("=") for item in text.split(",") if item]
    return {k.strip(): float(v) for k, v in pairs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", default="paper", help=f"comma-separated names of {list(VARIANTS)}")
    parser.add_argument("--set", default=None, help="an extra variant: LossWeights overrides key=value,...")
    parser.add_argument("--steps", type=int, default=3000, help="training steps (one pair each), default 3000")
    parser.add_argument("--every", type=int, default=0, help="also score every N steps (a curve); 0: end only")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as measured)")
    parser.add_argument("--lookup", action="store_true", help="add the target lookup stage (ModelConfig.lookup)")
    parser.add_argument("--near-pairs", type=int, default=0,
                        help="pair curriculum: start from each source's N nearest shapes (0: off, default)")
    parser.add_argument("--json", type=Path, default=None, help="write every curve to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    shapes = one_person_poses(12, mode="gait", seed=1, decimate_to=500, amplitude=1.0)
    train_set = ShapeList(shapes[:8])
    train_pairs, held_pairs = prepared_pairs(shapes[:8]), prepared_pairs(shapes[8:])
    identity = (100 * mean_c_de(None, train_pairs), 100 * mean_c_de(None, held_pairs))
    variants = {name: VARIANTS[name] for name in args.variants.split(",") if name}
    if args.set:
        variants[f"custom {args.set}"] = parse_set(args.set)
    model_config = dataclasses.replace(MODEL, lookup=args.lookup)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, overrides in variants.items():
            weights = dataclasses.replace(LossWeights(), **overrides)
            name = f"{name} (lookup)" if args.lookup else name
            name = f"{name} (near pairs {args.near_pairs})" if args.near_pairs else name
            results.append(run_variant(name, weights, args.steps, args.every, train_set, train_pairs,
                                       held_pairs, Path(tmp), model_config, args.near_pairs))
    print(f"\nC_De after {args.steps} steps (cm; 8 training poses, 56 pairs; 4 held-out poses, 12 pairs; "
          f"{args.threads} thread(s))\n")
    print("| objective | training poses | held-out poses | x identity (train / held-out) | s |")
    print("|---|---|---|---|---|")
    print(f"| identity | {identity[0]:.2f} | {identity[1]:.2f} | 1.00 / 1.00 | - |")
    for r in results:
        last = r["curve"][-1]
        print(f"| {r['name']} | {last['train_c_de']:.2f} | {last['held_c_de']:.2f} | "
              f"{last['train_c_de'] / identity[0]:.2f} / {last['held_c_de'] / identity[1]:.2f} | {r['seconds']:.0f} |")
    if args.json:
        args.json.write_text(json.dumps({"identity": identity, "steps": args.steps, "results": results}, indent=1))


if __name__ == "__main__":
    main()
