"""sphprep.exact.reference (the exact per-triangle reference) against independent truth.

Truth used here: closed forms (plane S1 derived below from kernels.F and a quadrature of
W r; exact symmetric fractions at box faces, edges and corners; solid angles of a
dihedral edge, a square pyramid apex and the L-prism's reflex corner), ray casting
over a Fibonacci set of directions with exact radial integration (own ray-triangle
intersection; with 20000 directions the measured disagreement, which falls with the
direction count, is 1e-6 on the icosphere, 5e-6 on fandisk and 1.5e-5 at the L-prism's
sharp edges; asserted at 5e-5),
central finite differences for the gradient, and invariance under translation.
"""
from __future__ import annotations

import types
from pathlib import Path

import numpy as np
import pytest

import meshgen
from sphprep.exact import kernels, reference
from sphprep.errors import SphprepError

KERNELS = ["poly6", "cubic", "wendland"]
MESHES = Path(__file__).parents[2] / "shared" / "meshes"


# ---------------------------------------------------------------------------------------
# independent truth (tests/independent.py) and helpers
# ---------------------------------------------------------------------------------------
from independent import ray_cast_solid, rotation, s1_closed_form  # noqa: E402

def signed_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0


def near_surface_points(V, F, h, n, seed):
    """Points within 0.9 h of random surface points, on both sides."""
    rng = np.random.default_rng(seed)
    f = rng.integers(0, len(F), n)
    w = rng.dirichlet([1, 1, 1], n)
    p = np.einsum("ni,nik->nk", w, V[F[f]])
    nrm = np.cross(V[F[f, 1]] - V[F[f, 0]], V[F[f, 2]] - V[F[f, 0]])
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    return p + rng.uniform(-0.9 * h, 0.9 * h, (n, 1)) * nrm + rng.normal(scale=0.2 * h, size=(n, 3))


def load_real(name):
    trimesh = pytest.importorskip("trimesh")
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"real mesh {path} not present (../shared/meshes is not checked out)")
    m = trimesh.load(path, force="mesh")
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


# ---------------------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kernel", KERNELS)
def test_polynomial_pieces_reproduce_the_kernels(kernel):
    rad = reference.radial_for(kernel)
    k = kernels.get(kernel)
    r = np.linspace(0.0, 1.3, 1301)
    assert np.max(np.abs(rad.F(r) - k.F(r))) < 1e-14
    assert np.max(np.abs(rad.W(r) - k.W(r))) < 1e-13
    assert abs(rad.F1 - 1.0 / (4 * np.pi)) < 1e-15


@pytest.mark.parametrize("kernel", KERNELS)
def test_plane_matches_closed_form(kernel):
    h = 0.37
    V, F = meshgen.box((-40.0, -40.0, -40.0), (40.0, 40.0, 0.0))  # top face z = 0, normal +z
    ds = np.array([-1.2, -1.0, -0.8, -0.5, -0.31, -1e-3, -1e-9, 0.0, 1e-12, 1e-9, 1e-6, 0.05, 0.3,
                   0.4999, 0.5, 0.5001, 0.77, 0.999, 1.0, 1.5]) * h
    pts = np.column_stack([np.full_like(ds, 0.3), np.full_like(ds, -0.2), ds])
    got = reference.gamma_solid((V, F), pts, h, kernel)
    want = np.array([s1_closed_form(d, kernel, h) for d in ds])
    assert np.max(np.abs(got - want)) < 1e-12
    assert np.max(np.abs(reference.gamma((V, F), pts, h, kernel) - (1.0 - want))) < 1e-12


def test_box_faces_edges_corners_exactly_on_them():
    # obstacle and container; the exact values follow from the symmetry of the ball
    V, F = meshgen.box((0.0, 0.0, 0.0), (3.0, 3.0, 3.0))
    pts = np.array([[1.5, 1.5, 0.0], [1.5, 0.0, 0.0], [0.0, 0.0, 0.0], [3.0, 1.5, 3.0], [3.0, 3.0, 3.0],
                    [0.0, 1.2, 1.7]])
    frac = np.array([0.5, 0.25, 0.125, 0.25, 0.125, 0.5])
    for kernel in KERNELS:
        ob = reference.gamma_solid((V, F), pts, 1.0, kernel)
        co = reference.gamma_solid((V, F[:, ::-1]), pts, 1.0, kernel)
        assert np.max(np.abs(ob - frac)) < 1e-12
        assert np.max(np.abs(co - (1.0 - frac))) < 1e-12


def test_on_surface_values_match_solid_angles():
    h = 0.5
    # a dihedral edge of 30 degrees (triangular prism): on the edge gamma' = 30/360
    V, F = meshgen.triangle_prism(30.0, leg=5.0, height=5.0)
    assert signed_volume(V, F) > 0
    g = reference.gamma_solid((V, F), [[0.0, 0.0, 2.5]], h)
    assert abs(g[0] - 30.0 / 360.0) < 1e-12
    # square pyramid apex: solid angle 4 asin(a^2 / (a^2 + H^2))
    a, H = 2.0, 3.0
    V, F = meshgen.pyramid(a, H)
    g = reference.gamma_solid((V, F), [[0.0, 0.0, H]], h)
    assert abs(g[0] - np.arcsin(a * a / (a * a + H * H)) / np.pi) < 1e-12
    # reflex corner of the L-prism (top face, where the concave vertical edge ends): 3/8
    V, F = meshgen.l_prism(height=2.0)
    V = V * 3.0
    g = reference.gamma_solid((V, F), [[3.0, 3.0, 6.0], [3.0, 3.0, 3.0]], h)
    assert np.max(np.abs(g - [3.0 / 8.0, 3.0 / 4.0])) < 1e-12


def test_continuous_at_vertices_and_edges_from_both_sides():
    # generic orientation; along a line through a surface point gamma' is C^1:
    # |g(p + s u) - g(p) - s grad.u| <= C s^2 on both sides, here checked at s = 1e-6 .. 1e-12
    Q = rotation(3)
    V, F = meshgen.icosphere(2, 1.0)
    V = V @ Q.T + [0.3, -0.2, 0.1]
    h = 0.45
    ref = reference.Reference(V, F, h)
    vertex = V[7]
    edge_mid = 0.5 * (V[F[5, 0]] + V[F[5, 1]])
    face_pt = V[F[9]].mean(axis=0)
    u = np.array([0.6, -0.48, 0.64])
    s = np.array([1e-12, 1e-10, 1e-8, 1e-6])
    for p in (vertex, edge_mid, face_pt):
        g0 = ref.gamma_solid(p[None])[0]
        grad = -ref.gamma_gradient(p[None])[0]
        for sign in (1.0, -1.0):
            pts = p + sign * s[:, None] * u
            lin = g0 + sign * s * (grad @ u)
            assert np.all(np.abs(ref.gamma_solid(pts) - lin) < 1e-12 + 10.0 * s**2)


def test_far_and_deep_points():
    V, F = meshgen.icosphere(2, 1.0)
    h = 0.2
    far = np.array([[3.0, 0.0, 0.0], [0.0, -1.5, 0.4], [10.0, 10.0, 10.0]])
    deep = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1], [0.0, 0.0, 0.7]])
    assert np.all(reference.gamma((V, F), far, h) == 1.0)
    assert np.all(reference.gamma((V, F), deep, h) == 0.0)
    assert np.all(reference.gamma((V, F[:, ::-1]), far, h) == 0.0)  # container: outside is solid
    assert np.all(reference.gamma((V, F[:, ::-1]), deep, h) == 1.0)
    assert np.all(reference.gamma_gradient((V, F), np.vstack([far, deep]), h) == 0.0)


@pytest.mark.parametrize("case", ["l_prism", "icosphere", "fandisk"])
def test_against_ray_casting(case):
    if case == "l_prism":
        V, F = meshgen.l_prism(height=1.0)
        V = V @ rotation(1).T
        h = 0.6
    elif case == "icosphere":
        V, F = meshgen.icosphere(2, 1.0)
        h = 0.35
    else:
        V, F = load_real("fandisk.obj")
        h = 0.12
    assert signed_volume(V, F) > 0
    pts = near_surface_points(V, F, h, 4 if case == "fandisk" else 6, seed=11)
    got = reference.gamma_solid((V, F), pts, h)
    want = np.array([ray_cast_solid(V, F, x, h) for x in pts])
    assert np.max(np.abs(got - want)) < 5e-5
    assert np.ptp(got) > 0.2  # the points really probe the surface


def test_translation_changes_nothing():
    V, F = meshgen.l_prism(height=1.0)
    V = V @ rotation(5).T
    h = 0.5
    pts = near_surface_points(V, F, h, 300, seed=2)
    shift = np.array([1e4, -1e4, 1e4])
    g0, d0 = reference.Reference(V, F, h).evaluate(pts)
    g1, d1 = reference.Reference(V + shift, F, h).evaluate(pts + shift)
    assert np.max(np.abs(g1 - g0)) < 1e-8
    assert np.max(np.abs(d1 - d0)) < 1e-8


@pytest.mark.parametrize("kernel", KERNELS)
def test_gradient_matches_finite_differences(kernel):
    V, F = meshgen.l_prism(height=1.0)
    V = V @ rotation(8).T
    h = 0.7
    ref = reference.Reference(V, F, h, kernel)
    pts = near_surface_points(V, F, h, 40, seed=4)
    grad = ref.gamma_gradient(pts)
    step = 1e-5
    fd = np.stack([(ref.gamma(pts + step * e) - ref.gamma(pts - step * e)) / (2 * step) for e in np.eye(3)], axis=1)
    assert np.max(np.abs(grad - fd)) < 1e-6
    assert np.max(np.abs(grad)) > 0.5  # not trivially zero
    g2, d2 = ref.evaluate(pts)
    assert np.max(np.abs(d2 - grad)) < 1e-15 and np.max(np.abs(g2 - ref.gamma(pts))) < 1e-15


def test_inputs_and_refusals():
    trimesh = pytest.importorskip("trimesh")
    V, F = meshgen.octahedron(1.0)
    pts = np.array([[0.2, 0.1, 0.0], [0.9, 0.0, 0.3]])
    base = reference.gamma_solid((V, F), pts, 0.5)
    scene_like = types.SimpleNamespace(vertices=V, faces=F)
    assert np.array_equal(reference.gamma_solid(scene_like, pts, 0.5), base)
    tm = trimesh.Trimesh(V, F, process=False)
    assert np.array_equal(reference.gamma_solid(tm, pts, 0.5), base)
    assert np.allclose(reference.gamma_solid((V.astype(np.float32), F), pts.astype(np.float32), 0.5), base, atol=1e-6)
    assert reference.gamma_solid((V, F), pts[0], 0.5).shape == ()
    with pytest.raises(SphprepError, match="not closed"):
        reference.gamma_solid((V, F[:-1]), pts, 0.5)
    with pytest.raises(SphprepError, match="same direction"):
        reference.gamma_solid((V, meshgen.flip_faces(F, [0])), pts, 0.5)
    with pytest.raises(SphprepError, match="h must be"):
        reference.gamma_solid((V, F), pts, 0.0)
    with pytest.raises(SphprepError, match="kernel"):
        reference.gamma_solid((V, F), pts, 0.5, "gauss")
    with pytest.raises(SphprepError, match="points"):
        reference.gamma_solid((V, F), np.zeros((2, 2)), 0.5)
    with pytest.raises(SphprepError):
        reference.gamma_solid("mesh.stl", pts, 0.5)


def test_points_on_the_edges_of_a_cad_mesh_resolve():
    """On angle_block.STL, 11 of its 1,056 edge midpoints once stopped the reference ("cannot
    resolve points lying on the surface ..."): there the rounded sign of the point's in-plane offset
    from the edge line gave one face of the edge the angle 2 pi and the other 0, so the pseudo-normal
    was one face's normal, running along the other face's plane. Truth: the mean of the values
    1e-6 h to either side along the two faces' mean normal (gamma' is C^1, so to ~1e-12)."""
    trimesh = pytest.importorskip("trimesh")
    from sphprep.prep.scene import prepare_mesh

    path = MESHES / "angle_block.STL"
    if not path.exists():
        pytest.skip(f"real mesh {path} not present (../shared/meshes is not checked out)")
    h = 0.142
    sc = prepare_mesh(path, h=h)
    m = trimesh.Trimesh(sc.vertices, sc.faces, process=False)
    ref = reference.Reference(sc.vertices, sc.faces, h)
    mid = m.vertices[m.face_adjacency_edges].mean(axis=1)
    normal = m.face_normals[m.face_adjacency].sum(axis=1)
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    got = ref.gamma_solid(mid)  # all 1,056 resolve
    step = 1e-6 * h * normal
    want = 0.5 * (ref.gamma_solid(mid + step) + ref.gamma_solid(mid - step))
    assert np.abs(got - want).max() < 1e-10


# a turned box (a fuzz run's seed 74) and two points 3.9e-11 h from its edges, more than h from
# every other feature; and a turned step (seed 33) with points 1.1e-11 h from an edge and 2.2e-11 h
# from its reflex vertex. At the fixed step 100 tau neither the pseudo-normal (one face's normal,
# running along the other face) nor any of the three generic directions (each within 3 degrees of
# one of the faces) cleared the surface, and the reference refused them.
TURNED_BOX_V = np.array([
    [-0.17842687948318123, -0.06078543635964284, -1.633630034183284],
    [0.2880466443474358, -1.3700990001324924, -1.1104620511298884],
    [-0.23884565983398426, 0.4031593712821807, -0.41866082457410425],
    [0.22762786399663276, -0.9061541924906688, 0.10450715847929104],
    [-1.0442207827421264, -0.34333655918974604, -1.5687906011859098],
    [-0.5777472589115094, -1.6526501229625956, -1.0456226181325143],
    [-1.1046395630929293, 0.12060824845207752, -0.3538213915767302],
    [-0.6381660392623123, -1.1887053153207718, 0.1693465914766651]])
TURNED_BOX_F = np.array([[0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4], [2, 6, 7], [2, 7, 3],
                         [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]])
TURNED_BOX_X = np.array([[-0.1378539092181671, -1.0254288662994855, 0.1318781423201012],
                         [-0.6837763688928238, -0.22570582343375462, -1.5957843364417972]])
TURNED_STEP_V = np.array([
    [-0.10316219186308917, -1.0797522976014169, -1.4011262054120954],
    [-1.317187187914623, -0.33138106698315484, -1.6303811212779804],
    [-1.4006564583740762, -0.28143069784506014, -1.025311435257274],
    [-0.8446494422521216, -0.624174592114855, -0.9203157868015569],
    [-0.9620750220989704, -0.553903808300419, -0.06909642981380604],
    [-0.3040570421693911, -0.9595311446488862, 0.055162837596361425],
    [0.31629286737389983, -0.39879756271473243, -1.3994773582889217],
    [-0.8977321286776342, 0.3495736679035296, -1.6287322741548067],
    [-0.9812013991370871, 0.3995240370416243, -1.0236625881341004],
    [-0.42519438301513257, 0.05678014277182947, -0.9186669396783832],
    [-0.5426199628619816, 0.12705092658626554, -0.06744758269063234],
    [0.11539801706759789, -0.2785764097622017, 0.05681168471953513]])
TURNED_STEP_F = np.array([[1, 3, 2], [7, 8, 9], [3, 5, 4], [9, 10, 11], [3, 0, 5], [9, 11, 6], [0, 3, 1], [6, 7, 9],
                          [0, 1, 7], [0, 7, 6], [1, 2, 8], [1, 8, 7], [2, 3, 9], [2, 9, 8], [3, 4, 10], [3, 10, 9],
                          [4, 5, 11], [4, 11, 10], [5, 0, 6], [5, 6, 11]])
TURNED_STEP_X = np.array([[0.28998517773266697, -0.3830542981474693, -1.2087726184169925],
                          [-0.425194383025633, 0.05678014276387873, -0.9186669396743182]])


def test_points_beside_turned_edges_resolve_with_a_grown_step():
    """Where no direction clears the surface at 100 tau, the two-sided step grows tenfold (to at
    most 1e-5 h), as the runtime's does. Truth: on the box, the quarter ball of a convex
    right-angled edge (1/4 of the solid fraction, 3/4 from the container's side; 3.9e-11 h off the
    edge moves it by less than 1e-10); on the step, the mean of the values 1e-6 h to either side
    along random directions (gamma' is C^1 with a Lipschitz gradient, so to ~1e-12)."""
    h_box, h_step = 0.3120383929994276, 0.6396789172451224
    for F, frac in ((TURNED_BOX_F, 0.25), (TURNED_BOX_F[:, ::-1], 0.75)):
        got = reference.Reference(TURNED_BOX_V, F, h_box, "cubic").gamma_solid(TURNED_BOX_X)
        assert np.abs(got - frac).max() < 1e-9
    rng = np.random.default_rng(5)
    for F in (TURNED_STEP_F, TURNED_STEP_F[:, ::-1]):
        ref = reference.Reference(TURNED_STEP_V, F, h_step, "cubic")
        got = ref.gamma_solid(TURNED_STEP_X)
        for u in rng.normal(size=(4, 3)):
            step = 1e-6 * h_step * u / np.linalg.norm(u)
            want = 0.5 * (ref.gamma_solid(TURNED_STEP_X + step) + ref.gamma_solid(TURNED_STEP_X - step))
            assert np.abs(got - want).max() < 1e-10
