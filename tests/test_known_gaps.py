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

# a box less a rotated box (a fuzz run's seed 407): facet 3 (y = 0.399) is a strip 0.74 h wide between
# two convex edges, a 65-degree one (to facet 11) and a 25-degree knife (to facet 9), whose far facets
# converge under it; no shared vertex is within 2 h
KNIFE_V = np.array([
    [-0.49636948108673096, -0.3990996479988098, -0.3142504394054413],
    [-0.49636948108673096, -0.3990996479988098, 0.3142504394054413],
    [-0.49636948108673096, 0.3990996479988098, -0.3142504394054413],
    [-0.15357276797294617, 0.011518648825585842, -0.039263416081666946],
    [-0.49636948108673096, 0.3990996479988098, 0.3142504394054413],
    [0.2900049686431885, -0.23049946129322052, -0.3142504394054413],
    [0.3427400588989258, -0.25212931632995605, -0.3142504394054413],
    [0.49636948108673096, -0.3990996479988098, -0.3142504394054413],
    [0.49636948108673096, -0.25956791639328003, -0.059886232018470764],
    [0.49636948108673096, -0.3990996479988098, 0.3142504394054413],
    [0.49636948108673096, -0.17782555520534515, 0.3142504394054413],
    [0.005397788714617491, 0.3990996479988098, -0.12394315004348755],
    [0.039729245007038116, 0.3990996479988098, -0.14467845857143402],
    [0.49636948108673096, 0.029447071254253387, -0.3142504394054413],
    [0.49636948108673096, 0.17475515604019165, -0.3142504394054413],
    [0.3132634460926056, 0.2498580813407898, -0.3142504394054413],
    [0.49636948108673096, 0.3990996479988098, -0.3142504394054413],
    [0.059940457344055176, 0.0011805323883891106, 0.3142504394054413],
    [0.2770470082759857, 0.3990996479988098, 0.3142504394054413],
    [0.28418946266174316, 0.3990996479988098, 0.3142504394054413],
    [0.49636948108673096, 0.31207171082496643, 0.3142504394054413],
    [0.49636948108673096, 0.3990996479988098, 0.3142504394054413]])
KNIFE_F = np.array([
    [0, 7, 1],
    [0, 2, 7],
    [0, 1, 4],
    [0, 4, 2],
    [2, 4, 11],
    [2, 11, 12],
    [1, 18, 4],
    [1, 17, 18],
    [4, 18, 11],
    [2, 5, 7],
    [3, 6, 5],
    [3, 17, 6],
    [7, 5, 6],
    [7, 6, 13],
    [7, 13, 8],
    [7, 8, 9],
    [13, 6, 8],
    [17, 8, 6],
    [1, 7, 9],
    [1, 9, 17],
    [9, 8, 10],
    [10, 8, 17],
    [9, 10, 17],
    [3, 5, 11],
    [2, 15, 5],
    [5, 15, 11],
    [2, 12, 16],
    [2, 16, 15],
    [11, 15, 12],
    [15, 19, 12],
    [16, 14, 15],
    [15, 14, 19],
    [16, 12, 19],
    [16, 21, 14],
    [3, 18, 17],
    [3, 11, 18],
    [20, 19, 14],
    [21, 20, 14],
    [16, 19, 21],
    [21, 19, 20]])
KNIFE_H = 0.045639578542280346
KNIFE_X = np.array([
    [0.08166120529993043, 0.42057698979598945, -0.06057528899815286],
    [0.12118312046002619, 0.3787420951071284, -0.011726868096755298],
    [0.05271188523224665, 0.37166417216152237, -0.050506019747357314],
    [0.13901799245196134, 0.3990996479988098, 0.020561768787001666],
    [0.05596707728296641, 0.3990996479988098, -0.04237053183599247]])


@pytest.mark.xfail(strict=True, reason="table path on a strip between two converging convex edges: the net form "
                   "omits the region beyond both far facets (off by up to 0.18)")
def test_strip_between_a_knife_edge_and_a_converging_edge():
    """Particles near facet 3 see facets 3, 11 and 9 and edges 3-11 and 3-9: one sheet, nothing seen from
    behind that is not joined to the nearest facet, so the table path serves them with the pairwise net
    form, which lacks the part of the ball beyond both facet 11 and facet 9 (their planes cross within h).
    Measured: gamma 1.0 against 0.82 to 0.99."""
    sc = prepare_mesh((KNIFE_V, KNIFE_F), fluid="outside", h=KNIFE_H, kernel="poly6")
    got = boundary_for(sc).evaluate(KNIFE_X).gamma
    want = reference.gamma(sc, KNIFE_X, KNIFE_H, kernel="poly6")
    assert np.abs(got - want).max() < 1e-5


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
