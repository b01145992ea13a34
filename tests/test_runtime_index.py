"""The runtime's compiled spatial index: jitted distance kernels, BVH queries, solid indicator.

Truth: the numpy kernels of sphprep.geometry (for well-shaped triangles), an
independent robust numpy distance (slivers), brute force over all boxes / faces, and the
winding number (docs/architecture.md, "Solid indicator far from the surface").
"""
from __future__ import annotations

import functools
import inspect
import pickle

import numba
import numpy as np
import pytest

from sphprep.runtime import bvh as B
from sphprep.runtime import distance as D
from sphprep.tools import triangle_index as TI

from sphprep import geometry as npi

import meshgen as mg

RNG = np.random.default_rng(20240611)
_np_segment_distance = npi.point_segment_distance


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
@numba.njit(cache=True)
def closest_on_triangle(px, py, pz, a, b, c):
    """D.closest_on_triangle9 with the corners as rows."""
    return D.closest_on_triangle9(px, py, pz, a[0], a[1], a[2], b[0], b[1], b[2], c[0], c[1], c[2])


@numba.njit(cache=True)
def segment_distance2(p, a, b):
    return D._seg9(p[0], p[1], p[2], a[0], a[1], a[2], b[0], b[1], b[2])[0]


@numba.njit(cache=True)
def ray_distance2(p, a, u):
    return D._ray2(p[0], p[1], p[2], a[0], a[1], a[2], u[0], u[1], u[2])


def _tri_batch(p, a, b, c):
    out = np.empty((len(p), 6))
    for i in range(len(p)):
        out[i] = closest_on_triangle(p[i, 0], p[i, 1], p[i, 2], a[i], b[i], c[i])
    return out


def _robust_tri_d2(p, a, b, c):
    """Independent exact distance: min(edges, plane distance where the projection is inside)."""
    seg = np.minimum(np.minimum(_np_segment_distance(p, a, b), _np_segment_distance(p, b, c)),
                     _np_segment_distance(p, c, a)) ** 2
    n = np.cross(b - a, c - a)
    ln = np.linalg.norm(n, axis=1)
    ok = ln > 0
    nh = np.where(ok[:, None], n / np.where(ok, ln, 1.0)[:, None], 0.0)
    d = np.einsum("ij,ij->i", p - a, nh)
    pp = p - d[:, None] * nh
    s = [np.einsum("ij,ij->i", np.cross(u - pp, v - pp), nh) for u, v in ((b, c), (c, a), (a, b))]
    inside = ok & (s[0] >= 0) & (s[1] >= 0) & (s[2] >= 0)
    return np.where(inside, np.minimum(d * d, seg), seg)


@numba.njit(cache=False)
def _brute_nearest(V, F, X):
    out_d = np.empty(len(X))
    out_f = np.empty(len(X), np.int64)
    for i in range(len(X)):
        best, bf = np.inf, -1
        for f in range(len(F)):
            a, b, c = F[f, 0], F[f, 1], F[f, 2]
            d2, _, _, _, _, _ = D.closest_on_triangle9(X[i, 0], X[i, 1], X[i, 2], V[a, 0], V[a, 1], V[a, 2],
                                                      V[b, 0], V[b, 1], V[b, 2], V[c, 0], V[c, 1], V[c, 2])
            if d2 < best:
                best, bf = d2, f
        out_d[i], out_f[i] = best, bf
    return out_d, out_f


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _near_surface_points(V, F, n, eps, rng):
    """Points within eps of random face-interior, edge and vertex points, in random directions."""
    t = V[F]
    u = rng.dirichlet((1.0, 1.0, 1.0), n)
    on_face = np.einsum("nk,nkd->nd", u, t[rng.integers(0, len(F), n)])
    E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    e = E[rng.integers(0, len(E), n)]
    s = rng.uniform(0, 1, (n, 1))
    on_edge = V[e[:, 0]] * (1 - s) + V[e[:, 1]] * s
    on_vert = V[rng.integers(0, len(V), n)]
    base = np.vstack([on_face, on_edge, on_vert])
    off = _unit(rng.normal(size=base.shape)) * eps * rng.uniform(0.2, 1.0, (len(base), 1))
    return base + off


def _solid_truth(points, V, F):
    """Clipped w(x) + c of docs/architecture.md (F oriented with normals out of the solid)."""
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0
    w = npi.winding_numbers(points, V[F]) + (1.0 if vol < 0 else 0.0)
    return w, np.abs(w - np.round(w)) < 1e-3


# ---------------------------------------------------------------------------------------------
# distance kernels
# ---------------------------------------------------------------------------------------------
def test_triangle_kernel_matches_numpy_in_every_region():
    n = 30000
    a, b, c = (RNG.normal(size=(n, 3)) for _ in range(3))
    cen = (a + b + c) / 3
    p = cen + RNG.normal(size=(n, 3)) * RNG.choice([0.01, 0.3, 1.0, 3.0], (n, 1))
    # some points exactly on the triangle, on its edges and at its corners
    m = n // 10
    p[:m] = a[:m]
    s = RNG.uniform(0, 1, (m, 1))
    p[m:2 * m] = b[m:2 * m] * (1 - s) + c[m:2 * m] * s
    q, code, k = npi.closest_point_region(p, a, b, c)
    out = _tri_batch(p, a, b, c)
    scale2 = np.abs(np.stack([a, b, c, p], 1)).max(axis=(1, 2)) ** 2
    assert np.all(np.isfinite(out))
    # feature codes agree off the region boundaries (points placed on an edge are ties that a
    # one-ulp difference in the dot products may send either way)
    free = np.arange(n) >= 2 * m
    np.testing.assert_array_equal(out[free, 1], code[free])
    np.testing.assert_array_equal(out[free, 2], k[free])
    assert np.all(out[:m, 1] == 2) and np.all(out[:m, 2] == 0)
    assert np.max(np.abs(out[:, 0] - np.einsum("ij,ij->i", p - q, p - q)) / scale2) < 1e-14
    assert np.max(np.abs(out[:, 3:] - q) / np.sqrt(scale2)[:, None]) < 1e-13
    np.testing.assert_allclose(out[:, 0], np.einsum("ij,ij->i", p - out[:, 3:], p - out[:, 3:]), rtol=1e-15, atol=0)
    regions, counts = np.unique(out[:, 1] * 3 + out[:, 2], return_counts=True)
    assert set(regions.astype(int)) == {0, 3, 4, 5, 6, 7, 8}  # face, 3 edges, 3 corners
    assert counts.min() > 500


@pytest.mark.parametrize("kind", ["sliver", "collinear", "collinear_outside", "coincident", "point",
                                  "needle", "cap"])
def test_triangle_kernel_degenerate(kind):
    n = 6000
    a, b, c = (RNG.normal(size=(n, 3)) for _ in range(3))
    if kind == "sliver":
        c = a + 0.3 * (b - a) + 1e-9 * RNG.normal(size=(n, 3))
    elif kind == "collinear":
        c = a + RNG.uniform(0, 1, (n, 1)) * (b - a)
    elif kind == "collinear_outside":
        c = a + RNG.uniform(-3, 3, (n, 1)) * (b - a)
    elif kind == "coincident":
        b = a.copy()
    elif kind == "point":
        b, c = a.copy(), a.copy()
    elif kind == "needle":
        c = b + 1e-6 * RNG.normal(size=(n, 3))
    elif kind == "cap":
        c = 0.5 * (a + b) + 1e-6 * RNG.normal(size=(n, 3))
    p = (a + b + c) / 3 + RNG.normal(size=(n, 3)) * RNG.choice([0.01, 0.3, 1.0, 3.0], (n, 1))
    out = _tri_batch(p, a, b, c)
    assert np.all(np.isfinite(out))
    scale2 = np.abs(np.stack([a, b, c, p], 1)).max(axis=(1, 2)) ** 2
    # the closest point lies on the triangle and realises the distance
    assert np.max(_robust_tri_d2(out[:, 3:], a, b, c) / scale2) < 1e-24
    np.testing.assert_allclose(out[:, 0], np.einsum("ij,ij->i", p - out[:, 3:], p - out[:, 3:]), rtol=1e-15, atol=0)
    # the distance is the exact one; the conditioning of a needle limits the truth itself
    tol = 1e-11 if kind in ("needle", "cap") else 1e-14
    assert np.max(np.abs(out[:, 0] - _robust_tri_d2(p, a, b, c)) / scale2) < tol
    # the feature code names a feature whose points include q
    corner = np.stack([a, b, c], 1)
    for r, kk in {(int(x), int(y)) for x, y in out[:, 1:3]}:
        sel = (out[:, 1] == r) & (out[:, 2] == kk)
        if r == 2:
            np.testing.assert_array_equal(out[sel, 3:], corner[sel, kk])
        elif r == 1:
            d = _np_segment_distance(out[sel, 3:], corner[sel, kk], corner[sel, (kk + 1) % 3])
            assert np.max(d / np.sqrt(scale2[sel])) < 1e-13


def test_segment_ray_match_numpy():
    n = 20000
    p, a, b = (RNG.normal(size=(n, 3)) for _ in range(3))
    b[:100] = a[:100]  # zero-length segments
    p[100:200] = a[100:200]
    u = _unit(RNG.normal(size=(n, 3)))
    seg = np.array([segment_distance2(p[i], a[i], b[i]) for i in range(n)])
    np.testing.assert_allclose(seg, _np_segment_distance(p, a, b) ** 2, rtol=1e-14, atol=1e-14)  # coordinates O(1)
    ray = np.array([ray_distance2(p[i], a[i], u[i]) for i in range(n)])
    np.testing.assert_allclose(ray, npi.ray_distance(p, a, u) ** 2, rtol=1e-14, atol=1e-14)  # coordinates O(1)


# ---------------------------------------------------------------------------------------------
# BVH over boxes
# ---------------------------------------------------------------------------------------------
def _brute_ball(lo, hi, x, r):
    d = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
    return set(np.nonzero(d2 < r * r)[0].tolist())


def _check_structure(bvh, lo, hi):
    n = len(lo)
    assert sorted(bvh.order.tolist()) == list(range(n))
    np.testing.assert_array_equal(bvh.item_lo, lo[bvh.order])
    leaf = bvh.node_count > 0
    assert bvh.node_count[leaf].sum() == n
    for node in np.nonzero(~leaf)[0]:
        for ch in (node + 1, bvh.node_first[node]):
            assert np.all(bvh.node_lo[node] <= bvh.node_lo[ch]) and np.all(bvh.node_hi[node] >= bvh.node_hi[ch])
    for node in np.nonzero(leaf)[0]:
        s = slice(bvh.node_first[node], bvh.node_first[node] + bvh.node_count[node])
        assert np.all(bvh.node_lo[node] <= bvh.item_lo[s]) and np.all(bvh.node_hi[node] >= bvh.item_hi[s])


@pytest.mark.parametrize("leaf_size", [1, 4, 16])
def test_query_ball_matches_brute_force(leaf_size):
    n = 3000
    c = RNG.uniform(0, 1, (n, 3)) ** 2  # clustered
    ext = RNG.exponential(0.01, (n, 3))
    ext[:300] = 0.0  # point boxes
    c[300:400] = c[300]  # many identical boxes (equal split keys)
    lo, hi = c - ext, c + ext
    bvh = B.build_bvh(lo, hi, leaf_size=leaf_size)
    _check_structure(bvh, lo, hi)
    out = np.empty(n, np.int64)
    xs = np.vstack([RNG.uniform(-0.2, 1.2, (300, 3)), c[:100], lo[400:450], c[300:301]])
    for i, x in enumerate(xs):
        r = [0.0, 1e-3, 0.01, 0.05, 0.2, 2.0][i % 6]
        cnt = B.query_ball(*bvh, x, r, out)
        assert len(set(out[:cnt].tolist())) == cnt
        assert set(out[:cnt].tolist()) == _brute_ball(lo, hi, x, r)


def test_query_ball_small_buffer_reports_true_count():
    lo = RNG.uniform(0, 1, (500, 3))
    bvh = B.build_bvh(lo, lo + 0.01)
    x = np.array([0.5, 0.5, 0.5])
    full = _brute_ball(lo, lo + 0.01, x, 0.3)
    small = np.full(5, -7, np.int64)
    cnt = B.query_ball(*bvh, x, 0.3, small)
    assert cnt == len(full) > 5 and set(small.tolist()) <= full
    assert B.query_ball(*bvh, x, 0.3, np.empty(0, np.int64)) == cnt


def test_build_edge_cases_and_pickle():
    empty = B.build_bvh(np.zeros((0, 3)), np.zeros((0, 3)))
    assert len(empty.node_lo) == 0
    assert B.query_ball(*empty, np.zeros(3), 1.0, np.empty(4, np.int64)) == 0
    one = B.build_bvh(np.zeros((1, 3)), np.ones((1, 3)))
    out = np.empty(4, np.int64)
    assert B.query_ball(*one, np.full(3, 2.0), 1.8, out) == 1 and out[0] == 0
    assert B.query_ball(*one, np.full(3, 2.0), 1.7, out) == 0
    with pytest.raises(B.SphprepError):
        B.build_bvh(np.zeros((3, 2)), np.zeros((3, 2)))
    V, F = mg.icosphere(2)
    bvh = B.build_bvh(*B.triangle_boxes(V, F))
    back = pickle.loads(pickle.dumps(bvh))
    assert isinstance(back, B.BVH) and all(np.array_equal(x, y) for x, y in zip(back, bvh))
    assert len(pickle.dumps(bvh)) < 1.1 * bvh.nbytes + 2000


# ---------------------------------------------------------------------------------------------
# nearest triangle
# ---------------------------------------------------------------------------------------------
def _meshes():
    V2, F2 = mg.icosphere(2, radius=0.7)
    return {
        "box": mg.box(),
        "l_prism": mg.l_prism(),
        "thin_prism": mg.triangle_prism(8.0),
        "pyramid": mg.pyramid(),
        "octahedron": mg.octahedron(),
        "icosphere": mg.icosphere(3),
        "two_bodies": mg.combine(mg.box(), (V2 + [2.5, 0.3, 0.4], F2)),
        "soup": mg.soup(*mg.icosphere(1), jitter=1e-3),
    }


def _check_nearest(V, F, X, bvh):
    bd, bf = _brute_nearest(V, F, X)
    for x, d2, f in zip(X, bd, bf):
        face, dist2, region, k, qx, qy, qz = TI._nearest(*bvh, V, F, x, np.inf)
        assert dist2 == d2  # same kernel: the minimum is bitwise the same
        if face != f:  # a tie
            ref = closest_on_triangle(x[0], x[1], x[2], V[F[face, 0]], V[F[face, 1]], V[F[face, 2]])
            assert ref[0] == d2
        assert abs((x[0] - qx) ** 2 + (x[1] - qy) ** 2 + (x[2] - qz) ** 2 - dist2) <= 1e-15 * max(1.0, dist2)


@pytest.mark.parametrize("name", list(_meshes()))
def test_nearest_triangle_matches_brute_force(name):
    V, F = _meshes()[name]
    bvh = B.build_bvh(*B.triangle_boxes(V, F))
    lo, hi = V.min(0), V.max(0)
    X = np.vstack([RNG.uniform(lo - (hi - lo), hi + (hi - lo), (300, 3)),
                   _near_surface_points(V, F, 30, 1e-9, RNG)])
    _check_nearest(V, F, X, bvh)
    # r_start bounds the search
    x = hi + 1.0
    d_true = np.sqrt(_brute_nearest(V, F, x[None])[0][0])
    assert TI._nearest(*bvh, V, F, x, d_true * 0.999)[0] == -1
    assert TI._nearest(*bvh, V, F, x, d_true * 1.001)[0] >= 0


def test_nearest_triangle_large_icosphere():
    V, F = mg.icosphere(6)  # 81920 faces
    V = V * (1 + 0.01 * RNG.uniform(-1, 1, (len(V), 1)))  # bumpy, breaks the symmetry
    bvh = B.build_bvh(*B.triangle_boxes(V, F))
    size = 2.0
    d = RNG.uniform(0.1, 1.0, 120) * size
    X = _unit(RNG.normal(size=(120, 3))) * (1 + d)[:, None]
    X = np.vstack([X, RNG.uniform(-0.9, 0.9, (40, 3)), _near_surface_points(V, F, 10, 1e-9, RNG)])
    _check_nearest(V, F, X, bvh)


# ---------------------------------------------------------------------------------------------
# solid indicator
# ---------------------------------------------------------------------------------------------
def _solid_meshes():
    import trimesh

    tor = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=24, minor_sections=12)
    out = {k: v for k, v in _meshes().items() if k != "soup"}
    out["torus"] = (np.asarray(tor.vertices, float), np.asarray(tor.faces, np.int64))
    return out


@pytest.mark.parametrize("fluid", ["outside", "inside"])
@pytest.mark.parametrize("name", list(_solid_meshes()))
def test_solid_indicator_matches_winding_number(name, fluid):
    V, F = _solid_meshes()[name]
    if fluid == "inside":  # container: fluid normals point into the enclosed volume
        F = F[:, ::-1].copy()
    idx = TI.TriangleIndex(V, F)
    lo, hi = V.min(0), V.max(0)
    X = np.vstack([RNG.uniform(lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo), (400, 3)),
                   _near_surface_points(V, F, 150, 1e-9, RNG),
                   _near_surface_points(V, F, 50, 1e-6, RNG)])
    w, reliable = _solid_truth(X, V, F)
    assert reliable.mean() > 0.97
    got = idx.solid(X)
    want = np.round(w) > 0.5
    bad = np.nonzero(reliable & (got != want))[0]
    assert len(bad) == 0, (name, fluid, X[bad[:5]], w[bad[:5]])
    # the single-point API agrees with the batch
    for i in range(0, len(X), 97):
        face, d2, region, k, qx, qy, qz = idx.nearest(X[i])
        assert idx.solid(X[i][None])[0] == got[i]


def test_pseudonormals_of_a_box():
    V, F = mg.box()
    fn, epn, vpn = TI.pseudonormals(V, F)
    np.testing.assert_allclose(np.linalg.norm(fn, axis=1), 1.0)
    # every corner of the unit box: angle-weighted normal along (+-1, +-1, +-1)
    np.testing.assert_allclose(_unit(vpn), _unit(V - 0.5), atol=1e-15)
    # every box edge (between two sides) has a diagonal pseudo-normal, the face diagonals a face one
    a, b = V[F], V[np.roll(F, -1, axis=1)]
    mid = 0.5 * (a + b) - 0.5
    on_side_edge = (np.abs(np.abs(mid) - 0.5) < 1e-12).sum(axis=2) == 2
    np.testing.assert_allclose(epn[on_side_edge], _unit(mid[on_side_edge]), atol=1e-15)
    np.testing.assert_allclose(epn[~on_side_edge], np.repeat(fn[:, None], 3, 1)[~on_side_edge], atol=1e-15)
    # an open mesh: the boundary edges get the face normal alone
    fn1, epn1, _ = TI.pseudonormals(V, F[:1])
    np.testing.assert_allclose(epn1[0], np.repeat(fn1, 3, 0))


@pytest.mark.parametrize("mesh", [mg.icosphere(2), mg.l_prism(), mg.pyramid()])
def test_pseudonormals_match_numpy(mesh):
    V, F = mesh
    fn, epn, vpn = TI.pseudonormals(V, F)
    t = V[F]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(fn, n, atol=1e-15)
    e_out, e_in = np.roll(t, -1, axis=1) - t, np.roll(t, 1, axis=1) - t
    ang = np.arccos(np.clip(np.einsum("fik,fik->fi", _unit(e_out), _unit(e_in)), -1, 1))
    want = np.zeros_like(V)
    np.add.at(want, F.reshape(-1), (ang[:, :, None] * n[:, None, :]).reshape(-1, 3))
    np.testing.assert_allclose(vpn, _unit(want), atol=1e-12)
    where = {(int(F[f, j]), int(F[f, (j + 1) % 3])): f for f in range(len(F)) for j in range(3)}
    for f in range(len(F)):
        for j in range(3):
            g = where[(int(F[f, (j + 1) % 3]), int(F[f, j]))]
            np.testing.assert_allclose(epn[f, j], _unit(n[f] + n[g]), atol=1e-15)


def test_index_has_no_h_and_memory_scales_with_faces():
    assert "h" not in inspect.signature(B.build_bvh).parameters
    assert "h" not in inspect.signature(TI.TriangleIndex).parameters
    V, F = mg.box((0.0, 0.0, 0.0), (10.0, 5.0, 3.0))  # a 10 m x 5 m x 3 m tank
    F = F[:, ::-1].copy()  # container
    tank = TI.TriangleIndex(V, F)
    assert tank.bvh.nbytes < 200 * len(F)
    for s in (1e-3, 1e3):  # the same mesh at another scale: the same index size
        assert TI.TriangleIndex(V * s, F).bvh.nbytes == tank.bvh.nbytes
    inside = RNG.uniform((0.01, 0.01, 0.01), (9.99, 4.99, 2.99), (1000, 3))
    outside = RNG.uniform(-3.0, 13.0, (4000, 3))
    outside = outside[np.any((outside < 0) | (outside > (10.0, 5.0, 3.0)), axis=1)]
    assert not tank.solid(inside).any()
    assert tank.solid(outside).all()
    big = mg.icosphere(4)
    per_face = B.build_bvh(*B.triangle_boxes(*big)).nbytes / len(big[1])
    assert per_face < 130  # O(N): ~105 bytes per face at leaf_size 4


@pytest.mark.parametrize("fluid", ["outside", "inside"])
@pytest.mark.parametrize("name", ["l_prism", "torus", "two_bodies"])
def test_side_beyond_h_in_near_cells(name, fluid):
    """Particles farther than h from every triangle but in near cells of the far-field grid take the
    side of their cell's centre (farfield.NEAR_FLUID / NEAR_SOLID): gamma must be exactly 0 or 1
    as the winding number says, on non-convex and multi-body meshes, for containers too."""
    import trimesh
    import sphprep
    from sphprep.prep.scene import prepare_mesh
    from sphprep.runtime.boundary import Boundary
    from sphprep.runtime.farfield import NEAR_FLUID, NEAR_SOLID

    V, F = _solid_meshes()[name]
    if fluid == "inside":
        F = F[:, ::-1].copy()
    h = 0.12 * float(np.ptp(V, axis=0).max())
    sc = prepare_mesh(trimesh.Trimesh(V, F, process=False), fluid="outside" if fluid == "outside" else "inside", h=h)
    b = Boundary(sc, sphprep.default_tables("poly6", h=h), threads=1)
    V, F = sc.vertices, sc.faces
    # shell points between h and h + 1.5 cells from the surface, both sides
    base = _near_surface_points(V, F, 3000, 1e-9, RNG)
    d = _unit(RNG.normal(size=base.shape)) * RNG.uniform(1.0, 1.0 + 1.5 * b.model.grid_cell / h, (len(base), 1)) * h
    X = base + d
    idx = TI.TriangleIndex(V, F)
    dist = np.sqrt(np.array([idx.nearest(x)[1] for x in X]))
    X = X[dist > h * (1 + 1e-6)]
    w, reliable = _solid_truth(X, V, F)
    X, w = X[reliable], w[reliable]
    st = b.model.grid_state
    assert np.isin(st, [NEAR_FLUID, NEAR_SOLID]).sum() > 0  # the case under test exists
    assert len(X) > 1000
    got = b.gamma(X)
    want = np.where(np.round(w) > 0.5, 0.0, 1.0)
    assert np.array_equal(got, want), (name, fluid, X[got != want][:5])


@pytest.mark.parametrize("name", ["l_prism", "torus"])
def test_near_cell_lists_give_the_bvh_answer(name):
    """The near cells' triangle lists (farfield._cell_lists) replace the BVH query: the same
    triangles in the same order, so bitwise the same gamma and gradient as the BVH alone
    (the path a scene takes when its lists would exceed MAX_LIST_ENTRIES)."""
    import trimesh
    import sphprep
    from sphprep.prep.scene import prepare_mesh
    from sphprep.runtime.boundary import Boundary

    V, F = _solid_meshes()[name]
    h = 0.2 * float(np.ptp(V, axis=0).max())
    sc = prepare_mesh(trimesh.Trimesh(V, F, process=False), h=h)
    with_lists = Boundary(sc, sphprep.default_tables("poly6", h=h), threads=1)
    m = with_lists.model
    assert len(m.cell_slots) > 0
    # the packed rank index counts the near cells before each near cell
    from sphprep.runtime.farfield import near_rank
    ranks = numba.njit(lambda index, cells: [near_rank(index, c) for c in cells])  # compiled callers only
    near = np.flatnonzero(m.grid_state < 0)
    assert list(ranks(m.cell_index, near)) == list(range(len(near)))
    state = with_lists.__getstate__()
    # clean cells (tests/test_clean_cells.py) need the lists: off on both sides
    state["model"] = state["model"]._replace(cell_clean=np.zeros(0, np.int32))
    with_lists.__setstate__(state)
    state["model"] = state["model"]._replace(cell_index=np.zeros(0, np.int64), cell_start=np.zeros(0, np.int32),
                                                    cell_slots=np.zeros(0, np.int32))
    bvh_only = Boundary.__new__(Boundary)
    bvh_only.__setstate__(state)
    X = np.vstack([_near_surface_points(sc.vertices, sc.faces, 2000, 0.5 * h, RNG),
                   RNG.uniform(V.min(0) - h, V.max(0) + h, (3000, 3))])
    a, b = with_lists.evaluate(X), bvh_only.evaluate(X)
    assert np.array_equal(a.gamma, b.gamma) and np.array_equal(a.gradient, b.gradient)
    assert (a.gamma == 1.0).any() and ((a.gamma > 0.0) & (a.gamma < 1.0)).mean() > 0.3  # far and band particles


@pytest.mark.parametrize("name", ["torus", "pyramid_on_box"])
def test_the_corner_test_before_the_vertex_query_gives_the_querys_answer(name):
    """Before the vertex BVH query, the runtime looks among the candidate triangles' corners for a
    vertex without a table whose reach holds x (then the query's answer is -1, the exact path).
    Without that test (an empty table of corner records) the answers
    are bitwise the same:
    on a curved mesh (every vertex without a table) and on a scene where some vertices have the
    octant table and one, an apex, has none."""
    import trimesh
    import sphprep
    from sphprep.prep.scene import prepare_mesh
    from sphprep.runtime.boundary import Boundary
    from sphprep.runtime.table_blocks import NO_TABLE

    if name == "torus":
        V, F = _solid_meshes()["torus"]
        mesh = trimesh.Trimesh(V, F, process=False)
    else:  # a square pyramid standing on a box: orthogonal box corners, a non-orthogonal apex
        mesh = trimesh.boolean.union([trimesh.creation.box(bounds=[[0, 0, 0], [2, 2, 1]]),
                                      trimesh.Trimesh([[0.5, 0.5, 1], [1.5, 0.5, 1], [1.5, 1.5, 1], [0.5, 1.5, 1],
                                                       [1, 1, 2]], [[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4],
                                                                    [2, 3, 4], [3, 0, 4]])], engine="manifold")
        V, F = mesh.vertices, mesh.faces
    h = 0.2 * float(np.ptp(V, axis=0).max())
    sc = prepare_mesh(mesh, h=h)
    b = Boundary(sc, sphprep.default_tables("poly6", h=h), threads=1)
    kinds = b.model.vertex_kind
    assert (kinds == NO_TABLE).any() and ((kinds != NO_TABLE).any() or name == "torus")
    # the records hold exactly the shared vertices without a table
    rec = b.model.corner_reach[sc.vertex_index]
    np.testing.assert_array_equal(rec[:, 3], np.where(kinds == NO_TABLE, b.model.vertex_reach ** 2, -1.0))
    np.testing.assert_array_equal(rec[kinds == NO_TABLE, :3], sc.vertex_position[kinds == NO_TABLE])
    assert np.count_nonzero(b.model.corner_reach[:, 3] >= 0) == np.count_nonzero(kinds == NO_TABLE)
    state = b.__getstate__()
    # clean cells off on both sides: near the box's corners they answer before the vertex query
    state["model"] = state["model"]._replace(cell_clean=np.zeros(0, np.int32))
    b.__setstate__(state)
    state["model"] = state["model"]._replace(corner_reach=np.zeros((0, 4)))
    query_only = Boundary.__new__(Boundary)
    query_only.__setstate__(state)
    near_vertices = sc.vertex_position[RNG.integers(0, len(sc.vertex_position), 1000)]
    X = np.vstack([_near_surface_points(sc.vertices, sc.faces, 3000, 0.8 * h, RNG),
                   near_vertices + RNG.normal(0, 0.5 * h, (1000, 3))])
    a = b.evaluate(X, gradient=True, diagnostics=True)
    c = query_only.evaluate(X, gradient=True, diagnostics=True)
    assert np.array_equal(a.gamma, c.gamma) and np.array_equal(a.gradient, c.gradient)
    for key in ("path", "planes", "edges", "vertices", "inside"):
        assert np.array_equal(a.diagnostics[key], c.diagnostics[key]), key
    exact = a.diagnostics["path"] == 2  # EXACT
    assert exact.mean() > (0.9 if name == "torus" else 0.05)
    # TABLE on the box, with the octant corners' residuals
    table = a.diagnostics["path"] == 1
    assert name == "torus" or (table.mean() > 0.3 and (a.diagnostics["vertices"] > 0).sum() > 100)


@functools.lru_cache(maxsize=None)
def _many_triangles(shape: str):
    """(scene, tables, h) of a fine sphere or of a box whose faces are split into many triangles,
    shared by the two variants of the test below (the scene bake is most of their time)."""
    import trimesh
    import sphprep
    from sphprep.prep.scene import prepare_mesh

    if shape == "sphere":
        mesh, h = trimesh.creation.icosphere(5), 0.5  # ~1,300 triangles within h of a surface point
    else:
        mesh = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
        for _ in range(5):
            mesh = mesh.subdivide()  # 12 * 4^5 coplanar triangles; ~600 within h of a face point
        h = 0.2
    sc = prepare_mesh(mesh, h=h)
    tables = sphprep.default_tables("poly6", h=h) if shape == "sphere" else sphprep.bake_tables(h, "poly6", scene=sc)
    return sc, tables, h


@pytest.mark.parametrize("lists", [True, False])
@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_particles_with_more_triangles_than_the_work_arrays_hold(shape, lists):
    """A particle with more candidate triangles than the work arrays hold (256 at first) makes the
    evaluator grow them and resume at that particle (algorithm.GROW): the answer is the exact
    reference's, on the exact path (a fine sphere) and the table path (a box whose faces are split
    into thousands of coplanar triangles), from the near cells' lists and from the BVH alone."""
    import trimesh
    from sphprep.exact.reference import Reference
    from sphprep.runtime.boundary import Boundary

    sc, tables, h = _many_triangles(shape)
    b = Boundary(sc, tables, threads=1)
    if not lists:
        state = b.__getstate__()
        state["model"] = state["model"]._replace(cell_clean=np.zeros(0, np.int32), cell_index=np.zeros(0, np.int64),
                                                 cell_start=np.zeros(0, np.int32), cell_slots=np.zeros(0, np.int32))
        b.__setstate__(state)
    m = trimesh.Trimesh(sc.vertices, sc.faces, process=False)
    pts, fid = trimesh.sample.sample_surface(m, 300, seed=2)
    X = pts + m.face_normals[fid] * RNG.uniform(-0.9 * h, 0.9 * h, 300)[:, None]
    r = b.evaluate(X, diagnostics=True)
    g, gg = Reference(sc.vertices, sc.faces, h).evaluate(X)
    tol = 1e-12 if shape == "sphere" else 5e-6  # the exact path; the scene tables' precision
    assert np.abs(r.gamma - g).max() < tol
    assert np.abs(r.gradient - gg).max() * h < 1e3 * tol
    path = r.diagnostics["path"]
    assert (path == (2 if shape == "sphere" else 1)).mean() > 0.9  # EXACT / TABLE
