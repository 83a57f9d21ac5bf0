"""Training and inference speed of UD2E-Net on this machine, printed as a Markdown table.

Rows, for each preset (paper, cpu):
- train step: one pair (both directions, all loss terms), forward + backward + Adam, data already prepared;
- pairs per hour of that step alone;
- inference of one pair as a user runs it, from the two full-resolution meshes in memory: QEM decimation of
  both to 2757 vertices, hierarchy, anchors and network tables for both, the network (one direction), and
  the full-resolution embedded deformation of the source (file reading and writing left out);
- of which decimation: the two `decimate_mesh` calls alone.
Goal (issue 4): inference <= 68 ms on 2 CPU threads (the paper: 68.32 ms on a TITAN Xp GPU); it is checked
against the whole figure, decimation included.

    python benchmarks/training.py [--threads 2] [--repeats 10] [--device cpu|cuda]

Uses FAUST registrations from ../shared/data when present (decimated to 2757), else synthetic bodies from the
shipped small body model.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from ud2e.config import load_config
from ud2e.core.inference import full_resolution_source_anchors, prepare_shape, deform_full_resolution
from ud2e.core.objective import compute_objective
from ud2e.mesh.decimate import decimate_mesh
from ud2e.nn.model import UD2ENet, count_parameters

FAUST = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faust" / "registrations"


def _pair() -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray], str]:
    if (FAUST / "tr_reg_000.ply").exists():
        from ud2e.mesh.io import load_mesh

        a, b = load_mesh(FAUST / "tr_reg_000.ply"), load_mesh(FAUST / "tr_reg_011.ply")
        return (a.verts, a.faces), (b.verts, b.faces), "FAUST tr_reg_000 / tr_reg_011 (6890 vertices)"
    from ud2e.data import body_model
    from ud2e.data.synthetic import pose_bodies

    body = body_model.load_body_model("small")
    posed, _ = pose_bodies(body, [1, 2])
    faces = np.asarray(body.faces)
    return (posed[0], faces), (posed[1], faces), "synthetic bodies (small model, 2757 vertices)"


def _time(fn, repeats: int, sync) -> float:
    fn()
    sync()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        samples.append((time.perf_counter() - t0) * 1000)
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    (sv, sf), (tv, tf), label = _pair()
    src_dec = decimate_mesh(sv, sf, 2757)
    tgt_dec = decimate_mesh(tv, tf, 2757)

    print(f"{label}; torch {torch.__version__}; device {device}; threads {args.threads}; median of {args.repeats}\n")
    print("| preset | parameters | train step, 1 pair (ms) | pairs / hour "
          "| inference, 1 pair, decimation included (ms) | of which decimation (ms) | goal | met? |")
    print("|---|---|---|---|---|---|---|---|")
    for name in ("paper", "cpu"):
        config = load_config(name)
        torch.manual_seed(0)
        model = UD2ENet(config.model).to(device)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
        gen = torch.Generator().manual_seed(0)
        src = prepare_shape(sv, sf, config.geometry, network_prepare=UD2ENet.prepare, generator=gen, decimation=src_dec)
        tgt = prepare_shape(tv, tf, config.geometry, network_prepare=UD2ENet.prepare, generator=gen, decimation=tgt_dec)
        ps, pt = src.prepared.to(device), tgt.prepared.to(device)

        def train_step() -> None:
            model.train()
            out = model(ps.inputs, pt.inputs)
            terms = compute_objective(out, ps, pt, config.losses, phase="cycle")
            optimizer.zero_grad(set_to_none=True)
            terms["total"].backward()
            optimizer.step()

        def decimation() -> None:
            decimate_mesh(sv, sf, config.geometry.decimate_to)
            decimate_mesh(tv, tf, config.geometry.decimate_to)

        def inference() -> None:
            with torch.no_grad():
                model.eval()
                a = prepare_shape(sv, sf, config.geometry, network_prepare=UD2ENet.prepare)  # decimates
                b = prepare_shape(tv, tf, config.geometry, network_prepare=UD2ENet.prepare)
                out = model(a.prepared.inputs.to(device), b.prepared.inputs.to(device), both_directions=False)
                anchors = full_resolution_source_anchors(a)
                tf_ = type(out.transforms_st)(*(t.cpu() for t in out.transforms_st))
                deform_full_resolution(a, b.center, tf_, anchors)

        step_ms = _time(train_step, args.repeats, sync)
        infer_ms = _time(inference, args.repeats, sync)
        decimation_ms = _time(decimation, args.repeats, sync)
        met = "yes" if infer_ms <= 68 else "no"
        print(
            f"| {name} | {count_parameters(model) / 1e6:.2f}M | {step_ms:.0f} | {3.6e6 / step_ms:,.0f} | "
            f"{infer_ms:.1f} | {decimation_ms:.1f} | <= 68 | {met} |"
        )


if __name__ == "__main__":
    main()
