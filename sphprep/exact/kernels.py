"""SPH smoothing kernels with support radius h, and their closed-form line, plane and radial integrals.

All kernels are radially symmetric, vanish for r >= h, and integrate to 1 over
the ball of radius h (docs/method.md §1).  Every function takes arrays and an ``h``
(default 1, so results are in units of h) and returns float64 arrays.

- ``W(r, h)``: the kernel; ``dW(r, h)``: dW/dr.
- ``F(r, h) = ∫_0^r W(s) s^2 ds`` (closed form; constant F(h) = 1/(4π) beyond h).
  F drives the divergence-theorem reference: div(F(r) r̂ / r^2) = W.
- ``K2(rho, h) = ∫ W(sqrt(rho^2 + z^2)) dz`` over the whole line: the kernel
  integrated along a line at distance rho (a 2D kernel), used for wedge integrals.
- ``G(t, h) = ∫_0^t K2(s) s ds`` and ``G_tail(t, h) = ∫_t^h K2(s) s ds``
  (closed forms; ``G(h) = 1/(2π)``), the radial antiderivatives of K2 that turn
  2D region integrals of K2 into boundary integrals.
- ``K1(d, h)``: W integrated over a whole plane at distance d (a 1D kernel,
  ``= -dS1/dd``), and ``K1_tail(d, h) = ∫_|d|^h K1`` (the fraction of the ball
  beyond a plane at distance |d|).  Both closed-form polynomials.

Every kernel is stored as a piecewise polynomial in q = r/h (``Kernel.pieces``);
K2, G_tail, K1 and K1_tail are derived from those coefficients with the exact
line moments M_k(t, Z) = ∫_0^Z (t^2 + z^2)^(k/2) dz (odd k bring in asinh).
Those closed forms are accurate to ~1e-14 *absolute*; near rho -> h, where K2
vanishes like (1 - rho/h)^(p + 1/2), the expanded polynomials cancel, so
``K2`` switches for rho >= h/2 to a 24-node Gauss-Legendre rule on the factored
last piece (1 - q)^p P(q), which keeps 5e-15 *relative* accuracy (measured
against scipy quadrature up to rho = h (1 - 1e-9); poly6's K2 is a single exact
power and needs no switch).  K1 and K1_tail are expanded about each piece's
upper end, so they keep relative accuracy at the support edge too.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from sphprep.errors import SphprepError

ArrayLike = "np.ndarray | float"


def _as_q(r, h):
    r = np.abs(np.asarray(r, dtype=np.float64))
    return r, r / h


def _horner(coeffs, q):
    """Polynomial with ascending coefficients evaluated at q."""
    out = np.zeros_like(q) + coeffs[-1]
    for c in coeffs[-2::-1]:
        out = out * q + c
    return out


def _line_moments(t, r, kmax):
    """M_k(t, Z) = ∫_0^Z (t^2 + z^2)^(k/2) dz, Z = sqrt(r^2 - t^2), for k = 0..kmax (list); t >= 0.

    Recursion (k+1) M_k = Z r^k + k t^2 M_{k-2} (at z = Z, sqrt(t^2 + Z^2) = r), M_0 = Z,
    M_{-1} = asinh(Z/t); the recursion only adds positive terms.  All M_k vanish for t >= r.
    """
    t2 = t * t
    Z = np.sqrt(np.maximum(r * r - t2, 0.0))
    if np.all(t > 0.0):
        t2_asinh = t2 * np.arcsinh(Z / t)
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            t2_asinh = np.where(t > 0.0, t2 * np.arcsinh(Z / np.where(t > 0.0, t, 1.0)), 0.0)
    M = [Z, 0.5 * (Z * r + t2_asinh)]
    for k in range(2, kmax + 1):
        M.append((Z * r**k + k * t2 * M[k - 2]) / (k + 1))
    return M[: kmax + 1]


@dataclass(frozen=True)
class Kernel:
    """One smoothing kernel; see the module docstring for what each method returns.

    ``pieces``: ((q_lo, q_hi, coeffs ascending in q), ...) covering [0, 1], with
    W = coeffs(q) / h^3 on each piece.  ``tail``: (p, P) with the last piece
    equal to (1 - q)^p P(q) (P ascending coefficients), used for accurate K2
    near the support edge.  ``breaks`` (property): interior piece boundaries in
    q where W is not analytic (quadratures split there).  ``_g_tail`` and
    ``_k2_closed`` optionally replace the generic piecewise closed forms by
    simpler exact ones (poly6).  The ``*_q`` methods work on q in [0, 1] without
    clipping or unit conversion, for hot paths.
    """

    name: str
    _w: Callable  # (q) -> W * h^3
    _dw: Callable  # (q) -> dW/dr * h^4
    _f: Callable  # (q) -> F(r) (dimensionless)
    _k2: Callable  # (rho_over_h) -> K2 * h^2
    pieces: tuple = field(default=())
    tail: tuple = field(default=())
    _g_tail: Callable | None = None  # (q) -> G_tail (dimensionless); default from pieces
    _k2_closed: Callable | None = None  # (q) -> K2 * h^2, fast closed form; default from pieces

    def W(self, r, h: float = 1.0) -> np.ndarray:
        _, q = _as_q(r, h)
        return np.where(q < 1.0, self._w(np.minimum(q, 1.0)), 0.0) / h**3

    def dW(self, r, h: float = 1.0) -> np.ndarray:
        _, q = _as_q(r, h)
        return np.where(q < 1.0, self._dw(np.minimum(q, 1.0)), 0.0) / h**4

    def F(self, r, h: float = 1.0) -> np.ndarray:
        _, q = _as_q(r, h)
        return self._f(np.minimum(q, 1.0))

    def K2(self, rho, h: float = 1.0) -> np.ndarray:
        _, q = _as_q(rho, h)
        return np.where(q < 1.0, self._k2(np.minimum(q, 1.0)), 0.0) / h**2

    def G(self, t, h: float = 1.0) -> np.ndarray:
        """∫_0^t K2(s) s ds (dimensionless); 1/(2π) for t >= h."""
        return 2.0 * self.F_h - self.G_tail(t, h)

    def G_tail(self, t, h: float = 1.0) -> np.ndarray:
        """∫_t^h K2(s) s ds = 2 ∫_t^h W(r) r sqrt(r^2 - t^2) dr (dimensionless); 0 for t >= h."""
        _, q = _as_q(t, h)
        return np.where(q < 1.0, self.g_tail_q(np.minimum(q, 1.0)), 0.0)

    def K1(self, d, h: float = 1.0) -> np.ndarray:
        """W integrated over a whole plane at distance |d|: 2π ∫_|d|^h W(r) r dr (units 1/h)."""
        _, q = _as_q(d, h)
        return self.k1_q(np.minimum(q, 1.0)) / h

    def K1_tail(self, d, h: float = 1.0) -> np.ndarray:
        """∫_|d|^h K1(z) dz: the part of the ball beyond a plane at distance |d| (dimensionless)."""
        _, q = _as_q(d, h)
        return self.k1_tail_q(np.minimum(q, 1.0))

    @property
    def F_h(self) -> float:
        """F at the support radius; 1/(4π) for a normalised kernel."""
        return float(self._f(np.float64(1.0)))

    @property
    def breaks(self) -> tuple:
        """Interior piece boundaries in q (where W is not analytic)."""
        return tuple(p[1] for p in self.pieces[:-1])

    # ---- dimensionless workers on q in [0, 1] (no clipping; used by the hot paths) ----
    def k2_closed_q(self, q: np.ndarray) -> np.ndarray:
        """K2 * h^2 from the piecewise closed form (absolute accuracy ~1e-15), q in [0, 1]."""
        q = np.asarray(q, dtype=np.float64)
        if self._k2_closed is not None:
            return self._k2_closed(q)
        return _k2_from_pieces(self.pieces, q)

    def k2_and_g_tail_q(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K2 * h^2, G_tail) on q in [0, 1] from one set of line moments (closed forms)."""
        q = np.asarray(q, dtype=np.float64)
        if self._k2_closed is not None and self._g_tail is not None:
            return self._k2_closed(q), self._g_tail(q)
        return _k2_g_tail_from_pieces(self.pieces, q, True, True)

    def g_tail_q(self, q: np.ndarray) -> np.ndarray:
        """G_tail on q in [0, 1] (closed form, absolute accuracy ~1e-15)."""
        q = np.asarray(q, dtype=np.float64)
        if self._g_tail is not None:
            return self._g_tail(q)
        return _k2_g_tail_from_pieces(self.pieces, q, False, True)[1]

    def k1_q(self, q: np.ndarray) -> np.ndarray:
        """K1 * h on q in [0, 1] (closed-form polynomial)."""
        q = np.asarray(q, dtype=np.float64)
        out = np.zeros_like(q)
        for lo, hi, c in self.pieces:
            e = _radial_moment_coeffs(tuple(c), float(hi))
            X = hi - np.clip(q, lo, hi)
            out += X * _horner(e / np.arange(1, e.size + 1), X)
        return 2.0 * np.pi * out

    def k1_tail_q(self, q: np.ndarray) -> np.ndarray:
        """K1_tail on q in [0, 1] (closed-form polynomial)."""
        q = np.asarray(q, dtype=np.float64)
        out = np.zeros_like(q)
        for lo, hi, c in self.pieces:
            e = _radial_moment_coeffs(tuple(c), float(hi))
            j = np.arange(e.size)
            a = np.clip(q, lo, hi)
            X = hi - a
            # ∫_a^hi w r (r - q) dr = ∫_a^hi w r (r - a) dr + (a - q) ∫_a^hi w r dr, both sums of
            # non-cancelling powers of X = hi - a
            out += X * X * _horner(e / ((j + 1) * (j + 2)), X) + (a - q) * X * _horner(e / (j + 1), X)
        return 2.0 * np.pi * out


@functools.lru_cache(maxsize=None)
def _radial_moment_coeffs(coeffs: tuple, hi: float) -> np.ndarray:
    """Coefficients e_j of w(r) r = sum_j e_j (hi - r)^j (w given by ascending coeffs in r).

    Expanding about the piece's upper end keeps K1 and K1_tail free of cancellation where
    they are small (the support edge).
    """
    wr = np.polynomial.Polynomial(np.concatenate([[0.0], np.asarray(coeffs, dtype=np.float64)]))  # w(r) r
    e = wr(np.polynomial.Polynomial([hi, -1.0])).coef  # substitute r = hi - x
    e.setflags(write=False)
    return e


def _piece_moments(pieces, q, extra):
    """Line moments at every piece radius: list over radii r_j of lists M_k(q, sqrt(r_j^2 - q^2))."""
    kmax = max(len(c) for _, _, c in pieces) - 1 + extra
    radii = [pieces[0][0]] + [hi for _, hi, _ in pieces]
    return [None if r == 0.0 else _line_moments(q, r, kmax) for r in radii]  # None: all moments vanish


def _k2_g_tail_from_pieces(pieces, q, want_k2: bool, want_g_tail: bool):
    """(K2, G_tail) (either may be None) from the piecewise polynomial, sharing the line moments.

    K2 = 2 ∫_0^Z W dz and G_tail = 2 ∫_0^Z W z^2 dz (z^2 (q^2+z^2)^(k/2) gives M_{k+2} - q^2 M_k).
    """
    q = np.asarray(q, dtype=np.float64)
    moments = _piece_moments(pieces, q, 2 if want_g_tail else 0)
    q2 = q * q
    k2 = np.zeros_like(q) if want_k2 else None
    g_tail = np.zeros_like(q) if want_g_tail else None
    for i, (_, _, c) in enumerate(pieces):
        lo, hi = moments[i], moments[i + 1]
        for k, ck in enumerate(c):
            if want_k2:
                k2 += ck * (hi[k] - (lo[k] if lo is not None else 0.0))
            if want_g_tail:
                n_hi = hi[k + 2] - q2 * hi[k]
                n_lo = (lo[k + 2] - q2 * lo[k]) if lo is not None else 0.0
                g_tail += ck * (n_hi - n_lo)
    return (2.0 * k2 if want_k2 else None), (2.0 * g_tail if want_g_tail else None)


def _k2_from_pieces(pieces, q):
    return _k2_g_tail_from_pieces(pieces, q, True, False)[0]


# Gauss-Legendre nodes for the tail K2 rule: the integrand in x = z / sqrt(1 - rho^2) is analytic
# except branch points at x = ±i rho / sqrt(1 - rho^2) (|.| >= 0.577 for rho >= 1/2), so 2*24
# nodes reach ~1e-16 relative (Bernstein ellipse parameter >= 1.73).
_TAIL_X, _TAIL_WX = np.polynomial.legendre.leggauss(48)
_TAIL_WX = _TAIL_WX[_TAIL_X > 0]
_TAIL_X = _TAIL_X[_TAIL_X > 0]
#: K2 uses the tail rule for rho/h at or above this (and above the last piece's start).
K2_TAIL_SWITCH = 0.5


def _k2_tail_quadrature(tail, q):
    """K2 on the last piece (1 - q)^p P(q) by Gauss-Legendre in x = z/L, L^2 = 1 - q^2, keeping 1 - r exact."""
    p, P = tail
    L2 = ((1.0 - q) * (1.0 + q))[..., None]
    x2 = _TAIL_X**2
    r = np.sqrt(q[..., None] ** 2 + L2 * x2)
    one_minus_r = L2 * (1.0 - x2) / (1.0 + r)
    vals = one_minus_r**p * _horner(P, r)
    return 2.0 * np.sqrt(L2[..., 0]) * (vals @ _TAIL_WX)


def _make_k2(pieces, tail):
    q_switch = max(K2_TAIL_SWITCH, pieces[-1][0])

    def k2(q):
        q = np.asarray(q, dtype=np.float64)
        out = _k2_from_pieces(pieces, q)
        near = q >= q_switch
        if np.any(near):
            out = np.array(out, copy=True)
            out[near] = _k2_tail_quadrature(tail, q[near])
        return out

    return k2


# ---- poly6 (Müller et al. 2003): 315/(64 pi h^9) (h^2 - r^2)^3 -------------------------
_C_POLY6 = 315.0 / (64.0 * np.pi)


def _poly6_w(q):
    return _C_POLY6 * (1.0 - q * q) ** 3


def _poly6_dw(q):
    return -6.0 * _C_POLY6 * q * (1.0 - q * q) ** 2


def _poly6_f(q):
    q2 = q * q
    return _C_POLY6 * q2 * q * (1.0 / 3.0 - q2 * (3.0 / 5.0 - q2 * (3.0 / 7.0 - q2 / 9.0)))


def _poly6_k2(q):
    # ∫_{-L}^{L} (a - z^2)^3 dz = (32/35) a^(7/2), a = 1 - q^2 (factored: relative accuracy near q = 1)
    a = np.maximum((1.0 - q) * (1.0 + q), 0.0)
    return _C_POLY6 * (32.0 / 35.0) * a**3 * np.sqrt(a)


def _poly6_g_tail(q):
    # 2 C ∫_q^1 (1 - r^2)^3 r sqrt(r^2 - q^2) dr = C B(3/2, 4) a^(9/2) = a^(9/2) / (2π), a = 1 - q^2
    a = np.maximum((1.0 - q) * (1.0 + q), 0.0)
    return a**4 * np.sqrt(a) / (2.0 * np.pi)


_POLY6_PIECES = ((0.0, 1.0, tuple(_C_POLY6 * np.array([1.0, 0.0, -3.0, 0.0, 3.0, 0.0, -1.0]))),)
_POLY6_TAIL = (3, tuple(_C_POLY6 * np.array([1.0, 3.0, 3.0, 1.0])))  # (1-q^2)^3 = (1-q)^3 (1+q)^3

# ---- cubic spline with support h: k = 8/(pi h^3) -----------------------------------------
_K_CUBIC = 8.0 / np.pi


def _cubic_w(q):
    return np.where(q <= 0.5, _K_CUBIC * (6.0 * q**3 - 6.0 * q**2 + 1.0), 2.0 * _K_CUBIC * (1.0 - q) ** 3)


def _cubic_dw(q):
    return np.where(q <= 0.5, _K_CUBIC * (18.0 * q**2 - 12.0 * q), -6.0 * _K_CUBIC * (1.0 - q) ** 2)


def _cubic_inner(q):
    return _K_CUBIC * (q**6 - 1.2 * q**5 + q**3 / 3.0)


def _cubic_outer(q):
    return 2.0 * _K_CUBIC * (q**3 / 3.0 - 0.75 * q**4 + 0.6 * q**5 - q**6 / 6.0)


def _cubic_f(q):
    return np.where(q <= 0.5, _cubic_inner(q), _cubic_inner(0.5) + _cubic_outer(q) - _cubic_outer(0.5))


_CUBIC_PIECES = (
    (0.0, 0.5, tuple(_K_CUBIC * np.array([1.0, 0.0, -6.0, 6.0]))),
    (0.5, 1.0, tuple(2.0 * _K_CUBIC * np.array([1.0, -3.0, 3.0, -1.0]))),
)
_CUBIC_TAIL = (3, (2.0 * _K_CUBIC,))

# ---- Wendland C2 (3D): 21/(2 pi h^3) (1-q)^4 (1+4q) --------------------------------------
_C_WENDLAND = 21.0 / (2.0 * np.pi)


def _wendland_w(q):
    return _C_WENDLAND * (1.0 - q) ** 4 * (1.0 + 4.0 * q)


def _wendland_dw(q):
    return -20.0 * _C_WENDLAND * q * (1.0 - q) ** 3


def _wendland_f(q):
    return _C_WENDLAND * (q**3 / 3.0 - 2.0 * q**5 + (10.0 / 3.0) * q**6 - (15.0 / 7.0) * q**7 + 0.5 * q**8)


# (1-q)^4 (1+4q) = 1 - 10 q^2 + 20 q^3 - 15 q^4 + 4 q^5
_WENDLAND_PIECES = ((0.0, 1.0, tuple(_C_WENDLAND * np.array([1.0, 0.0, -10.0, 20.0, -15.0, 4.0]))),)
_WENDLAND_TAIL = (4, (_C_WENDLAND, 4.0 * _C_WENDLAND))


KERNELS: dict[str, Kernel] = {
    "poly6": Kernel(
        "poly6", _poly6_w, _poly6_dw, _poly6_f, _poly6_k2, _POLY6_PIECES, _POLY6_TAIL, _poly6_g_tail, _poly6_k2
    ),
    "cubic": Kernel(
        "cubic", _cubic_w, _cubic_dw, _cubic_f, _make_k2(_CUBIC_PIECES, _CUBIC_TAIL), _CUBIC_PIECES, _CUBIC_TAIL
    ),
    "wendland": Kernel(
        "wendland",
        _wendland_w,
        _wendland_dw,
        _wendland_f,
        _make_k2(_WENDLAND_PIECES, _WENDLAND_TAIL),
        _WENDLAND_PIECES,
        _WENDLAND_TAIL,
    ),
}

#: The kernel used when none is named.
DEFAULT_KERNEL = "poly6"


def get(name: str | Kernel = DEFAULT_KERNEL) -> Kernel:
    """Return the kernel called ``name`` (or pass a Kernel through); unknown names are refused."""
    if isinstance(name, Kernel):
        return name
    try:
        return KERNELS[str(name).lower()]
    except KeyError:
        raise SphprepError(f"unknown kernel {name!r}; valid kernels: {', '.join(KERNELS)}") from None
