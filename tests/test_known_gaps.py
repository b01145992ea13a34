"""Known gaps: cases the runtime gets wrong today, each marked ``xfail(strict=True)`` so that a fix
turns it into a failure that asks for the mark to go (and the test to join the others).

Truth: the exact reference (``sphprep.exact.reference``).
"""
from __future__ import annotations

import numpy as np
import pytest

from sphprep.exact import reference
from sphprep.facade import boundary_for
from sphprep.prep.scene import prepare_mesh

# a plate 0.176 h thick (a fuzz run's seed 174), and a particle 1.04e-11 h from one of its corners,
# just beyond the surface tolerance tau (1e-11 h), on the fluid side
PLATE_V = np.array([
    [0.20193629902172427, -0.551803350720354, -0.1732145049374714],
    [0.16185691671839686, -0.5540977761999125, -0.20505234543954923],
    [0.396715565487348, 0.061986579673014186, -0.4626477012695831],
    [0.35663618318402057, 0.05969215419345575, -0.49448554177166093],
    [-0.35663618318402057, -0.05969215419345575, 0.49448554177166093],
    [-0.396715565487348, -0.061986579673014186, 0.4626477012695831],
    [-0.16185691671839686, 0.5540977761999125, 0.20505234543954923],
    [-0.20193629902172427, 0.551803350720354, 0.1732145049374714]])
PLATE_F = np.array([
    [1, 3, 0],
    [4, 1, 0],
    [0, 3, 2],
    [2, 4, 0],
    [1, 7, 3],
    [5, 1, 4],
    [5, 7, 1],
    [3, 7, 2],
    [6, 4, 2],
    [2, 7, 6],
    [6, 5, 4],
    [7, 5, 6]])
PLATE_H = 0.29156983270171344
PLATE_X = np.array([[-0.3967155654897059, -0.0619865796730466, 0.4626477012676524]])


@pytest.mark.xfail(strict=True, reason="exact path 1e-11 to 1e-9 h from a thin plate's corner: the far sheet's "
                   "in-plane offsets lose digits (off by 3e-6 at 1e-11 h, 3e-7 at 1e-10 h, 1e-9 at 1e-8 h)")
def test_exact_path_next_to_a_thin_plate_corner():
    """The far sheet's triangles see the particle's foot within ~1e-11 h of their corner, 0.18 h below:
    their in-plane offsets are differences of 0.18 h vectors, good to 4e-17 absolute, and the angles
    built from them carry ~4e-17 / s (s the particle's distance from the corner, units of h)."""
    sc = prepare_mesh((PLATE_V, PLATE_F), fluid="outside", h=PLATE_H, kernel="cubic")
    got = boundary_for(sc).evaluate(PLATE_X, diagnostics=True)
    want = reference.gamma(sc, PLATE_X, PLATE_H, kernel="cubic")
    assert got.diagnostics["path"][0] == 2
    assert np.abs(got.gamma - want).max() < 1e-9
