"""Tests of :func:`vhma.make_cage`: every guarantee on many shape representations, determinism,
refusals, the ``vhma cage`` command, and (with the corpus) the projection quality on horse-gallop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

import vhma
from vhma.cage.checks import closest_faces, self_intersections, winding_numbers
from vhma.cage.generate import make_cage, make_cage_with_report

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"


def assert_guarantees(cage: vhma.Cage, points: np.ndarray, max_faces: int, clearance: float) -> None:
    """Every promise of make_cage, checked independently of its own final check."""
    assert isinstance(cage, vhma.Cage)  # closed, 2-manifold, oriented, non-degenerate, outward
    assert cage.n_faces <= max_faces
    assert cage.volume() > 0
    assert self_intersections(cage.vertices, cage.faces).shape[0] == 0
    # partition of unity of the basis itself: the vertex functions sum to 1 strictly inside
    basis = vhma.HarmonicBasis(cage, backend="numpy")
    pick = np.linspace(0, points.shape[0] - 1, min(points.shape[0], 400)).astype(int)
    total = basis.values(points[pick])[:, : cage.n_vertices].sum(axis=1)
    np.testing.assert_allclose(total, 1.0, atol=1e-8)
    assert winding_numbers(points, cage.vertices, cage.faces).min() > 0.999
    dist, _ = closest_faces(points, cage.vertices, cage.faces, 2 * clearance)
    assert dist.min() >= clearance
    _, exact, _ = trimesh.proximity.closest_point(cage.to_trimesh(), points[pick])
    assert exact.min() >= clearance


def _diag(points: np.ndarray) -> float:
    return float(np.linalg.norm(points.max(0) - points.min(0)))


def _check(shape, max_faces=120, **kw):
    cage, report = make_cage_with_report(shape, max_faces=max_faces, **kw)
    points, _ = vhma.cage.generate.shape_geometry(shape, kw.get("faces"), kw.get("tets"))
    assert_guarantees(cage, points, max_faces, report.clearance)
    return cage, report


def test_single_mesh_and_report():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    cage, report = _check(mesh, max_faces=80)
    assert report.min_winding > 0.999
    assert report.clearance == pytest.approx(0.002 * _diag(np.asarray(mesh.vertices)))


def test_multi_component_mesh():
    a = trimesh.creation.box((1.0, 1.0, 1.0))
    b = trimesh.creation.icosphere(subdivisions=2, radius=0.4)
    b.apply_translation((2.0, 0.0, 0.0))
    c = trimesh.creation.cylinder(radius=0.2, height=1.5, sections=16)
    c.apply_translation((0.0, 2.0, 0.0))
    mesh = trimesh.util.concatenate([a, b, c])
    cage, _ = _check(mesh, max_faces=150)
    # three well separated parts keep three separate cage components
    assert len(cage.to_trimesh().split(only_watertight=False)) == 3
    # a trimesh.Scene of the same parts is read as one shape
    points, triangles = vhma.cage.generate.shape_geometry(trimesh.Scene([a, b, c]))
    assert points.shape == mesh.vertices.shape and triangles.shape == mesh.faces.shape


def test_polygon_soup():
    rng = np.random.default_rng(1)
    sphere = trimesh.creation.icosphere(subdivisions=2)
    tris = np.asarray(sphere.vertices)[np.asarray(sphere.faces)]  # unshared vertices
    tris += rng.normal(scale=0.02, size=(tris.shape[0], 1, 3))  # shuffled, overlapping pieces
    extra = rng.uniform(-0.3, 0.3, size=(30, 3, 3))  # stray triangles inside
    soup = np.concatenate([tris, extra]).reshape(-1, 3)
    faces = np.arange(soup.shape[0]).reshape(-1, 3)
    _check(soup, max_faces=100, faces=faces)


def test_tet_mesh_uses_its_boundary():
    n = 4
    g = np.stack(np.meshgrid(*[np.linspace(0.0, 1.0, n + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    idx = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)
    tets = []
    for i in range(n):
        for j in range(n):
            for k in range(n):
                c = [idx[i + a, j + b, k + e] for a in (0, 1) for b in (0, 1) for e in (0, 1)]
                # six tetrahedra of a cube (Kuhn subdivision)
                for t in ((0, 1, 3, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 2, 6, 7), (0, 4, 5, 7), (0, 4, 6, 7)):
                    tets.append([c[t[0]], c[t[1]], c[t[2]], c[t[3]]])
    tets = np.asarray(tets)
    g[:, 0] *= 2.0  # a brick, with interior points (the tet mesh's inner nodes) to enclose too
    _check(g, max_faces=60, tets=tets)
    seq = vhma.Sequence(g[None], tets=tets)
    _check(seq, max_faces=60)


def test_point_cloud():
    rng = np.random.default_rng(2)
    theta, phi = rng.uniform(0, 2 * np.pi, (2, 3000))
    torus = np.stack([(1 + 0.35 * np.cos(phi)) * np.cos(theta), (1 + 0.35 * np.cos(phi)) * np.sin(theta),
                      0.35 * np.sin(phi)], 1)
    cage, _ = _check(torus, max_faces=200)
    # the hole of the torus stays outside the cage
    assert winding_numbers(np.zeros((1, 3)), cage.vertices, cage.faces)[0] < 0.5


def test_thin_and_nearly_touching_parts():
    thin = trimesh.creation.box((1.0, 1.0, 0.004))  # a sheet 0.3% of its diagonal thick
    _check(thin, max_faces=60)
    a = trimesh.creation.box((1.0, 1.0, 0.2))
    b = trimesh.creation.box((1.0, 1.0, 0.2))
    b.apply_translation((0.0, 0.0, 0.3))  # a gap of 0.1 (7% of the diagonal)
    plates = trimesh.util.concatenate([a, b])
    cage, _ = _check(plates, max_faces=200)
    mid_gap = np.array([[0.0, 0.0, 0.15], [0.3, -0.3, 0.15]])
    assert winding_numbers(mid_gap, cage.vertices, cage.faces).max() < 0.5  # kept apart
    # nearly touching: the guarantees hold whatever happens to the gap
    c = trimesh.creation.box((1.0, 1.0, 0.2))
    c.apply_translation((0.0, 0.0, 0.205))
    _check(trimesh.util.concatenate([a, c]), max_faces=100)


def test_clearance_parameter():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    cage, report = _check(mesh, max_faces=60, clearance=0.05)
    assert report.clearance == 0.05


def test_small_handoff_keeps_every_guarantee():
    # the quick decimation taken close to the budget (the lower effort levels), on two plates with
    # a narrow gap between them
    a = trimesh.creation.box((1.0, 1.0, 0.2))
    b = trimesh.creation.box((1.0, 1.0, 0.2))
    b.apply_translation((0.0, 0.0, 0.3))
    cage, _ = _check(trimesh.util.concatenate([a, b]), max_faces=200, handoff=250)
    mid_gap = np.array([[0.0, 0.0, 0.15], [0.3, -0.3, 0.15]])
    assert winding_numbers(mid_gap, cage.vertices, cage.faces).max() < 0.5  # kept apart


def test_quick_mode_gives_a_valid_cage_or_refuses():
    # quick mode (the lower effort levels' first try): a valid cage, or DegenerateCageError, never
    # the padded bounding box
    a = trimesh.creation.box((1.0, 1.0, 0.2))
    b = trimesh.creation.box((1.0, 1.0, 0.2)).apply_translation((0.0, 0.0, 0.3))
    shapes = [(trimesh.util.concatenate([a, b]), 200), (trimesh.creation.capsule(height=2.0, radius=0.4), 100)]
    outcomes = []
    for shape, budget in shapes:
        try:
            _, report = _check(shape, max_faces=budget, handoff=int(1.25 * budget), quick=True, max_attempts=1)
        except vhma.DegenerateCageError as exc:
            assert "hand-off" in str(exc)
            outcomes.append("refused")
        else:
            assert not report.bounding_box and len(report.attempts) == 1
            outcomes.append("cage")
    assert "cage" in outcomes


def test_report_min_distance_is_exact_when_every_point_is_far():
    # a large offset: every point lies far beyond four clearances, and the report still gives the
    # nearest point's exact distance
    mesh = trimesh.creation.icosphere(subdivisions=2)
    cage, report = _check(mesh, max_faces=60, offset=0.3, resolution=40, handoff=80)
    _, exact, _ = trimesh.proximity.closest_point(cage.to_trimesh(), np.asarray(mesh.vertices))
    assert report.min_distance > 4 * report.clearance
    assert report.min_distance == pytest.approx(float(exact.min()), rel=1e-9)


def test_deterministic():
    rng = np.random.default_rng(3)
    mesh = trimesh.creation.icosphere(subdivisions=3)
    pts = np.asarray(mesh.vertices) * (1.0, 0.5, 0.3) + rng.normal(scale=0.01, size=(len(mesh.vertices), 3))
    first = make_cage(pts, max_faces=90, faces=mesh.faces)
    second = make_cage(pts.copy(), max_faces=90, faces=np.array(mesh.faces))
    assert first == second


def test_tiny_budgets_give_valid_simple_cages():
    pts = np.random.default_rng(4).uniform(-1, 1, size=(300, 3))
    for budget in (4, 8, 12):
        cage = make_cage(pts, max_faces=budget)
        assert_guarantees(cage, pts, budget, 0.002 * _diag(pts))


def test_impossible_budget_and_bad_input():
    pts = np.random.default_rng(5).uniform(size=(50, 3))
    with pytest.raises(vhma.InvalidInputError, match="at least 4 faces"):
        make_cage(pts, max_faces=3)
    with pytest.raises(vhma.InvalidInputError, match="coincide"):
        make_cage(np.ones((10, 3)), max_faces=50)
    with pytest.raises(vhma.InvalidInputError, match="no points"):
        make_cage(np.zeros((0, 3)), max_faces=50)
    bad = pts.copy()
    bad[7, 1] = np.nan
    with pytest.raises(vhma.InvalidInputError, match="point 7"):
        make_cage(bad, max_faces=50)
    with pytest.raises(vhma.InvalidInputError, match="clearance"):
        make_cage(pts, max_faces=50, clearance=-1.0)


def test_cli_writes_a_loadable_cage(tmp_path, capsys):
    from vhma.cli.main import main

    mesh = trimesh.creation.capsule(height=1.0, radius=0.3)
    src = tmp_path / "shape.ply"
    mesh.export(src)
    out = tmp_path / "cage.obj"
    assert main(["cage", str(src), "-o", str(out), "--faces", "64", "--json"]) == 0
    import json

    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "cage" and doc["cage_faces"] <= 64
    cage = vhma.Cage.load(out)
    assert cage.n_faces <= 64
    assert winding_numbers(np.asarray(mesh.vertices), cage.vertices, cage.faces).min() > 0.999
    assert main(["cage", str(src), "-o", str(tmp_path / "c.obj"), "--faces", "2"]) == 2


@pytest.mark.slow
@pytest.mark.skipif(not CORPUS.is_dir(), reason="needs ../shared/corpus (third-party data, not in the repo)")
def test_horse_gallop_projection_error_within_paper_figure():
    from vhma.bench.cage import projection_error
    from vhma.io.corpus import load_corpus_sequence

    seq = load_corpus_sequence("horse-gallop", CORPUS)
    cage = make_cage(seq, max_faces=500)
    assert_guarantees(cage, seq.reference, 500, 0.002 * _diag(seq.reference))
    mean, _ = projection_error(cage, seq.reference, seq.frames, backend="numpy")
    assert mean <= 0.1


def _star_of_david() -> tuple[np.ndarray, np.ndarray]:
    angle = np.pi / 2 + np.arange(3) * 2 * np.pi / 3
    up = np.stack([np.cos(angle), np.sin(angle), np.zeros(3)], axis=1)
    return up, -up


def test_self_intersections_finds_coplanar_overlap_without_shared_vertex():
    up, down = _star_of_david()
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    # two triangles in one plane, no shared vertex: crossing edges (a star), and one inside the other
    np.testing.assert_array_equal(self_intersections(np.concatenate([up, down]), faces), [[0, 1]])
    np.testing.assert_array_equal(self_intersections(np.concatenate([up, 0.3 * up + [0.05, 0, 0]]), faces), [[0, 1]])
    # the same triangles apart in the plane, or stacked a little above each other, do not intersect
    assert self_intersections(np.concatenate([up, up + [3.0, 0, 0]]), faces).size == 0
    assert self_intersections(np.concatenate([up, down + [0, 0, 1e-3]]), faces).size == 0


def test_self_intersections_in_a_closed_mesh_with_coplanar_overlap():
    # two tetrahedra glued face to face (rotated, no shared vertex), one above the plane, one below
    up, down = _star_of_david()
    V = np.concatenate([up, [[0, 0, -1.0]], down, [[0, 0, 1.0]]])
    F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3], [4, 5, 6], [4, 7, 5], [5, 7, 6], [6, 7, 4]])
    pairs = self_intersections(V, F).tolist()
    assert [0, 4] in pairs  # the two coplanar bases
    V[4:, 2] += 1e-3  # lifted clear of each other: nothing left
    assert self_intersections(V, F).size == 0


def test_triangle_pairs_intersect_shared_vertex_and_edge_cases():
    from vhma.cage.checks import triangle_pairs_intersect

    a = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    pierce = np.array([[0.0, 0, 0], [0.3, 0.3, -1], [0.3, 0.3, 1]])  # shares vertex 0, cuts through a
    fan_apart = np.array([[0.0, 0, 0], [-1, 0, 0], [0, -1, 0]])  # coplanar, opposite sector
    fan_over = np.array([[0.0, 0, 0], [1, 1, 0], [0.2, 1, 0]])  # coplanar, overlapping sector
    folded = np.array([[0.0, 1, 0], [1, 0, 0], [0.4, 0.4, 1e-9]])  # shares edge 1-2, folded back onto a
    A = np.stack([a] * 4)
    B = np.stack([pierce, fan_apart, fan_over, folded])
    FA = np.array([[0, 1, 2]] * 4)
    FB = np.array([[0, 3, 4], [0, 5, 6], [0, 7, 8], [2, 1, 9]])
    np.testing.assert_array_equal(triangle_pairs_intersect(A, B, FA, FB, 1e-12), [True, False, True, True])


# ---- thin and nearly touching parts, the checked decimation, failing fast ------------------------


def _rotation(axis, angle):
    return trimesh.transformations.rotation_matrix(angle, axis)


def _feathers(n: int = 12, thick: float = 0.003) -> trimesh.Trimesh:
    """A ball with a fan of thin tilted plates, nearly touching at their roots (like a bird's tail)."""
    parts = [trimesh.creation.icosphere(subdivisions=2, radius=0.15)]
    for i in range(n):
        plate = trimesh.creation.box((0.8, 0.12, thick))
        plate.apply_translation((0.5, 0.0, 0.0))
        plate.apply_transform(_rotation([1, 0, 0], 0.3 + 0.05 * i))
        plate.apply_transform(_rotation([0, 0, 1], (i - n / 2) * 0.4 / n))
        plate.apply_transform(_rotation([0, 1, 0], 0.2 * np.sin(i)))
        parts.append(plate)
    return trimesh.util.concatenate(parts)


def test_feathers_get_a_cage_at_the_first_attempt():
    # Before the decimation was checked, every attempt on this shape (like chicken-crossing's tail)
    # ended in self-intersecting or leaking cages.
    cage, report = _check(_feathers(), max_faces=80)
    assert report.attempts[0]["refused"] is None
    assert cage.n_faces > 12  # not the bounding box


def test_nearly_touching_legs_stay_valid():
    a = trimesh.creation.capsule(height=1.0, radius=0.1)
    b = trimesh.creation.capsule(height=1.0, radius=0.1)
    b.apply_translation((0.203, 0.0, 0.0))  # a gap of 0.003 (0.2% of the diagonal)
    body = trimesh.creation.box((0.6, 0.3, 0.2))
    body.apply_translation((0.1, 0.0, 0.7))
    cage, report = _check(trimesh.util.concatenate([a, b, body]), max_faces=60)
    assert report.attempts[0]["refused"] is None


def test_envelope_keeps_thin_sheets_inside():
    from vhma.cage.envelope import DistanceGrid, envelope_surface, sample_triangles

    u, v = np.meshgrid(np.linspace(0, 1, 25), np.linspace(0, 1, 25))
    P = np.stack([u, v, 0.3 * u + 0.05 * np.sin(6 * v)], -1).reshape(-1, 3)  # an open sheet
    idx = np.arange(625).reshape(25, 25)
    F = np.concatenate([
        np.stack([idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:]], -1).reshape(-1, 3),
        np.stack([idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 3),
    ])
    step = 0.05
    samples = np.concatenate([P, sample_triangles(P, F, 0.5 * step)])
    grid = DistanceGrid.build(samples, step, margin=3 * step, cutoff=3 * step)
    V, T, _ = envelope_surface(grid, 0.75 * step)
    some = samples[::5]
    assert (winding_numbers(some, V, T) < 0.5).any()  # the offset alone loses parts of the sheet
    V, T, _ = envelope_surface(grid, 0.75 * step, inside=samples)
    assert winding_numbers(some, V, T).min() > 0.5


def test_local_guard_refuses_intersections_and_escaping_points():
    from vhma.cage.decimate import LocalGuard

    # two unit tetrahedra side by side, and a point inside the first
    tet = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    V = np.concatenate([tet, tet + [1.2, 0, 0]])
    F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    F = np.concatenate([F, F + 4])
    point = np.array([[0.2, 0.2, 0.2]])
    guard = LocalGuard(V, F, point, clearance=0.01)
    star = [1, 2, 3]  # the faces at vertex 3 of the first tetrahedron

    def move_vertex_3(to):
        new = [F[f].tolist() for f in star]
        corners = np.where((F[star] == 3)[..., None], to, V[F[star]])
        return guard.allows(star, new, corners, np.asarray(to, float))

    assert move_vertex_3([0.1, 0.1, 1.3])  # outward: fine
    assert not move_vertex_3([0.1, 0.1, 0.15])  # the point would end up outside
    assert not move_vertex_3([0.15, 0.15, 0.21])  # within the clearance of the point
    assert not move_vertex_3([1.6, 0.2, 0.2])  # into the second tetrahedron


def test_checked_decimation_keeps_points_inside_and_faces_apart():
    from vhma.cage.checks import closest_faces
    from vhma.cage.decimate import decimate

    mesh = trimesh.creation.icosphere(subdivisions=4)
    V = np.asarray(mesh.vertices) * (1.0, 1.0, 0.25)  # a flat ellipsoid: decimation wants to cut in
    rng = np.random.default_rng(6)
    pts = rng.normal(size=(2000, 3))
    pts = 0.9 * pts / np.linalg.norm(pts, axis=1, keepdims=True) * (1.0, 1.0, 0.25)
    V1, F1 = decimate(V, mesh.faces, 60, intersections=False)  # unchecked: cuts within the clearance
    assert np.isfinite(closest_faces(pts, V1, F1, 0.005)[0]).any()
    V2, F2 = decimate(V, mesh.faces, 60, points=pts, clearance=0.005)
    assert F2.shape[0] <= 60
    assert self_intersections(V2, F2).size == 0
    assert winding_numbers(pts, V2, F2).min() > 0.5
    dist, _ = closest_faces(pts, V2, F2, 0.005)
    assert not np.isfinite(dist).any()


def test_too_many_parts_for_the_budget_fails_fast_with_the_reason():
    import warnings

    rng = np.random.default_rng(7)
    parts = []
    for _ in range(20):
        ball = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
        ball.apply_translation(rng.uniform(-3, 3, 3))
        parts.append(ball)
    mesh = trimesh.util.concatenate(parts)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cage, report = make_cage_with_report(mesh, max_faces=40)
    assert cage.n_faces == 12  # the padded bounding box, which meets every guarantee
    assert_guarantees(cage, np.asarray(mesh.vertices), 40, report.clearance)
    assert any("bounding box" in str(w.message) for w in caught)
    # the reason is given up front: no decimation is attempted on envelopes that cannot fit
    assert "separate parts" in report.attempts[0]["refused"]


@pytest.mark.parametrize("name, budget", [("chicken-crossing", 150)])
def test_corpus_shape_with_thin_parts_gets_a_real_cage(corpus, name, budget):
    from vhma.io.corpus import load_corpus_sequence

    seq = load_corpus_sequence(name, corpus)
    cage, report = make_cage_with_report(seq, max_faces=budget)
    assert cage.n_faces > 12, report.attempts  # not the bounding-box fallback
    assert_guarantees(cage, seq.reference, budget, report.clearance)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, budget", [("chicken-crossing", 300), ("chicken-crossing", 500), ("elephant-poses", 300)]
)
def test_corpus_shapes_with_thin_parts_get_real_cages_slow(corpus, name, budget):
    test_corpus_shape_with_thin_parts_gets_a_real_cage(corpus, name, budget)


def test_distance_grid_matches_brute_force():
    from vhma.cage.envelope import DistanceGrid

    rng = np.random.default_rng(3)
    samples = rng.random((300, 3)) * [1.0, 0.6, 0.3]
    samples = np.concatenate([samples, samples[:50]])  # repeated samples change nothing
    step, cutoff = 0.05, 0.12
    grid = DistanceGrid.build(samples, step, margin=cutoff, cutoff=cutoff)
    nodes = grid.nodes_to_world(np.indices(grid.distance.shape).reshape(3, -1).T)
    d = np.sqrt(((nodes[:, None, :] - samples[None]) ** 2).sum(axis=2)).min(axis=1)
    expected = np.where(d < cutoff, d, cutoff).reshape(grid.distance.shape)
    assert np.allclose(grid.distance, expected, rtol=0, atol=1e-12)
    found = expected < cutoff
    assert np.allclose(np.linalg.norm(grid.direction[found & (expected > 0)], axis=-1), 1.0)
    assert not grid.direction[~found].any()


def test_fill_holes_and_sparse_minimum_match_scipy():
    from scipy import ndimage

    from vhma.cage.envelope import fill_holes
    from vhma.cage.generate import _sparse_minimum_filter

    rng = np.random.default_rng(4)
    for _ in range(10):
        shape = tuple(int(v) for v in rng.integers(2, 25, 3))
        solid = ndimage.gaussian_filter(rng.random(shape), 1.5) > 0.5
        assert np.array_equal(fill_holes(solid), ndimage.binary_fill_holes(solid))
        values = np.full(shape, np.inf)
        idx = rng.integers(0, values.size, max(1, values.size // 40))
        values.reshape(-1)[idx] = rng.random(idx.size)
        r = int(rng.integers(1, 5))
        zz, yy, xx = np.mgrid[-r : r + 1, -r : r + 1, -r : r + 1]
        ball = zz * zz + yy * yy + xx * xx <= r * r
        sparse = _sparse_minimum_filter(values, ball)
        dense = ndimage.minimum_filter(values, footprint=ball, mode="constant", cval=np.inf)
        assert sparse is not None and np.array_equal(sparse, dense)


def test_enclose_gives_up_once_its_pushes_stop_mending(monkeypatch):
    """Pushes that mend no violation (here every point is taken to stay outside whatever the cage
    does) end after ENCLOSE_PATIENCE rounds without fewer violating points, not after max_rounds;
    a cage the pushes can mend is still enclosed, in a few rounds."""
    import vhma.cage.generate as generate

    rounds = []
    real = generate.closest_faces

    def counted(*args, **kwargs):
        rounds.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(generate, "closest_faces", counted)
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])  # outward
    points = np.random.default_rng(0).uniform(0.05, 0.2, (40, 3))
    V2, ok = generate._enclose(0.2 * V, F, points, 0.01, max_rounds=60)  # too small: pushed out
    assert ok and 1 < len(rounds) <= generate.ENCLOSE_PATIENCE
    assert (winding_numbers(points, V2, F) > 0.5).all()
    rounds.clear()
    with monkeypatch.context() as m:
        m.setattr(generate, "winding_numbers", lambda p, *_: np.zeros(len(p)))
        m.setattr(generate, "_near_winding", lambda p, *_: np.zeros(len(p)))
        _, ok = generate._enclose(V, F, points, 0.01, max_rounds=60)
    assert not ok and len(rounds) == generate.ENCLOSE_PATIENCE + 1
