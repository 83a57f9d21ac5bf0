"""benchmarks/scan_robustness.py: the scan variants of a target keep the target's own vertices where the errors
are read (dense: its vertices first; noise, holes, extra parts: its indices; the cuts: the indices they kept)."""

import numpy as np
import trimesh

from benchmarks.scan_robustness import subdivided, variants


def test_the_variants_keep_the_targets_vertices_where_errors_are_read():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    dense_verts, dense_faces = subdivided(verts, faces)
    assert len(dense_verts) > 10 * len(verts) and np.array_equal(dense_verts[: len(verts)], verts)
    out = variants(verts, faces, np.random.default_rng(0))
    cuts = {f"view from the {side} + 2 mm noise" for side in ("front", "back", "45 left", "45 right")}
    assert set(out) == {"as it is", "dense target (x2 subdivided)", "dense pair (both x2 subdivided)",
                        "point cloud, 10k points", "noise 3 mm", "holes (3 x 8 cm)", "extra parts (3 spheres)",
                        "holes 10% in 8 patches + 3 mm noise", *cuts}
    for name in [*cuts, "holes 10% in 8 patches + 3 mm noise"]:
        (cut_verts, cut_faces), dense_source, kept = out[name]
        assert not dense_source and len(cut_verts) == len(kept) and len(cut_faces) < len(faces)
        assert cut_faces.max() < len(kept)
        assert 0.0005 < np.abs(cut_verts - verts[kept]).std() < 0.005  # the clean vertices they were cut from
    assert out["point cloud, 10k points"][0].shape == (10_000, 3)
    holes = out["holes (3 x 8 cm)"][0]
    assert np.array_equal(holes[0], verts) and len(holes[1]) < len(faces)
    extra_verts, extra_faces = out["extra parts (3 spheres)"][0]
    assert np.array_equal(extra_verts[: len(verts)], verts) and extra_faces.max() == len(extra_verts) - 1
    noisy = out["noise 3 mm"][0][0]
    assert 0.001 < np.abs(noisy - verts).std() < 0.005
    assert out["dense pair (both x2 subdivided)"][1] and not out["dense target (x2 subdivided)"][1]
