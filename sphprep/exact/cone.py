"""Exact solid fraction |cone| of an infinite polyhedral cone (the vertex term gamma'_v of docs/method.md §3).

The cone has apex ``apex`` and k >= 3 planar faces.  ``rays`` (k,3) are the unit edge
directions away from the apex in cyclic order and ``normals[m]`` is the unit fluid
normal (out of the solid) of the face between rays[m] and rays[m+1 mod k]; the face
is swept by rotating rays[m] to rays[m+1] counter-clockwise about normals[m] (right
hand rule), through any angle in (0, 2π) (sectors beyond π occur at saddles).  This
is the cyclic order of docs/architecture.md (Scene.vertex_edges / vertex_facets).
Example, the convex corner with solid {x<0, y<0, z<0}: rays (-y, -z, -x), normals
(+x, +y, +z).

Method: the same divergence-theorem decomposition as :mod:`sphprep.exact.reference`,

    |cone|(x) = ind(x) + sum over faces of R_face(x),

where only the part of each face inside Ball(x, h) matters, so each face is cut into
pieces of at most 60° and each piece replaced by the triangle (apex, apex + T u_j,
apex + T u_{j+1}) with T = (|x - apex| + h) * 1.05 / cos(piece/2) (it contains the
sector piece up to radius |x - apex| + h); R of those triangles is evaluated in
closed form by the reference's engine (~1e-14).  The indicator is a winding number:
for x off the surface, ind = (sum of the faces' signed solid angles + Omega_c)/(4π)
exactly, where Omega_c = 2π + (sum of the turning angles of the cone's spherical
polygon) is the cone's solid angle (Gauss-Bonnet); the infinite sector pieces' solid
angles are spherical triangles (Van Oosterom-Strackee on unit vectors), only rounded
to the integer.  Points within rounding of the surface (the apex included) take the
two-sided mean as in the reference (error ~1e-16); at the apex the exact value is
Omega_c/(4π) (:func:`cone_solid_angle`).  Measured against the mesh reference near box
corners, a pyramid apex, octahedron, icosphere and torus vertices and the L-prism saddle:
1e-14 (tests/test_cone.py).
"""
from __future__ import annotations

import numpy as np

from sphprep.errors import SphprepError, check_h
from sphprep.exact.kernels import Kernel
from sphprep.geometry import sector_angles
from sphprep.exact.reference import (TAU_REL, two_sided_mean, _points, radial_for, triangle_integrals,
                        triangle_local)

__all__ = ["Cone", "cone_solid", "cone_solid_grad", "cone_solid_angle"]

_MAX_PIECE = np.pi / 3.0
#: (point, piece) pairs per vectorised chunk
_CHUNK_PAIRS = 40000


def _unit(v, what):
    v = np.asarray(v, dtype=np.float64)
    nrm = np.linalg.norm(v, axis=-1)
    if np.any(~(nrm > 0)) or not np.all(np.isfinite(v)):
        raise SphprepError(f"cone {what} must be finite non-zero vectors")
    return v / nrm[..., None]


def _check_simple(r, n, alpha):
    """Refuse cones whose spherical polygon crosses itself (then no solid is bounded)."""
    k = len(r)

    def position(m, p):  # angle of the unit vector p along arc m, in [0, 2π)
        a = np.arctan2(n[m] @ np.cross(r[m], p), r[m] @ p)
        return a + 2 * np.pi if a < 0 else a

    for a in range(k):
        for b in range(a + 1, k):
            p = np.cross(n[a], n[b])
            ln = np.linalg.norm(p)
            if ln < 1e-12:
                continue  # the two faces lie on one great circle
            for q in (p / ln, -p / ln):
                ta, tb = position(a, q), position(b, q)
                if 1e-9 < ta < alpha[a] - 1e-9 and 1e-9 < tb < alpha[b] - 1e-9:
                    raise SphprepError(f"rays and normals do not bound a valid cone: faces {a} and {b} cross; "
                                       "check the cyclic order and that normals point out of the solid")


class Cone:
    """One infinite polyhedral cone (see the module docstring), prepared for evaluation at many points."""

    def __init__(self, apex, rays, normals, kernel: str | Kernel = "poly6", h: float = 1.0):
        self.h = check_h(h)
        self.rad = radial_for(kernel)
        apex = np.asarray(apex, dtype=np.float64).reshape(-1)
        if apex.shape != (3,) or not np.all(np.isfinite(apex)):
            raise SphprepError("cone apex must be one finite 3-vector")
        rays = np.asarray(rays, dtype=np.float64)
        normals = np.asarray(normals, dtype=np.float64)
        if rays.ndim != 2 or rays.shape[1] != 3 or len(rays) < 3 or normals.shape != rays.shape:
            raise SphprepError(f"cone needs rays (k,3) and normals (k,3) with k >= 3, got {rays.shape} and "
                               f"{normals.shape}")
        r = _unit(rays, "rays")
        n = _unit(normals, "normals")
        rn = np.roll(r, -1, axis=0)
        off = np.maximum(np.abs(np.einsum("mk,mk->m", n, r)), np.abs(np.einsum("mk,mk->m", n, rn)))
        if np.any(off > 1e-6):
            m = int(np.argmax(off))
            raise SphprepError(f"cone normals[{m}] is not perpendicular to rays[{m}] and rays[{(m + 1) % len(r)}] "
                               f"(|n.r| = {off[m]:.2e}); give each face's unit normal")
        # sector angle of each face in (0, 2π): rotation of r_m to r_{m+1} about n_m
        alpha = sector_angles(r, n)
        if np.any(alpha < 1e-9) or np.any(alpha > 2 * np.pi - 1e-9):
            raise SphprepError("cone has a face with zero (or full-turn) sector angle; check the ray order")
        _check_simple(r, n, alpha)
        # solid angle by Gauss-Bonnet: the fluid lies left of r_0 -> r_1 -> ... on the sphere
        t_in = np.cross(np.roll(n, 1, axis=0), r)  # tangent of the arc arriving at r_m
        t_out = np.cross(n, r)  # tangent of the arc leaving r_m
        turn = np.arctan2(np.einsum("mk,mk->m", r, np.cross(t_in, t_out)), np.einsum("mk,mk->m", t_in, t_out))
        omega = 2.0 * np.pi + float(turn.sum())
        if not (0.0 < omega < 4.0 * np.pi):
            raise SphprepError(f"rays and normals do not bound a valid cone (solid angle {omega:.4g} sr); "
                               "check the cyclic order and the normals' orientation (out of the solid)")
        self.omega = omega
        self.apex = apex
        self.rays, self.normals, self.alpha = r, n, alpha
        # pieces of at most 60 degrees: directions ua -> ub about the face normal
        ua, ub, pn, half = [], [], [], []
        for m in range(len(r)):
            k = int(np.ceil(alpha[m] / _MAX_PIECE - 1e-12))
            ang = alpha[m] * np.arange(k + 1) / k
            perp = np.cross(n[m], r[m])
            dirs = np.cos(ang)[:, None] * r[m] + np.sin(ang)[:, None] * perp
            dirs[0], dirs[-1] = r[m], rn[m]  # shared rays bitwise equal in both neighbouring pieces
            ua.append(dirs[:-1])
            ub.append(dirs[1:])
            pn.append(np.repeat(n[m][None], k, axis=0))
            half.append(np.full(k, 0.5 * alpha[m] / k))
        self.ua, self.ub, self.pn = np.vstack(ua), np.vstack(ub), np.vstack(pn)
        self.stretch = 1.05 / np.cos(np.concatenate(half))  # (P,)
        chord = self.ub - self.ua
        self.chord_len = np.linalg.norm(chord, axis=1)
        # per piece: unit edge directions and inward normals of the triangle (apex, ua, ub)
        tau = np.stack([self.ua, chord / self.chord_len[:, None], -self.ub], axis=1)  # (P,3,3)
        self.tau = tau
        self.mvec = np.cross(self.pn[:, None, :], tau)
        # a direction inside the normal cone of every feature, for points on the surface
        self.ray_pn = np.roll(n, 1, axis=0) + n  # at ray m: normals of the faces on both sides

    # ---- pieces ---------------------------------------------------------------------------
    def _pairs(self, X):
        """Local triangle quantities of every (point, piece) pair; X in units of h, apex at 0."""
        P = len(self.ua)
        T = (np.linalg.norm(X, axis=1) + 1.0)[:, None] * self.stretch[None, :]  # (N,P)
        Xr = np.repeat(X, P, axis=0)
        Tr = T.reshape(-1)
        ua = np.tile(self.ua, (len(X), 1))
        ub = np.tile(self.ub, (len(X), 1))
        u = np.stack([-Xr, Tr[:, None] * ua - Xr, Tr[:, None] * ub - Xr], axis=1)
        pid = np.tile(np.arange(P), len(X))
        return triangle_local(u, self.pn[pid], self.tau[pid], self.mvec[pid])

    def _indicator(self, X):
        """[x in cone] for points off the surface (winding number of the faces plus Omega_c)."""
        a = -X / np.linalg.norm(X, axis=1)[:, None]  # direction to the apex
        # each piece seen from x is the spherical triangle (a, ua, ub): Van Oosterom-Strackee
        num = a @ np.cross(self.ua, self.ub).T
        den = 1.0 + a @ self.ua.T + a @ self.ub.T + np.einsum("pk,pk->p", self.ua, self.ub)[None]
        solid = 2.0 * np.arctan2(num, den).sum(axis=1)
        return np.rint((solid + self.omega) / (4.0 * np.pi))

    def _distance(self, X):
        """Distance to the cone's surface and a normal there (units of h, apex at 0)."""
        dist = np.linalg.norm(X, axis=1)
        nrm = np.broadcast_to(self.normals.sum(axis=0), X.shape).copy()
        for m in range(len(self.rays)):
            s = X @ self.rays[m]
            rd = np.linalg.norm(X - np.maximum(s, 0.0)[:, None] * self.rays[m], axis=1)
            better = rd < dist
            dist = np.where(better, rd, dist)
            nrm[better] = self.ray_pn[m]
        d = X @ self.pn.T  # (N,P)
        foot = X[:, None, :] - d[..., None] * self.pn[None]
        inside = (np.einsum("npk,pk->np", np.cross(self.ua[None], foot), self.pn) >= 0) & \
                 (np.einsum("npk,pk->np", np.cross(foot, self.ub[None]), self.pn) >= 0)
        fd = np.where(inside, np.abs(d), np.inf)
        j = np.argmin(fd, axis=1)
        fmin = fd[np.arange(len(X)), j]
        better = fmin < dist
        dist = np.where(better, fmin, dist)
        nrm[better] = self.pn[j[better]]
        return dist, nrm

    def _evaluate(self, X, want_val, want_grad, resolve=True):
        N, P = len(X), len(self.ua)
        val = np.zeros(N)
        grad = np.zeros((N, 3))
        chunk = max(16, _CHUNK_PAIRS // P)
        for s in range(0, N, chunk):
            Xc = X[s:s + chunk]
            R, Wi = triangle_integrals(self._pairs(Xc), self.rad, want_val, want_grad)
            if want_val:
                val[s:s + chunk] = R.reshape(-1, P).sum(axis=1)
            if want_grad:
                grad[s:s + chunk] = -(Wi.reshape(-1, P)[:, :, None] * self.pn[None]).sum(axis=1)
        if not want_val:
            return None, grad, None
        dist, nrm = self._distance(X)
        tau = TAU_REL + 1e3 * np.finfo(float).eps * float(np.abs(X).max(initial=0.0))
        off = dist >= tau
        if np.any(off):
            val[off] += self._indicator(X[off])
        amb = np.nonzero(~off)[0] if resolve else np.zeros(0, np.int64)
        if len(amb):
            val[amb] = self._two_sided(X[amb], nrm[amb], tau)
        elif not resolve and np.any(~off):
            val[~off] = np.nan
        return val, grad, dist

    def _two_sided(self, Xa, nrm, tau):
        return two_sided_mean(self._evaluate, Xa, nrm, tau,
                              "cannot resolve points on the cone surface (the cone folds onto itself)")

    # ---- public ---------------------------------------------------------------------------
    def solid(self, points) -> np.ndarray:
        """|cone| at points (..., 3): the kernel integral over the cone's solid inside Ball(x, h)."""
        p, shape = _points(points)
        val, _, _ = self._evaluate((p - self.apex) / self.h, True, False)
        return val.reshape(shape)

    def grad(self, points) -> np.ndarray:
        """Gradient of |cone| with respect to the point, (..., 3), in 1/length."""
        p, shape = _points(points)
        _, g, _ = self._evaluate((p - self.apex) / self.h, False, True)
        return (g / self.h).reshape(shape + (3,))

    def evaluate(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(|cone|, its gradient) in one pass."""
        p, shape = _points(points)
        val, g, _ = self._evaluate((p - self.apex) / self.h, True, True)
        return val.reshape(shape), (g / self.h).reshape(shape + (3,))


def cone_solid(points, apex, rays, normals, kernel: str | Kernel = "poly6", h: float = 1.0) -> np.ndarray:
    """|cone| (the solid fraction of the kernel ball inside the infinite polyhedral cone) at points (N,3).

    See the module docstring for the cone's description; accurate to ~1e-14 at any point.
    """
    return Cone(apex, rays, normals, kernel, h).solid(points)


def cone_solid_grad(points, apex, rays, normals, kernel: str | Kernel = "poly6", h: float = 1.0) -> np.ndarray:
    """Gradient of :func:`cone_solid` with respect to the point, (N,3), in 1/length."""
    return Cone(apex, rays, normals, kernel, h).grad(points)


def cone_solid_angle(rays, normals) -> float:
    """Solid angle (sr) of the cone's solid; |cone| at the apex is this over 4π."""
    return Cone(np.zeros(3), rays, normals).omega
