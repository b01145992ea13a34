"""Kernels against independent truth: docs/method.md §1 formulas re-typed here, scipy quadrature, finite differences."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.integrate import IntegrationWarning, quad

from sphprep.exact import kernels
from sphprep.errors import SphprepError

NAMES = ["poly6", "cubic", "wendland"]

# ---- docs/method.md §1, typed independently of sphprep.exact.kernels; w(r, 1 - r) with 1 - r passed exactly ----
_C6 = 315.0 / (64.0 * np.pi)
_KC = 8.0 / np.pi
_CW = 21.0 / (2.0 * np.pi)


def design_w(name: str, r: float, one_minus_r: float | None = None) -> float:
    """W(r, h=1) as docs/method.md §1 writes it; ``one_minus_r`` (exact 1 - r) keeps relative accuracy at r -> 1."""
    om = 1.0 - r if one_minus_r is None else one_minus_r
    if r >= 1.0:
        return 0.0
    if name == "poly6":
        return _C6 * (om * (1.0 + r)) ** 3
    if name == "cubic":
        return _KC * (6 * r**3 - 6 * r**2 + 1) if r <= 0.5 else 2 * _KC * om**3
    return _CW * om**4 * (1 + 4 * r)


def _quad(f, a, b, points=None, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IntegrationWarning)
        return quad(f, a, b, points=points, epsabs=kw.pop("epsabs", 0.0), epsrel=kw.pop("epsrel", 1.2e-14),
                    limit=200, **kw)[0]


def k2_quad(name: str, rho: float) -> float:
    """K2 = 2 ∫_rho^1 W(r) r / sqrt(r^2 - rho^2) dr with r = rho + (1 - rho) u, weight u^(-1/2) (QAWS)."""
    if rho == 0.0:
        return 2.0 * _quad(lambda r: design_w(name, r), 0.0, 1.0, points=[0.5])
    delta = 1.0 - rho

    def f(u):  # times u^(-1/2)
        r = rho + delta * u
        return design_w(name, r, delta * (1.0 - u)) * r * delta / np.sqrt(delta * (2.0 * rho + delta * u))

    cut = (0.5 - rho) / delta if (name == "cubic" and rho < 0.5) else None
    if cut is None:
        return 2.0 * _quad(f, 0.0, 1.0, weight="alg", wvar=(-0.5, 0.0))
    return 2.0 * (_quad(f, 0.0, cut, weight="alg", wvar=(-0.5, 0.0)) + _quad(lambda u: f(u) / np.sqrt(u), cut, 1.0))


@pytest.mark.parametrize("name", NAMES)
def test_w_matches_design_and_vanishes_outside(name):
    k = kernels.get(name)
    r = np.linspace(0.0, 1.3, 263)
    expect = np.array([design_w(name, x) for x in r])
    np.testing.assert_allclose(k.W(r), expect, rtol=1e-13, atol=1e-15)
    assert np.all(k.W(np.array([1.0, 1.5, 10.0])) == 0.0)
    h = 0.37  # W(r, h) = W(r/h, 1) / h^3
    np.testing.assert_allclose(k.W(r * h, h), expect / h**3, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("h", [1.0, 0.37])
def test_normalised_over_the_ball(name, h):
    # 4π ∫_0^h W r^2 dr by adaptive quadrature (split at cubic's h/2)
    k = kernels.get(name)
    total = 4 * np.pi * _quad(lambda r: float(k.W(r, h)) * r * r, 0.0, h, points=[0.5 * h])
    assert abs(total - 1.0) < 1e-13
    assert abs(4 * np.pi * k.F_h - 1.0) < 1e-13


@pytest.mark.parametrize("name", NAMES)
def test_normalised_by_3d_cartesian_quadrature(name):
    # a genuinely 3D check: tensor Gauss-Legendre over the cube [-1, 1]^3 split at the planes ±1/2, 0
    k = kernels.get(name)
    x, w = np.polynomial.legendre.leggauss(40)
    edges = [-1.0, -0.5, 0.0, 0.5, 1.0]
    nodes = np.concatenate([(a + b) / 2 + (b - a) / 2 * x for a, b in zip(edges[:-1], edges[1:])])
    weights = np.concatenate([(b - a) / 2 * w for a, b in zip(edges[:-1], edges[1:])])
    X, Y = np.meshgrid(nodes, nodes, indexing="ij")
    total = 0.0
    for z, wz in zip(nodes, weights):  # loop over one axis only to bound memory
        total += wz * np.einsum("i,j,ij->", weights, weights, k.W(np.sqrt(X**2 + Y**2 + z**2)))
    # the ball's surface cuts the tensor cells, so this converges only algebraically: stated 2e-4
    assert abs(total - 1.0) < 2e-4


@pytest.mark.parametrize("name", NAMES)
def test_dw_against_central_differences(name):
    k = kernels.get(name)
    r = np.concatenate([np.linspace(0.01, 0.49, 25), np.linspace(0.51, 0.99, 25)])
    step = 1e-6
    fd = (k.W(r + step) - k.W(r - step)) / (2 * step)
    np.testing.assert_allclose(k.dW(r), fd, rtol=0, atol=1e-7)
    h = 2.5
    np.testing.assert_allclose(k.dW(r * h, h), k.dW(r) / h**4, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("name", NAMES)
def test_f_against_quadrature(name):
    k = kernels.get(name)
    for r in [0.0, 1e-3, 0.2, 0.4999, 0.5, 0.5001, 0.73, 0.999, 1.0, 1.7]:
        ref = _quad(lambda s: design_w(name, s) * s * s, 0.0, min(r, 1.0), points=[0.5] if r > 0.5 else None)
        assert abs(float(k.F(r)) - ref) < 1e-15, (r, float(k.F(r)), ref)
    assert float(k.F(0.3 * 2.0, 2.0)) == pytest.approx(float(k.F(0.3)), abs=1e-16)


K2_RHOS = [0.0, 1e-14, 1e-9, 1e-5, 1e-3, 0.05, 0.2, 0.35, 0.4999999, 0.5, 0.5000001, 0.62, 0.8, 0.93,
           0.99, 0.999, 0.9999, 1 - 1e-6, 1 - 1e-9]


@pytest.mark.parametrize("name", NAMES)
def test_k2_against_quadrature_relative(name):
    k = kernels.get(name)
    rho = np.array(K2_RHOS)
    got = k.K2(rho)
    ref = np.array([k2_quad(name, x) for x in K2_RHOS])
    np.testing.assert_allclose(got, ref, rtol=1e-13, atol=0)
    # scaling with h (away from rho -> h, where rounding rho*h/h alone changes 1 - rho), float32 input,
    # zero beyond the support
    h = 0.6
    inner = rho <= 0.9
    np.testing.assert_allclose(k.K2(rho[inner] * h, h), ref[inner] / h**2, rtol=1e-13)
    assert k.K2(np.float32(0.25)).dtype == np.float64
    assert np.all(k.K2(np.array([1.0, 1.2])) == 0.0)


@pytest.mark.parametrize("name", NAMES)
def test_k2_integrates_to_one_over_the_disk(name):
    # 2π ∫_0^1 K2(s) s ds = ∫_ball W = 1 (quadrature of the implemented K2)
    k = kernels.get(name)
    total = 2 * np.pi * _quad(lambda s: float(k.K2(s)) * s, 0.0, 1.0, points=[0.5])
    assert abs(total - 1.0) < 1e-13


@pytest.mark.parametrize("name", NAMES)
def test_g_and_g_tail_against_quadrature(name):
    # reference K2 values from the independent quadrature above, integrated again by quad
    k = kernels.get(name)
    for t in [0.0, 1e-7, 0.15, 0.4999, 0.5, 0.5001, 0.8, 0.999]:
        ref = _quad(lambda s: k2_quad(name, s) * s, t, 1.0, points=[0.5] if t < 0.5 else None, epsrel=1e-12)
        assert abs(float(k.G_tail(t)) - ref) < 2e-14, (t, float(k.G_tail(t)), ref)
        assert abs(float(k.G(t)) + ref - 1 / (2 * np.pi)) < 2e-14
    assert float(k.G_tail(1.0)) == 0.0 and float(k.G_tail(3.0)) == 0.0
    assert float(k.G(2.0)) == pytest.approx(1 / (2 * np.pi), abs=1e-15)


@pytest.mark.parametrize("name", NAMES)
def test_k1_and_k1_tail_against_quadrature(name):
    k = kernels.get(name)
    for d in [0.0, 0.1, 0.4999, 0.5, 0.77, 0.999, 1.0]:
        k1_ref = 2 * np.pi * _quad(lambda r: design_w(name, r) * r, d, 1.0, points=[0.5] if d < 0.5 else None)
        tail_ref = _quad(lambda z: 2 * np.pi * _quad(lambda r: design_w(name, r) * r, z, 1.0,
                                                      points=[0.5] if z < 0.5 else None),
                         d, 1.0, points=[0.5] if d < 0.5 else None, epsrel=1e-13)
        assert abs(float(k.K1(d)) - k1_ref) < 2e-14 * max(k1_ref, 1.0)
        assert abs(float(k.K1(-d)) - k1_ref) < 2e-14 * max(k1_ref, 1.0)  # even in d
        assert abs(float(k.K1_tail(d)) - tail_ref) < 1e-14
    assert float(k.K1_tail(0.0)) == pytest.approx(0.5, abs=1e-14)
    assert float(k.K1(0.2 * 3.0, 3.0)) == pytest.approx(float(k.K1(0.2)) / 3.0, rel=1e-14)


def test_get_names_and_errors():
    assert kernels.get().name == kernels.DEFAULT_KERNEL == "poly6"
    assert kernels.get("Cubic").name == "cubic"
    k = kernels.get("wendland")
    assert kernels.get(k) is k
    with pytest.raises(SphprepError) as err:
        kernels.get("gaussian")
    msg = str(err.value)
    assert "gaussian" in msg and all(n in msg for n in NAMES) and "\n" not in msg


def test_breaks():
    assert kernels.get("cubic").breaks == (0.5,)
    assert kernels.get("poly6").breaks == () and kernels.get("wendland").breaks == ()
