"""Tests of ud2e.core.route: the default route after the deformation, on prepared shapes without a network."""

import numpy as np
import pytest
import torch

from ud2e.config import GeometryConfig
from ud2e.core.inference import prepare_shape
from ud2e.core.route import SpectralSettings, refine_route
from ud2e.deform.embedded import identity_transforms
from ud2e.match.options import MatchOptions
from ud2e.mesh.zoomout import ANCHOR_WEIGHT
from tests.mesh.test_zoomout import bumpy_body

SMALL = SpectralSettings(k=16, samples=150)


def _prepared(verts, faces, seed=0):
    return prepare_shape(verts, faces, GeometryConfig(decimate_to=300), generator=torch.Generator().manual_seed(seed))


@pytest.fixture(scope="module")
def body():
    verts, faces, _ = bumpy_body(3)  # 642 vertices, no symmetry
    return _prepared(verts, faces)


def test_match_options_hand_the_route_their_settings():
    """`ud2e evaluate` builds SpectralSettings(k=...) where `ud2e match` passes MatchOptions.spectral: the
    defaults of the two must be one route."""
    assert MatchOptions().spectral == SpectralSettings()
    assert SpectralSettings() == (70, 1000, None)
    assert SpectralSettings().anchor_weight(point_cloud=False) == ANCHOR_WEIGHT
    chosen = MatchOptions(spectral_k=16, spectral_samples=150, spectral_anchor=2.0).spectral
    assert chosen == SpectralSettings(k=16, samples=150, anchor=2.0)


def test_onto_itself_the_refitted_route_stays_the_identity(body):
    """Identity deformation onto an identical copy: the refined map is the identity, the refit asks for no
    motion (the dense step only settles the decimation's QEM-moved vertices on the full surface, far below an
    edge), the orientation is kept and nothing is warned about."""
    num_nodes = len(body.prepared.nodes)
    route = refine_route(body, body, body.verts.copy(), identity_transforms(num_nodes), SMALL)
    np.testing.assert_array_equal(route.correspondence, np.arange(len(body.verts)))
    edge = np.linalg.norm(body.verts[body.faces[:, 0]] - body.verts[body.faces[:, 1]], axis=1).mean()
    np.testing.assert_allclose(route.deformed, body.verts, atol=0.02 * edge)
    plain = refine_route(body, body, body.verts.copy(), identity_transforms(num_nodes), SMALL, surface_rounds=0)
    np.testing.assert_allclose(plain.deformed, body.verts, atol=1e-5)
    assert route.target_to_source is None  # refitted: the other way comes from the deformation
    assert route.report["spectral"]["k"] == 16 and route.report["spectral"]["orientation_score"] == pytest.approx(1.0)
    assert route.report["fit"]["map_gap_after"] < 0.02 * edge and plain.report["fit"]["map_gap_after"] < 1e-5
    assert route.warnings == [] and set(route.seconds) == {"spectral", "fit"}


def test_without_transforms_the_route_gives_both_maps_and_keeps_the_deformation(body):
    """The template route passes no transforms: both maps come from ZoomOut and the deformation is untouched."""
    deformed = body.verts + 1e-3
    route = refine_route(body, body, deformed, None, SMALL)
    every = np.arange(len(body.verts))
    np.testing.assert_array_equal(route.correspondence, every)
    np.testing.assert_array_equal(route.target_to_source, every)
    assert route.deformed is deformed and "fit" not in route.report


def test_a_triangle_soup_keeps_the_network_map_with_a_warning(body):
    """No usable eigenbasis (pieces, not a surface): the nearest-vertex map of the deformation, warned."""
    rng = np.random.default_rng(0)
    soup_verts = rng.normal(size=(300, 3))
    soup = _prepared(soup_verts, np.arange(300).reshape(100, 3))
    route = refine_route(body, soup, body.verts, None, SMALL)
    nearest = np.argmin(np.linalg.norm(body.verts[:, None] - soup_verts[None], axis=2), axis=1)
    np.testing.assert_array_equal(route.correspondence, nearest)
    (line,) = route.warnings
    assert "not one connected surface" in line and "network's map is kept" in line
    assert route.report == {} and route.target_to_source is None


def test_a_body_with_a_small_extra_piece_keeps_the_spectral_route():
    """A ball beside the body (an extra object in a scan) holds 7% of the vertices: the route still refines on
    the body's own basis (`mesh.spectral` reads the ball from its nearest body vertex) and maps a copy of the body
    onto itself, instead of falling back to the network's map."""
    import trimesh

    verts, faces, _ = bumpy_body(3)
    ball = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    extra = np.asarray(ball.vertices) + verts.min(axis=0) - 0.2
    with_ball = _prepared(np.concatenate([verts, extra]),
                          np.concatenate([faces, np.asarray(ball.faces) + len(verts)]))
    source = _prepared(verts, faces)
    route = refine_route(source, with_ball, source.verts + 1e-3, None, SMALL)
    assert route.warnings == [] and "spectral" in route.report
    assert np.mean(route.correspondence == np.arange(len(verts))) > 0.9


def _noisy_renumbered_errors() -> tuple[float, float]:
    """A body onto a renumbered copy, deformed by the identity plus noise of one edge length: the error (in
    edge lengths) of the deformation's own nearest-vertex map and of the route's map."""
    verts, faces, _ = bumpy_body(3)
    perm = np.random.default_rng(1).permutation(len(verts))  # target vertex j is source vertex perm[j]
    src, tgt = _prepared(verts, faces), _prepared(verts[perm], np.argsort(perm)[faces], seed=1)
    edge = np.linalg.norm(verts[faces[:, 0]] - verts[faces[:, 1]], axis=1).mean()
    noisy = verts + edge * np.random.default_rng(2).normal(size=verts.shape) / np.sqrt(3)
    truth = np.argsort(perm)  # source vertex i is target vertex truth[i]

    def error(correspondence):
        return float(np.linalg.norm(tgt.verts[correspondence] - tgt.verts[truth], axis=1).mean() / edge)

    nearest = np.argmin(np.linalg.norm(noisy[:, None] - tgt.verts[None], axis=2), axis=1)
    return error(nearest), error(refine_route(src, tgt, noisy, None, SMALL).correspondence)


def test_the_bases_carry_a_map_the_anchor_alone_gets_wrong():
    """The route's precision comes from the eigenbases, not from a perfect anchor."""
    anchor_alone, routed = _noisy_renumbered_errors()
    assert anchor_alone > 0.5 and routed < 0.05, (anchor_alone, routed)


def test_with_a_noise_basis_the_route_does_not_recover_the_map(monkeypatch):
    """The control of the test above: with the eigenbases replaced by noise, the route's map is as poor as
    the anchor's (so the test above fails when the bases carry no information)."""
    import ud2e.core.spectrum

    real = ud2e.core.spectrum.laplace_beltrami_basis

    def noise(verts, faces, k):
        basis = real(verts, faces, k)
        return basis._replace(evecs=np.random.default_rng(len(verts)).normal(size=basis.evecs.shape))

    monkeypatch.setattr(ud2e.core.spectrum, "laplace_beltrami_basis", noise)
    _, routed = _noisy_renumbered_errors()
    assert routed > 0.3, routed


def test_a_dense_source_is_scored_on_its_decimation():
    """The route reads the orientation score on the source's decimation (its patches made once): a right map
    with the small-scale noise of any real map (each vertex sent to a random vertex within 2.5 edges) keeps a
    score near 1 on a 41k-vertex mesh, where the former per-triangle score at full resolution folds."""
    from ud2e.core.route import _SenseScore, pair_spectra
    from ud2e.core.spectrum import SPECTRAL_FULL_RESOLUTION
    from ud2e.mesh.map_orientation import triangle_orientation_score
    from scipy.spatial import cKDTree

    verts, faces, _ = bumpy_body(6)  # 40,962 vertices
    assert len(verts) > SPECTRAL_FULL_RESOLUTION
    dense = _prepared(verts, faces)
    rng = np.random.default_rng(0)
    edge = np.linalg.norm(verts[faces[:, 0]] - verts[faces[:, 1]], axis=1).mean()
    near = cKDTree(verts).query_ball_point(verts, r=2.5 * edge)  # a few edges: far below the decimation's
    noisy = np.array([rng.choice(n) for n in near], dtype=np.int64)
    sense = _SenseScore(dense, dense, pair_spectra(dense, dense, 8, 50)[0])
    assert sense(noisy) > 0.9 and sense(noisy[sense.rows]) == sense(noisy)
    mirrored = cKDTree(verts).query(verts * [-1.0, 1.0, 1.0])[1]
    assert sense(mirrored) < -0.5  # it does tell
    # per triangle at full resolution (the former score): the noise folds them
    assert triangle_orientation_score(verts, faces, verts, faces, noisy) < 0.5

def _symmetric_body():
    """An ellipsoid with bumps mirrored in x (left-right symmetric), so that its mirror map is a map onto itself."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    dirs = np.asarray(sphere.vertices)
    bump = lambda centre: np.exp(-8 * np.square(dirs - centre).sum(1))  # noqa: E731
    radius = 1.0 + 0.25 * (bump([0.6, 0.7, 0.4]) + bump([-0.6, 0.7, 0.4])) + 0.15 * bump([0.0, -0.9, 0.3])
    return dirs * radius[:, None] * [1.0, 1.6, 0.7], np.asarray(sphere.faces)


@pytest.mark.parametrize("flip", ["whole", "upper half"])
def test_a_refinement_that_flips_its_seed_is_refined_again_with_a_heavier_anchor(monkeypatch, flip):
    """The spectral stage keeps the seed's sense: when ZoomOut returns a map that reverses the orientation its seed
    kept (mirrored whole, or in part: limbs swapped on the way, orientation fallen by more than SENSE_DROP), it is
    refined again with the anchor 2x and 4x heavier, and the first map that keeps the orientation is kept. Here
    ZoomOut is replaced by one that mirrors the map at the default anchor weight and returns the right map at
    twice it; a seed that was mirrored already is not refined again."""
    import ud2e.core.route as route
    from scipy.spatial import cKDTree

    verts, faces = _symmetric_body()
    shape = _prepared(verts, faces)
    mirror = cKDTree(verts).query(verts * [-1.0, 1.0, 1.0])[1]
    wrong = mirror if flip == "whole" else np.where(verts[:, 1] > 0, mirror, np.arange(len(verts)))
    real, weights = route.refine_spectrally, []

    def zoomout_that_flips(src, tgt, deformed, settings, **kwargs):
        refined, info = real(src, tgt, deformed, settings, **kwargs)
        weight = settings.anchor_weight(False)
        weights.append(weight)
        s2t = np.arange(len(verts)) if weight > ANCHOR_WEIGHT else wrong
        rows = kwargs.get("source_rows")
        return refined._replace(source_to_target=s2t if rows is None else s2t[rows]), info

    monkeypatch.setattr(route, "refine_spectrally", zoomout_that_flips)
    outcome = refine_route(shape, shape, shape.verts.copy(), identity_transforms(shape.prepared.nodes.shape[0]),
                           SpectralSettings(k=16, samples=150))
    sense = outcome.report["spectral"]["keeps_sense"]
    assert weights == [ANCHOR_WEIGHT, 2 * ANCHOR_WEIGHT]
    assert sense["seed_orientation"] > 0.9 and sense["refined_orientation"] < sense["seed_orientation"] - 0.3
    assert sense["kept_anchor_weight"] == 2 * ANCHOR_WEIGHT
    assert outcome.report["spectral"]["orientation_score"] > 0.9
    weights.clear()  # a mirrored seed: nothing to keep
    refine_route(shape, shape, shape.verts[mirror], identity_transforms(shape.prepared.nodes.shape[0]),
                 SpectralSettings(k=16, samples=150))
    assert weights == [ANCHOR_WEIGHT]


def test_a_provisional_route_completed_equals_the_complete_route():
    """Candidates are routed provisionally (the final map read at the decimated source's representatives) and the
    kept one completed: the same map, report and deformation as routing it completely at once."""
    from ud2e.core.route import complete_route, pair_spectra

    verts, faces, _ = bumpy_body(3)
    src, tgt = _prepared(verts, faces), _prepared(verts * [1.0, 1.05, 0.95], faces, seed=1)
    spectra = pair_spectra(src, tgt, 16, 150)
    identity = identity_transforms(src.prepared.nodes.shape[0])
    deformed = src.verts - src.center + tgt.center
    whole = refine_route(src, tgt, deformed, identity, SMALL, spectra=spectra)
    draft = refine_route(src, tgt, deformed, identity, SMALL, spectra=spectra, provisional=True)
    assert draft.pending is not None and whole.pending is None
    edge = np.linalg.norm(verts[faces[:, 0]] - verts[faces[:, 1]], axis=1).mean()
    apart = np.linalg.norm(tgt.verts[draft.correspondence] - tgt.verts[whole.correspondence], axis=1).mean()
    assert apart < edge  # each vertex read as its decimated vertex's representative: within an edge
    done = complete_route(src, tgt, draft, deformed, spectra)
    np.testing.assert_array_equal(done.correspondence, whole.correspondence)
    np.testing.assert_allclose(done.deformed, whole.deformed)
    assert done.report["spectral"]["orientation_score"] == pytest.approx(whole.report["spectral"]["orientation_score"])
    assert done.report["fit"]["map_gap_after"] == pytest.approx(whole.report["fit"]["map_gap_after"])
    assert complete_route(src, tgt, whole, deformed, spectra) is whole
