"""Baking tables: exact node values, B-spline coefficients, validation against the exact blocks,
resolution control, leave-outs.

This module owns :func:`bake_tables` (generic or per scene) and everything it
needs to decide what to bake and to prove how good it is:

- node values come from the exact blocks (``exact.integrals.S1/dS1/S2``, ``cone_solid``)
  in units of h, on uniform grids with ghost nodes (beyond beta in [0, pi] the
  wedge integral is continued exactly, see :func:`exact_edge`); every 2D/3D table
  is stored as the cubic B-spline coefficients that interpolate them
  (:func:`sphprep.bake.spline.bspline_prefilter`), rounded to the storage dtype;
- every table is validated on random points that are not grid points
  (generic edges: random beta too, with extra samples near 0 and pi), by
  evaluating the stored coefficients (:mod:`sphprep.bake.spline`); max and RMS
  errors are stored with it;
- with ``tol`` resolutions grow (from the measured error and the order of
  the B-splines) until every table meets it or a size cap is reached;
- per scene: one 2D edge slice per distinct beta, one |cone| table per
  distinct vertex shape (congruence under rotation), sized by the measured
  support of its residual C_v = |cone| - cone_core, and none where |C_v| stays
  below ``tol``.

The runtime never imports this module (it reads what :mod:`sphprep.tables_file` writes).
"""
from __future__ import annotations

import math
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
from scipy.spatial import cKDTree

from sphprep._version import __version__
from sphprep.bake.spline import EdgeLookup, GridStack, PlaneLookup, bspline_prefilter
from sphprep.errors import SphprepError, check_h
from sphprep.exact.cone import cone_solid, cone_solid_grad
from sphprep.exact.core import cone_core_active
from sphprep.exact.integrals import S1, S2, S2_and_grad, dS1
from sphprep.exact.kernels import get as get_kernel
from sphprep.geometry import cone_problem, vertex_cones, wedge_distances
from sphprep.h5io import sha256_file
from sphprep.prep.scene import load_scene
from sphprep.scene_file import OCTANT_SOLID_KIND, orthogonal_octants
from sphprep.tables_file import TableEntry, Tables

def _bake_threads() -> int:
    given = os.environ.get("SPHPREP_BAKE_THREADS", "")
    if given.strip().isdigit() and int(given) > 0:
        return int(given)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


#: threads for the exact evaluations (numpy releases the GIL inside its loops: on 2 cores a vertex
#: shape's residual took 0.65 of one thread's time, bitwise equal); SPHPREP_BAKE_THREADS overrides it
BAKE_THREADS = _bake_threads()
#: a scene with more distinct edge angles than this gets one (beta, a, b) edge table instead of a slice
#: per angle: cheaper to bake beyond some 40 slices (fandisk's 4,394 slices took 8 min, with their
#: validation most of it) and inside the same budget (3.2e-7 against 1.2e-7 at the default resolutions)
MAX_EDGE_SLICES = 64
#: ghost nodes beyond each end of every 2D/3D table axis (B-spline stencil plus prefilter margin)
GHOST = 2
#: default resolutions: grid intervals across each table's domain
DEFAULT_RESOLUTION = {"plane": 256, "edge": (48, 64), "octant": 48, "slice": 64, "vertex": 32}
#: upper bound on the nodes of one table when growing resolutions for ``tol``
MAX_TABLE_NODES = 2_000_000
#: random off-grid validation points per table
DEFAULT_VALIDATION = 4000
#: |C_v| below this counts as zero when measuring residual supports (exact blocks are ~1e-13)
ZERO_RESIDUAL = 1e-10
#: shells used to measure residual supports: radii step (units of h), largest radius, directions
SUPPORT_STEP = 0.025
SUPPORT_MAX = 3.0
SUPPORT_DIRECTIONS = 160
#: random points refining the outer edge of the support, then the outward climb (starts, candidates
#: per start and step, steps), the margin added and the rounding of R
SUPPORT_REFINE = 4000
SUPPORT_CLIMB_STARTS = 4
SUPPORT_CLIMB_BATCH = 64
SUPPORT_CLIMB_STEPS = 32
SUPPORT_MARGIN = 0.01
SUPPORT_ROUND = 0.01
#: residuals below this everywhere get no table even without ``tol`` (numerically zero)
LEAVE_OUT_FLOOR = 1e-12
#: scene bakes: a non-orthogonal shared vertex closer than this (units of h) to another shared vertex
#: gets no table. Over much of its reach (at least 1 h) a particle has the other vertex in reach too,
#: which sends it to the exact path (docs/method.md §7, step 4), so the table would seldom be read; the
#: rest take the exact path for want of it. Finely tessellated (curved) regions would otherwise bake a
#: table per vertex: a tank with a 32-segment sphere in it at h = 0.12, 248 shapes at about 20 s each.
CROWDED_VERTEX = 1.0
#: scene bakes: at most this many vertex shape tables, given to the shapes with the most vertices; the
#: other shapes' particles take the exact path. Each shape costs a residual-support search and a 3D
#: table (1 to 3 s on 2 cores); a CAD part with a rotated cylinder cut has a shape per rim vertex,
#: and unbounded such bakes ran for minutes (a box less a rotated 32-gon cylinder: over 6 min).
MAX_VERTEX_SHAPES = 32

#: scene bakes: the error the grouping of betas and vertex shapes may add to a lookup, as a share of
#: the tables' error budget (``tol``, or DEFAULT_ERROR_BUDGET: the max error of the default tables,
#: 3e-7 to 1.1e-6 for the shipped float32 ones)
GROUPING_SHARE = 0.5
DEFAULT_ERROR_BUDGET = 1e-6

Progress = Callable[[str, int, int], None]


def plane_slope_bound(kernel: str) -> float:
    """K = max |dS1/du| (units of h): moving a plane by delta h changes any table value by at most K delta.

    Rotating a plane by an angle dbeta about a line within the support moves its points by at most
    dbeta h, so |dS2/dbeta| <= K as well, and a cone whose planes each turn by at most dphi changes
    |cone| by at most K dphi times (sum of its sector angles) / (2 pi) (the sectors cover that share
    of the planes' discs)."""
    u = np.linspace(-1.0, 1.0, 4001)
    return float(np.max(np.abs(dS1(u, kernel, 1.0))))


def grouping_tolerances(kernel: str, tol: float | None, sector_sum: float = 2 * math.pi) -> dict:
    """The beta and vertex-shape grouping tolerances of a scene bake, from the tables' error budget.

    ``budget = GROUPING_SHARE * (tol or DEFAULT_ERROR_BUDGET)`` is what grouping may add to a value.
    An edge looked up in a slice baked at a beta off by at most ``beta_tol`` errs by at most
    ``K beta_tol`` (:func:`plane_slope_bound`), so ``beta_tol = budget / K``. Vertex cones share a
    table when their rays and normals (in their own frame) agree within ``shape_tol`` per component,
    i.e. each plane turns by at most ``sqrt(3) shape_tol``, so ``shape_tol = budget / (sqrt(3) K
    sector_sum / 2 pi)`` with ``sector_sum`` the largest sum of sector angles of the scene's vertices.
    """
    budget = GROUPING_SHARE * (tol if tol is not None else DEFAULT_ERROR_BUDGET)
    k = plane_slope_bound(kernel)
    return {"budget": budget, "slope_bound": k, "beta_tol": budget / k,
            "shape_tol": budget / (math.sqrt(3.0) * k * max(sector_sum, 1e-12) / (2 * math.pi))}


def group_betas(beta: np.ndarray, beta_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(slice of each edge, slice betas): sorted betas are cut into runs no wider than 2 beta_tol and
    each slice sits at the middle of its run, so every edge is within beta_tol of its slice."""
    order = np.argsort(beta, kind="stable")
    sorted_b = beta[order]
    group = np.zeros(len(beta), dtype=np.int64)
    lo, g = sorted_b[0], 0
    mids = []
    for i, b in enumerate(sorted_b):
        if b - lo > 2 * beta_tol:
            mids.append(0.5 * (lo + sorted_b[i - 1]))
            lo, g = b, g + 1
        group[i] = g
    mids.append(0.5 * (lo + sorted_b[-1]))
    out = np.empty(len(beta), dtype=np.int64)
    out[order] = group
    return out, np.asarray(mids)


# ---------------------------------------------------------------------------------------------
# exact node values (units of h)
# ---------------------------------------------------------------------------------------------

def exact_plane(kernel: str, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S1(u), dS1/du) exactly, u in units of h."""
    return S1(u, kernel, 1.0), dS1(u, kernel, 1.0)


def exact_edge(kernel: str, beta: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """S2 at opening angle beta and cross-section position (a, b) (units of h), beta in (-pi, 2 pi).

    The wedge is the angular range |theta| < beta/2 about the inward bisector,
    so its integral continues smoothly past the ends: odd through beta = 0,
    and for beta > pi it is the complement of the wedge 2 pi - beta about the
    outward bisector, ``1 - S2(2 pi - beta, -a, -b)``. Ghost nodes use this.
    """
    beta, a, b = np.broadcast_arrays(np.asarray(beta, float), np.asarray(a, float), np.asarray(b, float))
    out = np.empty(beta.shape)
    low = beta < 0.0
    high = beta > np.pi
    mid = ~(low | high)
    if mid.any():
        d1, d2 = wedge_distances(beta[mid], a[mid], b[mid])
        out[mid] = S2(beta[mid], d1, d2, kernel, 1.0)
    if low.any():
        d1, d2 = wedge_distances(-beta[low], a[low], b[low])
        out[low] = -S2(-beta[low], d1, d2, kernel, 1.0)
    if high.any():
        bb = 2.0 * np.pi - beta[high]
        d1, d2 = wedge_distances(bb, -a[high], -b[high])
        out[high] = 1.0 - S2(bb, d1, d2, kernel, 1.0)
    return out


#: the octant {y : y_k < 0}: rays and fluid normals in the cyclic order of docs/architecture.md
OCTANT_RAYS = -np.eye(3)
OCTANT_NORMALS = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def exact_octant(kernel: str, p: np.ndarray) -> np.ndarray:
    """O(a, b, c) = |{y : y < 0 componentwise}| seen from p (N,3), units of h."""
    return cone_solid(np.asarray(p, float).reshape(-1, 3), np.zeros(3), OCTANT_RAYS, OCTANT_NORMALS, kernel, 1.0)


def complement_cone(rays: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same cone surface with solid and fluid swapped (normals flipped, cyclic order reversed)."""
    n = len(rays)
    new_rays = rays[::-1].copy()
    new_normals = np.array([-normals[(n - 2 - j) % n] for j in range(n)])
    return new_rays, new_normals


#: the orthogonal trihedral cones the generic octant table covers (their supports are measured at bake)
_L_RAYS = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_L_NORMALS = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
ORTHOGONAL_CONES = {
    "convex corner": (OCTANT_RAYS, OCTANT_NORMALS),
    "concave corner": complement_cone(OCTANT_RAYS, OCTANT_NORMALS),
    "L saddle": (_L_RAYS, _L_NORMALS),
    "L saddle complement": complement_cone(_L_RAYS, _L_NORMALS),
}


def cone_edges(rays: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(convex (n,), beta (n,)) of a cone's edges; edge k (ray k) lies between facets k-1 and k."""
    prev = np.roll(normals, 1, axis=0)
    beta = np.pi - np.arccos(np.clip(np.einsum("ij,ij->i", prev, normals), -1.0, 1.0))
    # facet k-1 leaves ray k towards r_k x n_{k-1}; it is behind plane k (solid side) at a convex edge
    into_prev = np.cross(rays, prev)
    convex = np.einsum("ij,ij->i", into_prev, normals) < 0.0
    return convex, beta


# ---------------------------------------------------------------------------------------------
# grids
# ---------------------------------------------------------------------------------------------

def _axis(lo: float, hi: float, intervals: int, ghost: int) -> tuple[float, float, int]:
    """(first node, step, node count) of a uniform axis over [lo, hi] with ghost nodes each side."""
    step = (hi - lo) / intervals
    return lo - ghost * step, step, intervals + 1 + 2 * ghost


def _nodes(lo: np.ndarray, step: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    axes = [lo[m] + step[m] * np.arange(shape[m]) for m in range(len(shape))]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(shape))


def _evaluate_chunked(fn, pts: np.ndarray, label: str | None = None, progress: Progress | None = None,
                      chunk: int = 8192) -> np.ndarray:
    """fn over the rows of pts in chunks (bounded memory, progress reports), on BAKE_THREADS threads.

    The chunks are independent and each is computed as it would be in one thread, so the result
    does not depend on the thread count; they are put together, and reported, in order."""
    starts = range(0, len(pts), chunk)
    if len(starts) == 0:
        return np.empty(0)
    work = lambda start: fn(pts[start:start + chunk])  # noqa: E731
    # serial inside a pool thread: a nested call waiting on the same pool could wait for ever
    serial = BAKE_THREADS == 1 or len(starts) == 1 or threading.current_thread().name.startswith(_POOL_NAME)
    parts = map(work, starts) if serial else _bake_pool().map(work, starts)
    out = []
    for start, part in zip(starts, parts):
        out.append(part)
        if progress is not None:
            progress(label, min(start + chunk, len(pts)), len(pts))
    return np.concatenate(out)


_POOL: list[ThreadPoolExecutor] = []
_POOL_LOCK = threading.Lock()
_POOL_NAME = "sphprep-bake"


def _bake_pool() -> ThreadPoolExecutor:
    with _POOL_LOCK:
        if not _POOL:
            _POOL.append(ThreadPoolExecutor(BAKE_THREADS, thread_name_prefix=_POOL_NAME))
        return _POOL[0]


def _rounded(values: np.ndarray, storage: str) -> np.ndarray:
    """What a table holds after storage: validation must see the stored precision."""
    return np.asarray(values, dtype=storage).astype(np.float64)


def _errors(approx: np.ndarray, exact: np.ndarray) -> tuple[float, float]:
    err = np.abs(approx - exact)
    return float(err.max()), float(np.sqrt(np.mean(err * err)))


# ---------------------------------------------------------------------------------------------
# sampling
# ---------------------------------------------------------------------------------------------

def _unit_disk(rng, n):
    r = np.sqrt(rng.uniform(0.0, 1.0, n))
    t = rng.uniform(0.0, 2 * np.pi, n)
    return r * np.cos(t), r * np.sin(t)


def _unit_ball(rng, n):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v * np.cbrt(rng.uniform(0.0, 1.0, n))[:, None]


def _edge_betas(rng, n):
    """Half uniform in (0, pi), a quarter each log-uniform towards 0 and towards pi (1e-4 to 0.3 rad)."""
    k = n // 4
    near = 10.0 ** rng.uniform(-4.0, np.log10(0.3), 2 * k)
    beta = np.concatenate([rng.uniform(0.0, np.pi, n - 2 * k), near[:k], np.pi - near[k:]])
    return np.clip(beta, 1e-12, np.pi - 1e-12)


def fibonacci_directions(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (Fibonacci sphere)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


# ---------------------------------------------------------------------------------------------
# the tables, one builder each
# ---------------------------------------------------------------------------------------------

@dataclass
class _Context:
    kernel: str
    storage: str
    n_validation: int
    rng: np.random.Generator
    progress: Progress | None


def _error_attrs(n_val: int, mx: float, rms: float, gmx: float) -> dict:
    return {"n_validation": int(n_val), "max_error": mx, "rms_error": rms, "max_grad_error": gmx}


def _coefficients(values: np.ndarray, storage: str) -> np.ndarray:
    """The cubic B-spline coefficients interpolating node values, rounded to the storage dtype
    (what the file stores and what validation evaluates)."""
    return _rounded(bspline_prefilter(values, tuple(range(values.ndim))), storage)


def bake_plane(ctx: _Context, intervals: int) -> TableEntry:
    """S1 over u in [-1, 1] with exact slopes (monotone-limited), validated off-grid."""
    step = 2.0 / intervals
    u = -1.0 + step * np.arange(intervals + 1)
    values, slopes = exact_plane(ctx.kernel, u)
    slopes = _monotone_slopes(values, slopes, step)
    # the plane table is always stored as float64 (see tables._entry_dtype)
    n_val = ctx.n_validation
    us = ctx.rng.uniform(-1.0, 1.0, n_val)
    ev, eg = exact_plane(ctx.kernel, us)
    lookup = PlaneLookup(values, slopes, -1.0, step)
    v, g = lookup(us)
    attrs = _error_attrs(n_val, *_errors(v, ev), float(np.max(np.abs(g - eg))))
    attrs["resolution"] = [intervals]
    fine = np.linspace(-1.0, 1.0, min(20 * intervals, 200_000) + 1)
    attrs["monotone"] = bool(np.all(np.diff(lookup(fine)[0]) <= 0))
    return TableEntry("plane", "plane", values, ("u",), np.array([-1.0]), np.array([step]), np.array([-1.0]),
                      np.array([1.0]), attrs, {"slope": slopes})


def _monotone_slopes(values: np.ndarray, slopes: np.ndarray, step: float) -> np.ndarray:
    """Fritsch-Carlson: shrink node slopes where a Hermite piece could overshoot (S1 is decreasing)."""
    m = np.minimum(slopes, 0.0).copy()
    secant = np.diff(values) / step
    flat = np.flatnonzero(secant >= 0.0)  # flat piece: zero slopes keep it flat
    m[flat] = 0.0
    m[flat + 1] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (m[:-1] ** 2 + m[1:] ** 2) / secant**2
    # rare (where exact slopes would overshoot, near u = -1 where S1 is flat to rounding); in order, with the
    # current slopes, since shrinking a slope for one piece must not be undone by the next
    for k in np.flatnonzero(np.isfinite(r) & (r > 9.0)):
        alpha, beta = m[k] / secant[k], m[k + 1] / secant[k]
        rk = alpha * alpha + beta * beta
        if rk > 9.0:
            tau = 3.0 / np.sqrt(rk)
            m[k] = tau * alpha * secant[k]
            m[k + 1] = tau * beta * secant[k]
    return m


def _edge_grid(beta_intervals: int | None, ab_intervals: int):
    """Grid (lo, step, shape) of an edge table: [beta,] a in [-1, 1], |b| in [0, 1], ghosts included."""
    b_int = max(2, ab_intervals // 2)
    axes = [_axis(-1.0, 1.0, ab_intervals, GHOST), _axis(0.0, 1.0, b_int, GHOST)]
    if beta_intervals is not None:
        axes.insert(0, _axis(0.0, np.pi, beta_intervals, GHOST))
    lo = np.array([a[0] for a in axes])
    step = np.array([a[1] for a in axes])
    shape = tuple(a[2] for a in axes)
    return lo, step, shape


def _edge_validation(ctx: _Context, n_val: int, beta: float | None):
    rng = ctx.rng
    betas = _edge_betas(rng, n_val) if beta is None else np.full(n_val, beta)
    a, b = _unit_disk(rng, n_val)
    d1, d2 = wedge_distances(betas, a, b)
    ev, eg1, eg2 = S2_and_grad(betas, d1, d2, ctx.kernel, 1.0)
    return betas, d1, d2, ev, eg1, eg2


def _edge_errors(lookup, betas, d1, d2, ev, eg1, eg2) -> tuple[float, float, float]:
    """Value errors, and gradient errors as world-frame vectors |dg1 n1 + dg2 n2| (no 1/sin amplification)."""
    c, s = np.sin(0.5 * betas), np.cos(0.5 * betas)
    v, g1, g2 = lookup(betas, d1, d2)
    e1, e2 = g1 - eg1, g2 - eg2
    gerr = np.hypot((e1 + e2) * c, (e1 - e2) * s)
    return (*_errors(v, ev), float(gerr.max()))


def bake_generic_edge(ctx: _Context, plane: TableEntry, res: tuple[int, int]) -> TableEntry:
    """S2 over (beta, a, |b|): beta in [0, pi], (a, |b|) in [-1, 1] x [0, 1], validated in the unit disk."""
    nb, nab = res
    lo, step, shape = _edge_grid(nb, nab)
    pts = _nodes(lo, step, shape)
    values = _evaluate_chunked(lambda p: exact_edge(ctx.kernel, p[:, 0], p[:, 1], p[:, 2]), pts, "edge table",
                               ctx.progress).reshape(shape)
    coeffs = _coefficients(values, ctx.storage)
    betas, d1, d2, ev, eg1, eg2 = _edge_validation(ctx, ctx.n_validation, None)
    pl = PlaneLookup(plane.values, plane.extra["slope"], -1.0, plane.grid_step[0])
    el = EdgeLookup(GridStack(coeffs[None], lo, step), pl)
    attrs = _error_attrs(len(betas), *_edge_errors(el, betas, d1, d2, ev, eg1, eg2))
    attrs["resolution"] = [nb, nab, max(2, nab // 2)]
    attrs["ghost"] = GHOST
    return TableEntry("edge", "edge", coeffs, ("beta", "a", "b"), lo, step, np.array([0.0, -1.0, 0.0]),
                      np.array([np.pi, 1.0, 1.0]), attrs)


def bake_edge_slices(ctx: _Context, plane: TableEntry, betas: np.ndarray, nab: int,
                     counts: np.ndarray) -> list[TableEntry]:
    """One exact (a, |b|) slice per distinct beta, each validated in the unit disk at its beta."""
    lo, step, shape = _edge_grid(None, nab)
    pts = _nodes(lo, step, shape)
    pl = PlaneLookup(plane.values, plane.extra["slope"], -1.0, plane.grid_step[0])
    entries = []
    for k, beta in enumerate(betas):
        values = _evaluate_chunked(lambda p, beta=beta: exact_edge(ctx.kernel, beta, p[:, 0], p[:, 1]), pts,
                                   f"edge slice {k + 1}/{len(betas)}", ctx.progress).reshape(shape)
        coeffs = _coefficients(values, ctx.storage)
        vb, vd1, vd2, ev, eg1, eg2 = _edge_validation(ctx, ctx.n_validation, float(beta))
        el = EdgeLookup(GridStack(coeffs[None], lo[None], step[None]), pl, np.array([beta]))
        errs = _edge_errors(lambda b, x, y, el=el: el(None, x, y, np.zeros(len(x), dtype=np.intp)),
                            vb, vd1, vd2, ev, eg1, eg2)
        attrs = _error_attrs(len(vb), *errs)
        attrs.update(beta=float(beta), beta_deg=float(np.degrees(beta)), resolution=[nab, max(2, nab // 2)],
                     ghost=GHOST, edges=int(counts[k]))
        entries.append(TableEntry(f"edges/slice_{k:03d}", "edge", coeffs, ("a", "b"), lo, step,
                                  np.array([-1.0, 0.0]), np.array([1.0, 1.0]), attrs))
    return entries


def _cube_grid(radius: float, intervals: int):
    ax = _axis(-radius, radius, intervals, GHOST)
    return np.full(3, ax[0]), np.full(3, ax[1]), (ax[2],) * 3


def _cone_table(ctx: _Context, rays, normals, radius: float, intervals: int, label: str, sample_ball: bool):
    """|cone| on the cube [-radius, radius]^3 and its validation (ball of that radius, or the cube)."""
    lo, step, shape = _cube_grid(radius, intervals)
    pts = _nodes(lo, step, shape)
    fn = lambda p: cone_solid(p, np.zeros(3), rays, normals, ctx.kernel, 1.0)
    coeffs = _coefficients(_evaluate_chunked(fn, pts, label, ctx.progress).reshape(shape), ctx.storage)
    n_val = ctx.n_validation
    if sample_ball:
        xs = _unit_ball(ctx.rng, n_val) * radius
    else:
        xs = ctx.rng.uniform(-radius, radius, (n_val, 3))
    ev = _evaluate_chunked(fn, xs, chunk=1024)
    eg = _evaluate_chunked(lambda p: cone_solid_grad(p, np.zeros(3), rays, normals, ctx.kernel, 1.0), xs, chunk=1024)
    v, g = GridStack(coeffs[None], lo, step)(xs)
    attrs = _error_attrs(n_val, *_errors(np.clip(v, 0.0, 1.0), ev), float(np.max(np.linalg.norm(g - eg, axis=1))))
    attrs.update(resolution=[intervals] * 3, ghost=GHOST)
    return coeffs, lo, step, attrs


def bake_octant(ctx: _Context, intervals: int, support_corner: float, support_saddle: float) -> TableEntry:
    """O(a, b, c) over [-1, 1]^3 (clamping is exact), validated on the whole cube.

    Carries the measured residual supports: ``support_corner`` for box corners
    (1 or 7 solid octants), ``support_saddle`` for L/step saddles (3 or 5).
    """
    values, lo, step, attrs = _cone_table(ctx, OCTANT_RAYS, OCTANT_NORMALS, 1.0, intervals, "octant table", False)
    attrs["support_corner"] = float(support_corner)
    attrs["support_saddle"] = float(support_saddle)
    return TableEntry("octant", "vertex", values, ("a", "b", "c"), lo, step, -np.ones(3), np.ones(3), attrs)


# ---------------------------------------------------------------------------------------------
# residual supports
# ---------------------------------------------------------------------------------------------

def residual_samples(kernel: str, rays: np.ndarray, normals: np.ndarray, convex: np.ndarray, betas: np.ndarray,
                     points: np.ndarray, progress: Progress | None = None,
                     label: str = "residual support") -> np.ndarray:
    """C_v = |cone| - cone_core at points (units of h, apex at 0) with exact blocks.

    0 where no feature of the cone is active (there the evaluator adds no term).
    """
    betas = np.asarray(betas, float)

    # only values matter here: zero slopes skip the exact gradients (most of the cost)
    def plane(d):
        return S1(d, kernel, 1.0), np.zeros(np.shape(d))

    def wedge(k, d1, d2):
        zero = np.zeros(np.shape(d1))
        return S2(betas[np.asarray(k, dtype=np.intp)], d1, d2, kernel, 1.0), zero, zero

    def residual(p):
        core, _, active = cone_core_active(p, np.zeros(3), rays, normals, convex, 1.0, plane, wedge)
        # C_v is the residual only where some cone feature is active (elsewhere the evaluator adds nothing)
        return np.where(active, cone_solid(p, np.zeros(3), rays, normals, kernel, 1.0) - core, 0.0)

    return _evaluate_chunked(residual, np.asarray(points, dtype=np.float64).reshape(-1, 3), label, progress,
                             chunk=2048)


def measure_residual(kernel: str, rays: np.ndarray, normals: np.ndarray, convex: np.ndarray, betas: np.ndarray,
                     progress: Progress | None = None,
                     label: str = "residual support") -> tuple[float, float, float]:
    """(support radius R, max |C_v|, largest radius where C_v was found non-zero) of a cone's residual.

    Measured with exact blocks, units of h.

    Shells of radius SUPPORT_STEP .. SUPPORT_MAX with SUPPORT_DIRECTIONS
    directions each locate the outermost shell where |C_v| > ZERO_RESIDUAL;
    random points between that shell and two steps beyond it refine the edge.
    R is the largest radius found non-zero plus SUPPORT_MARGIN, rounded up to
    SUPPORT_ROUND (0 when C_v is zero everywhere).
    """
    radii = SUPPORT_STEP * np.arange(1, int(round(SUPPORT_MAX / SUPPORT_STEP)) + 1)
    # a fixed random rotation keeps sample directions off the cone's own symmetry planes
    q, _ = np.linalg.qr(np.random.default_rng(12345).normal(size=(3, 3)))
    dirs = fibonacci_directions(SUPPORT_DIRECTIONS) @ q.T
    pts = (radii[:, None, None] * dirs[None, :, :]).reshape(-1, 3)
    res = residual_samples(kernel, rays, normals, convex, betas, pts, progress, label)
    peak = np.abs(res.reshape(len(radii), -1)).max(axis=1)
    above = np.flatnonzero(peak > ZERO_RESIDUAL)
    if above.size == 0:
        return 0.0, float(peak.max()), 0.0
    last = above[-1]
    if last >= len(radii) - 2:  # reaches the sampled range: capped there (the bake says so)
        return float(SUPPORT_MAX), float(peak.max()), float(radii[-1])
    rng = np.random.default_rng(54321)
    r_lo = radii[last]
    r = rng.uniform(r_lo, r_lo + 2 * SUPPORT_STEP, SUPPORT_REFINE)
    v = rng.normal(size=(SUPPORT_REFINE, 3))
    fine = v / np.linalg.norm(v, axis=1, keepdims=True) * r[:, None]
    res_fine = residual_samples(kernel, rays, normals, convex, betas, fine, progress, label + " (refine)")
    nonzero = np.vstack([pts[np.abs(res) > ZERO_RESIDUAL], fine[np.abs(res_fine) > ZERO_RESIDUAL]])
    # the outer edge of the support can be a thin sliver (L saddle: a lens ending at sqrt(2) h) that random
    # points rarely reach; climb outwards from the outermost hits, keeping only moves where C_v != 0
    order = np.argsort(-np.linalg.norm(nonzero, axis=1))
    best = nonzero[order[:SUPPORT_CLIMB_STARTS]]
    scale = 0.5 * SUPPORT_STEP
    for _ in range(SUPPORT_CLIMB_STEPS):
        cand = (best[:, None, :] + scale * rng.normal(size=(len(best), SUPPORT_CLIMB_BATCH, 3))).reshape(-1, 3)
        hit = np.abs(residual_samples(kernel, rays, normals, convex, betas, cand)) > ZERO_RESIDUAL
        rc = np.where(hit, np.linalg.norm(cand, axis=1), -1.0).reshape(len(best), -1)
        j = np.argmax(rc, axis=1)
        better = rc[np.arange(len(best)), j] > np.linalg.norm(best, axis=1)
        best[better] = cand.reshape(len(best), -1, 3)[np.flatnonzero(better), j[better]]
        scale *= 0.85
    r_max = float(np.linalg.norm(best, axis=1).max())
    # the residual jumps at the edge of its support, so a sliver beyond r_max could be missed: add a margin
    support = math.ceil((r_max + SUPPORT_MARGIN) / SUPPORT_ROUND - 1e-9) * SUPPORT_ROUND
    return float(support), float(max(peak.max(), np.abs(res_fine).max())), r_max


# ---------------------------------------------------------------------------------------------
# scene vertex shapes
# ---------------------------------------------------------------------------------------------

def _frames(rays: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Right-handed frames (n, 3, 3), rows (r_j, n_j x r_j, n_j), one per choice of first facet j."""
    e2 = np.cross(normals, rays)
    return np.stack([rays, e2, normals], axis=1)


def _descriptor(frame: np.ndarray, rays: np.ndarray, normals: np.ndarray, shift: int) -> np.ndarray:
    r = np.roll(rays, -shift, axis=0) @ frame.T
    nn = np.roll(normals, -shift, axis=0) @ frame.T
    return np.concatenate([r, nn], axis=1)


def group_vertex_shapes(cones: list, tol: float = 1e-6):
    """Group vertex cones congruent under rotation (reflections are not congruences).

    Returns (shape_of (S,), rotation (S,3,3) world -> shape-local, representatives
    [(rays_local, normals_local, first member)]). Two cones match when, for some
    cyclic shift, their rays and normals seen in the frame of their first facet
    agree within ``tol``.
    """
    shape_of = np.full(len(cones), -1, dtype=np.int64)
    rotation = np.tile(np.eye(3), (len(cones), 1, 1))
    reps: list = []
    buckets: dict = {}
    for s, (_, rays, normals) in enumerate(cones):
        n = len(rays)
        frames = _frames(rays, normals)
        # shift-invariant bucket key: sorted rounded sector-angle cosines and normal-pair cosines
        cos_sector = np.einsum("ij,ij->i", rays, np.roll(rays, -1, axis=0))
        cos_normals = np.einsum("ij,ij->i", normals, np.roll(normals, -1, axis=0))
        key = (n, tuple(np.round(np.sort(cos_sector), 3)), tuple(np.round(np.sort(cos_normals), 3)))
        found = False
        for rep_id in buckets.get(key, []):
            ref = reps[rep_id][2]
            for j in range(n):
                desc = _descriptor(frames[j], rays, normals, j)
                if np.max(np.abs(desc - ref)) <= tol:
                    shape_of[s], rotation[s] = rep_id, frames[j]
                    found = True
                    break
            if found:
                break
        if not found:
            rep_id = len(reps)
            desc = _descriptor(frames[0], rays, normals, 0)
            reps.append((rays @ frames[0].T, normals @ frames[0].T, desc, s))
            buckets.setdefault(key, []).append(rep_id)
            shape_of[s], rotation[s] = rep_id, frames[0]
    return shape_of, rotation, [(r, nn, first) for r, nn, _, first in reps]


def shape_offset(cones: list, shape_of: np.ndarray, rotation: np.ndarray, reps: list) -> float:
    """Largest component difference between a vertex's cone (in its shape-local frame, best cyclic
    shift) and its shape's representative: what the shape grouping approximated."""
    worst = 0.0
    for s, (_, rays, normals) in enumerate(cones):
        k = int(shape_of[s])
        ref_r, ref_n, _ = reps[k]
        r, nn = rays @ rotation[s].T, normals @ rotation[s].T
        best = min(max(np.max(np.abs(np.roll(r, -j, axis=0) - ref_r)), np.max(np.abs(np.roll(nn, -j, axis=0) - ref_n)))
                   for j in range(len(r))) if len(r) == len(ref_r) else math.inf
        worst = max(worst, float(best))
    return worst


# ---------------------------------------------------------------------------------------------
# resolution control
# ---------------------------------------------------------------------------------------------

def _grow(res, err: float, tol: float, order: int):
    """Next resolution: predicted from err ~ step^(order+1), with 15 % margin, at least x1.25."""
    factor = min(4.0, max(1.25, 1.15 * (err / tol) ** (1.0 / (order + 1))))
    if isinstance(res, tuple):
        return tuple(int(math.ceil(r * factor)) for r in res)
    return int(math.ceil(res * factor))


def _nodes_of(kind: str, res) -> int:
    if kind == "plane":
        return res + 1
    if kind == "edge":
        nb, nab = res
        return (nb + 1 + 2 * GHOST) * (nab + 1 + 2 * GHOST) * (max(2, nab // 2) + 1 + 2 * GHOST)
    if kind == "slice":
        return (res + 1 + 2 * GHOST) * (max(2, res // 2) + 1 + 2 * GHOST)
    return (res + 1 + 2 * GHOST) ** 3


def _to_tol(kind: str, res, build, ctx: _Context, tol: float | None, notes: list):
    """Build at ``res``; with ``tol``, grow until the max error meets it or the size cap is hit."""
    order = 3  # cubic B-splines (the plane's cubic Hermite converges alike)
    while True:
        out = build(res)
        worst = max(e.max_error for e in (out if isinstance(out, list) else [out])) if out else 0.0
        if tol is None or worst <= tol:
            if tol is not None:
                for e in (out if isinstance(out, list) else [out]):
                    e.attrs["tol_met"] = True
            return out, res
        nxt = _grow(res, worst, tol, order)
        if _nodes_of(kind, nxt) > MAX_TABLE_NODES:
            for e in (out if isinstance(out, list) else [out]):
                e.attrs["tol_met"] = bool(e.max_error <= tol)
            notes.append(f"{kind} table: tol {tol:g} not met within {MAX_TABLE_NODES} nodes; reached max error "
                         f"{worst:.3g} at resolution {res}")
            return out, res
        res = nxt


# ---------------------------------------------------------------------------------------------
# the public entry point
# ---------------------------------------------------------------------------------------------

def parse_resolution(spec) -> dict:
    """Resolution overrides: an int (all spatial tables), a dict, or 'key=N[xM],...' strings."""
    if spec is None:
        return {}
    if isinstance(spec, dict):
        out = dict(spec)
    elif isinstance(spec, (int, np.integer)):
        n = int(spec)
        out = {"edge": (n, n), "octant": n, "slice": n, "vertex": n}
    else:
        items = [spec] if isinstance(spec, str) else list(spec)
        out = {}
        for item in items:
            for part in str(item).split(","):
                part = part.strip()
                if not part:
                    continue
                if "=" not in part:
                    try:
                        out.update(parse_resolution(int(part)))
                    except ValueError:
                        raise SphprepError(f"bad resolution {part!r}; use N or key=N with key in "
                                           f"{', '.join(DEFAULT_RESOLUTION)} (edge=NBETAxNAB)") from None
                    continue
                key, val = part.split("=", 1)
                key = key.strip()
                try:
                    nums = tuple(int(v) for v in val.lower().split("x"))
                except ValueError:
                    raise SphprepError(f"bad resolution {part!r}: values must be integers") from None
                out[key] = nums if len(nums) > 1 else nums[0]
    for key, val in list(out.items()):
        if key not in DEFAULT_RESOLUTION:
            raise SphprepError(f"unknown table {key!r} in resolution; valid: {', '.join(DEFAULT_RESOLUTION)}")
        if key == "edge":
            val = tuple(val) if isinstance(val, (tuple, list)) else (int(val), int(val))
            if len(val) != 2:
                raise SphprepError("edge resolution is NBETAxNAB (beta intervals x a,b intervals)")
            out[key] = tuple(int(v) for v in val)
            vals = out[key]
        else:
            if isinstance(val, (tuple, list)):
                raise SphprepError(f"{key} resolution takes one integer")
            out[key] = int(val)
            vals = (out[key],)
        if min(vals) < 4 or max(vals) > 4096:
            raise SphprepError(f"{key} resolution {val} is out of range (4 to 4096 intervals)")
    return out


def _load_scene_arg(scene) -> tuple[Any, str]:
    if isinstance(scene, (str, os.PathLike)):
        path = Path(scene)
        return load_scene(path), sha256_file(path)
    return scene, ""


def bake_tables(h: float, kernel: str = "poly6", scene=None, tol: float | None = None,
                resolution=None, storage: str = "float64",
                validation: int = DEFAULT_VALIDATION, seed: int = 0, beta_tol: float | None = None,
                shape_tol: float | None = None, progress: Progress | None = None,
                crowded_vertex: float = CROWDED_VERTEX, max_vertex_shapes: int = MAX_VERTEX_SHAPES) -> Tables:
    """Bake generic tables (``scene=None``) or the tables one scene needs, validated against exact blocks.

    ``h`` is recorded (tables are in units of h). ``scene`` is a Scene or a scene
    file path. ``tol`` grows resolutions until every table's max error meets it
    (or says it cannot) and leaves out vertex shapes whose residual stays below
    it. ``resolution`` overrides grid intervals (see :func:`parse_resolution`).
    ``storage`` is the on-disk dtype of the 2D/3D tables' B-spline coefficients
    ("float64" or "float32"); validation evaluates the stored (rounded) coefficients. ``validation`` random off-grid points per table, drawn with
    ``seed``. Scene bakes: edges whose betas differ by at most ``beta_tol``
    (radians, chained) share a slice, vertices whose cones agree within
    ``shape_tol`` share a table; a non-orthogonal vertex closer than
    ``crowded_vertex`` h to another shared vertex gets no table (0: every shape
    gets one; see :data:`CROWDED_VERTEX`); at most ``max_vertex_shapes`` shapes get a
    table, those with the most vertices (see :data:`MAX_VERTEX_SHAPES`). ``progress(label, done, total)`` is called
    while baking. Refusals are SphprepError.
    """
    t0 = time.perf_counter()
    h = check_h(h)
    kernel = get_kernel(kernel).name
    if storage not in ("float64", "float32"):
        raise SphprepError(f"storage must be float64 or float32, not {storage!r}")
    if tol is not None:
        tol = float(tol)
        if not (math.isfinite(tol) and tol > 0):
            raise SphprepError(f"tol must be a positive number, got {tol}")
    if int(validation) < 100:
        raise SphprepError("validation needs at least 100 sample points")
    # beta_tol and shape_tol may be None (derived from tol); crowded_vertex may not
    given = [(name, val) for name, val in (("beta_tol", beta_tol), ("shape_tol", shape_tol)) if val is not None]
    for name, val in given + [("crowded_vertex", crowded_vertex)]:
        if not (isinstance(val, (int, float, np.floating)) and math.isfinite(val) and val >= 0):
            raise SphprepError(f"{name} must be a finite number >= 0, got {val!r}")
    if isinstance(max_vertex_shapes, bool) or not isinstance(max_vertex_shapes, (int, np.integer)) or \
            max_vertex_shapes < 0:
        raise SphprepError(f"max_vertex_shapes must be a whole number >= 0, got {max_vertex_shapes!r}")
    res = dict(DEFAULT_RESOLUTION)
    res.update(parse_resolution(resolution))
    ctx = _Context(kernel, storage, int(validation), np.random.default_rng(seed), progress)
    notes: list = []
    scene_obj, scene_sha = _load_scene_arg(scene) if scene is not None else (None, "")
    if scene_obj is not None and getattr(scene_obj, "h", None) is not None and \
            not math.isclose(float(scene_obj.h), h, rel_tol=1e-9):
        raise SphprepError(f"the scene was prepared for h = {float(scene_obj.h):g}, not h = {h:g}; "
                           "bake for the scene's h")

    plane, res["plane"] = _to_tol("plane", res["plane"], lambda r: bake_plane(ctx, r), ctx, tol, notes)
    tables = Tables(kernel=kernel, h=h, storage_dtype=storage, tol=tol)
    tables.entries["plane"] = plane
    if scene_obj is None:
        _bake_generic(ctx, tables, plane, res, tol, notes)
    else:
        _bake_scene(ctx, tables, plane, res, tol, notes, scene_obj, scene_sha, beta_tol, shape_tol,
                    float(crowded_vertex), int(max_vertex_shapes))
    tables.left_out = notes
    tables.info.update(seconds=time.perf_counter() - t0, resolution={k: v for k, v in res.items()},
                       validation=int(validation), seed=int(seed), baked_with=__version__)
    return tables


_ORTHOGONAL_SUPPORTS: dict = {}


def orthogonal_supports(kernel: str, progress: Progress | None = None) -> tuple[dict, dict]:
    """Measured residual supports and extents of the ORTHOGONAL_CONES.

    Cached per kernel: they depend on nothing else.
    """
    if kernel not in _ORTHOGONAL_SUPPORTS:
        supports, extents = {}, {}
        for name, (rays, normals) in ORTHOGONAL_CONES.items():
            convex, betas = cone_edges(rays, normals)
            supports[name], _, extents[name] = measure_residual(kernel, rays, normals, convex, betas,
                                                                progress=progress, label=f"support: {name}")
        _ORTHOGONAL_SUPPORTS[kernel] = (supports, extents)
    supports, extents = _ORTHOGONAL_SUPPORTS[kernel]
    return dict(supports), dict(extents)


def _bake_octant_table(ctx, tables, res, tol, notes):
    """The octant table (every orthogonal trihedral vertex, docs/method.md §3) into ``tables``."""
    supports, extents = orthogonal_supports(ctx.kernel, ctx.progress)
    # corners (1 or 7 solid octants) and saddles (3 or 5) get their own measured support
    corner = max(supports["convex corner"], supports["concave corner"])
    saddle = max(supports["L saddle"], supports["L saddle complement"])
    octant, res["octant"] = _to_tol("octant", res["octant"], lambda r: bake_octant(ctx, r, corner, saddle), ctx,
                                    tol, notes)
    octant.attrs["residual_extent"] = {k: round(v, 4) for k, v in extents.items()}
    tables.entries["octant"] = octant


def _bake_edge_table(ctx, tables, plane, res, tol, notes):
    """The (beta, a, b) edge table, grown to ``tol`` (generic tables; scene tables with many betas)."""
    tables.entries["edge"], res["edge"] = _to_tol("edge", tuple(res["edge"]), lambda r: bake_generic_edge(ctx, plane, r),
                                                  ctx, tol, notes)


def _bake_generic(ctx, tables, plane, res, tol, notes):
    tables.scope = "generic"
    _bake_edge_table(ctx, tables, plane, res, tol, notes)
    _bake_octant_table(ctx, tables, res, tol, notes)
    notes.append("vertex residuals for non-orthogonal vertices: generic tables carry only orthogonal trihedral "
                 "vertices (box corners, L/step saddles); bake with --scene for the others")


def _crowded_vertices(position: np.ndarray, radius: float) -> np.ndarray:
    """Per shared vertex: another shared vertex lies closer than ``radius``."""
    if len(position) < 2:
        return np.zeros(len(position), dtype=bool)
    dist, _ = cKDTree(position).query(position, k=2)
    return dist[:, 1] < radius


def _bake_scene(ctx, tables, plane, res, tol, notes, scene, scene_sha, beta_tol, shape_tol, crowded_vertex,
                max_vertex_shapes):
    tables.scope = "scene"
    tables.scene_fingerprint = str(getattr(scene, "fingerprint", ""))
    tables.scene_sha256 = scene_sha
    tables.scene_source_name = str(getattr(scene, "source_name", ""))
    edge_beta = np.asarray(scene.edge_beta, dtype=np.float64)
    n_edges = len(edge_beta)
    edge_slice = np.full(n_edges, -1, dtype=np.int64)
    slice_betas = np.zeros(0)
    offsets = np.asarray(scene.vertex_offsets)
    angles = np.asarray(scene.vertex_sector_angle, dtype=np.float64)
    sector_sum = float(np.max(np.add.reduceat(angles, offsets[:-1]))) if len(offsets) > 1 and len(angles) else 2 * math.pi
    derived = grouping_tolerances(ctx.kernel, tol, sector_sum)
    beta_tol = derived["beta_tol"] if beta_tol is None else float(beta_tol)
    shape_tol = derived["shape_tol"] if shape_tol is None else float(shape_tol)
    beta_dev = 0.0
    if n_edges == 0:
        notes.append("edge tables: the scene has no shared edges")
    else:
        edge_slice, slice_betas = group_betas(edge_beta, beta_tol)
        if len(slice_betas) > MAX_EDGE_SLICES:
            # a curved or CAD surface: one (beta, a, b) table at each edge's own beta (edge_slice -1)
            _bake_edge_table(ctx, tables, plane, res, tol, notes)
            notes.append(f"edge slices: not baked, the scene has {len(slice_betas)} distinct edge angles (more "
                         f"than {MAX_EDGE_SLICES}); one (beta, a, b) edge table serves every edge instead")
            edge_slice, slice_betas = np.full(n_edges, -1, dtype=np.int64), np.zeros(0)
        else:
            counts = np.bincount(edge_slice, minlength=len(slice_betas))
            beta_dev = float(np.max(np.abs(edge_beta - slice_betas[edge_slice])))
            slices, res["slice"] = _to_tol("slice", res["slice"],
                                           lambda r: bake_edge_slices(ctx, plane, slice_betas, r, counts), ctx, tol,
                                           notes)
            for e in slices:
                tables.entries[e.name] = e
            notes.append(f"generic edge table: not needed, {len(slice_betas)} exact slice(s) at the scene's beta "
                         f"value(s) instead")
    cones = vertex_cones(scene)
    n_vertices = len(cones)
    vertex_shape = np.full(n_vertices, -1, dtype=np.int64)
    vertex_support = np.zeros(n_vertices)
    rotation = np.tile(np.eye(3), (n_vertices, 1, 1))
    shape_info = []
    n_crowded = 0
    over_cap = 0
    shape_dev = 0.0
    if n_vertices == 0:
        notes.append("vertex tables: the scene has no shared vertices")
    else:
        shape_of, rotation, reps = group_vertex_shapes(cones, shape_tol)
        shape_dev = shape_offset(cones, shape_of, rotation, reps)
        offsets = np.asarray(scene.vertex_offsets)
        vedges = np.asarray(scene.vertex_edges)
        convex_all = np.asarray(scene.edge_convex, dtype=bool)
        floor = tol if tol is not None else LEAVE_OUT_FLOOR
        crowded = _crowded_vertices(np.asarray(scene.vertex_position, dtype=np.float64).reshape(-1, 3),
                                    crowded_vertex * tables.h)
        kept = []
        candidates = []
        left = 0
        orthogonal = 0
        for k, (rays, normals, first) in enumerate(reps):
            of_shape = shape_of == k
            members = int(of_shape.sum())
            solid = orthogonal_octants(rays, normals)
            if solid is not None and int(solid.sum()) in OCTANT_SOLID_KIND:
                # a box corner or saddle: the octant table serves it, finer than a shape table at the
                # same bake time (5e-7 against 3e-6 to 1.2e-5 at the default resolutions)
                orthogonal += members
                continue
            if crowded[of_shape].all():
                n_crowded += members
                left += members
                continue
            problem = cone_problem(rays, normals)
            if problem is not None:
                left += members
                notes.append(f"vertex shape {k} ({members} vertices): no table, {problem}; its particles take "
                             "the exact path")
                continue
            candidates.append((k, rays, normals, first, members))
        # the cap goes to the shapes that serve the most vertices (stable: ties keep scene order)
        candidates.sort(key=lambda c: -c[4])
        if len(candidates) > max_vertex_shapes:
            over = candidates[max_vertex_shapes:]
            over_cap = sum(c[4] for c in over)
            left += over_cap
            notes.append(f"vertex shape tables for {len(over)} shapes ({over_cap} vertices): not baked, the scene "
                         f"has {len(candidates)} shapes that need one (more than {max_vertex_shapes}, "
                         "--max-vertex-shapes); their particles take the exact path")
            candidates = candidates[:max_vertex_shapes]
        # measured in scene order again (by shape id)
        for n, (k, rays, normals, first, members) in enumerate(sorted(candidates, key=lambda c: c[0])):
            e = vedges[offsets[first]:offsets[first + 1]]
            convex, betas = convex_all[e], edge_beta[e]
            radius, biggest, _ = measure_residual(ctx.kernel, rays, normals, convex, betas, progress=ctx.progress,
                                               label=f"support: vertex shape {n + 1}/{len(candidates)}")
            if radius >= SUPPORT_MAX:
                notes.append(f"vertex shape {k} ({members} vertices): residual still non-zero at {SUPPORT_MAX:g} h; "
                             f"its support is capped there and C_v beyond it is missed")
            if biggest < floor:
                left += members
                notes.append(f"vertex shape {k} ({members} vertices, valence {len(rays)}): max |C_v| "
                             f"{biggest:.2e} stays below {'tol ' if tol is not None else ''}{floor:g}; no table")
                continue
            kept.append((k, rays, normals, radius, biggest, members))
        new_id = {k: i for i, (k, *_rest) in enumerate(kept)}
        for s in range(n_vertices):
            vertex_shape[s] = new_id.get(int(shape_of[s]), -1)
        for i, (k, rays, normals, radius, biggest, members) in enumerate(kept):
            vertex_support[vertex_shape == i] = radius

        def build(r):
            out = []
            for i, (k, rays, normals, radius, biggest, members) in enumerate(kept):
                values, lo, step, attrs = _cone_table(ctx, rays, normals, radius, r,
                                                      f"vertex shape {i + 1}/{len(kept)}", True)
                attrs.update(radius=radius, support=radius, max_residual=biggest, vertices=members,
                             valence=len(rays), rays_local=rays, normals_local=normals)
                out.append(TableEntry(f"vertices/shape_{i:03d}", "vertex", values, ("x", "y", "z"), lo, step,
                                      np.full(3, -radius), np.full(3, radius), attrs))
            return out

        if kept:
            shapes, res["vertex"] = _to_tol("vertex", res["vertex"], build, ctx, tol, notes)
            for e in shapes:
                tables.entries[e.name] = e
        if n_crowded:
            notes.append(f"vertex shape tables for {n_crowded} vertices closer than {crowded_vertex:g} h to another "
                         "shared vertex: not baked, their particles take the exact path (most have two vertices in "
                         "reach, which sends them there anyway)")
        if orthogonal:
            _bake_octant_table(ctx, tables, res, tol, notes)
            notes.append(f"vertex shape tables for {orthogonal} orthogonal vertices (box corners, L/step saddles): "
                         "not needed, the octant table serves them")
        shape_info = [len(reps), left, orthogonal]
    tables.scene_map = {"edge_slice": edge_slice, "vertex_shape": vertex_shape, "vertex_rotation": rotation,
                        "vertex_support": vertex_support}
    tables.info["scene"] = {
        "edge_betas_deg": [float(np.degrees(b)) for b in slice_betas],
        "vertex_shapes": int(shape_info[0]) if shape_info else 0,
        "vertex_shapes_tabulated": int(sum(k.startswith("vertices/") for k in tables.entries)),
        "vertices_left_out": int(shape_info[1]) if shape_info else 0,
        "crowded_vertex": crowded_vertex, "vertices_crowded": int(n_crowded),
        "max_vertex_shapes": max_vertex_shapes, "vertices_over_shape_cap": int(over_cap),
        "vertices_octant": int(shape_info[2]) if shape_info else 0,
        "beta_tol": beta_tol, "shape_tol": shape_tol,
        "grouping_budget": derived["budget"], "slope_bound": derived["slope_bound"],
        "max_beta_offset": beta_dev,
        "grouping_error_bound": derived["slope_bound"] * max(
            beta_dev, shape_dev * math.sqrt(3.0) * sector_sum / (2 * math.pi)),
    }
