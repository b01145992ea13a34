"""Jitted scalar point-feature geometry for the runtime: the closest point of a triangle, the
distances of a point to a segment and a ray, and a vertex cone's per-sector distances.

Points and vectors are passed as scalars (``x0, x1, x2``) or as 3-element rows of the model's
arrays, which cost nothing inside njit code.

Conventions are those of the numpy versions in :mod:`sphprep.geometry` (and they agree with
them to rounding, see tests/test_runtime_index.py):

- triangle feature codes: region 0 = face interior, 1 = edge k (corner k -> corner k+1),
  2 = corner k; Voronoi-region test of Ericson, Real-Time Collision Detection §5.1.5, with
  ties going to the corner regions first, then the edges (ab, ca, bc), then the face;
- a segment is clamped to its end points; a ray is ``apex + t u``, t >= 0, u unit;
- a sector is the part of the plane through a cone's apex swept counter-clockwise about its
  facet's normal from one ray to the next (reflex allowed).

All distances are SQUARED.  None of them is NaN for finite input, also for degenerate
(zero-area, collinear, coincident-corner) triangles and zero-length segments.
"""
from __future__ import annotations

import numba

from .jit import fmax, fmin, inlined, inner

@inner
def _seg9(px, py, pz, ax, ay, az, bx, by, bz):
    """(dist2, t code, qx, qy, qz) to segment [a, b]: code 0 = interior, 1 = at a, 2 = at b."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    L2 = abx * abx + aby * aby + abz * abz
    t = 0.0
    if L2 > 0.0:
        t = ((px - ax) * abx + (py - ay) * aby + (pz - az) * abz) / L2
    if t <= 0.0:
        qx, qy, qz, code = ax, ay, az, 1
    elif t >= 1.0:
        qx, qy, qz, code = bx, by, bz, 2
    else:
        qx, qy, qz, code = ax + abx * t, ay + aby * t, az + abz * t, 0
    dx, dy, dz = px - qx, py - qy, pz - qz
    return dx * dx + dy * dy + dz * dz, code, qx, qy, qz


@inner
def _edges9(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Best of the three edges (exact for any triangle whose closest point is on its boundary).
    A call, not inlined: only slivers and rounding ties come here, and two inlined copies made
    closest_on_triangle9 the slowest function to compile."""
    best, cd, qx, qy, qz = _seg9(px, py, pz, ax, ay, az, bx, by, bz)
    k = 0 if cd == 0 else (0 if cd == 1 else 1)
    region = 1 if cd == 0 else 2
    d_, cd, sx, sy, sz = _seg9(px, py, pz, bx, by, bz, cx, cy, cz)
    if d_ < best:
        best, qx, qy, qz = d_, sx, sy, sz
        k = 1 if cd == 0 else (1 if cd == 1 else 2)
        region = 1 if cd == 0 else 2
    d_, cd, sx, sy, sz = _seg9(px, py, pz, cx, cy, cz, ax, ay, az)
    if d_ < best:
        best, qx, qy, qz = d_, sx, sy, sz
        k = 2 if cd == 0 else (2 if cd == 1 else 0)
        region = 1 if cd == 0 else 2
    return best, region, k, qx, qy, qz


#: Triangles with sin^2 of their shape below this (|ab x ac|^2 / max edge^4) take the robust
#: path: Ericson's Voronoi tests are not a partition for (near-)collinear corners.
SLIVER = 1e-8


@numba.njit(cache=True, _nrt=False, no_cfunc_wrapper=True)
def closest_on_triangle9(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point q of triangle (a, b, c) to p: (dist2, region, k, qx, qy, qz), the squared distance,
    the feature (0 face, 1 edge k from corner k to k+1, 2 corner k) and q."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    nx, ny, nz = aby * acz - abz * acy, abz * acx - abx * acz, abx * acy - aby * acx
    n2 = nx * nx + ny * ny + nz * nz
    lab = abx * abx + aby * aby + abz * abz
    lac = acx * acx + acy * acy + acz * acz
    bcx, bcy, bcz = cx - bx, cy - by, cz - bz
    lbc = bcx * bcx + bcy * bcy + bcz * bcz
    lmax = fmax(lab, fmax(lac, lbc))
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if not n2 > SLIVER * lmax * lmax:
        # sliver or degenerate: the closest point is on an edge, or the projection into the
        # face when that lies inside it; both candidates are points of the triangle, so the
        # smaller distance is the exact one (to rounding)
        best, region, k, qx, qy, qz = _edges9(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
        if n2 > 0.0:
            bpx, bpy, bpz = px - bx, py - by, pz - bz
            cpx, cpy, cpz = px - cx, py - cy, pz - cz
            d3 = abx * bpx + aby * bpy + abz * bpz
            d4 = acx * bpx + acy * bpy + acz * bpz
            d5 = abx * cpx + aby * cpy + abz * cpz
            d6 = acx * cpx + acy * cpy + acz * cpz
            v = (d5 * d2 - d1 * d6) / n2
            w = (d1 * d4 - d3 * d2) / n2
            if v >= 0.0 and w >= 0.0 and v + w <= 1.0:
                sx, sy, sz = ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w
                dx, dy, dz = px - sx, py - sy, pz - sz
                dd = dx * dx + dy * dy + dz * dz
                if dd < best:
                    return dd, 0, 0, sx, sy, sz
        return best, region, k, qx, qy, qz
    if d1 <= 0.0 and d2 <= 0.0:  # corner a
        return apx * apx + apy * apy + apz * apz, 2, 0, ax, ay, az
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:  # corner b
        return bpx * bpx + bpy * bpy + bpz * bpz, 2, 1, bx, by, bz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:  # corner c
        return cpx * cpx + cpy * cpy + cpz * cpz, 2, 2, cx, cy, cz
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    region = 1
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:  # edge ab
        k = 0
        den = d1 - d3
        t = d1 / den if den != 0.0 else 0.0
        qx, qy, qz = ax + abx * t, ay + aby * t, az + abz * t
    elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:  # edge ca
        k = 2
        den = d2 - d6
        t = d2 / den if den != 0.0 else 0.0
        qx, qy, qz = ax + acx * t, ay + acy * t, az + acz * t
    elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:  # edge bc
        k = 1
        e = (d4 - d3) + (d5 - d6)
        t = (d4 - d3) / e if e != 0.0 else 0.0
        qx, qy, qz = bx + bcx * t, by + bcy * t, bz + bcz * t
    else:
        denom = va + vb + vc
        if va > 0.0 and vb > 0.0 and vc > 0.0 and denom > 0.0:  # face interior
            region = 0
            k = 0
            v = vb / denom
            w = vc / denom
            qx, qy, qz = ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w
        else:  # rounding made the Voronoi tests inconsistent: the boundary holds the answer
            return _edges9(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
    dx, dy, dz = px - qx, py - qy, pz - qz
    return dx * dx + dy * dy + dz * dz, region, k, qx, qy, qz


@inner
def _ray2(px, py, pz, ax, ay, az, ux, uy, uz):
    rx, ry, rz = px - ax, py - ay, pz - az
    t = rx * ux + ry * uy + rz * uz
    if t < 0.0:
        t = 0.0
    dx, dy, dz = rx - ux * t, ry - uy * t, rz - uz * t
    return dx * dx + dy * dy + dz * dz


__all__ = ["closest_on_triangle9", "cone_features"]


@inlined  # one call site, in a loop
def _within_sector(x0, x1, x2, a0, a1, a2, r0, r1, nrm, reflex):
    """x projects into the sector at apex a swept from ray r0 to r1 about nrm (counter-clockwise;
    ``reflex``: the sweep exceeds pi). Sign tests, no atan2."""
    rx, ry, rz = x0 - a0, x1 - a1, x2 - a2
    # (r0 x p) . n >= 0: p is counter-clockwise of r0; (p x r1) . n >= 0: clockwise of r1
    c0 = (r0[1] * rz - r0[2] * ry) * nrm[0] + (r0[2] * rx - r0[0] * rz) * nrm[1] + (r0[0] * ry - r0[1] * rx) * nrm[2]
    c1 = (ry * r1[2] - rz * r1[1]) * nrm[0] + (rz * r1[0] - rx * r1[2]) * nrm[1] + (rx * r1[1] - ry * r1[0]) * nrm[2]
    return (c0 >= 0.0 or c1 >= 0.0) if reflex else (c0 >= 0.0 and c1 >= 0.0)


@inner
def cone_features(vertex_offsets, vertex_position, facet_normal, vertex_facets, vertex_rays, vertex_sector_reflex, s,
                  x0, x1, x2, c_d, c_sec, c_ray):
    """Per sector k of vertex s's cone: the signed distance of x to its plane (``c_d``), the squared
    distances to the sector (``c_sec``) and to ray k (``c_ray``), which lies between sectors k-1 and k."""
    j0 = vertex_offsets[s]
    n = vertex_offsets[s + 1] - j0
    a0, a1, a2 = vertex_position[s, 0], vertex_position[s, 1], vertex_position[s, 2]
    for k in range(n):
        r0 = vertex_rays[j0 + k]
        c_ray[k] = _ray2(x0, x1, x2, a0, a1, a2, r0[0], r0[1], r0[2])
    for k in range(n):
        j = j0 + k
        nrm = facet_normal[vertex_facets[j]]
        d = (x0 - a0) * nrm[0] + (x1 - a1) * nrm[1] + (x2 - a2) * nrm[2]
        c_d[k] = d
        k1 = k + 1 if k + 1 < n else 0  # no %: an integer division each
        # a sector's nearest point off its interior is on a bounding ray: the rays' own values, so
        # that the tie with the nearer ray is exact (the side test gives ties to the ray)
        if _within_sector(x0, x1, x2, a0, a1, a2, vertex_rays[j], vertex_rays[j0 + k1], nrm, vertex_sector_reflex[j]):
            c_sec[k] = d * d
        else:
            c_sec[k] = fmin(c_ray[k], c_ray[k1])
