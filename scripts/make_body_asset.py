"""Make the small shipped body model, ud2e/assets/anny_small.* (run once; documents how the asset was made).

1. Build (or load from ~/.cache/anny) anny's compact model data for the "anny-noeyes-notongue" topology.
2. Decimate its rest template to 2757 vertices with ud2e's QEM decimator (fast-simplification, manifold checked).
3. Project every decimated vertex onto the full-resolution rest surface (closest point, barycentric
   coordinates on its triangle) and re-topologise the model data there with anny's
   ``apply_retopology`` (blend shapes and skinning weights interpolated barycentrically).
4. Store the data as float32 safetensors, the vertex maps (npz) and a JSON with the settings and the
   measured error of the small model against the full one (barycentric interpolation of the full
   model's posed vertices, over random adult shapes and poses of ``ud2e.data.poses``).

Usage: python scripts/make_body_asset.py [--out src/ud2e/assets] [--check 64]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from ud2e.data import body_model, poses
from ud2e.mesh.decimate import decimate_mesh, is_edge_manifold

TARGET_VERTS = 2757
FROM_MODEL_DATA = {"pose_parameterization": "local-ref", "bone_orientation": "cached", "root_identity_orientation": False}


def full_model_data():
    """anny's compact model data exactly as ``anny.Anny(topology=...)`` builds it (float64)."""
    from anny.models import build_compact_model_data
    from anny.models.model_data import RigConfig, TopologyConfig

    return build_compact_model_data(
        rig=RigConfig.from_string("anny"),
        topology=TopologyConfig.from_string(body_model.TOPOLOGY),
        local_changes="none",
        facial_actions="none",
        phenotypes="default",
        rank=None,
    )


def project_to_surface(
    verts: np.ndarray, faces: np.ndarray, points: np.ndarray, candidates: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Vertex indices (N, 3) and barycentric coordinates (N, 3) of the closest surface point of each point.

    The closest point is searched on the ``candidates`` triangles whose centroids are nearest (the
    decimated vertices lie within millimetres of the surface, so the true closest triangle is among them).
    """
    centroids = verts[faces].mean(axis=1)
    _, near = cKDTree(centroids).query(points, k=candidates)  # (N, C)
    tri = verts[faces[near.reshape(-1)]]
    repeated = np.repeat(points, candidates, axis=0)
    closest = trimesh.triangles.closest_point(tri, repeated)
    dist = np.linalg.norm(closest - repeated, axis=1).reshape(-1, candidates)
    best = dist.argmin(axis=1)
    triangle = near[np.arange(len(points)), best]
    chosen = closest.reshape(-1, candidates, 3)[np.arange(len(points)), best]
    corners = faces[triangle].astype(np.int64)
    bary = np.clip(trimesh.triangles.points_to_barycentric(verts[corners], chosen), 0.0, None)
    return corners, bary / bary.sum(axis=1, keepdims=True)


def make_asset(out_dir: Path, num_check: int) -> dict:
    import anny
    from anny.models.model_transforms import apply_retopology

    torch.set_num_threads(1)
    data = full_model_data()
    verts = data.template_vertices.numpy()
    faces = data.faces.numpy().astype(np.int64)
    dec = decimate_mesh(verts, faces, target_verts=TARGET_VERTS)
    if dec.verts.shape[0] != TARGET_VERTS or not is_edge_manifold(dec.faces):
        raise RuntimeError(f"decimation gave {dec.verts.shape[0]} vertices, manifold={is_edge_manifold(dec.faces)}")
    index, bary = project_to_surface(verts, faces, dec.verts)
    small_rest = np.einsum("nk,nkc->nc", bary, verts[index])
    small = apply_retopology(
        data,
        torch.from_numpy(small_rest),
        torch.from_numpy(dec.faces),
        torch.from_numpy(index),
        torch.from_numpy(bary),
    )
    small = dataclasses.replace(
        small,
        **{
            f.name: getattr(small, f.name).to(torch.float32)
            for f in dataclasses.fields(small)
            if isinstance(getattr(small, f.name), torch.Tensor) and getattr(small, f.name).is_floating_point()
        },
    )
    rest_mesh = trimesh.Trimesh(small_rest, dec.faces, process=False)
    full_to_small = cKDTree(small_rest).query(verts)[1].astype(np.int64)
    small_to_full = index[np.arange(len(index)), bary.argmax(axis=1)]
    counts = np.bincount(full_to_small, minlength=TARGET_VERTS).astype(np.float64)

    out_dir.mkdir(parents=True, exist_ok=True)
    model_file = out_dir / body_model.ASSET_MODEL
    small.save_safetensors(model_file)
    os.chmod(model_file, 0o644)
    np.savez_compressed(
        out_dir / body_model.ASSET_MAPS,
        full_to_small=full_to_small,
        small_to_full=small_to_full,
        reference_index=index,
        reference_weight=bary.astype(np.float32),
        center_weights=counts / counts.sum(),
    )

    # Error of the float32 small model against the float64 full model, interpolated at the same points.
    full = anny.Anny(topology=body_model.TOPOLOGY).eval()
    small_model = anny.Anny.from_model_data(small, **FROM_MODEL_DATA).to(torch.float32).eval()
    rng = np.random.default_rng(0)
    phens = [body_model.sample_phenotypes(rng) for _ in range(num_check)]
    pose_samples = [poses.sample_pose(rng) for _ in range(num_check)]
    params = np.stack([poses.pose_parameters(p, full.bone_labels) for p in pose_samples])
    with torch.no_grad():
        kw64 = {k: torch.tensor([p[k] for p in phens], dtype=torch.float64) for k in body_model.PHENOTYPES}
        ref = full(pose_parameters=torch.from_numpy(params).double(), phenotype_kwargs=kw64)["vertices"].numpy()
        kw32 = {k: v.float() for k, v in kw64.items()}
        got = small_model(pose_parameters=torch.from_numpy(params), phenotype_kwargs=kw32)["vertices"].numpy()
    ref_small = np.einsum("nk,bnkc->bnc", bary, ref[:, index])
    err = np.linalg.norm(got - ref_small, axis=-1)
    nearest_gap = np.linalg.norm(verts - small_rest[full_to_small], axis=1)
    info = {
        "anny_version": anny.__version__,
        "topology": body_model.TOPOLOGY,
        "num_verts": TARGET_VERTS,
        "num_faces": int(dec.faces.shape[0]),
        "watertight": bool(rest_mesh.is_watertight),
        "euler_number": int(rest_mesh.euler_number),
        "decimation": "ud2e.mesh.decimate.decimate_mesh (fast-simplification QEM), positions projected on the surface",
        "dtype": "float32",
        "num_blendshapes": int(small.blendshapes.shape[0]),
        "from_model_data": FROM_MODEL_DATA,
        "check_samples": num_check,
        "max_vertex_error_m": float(err.max()),
        "mean_vertex_error_m": float(err.mean()),
        "full_to_small_max_gap_m": float(nearest_gap.max()),
        "full_to_small_mean_gap_m": float(nearest_gap.mean()),
        "model_bytes": os.path.getsize(model_file),
    }
    (out_dir / body_model.ASSET_INFO).write_text(json.dumps(info, indent=2) + "\n")
    return info


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "src" / "ud2e" / "assets")
    parser.add_argument("--check", type=int, default=64, help="random bodies for the error measurement")
    args = parser.parse_args()
    start = time.perf_counter()
    info = make_asset(args.out, args.check)
    print(json.dumps(info, indent=2))
    print(f"done in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
