"""Make the bundled demo pair: two synthetic humans from the project's own body model (CC0 data).

The source is a full-resolution body (13348 vertices); the target is another person in another pose,
re-meshed by QEM to 6000 vertices so that the two meshes share no connectivity. The ground truth (source
vertex k <-> target vertex `target_of_source[k]`) comes from the target's decimation map and lets the demo
print its correspondence error.

    python scripts/make_demo_pair.py  # writes src/ud2e/assets/demo_{source,target}.ply, demo_truth.npz
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ud2e.data import body_model
from ud2e.data.synthetic import pose_bodies, sample_parameters
from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.io import save_mesh

ASSETS = Path(__file__).resolve().parents[1] / "src" / "ud2e" / "assets"


def main() -> None:
    torch.set_num_threads(1)
    body = body_model.load_body_model("full")
    # The first man and the first woman drawn in the gait mode: different people, different strides.
    seeds = {"source": None, "target": None}
    rng = np.random.default_rng(2026)
    for _ in range(400):
        s = int(rng.integers(2**31))
        phen, pose = sample_parameters(s)
        male = phen["gender"] <= 0.5
        if seeds["source"] is None and male and pose.mode == "gait":
            seeds["source"] = s
        elif seeds["target"] is None and not male and pose.mode == "gait":
            seeds["target"] = s
        if all(seeds.values()):
            break
    posed, _ = pose_bodies(body, [seeds["source"], seeds["target"]])
    faces = np.asarray(body.faces)
    src, tgt = posed[0].astype(np.float64), posed[1].astype(np.float64)
    remeshed = decimate_mesh(tgt, faces, target_verts=6000)
    save_mesh(ASSETS / "demo_source.ply", src.astype(np.float32), faces)
    save_mesh(ASSETS / "demo_target.ply", remeshed.verts.astype(np.float32), remeshed.faces)
    np.savez(ASSETS / "demo_truth.npz", target_of_source=remeshed.vertex_map.astype(np.int32),
             seeds=np.array([seeds["source"], seeds["target"]]))
    print("seeds", seeds, "source", src.shape, "target", remeshed.verts.shape)


if __name__ == "__main__":
    main()
