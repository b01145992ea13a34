"""Exact blocks S1 / S2 / ExactBlocks against independent truth.

References used here, none of which shares code with sphprep.exact.integrals:
- Monte Carlo of the kernel's own distribution (S1), stated sample count and tolerance;
- nested quadrature of K1 (S1, dS1);
- S2 in the cross-section by polar integration about the *apex* (wedge = angles (0, beta)):
  scipy quad over the angle, Gauss-Legendre along each ray split at its kinks;
- S2 in 3D by spherical quadrature about the particle (polar axis = edge), radial part by
  F, so it uses neither K2 nor the 2D reduction;
- exact identities (apex value, complementary wedges, clamps, nesting bounds), and central
  finite differences for the gradients.
The particle's cross-section position is formed in extended precision (np.longdouble), so the
references see the same point as the float64 inputs even for beta within 1e-6 of pi.
"""
from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import IntegrationWarning, quad

from sphprep.exact import integrals, kernels
from sphprep.errors import SphprepError
from sphprep.exact.integrals import S1, S2, ExactBlocks, S2_and_grad, S2_grad, dS1

NAMES = ["poly6", "cubic", "wendland"]
_XG80, _WG80 = np.polynomial.legendre.leggauss(80)
_XG60, _WG60 = np.polynomial.legendre.leggauss(60)


def _quad(f, a, b, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IntegrationWarning)
        return quad(f, a, b, limit=200, **kw)[0]


def _radii(name):
    return [0.5, 1.0] if name == "cubic" else [1.0]


def cross_section_point(beta, d1, d2):
    """Particle projection in the frame: edge at 0, side 1 along +x, wedge = angles (0, beta).

    B_1 = {y > 0} (n1 = (0, -1)), B_2 = {n2 . y < 0} with n2 = (-sin b, cos b); d1 = -y0 and
    d2 = -x0 sin b + y0 cos b, solved in extended precision.
    """
    b = np.longdouble(beta)
    x0 = -(np.longdouble(d2) + np.longdouble(d1) * np.cos(b)) / np.sin(b)
    return float(x0), -float(d1)


def s2_apex_polar(beta, d1, d2, name):
    """∫_0^beta dθ ∫_0^∞ K2(|r e_θ - x0|) r dr (quad over θ, Gauss-Legendre over r pieces)."""
    k = kernels.get(name)
    x0, y0 = cross_section_point(beta, d1, d2)
    radii = _radii(name)

    def along_ray(th):
        e = (np.cos(th), np.sin(th))
        p = e[0] * x0 + e[1] * y0  # foot of x0 on the ray's line
        m = abs(e[0] * y0 - e[1] * x0)  # distance of x0 from it
        if m >= 1.0:
            return 0.0
        c = np.sqrt(1.0 - m * m)
        lo = max(0.0, p - c)
        cuts = {lo, p + c}
        for r in radii[:-1]:
            if m < r:
                cr = np.sqrt(r * r - m * m)
                cuts |= {p - cr, p + cr}
        cuts.add(p)
        cuts = sorted(x for x in cuts if lo <= x <= p + c)
        total = 0.0
        for a, b in zip(cuts[:-1], cuts[1:]):
            if b > a:
                r = a + (b - a) * (_XG80 + 1) / 2
                total += (b - a) / 2 * (_WG80 @ (k.K2(np.hypot(r - p, m)) * r))
        return total

    th0 = np.arctan2(y0, x0)
    dist = np.hypot(x0, y0)
    brk = {th0}
    for r in radii:
        if dist > r:
            brk |= {th0 - np.arcsin(r / dist), th0 + np.arcsin(r / dist)}
    brk = sorted({0.0, beta} | {t % (2 * np.pi) for t in brk if 0.0 < t % (2 * np.pi) < beta})
    return sum(_quad(along_ray, a, b, epsabs=1e-15, epsrel=1e-13) for a, b in zip(brk[:-1], brk[1:]) if b > a)


def s2_spherical_3d(beta, d1, d2, name):
    """|B1 ∩ B2| in 3D: ∫ dφ ∫ sinθ dθ [F(t_out) - F(t_in)] about the particle, polar axis along the edge."""
    k = kernels.get(name)
    x0, y0 = cross_section_point(beta, d1, d2)
    normals = [np.array([0.0, -1.0]), np.array([-np.sin(beta), np.cos(beta)])]
    dists = [d1, d2]
    radii = _radii(name)

    def around(phi):
        e = np.array([np.cos(phi), np.sin(phi)])
        lo, hi = 0.0, np.inf  # in-wedge range of the cross-section distance rho along e
        for n, d in zip(normals, dists):
            c = n @ e
            if c == 0.0:
                if d >= 0.0:
                    return 0.0
                continue
            if c > 0.0:
                hi = min(hi, -d / c)
            else:
                lo = max(lo, -d / c)
        if hi <= lo:
            return 0.0
        cuts = {0.0, np.pi / 2}
        for rho in (lo, hi):
            for r in radii:
                if rho < r:
                    cuts.add(np.arcsin(rho / r))
        cuts = sorted(cuts)
        total = 0.0
        for a, b in zip(cuts[:-1], cuts[1:]):
            th = a + (b - a) * (_XG60 + 1) / 2
            s = np.sin(th)
            t_in = np.minimum(lo / s, 1.0)
            t_out = np.minimum(hi / s, 1.0) if np.isfinite(hi) else np.ones_like(s)
            total += (b - a) / 2 * (_WG60 @ (s * (k.F(t_out) - k.F(t_in))))
        return 2.0 * total  # θ and π - θ

    xi = np.array([x0, y0])
    brk = {0.0, 2 * np.pi, np.arctan2(-y0, -x0) % (2 * np.pi)}
    for n, d in zip(normals, dists):
        along = np.arctan2(n[0], -n[1])
        brk |= {along % (2 * np.pi), (along + np.pi) % (2 * np.pi)}
        foot, tangent = xi - d * n, np.array([n[1], -n[0]])
        for r in radii:
            if abs(d) < r:
                for sg in (-1.0, 1.0):
                    p = foot + sg * np.sqrt(r * r - d * d) * tangent - xi
                    brk.add(np.arctan2(p[1], p[0]) % (2 * np.pi))
    brk = sorted(brk)
    return sum(_quad(around, a, b, epsabs=1e-14, epsrel=1e-12) for a, b in zip(brk[:-1], brk[1:]) if b > a)


# ---------------------------------------------------------------------------------------------
# S1
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_s1_monte_carlo(name):
    # N points drawn from the kernel's own distribution (radius by inverting a fine trapezoid CDF of
    # 4π r^2 W, direction uniform): S1(d) is the probability that the z component exceeds d.
    # Tolerance per d: 5 binomial standard deviations plus 1e-6 for the tabulated CDF.
    k = kernels.get(name)
    n_samples = 2_000_000
    rng = np.random.default_rng(20150701)
    r_grid = np.linspace(0.0, 1.0, 200_001)
    dens = 4 * np.pi * r_grid**2 * k.W(r_grid)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(r_grid))])
    r = np.interp(rng.uniform(0.0, cdf[-1], n_samples), cdf, r_grid)
    z = r * rng.uniform(-1.0, 1.0, n_samples)  # cos(polar angle) is uniform for uniform directions
    z.sort()
    d = np.linspace(-1.0, 1.0, 41)
    frac = 1.0 - np.searchsorted(z, d, side="right") / n_samples
    sigma = np.sqrt(np.maximum(frac * (1 - frac), 1e-12) / n_samples)
    assert np.all(np.abs(S1(d, name) - frac) <= 5 * sigma + 1e-6)
    # same sample in world units: S1 scales with h
    assert np.all(np.abs(S1(d * 0.3, name, h=0.3) - frac) <= 5 * sigma + 1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_s1_and_ds1_against_nested_quadrature(name):
    k = kernels.get(name)

    def k1(z):  # W integrated over the plane at height z: 2π ∫_z^1 W(r) r dr
        return 2 * np.pi * _quad(lambda r: float(k.W(r)) * r, abs(z), 1.0, points=[0.5] if abs(z) < 0.5 else None,
                                 epsabs=0, epsrel=1e-13)

    for d in [-0.93, -0.5, -0.2, 0.0, 1e-9, 0.31, 0.5, 0.64, 0.999]:
        ref = _quad(k1, d, 1.0, points=[p for p in (-0.5, 0.0, 0.5) if d < p], epsabs=0, epsrel=1e-13)
        assert abs(float(S1(d, name)) - ref) < 1e-13, d
        assert abs(float(dS1(d, name)) + k1(d)) < 2e-14 * max(1.0, k1(d)), d
    # central differences of S1, and the scaling with h
    d = np.linspace(-0.99, 0.99, 67)
    fd = (S1(d + 1e-6, name) - S1(d - 1e-6, name)) / 2e-6
    assert np.max(np.abs(dS1(d, name) - fd)) < 1e-8
    np.testing.assert_allclose(dS1(d * 2.0, name, 2.0), dS1(d, name) / 2.0, rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("name", NAMES)
def test_s1_limits_and_symmetry(name):
    d = np.linspace(-1.2, 1.2, 97)
    s = S1(d, name)
    assert np.all(s[d >= 1.0] == 0.0) and np.all(s[d <= -1.0] == 1.0)
    assert float(S1(0.0, name)) == pytest.approx(0.5, abs=1e-14)
    np.testing.assert_allclose(s + S1(-d, name), 1.0, atol=1e-15)
    assert np.all(np.diff(s) <= 1e-16)  # non-increasing in d
    assert np.all(dS1(np.array([-1.0, 1.0, 3.0]), name) == 0.0)


# ---------------------------------------------------------------------------------------------
# S2 against independent quadrature
# ---------------------------------------------------------------------------------------------
# (beta, d1, d2): generic points, particles within 1e-10..1e-15 of a plane or of the edge line, on
# the edge line, on a face, the cubic breakpoint |d| = h/2, |d| -> h, beta within 1e-6 of 0 and pi.
EDGE_CASES = [
    (0.9, 0.25, -0.4), (2.2, -0.6, -0.1), (1.3, 0.1, 0.35), (2.9, -0.2, 0.45), (0.4, -0.7, -0.65),
    (1.7, 1e-10, 0.3), (1.7, -1e-10, 0.3), (2.6, 0.3, -1e-12), (1.1, 1e-9, -1e-9), (2.0, 0.0, 0.0),
    (0.7, 1e-15, -2e-15), (1.5, 0.0, -0.4), (2.4, 0.5, -0.2), (2.4, -0.5, -0.5), (1.0, 0.999, -0.3),
    (2.0, -0.999, 0.2), (1e-6, -0.3, -0.3), (1e-6, 1e-9, -1e-9), (1e-6, 0.0, -0.4), (1e-6, -0.45, -0.4500003),
    (np.pi - 1e-6, 1e-9, -1e-9), (np.pi - 1e-6, 0.2, 0.2), (np.pi - 1e-6, -0.3, -0.3000001),
    (np.pi - 1e-6, 0.1, 0.1000002), (np.pi - 1e-3, 0.2, 0.2001), (np.pi - 1e-3, -0.4, -0.4),
]


def _near_apex(beta, d1, d2):
    x0, y0 = cross_section_point(beta, d1, d2)
    return np.hypot(x0, y0) <= 3.0  # the apex-polar reference needs the particle near the apex


@pytest.mark.parametrize("name", NAMES)
def test_s2_against_cross_section_quadrature(name):
    rng = np.random.default_rng(7)
    random_cases = [(rng.uniform(0.02, np.pi - 0.02), *rng.uniform(-1, 1, 2)) for _ in range(12 if name != "cubic" else 6)]
    cases = [c for c in EDGE_CASES + random_cases if _near_apex(*c)]
    assert len(cases) >= 25
    beta, d1, d2 = (np.array(v) for v in zip(*cases))
    got = S2(beta, d1, d2, name)
    ref = np.array([s2_apex_polar(*c, name) for c in cases])
    err = np.abs(got - ref)
    assert err.max() < 1e-13, (cases[int(err.argmax())], err.max())  # measured: <= 7e-15


@pytest.mark.parametrize("name", NAMES)
def test_s2_against_3d_spherical_quadrature(name):
    cases = [(0.7, 0.2, -0.3), (1.9, -0.1, -0.45), (2.9, 0.05, 0.3), (np.pi / 2, -0.6, 0.1), (2.5, -0.8, 0.55)]
    for beta, d1, d2 in cases:
        # the 3D rule is converged to ~1e-14 at these points (measured difference <= 7e-15)
        assert abs(float(S2(beta, d1, d2, name)) - s2_spherical_3d(beta, d1, d2, name)) < 1e-13, (beta, d1, d2)


# ---------------------------------------------------------------------------------------------
# S2 identities and limits
# ---------------------------------------------------------------------------------------------
def _random_wedges(n, seed):
    rng = np.random.default_rng(seed)
    beta = rng.uniform(0, np.pi, n)
    tiny = rng.uniform(size=n) < 0.3  # beta within 1e-9..1e-3 of 0 or of pi
    eps = 10.0 ** rng.uniform(-9, -3, n)
    beta = np.where(tiny, np.where(rng.uniform(size=n) < 0.5, eps, np.pi - eps), beta)
    scale = 10.0 ** rng.choice([0, 0, 0, -4, -8, -12], (2, n))  # many particles near planes / the edge
    d1, d2 = rng.uniform(-1.05, 1.05, (2, n)) * scale
    return beta, d1, d2


@pytest.mark.parametrize("name", NAMES)
def test_s2_symmetry_bounds_and_complement(name):
    beta, d1, d2 = _random_wedges(20000, 3)
    s = S2(beta, d1, d2, name)
    assert s.shape == beta.shape and s.dtype == np.float64
    np.testing.assert_allclose(s, S2(beta, d2, d1, name), rtol=0, atol=1e-15)
    s1, s2 = S1(d1, name), S1(d2, name)
    # B1 ∩ B2 lies in each half-space and contains what they share beyond the ball
    assert np.all(s <= np.minimum(s1, s2) + 1e-14)
    assert np.all(s >= np.maximum(s1 + s2 - 1.0, 0.0) - 1e-14)
    # B1 = (B1 ∩ B2) ∪ (B1 ∩ B2^c), and B1 ∩ B2^c is the wedge of opening pi - beta at (d1, -d2)
    np.testing.assert_allclose(s + S2(np.pi - beta, d1, -d2, name), s1, rtol=0, atol=1e-13)


@pytest.mark.parametrize("name", NAMES)
def test_s2_on_the_edge_line_and_faces(name):
    beta = np.array([1e-7, 0.3, 1.0, np.pi / 2, 2.5, np.pi - 1e-7])
    # particle on the edge line: the wedge's share of the ball is its angle
    np.testing.assert_allclose(S2(beta, 0.0, 0.0, name), beta / (2 * np.pi), rtol=0, atol=1e-14)
    # approaching it from any direction gives the same value (continuity at the apex)
    for d1, d2 in [(1e-14, 1e-14), (-1e-14, 3e-14), (2e-15, -1e-15), (-1e-300, -1e-300)]:
        np.testing.assert_allclose(S2(beta, d1, d2, name), beta / (2 * np.pi), rtol=0, atol=1e-13)
    # on the face of plane 1 far from the edge (beyond h): half of S1-free space = 1/2 ... exactly S1(0)
    assert float(S2(np.pi / 2, 0.0, -2.0, name)) == pytest.approx(0.5, abs=1e-14)


@pytest.mark.parametrize("name", NAMES)
def test_s2_plane_limit_beta_to_pi(name):
    d = np.linspace(-0.95, 0.95, 39)
    for eps in [1e-3, 1e-6, 1e-9]:
        s = S2(np.pi - eps, d, d, name)
        gap = S1(d, name) - s  # the thin missing wedge B1 \ B2 of angle eps
        assert np.all(gap >= -1e-15) and np.all(gap <= 2 * eps)
    np.testing.assert_allclose(S2(np.pi, d, d, name), S1(d, name), atol=0)
    # far from the edge the planes are nested inside the ball: S2 is exactly the inner half-space
    assert float(S2(np.pi - 1e-6, -0.7, 0.2, name)) == pytest.approx(float(S1(0.2, name)), abs=1e-14)
    assert float(S2(np.pi - 1e-6, 0.2, -0.7, name)) == pytest.approx(float(S1(0.2, name)), abs=1e-14)
    # and beta -> 0: the wedge vanishes
    assert np.all(S2(1e-9, d, -d, name) <= 1e-9 / (2 * np.pi) * 4)


@pytest.mark.parametrize("name", NAMES)
def test_s2_distance_limits(name):
    beta = 1.9
    d2 = np.linspace(-1.1, 1.1, 45)
    assert np.all(S2(beta, 1.0, d2, name) == 0.0) and np.all(S2(beta, 1.3, d2, name) == 0.0)
    np.testing.assert_array_equal(S2(beta, -1.0, d2, name), S1(d2, name))
    np.testing.assert_array_equal(S2(beta, -4.0, d2, name), S1(d2, name))
    np.testing.assert_array_equal(S2(beta, d2, -1.0, name), S1(d2, name))
    for delta in [1e-2, 1e-4]:
        # |S2 - S1(d2)| = |B2 \ B1| <= |outside B1| = S1(h - delta); S2 <= S1(h - delta) near d1 = h
        near = S1(1.0 - delta, name)
        assert np.all(np.abs(S2(beta, -1.0 + delta, d2, name) - S1(d2, name)) <= near + 1e-14)
        assert np.all(S2(beta, 1.0 - delta, d2, name) <= near + 1e-14)


# ---------------------------------------------------------------------------------------------
# gradients
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_s2_grad_against_central_differences(name):
    beta, d1, d2 = _random_wedges(3000, 11)
    keep = (np.abs(d1) < 0.98) & (np.abs(d2) < 0.98) & (beta > 1e-3) & (beta < np.pi - 1e-3)
    beta, d1, d2 = beta[keep], d1[keep], d2[keep]
    step = 1e-6
    g1, g2 = S2_grad(beta, d1, d2, name)
    fd1 = (S2(beta, d1 + step, d2, name) - S2(beta, d1 - step, d2, name)) / (2 * step)
    fd2 = (S2(beta, d1, d2 + step, name) - S2(beta, d1, d2 - step, name)) / (2 * step)
    # central differences: truncation ~ step^2 * S2''' / 6 (S2''' is O(1/sin^2 beta) here) + round-off 1e-14/step
    assert np.max(np.abs(g1 - fd1)) < 1e-6 and np.max(np.abs(g2 - fd2)) < 1e-6
    v, h1, h2 = S2_and_grad(beta, d1, d2, name)
    np.testing.assert_allclose(v, S2(beta, d1, d2, name), rtol=0, atol=1e-13)  # other node layout
    np.testing.assert_allclose(h1, g1, rtol=0, atol=1e-13)
    np.testing.assert_allclose(h2, g2, rtol=0, atol=1e-13)


def face_integral(foot, dist, name):
    """∫_0^∞ K2(sqrt((u - foot)^2 + dist^2)) du: K2 along a wedge face's cross-section ray (adaptive quad)."""
    k = kernels.get(name)
    if abs(dist) >= 1.0:
        return 0.0
    half = np.sqrt(1.0 - dist * dist)
    lo, hi = max(0.0, foot - half), foot + half
    if hi <= lo:
        return 0.0
    cuts = {lo, hi} | {x for x in (foot,) if lo < x < hi}
    if name == "cubic" and abs(dist) < 0.5:
        cuts |= {x for x in (foot - np.sqrt(0.25 - dist**2), foot + np.sqrt(0.25 - dist**2)) if lo < x < hi}
    cuts = sorted(cuts)
    f = lambda u: float(k.K2(np.hypot(u - foot, dist)))  # noqa: E731
    return sum(_quad(f, a, b, epsabs=1e-16, epsrel=1e-13) for a, b in zip(cuts[:-1], cuts[1:]))


@pytest.mark.parametrize("name", NAMES)
def test_s2_grad_against_face_quadrature(name):
    # dS2/dd_i = -(K2 integrated along face i of the wedge): checks the quadrature of that 1D integral
    cases = [c for c in EDGE_CASES if _near_apex(*c)]
    beta, d1, d2 = (np.array(v) for v in zip(*cases))
    g1, g2 = S2_grad(beta, d1, d2, name)
    for i, (b, e1, e2) in enumerate(cases):
        x0, y0 = cross_section_point(b, e1, e2)
        foot2 = x0 * np.cos(b) + y0 * np.sin(b)  # foot of the particle along face 2's ray
        assert abs(g1[i] + face_integral(x0, e1, name)) < 1e-13, cases[i]
        assert abs(g2[i] + face_integral(foot2, e2, name)) < 1e-13, cases[i]


@pytest.mark.parametrize("name", NAMES)
def test_s2_grad_identities(name):
    beta, d1, d2 = _random_wedges(20000, 5)
    g1, g2 = S2_grad(beta, d1, d2, name)
    # complementary wedges: d/dd1 [S2(b, d1, d2) + S2(pi - b, d1, -d2)] = dS1(d1).  Only where the
    # float pi - b is close to the exact one in relative terms (it is off by ~2e-16 absolute, which
    # moves the particle along the planes by ~2e-16 |d| / sin^2 b)
    fair = (beta > 1e-3) & (beta < np.pi - 1e-3)
    beta, d1, d2, g1, g2 = beta[fair], d1[fair], d2[fair], g1[fair], g2[fair]
    c1, _ = S2_grad(np.pi - beta, d1, -d2, name)
    np.testing.assert_allclose(g1 + c1, dS1(d1, name), rtol=0, atol=1e-12)
    # each face integral lies between 0 and the whole plane's
    assert np.all(g1 <= 1e-15) and np.all(g1 >= dS1(d1, name) - 1e-13)
    # on the edge line each face gets exactly half of the plane integral
    e1, e2 = S2_grad(np.array([0.3, 1.7, 3.0]), 0.0, 0.0, name)
    np.testing.assert_allclose(e1, 0.5 * dS1(0.0, name), atol=1e-12)
    np.testing.assert_allclose(e2, 0.5 * dS1(0.0, name), atol=1e-12)
    # clamps: the ball inside B1 -> only plane 2 matters
    z1, z2 = S2_grad(1.0, -1.5, np.array([-0.3, 0.4]), name)
    assert np.all(z1 == 0.0)
    np.testing.assert_allclose(z2, dS1(np.array([-0.3, 0.4]), name), atol=0)


# ---------------------------------------------------------------------------------------------
# input handling
# ---------------------------------------------------------------------------------------------
def test_broadcasting_dtypes_units_and_kernel_objects():
    beta = np.array([[0.5], [1.5], [2.5]])
    d1 = np.array([-0.3, 0.0, 0.2, 0.7], dtype=np.float32)
    s = S2(beta, d1, np.float32(-0.1))
    assert s.shape == (3, 4) and s.dtype == np.float64
    np.testing.assert_allclose(s, S2(beta, d1.astype(np.float64), -0.1), atol=0)
    h = 0.037
    d1 = d1.astype(np.float64)
    np.testing.assert_allclose(S2(beta, d1 * h, -0.1 * h, "wendland", h), S2(beta, d1, -0.1, "wendland"),
                               rtol=0, atol=1e-14)
    g = S2_grad(beta, d1 * h, -0.1 * h, "cubic", h)
    np.testing.assert_allclose(g[0] * h, S2_grad(beta, d1, -0.1, "cubic")[0], rtol=0, atol=1e-13)
    assert np.ndim(S2(1.0, 0.1, 0.2)) == 0
    assert float(S2(1.0, 0.1, 0.2, kernels.get("cubic"))) == float(S2(1.0, 0.1, 0.2, "cubic"))
    assert S2(np.zeros(0), np.zeros(0), np.zeros(0)).shape == (0,)


@pytest.mark.parametrize(
    "call",
    [
        lambda: S2(3.5, 0.1, 0.1),
        lambda: S2(-0.1, 0.1, 0.1),
        lambda: S2(np.nan, 0.1, 0.1),
        lambda: S2(1.0, np.nan, 0.1),
        lambda: S2(1.0, 0.1, 0.1, "gauss"),
        lambda: S2(1.0, 0.1, 0.1, h=0.0),
        lambda: S1(0.1, h=-1.0),
        lambda: S1([0.1, np.nan]),
        lambda: S2_grad(4.0, 0.1, 0.1),
    ],
)
def test_bad_input_is_refused(call):
    with pytest.raises(SphprepError) as err:
        call()
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------------------------------------
# ExactBlocks
# ---------------------------------------------------------------------------------------------
def _corner_scene():
    """A Scene-like unit cube obstacle (fluid outside), only the attributes ExactBlocks reads.

    Facets: 0 x=0, 1 y=0, 2 z=0, 3 x=1, 4 y=1, 5 z=1; shared vertex 0 at the origin with
    its edges along +x, +y, +z (stored with the far end first for one of them).
    """
    facet_normal = np.array([[-1, 0, 0], [0, -1, 0], [0, 0, -1], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    edge_points = np.array([[[0, 0, 0], [1, 0, 0]], [[0, 1, 0], [0, 0, 0]], [[0, 0, 0], [0, 0, 1]]], float)
    edge_vertices = np.array([[0, 1], [3, 0], [0, 4]])
    return SimpleNamespace(
        edge_beta=np.full(3, np.pi / 2),
        edge_facets=np.array([[1, 2], [0, 2], [0, 1]]),
        edge_points=edge_points,
        edge_vertices=edge_vertices,
        facet_normal=facet_normal,
        vertex_index=np.array([0]),
        vertex_position=np.zeros((1, 3)),
        vertex_offsets=np.array([0, 3]),
        # cyclic order: rotating r_k to r_{k+1} counter-clockwise about n_{f_k} sweeps f_k
        vertex_edges=np.array([0, 2, 1]),  # +x, +z, +y
        vertex_facets=np.array([1, 0, 2]),  # y=0 (between +x, +z), x=0 (+z, +y), z=0 (+y, +x)
    )


def test_exact_blocks_plane_edge_and_support():
    sc = _corner_scene()
    blocks = ExactBlocks(sc, "wendland", h=0.5)
    assert blocks.kernel == "wendland" and blocks.h == 0.5
    np.testing.assert_array_equal(blocks.vertex_support, [1.0])
    d = np.array([-0.2, 0.1, 0.7])
    v, g = blocks.plane(d)
    np.testing.assert_array_equal(v, S1(d, "wendland", 0.5))
    np.testing.assert_array_equal(g, dS1(d, "wendland", 0.5))
    ids = np.array([0, 2, 1])
    v, g1, g2 = blocks.edge(ids, d, d[::-1])
    np.testing.assert_array_equal(v, S2(np.pi / 2, d, d[::-1], "wendland", 0.5))
    np.testing.assert_array_equal(g1, S2_grad(np.pi / 2, d, d[::-1], "wendland", 0.5)[0])
    assert ExactBlocks(sc, vertex_support=0.0).vertex_support.tolist() == [0.0]
    with pytest.raises(SphprepError):
        ExactBlocks(sc, vertex_support=[1.0, 2.0])
    with pytest.raises(SphprepError):
        blocks.edge([3], [0.1], [0.1])


def test_exact_blocks_cone_passes_the_vertex_shape(monkeypatch):
    sc = _corner_scene()
    seen = {}

    def fake_value(points, apex, rays, normals, kernel, h):
        seen.update(points=points, apex=apex, rays=rays, normals=normals, kernel=kernel, h=h)
        return np.full(len(points), 0.125)

    def fake_grad(points, apex, rays, normals, kernel, h):
        return np.zeros((len(points), 3))

    monkeypatch.setattr(integrals, "cone_solid", fake_value)
    monkeypatch.setattr(integrals, "cone_solid_grad", fake_grad)
    blocks = ExactBlocks(sc, "poly6", h=2.0)
    pts = np.array([[0.1, 0.2, 0.3], [-0.1, 0.0, 0.5]])
    value, grad = blocks.cone([0, 0], pts)
    np.testing.assert_array_equal(value, [0.125, 0.125])
    assert grad.shape == (2, 3)
    np.testing.assert_array_equal(seen["apex"], [0, 0, 0])
    np.testing.assert_allclose(seen["rays"], [[1, 0, 0], [0, 0, 1], [0, 1, 0]])
    np.testing.assert_allclose(seen["normals"], [[0, -1, 0], [-1, 0, 0], [0, 0, -1]])
    assert seen["h"] == 2.0 and kernels.get(seen["kernel"]).name == "poly6"
    # the orientation contract: rotating r_k to r_{k+1} about n_{f_k} is counter-clockwise
    r, n = seen["rays"], seen["normals"]
    for k in range(3):
        assert np.dot(np.cross(r[k], r[(k + 1) % 3]), n[k]) > 0
    with pytest.raises(SphprepError):
        blocks.cone([0], pts)


def test_exact_blocks_cone_with_the_real_cone_module():
    blocks = ExactBlocks(_corner_scene(), "poly6", h=1.0)
    # at the apex of an orthogonal corner the solid octant holds 1/8 of the ball; farther than h
    # from the third face it is the wedge of the other two (S2), outside one face only S1 of it
    value, grad = blocks.cone([0, 0, 0], np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 2.0], [2.0, 2.0, -0.3]]))
    assert value[0] == pytest.approx(0.125, abs=1e-9)
    assert value[1] == pytest.approx(float(S2(np.pi / 2, -0.5, -0.5)), abs=1e-9)
    assert value[2] == pytest.approx(float(S1(0.3)), abs=1e-9)
