"""SPlisHSPlasH's maps as bench peers (``peers.SplishSplash``, the ``sphprep[peers]`` extra)."""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from sphprep.exact.reference import Reference
from sphprep.tools import bench, peers, scenes
from sphprep.tools.scenes import prepare

H = 0.1


@pytest.fixture(scope="module")
def box():
    specs, _ = scenes.standard_scenes(H, ["box-container"])
    return specs[0], prepare(specs[0], h=H)


def test_without_the_extra_the_bench_row_says_why(box, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(peers.importlib.util, "find_spec", lambda name: None if name == "pysplishsplash" else real(name))
    rows, notes = bench.run_scene(box[0], H, "cubic", 200, [peers.SplishSplash("density")], repeats=1, n_paths=1)
    assert rows == []
    assert any("splishsplash-density default res skipped: ImportError: pysplishsplash is not installed" in n and
               "pip install 'sphprep[peers]'" in n for n in notes), notes


@pytest.mark.skipif(importlib.util.find_spec("pysplishsplash") is None, reason="pysplishsplash is not installed")
def test_volume_maps_through_the_library(box):
    _, scene = box
    m = peers.SplishSplash("volume")
    m.setup(scene, H, "cubic")
    assert m.setup_seconds > 0 and m.memory_bytes() > 100_000  # a real map file was written
    assert m.info["kernel_id"] == 0 and abs(m.info["support"] - H) < 1e-6  # the cubic spline, support h
    x = np.array([[0.0, 0.0, 0.0],      # the centre: farther than h from every wall
                  [0.0, 0.0, -0.15 + 0.3 * H],  # 0.3 h above the floor
                  [0.0, 0.0, -0.15 + 0.6 * H]])
    g = m.gamma(x)
    exact = Reference(scene.vertices, scene.faces, H, "cubic").gamma(x)
    assert g[0] == 1.0 and exact[0] == 1.0
    assert g[1] < 1.0 and g[2] < 1.0  # the wall's term is there ...
    assert np.all(np.abs(g - exact) < 2.5)  # ... and of the size docs/bench.md reports (volume maps: max 2.1)
    assert m.info["library_query_us"] > 0
