"""Exact integral blocks of the boundary model: S1 (one plane), S2 (a wedge), the vertex cone, ExactBlocks.

Definitions and sign conventions are docs/method.md §2-§3 and docs/architecture.md:
``S1(d) = |B|`` for the back half-space of one plane at signed distance d (d > 0
on the fluid side), ``S2(beta, d1, d2) = |B_1 ∩ B_2|`` for the wedge of opening
angle beta bounded by two planes through a common edge line.  All take the
kernel (name or :class:`~sphprep.exact.kernels.Kernel`) and the support radius h,
broadcast over arrays and return float64.

How S2 is computed (exact up to a Gauss-Legendre rule that is converged to
~1e-14; see tests/test_integrals.py for the measured accuracy):

* Integrating W along the edge direction turns S2 into the integral of the
  line-integrated kernel K2 over the wedge's 2D cross-section W2 (apex at the
  edge line) inside the disk of radius h around the particle's projection x0.
* With G_tail(t) = ∫_t^h K2(s) s ds, the field G(|y - x0|)(y - x0)/|y - x0|^2
  has divergence K2, so (2D divergence theorem, G(h) = 1/(2π))
  ``S2 = [x0 ∈ W2] + sum over the two sides of sign(d_i) R(|d_i|, u_i)``,
  where R(a, u) = ∫_u^∞ G_tail(sqrt(a^2 + s^2)) a/(a^2 + s^2) ds is the
  G_tail-weighted angle the part of a side beyond its foot offset u subtends,
  seen from distance a.
* R is a 1D integral in s = a sinh(v).  Writing G_tail = G_tail(0) - G splits it
  into the exact subtended angle, G_tail(0) (acos a - atan(u/a)), minus the
  integral of g(v) = G(a cosh v)/cosh v.  g has no pole (G(s) ~ s^2) and is
  O(a), so small distances to a side cost nothing; the 1/cosh v pole that
  would otherwise need ever more nodes as a -> 0 is in the closed-form angle.
  The v-range is split at the radius h/4 (a long smooth piece, then the part
  near the disk exit), at the kernel's own breakpoints (cubic: h/2) and at the
  exit; every piece gets a fixed number of Gauss-Legendre nodes, and pieces
  that end where the kernel is not analytic use v = v_end - L y^2, which turns
  the (v_end - v)^(k+1/2) endpoint behaviour into a polynomial in y.  Every
  point gets the same node count, so the evaluation is one vectorised pass.
* dS2/dd1 = -(K2 integrated along the side of plane 1 that bounds the wedge,
  inside the disk): moving plane 1 outward by δ removes a slab of thickness δ
  over that face.  It uses the same v pieces with K2(s) s in place of g (one
  more split and more nodes on the long piece, where that integrand is O(1)).

Near-flat folds: the particle's coordinate along the planes,
-(d2 + d1 cos beta)/sin beta, is formed as ((d2 - d1) + 2 d1 cos^2(beta/2))/sin beta
for beta > π/2 (and the mirror form below), so it keeps full relative
precision as beta -> π or 0.  Exactly on a side (or within 1e-250 h) R takes its
exact a -> 0 limit; on the edge line itself that limit is taken along the bisector.
"""
from __future__ import annotations

import numpy as np

from sphprep.errors import SphprepError, check_h
from sphprep.exact.cone import cone_solid, cone_solid_grad
from sphprep.exact.kernels import Kernel, get
from sphprep.geometry import cone_problem, vertex_rays

__all__ = ["S1", "dS1", "S2", "S2_grad", "S2_and_grad", "cone_solid", "cone_solid_grad", "ExactBlocks"]

#: Below this distance to a side (units of h) R uses its a -> 0 limit (error O(A_MIN)); above it
#: the v-range acosh(h/a) stays < 580, so cosh(v) cannot overflow.
A_MIN = 1e-250
#: The gradient's side integral L(a, u) is smooth in a^2 at a = 0 (error O(a^2) when a is raised
#: to this floor); the floor keeps the v-range short enough for the K2 s integrand, which grows
#: like e^v (R's integrand g is O(a), so R needs no such floor).
A_MIN_GRAD = 1e-7
#: Radius (units of h) of the soft breakpoint that separates the long, smooth part of a
#: side's integral from the part near the disk exit.
_S_SOFT = 0.25
#: Gauss-Legendre nodes per piece (plain pieces, and pieces ending at a non-analytic point);
#: the gradient's plain pieces carry an O(1) integrand growing like e^v and get more nodes.
N_PLAIN = 16
N_END = 16
N_PLAIN_GRAD = 20
#: points per vectorised chunk (bounds temporary memory to ~chunk * nodes * 8 bytes per array)
_CHUNK = 4096


def _gl01(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


_X_PLAIN, _W_PLAIN = _gl01(N_PLAIN)
_X_PLAIN_GRAD, _W_PLAIN_GRAD = _gl01(N_PLAIN_GRAD)
_Y_END, _W_END = _gl01(N_END)


def _kernel_and_h(kernel, h) -> tuple[Kernel, float]:
    return get(kernel), check_h(h)


def _distances(d, h, what="d"):
    q = np.asarray(d, dtype=np.float64) / h
    if np.isnan(q).any():
        raise SphprepError(f"signed distance {what} contains NaN; pass finite distances (or ±inf)")
    return q


# ---------------------------------------------------------------------------------------
# one plane
# ---------------------------------------------------------------------------------------
def S1(d, kernel: str | Kernel = "poly6", h: float = 1.0) -> np.ndarray:
    """|B| for one plane at signed distance d: 0 for d >= h, 1 for d <= -h (closed form)."""
    kern, h = _kernel_and_h(kernel, h)
    q = _distances(d, h)
    tail = kern.k1_tail_q(np.minimum(np.abs(q), 1.0))
    return np.where(q >= 0.0, tail, 1.0 - tail)


def dS1(d, kernel: str | Kernel = "poly6", h: float = 1.0) -> np.ndarray:
    """d S1 / d d = -K1(|d|) (W integrated over the plane), in 1/length."""
    kern, h = _kernel_and_h(kernel, h)
    q = _distances(d, h)
    return -kern.k1_q(np.minimum(np.abs(q), 1.0)) / h


# ---------------------------------------------------------------------------------------
# the side integrals R (value) and L (gradient) by pieces in v, s = a sinh v
# ---------------------------------------------------------------------------------------
def _side_nodes(kern: Kernel, a, w, split_plain: bool):
    """Nodes v (n, m) and weights (n, m) for ∫_w^V dv, V = acosh(1/a), split as described above.

    ``split_plain`` cuts the plain piece [0, vB] again at vB - 2: needed when the integrand is
    O(1) near vB (K2 s for the gradient), whose singularity at V is then >= 3.4 beyond the long
    piece instead of 1.4.
    """
    V = np.arccosh(1.0 / a)
    vB = np.arccosh(np.maximum(_S_SOFT / a, 1.0))
    hard = [np.clip(np.arccosh(np.maximum(b / a, 1.0)), vB, V) for b in kern.breaks if b > _S_SOFT] + [V]
    w = w[:, None]
    plain = [np.maximum(vB - 2.0, 0.0), vB] if split_plain else [vB]
    x, wx = (_X_PLAIN_GRAD, _W_PLAIN_GRAD) if split_plain else (_X_PLAIN, _W_PLAIN)
    nodes, weights = [], []
    lo_k = np.zeros_like(vB)
    for hi_k in plain:
        lo = np.clip(w, lo_k[:, None], hi_k[:, None])
        length = hi_k[:, None] - lo
        nodes.append(lo + length * x)
        weights.append(length * wx)
        lo_k = hi_k
    for hi_k in hard:
        lo = np.clip(w, lo_k[:, None], hi_k[:, None])
        length = hi_k[:, None] - lo
        nodes.append(hi_k[:, None] - length * _Y_END**2)
        weights.append(2.0 * length * _Y_END * _W_END)
        lo_k = hi_k
    return np.concatenate(nodes, axis=1), np.concatenate(weights, axis=1)


def _side_integrals(kern: Kernel, a, u, want_value: bool, want_grad: bool):
    """R(a, u) and L(a, u) = ∫_u^∞ K2(sqrt(a^2 + s^2)) ds for 0 < a < 1 (units of h), sharing nodes.

    R = G_tail(0) (acos a - atan(u/a)) - ∫ g dv with g = G(a cosh v)/cosh v,
    G = G_tail(0) - G_tail: the first term is the exact angle the side subtends
    (it carries the 1/cosh v pole); g has no pole and is O(a), so its integral
    converges on long pieces.
    """
    U = np.sqrt((1.0 - a) * (1.0 + a))
    full = u <= -U  # the whole chord of the disk lies beyond u
    none = u >= U
    mid = ~(full | none)
    R = np.where(full, kern.k1_tail_q(a), 0.0) if want_value else None
    L = np.where(full, kern.k1_q(a), 0.0) if want_grad else None
    if np.any(mid):
        am, um = a[mid], u[mid]
        V = np.arccosh(1.0 / am)
        w = np.minimum(np.arcsinh(np.abs(um) / am), V)
        v, wt = _side_nodes(kern, am, w, want_grad)
        cv = np.cosh(v)
        s = np.minimum(am[:, None] * cv, 1.0)
        if want_value and want_grad:
            k2_s, g_tail_s = kern.k2_and_g_tail_q(s)
        elif want_value:
            g_tail_s = kern.g_tail_q(s)
        else:
            k2_s = kern.k2_closed_q(s)
        if want_value:
            h0 = float(kern.g_tail_q(np.float64(0.0)))
            g_part = np.einsum("ij,ij->i", (h0 - g_tail_s) / cv, wt)
            angle = np.arccos(am)
            total = h0 * angle - 0.5 * kern.k1_tail_q(am)  # ∫_0^V g dv, from the whole line = S1(a)
            R[mid] = h0 * (angle - np.arctan(um / am)) - np.where(um >= 0.0, g_part, 2.0 * total - g_part)
        if want_grad:
            k_part = np.einsum("ij,ij->i", k2_s * s, wt)
            L[mid] = np.where(um >= 0.0, k_part, kern.k1_q(am) - k_part)
    return R, L


def _side_terms(kern: Kernel, a, u, want_value: bool, want_grad: bool):
    """R and L for 0 <= a < 1 with the floors A_MIN (R) and A_MIN_GRAD (L) applied.

    R below A_MIN is replaced by its a -> 0 limit by the caller.
    """
    a_v = np.maximum(a, A_MIN)
    a_g = np.maximum(a, A_MIN_GRAD)
    if not want_value:
        return None, _side_integrals(kern, a_g, u, False, True)[1]
    if not want_grad:
        return _side_integrals(kern, a_v, u, True, False)[0], None
    R, L = _side_integrals(kern, a_v, u, True, True)
    low = a < A_MIN_GRAD
    if np.any(low):
        L[low] = _side_integrals(kern, a_g[low], u[low], False, True)[1]
    return R, L


def _foot_numerators(b, q1, q2):
    """(q2 + q1 cos b, q1 + q2 cos b) without cancellation as b -> π or 0."""
    wide = b > 0.5 * np.pi
    c2 = 2.0 * np.cos(0.5 * b) ** 2  # 1 + cos b
    s2 = 2.0 * np.sin(0.5 * b) ** 2  # 1 - cos b
    n1 = np.where(wide, (q2 - q1) + q1 * c2, (q2 + q1) - q1 * s2)
    n2 = np.where(wide, (q1 - q2) + q2 * c2, (q1 + q2) - q2 * s2)
    return n1, n2


def _wedge_general(kern: Kernel, b, q1, q2, want_value: bool, want_grad: bool):
    """S2 and its gradient (units of h) for 0 < b < π and -1 < q1, q2 < 1."""
    sb = np.sin(b)
    n1, n2 = _foot_numerators(b, q1, q2)
    value = ((q1 < 0.0) & (q2 < 0.0)).astype(np.float64) if want_value else None
    g = []
    # the a -> 0 limit of R is homogeneous in (q1, q2): evaluate it on the normalised pair so
    # that exact zeros (a particle on the edge line: approached along the bisector) and tiny
    # distances keep their ratio
    r0 = np.maximum(np.abs(q1), np.abs(q2))
    safe = r0 > 0.0
    qn1 = np.where(safe, q1 / np.where(safe, r0, 1.0), 1.0)
    qn2 = np.where(safe, q2 / np.where(safe, r0, 1.0), 1.0)
    nn1, nn2 = _foot_numerators(b, qn1, qn2)
    h0 = float(kern.g_tail_q(np.float64(0.0)))
    for q, num, qn, numn in ((q1, n1, qn1, nn1), (q2, n2, qn2, nn2)):
        a = np.abs(q)
        sign = np.where(q < 0.0, -1.0, 1.0)
        tiny = a < A_MIN
        R, L = _side_terms(kern, a, num / sb, want_value, want_grad)
        if want_value and np.any(tiny):
            R = np.where(tiny, h0 * (0.5 * np.pi - np.arctan2(numn, np.abs(qn) * sb)), R)
        if want_value:
            value += sign * R
        if want_grad:
            g.append(-L)
    return value, (g if want_grad else None)


def _wedge(kern: Kernel, beta, q1, q2, want_value: bool, want_grad: bool):
    """Dispatch the clamped cases of docs/method.md §3 and run the general case in chunks (units of h)."""
    beta, q1, q2 = np.broadcast_arrays(
        np.asarray(beta, dtype=np.float64), np.asarray(q1, dtype=np.float64), np.asarray(q2, dtype=np.float64)
    )
    shape = beta.shape
    b, q1, q2 = beta.ravel(), q1.ravel(), q2.ravel()
    if not np.all(np.isfinite(b)) or np.any((b < 0.0) | (b > np.pi)):
        bad = b[~(np.isfinite(b) & (b >= 0.0) & (b <= np.pi))][0]
        raise SphprepError(f"wedge opening angle beta must be in [0, pi] radians; got {bad!r}")
    n = b.size
    value = np.zeros(n) if want_value else None
    g1 = np.zeros(n) if want_grad else None
    g2 = np.zeros(n) if want_grad else None

    empty = (q1 >= 1.0) | (q2 >= 1.0) | (b == 0.0)
    only2 = ~empty & (q1 <= -1.0)  # the ball lies inside B_1: S2 = S1(d2)
    only1 = ~empty & ~only2 & (q2 <= -1.0)
    flat = ~empty & ~only1 & ~only2 & (b == np.pi)  # coplanar: S2 = S1(max(d1, d2))
    general = ~(empty | only1 | only2 | flat)

    def plane(q):
        t = kern.k1_tail_q(np.minimum(np.abs(q), 1.0))
        return np.where(q >= 0.0, t, 1.0 - t), -kern.k1_q(np.minimum(np.abs(q), 1.0))

    for mask, q, target in ((only2, q2, 2), (only1, q1, 1)):
        if np.any(mask):
            v, dv = plane(q[mask])
            if want_value:
                value[mask] = v
            if want_grad:
                (g2 if target == 2 else g1)[mask] = dv
    if np.any(flat):
        qa, qb = q1[flat], q2[flat]
        v, dv = plane(np.maximum(qa, qb))
        if want_value:
            value[flat] = v
        if want_grad:  # not differentiable at d1 = d2: share the one-sided slopes equally there
            share = np.where(qa > qb, 1.0, np.where(qa < qb, 0.0, 0.5))
            g1[flat] = share * dv
            g2[flat] = (1.0 - share) * dv
    idx = np.flatnonzero(general)
    for start in range(0, idx.size, _CHUNK):
        sel = idx[start : start + _CHUNK]
        v, g = _wedge_general(kern, b[sel], q1[sel], q2[sel], want_value, want_grad)
        if want_value:
            value[sel] = v
        if want_grad:
            g1[sel], g2[sel] = g
    return (
        value.reshape(shape) if want_value else None,
        (g1.reshape(shape), g2.reshape(shape)) if want_grad else None,
    )


def S2(beta, d1, d2, kernel: str | Kernel = "poly6", h: float = 1.0) -> np.ndarray:
    """|B_1 ∩ B_2| for a wedge of opening angle beta (radians) at signed distances d1, d2.

    Broadcasts over arrays.  Clamped exactly: d_i >= h gives 0, d_i <= -h gives
    S1 of the other plane, beta = π gives S1(max(d1, d2)), beta = 0 gives 0.
    Accuracy ~1e-14 absolute (measured in tests/test_integrals.py).
    """
    kern, h = _kernel_and_h(kernel, h)
    value, _ = _wedge(kern, beta, _distances(d1, h, "d1"), _distances(d2, h, "d2"), True, False)
    return value


def S2_grad(beta, d1, d2, kernel: str | Kernel = "poly6", h: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(dS2/dd1, dS2/dd2) in 1/length: minus W integrated over each plane's face of the wedge."""
    kern, h = _kernel_and_h(kernel, h)
    _, (g1, g2) = _wedge(kern, beta, _distances(d1, h, "d1"), _distances(d2, h, "d2"), False, True)
    return g1 / h, g2 / h


def S2_and_grad(beta, d1, d2, kernel: str | Kernel = "poly6", h: float = 1.0):
    """(S2, dS2/dd1, dS2/dd2) in one pass (shares the geometry and quadrature nodes)."""
    kern, h = _kernel_and_h(kernel, h)
    value, (g1, g2) = _wedge(kern, beta, _distances(d1, h, "d1"), _distances(d2, h, "d2"), True, True)
    return value, g1 / h, g2 / h


# the vertex cone: cone_solid and cone_solid_grad (sphprep.exact.cone) are re-exported here
# ---------------------------------------------------------------------------------------
# the three blocks bound to one scene, exactly
# ---------------------------------------------------------------------------------------
class ExactBlocks:
    """S1, S2 of the scene's edges and the scene's vertex cones, exactly (what the tables store).

    Tests and benchmarks compare the baked tables, as the runtime reads them, with these.
    ``scene`` needs the Scene attributes edge_beta, vertex_offsets, vertex_facets,
    vertex_edges, vertex_index, vertex_position, edge_points, edge_vertices and
    facet_normal.  ``vertex_support`` (S,) gives, per shared vertex, a radius beyond
    which its residual C_v is taken to vanish (default 2 h for every vertex, which
    covers the shapes measured in docs/method.md §3); support 0 marks a vertex as having
    no residual (``vertex_problems`` says why for cones that cannot be integrated).
    """

    def __init__(self, scene, kernel: str | Kernel = "poly6", h: float = 1.0, vertex_support=None):
        kern, h = _kernel_and_h(kernel, h)
        self.scene = scene
        self.kernel = kern.name
        self._kern = kern
        self.h = h
        self._edge_beta = np.asarray(scene.edge_beta, dtype=np.float64)
        n_vertices = len(np.asarray(scene.vertex_position).reshape(-1, 3))
        if vertex_support is None:
            support = np.full(n_vertices, 2.0 * h)
        else:
            support = np.asarray(vertex_support, dtype=np.float64)
            try:
                support = np.broadcast_to(support, (n_vertices,)).copy()
            except ValueError:
                raise SphprepError(
                    f"vertex_support must be a scalar or one radius per shared vertex ({n_vertices}); "
                    f"got shape {support.shape}"
                ) from None
            if not np.all(np.isfinite(support)) or np.any(support < 0.0):
                raise SphprepError("vertex_support must hold finite radii >= 0 (0 = no residual for that vertex)")
        self._cones: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._rays: np.ndarray | None = None
        # a vertex whose cone cannot be integrated exactly (facets merged within the coplanar
        # tolerance that do not meet in a line) gets no residual
        self.vertex_problems = {}
        for vid in np.flatnonzero(support > 0):
            _, rays, normals = self.vertex_cone(int(vid))
            problem = cone_problem(rays, normals)
            if problem is not None:
                self.vertex_problems[int(vid)] = problem
        support = support.copy()
        support[list(self.vertex_problems)] = 0.0
        self.vertex_support = support

    def plane(self, d):
        """(S1(d), dS1/dd) for signed distances d (world units)."""
        return S1(d, self._kern, self.h), dS1(d, self._kern, self.h)

    def edge(self, edge_ids, d1, d2):
        """(S2, dS2/dd1, dS2/dd2) for scene edges ``edge_ids`` at signed distances d1, d2."""
        ids = np.asarray(edge_ids, dtype=np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= self._edge_beta.size):
            raise SphprepError(f"edge ids must lie in [0, {self._edge_beta.size}); got {ids.min()}..{ids.max()}")
        return S2_and_grad(self._edge_beta[ids], d1, d2, self._kern, self.h)

    def vertex_cone(self, vertex_id: int):
        """(apex (3,), rays (n, 3), normals (n, 3)) of shared vertex ``vertex_id``, in the scene's cyclic order.

        Ray k is the unit direction of incident edge e_k away from the vertex; normal k is
        the fluid normal of facet f_k, which lies between e_k and e_{k+1}.
        """
        vid = int(vertex_id)
        if vid not in self._cones:
            sc = self.scene
            offsets = np.asarray(sc.vertex_offsets)
            if not 0 <= vid < offsets.size - 1:
                raise SphprepError(f"vertex id {vid} is out of range [0, {offsets.size - 1})")
            apex = np.asarray(sc.vertex_position, dtype=np.float64)[vid]
            if self._rays is None:
                # the same cone geometry the runtime and the baker use (stored in scene files)
                rays = getattr(sc, "vertex_rays", None)
                self._rays = vertex_rays(sc) if rays is None else np.asarray(rays, dtype=np.float64).reshape(-1, 3)
            ring = slice(int(offsets[vid]), int(offsets[vid + 1]))
            rays = self._rays[ring]
            normals = np.asarray(sc.facet_normal, dtype=np.float64)[np.asarray(sc.vertex_facets)[ring]]
            self._cones[vid] = (apex, rays, normals)
        return self._cones[vid]

    def cone(self, vertex_ids, points):
        """(|cone_v|, gradient (n, 3)) at world points (n, 3), point i for vertex vertex_ids[i]."""
        ids = np.asarray(vertex_ids, dtype=np.int64).reshape(-1)
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if ids.size != pts.shape[0]:
            raise SphprepError(f"cone: {ids.size} vertex ids for {pts.shape[0]} points; pass one id per point")
        value = np.zeros(ids.size)
        grad = np.zeros((ids.size, 3))
        for vid in np.unique(ids):  # a loop over distinct vertices, not points
            sel = ids == vid
            apex, rays, normals = self.vertex_cone(int(vid))
            value[sel] = cone_solid(pts[sel], apex, rays, normals, self._kern, self.h)
            grad[sel] = cone_solid_grad(pts[sel], apex, rays, normals, self._kern, self.h)
        return value, grad
