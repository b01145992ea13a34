"""The compiled exact per-triangle path (sphprep.runtime.exact_path) against the numpy exact reference.

Truth: ``Reference(vertices, faces, h, kernel)`` (closed-form per-triangle integrals, ~1e-14) and the
closed-form plane integral S1.  The solid indicator passed to the compiled path comes from an
independent winding number (Van Oosterom-Strackee, computed here), never from the values compared.
"""
from __future__ import annotations

import subprocess
import sys

import numba
import numpy as np
import pytest
import trimesh

import meshgen
from sphprep.facade import boundary_for
from sphprep.prep.scene import prepare_mesh
from sphprep.runtime import exact_path as ep
from sphprep.tools import exact_triangles as et

try:  # the package is being reorganised; accept either home of the reference
    from sphprep.exact.reference import Reference
except ImportError:  # pragma: no cover
    from sphprep.reference import Reference
try:
    from sphprep.exact.integrals import S1, dS1
except ImportError:  # pragma: no cover
    from sphprep.integrals import S1, dS1

KERNELS = ["poly6", "cubic", "wendland"]
TOL = 1e-12


def winding(points, V, F):
    """Generalised winding number (solid angles / 4 pi) of the oriented triangles at the points."""
    t = V[F]
    out = np.zeros(len(points))
    for s in range(0, len(points), 256):
        r = t[None] - points[s:s + 256, None, None, :]
        a, b, c = r[..., 0, :], r[..., 1, :], r[..., 2, :]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        num = np.einsum("...i,...i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("...i,...i", a, b) * lc + np.einsum("...i,...i", a, c) * lb
               + np.einsum("...i,...i", b, c) * la)
        out[s:s + 256] = (2.0 * np.arctan2(num, den)).sum(axis=1) / (4.0 * np.pi)
    return out


def inside_flags(points, V, F):
    """Solid indicator from the winding number: w = 1 in an obstacle's solid, w = -1 in a container's
    fluid (faces reversed), 0 elsewhere; the orientation comes from the signed volume."""
    w = winding(points, V, F)
    k = np.rint(w)
    assert np.all(np.abs(w - k) < 1e-6), "winding number not near an integer (point too close to the surface)"
    t = V[F]
    obstacle = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() > 0
    return k > 0.5 if obstacle else k > -0.5


def torus():
    import trimesh

    m = trimesh.creation.torus(1.0, 0.4, major_sections=20, minor_sections=10)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


MESHES = {
    "icosphere": (lambda: meshgen.icosphere(2, 1.0), 0.45),
    "box": (lambda: meshgen.box((0, 0, 0), (1.0, 0.8, 0.6)), 0.35),
    "torus": (torus, 0.3),
}


def surface_points(V, F, n, rng):
    """Random points on the faces and their normals."""
    f = rng.integers(0, len(F), n)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    a, b, c = V[F[f, 0]], V[F[f, 1]], V[F[f, 2]]
    p = a + u[:, None] * (b - a) + v[:, None] * (c - a)
    nrm = np.cross(b - a, c - a)
    return p, nrm / np.linalg.norm(nrm, axis=1)[:, None]


def compare(V, F, h, kernel, P, ins=None):
    """(max |gamma' - reference|, max |grad gamma' - reference| h); ``ins`` the solid indicator,
    from the winding number unless given."""
    ref = Reference(V, F, h, kernel)
    want = ref.gamma_solid(P)
    want_g = -ref.gamma_gradient(P)  # grad gamma' = -grad gamma
    if ins is None:
        ins = inside_flags(P, V, F)
    got, got_g = et.solid_fraction_batch(P, V, F, h, ep.kernel_id(kernel), ins)
    return np.abs(got - want).max(), np.abs(got_g - want_g).max() * h


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("name", list(MESHES))
def test_random_points_match_reference(name, kernel):
    make, h = MESHES[name]
    V, F = make()
    rng = np.random.default_rng(7)
    p, nrm = surface_points(V, F, 300, rng)
    P = p + nrm * rng.uniform(-1.5 * h, 1.5 * h, len(p))[:, None] + rng.normal(scale=0.05 * h, size=p.shape)
    for FF in (F, F[:, ::-1].copy()):  # obstacle, container
        ev, eg = compare(V, FF, h, kernel, P)
        assert ev <= TOL and eg <= TOL, (name, kernel, ev, eg)


@pytest.mark.parametrize("kernel", KERNELS)
def test_points_near_faces_edges_vertices(kernel):
    """Points 1e-9 h (and 1e-6 h) off faces, edges and vertices, on both sides (random directions:
    this includes points of the fluid that lie ~1e-14 h behind the plane of one face of an edge)."""
    rng = np.random.default_rng(3)
    for name in ("box", "icosphere", "torus"):
        make, h = MESHES[name]
        V, F = make()
        p, nrm = surface_points(V, F, 40, rng)
        E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        e = E[rng.integers(0, len(E), 100)]
        s = rng.random(100)[:, None]
        pe = V[e[:, 0]] + s * (V[e[:, 1]] - V[e[:, 0]])
        pv = V[rng.integers(0, len(V), 20)]
        base = np.concatenate([p, pe, pv])
        dirs = rng.normal(size=base.shape)
        dirs /= np.linalg.norm(dirs, axis=1)[:, None]
        P = np.concatenate([base + 1e-9 * h * dirs, base - 1e-9 * h * dirs, base + 1e-6 * h * dirs,
                            p + 1e-9 * h * nrm, p - 1e-9 * h * nrm])
        for FF in (F, F[:, ::-1].copy()):
            ev, eg = compare(V, FF, h, kernel, P)
            assert ev <= TOL and eg <= TOL, (name, kernel, ev, eg)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("offset, riser", [(0.0, 0.01), (1.2e4, 0.1)])
def test_points_on_a_face_beside_a_reflex_edge(kernel, offset, riser):
    """Points on either face of a step's reflex edge (the solid spans 270 degrees there), 0.5 to 8
    surface tolerances tau from the edge: the pseudo-normal is that face's normal, so its step runs
    parallel to the other face, a few tau away, and clears it only once it has grown past the riser.
    With the step moved 1.2e4 away at h = 0.19 (riser 0.53 h), tau is 2.7e-10 h, and such points got
    gamma' = 0 from steps grown beyond h (off by 0.75, as on a random union of boxes); at the origin
    (riser h/19) they got the mean of two points 0.1 h apart (off by 1e-3, 7e-3 on that union)."""
    V, F = meshgen.prism([(0, 0), (2, 0), (2, 1), (1, 1), (1, 1 + riser), (0, 1 + riser)])
    V = V + offset * np.array([-0.99, 1.18, -0.81])
    h = 0.19
    corner = np.array([1.0, 1.0, 0.5]) + offset * np.array([-0.99, 1.18, -0.81])
    tau = ep.surface_tol.py_func(*corner, h)  # the Python body of the compiled function
    r = np.array([0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0]) * tau * h
    on_y = corner + r[:, None] * [1.0, 0.0, 0.0]   # on the face y = 1 (x in [1, 2])
    on_x = corner + r[:, None] * [0.0, 1.0, 0.0]   # on the riser x = 1
    P = np.concatenate([on_y, on_x])
    want = Reference(V, F, h, kernel).gamma_solid(P)
    ids = np.arange(len(F))
    for inside in (False, True):  # on the surface the flag does not matter
        got = np.array([et.solid_fraction(p, ids, len(ids), V, F, h, ep.kernel_id(kernel), inside)[0] for p in P])
        assert np.abs(got - want).max() < 1e-9, (kernel, offset, inside, np.abs(got - want).max())
    assert np.all((want > 0.5) & (want < 0.95))  # a reflex edge's value, not a clamped 0 or 1


@pytest.mark.parametrize("kernel", KERNELS)
def test_point_exactly_on_a_face_takes_the_limit(kernel):
    """On a face, either inside flag gives the value of the reference 1e-9 h to that side."""
    V, F = meshgen.box((0, 0, 0), (1.0, 1.0, 1.0))
    h = 0.4
    ref = Reference(V, F, h, kernel)
    kid = ep.kernel_id(kernel)
    ids = np.arange(len(F), dtype=np.int64)
    for x, n in (([0.3, 0.45, 1.0], [0, 0, 1.0]), ([1.0, 0.2, 0.7], [1.0, 0, 0]), ([0.5, 0.0, 0.5], [0, -1.0, 0])):
        x, n = np.array(x), np.array(n)
        for inside in (False, True):
            side = -1.0 if inside else 1.0
            want = ref.gamma_solid((x + side * 1e-9 * h * n)[None])[0]
            got = et.solid_fraction(x, ids, len(ids), V, F, h, kid, inside)
            assert abs(got[0] - want) < 1e-8
        # the per-triangle jump: R(fluid side) - R(solid side) = 1 on the face's own triangle
        t = [k for k in range(len(F)) if np.allclose(np.cross(V[F[k, 1]] - V[F[k, 0]], V[F[k, 2]] - V[F[k, 0]]) @ n,
                                                     np.linalg.norm(np.cross(V[F[k, 1]] - V[F[k, 0]],
                                                                             V[F[k, 2]] - V[F[k, 0]])))]
        jumps = [et.triangle_term(x, V[F[k, 0]], V[F[k, 1]], V[F[k, 2]], h, kid, 1.0)[0]
                 - et.triangle_term(x, V[F[k, 0]], V[F[k, 1]], V[F[k, 2]], h, kid, -1.0)[0] for k in t]
        assert abs(sum(jumps) - 1.0) < 1e-12


@pytest.mark.parametrize("kernel", KERNELS)
def test_large_triangle_is_the_plane_S1(kernel):
    """One triangle much larger than h: ind + R_t = S1(d), gradient = dS1/dd n."""
    h = 0.7
    a, b, c = np.array([-300.0, -300.0, 0.0]), np.array([300.0, -300.0, 0.0]), np.array([0.0, 400.0, 0.0])
    kid = ep.kernel_id(kernel)
    for dd in np.concatenate([np.linspace(-1.2, 1.2, 49), [1e-12, -1e-12, 0.999999, -0.999999]]) * h:
        x = np.array([0.37, -1.3, dd])
        R, gx, gy, gz = et.triangle_term(x, a, b, c, h, kid, 1.0 if dd >= 0 else -1.0)
        ind = 1.0 if dd < 0 else 0.0
        assert abs(ind + R - S1(dd, kernel, h)) < 1e-13
        assert abs(gz - dS1(dd, kernel, h)) * h < 1e-12 and gx == pytest.approx(0, abs=1e-13) and abs(gy) < 1e-13
    # exactly on the plane: the side decides, the two limits differ by the full jump 1
    x = np.array([0.1, 0.2, 0.0])
    Rp = et.triangle_term(x, a, b, c, h, kid, 1.0)[0]
    Rm = et.triangle_term(x, a, b, c, h, kid, -1.0)[0]
    assert abs(Rp - S1(0.0, kernel, h)) < 1e-13 and abs(1.0 + Rm - S1(0.0, kernel, h)) < 1e-13


@pytest.mark.parametrize("kernel", KERNELS)
def test_far_triangles_give_exactly_zero(kernel):
    kid = ep.kernel_id(kernel)
    h = 0.5
    rng = np.random.default_rng(11)
    for _ in range(200):
        tri = rng.normal(size=(3, 3))
        # a point at distance in (h, 1.01 h) from the triangle: from its nearest point, outward
        bary = rng.dirichlet([1, 1, 1])
        q = bary @ tri
        nrm = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        nrm /= np.linalg.norm(nrm)
        x = q + nrm * h * (1.0 + 1e-12 + 0.01 * rng.random())
        out = et.triangle_term(x, tri[0], tri[1], tri[2], h, kid, 1.0)
        assert out == (0.0, 0.0, 0.0, 0.0)
        # beyond an edge's end: distance to the corner > h
        x = tri[0] + (tri[0] - tri.mean(axis=0)) / np.linalg.norm(tri[0] - tri.mean(axis=0)) * h * 3.0
        dist = min(np.linalg.norm(x - t) for t in tri)
        if dist > h * 1.5:
            out = et.triangle_term(x, tri[0], tri[1], tri[2], h, kid, 1.0)
            assert out[0] == 0.0


@pytest.mark.parametrize("kernel", KERNELS)
def test_degenerate_triangles_add_nothing(kernel):
    """A zero-area triangle (a repeated corner, or three corners on a line) within h adds exactly
    nothing, also amid a batch of real ones: the exact sum's frame has no division checks, so such a
    triangle's frame is NaN, which must be skipped and never taken as the nearest distance."""
    kid = ep.kernel_id(kernel)
    V, F = meshgen.icosphere(2, 1.0)
    h = 0.6
    k = len(V)
    V2 = np.vstack([V, [[0.9, 0.1, 0.2], [1.1, 0.1, 0.2], [1.3, 0.1, 0.2]]])  # three points on a line
    bad = np.array([[k, k + 1, k + 2], [0, 0, 1], [5, 5, 5]], np.int64)
    rng = np.random.default_rng(23)
    P = rng.normal(size=(40, 3))
    P = P / np.linalg.norm(P, axis=1)[:, None] * rng.uniform(0.8, 1.2, (40, 1))
    P[:3] = [[1.0, 0.1, 0.2], [1.05, 0.12, 0.21], [1.2, 0.09, 0.18]]  # on and beside the collinear one
    ins = inside_flags(P, V, F)
    for x, inside in zip(P, ins):
        ids = np.arange(len(F), dtype=np.int64)
        want = et.solid_fraction(x, ids, len(ids), V, F, h, kid, bool(inside))
        F2 = np.vstack([bad, F, bad])  # degenerate ones first, last, and many real ones between
        ids2 = np.arange(len(F2), dtype=np.int64)
        got = et.solid_fraction(x, ids2, len(ids2), V2, F2, h, kid, bool(inside))
        assert np.isfinite(got).all()
        assert abs(got[0] - want[0]) < 1e-14 and np.abs(np.array(got[1:]) - want[1:]).max() < 1e-12
        for t in bad:
            assert et.triangle_term(x, V2[t[0]], V2[t[1]], V2[t[2]], h, kid, 1.0) == (0.0, 0.0, 0.0, 0.0)


def test_solid_fraction_subset_and_api():
    """solid_fraction over a candidate superset = the batch result; kernel ids; radial tables."""
    V, F = meshgen.icosphere(2, 1.0)
    h = 0.4
    rng = np.random.default_rng(5)
    P = rng.normal(size=(50, 3))
    P = P / np.linalg.norm(P, axis=1)[:, None] * rng.uniform(0.7, 1.3, (50, 1))
    ins = inside_flags(P, V, F)
    vals, grads = et.solid_fraction_batch(P, V, F, h, 0, ins)
    cen = V[F].mean(axis=1)
    for k in range(len(P)):
        ids = np.nonzero(np.linalg.norm(cen - P[k], axis=1) < 2.0 * h)[0].astype(np.int64)  # superset
        ids = np.concatenate([ids, np.zeros(5, np.int64)])  # trailing entries beyond n_tri are ignored
        g = et.solid_fraction(P[k], ids, len(ids) - 5, V, F, h, 0, bool(ins[k]))
        assert abs(g[0] - vals[k]) < 1e-14 and np.abs(np.array(g[1:]) - grads[k]).max() < 1e-12
    assert ep.kernel_id("Wendland") == 2 and ep.kernel_id(1) == 1
    with pytest.raises(Exception):
        ep.kernel_id("gauss")
    br2, gR, gRi, gW, w, F1 = et.radial_tables("cubic")
    assert gR.shape == (2, 9) and F1 == pytest.approx(1.0 / (4.0 * np.pi), rel=1e-14)


def test_quadrature_rule_is_exact_to_degree_six():
    """The 12-point rule of the in-ball split integrates every monomial l1^i l2^j, i + j <= 6, over
    the triangle exactly (mean value 2 i! j! / (i + j + 2)!), and degree 7 not (so it is a real test)."""
    from math import factorial

    q = ep.QUADRATURE
    assert q.shape == (12, 3) and np.all(q[:, :2] > 0) and np.all(q[:, 0] + q[:, 1] < 1) and np.all(q[:, 2] > 0)
    worst7 = 0.0
    for i in range(8):
        for j in range(8 - i):
            got = float(np.sum(q[:, 2] * q[:, 0] ** i * q[:, 1] ** j))
            want = 2.0 * factorial(i) * factorial(j) / factorial(i + j + 2)
            if i + j <= 6:
                assert abs(got - want) < 2e-16, (i, j, got - want)
            else:
                worst7 = max(worst7, abs(got - want))
    assert worst7 > 1e-8


def test_in_ball_split_matches_reference_on_a_fine_sphere():
    """Poly6 with h = 4 mean edges: most triangles lie wholly inside the ball and take the split
    g(r^2) (y - x)·n - F(1) Omega (quadrature and Van Oosterom-Strackee); points 1e-3, 1e-7 and
    1e-11 h off edges and corners make some of them fall back (without that guard the error there
    is 5e-11 to 6e-9, measured). Against the reference, both orientations."""
    V, F = meshgen.icosphere(4, 1.0)
    edge = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    h = 4.0 * edge
    rng = np.random.default_rng(17)
    p, nrm = surface_points(V, F, 120, rng)
    E = F[rng.integers(0, len(F), 60)]
    s = rng.random(60)[:, None]
    pe = V[E[:, 0]] + s * (V[E[:, 1]] - V[E[:, 0]])
    pv = V[rng.integers(0, len(V), 30)]
    dirs = rng.normal(size=(90, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    off = np.repeat([1e-3, 1e-7, 1e-11], 30)[:, None] * h
    P = np.concatenate([p + nrm * rng.uniform(-h, h, (len(p), 1)), np.concatenate([pe, pv]) + off * dirs])
    # the branch is exercised: most (point, triangle) pairs within h have every corner within h
    t = V[F]
    r = np.linalg.norm(t[None] - P[:, None, None], axis=3)
    near = r.min(axis=2) < h
    assert (r.max(axis=2) < h)[near].mean() > 0.5
    for FF in (F, F[:, ::-1].copy()):
        ev, eg = compare(V, FF, h, "poly6", P)
        assert ev <= TOL and eg <= TOL, (ev, eg)


def test_atan2_within_two_ulp_of_libm():
    """The exact path's own atan2 (table + series) against numpy's over magnitudes 1e-30 .. 1e30,
    and the special values (zeros of both signs, infinities, subnormals) within 2 ulp too."""
    @numba.njit
    def run(y, x, out):
        for i in range(y.shape[0]):
            out[i] = ep._atan2(y[i], x[i])

    rng = np.random.default_rng(29)
    n = 400_000
    y = rng.normal(size=n) * 10.0 ** rng.uniform(-30, 30, n)
    x = rng.normal(size=n) * 10.0 ** rng.uniform(-30, 30, n)
    sp = np.array([0.0, -0.0, 1.0, -1.0, 1e-310, -1e-310, np.inf, -np.inf, 1.0 / 64, 1.0 / 128])
    ys, xs = np.meshgrid(sp, sp)
    y = np.concatenate([y, ys.ravel(), rng.normal(size=1000)])
    x = np.concatenate([x, xs.ravel(), y[-1000:] * (1 + 1e-3 * rng.normal(size=1000))])  # near 45 degrees
    out = np.empty_like(y)
    run(y, x, out)
    want = np.arctan2(y, x)
    assert np.all(np.signbit(out) == np.signbit(want))
    assert np.max(np.abs(out - want) / np.spacing(np.abs(want) + 1e-300)) <= 2.0

    # the branch-free form that the batch loops vectorise: the same bits, NaN only where both
    # magnitudes are zero or both infinite (those go to libm)
    @numba.njit
    def lanes(y, x, out):
        for i in range(y.shape[0]):
            out[i] = ep._atan2_lanes(y[i], x[i])

    fast = np.empty_like(y)
    lanes(y, x, fast)
    special = (np.maximum(abs(y), abs(x)) == 0) | np.isinf(np.minimum(abs(y), abs(x)))
    assert special.sum() == 8
    assert np.array_equal(np.isnan(fast), special)
    assert np.array_equal(fast[~special], out[~special])


@pytest.mark.parametrize("kernel", KERNELS)
def test_batch_form_rounds_as_the_scalar_form(kernel):
    """_core's branch-free form (the one the interval batch vectorises) and its scalar form give the
    same bits for every triangle, since the two triangles of an edge may take different ones and
    their large terms must cancel: random triangles across the ball, small ones near a corner or an
    edge of it, and points almost on the plane or on an edge's line (where d or l round to tiny)."""
    kid = ep.kernel_id(kernel)

    @numba.njit
    def both(U, out):
        for i in range(U.shape[0]):
            u = U[i]
            f = ep._frame(u[0], u[1], u[2], u[3], u[4], u[5], u[6], u[7], u[8], True, False, True)
            args = f[3:23]
            out[i, 0], out[i, 1] = ep._core(*args, kid, 1.0, False)
            out[i, 2], out[i, 3] = ep._core(*args, kid, 1.0, True)
            out[i, 4] = f[23]

    rng = np.random.default_rng(7 + kid)
    n = 20_000
    centre = rng.normal(size=(n, 1, 3)) * rng.uniform(0.0, 1.1, (n, 1, 1))
    U = centre + rng.normal(size=(n, 3, 3)) * 10.0 ** rng.uniform(-4, 0.3, (n, 1, 1))
    flat = U[: n // 4].copy()
    flat[..., 2] = 1e-13 * rng.normal(size=(n // 4, 3))  # the point (nearly) on the plane
    line = U[n // 4: n // 2].copy()
    line[:, 1, :] = line[:, 0, :] * -rng.uniform(0.2, 3.0, (n // 4, 1))  # an edge through (nearly) the point
    line[:, 1, :] += 1e-14 * rng.normal(size=(n // 4, 3))
    U = np.concatenate([flat, line, U[n // 2:]]).reshape(n, 9)
    out = np.empty((n, 5))
    both(U, out)
    within = out[:, 4] < 1.0
    assert within.sum() > n // 2
    scalar, lanes = out[within, :2], out[within, 2:4]
    nan = np.isnan(lanes).any(axis=1)  # lanes the batch hands to the scalar form
    assert nan.mean() < 1e-3
    assert np.all(np.isfinite(scalar))
    assert np.array_equal(lanes[~nan], scalar[~nan])


def test_log_within_one_ulp_of_libm():
    """The exact path's own log (exponent from the bits, atanh series) against numpy's over
    1e-300 .. 1e300, near 1 (the ratios of the odd kernels' Delta asinh: no digits lost there), and
    the special values: the scalar form hands those to libm, the branch-free one gives NaN there
    and the same bits elsewhere."""
    @numba.njit
    def run(x, out, fast):
        for i in range(x.shape[0]):
            out[i] = ep._log(x[i])
            fast[i] = ep._log_lanes(x[i])

    rng = np.random.default_rng(31)
    wide = 10.0 ** rng.uniform(-300, 300, 200_000)
    near_one = 1.0 + rng.normal(size=100_000) * 10.0 ** rng.uniform(-15, -1, 100_000)
    edges = np.array([np.sqrt(2.0), np.nextafter(np.sqrt(2.0), 0), np.sqrt(0.5), 2.0, 0.5, 1.0,
                      np.nextafter(1.0, 2), np.nextafter(1.0, 0), 2.2250738585072014e-308, 1.7976931348623157e308])
    special = np.array([0.0, -0.0, -1.0, 1e-310, np.inf, -np.inf, np.nan])
    x = np.concatenate([wide, near_one, edges, special])
    out = np.empty_like(x)
    fast = np.empty_like(x)
    run(x, out, fast)
    with np.errstate(divide="ignore", invalid="ignore"):
        want = np.log(x)
    ok = ~np.isnan(want)
    assert np.array_equal(np.isnan(out), np.isnan(want))
    assert np.array_equal(out[np.isinf(want)], want[np.isinf(want)])
    finite = ok & np.isfinite(want)
    assert np.max(np.abs(out[finite] - want[finite]) / np.spacing(np.abs(want[finite]) + 1e-300)) <= 1.0
    n = len(special)
    assert np.all(np.isnan(fast[-n:]))
    assert np.array_equal(fast[:-n], out[:-n])


def _rotated_plate(thickness, seed):
    """A 1 x 0.7 plate of the given thickness about the origin, turned by a random rotation q (no
    axis-aligned rounding): (V, F, q, half sizes)."""
    half = np.array([0.5, 0.35, 0.5 * thickness])
    V, F = meshgen.box(-half, half)
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return V @ q.T, F, q, half


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("thickness_h", [0.176, 1.0 / 3.0, 1.0 / 6.0])
def test_points_next_to_a_thin_plate_corners_and_rims(kernel, thickness_h):
    """Points 3e-11 h to 1e-6 h from a thin plate's corners and edges (rims and face diagonals): the
    far sheet's triangles see the particle's foot as close to their own corner or edge, 0.18 h to
    h/6 below. The in-plane angle
    outside the ball is then a small difference of two angles near pi/2, each carrying the rounding
    of the foot's offsets (4e-17 h absolute against 1e-11 h). Taking it as span less the in-ball
    angles was off by up to 1.2e-7 here (3.1e-6 at 1.04e-11 h from a corner)."""
    h = 0.35
    V, F, q, half = _rotated_plate(thickness_h * h, seed=int(1000 * thickness_h))
    rng = np.random.default_rng(41)
    E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    pe = V[E[:, 0]] + rng.random((len(E), 1)) * (V[E[:, 1]] - V[E[:, 0]])
    base = np.concatenate([np.repeat(V, 12, axis=0), np.repeat(pe, 4, axis=0)])
    dirs = rng.normal(size=base.shape)
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    P = base + dirs * (h * 10.0 ** rng.uniform(-10.5, -6.0, len(base)))[:, None]
    # the indicator in the plate's own frame (the winding number cannot settle points this close)
    in_plate = np.all(np.abs(P @ q) < half, axis=1)
    for FF, ins in ((F, in_plate), (F[:, ::-1].copy(), ~in_plate)):
        ev, eg = compare(V, FF, h, kernel, P, ins)
        assert ev <= TOL and eg <= TOL, (kernel, thickness_h, ev, eg)


# a plate 0.176 h thick (a fuzz run's seed 174), and a particle 1.04e-11 h from one of its corners,
# just beyond the surface tolerance tau (1e-11 h), on the fluid side: off by 3.1e-6 before the fix
PLATE_V = np.array([
    [0.20193629902172427, -0.551803350720354, -0.1732145049374714],
    [0.16185691671839686, -0.5540977761999125, -0.20505234543954923],
    [0.396715565487348, 0.061986579673014186, -0.4626477012695831],
    [0.35663618318402057, 0.05969215419345575, -0.49448554177166093],
    [-0.35663618318402057, -0.05969215419345575, 0.49448554177166093],
    [-0.396715565487348, -0.061986579673014186, 0.4626477012695831],
    [-0.16185691671839686, 0.5540977761999125, 0.20505234543954923],
    [-0.20193629902172427, 0.551803350720354, 0.1732145049374714]])
PLATE_F = np.array([[1, 3, 0], [4, 1, 0], [0, 3, 2], [2, 4, 0], [1, 7, 3], [5, 1, 4], [5, 7, 1], [3, 7, 2],
                    [6, 4, 2], [2, 7, 6], [6, 5, 4], [7, 5, 6]])
PLATE_H = 0.29156983270171344
PLATE_X = np.array([[-0.3967155654897059, -0.0619865796730466, 0.4626477012676524]])


def test_boundary_next_to_the_fuzz_plate_corner():
    """The fuzz run's case through the whole runtime: the particle takes the exact path (2) and is
    within 1e-12 of the reference (it was off by 3.1e-6)."""
    sc = prepare_mesh((PLATE_V, PLATE_F), fluid="outside", h=PLATE_H, kernel="cubic")
    got = boundary_for(sc).evaluate(PLATE_X, diagnostics=True)
    want = Reference(PLATE_V, PLATE_F, PLATE_H, "cubic").gamma_solid(PLATE_X)
    assert got.diagnostics["path"][0] == 2
    assert abs(got.gamma_solid[0] - want[0]) < TOL


@pytest.mark.parametrize("kernel", KERNELS)
def test_boundary_on_a_curved_mesh_for_every_kernel(kernel):
    """Every kernel through the whole runtime on an icosphere (each vertex its own cone: the exact
    path, with the batches full): the model names the kernel, and gamma matches the reference of
    that kernel to 1e-12 (another kernel's exact path would be off by ~1e-2)."""
    mesh = trimesh.creation.icosphere(subdivisions=2)
    h = 0.3
    sc = prepare_mesh(mesh, fluid="outside", h=h, kernel=kernel)
    b = boundary_for(sc)
    assert b.model.kernel == ep.kernel_id(kernel)
    rng = np.random.default_rng(5)
    d = rng.normal(size=(400, 3))
    P = d / np.linalg.norm(d, axis=1)[:, None] * (1.0 + rng.uniform(-h, h, 400))[:, None]
    got = b.evaluate(P, diagnostics=True)
    want = Reference(np.asarray(sc.vertices), np.asarray(sc.faces), h, kernel).gamma_solid(P)
    assert np.mean(got.diagnostics["path"] == 2) > 0.9
    assert np.abs(got.gamma_solid - want).max() < TOL


def test_the_exact_path_compiles_only_when_a_particle_wants_it():
    """In a fresh process a box's particles (all served by the tables) leave the exact path's C
    entry uncompiled; then a sphere's first particles that want it, on two threads, have it
    compiled mid-call and resume where they stopped: every value as the reference's."""
    code = """
import numpy as np, trimesh
from sphprep.facade import boundary_for
from sphprep.prep.scene import prepare_mesh
from sphprep.exact.reference import Reference
from sphprep.runtime import exact_entry
box = boundary_for(prepare_mesh(trimesh.creation.box(), fluid="inside", h=0.2), threads=2)
r = box.evaluate(np.random.default_rng(0).uniform(-0.45, 0.45, (3000, 3)), diagnostics=True)
print(int(np.sum(r.diagnostics["path"] == 2)), len(exact_entry._COMPILED))
sc = prepare_mesh(trimesh.creation.icosphere(subdivisions=2), fluid="outside", h=0.3)
d = np.random.default_rng(5).normal(size=(3000, 3))
P = d / np.linalg.norm(d, axis=1)[:, None] * np.random.default_rng(6).uniform(0.7, 1.3, (3000, 1))
r = boundary_for(sc, threads=2).evaluate(P, diagnostics=True)
want = Reference(np.asarray(sc.vertices), np.asarray(sc.faces), 0.3, "poly6").gamma_solid(P)
print(int(np.sum(r.diagnostics["path"] == 2)), len(exact_entry._COMPILED), np.abs(r.gamma_solid - want).max())
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[:2] == ["0", "0"]
    assert int(out[2]) > 1000 and out[3] == "1" and float(out[4]) < TOL


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_an_exception_in_the_exact_entry_leaves_nan_not_stale_memory():
    """numba's C wrapper swallows an exception inside a cfunc (and prints it): call_exact's results
    are then NaN, whatever the stack held (an entry that raises before writing anything)."""
    from sphprep.runtime.exact_entry import SIGNATURE, call_exact, entry_address

    def failing(mode, x0, x1, x2, ids_p, n, v_p, nv, f_p, nf, h, inside, out_p):
        x0 / (x1 * 0.0)  # ZeroDivisionError (numba's Python error model)

    entry = numba.cfunc(SIGNATURE)(failing)

    @numba.njit
    def call(address, V, F, ids):
        return call_exact(address, 1, 0.5, 0.0, 0.0, ids, 1, V, F, 1.0, False)

    V, F = np.eye(3), np.array([[0, 1, 2]], np.int64)
    assert np.isnan(call(entry.address, V, F, np.zeros(1, np.int64))).all()
    assert np.isfinite(call(entry_address(0), V, F, np.zeros(1, np.int64))[:4]).all()
