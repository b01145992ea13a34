"""The boundary methods ``sphprep bench`` compares, behind one small interface (:class:`Method`).

Every method answers the same question, gamma(x) = the fluid fraction of the kernel support
of a particle at x (docs/method.md §1), for the same particles:

- ``sphprep-scene`` / ``sphprep-generic``: the sphprep runtime (Algorithm 1 over scene-baked or
  generic tables, the exact path where the tables cannot serve a particle) (:class:`SphprepTables`);
- ``exact-reference``: the exact per-triangle reference (:class:`ExactReference`), the truth;
- ``planes-only``: the sum of per-plane S1 terms with no edge or vertex terms, the wall-weight
  approach of Harada et al. 2007 (:class:`PlanesOnly`);
- ``boundary-particles``: dummy particles on a lattice filling the solid to depth h, volume
  spacing^3 each, gamma' = sum_b V_b W(x - x_b) (Adami et al. 2012) (:class:`BoundaryParticles`);
- ``akinci``: one layer of surface samples with V_b = 1 / sum_k W(x_b - x_k) (Akinci et al. 2012)
  (:class:`Akinci`);
- ``grid-map``: gamma precomputed with the exact reference on a block-sparse grid over the
  boundary band, trilinear or tricubic (Catmull-Rom) lookup (Koschier & Bender 2017 density maps,
  SPlisHSPlasH volume maps) (:class:`GridMap`);
- ``splishsplash-density`` / ``splishsplash-volume``: SPlisHSPlasH's own density maps (Koschier &
  Bender 2017) and volume maps (Bender et al. 2019) through the library, the ``sphprep[peers]``
  extra (:class:`SplishSplash`).

Also owned here: :class:`SurfaceQuery`, the unsigned distance to the surface (within h) and the
solid indicator (the nearest surface point's angle-weighted pseudo-normal, Baerentzen & Aanaes
2005), used to build the particle-based peers and grids and by the bench to sample particles.

``memory_bytes`` counts the per-object data a method precomputes and holds at run time (tables,
grid values, boundary particles and their volumes), not the mesh or a neighbour-search index,
which every method needs in some form.
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.spatial import cKDTree

from sphprep.bake import bake_tables
from sphprep.errors import SphprepError
from sphprep.exact.integrals import S1, dS1
from sphprep.exact.kernels import get as get_kernel
from sphprep.exact.reference import Reference
from sphprep.facade import boundary_for, default_tables
from sphprep.geometry import triangle_distance
from sphprep.tools.triangle_index import TriangleIndex
from sphprep.scene_file import is_container

#: The method ids of the bench, in report order.
METHOD_IDS = ("sphprep-scene", "sphprep-generic", "exact-reference", "planes-only",
              "boundary-particles", "akinci", "grid-map", "splishsplash-density", "splishsplash-volume")

#: Query chunks are sized so that about this many (point, item) pairs are formed at once.
PAIR_BUDGET = 2_000_000


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _points(points) -> np.ndarray:
    x = np.asarray(points)
    if x.ndim != 2 or x.shape[1] != 3:
        raise SphprepError(f"points must be an (N, 3) array, got shape {x.shape}")
    x = x.astype(np.float64, copy=False)
    if not np.all(np.isfinite(x)):
        raise SphprepError("points contain NaN or infinite coordinates; remove them before evaluating")
    return x


def _fraction_label(h: float, spacing: float) -> str:
    ratio = h / spacing
    return f"h/{ratio:g}" if abs(ratio - round(ratio)) < 1e-9 else f"{spacing / h:.3g}h"


# ------------------------------------------------------------------------------------------
# geometry: distance to the surface and the solid indicator
# ------------------------------------------------------------------------------------------
class SurfaceQuery:
    """Distance to a closed oriented mesh (within ``h``) and its solid indicator, for many points.

    ``vertices``/``faces``: normals into the fluid (out of the solid), so the side test needs no
    flag for containers. Distances: every (point, triangle) pair whose triangle's bounding sphere
    reaches within h of the point (a k-d tree over the points), then the exact point-triangle
    distance (:func:`sphprep.geometry.triangle_distance`). Side: the exact nearest surface point
    and its angle-weighted pseudo-normal, from the runtime's compiled BVH
    (:class:`sphprep.tools.triangle_index.TriangleIndex`), for every point near or far.
    """

    def __init__(self, vertices, faces, h: float):
        V = np.asarray(vertices, float)
        F = np.asarray(faces, np.int64)
        self.h = float(h)
        self.tri = tri = V[F]
        self.faces = F
        self.centre = tri.mean(axis=1)
        self.radius = np.linalg.norm(tri - self.centre[:, None, :], axis=2).max(axis=1)
        self.index = TriangleIndex(V, F)
        self._pairs_per_point = self._candidates_per_point()

    def _candidates_per_point(self) -> float:
        """Mean number of candidate triangles at up to 200 triangle centres (points on the surface,
        the most crowded): sizes the query chunks."""
        if len(self.tri) == 0:
            return 1.0
        sample = self.centre[:: max(1, len(self.tri) // 200)]
        near = cKDTree(self.centre).query_ball_point(sample, self.h + float(self.radius.max()))
        counts = [np.count_nonzero(np.linalg.norm(self.centre[j] - c, axis=1) < self.h + self.radius[j])
                  for c, j in zip(sample, near)]
        return max(1.0, float(np.mean(counts)))

    def _chunks(self, n):
        step = int(max(1024, PAIR_BUDGET // self._pairs_per_point))
        return [slice(s, min(s + step, n)) for s in range(0, n, step)]

    def near_pairs(self, points):
        """(row, triangle, distance) for every point-triangle pair closer than h."""
        x = _points(points)
        rows, tris, dists = [], [], []
        for sl in self._chunks(len(x)):
            xs = x[sl]
            if len(xs) == 0 or len(self.tri) == 0:
                continue
            hits = cKDTree(xs).query_ball_point(self.centre, self.radius + self.h)
            counts = np.fromiter((len(hh) for hh in hits), np.int64, len(hits))
            if counts.sum() == 0:
                continue
            row = np.concatenate([np.asarray(hh, np.int64) for hh in hits if hh])
            t = np.repeat(np.arange(len(self.tri)), counts)
            tri = self.tri[t]
            dist = triangle_distance(xs[row], tri[:, 0], tri[:, 1], tri[:, 2])
            keep = dist < self.h
            rows.append(row[keep] + sl.start)
            tris.append(t[keep])
            dists.append(dist[keep])
        if not rows:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        return np.concatenate(rows), np.concatenate(tris), np.concatenate(dists)

    def solid(self, points) -> np.ndarray:
        """The solid indicator (bool; points exactly on the surface count as fluid)."""
        x = _points(points)
        return self.index.solid(x) if len(x) else np.zeros(0, bool)

    def query(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(distance, solid): distance to the surface (inf where it is h or more) and the solid
        indicator (bool; points exactly on the surface count as fluid)."""
        x = _points(points)
        dist = np.full(len(x), np.inf)
        row, _, d = self.near_pairs(x)
        np.minimum.at(dist, row, d)
        return dist, self.solid(x)


def surface_query(scene, h: float) -> SurfaceQuery:
    """A :class:`SurfaceQuery` for a prepared Scene (container when its signed volume is negative)."""
    return SurfaceQuery(scene.vertices, scene.faces, h)


# ------------------------------------------------------------------------------------------
# the interface
# ------------------------------------------------------------------------------------------
class Method:
    """One boundary method at one setting.

    ``method``: the bench id (one of ``METHOD_IDS``); ``setting``: a short label of its parameters.
    ``setup(scene, h, kernel)`` does every one-off step (timed separately by the bench);
    ``gamma(points)`` returns the fluid fraction (N,) float64; ``memory_bytes()`` the bytes of the
    per-object arrays it holds; ``info`` a dict of extra facts (particle counts, table sizes).
    ``setup_seconds``, when a method sets it, is the set-up time to report (a build shared between
    settings counts for each of them); otherwise the bench times ``setup`` itself.
    """

    method = ""
    setup_seconds: float | None = None

    def __init__(self, setting: str = ""):
        self.setting = setting
        self.info: dict = {}

    def setup(self, scene, h: float, kernel: str) -> None:
        raise NotImplementedError

    def gamma(self, points) -> np.ndarray:
        raise NotImplementedError

    def memory_bytes(self) -> int:
        return 0

    @property
    def label(self) -> str:
        return f"{self.method} {self.setting}".strip()


class ExactReference(Method):
    """The exact per-triangle reference (``sphprep.exact.reference.Reference``): the semi-analytic peer."""

    method = "exact-reference"

    def setup(self, scene, h, kernel):
        self.ref = Reference(scene.vertices, scene.faces, h, kernel)

    def gamma(self, points):
        return self.ref.gamma(_points(points))


class SphprepTables(Method):
    """The sphprep evaluator (``Boundary``) over scene-baked (``scope="scene"``) or generic tables.

    Generic tables with neither ``tol`` nor ``resolution`` are the shipped ones
    (``default_tables``); otherwise they are baked with ``bake_tables(h, kernel, scene=...,
    tol=tol, resolution=resolution)``.  ``shared``: a dict through which settings reuse one bake
    (each reports its time in ``setup_seconds``).
    """

    def __init__(self, scope: str = "scene", tol: float | None = None,
                 resolution=None, setting: str | None = None, shared: dict | None = None):
        if scope not in ("scene", "generic"):
            raise SphprepError(f"table scope must be 'scene' or 'generic', not {scope!r}")
        self.method = f"sphprep-{scope}"
        self.scope, self.tol, self.resolution = scope, tol, resolution
        self.shared = {} if shared is None else shared
        if setting is None:
            shipped = scope == "generic" and tol is None and resolution is None
            setting = "shipped" if shipped else " ".join(
                x for x in (f"tol={tol:g}" if tol else "", f"res={resolution}" if resolution else "") if x) or "default"
            setting += " cubic"
        super().__init__(setting)

    def setup(self, scene, h, kernel):
        key = ("tables", self.scope, id(scene), float(h), kernel, self.tol, str(self.resolution))
        t0 = time.perf_counter()
        if key not in self.shared:
            if self.scope == "generic" and self.tol is None and self.resolution is None:
                tables = default_tables(kernel, h=h)
            else:
                tables = bake_tables(h, kernel=kernel, scene=scene if self.scope == "scene" else None,
                                     tol=self.tol, resolution=self.resolution)
            self.shared[key] = (tables, time.perf_counter() - t0)
        tables, build_seconds = self.shared[key]
        t1 = time.perf_counter()
        self.tables = tables
        self.boundary = boundary_for(scene, self.tables)
        self.setup_seconds = build_seconds + (time.perf_counter() - t1)
        self.info = {"tables": len(self.tables.entries), "left_out": len(getattr(self.tables, "left_out", []) or [])}

    def gamma(self, points):
        return self.boundary.gamma(_points(points))

    def memory_bytes(self):
        return int(self.tables.total_bytes)


class PlanesOnly(Method):
    """gamma' = sum of S1(d_p) over the active facets (facet polygon closer than h), clipped to [0, 1];
    no edge or vertex terms (Harada et al. 2007 wall weights, plane lookup tables). A point that no
    facet reaches takes the solid indicator."""

    method = "planes-only"

    def setup(self, scene, h, kernel):
        self.h, self.kernel = float(h), kernel
        self.query = surface_query(scene, h)
        self.face_facet = np.asarray(scene.face_facet, np.int64)
        self.facet_normal = np.asarray(scene.facet_normal, float)
        self.facet_offset = np.asarray(scene.facet_offset, float)

    def gamma_and_gradient(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(gamma (N,), d gamma / d x (N, 3)); the gradient is 0 where the sum is clipped."""
        x = _points(points)
        n, P = len(x), len(self.facet_normal)
        row, tri, _ = self.query.near_pairs(x)
        pair = np.unique(row * P + self.face_facet[tri])  # one term per (particle, active facet)
        r, f = pair // P, pair % P
        d = _dot(x[r], self.facet_normal[f]) - self.facet_offset[f]
        solid = np.bincount(r, S1(d, self.kernel, self.h), minlength=n)
        slope = dS1(d, self.kernel, self.h)[:, None] * self.facet_normal[f]
        grad = -np.stack([np.bincount(r, slope[:, k], minlength=n) for k in range(3)], axis=1)
        none = np.bincount(r, minlength=n) == 0
        if none.any():  # no active facet: the ball touches no surface
            solid[none] = self.query.solid(x[none])
        clipped = (solid < 0.0) | (solid > 1.0)
        grad[clipped] = 0.0
        return 1.0 - np.clip(solid, 0.0, 1.0), grad

    def gamma(self, points):
        return self.gamma_and_gradient(points)[0]


def _kernel_sum(queries, sources, weights, kernel, h):
    """sum_b weights_b W(|q - x_b|) for every query point q, over cKDTree pairs within h (chunked).

    Zero distances are included (scipy's ndarray output keeps them), so a source at q counts W(0)."""
    kern = get_kernel(kernel)
    tree = cKDTree(sources)
    out = np.zeros(len(queries))
    step = int(max(256, PAIR_BUDGET // _expected_neighbours(tree, h)))
    for s in range(0, len(queries), step):
        q = queries[s:s + step]
        pairs = cKDTree(q).sparse_distance_matrix(tree, h, output_type="ndarray")
        out[s:s + len(q)] = np.bincount(pairs["i"], kern.W(pairs["v"], h) * weights[pairs["j"]], minlength=len(q))
    return out


def _expected_neighbours(tree, h):
    """Mean number of sources within h of a source (from up to 200 of them): sizes the query chunks."""
    sample = tree.data[:: max(1, tree.n // 200)]
    return max(1.0, float(np.mean(tree.query_ball_point(sample, h, return_length=True))))


class BoundaryParticles(Method):
    """Dummy particles on a lattice at ``spacing`` filling the solid to depth h, V_b = spacing^3,
    gamma' = sum_b V_b W(x - x_b) (Adami et al. 2012; DualSPHysics boundary layers).

    The lattice is aligned with the mesh's bounding box (nodes at spacing/2 inside its faces),
    the usual placement for walls aligned with the axes.  ``spacing_h``: spacing in units of h.
    """

    method = "boundary-particles"

    def __init__(self, spacing_h: float):
        self.spacing_h = float(spacing_h)
        super().__init__(_fraction_label(1.0, self.spacing_h))

    def setup(self, scene, h, kernel):
        self.h, self.kernel = float(h), kernel
        s = self.spacing_h * self.h
        V = np.asarray(scene.vertices, float)
        origin = V.min(axis=0) + 0.5 * s
        kmin = np.floor((V.min(axis=0) - self.h - origin) / s).astype(np.int64)
        kmax = np.ceil((V.max(axis=0) + self.h - origin) / s).astype(np.int64)
        query = surface_query(scene, h)
        axes = [origin[a] + s * np.arange(kmin[a], kmax[a] + 1) for a in range(3)]
        kept = []
        # slab by slab in z, so the candidate lattice never has to exist all at once
        gx, gy = np.meshgrid(axes[0], axes[1], indexing="ij")
        gx, gy = gx.ravel(), gy.ravel()
        for z0 in range(0, len(axes[2]), 8):
            zs = axes[2][z0:z0 + 8]
            pts = np.column_stack([np.tile(gx, len(zs)), np.tile(gy, len(zs)), np.repeat(zs, len(gx))])
            dist, solid = query.query(pts)
            kept.append(pts[solid & (dist < self.h)])
        self.particles = np.concatenate(kept)
        self.volumes = np.full(len(self.particles), s**3)
        if len(self.particles) == 0:
            raise SphprepError(f"no lattice point at spacing {s:g} lies in the solid within h; use a finer spacing")
        self.info = {"particles": int(len(self.particles))}

    def gamma(self, points):
        x = _points(points)
        return 1.0 - _kernel_sum(x, self.particles, self.volumes, self.kernel, self.h)

    def memory_bytes(self):
        return int(self.particles.nbytes + self.volumes.nbytes)


class Akinci(Method):
    """One layer of surface samples at about ``spacing``, V_b = 1 / sum_k W(x_b - x_k) over the
    boundary samples, gamma' = sum_b V_b W(x - x_b) (Akinci et al. 2012).

    Sampling: sharp shared edges (fluid angle more than 30 degrees from flat) and their end
    vertices get samples at spacing <= ``spacing``; the faces get dense random area-weighted
    samples, thinned to the one nearest each cell centre of a grid of cell ``spacing`` and kept
    ``spacing/2`` away from the edge samples.  The volumes calibrate the layer to give a full
    kernel sum one spacing from a flat wall, not the kernel integral itself: its gamma error is
    the error of that calibration, reported as it is.
    """

    method = "akinci"
    SHARP_DEG = 30.0
    FACE_DENSITY = 12.0  # random face samples per spacing^2 before thinning

    def __init__(self, spacing_h: float, seed: int = 0):
        self.spacing_h = float(spacing_h)
        self.seed = seed
        super().__init__(_fraction_label(1.0, self.spacing_h))

    def setup(self, scene, h, kernel):
        self.h, self.kernel = float(h), kernel
        s = self.spacing_h * self.h
        rng = np.random.default_rng(self.seed)
        V = np.asarray(scene.vertices, float)
        F = np.asarray(scene.faces, np.int64)
        # feature samples: sharp shared edges, both end points included
        sharp = np.abs(np.asarray(scene.edge_theta_deg, float) - 180.0) > self.SHARP_DEG
        seg = np.asarray(scene.edge_points, float).reshape(-1, 2, 3)[sharp]
        feat = []
        if len(seg):
            length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
            nseg = np.maximum(np.ceil(length / s).astype(np.int64), 1)
            owner = np.repeat(np.arange(len(seg)), nseg + 1)
            first = np.cumsum(nseg + 1) - (nseg + 1)
            t = (np.arange(int((nseg + 1).sum())) - first[owner]) / nseg[owner]
            feat = seg[owner, 0] + t[:, None] * (seg[owner, 1] - seg[owner, 0])
            # end points shared by several edges: keep one
            feat = np.unique(np.round(feat / (1e-9 * s)) * (1e-9 * s), axis=0)
        feat = np.asarray(feat, float).reshape(-1, 3)
        # face samples: dense, area-weighted, then thinned to one per grid cell
        tri = V[F]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        m = int(np.ceil(self.FACE_DENSITY * area.sum() / s**2))
        face = rng.choice(len(F), size=m, p=area / area.sum())
        u, v = rng.random(m), rng.random(m)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        pts = tri[face, 0] + u[:, None] * (tri[face, 1] - tri[face, 0]) + v[:, None] * (tri[face, 2] - tri[face, 0])
        if len(feat):
            dnear, _ = cKDTree(feat).query(pts, k=1, distance_upper_bound=0.5 * s)
            pts = pts[~np.isfinite(dnear)]
        origin = V.min(axis=0)
        cell = np.floor((pts - origin) / s).astype(np.int64)
        centre_dist = np.linalg.norm(pts - (origin + (cell + 0.5) * s), axis=1)
        key = np.ravel_multi_index(tuple((cell - cell.min(axis=0)).T), tuple(cell.max(axis=0) - cell.min(axis=0) + 1))
        order = np.lexsort((centre_dist, key))
        first = order[np.r_[True, key[order][1:] != key[order][:-1]]]
        self.particles = np.vstack([feat, pts[first]])
        # sum_k W(x_b - x_k) over all boundary samples, k = b (W(0)) included
        own = _kernel_sum(self.particles, self.particles, np.ones(len(self.particles)), kernel, self.h)
        self.volumes = 1.0 / own
        self.info = {"particles": int(len(self.particles)), "edge_samples": int(len(feat))}

    def gamma(self, points):
        x = _points(points)
        return 1.0 - _kernel_sum(x, self.particles, self.volumes, self.kernel, self.h)

    def memory_bytes(self):
        return int(self.particles.nbytes + self.volumes.nbytes)


# ---- grid map ----------------------------------------------------------------------------
def _catmull_rom(t):
    """Catmull-Rom weights (n,4) for nodes -1, 0, 1, 2 at fractional position t in [0, 1)."""
    t2, t3 = t * t, t * t * t
    return 0.5 * np.stack([-t3 + 2 * t2 - t, 3 * t3 - 5 * t2 + 2, -3 * t3 + 4 * t2 + t, t3 - t2], axis=1)


class GridMap(Method):
    """gamma precomputed with the exact reference on a grid of ``spacing`` over the boundary band,
    read by trilinear (``order=1``) or tricubic Catmull-Rom (``order=3``) interpolation.

    Storage is block-sparse: the grid is split into blocks of ``BLOCK``^3 nodes; a block whose
    nodes are all h or more from the surface on one side holds no values (gamma there is exactly
    1 in the fluid and 0 in the solid); the others store every node.  Nodes h or more from the
    surface take that exact value; the rest come from the reference.  Memory = stored values +
    the block table.
    """

    method = "grid-map"
    BLOCK = 8

    def __init__(self, spacing_h: float, order: int = 1, shared: dict | None = None):
        self.shared = {} if shared is None else shared
        if order not in (1, 3):
            raise SphprepError(f"grid-map interpolation order must be 1 (trilinear) or 3 (tricubic), not {order}")
        self.spacing_h, self.order = float(spacing_h), int(order)
        super().__init__(f"{_fraction_label(1.0, self.spacing_h)} {'trilinear' if order == 1 else 'tricubic'}")

    def setup(self, scene, h, kernel):
        key = ("grid", id(scene), float(h), kernel, self.spacing_h)
        t0 = time.perf_counter()
        if key not in self.shared:
            self._build(scene, h, kernel)
            self.shared[key] = ({k: getattr(self, k) for k in self._STATE}, time.perf_counter() - t0)
        state, self.setup_seconds = self.shared[key]
        for k, v in state.items():
            setattr(self, k, v)

    _STATE = ("h", "s", "lo", "shape", "nb", "table", "values", "outside", "info")

    def _build(self, scene, h, kernel):
        self.h = float(h)
        s = self.spacing_h * self.h
        B = self.BLOCK
        V = np.asarray(scene.vertices, float)
        margin = self.h + 2.0 * s  # the cubic stencil reaches two nodes beyond the band
        self.lo = V.min(axis=0) - margin
        n_nodes = np.ceil((V.max(axis=0) + margin - self.lo) / s).astype(np.int64) + 1
        nb = -(-n_nodes // B)
        self.shape = nb * B
        self.s = s
        query = surface_query(scene, h)
        self.outside = 0.0 if is_container(scene.signed_volume) else 1.0  # gamma beyond the grid
        ref = Reference(scene.vertices, scene.faces, h, kernel)
        # classify every node block by block (blocks in x-major order of the block table)
        table = np.empty(int(np.prod(nb)), np.int32)
        local = np.stack(np.meshgrid(np.arange(B), np.arange(B), np.arange(B), indexing="ij"), axis=-1).reshape(-1, 3)
        blocks_ijk = np.stack(np.unravel_index(np.arange(len(table)), tuple(nb)), axis=1)
        stored, values = [], []
        step = max(1, 200_000 // B**3)
        for start in range(0, len(table), step):
            ids = np.arange(start, min(start + step, len(table)))
            nodes = (blocks_ijk[ids][:, None, :] * B + local[None]).reshape(-1, 3)
            pts = self.lo + nodes * s
            dist, solid = query.query(pts)
            dist, solid = dist.reshape(len(ids), -1), solid.reshape(len(ids), -1)
            near = np.isfinite(dist)
            constant = ~near.any(axis=1) & (solid.all(axis=1) | ~solid.any(axis=1))
            table[ids[constant]] = np.where(solid[constant, 0], -2, -1)  # -1: all fluid, -2: all solid
            keep = ids[~constant]
            if len(keep):
                val = np.where(solid[~constant], 0.0, 1.0)
                nm = near[~constant]
                if nm.any():
                    val[nm] = ref.gamma(pts.reshape(len(ids), -1, 3)[~constant][nm])
                table[keep] = len(stored) + np.arange(len(keep))
                stored.extend(keep.tolist())
                values.append(val)
        self.nb = nb
        self.table = table
        self.values = (np.concatenate(values) if values else np.zeros((0, B**3))).reshape(-1)
        self.info = {"stored_blocks": int(len(stored)), "blocks": int(len(table)),
                     "reference_nodes": int(np.count_nonzero((self.values > 0) & (self.values < 1)))}

    def _node_values(self, ijk):
        B = self.BLOCK
        blk = np.ravel_multi_index(tuple((ijk // B).T), tuple(self.nb))
        code = self.table[blk]
        loc = ijk % B
        flat = np.maximum(code, 0).astype(np.int64) * B**3 + (loc[:, 0] * B + loc[:, 1]) * B + loc[:, 2]
        return np.where(code >= 0, self.values[np.minimum(flat, max(len(self.values) - 1, 0))] if len(self.values) else 0.0,
                        np.where(code == -1, 1.0, 0.0))

    def gamma(self, points):
        x = _points(points)
        u = (x - self.lo) / self.s
        base = np.floor(u).astype(np.int64)
        t = u - base
        lo_i, hi_i = (1, 2) if self.order == 3 else (0, 1)
        inside = np.all((base - lo_i >= 0) & (base + hi_i <= self.shape - 1), axis=1)
        out = np.full(len(x), self.outside)
        if not inside.any():
            return out
        b, tt = base[inside], t[inside]
        if self.order == 1:
            offs = (0, 1)
            w = [np.stack([1 - tt[:, a], tt[:, a]], axis=1) for a in range(3)]
        else:
            offs = (-1, 0, 1, 2)
            w = [_catmull_rom(tt[:, a]) for a in range(3)]
        acc = np.zeros(len(b))
        for i, oi in enumerate(offs):
            for j, oj in enumerate(offs):
                wij = w[0][:, i] * w[1][:, j]
                for k, ok in enumerate(offs):
                    acc += wij * w[2][:, k] * self._node_values(b + np.array([oi, oj, ok]))
        out[inside] = acc
        return out

    def memory_bytes(self):
        return int(self.values.nbytes + self.table.nbytes)


# ---- SPlisHSPlasH's maps, through the library ---------------------------------------------
#: where the system's libGLdispatch usually is (the wheel's own copy segfaults at import here)
GL_DISPATCH = ("/usr/lib/x86_64-linux-gnu/libGLdispatch.so.0", "/usr/lib64/libGLdispatch.so.0",
               "/usr/lib/libGLdispatch.so.0")
PEERS_HINT = "pip install 'sphprep[peers]'"


class SplishSplash(Method):
    """SPlisHSPlasH's boundary maps through the real library (``pysplishsplash``, the optional
    ``sphprep[peers]`` extra): Koschier & Bender 2017 density maps (``kind="density"``) or Bender et al.
    2019 volume maps (``kind="volume"``), on a cubic Lagrange grid (Discregrid) of ``resolution``^3
    cells over the mesh's bounding box grown by 8 h (None: the library's default).

    Each call runs :mod:`sphprep.tools.splishsplash_worker` in a child process with the system
    libGLdispatch preloaded; ``setup`` builds the map (its time is the set-up time, the map file's
    size the memory) and every ``gamma`` call loads it from the worker's cache and reads the boundary
    term of the simulator for each point (see the worker), gamma = 1 - that term, unclipped (as the
    simulator adds it to the density). The map holds a smoothed indicator of the signed distance
    phi, not the solid: 0.8 times the integral over the support of (1 - 5 phi / h) W where phi < h / 5
    (density maps; more than 1 inside the solid), and the simulator reads it only for 0.1 r < phi < h
    (density maps) or 0 < phi < h (volume maps), r = h/4 the particle radius (as in SPlisHSPlasH). Wall time of ``gamma`` includes the child process and the map load;
    ``info["library_query_us"]`` is one library map lookup per point, timed inside the worker.
    """

    def __init__(self, kind: str = "density", resolution: int | None = None):
        if kind not in ("density", "volume"):
            raise SphprepError(f"SPlisHSPlasH map kind must be 'density' or 'volume', not {kind!r}")
        self.method = f"splishsplash-{kind}"
        self.kind, self.resolution = kind, resolution
        super().__init__(f"{resolution}^3" if resolution else "default res")

    def _run(self, points=None) -> dict:
        req = {"method": 1 if self.kind == "density" else 2, "resolution": self.resolution, "h": self.h,
               "kernel": self.kernel, "mesh": os.path.join(self.folder.name, "mesh.obj"), "points": None}
        if points is not None:
            req["points"] = os.path.join(self.folder.name, "points.npy")
            np.save(req["points"], points)
        with open(os.path.join(self.folder.name, "request.json"), "w") as fh:
            json.dump(req, fh)
        env = dict(os.environ)
        gl = next((p for p in GL_DISPATCH if os.path.exists(p)), None)
        if gl:
            env["LD_PRELOAD"] = " ".join(x for x in (env.get("LD_PRELOAD"), gl) if x)
        out = subprocess.run([sys.executable, "-m", "sphprep.tools.splishsplash_worker", self.folder.name],
                             capture_output=True, text=True, env=env)
        if out.returncode != 0:
            tail = " | ".join((out.stderr or out.stdout).strip().splitlines()[-3:])
            raise SphprepError(f"the SPlisHSPlasH worker failed (exit {out.returncode}"
                               f"{', a crash at import' if out.returncode < 0 else ''}): {tail}")
        with np.load(os.path.join(self.folder.name, "result.npz")) as r:
            return {k: r[k] for k in r.files}

    def setup(self, scene, h, kernel):
        if importlib.util.find_spec("pysplishsplash") is None:
            raise ImportError(f"pysplishsplash is not installed; install the peers extra: {PEERS_HINT}")
        self.h, self.kernel = float(h), str(kernel)
        self.folder = tempfile.TemporaryDirectory(prefix="sphprep-splishsplash-")
        V, F = np.asarray(scene.vertices, float), np.asarray(scene.faces, np.int64)
        with open(f"{self.folder.name}/mesh.obj", "w") as fh:  # the scene's normals point out of the solid
            fh.writelines(f"v {a:.17g} {b:.17g} {c:.17g}\n" for a, b, c in V)
            fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
        built = self._run()
        self.setup_seconds = float(built["build_seconds"])
        self.map_bytes = int(built["map_bytes"])
        self.info = {"kernel_id": int(built["kernel_id"]), "support": float(built["support_radius"])}

    def gamma(self, points):
        r = self._run(_points(points))
        self.info["library_query_us"] = round(float(r["query_seconds_per_point"]) * 1e6, 3)
        return 1.0 - r["gamma_solid"]

    def memory_bytes(self):
        return self.map_bytes
