"""A sheet whose facets the net form does not join pairwise: the table path must hand such particles to
the exact path where the region two unjoined facets both correct comes within h (algorithm.py,
``_unjoined_facets_interact``). Truth: the exact reference.
"""
from __future__ import annotations

import numpy as np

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


def test_strip_between_a_knife_edge_and_a_converging_edge():
    """Particles near facet 3 see facets 3, 11 and 9 and edges 3-11 and 3-9: one sheet, nothing seen from
    behind that is not joined to the nearest facet. The pairwise net form lacks the part of the ball
    beyond both facet 11 and facet 9, which comes within h of them (gamma 1.0 against 0.82 to 0.99 when
    the table path served them); they take the exact path."""
    sc = prepare_mesh((KNIFE_V, KNIFE_F), fluid="outside", h=KNIFE_H, kernel="poly6")
    got = boundary_for(sc).evaluate(KNIFE_X, diagnostics=True)
    want = reference.gamma(sc, KNIFE_X, KNIFE_H, kernel="poly6")
    assert np.all(got.diagnostics["path"] == 2)
    assert np.abs(got.gamma - want).max() < 1e-9



def test_band_of_the_knife_scene_matches_the_reference():
    """Random particles within h of the same scene's surface: every path within the tables' error."""
    import trimesh

    sc = prepare_mesh((KNIFE_V, KNIFE_F), fluid="outside", h=KNIFE_H, kernel="poly6")
    mesh = trimesh.Trimesh(KNIFE_V, KNIFE_F, process=False)
    rng = np.random.default_rng(11)
    p, face = trimesh.sample.sample_surface(mesh, 3000, seed=11)
    x = p + mesh.face_normals[face] * rng.uniform(-KNIFE_H, KNIFE_H, (len(p), 1)) \
        + rng.normal(scale=0.2 * KNIFE_H, size=p.shape)
    got = boundary_for(sc).evaluate(x, diagnostics=True)
    want = reference.gamma(sc, x, KNIFE_H, kernel="poly6")
    err = np.abs(got.gamma - want)
    exact = got.diagnostics["path"] == 2
    assert err.max() < 1e-5 and err[exact].max() < 1e-9
    assert 0.2 < np.mean(got.diagnostics["path"] == 1) < 0.95  # the tables still serve most of the band
