"""Speed of the geometry pipeline on this CPU: hierarchy, decimation, anchors and embedded deformation.

Run: ``python benchmarks/geometry.py [--threads 2] [--repeats 7]``. Prints a Markdown table (median of the
repeats after one warm-up call). Uses the FAUST registration ../shared/data/faust/registrations/tr_reg_000.ply
when present, else an icosphere. Rows whose module is missing print "unavailable".
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import trimesh

from ud2e.deform.assignment import Anchors, graph_sigma, knn_anchors, trace_propagation_anchors
from ud2e.deform.embedded import apply_embedded_deformation, node_affine_maps
from ud2e.deform.rotation import rotation_6d_to_matrix

FAUST = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "faust" / "registrations" / "tr_reg_000.ply"
SIZES = (2_757, 10_000, 100_000, 1_000_000)  # 2757: a training mesh

try:
    from ud2e.mesh.decimate import decimate_mesh
except ImportError:
    decimate_mesh = None
try:
    from ud2e.mesh.graph import mesh_edge_index
    from ud2e.mesh.hierarchy import build_hierarchy
except ImportError:
    mesh_edge_index = build_hierarchy = None


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn`` in milliseconds, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def load_source() -> tuple[np.ndarray, np.ndarray, str]:
    """The FAUST registration (6890 vertices) when present, else an icosphere (10242 vertices)."""
    if FAUST.exists():
        mesh = trimesh.load(FAUST, process=False)
        return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), "FAUST tr_reg_000"
    mesh = trimesh.creation.icosphere(subdivisions=5)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64), "icosphere-5"


def simple_decimate(verts: np.ndarray, faces: np.ndarray, target_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """Fallback when ud2e.mesh.decimate is missing: fast-simplification straight away."""
    import fast_simplification

    reduction = 1.0 - target_verts / verts.shape[0]
    out_verts, out_faces = fast_simplification.simplify(verts, faces, target_reduction=reduction, agg=3)
    return np.asarray(out_verts, dtype=np.float64), np.asarray(out_faces, dtype=np.int64)


def undirected_edges(faces: np.ndarray) -> torch.Tensor:
    mesh = trimesh.Trimesh(np.zeros((int(faces.max()) + 1, 3)), faces, process=False)
    e = torch.from_numpy(np.array(mesh.edges_unique, dtype=np.int64)).T
    return torch.cat([e, e.flip(0)], dim=1)


def deformation_graph(verts: np.ndarray, faces: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, str]:
    """A ~430-node graph: the coarsest level of a 4-level hierarchy of the 2757-vertex mesh (or a QEM fallback)."""
    if build_hierarchy is not None:
        dec_v, dec_f = (decimate_mesh(verts, faces, 2757)[:2] if decimate_mesh else simple_decimate(verts, faces, 2757))
        v = torch.from_numpy(np.asarray(dec_v)).float()
        hierarchy = build_hierarchy(v, mesh_edge_index(torch.from_numpy(np.asarray(dec_f)), v.shape[0]),
                                    generator=torch.Generator().manual_seed(0))
        return hierarchy.graph.verts.float(), hierarchy.graph.edge_index, "hierarchy level 4"
    v, f = simple_decimate(verts, faces, 430)
    return torch.from_numpy(v).float(), undirected_edges(f), "QEM to 430 (hierarchy unavailable)"


def blend_sparse(affine: torch.Tensor, anchors: Anchors) -> torch.Tensor:
    """Alternative blend: a (V x N) CSR matrix built from the anchors, times the (N, 12) node maps."""
    num_verts, k = anchors.index.shape
    crow = torch.arange(0, num_verts * k + 1, k)
    flat_index, order = torch.sort(anchors.index, dim=1)  # CSR wants sorted columns within a row
    values = torch.gather(anchors.weight, 1, order)
    csr = torch.sparse_csr_tensor(crow, flat_index.reshape(-1), values.reshape(-1), (num_verts, affine.shape[0]))
    return csr @ affine


def blend_gather(affine: torch.Tensor, anchors: Anchors) -> torch.Tensor:
    """Alternative blend: gather a (V, K, 12) tensor and sum it with the weights."""
    return (affine[anchors.index] * anchors.weight[..., None]).sum(dim=1)


def scaling_note(small_ms: float, large_ms: float, factor: float, *, tolerance: float = 0.2) -> str:
    """What two timings say about scaling, and nothing more: the measured ratio against linear.

    Args:
        small_ms, large_ms: the times at a size and at `factor` times that size.
        factor: the ratio of the two sizes (linear scaling takes `factor` times longer).
        tolerance: ratios within this fraction of linear read as linear.
    """
    ratio = large_ms / small_ms
    per_vertex = ratio / factor
    if abs(per_vertex - 1.0) <= tolerance:
        verdict = "about linear"
    elif per_vertex > 1.0:
        verdict = f"super-linear: {per_vertex:.1f} times the time per vertex at the larger size"
    else:
        verdict = f"sub-linear: {per_vertex:.2f} times the time per vertex at the larger size"
    return f"x{factor:g} the vertices took x{ratio:.1f} the time ({verdict})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (default 2)")
    parser.add_argument("--repeats", type=int, default=7, help="timed calls per row after one warm-up (default 7)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
    warnings.filterwarnings("ignore", message="Sparse invariant checks")
    rows: list[tuple[str, str, float | None, str, bool | None]] = []

    verts, faces, source = load_source()
    # (a) hierarchy of a 2757-vertex mesh, (b) decimation of the 6890-vertex mesh.
    if build_hierarchy is not None:
        dec_v, dec_f = (decimate_mesh(verts, faces, 2757)[:2] if decimate_mesh else simple_decimate(verts, faces, 2757))
        v = torch.from_numpy(np.asarray(dec_v)).float()
        e = mesh_edge_index(torch.from_numpy(np.asarray(dec_f)), v.shape[0])
        gen = torch.Generator().manual_seed(0)
        ms = median_ms(lambda: build_hierarchy(v, e, generator=gen), args.repeats)
        rows.append(("build_hierarchy (4 levels)", f"{v.shape[0]} verts ({source})", ms, "<= 10 ms", ms <= 10))
    else:
        rows.append(("build_hierarchy (4 levels)", "2757 verts", None, "<= 10 ms", None))
    if decimate_mesh is not None:
        ms = median_ms(lambda: decimate_mesh(verts, faces, 2757), args.repeats)
        rows.append(("decimate_mesh -> 2757", f"{verts.shape[0]} verts ({source})", ms, "<= 50 ms", ms <= 50))
    else:
        rows.append(("decimate_mesh -> 2757", "6890 verts", None, "<= 50 ms", None))

    # (c), (d) anchors and deformation of random points around the deformation graph.
    nodes, edge_index, graph_source = deformation_graph(verts, faces)
    num_nodes = nodes.shape[0]
    gen = torch.Generator().manual_seed(1)
    sigma = float(graph_sigma(nodes, edge_index)[0])
    rot = rotation_6d_to_matrix(torch.randn(num_nodes, 6, generator=gen))
    trans = 0.05 * torch.randn(num_nodes, 3, generator=gen)
    deform_ms = {}
    for size in SIZES:
        home = torch.randint(0, num_nodes, (size,), generator=gen)
        points = nodes[home] + sigma * torch.randn(size, 3, generator=gen)
        label = f"{size:,} verts, N={num_nodes}"
        ms = median_ms(lambda: trace_propagation_anchors(points, home, nodes, edge_index), args.repeats)
        anchors = trace_propagation_anchors(points, home, nodes, edge_index)
        rows.append((f"trace+propagation anchors (K={anchors.index.shape[1]})", label, ms, "", None))
        ms = median_ms(lambda: apply_embedded_deformation(points, nodes, rot, trans, anchors), args.repeats)
        deform_ms[size] = ms
        goal = "<= 200 ms" if size == 1_000_000 else ""
        rows.append(("embedded deformation, forward", label, ms, goal, ms <= 200 if goal else None))

        def forward_backward() -> None:
            r, t = rot.clone().requires_grad_(True), trans.clone().requires_grad_(True)
            apply_embedded_deformation(points, nodes, r, t, anchors).sum().backward()

        rows.append(("embedded deformation, fwd+bwd", label, median_ms(forward_backward, args.repeats), "", None))

        def anchors_and_deform() -> None:
            a = trace_propagation_anchors(points, home, nodes, edge_index)
            apply_embedded_deformation(points, nodes, rot, trans, a)

        ms = median_ms(anchors_and_deform, args.repeats)
        rows.append(("anchors + deformation forward", label, ms, goal, ms <= 200 if goal else None))
        ms = median_ms(lambda: knn_anchors(points, nodes, 7, edge_index=edge_index), args.repeats)
        rows.append(("kNN anchors (k=7, cKDTree)", label, ms, "", None))

        # Blend strategies for eq. 1 (the library uses embedding_bag); the gather needs (V, K, 12) memory.
        affine = node_affine_maps(nodes, rot, trans).reshape(num_nodes, 12)
        blends = {
            "blend: embedding_bag (used)": lambda: F.embedding_bag(
                anchors.index, affine, per_sample_weights=anchors.weight, mode="sum"
            ),
            "blend: sparse CSR, incl. build": lambda: blend_sparse(affine, anchors),
        }
        if size <= 100_000:
            blends["blend: gather (V,K,12) + sum"] = lambda: blend_gather(affine, anchors)
        for name, blend in blends.items():
            rows.append((name, label, median_ms(blend, args.repeats), "", None))

    print(f"\nGeometry benchmark: torch {torch.__version__}, {args.threads} thread(s), median of {args.repeats} "
          f"after a warm-up; source mesh {source}; deformation graph: {graph_source}; "
          f"load average {os.getloadavg()[0]:.2f}\n")
    print("| operation | size | median ms | goal | met? |")
    print("|---|---|---|---|---|")
    for name, size, ms, goal, met in rows:
        ms_text = "unavailable" if ms is None else f"{ms:.1f}"
        met_text = "" if met is None else ("yes" if met else "no")
        print(f"| {name} | {size} | {ms_text} | {goal} | {met_text} |")
    per_vertex = ", ".join(f"{size:,}: {1e6 * ms / size:.0f}" for size, ms in deform_ms.items())
    print(f"\nEmbedded deformation forward, ns per vertex: {per_vertex}; from 100,000 to 1,000,000 vertices "
          f"{scaling_note(deform_ms[100_000], deform_ms[1_000_000], 10)}.")


if __name__ == "__main__":
    main()
