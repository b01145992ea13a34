"""Independent truth for the reference's tests and benchmark: a closed form for one plane and a
ray-casting integrator with exact radial integration. Shared by tests/test_reference.py and
benchmarks/bench_reference.py (which adds this folder to sys.path)."""
from __future__ import annotations

import numpy as np

from sphprep.exact import kernels


def s1_closed_form(d: float, kernel: str, h: float) -> float:
    """|back half-space ∩ ball| for a plane at signed distance d, from F and ∫ W r dr.

    In spherical shells about x, the shell of radius r > |d| has the fraction
    (1 - |d|/r)/2 beyond the plane: S1 = 2π[F(h) - F(|d|)] - 2π|d| ∫_{|d|}^h W r dr.
    W r is a polynomial on [0, h/2] and [h/2, h] for every kernel here, so 20-point
    Gauss-Legendre on each part is exact.
    """
    k = kernels.get(kernel)
    a = abs(d)
    if a >= h:
        return 0.0 if d > 0 else 1.0
    x, w = np.polynomial.legendre.leggauss(20)
    moment = 0.0
    for lo, hi in ((a, max(a, 0.5 * h)), (max(a, 0.5 * h), h)):
        r = 0.5 * (hi - lo) * x + 0.5 * (hi + lo)
        moment += 0.5 * (hi - lo) * np.sum(w * k.W(r, h) * r)
    tail = 2 * np.pi * (float(k.F(h, h)) - float(k.F(a, h))) - 2 * np.pi * a * moment
    return tail if d >= 0 else 1.0 - tail


def fibonacci_directions(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    s = np.sqrt(1.0 - z * z)
    return np.column_stack([s * np.cos(phi), s * np.sin(phi), z])


def ray_cast_solid(V, F, x, h, kernel="poly6", ndir=20000):
    """gamma'(x) by ray casting: sum over directions of ∫ W s^2 ds over the solid part of each ray.

    Along a ray the solid state starts at s0 and jumps by +1 (entering, dir·n < 0) or -1 at
    each crossing t_k < h, so ∫_0^h state W s^2 ds = s0 F(h) + sum_k e_k (F(h) - F(t_k)).
    s0 is the majority vote of "the first crossing is an exit" over the rays that cross.
    Fibonacci directions, equal weights 4π/ndir.
    """
    k = kernels.get(kernel)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cen = (a + b + c) / 3
    rad = np.max(np.linalg.norm(np.stack([a, b, c]) - cen, axis=2), axis=0)
    keep = np.linalg.norm(cen - x, axis=1) < h + rad
    a, b, c = a[keep], b[keep], c[keep]
    e1, e2 = b - a, c - a
    n = np.cross(e1, e2)
    n /= np.linalg.norm(n, axis=1)[:, None]
    s = x - a
    q = np.cross(s, e1)
    te = np.einsum("tc,tc->t", e2, q)
    Fh = float(k.F(h, h))
    total, exits = 0.0, []
    dirs = fibonacci_directions(ndir)
    for lo in range(0, ndir, 4000):
        w = dirs[lo:lo + 4000]
        p = np.cross(w[:, None, :], e2[None])
        inv = 1.0 / np.einsum("tc,ktc->kt", e1, p)
        u = np.einsum("tc,ktc->kt", s, p) * inv
        v = (w @ q.T) * inv
        t = te[None] * inv
        hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < h)
        ent = np.where(w @ n.T < 0, 1.0, -1.0)
        total += np.sum(np.where(hit, ent * (Fh - k.F(np.where(hit, t, h), h)), 0.0))
        tt = np.where(hit, t, np.inf)
        j = np.argmin(tt, axis=1)
        crossed = np.isfinite(tt.min(axis=1))
        exits.append(ent[np.arange(len(w)), j][crossed] < 0)
    exits = np.concatenate(exits)
    assert len(exits) > 0, "ray casting needs a surface within h"
    s0 = float(np.mean(exits) > 0.5)
    return s0 * 4 * np.pi * Fh + 4 * np.pi / ndir * total


def rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q
