"""SPH smoothing kernels with support radius h: W, dW/dr, the radial moment F and the line integral K2.

All kernels are radially symmetric, vanish for r >= h, and integrate to 1 over
the ball of radius h (DESIGN §1).  Every function takes arrays and an ``h``
(default 1, so results are in units of h) and returns float64 arrays.

- ``W(r, h)``: the kernel.
- ``dW(r, h)``: dW/dr.
- ``F(r, h) = ∫_0^r W(s) s^2 ds`` (closed form; constant F(h) = 1/(4π) beyond h).
  F drives the divergence-theorem reference: div(F(r) r̂ / r^2) = W.
- ``K2(rho, h) = ∫ W(sqrt(rho^2 + z^2)) dz`` over the whole line: the kernel
  integrated along a line at distance rho, used for the 2D wedge integrals.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import SphprepError

ArrayLike = "np.ndarray | float"


def _as_q(r, h):
    r = np.abs(np.asarray(r, dtype=np.float64))
    return r, r / h


@dataclass(frozen=True)
class Kernel:
    """One smoothing kernel; see the module docstring for what each method returns."""

    name: str
    _w: Callable  # (q) -> W * h^3
    _dw: Callable  # (q) -> dW/dr * h^4
    _f: Callable  # (q) -> F(r) (dimensionless)
    _k2: Callable  # (rho_over_h) -> K2 * h^2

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

    @property
    def F_h(self) -> float:
        """F at the support radius; 1/(4π) for a normalised kernel."""
        return float(self._f(np.float64(1.0)))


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
    # ∫_{-L}^{L} (a - z^2)^3 dz = (32/35) a^(7/2), a = 1 - q^2
    a = np.maximum(1.0 - q * q, 0.0)
    return _C_POLY6 * (32.0 / 35.0) * a**3 * np.sqrt(a)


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


# ---- Wendland C2 (3D): 21/(2 pi h^3) (1-q)^4 (1+4q) --------------------------------------
_C_WENDLAND = 21.0 / (2.0 * np.pi)


def _wendland_w(q):
    return _C_WENDLAND * (1.0 - q) ** 4 * (1.0 + 4.0 * q)


def _wendland_dw(q):
    return -20.0 * _C_WENDLAND * q * (1.0 - q) ** 3


def _wendland_f(q):
    return _C_WENDLAND * (q**3 / 3.0 - 2.0 * q**5 + (10.0 / 3.0) * q**6 - (15.0 / 7.0) * q**7 + 0.5 * q**8)


def _k2_placeholder(q):  # replaced by closed forms in K2 work (issue 3)
    raise NotImplementedError("K2 for this kernel is not implemented yet")


KERNELS: dict[str, Kernel] = {
    "poly6": Kernel("poly6", _poly6_w, _poly6_dw, _poly6_f, _poly6_k2),
    "cubic": Kernel("cubic", _cubic_w, _cubic_dw, _cubic_f, _k2_placeholder),
    "wendland": Kernel("wendland", _wendland_w, _wendland_dw, _wendland_f, _k2_placeholder),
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
