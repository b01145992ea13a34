"""SPlisHSPlasH's own boundary maps, in a child process: ``python -m sphprep.tools.splishsplash_worker FOLDER``.

Run by :class:`sphprep.tools.peers.SplishSplash` (the ``sphprep[peers]`` extra, ``pysplishsplash``),
in its own process because the wheel's bundled libGLdispatch segfaults at import here unless the
system one is preloaded (``LD_PRELOAD``), and because the library keeps one global simulation.

``FOLDER/request.json``: ``method`` (1: Koschier & Bender 2017 density maps, 2: Bender et al. 2019
volume maps), ``resolution`` (the map's cells per axis, or null for the library's default),
``h`` (support radius; the particle radius is h/4), ``kernel`` (sphprep's name), ``mesh`` (an OBJ
file, normals out of the solid) and ``points`` (an .npy of (N, 3) positions, or null to build only).

What it does, all through the library: a minimal scene (one static boundary object, the method, a
fluid block with at least N particles) is initialised; the kernel and its gradient are set on the
simulation before the maps are built (the wheel ignores the scene file's kernel); the map is built
(or loaded from ``FOLDER/Cache`` when the mesh and settings are unchanged); the fluid particles
are moved to the query points and one time step of the simulator computes, for each of them, the
boundary term as the simulator uses it:

- density maps: the boundary's share of the particle's normalised density
  (``BoundaryModelKoschier2017.getBoundaryDensity``);
- volume maps: ``V_b W(x_i - x_b)`` from the boundary volume and point of each particle
  (``BoundaryModelBender2019.getBoundaryVolume`` / ``getBoundaryXj``) and the simulation's kernel.

That term is the method's estimate of gamma' (the kernel-weighted solid fraction). It also times one
library map lookup per point (``Utilities.SDFFunctions.distance`` on the boundary's map: the same cubic
Lagrange interpolation the simulator runs per particle, called through the Python binding).

``FOLDER/result.npz``: ``gamma_solid`` (N,), ``build_seconds``, ``query_seconds_per_point``,
``map_bytes`` (the cached map file), ``kernel_id``, ``support_radius``, ``w_zero``.
"""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

#: sphprep kernel name -> the simulation's kernel and gradient-kernel enum attribute names
KERNELS = {"cubic": ("ENUM_KERNEL_CUBIC", "ENUM_GRADKERNEL_CUBIC"),
           "poly6": ("ENUM_KERNEL_POLY6", "ENUM_GRADKERNEL_POLY6"),
           "wendland": ("ENUM_KERNEL_WENDLANDQUINTICC2", "ENUM_GRADKERNEL_WENDLANDQUINTICC2")}


def _scene(folder: str, req: dict, n_points: int) -> str:
    h = float(req["h"])
    r = h / 4.0
    body = {"geometryFile": req["mesh"], "translation": [0, 0, 0], "rotationAxis": [1, 0, 0], "rotationAngle": 0,
            "scale": [1, 1, 1], "isDynamic": False, "isWall": False, "mapInvert": False, "mapThickness": 0.0}
    if req.get("resolution"):
        body["mapResolution"] = [int(req["resolution"])] * 3
    # a fluid block of at least n_points particles (spacing 2r), far from the boundary: its particles are
    # moved onto the query points before the step that is read, the rest stay far away
    side = int(np.ceil((max(n_points, 1) + 1) ** (1.0 / 3.0))) + 1
    far = 1e3 * h
    block = {"denseMode": 0, "start": [far] * 3, "end": [far + side * 2 * r] * 3}
    scene = {"Configuration": {"particleRadius": r, "boundaryHandlingMethod": int(req["method"]),
                               "enableZSort": False, "timeStepSize": 1e-7, "cflMethod": 0, "stopAt": 1e3,
                               "simulationMethod": 4},
             "RigidBodies": [body], "FluidBlocks": [block]}
    path = os.path.join(folder, "scene.json")
    with open(path, "w") as fh:
        json.dump(scene, fh)
    return path


def run(folder: str) -> None:
    import pysplishsplash as sph
    from pysplishsplash import Utilities

    with open(os.path.join(folder, "request.json")) as fh:
        req = json.load(fh)
    points = np.load(req["points"]).astype(np.float64) if req.get("points") else np.zeros((1, 3))
    n = len(points)
    base = sph.Exec.SimulatorBase()
    base.init(sceneFile=_scene(folder, req, n), useCache=True, outputDir=os.path.join(folder, "out"),
              initialPause=False, useGui=False, stopAt=1e3)
    base.initSimulation()
    sim = sph.Simulation.getCurrent()
    kernel, grad_kernel = KERNELS[req["kernel"]]
    sim.setKernel(getattr(sim, kernel))
    sim.setGradKernel(getattr(sim, grad_kernel))
    fluid = sim.getFluidModel(0)
    n_fluid = fluid.numActiveParticles()
    if n_fluid < n:
        raise RuntimeError(f"the fluid block has {n_fluid} particles, fewer than the {n} query points")
    state: dict = {"steps": 0}

    def after_step():
        state["steps"] += 1
        if state["steps"] == 1:  # the maps were built (deferred init) and one step ran: move the particles
            state["build_seconds"] = time.perf_counter() - state["t0"]
            for i in range(n):
                fluid.setPosition(i, points[i].astype(np.float32))
                fluid.setVelocity(i, np.zeros(3, np.float32))
            return
        bm = sim.getBoundaryModel(0)
        g = np.zeros(n)
        if int(req["method"]) == 1:
            for i in range(n):
                g[i] = bm.getBoundaryDensity(0, i)
        else:
            for i in range(n):
                volume = bm.getBoundaryVolume(0, i)
                if volume > 0.0:
                    xb = np.asarray(bm.getBoundaryXj(0, i), np.float64)
                    g[i] = volume * sim.W((points[i] - xb).astype(np.float32))
        grid = bm.getMap()
        xs = [p.astype(np.float32) for p in points]
        t = time.perf_counter()
        for x in xs:
            Utilities.SDFFunctions.distance(grid, x, 0.0)
        state["query"] = (time.perf_counter() - t) / max(n, 1)
        state["gamma_solid"] = g
        base.setValueFloat(base.STOP_AT, 1e-12)  # the next step returns at once

    base.setTimeStepCB(after_step)
    state["t0"] = time.perf_counter()
    base.runSimulation()
    if "gamma_solid" not in state:
        raise RuntimeError(f"the simulator stopped after {state['steps']} steps, before the boundary terms were read")
    cache = os.path.join(folder, "Cache")
    maps = [f for f in os.listdir(cache) if f.endswith((".cdm", ".cvm"))] if os.path.isdir(cache) else []
    np.savez(os.path.join(folder, "result.npz"), gamma_solid=state["gamma_solid"], build_seconds=state["build_seconds"],
             query_seconds_per_point=state["query"],
             map_bytes=sum(os.path.getsize(os.path.join(cache, f)) for f in maps), kernel_id=sim.getKernel(),
             support_radius=sim.getSupportRadius(), w_zero=sim.W_zero())


if __name__ == "__main__":
    run(sys.argv[1])
