"""A stiff hydrostatic tank: a minimal weakly compressible SPH solver using only sphprep's public API.

Run:  python -m sphprep.tools.hydrostatic_tank --out docs/img      (about 5 minutes on 2 cores)
      python -m sphprep.tools.hydrostatic_tank --steps 5 --no-plots   (a smoke test)
Also run by ``sphprep check --solver``.

What it does, as an external solver would use sphprep:

- the container (and, in the second run, the container with a box obstacle on its floor: convex
  edges and corners under water) is one closed mesh handed to ``sphprep.prepare_mesh(...,
  fluid="inside")``; ``sphprep.boundary_for(scene, tables)`` gives gamma, its gradient and, for the
  report, which features each particle sees;
- fluid-fluid kernel: the cubic spline with support h (docs/method.md §1; the same kernel as the
  boundary tables, which is what makes rho0 * gamma' the missing part of the density sum);
  h = 2.5 dx;
- density: ``rho_i = sum_j m W_ij + rho0 * gamma'_i`` (self term included), recomputed every step;
  the particle mass is ``rho0 / sum_lattice W`` so that a particle inside the initial lattice has
  exactly rho0;
- equation of state: Tait, ``P = B ((rho / rho0)^7 - 1)``, ``B = rho0 c0^2 / 7``, with
  c0 = 10 sqrt(2 g H) (10 times the largest velocity a column of height H could reach); negative
  pressures are clamped to 0 (free surface, as in WCSPH of Becker & Teschner 2007);
- momentum: the symmetric pressure gradient
  ``a_i = -sum_j m (P_i/rho_i^2 + P_j/rho_j^2) grad W_ij + 2 (P_i / rho_i) grad gamma_i + Pi + g``.
  The wall term is the semi-analytical boundary force of Kulasegaram et al. (2004, Comput. Mech.
  33:316) in the form of Ferrand et al. (2013, Int. J. Numer. Meth. Fluids 71:446, eq. 30
  without the 1/gamma renormalisation, which the density above does not use): the wall's pressure
  and density are mirrored from the particle (P_s = P_i, rho_s = rho_i), so the missing pressure
  integral over the solid part of the support is ``rho_i (2 P_i / rho_i^2) grad gamma'`` and
  ``grad gamma = -grad gamma'`` points into the fluid (repulsive for P > 0);
- Pi: Monaghan (1992) artificial viscosity between fluid particles, alpha = 0.3, smoothing length
  h/2, and its wall counterpart ``-alpha c0 (h/2) min(v_i . grad gamma_i, 0) grad gamma_i``, which
  damps only the velocity towards a wall (no wall friction: free slip). Without it the layer next
  to the walls kept rattling: the mirrored wall force is not a gradient field at edges and corners,
  and the settled tank gained energy (measured: late speeds 0.5-1.4 m/s, 64-106 particles past a
  wall at some step, against 0.25 m/s and none with it);
- symplectic Euler (kick, then drift), dt = 0.3 (h/2) / c0; neighbours by scipy cKDTree;
- start: particles at rest on the cell centres of a lattice (the first layer dx/2 from the walls).
  A lattice is not the discrete equilibrium next to a continuous wall (its density sum there is
  off by about 2 % at h = 2.5 dx, for any boundary method), so the first half of the run is a
  settling phase in which velocities are damped by (1 - 0.02) per step; the second half runs
  undamped, and the reported speeds of that half and the final densities show what the boundary
  terms hold. Penetration counts every particle that left the fluid domain at any step.

"Planes only" is the same solver with a boundary that keeps the plane terms and drops every edge
and vertex term (:class:`PlanesOnlyBoundary`, the bench's ``planes-only`` peer with its gradient):
gamma' = sum over active facets of S1(d_p), the wall weight of Harada et al. (2007).

Reported per run and method: max and RMS of (rho - rho_hyd(z)) / rho0 for particles near walls,
edges and corners (and inside, for scale) below the free-surface layer, with
rho_hyd(z) = rho0 (1 + rho0 g (H - z) / B)^(1/7) the hydrostatic density; the maximum particle
speed; particles that left the fluid domain (penetrated a wall or the obstacle).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from sphprep.bake import bake_tables
from sphprep.errors import SphprepError
from sphprep.facade import boundary_for, default_tables
from sphprep.prep.scene import prepare_mesh
from sphprep.geometry import point_segment_distance
from sphprep.runtime.algorithm import FAR
from sphprep.runtime.boundary import Result
from sphprep.tools.peers import PlanesOnly

KERNEL = "cubic"
RHO0 = 1000.0
GRAVITY = 9.81
ALPHA = 0.3  # Monaghan artificial viscosity
CFL = 0.3
WALL_ALPHA = ALPHA  # wall viscosity, same alpha as between particles
RELAX_FRACTION = 0.5  # the first half of the run is damped (settling from the lattice), then released
RELAX_DAMPING = 0.02  # velocity factor (1 - RELAX_DAMPING) per step while settling


# ---------------------------------------------------------------------------------------------
# geometry: one closed mesh per run, wound with normals out of the fluid region (fluid="inside")
# ---------------------------------------------------------------------------------------------

def tank_mesh(size, obstacle=None):
    """Closed surface of the fluid domain: the box [0, size] minus, if given, a box obstacle
    ``(lo_xy, hi_xy, height)`` standing on the floor. Normals point out of the fluid domain."""
    Lx, Ly, Lz = (float(s) for s in size)
    V = [[x, y, z] for z in (0.0, Lz) for y in (0.0, Ly) for x in (0.0, Lx)]  # index x + 2y + 4z
    F = []

    def quad(a, b, c, d):  # counter-clockwise seen from outside the fluid
        F.extend([(a, b, c), (a, c, d)])

    quad(4, 5, 7, 6)  # ceiling, +z
    quad(0, 1, 5, 4)  # y = 0, -y
    quad(2, 6, 7, 3)  # y = Ly, +y
    quad(0, 4, 6, 2)  # x = 0, -x
    quad(1, 3, 7, 5)  # x = Lx, +x
    if obstacle is None:
        quad(0, 2, 3, 1)  # floor, -z
    else:
        (x0, y0), (x1, y1), hb = obstacle
        b = len(V)
        V += [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]]  # b..b+3, ccw from above
        t = len(V)
        V += [[x0, y0, hb], [x1, y0, hb], [x1, y1, hb], [x0, y1, hb]]
        outer = [0, 1, 3, 2]  # floor corners, ccw from above
        for k in range(4):  # floor ring, normal -z: clockwise seen from above
            m = (k + 1) % 4
            quad(outer[k], b + k, b + m, outer[m])
        for k in range(4):  # obstacle sides, normals into the obstacle
            m = (k + 1) % 4
            quad(b + k, t + k, t + m, b + m)
        quad(t + 0, t + 3, t + 2, t + 1)  # obstacle top, normal -z (into the obstacle)
    return np.asarray(V, float), np.asarray(F, np.int64)


@dataclass
class Setup:
    """One tank configuration in physical units."""

    name: str
    dx: float = 0.0125
    cells: tuple = (24, 12, 16)  # fluid lattice: x, y, z cells (fill height = cells[2] dx)
    wall_height_cells: int = 24
    obstacle_cells: tuple | None = None  # ((x0, y0), (x1, y1), height) in cells
    h_over_dx: float = 2.5

    @property
    def h(self) -> float:
        return self.h_over_dx * self.dx

    @property
    def size(self):
        return (self.cells[0] * self.dx, self.cells[1] * self.dx, self.wall_height_cells * self.dx)

    @property
    def fill_height(self) -> float:
        return self.cells[2] * self.dx

    @property
    def obstacle(self):
        if self.obstacle_cells is None:
            return None
        (x0, y0), (x1, y1), hb = self.obstacle_cells
        d = self.dx
        return (x0 * d, y0 * d), (x1 * d, y1 * d), hb * d

    def inside_fluid_domain(self, x) -> np.ndarray:
        """True where a position lies in the fluid domain (inside the tank, outside the obstacle)."""
        Lx, Ly, Lz = self.size
        ok = np.all((x > 0) & (x < [Lx, Ly, Lz]), axis=1)
        if self.obstacle is not None:
            (x0, y0), (x1, y1), hb = self.obstacle
            ok &= ~((x[:, 0] > x0) & (x[:, 0] < x1) & (x[:, 1] > y0) & (x[:, 1] < y1) & (x[:, 2] < hb))
        return ok

    def lattice(self, B: float | None = None) -> np.ndarray:
        """Particles at the cell centres of the fluid lattice, outside the obstacle; with the Tait
        constant ``B`` the layers are compressed to the hydrostatic density (layer k's cell height
        dx rho0 / rho_hyd), so the bulk starts at rest in equilibrium."""
        nx, ny, nz = self.cells
        g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
        x = (g + 0.5) * self.dx
        if B is not None:
            # cell tops from the bottom: the mass above each level fixes its pressure
            tops = np.zeros(nz + 1)
            for k in range(nz):
                depth = (nz - k - 0.5) * self.dx  # mass above the cell centre, in rho0 dx units of height
                rho = RHO0 * (1.0 + RHO0 * GRAVITY * depth / B) ** (1.0 / 7.0)
                tops[k + 1] = tops[k] + self.dx * RHO0 / rho
            centre = 0.5 * (tops[:-1] + tops[1:])
            x[:, 2] = centre[g[:, 2]]
        return x[self.inside_fluid_domain(x)]


TANK = Setup("tank")
OBSTACLE = Setup("obstacle", obstacle_cells=((8, 3), (16, 9), 6))


# ---------------------------------------------------------------------------------------------
# kernel (cubic spline, support h, docs/method.md §1)
# ---------------------------------------------------------------------------------------------

def kernel_w(r, h):
    q = r / h
    k = 8.0 / (np.pi * h ** 3)
    return np.where(q <= 0.5, k * (6 * q ** 3 - 6 * q ** 2 + 1), np.where(q <= 1.0, 2 * k * (1 - q) ** 3, 0.0))


def kernel_dw(r, h):
    """dW/dr."""
    q = r / h
    k = 8.0 / (np.pi * h ** 3)
    return np.where(q <= 0.5, k * (18 * q ** 2 - 12 * q) / h, np.where(q <= 1.0, -6 * k * (1 - q) ** 2 / h, 0.0))


def lattice_mass(dx, h):
    """rho0 / sum of W over the lattice points around a particle (so the lattice has density rho0)."""
    n = int(math.ceil(h / dx)) + 1
    g = np.stack(np.meshgrid(*[np.arange(-n, n + 1)] * 3, indexing="ij"), -1).reshape(-1, 3) * dx
    return RHO0 / float(kernel_w(np.linalg.norm(g, axis=1), h).sum())


# ---------------------------------------------------------------------------------------------
# the planes-only comparison
# ---------------------------------------------------------------------------------------------

class PlanesOnlyBoundary:
    """gamma' = sum of S1(d_p) over the facets within h (exact S1), and its gradient, with the part
    of ``Boundary``'s interface the solver uses (``evaluate``, ``gamma``, ``gamma_solid``).

    Next to a convex edge this counts both facets' slabs, S1(d1) + S1(d2), where the solid is
    only their wedge; at a concave edge it counts their union twice over the overlap."""

    def __init__(self, scene, h, kernel=KERNEL):
        self.h, self.kernel = float(h), kernel
        self._peer = PlanesOnly()
        self._peer.setup(scene, h, kernel)

    def evaluate(self, points, gradient=True, diagnostics=False):
        if diagnostics:
            raise SphprepError("the planes-only boundary has no diagnostics; classify with sphprep's Boundary")
        gamma, grad = self._peer.gamma_and_gradient(points)
        return Result(gamma, grad if gradient else None, None)

    def gamma(self, points):
        return self._peer.gamma(points)

    def gamma_solid(self, points):
        return 1.0 - self.gamma(points)


# ---------------------------------------------------------------------------------------------
# the solver
# ---------------------------------------------------------------------------------------------

@dataclass
class RunResult:
    setup: str
    method: str
    n_particles: int
    steps: int
    t_end: float
    dt: float
    c0: float
    seconds: float
    max_speed: float
    max_speed_late: float
    penetrated: int
    penetrated_end: int
    finite: bool
    density: dict = field(default_factory=dict)  # class -> {"n", "max", "rms", "mean"} at the end
    density_start: dict = field(default_factory=dict)  # the same on the initial lattice (step 0)
    positions: np.ndarray | None = None
    rel_error: np.ndarray | None = None
    classes: np.ndarray | None = None
    positions0: np.ndarray | None = None
    rel_error0: np.ndarray | None = None
    classes0: np.ndarray | None = None
    history: dict = field(default_factory=dict)

    def summary(self) -> dict:
        out = {k: getattr(self, k) for k in ("setup", "method", "n_particles", "steps", "t_end", "dt", "c0",
                                             "seconds", "max_speed", "max_speed_late", "penetrated", "penetrated_end",
                                             "finite")}
        out["density"] = self.density
        out["density_start"] = self.density_start
        out["history"] = self.history
        return out


CLASSES = ("wall", "edge", "corner", "interior")


def classify(boundary, x) -> np.ndarray:
    """0 wall (a facet within h), 1 edge (a shared edge within h), 2 corner (a shared vertex within
    h), 3 interior. Geometric, so that the class does not depend on which path the runtime took;
    ``boundary`` is a sphprep Boundary (its scene and h; the diagnostics say whether a facet is near)."""
    scene, h = boundary.scene, boundary.h
    x = np.asarray(x, float)
    near = boundary.diagnostics(x)["path"] != FAR
    seg = np.asarray(scene.edge_points, float).reshape(-1, 2, 3)
    on_edge = np.zeros(len(x), bool)
    for a, b in seg:
        on_edge |= point_segment_distance(x, np.broadcast_to(a, x.shape), np.broadcast_to(b, x.shape)) < h
    at_vertex = np.zeros(len(x), bool)
    for v in np.asarray(scene.vertex_position, float).reshape(-1, 3):
        at_vertex |= np.linalg.norm(x - v, axis=1) < h
    return np.where(at_vertex, 2, np.where(on_edge, 1, np.where(near, 0, 3)))


def hydrostatic_density(z, fill_height, B):
    return RHO0 * (1.0 + RHO0 * GRAVITY * np.maximum(fill_height - z, 0.0) / B) ** (1.0 / 7.0)


def make_scene(setup: Setup):
    V, F = tank_mesh(setup.size, setup.obstacle)
    return prepare_mesh((V, F), fluid="inside", h=setup.h)


def make_tables(scene, h, which="generic"):
    """The shipped generic tables when they are present, else (or with which="scene") tables baked
    for this scene."""
    if which == "generic":
        try:
            return default_tables(KERNEL, h=h), "generic"
        except SphprepError:
            pass
    return bake_tables(h, KERNEL, scene=scene), "scene"


def simulate(setup: Setup, boundary, method: str, t_end: float | None = 0.25, steps: int | None = None,
             classify_with=None, echo=print) -> RunResult:
    """Run the tank from rest on the lattice; ``boundary`` is a sphprep.Boundary."""
    h = setup.h
    hs = 0.5 * h  # smoothing length for the viscosity and the time step
    c0 = 10.0 * math.sqrt(2 * GRAVITY * setup.fill_height)
    B = RHO0 * c0 ** 2 / 7.0
    dt = CFL * hs / c0
    n_steps = int(steps) if steps is not None else int(math.ceil(t_end / dt))
    x = setup.lattice(B)
    n = len(x)
    v = np.zeros_like(x)
    m = lattice_mass(setup.dx, h)
    w0 = float(kernel_w(np.zeros(1), h)[0])
    grav = np.array([0.0, 0.0, -GRAVITY])
    max_speed = 0.0
    max_speed_late = 0.0
    n_relax = int(RELAX_FRACTION * n_steps)
    ever_out = np.zeros(n, bool)
    hist = {"t": [], "max_speed": [], "max_rel_density": []}
    t0 = time.perf_counter()
    finite = True
    for step in range(n_steps):
        pairs = cKDTree(x).query_pairs(h, output_type="ndarray")
        i, j = pairs[:, 0], pairs[:, 1]
        rij = x[i] - x[j]
        r = np.linalg.norm(rij, axis=1)
        w = kernel_w(r, h)
        res = boundary.evaluate(x, gradient=True)
        gamma, ggrad = res.gamma, res.gradient
        rho = m * (w0 + np.bincount(i, w, n) + np.bincount(j, w, n)) + RHO0 * (1.0 - gamma)
        P = np.maximum(B * ((rho / RHO0) ** 7 - 1.0), 0.0)
        if step == 0:
            x0, cls0 = x.copy(), classify(classify_with or boundary, x)
            rel0 = (rho - hydrostatic_density(x[:, 2], setup.fill_height, B)) / RHO0
            dens0 = _density_stats(setup, cls0, x0, rel0)
        # pressure (symmetric form) and Monaghan viscosity between fluid pairs
        dw = kernel_dw(r, h)
        rs = np.maximum(r, 1e-12 * h)
        gradw = (dw / rs)[:, None] * rij  # grad_i W_ij
        vij = v[i] - v[j]
        vr = np.einsum("ij,ij->i", vij, rij)
        mu = hs * vr / (r * r + 0.01 * hs * hs)
        visc = np.where(vr < 0, -ALPHA * c0 * mu / (0.5 * (rho[i] + rho[j])), 0.0)
        coef = m * (P[i] / rho[i] ** 2 + P[j] / rho[j] ** 2 + visc)
        f = coef[:, None] * gradw
        acc = np.zeros_like(x)
        for k in range(3):
            acc[:, k] = -np.bincount(i, f[:, k], n) + np.bincount(j, f[:, k], n)
        acc += (2.0 * P / rho)[:, None] * ggrad  # semi-analytical wall pressure force
        # wall counterpart of the Monaghan term, active while approaching the wall (v . grad gamma < 0)
        vn = np.einsum("ij,ij->i", v, ggrad)
        acc -= (WALL_ALPHA * c0 * hs * np.minimum(vn, 0.0))[:, None] * ggrad
        acc += grav
        v += dt * acc
        if step < n_relax:
            v *= 1.0 - RELAX_DAMPING
        x += dt * v
        ever_out |= ~setup.inside_fluid_domain(x)
        speed = float(np.sqrt((v * v).sum(axis=1)).max())
        if not math.isfinite(speed):
            finite = False
            echo(f"    {setup.name}/{method}: non-finite velocity at step {step}")
            break
        max_speed = max(max_speed, speed)
        if step >= n_relax:
            max_speed_late = max(max_speed_late, speed)
        if step % 20 == 0 or step == n_steps - 1:
            hist["t"].append((step + 1) * dt)
            hist["max_speed"].append(speed)
            hist["max_rel_density"].append(float(np.max(np.abs(rho / hydrostatic_density(x[:, 2], setup.fill_height, B) - 1))))
    seconds = time.perf_counter() - t0
    # final state: density error against the hydrostatic density, by class
    res = boundary.evaluate(x, gradient=False)
    pairs = cKDTree(x).query_pairs(h, output_type="ndarray")
    w = kernel_w(np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1), h)
    rho = m * (w0 + np.bincount(pairs[:, 0], w, n) + np.bincount(pairs[:, 1], w, n)) + RHO0 * (1.0 - res.gamma)
    rel = (rho - hydrostatic_density(x[:, 2], setup.fill_height, B)) / RHO0
    cls = classify(classify_with or boundary, x)
    dens = _density_stats(setup, cls, x, rel)
    penetrated_end = int(np.count_nonzero(~setup.inside_fluid_domain(x)))
    return RunResult(setup.name, method, n, step + 1 if n_steps else 0, (step + 1) * dt if n_steps else 0.0, dt, c0,
                     seconds, max_speed, max_speed_late, int(ever_out.sum()), penetrated_end,
                     finite and bool(np.isfinite(rel).all()),
                     dens, dens0 if n_steps else {}, x.copy(), rel, cls,
                     x0 if n_steps else None, rel0 if n_steps else None, cls0 if n_steps else None, hist)


def _density_stats(setup, cls, x, rel) -> dict:
    """Max, RMS and mean of the relative density error per class, below the free-surface layer
    (the top h, where the kernel support is cut by the surface for any boundary method)."""
    below_surface = x[:, 2] < setup.fill_height - setup.h
    out = {}
    for k, name in enumerate(CLASSES):
        sel = (cls == k) & below_surface & np.isfinite(rel)
        if sel.any():
            e = rel[sel]
            out[name] = {"n": int(sel.sum()), "max": float(np.abs(e).max()), "rms": float(np.sqrt(np.mean(e * e))),
                         "mean": float(e.mean())}
        else:
            out[name] = {"n": 0, "max": math.nan, "rms": math.nan, "mean": math.nan}
    return out


def run_setup(setup: Setup, t_end=0.25, steps=None, tables="generic", echo=print):
    """Both methods on one setup: [sphprep result, planes-only result]."""
    scene = make_scene(setup)
    tab, scope = make_tables(scene, setup.h, tables)
    exact = boundary_for(scene, tab)
    planes = PlanesOnlyBoundary(scene, setup.h)
    out = []
    for method, b in ((f"sphprep ({scope} tables)", exact), ("planes only", planes)):
        r = simulate(setup, b, method, t_end=t_end, steps=steps, classify_with=exact, echo=echo)
        echo(f"    {setup.name:<9s} {method:<24s} {r.n_particles} particles, {r.steps} steps to t = {r.t_end:.3f} s "
             f"in {r.seconds:.0f} s")
        out.append(r)
    return out


def format_report(results) -> str:
    lines = [f"{'run':<9s} {'method':<24s} {'class':<9s} {'n':>5s} {'max|drho|/rho0':>15s} {'rms':>10s} "
             f"{'mean':>10s}   {'at t=0: max':>11s} {'rms':>10s}"]
    for r in results:
        for name in CLASSES:
            d = r.density[name]
            d0 = r.density_start.get(name, {"max": math.nan, "rms": math.nan})
            lines.append(f"{r.setup:<9s} {r.method:<24s} {name:<9s} {d['n']:5d} {d['max']:15.2e} {d['rms']:10.2e} "
                         f"{d['mean']:10.2e}   {d0['max']:11.2e} {d0['rms']:10.2e}")
    lines.append("")
    lines.append(f"{'run':<9s} {'method':<24s} {'particles':>9s} {'steps':>6s} {'t_end s':>8s} {'c0 m/s':>7s} "
                 f"{'max speed':>10s} {'late max':>9s} {'penetrated':>10s} {'finite':>6s} {'wall s':>7s}")
    for r in results:
        lines.append(f"{r.setup:<9s} {r.method:<24s} {r.n_particles:9d} {r.steps:6d} {r.t_end:8.3f} {r.c0:7.2f} "
                     f"{r.max_speed:10.3e} {r.max_speed_late:9.3e} {r.penetrated:10d} {str(r.finite):>6s} "
                     f"{r.seconds:7.1f}")
    return "\n".join(lines)


def plot(results, out_dir: Path, setups=None):
    """hydro_density_height.png (density error against height, at t = 0 and at the end) and
    hydro_particles.png (the final particles of the front half, coloured by density error)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    setups = setups or {TANK.name: TANK, OBSTACLE.name: OBSTACLE}
    out_dir.mkdir(parents=True, exist_ok=True)
    colours = {"wall": "tab:blue", "edge": "tab:orange", "corner": "tab:red", "interior": "0.55"}
    ncol = len(results)
    fig, axes = plt.subplots(2, ncol, figsize=(3.6 * ncol, 7.0), squeeze=False)
    for c, r in enumerate(results):
        st = setups[r.setup]
        for row, (x, rel, cls, when) in enumerate(((r.positions0, r.rel_error0, r.classes0, "t = 0 (lattice)"),
                                                   (r.positions, r.rel_error, r.classes, f"t = {r.t_end:.2f} s"))):
            ax = axes[row, c]
            inside = st.inside_fluid_domain(x)
            below = inside & (x[:, 2] < st.fill_height - st.h)
            for k, name in enumerate(CLASSES):
                sel = inside & (cls == k)
                ax.scatter(rel[sel], x[sel, 2], s=3, c=colours[name], label=name, alpha=0.6)
            lim = 1.15 * max(1e-4, float(np.abs(rel[below]).max()) if below.any() else 1e-4)
            ax.set_xlim(-lim, lim)
            ax.set_ylim(0.0, st.fill_height * 1.02)
            ax.axhspan(st.fill_height - st.h, st.fill_height * 1.02, color="0.9", zorder=0)
            ax.axvline(0.0, color="k", lw=0.5)
            lost = int((~inside).sum())
            ax.set_title(f"{r.setup}: {r.method}\n{when}" + (f", {lost} outside" if lost else ""), fontsize=8)
            ax.tick_params(labelsize=7)
            if row == 1:
                ax.set_xlabel("(rho - rho_hyd(z)) / rho0", fontsize=8)
            if c == 0:
                ax.set_ylabel("z (m); grey: free-surface layer", fontsize=8)
    axes[0, 0].legend(fontsize=7, markerscale=3, loc="upper left")
    fig.tight_layout()
    fig.savefig(out_dir / "hydro_density_height.png", dpi=110)
    plt.close(fig)

    fig = plt.figure(figsize=(4.4 * ncol, 4.0))
    for c, r in enumerate(results):
        st = setups[r.setup]
        ax = fig.add_subplot(1, ncol, c + 1, projection="3d")
        inside = st.inside_fluid_domain(r.positions)
        below = inside & (r.positions[:, 2] < st.fill_height - st.h)
        lim = max(1e-4, float(np.percentile(np.abs(r.rel_error[below]), 99))) if below.any() else 1e-3
        show = inside & (r.positions[:, 1] < 0.5 * st.size[1])  # cut-away: the front half
        p = r.positions[show]
        sc = ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=r.rel_error[show], cmap="coolwarm", vmin=-lim, vmax=lim, s=5)
        ax.set_xlim(0, st.size[0]), ax.set_ylim(0, st.size[1]), ax.set_zlim(0, st.fill_height)
        lost = int((~inside).sum())
        ax.set_title(f"{r.setup}: {r.method}" + (f"\n({lost} particles outside, not shown)" if lost else ""),
                     fontsize=8)
        ax.view_init(elev=15, azim=-65)
        ax.set_box_aspect((2, 1, 1.3))
        ax.tick_params(labelsize=6)
        fig.colorbar(sc, ax=ax, shrink=0.55, pad=0.08).set_label("(rho - rho_hyd) / rho0", fontsize=7)
    fig.savefig(out_dir / "hydro_particles.png", dpi=110, bbox_inches="tight")
    plt.close(fig)


def run_all(out_dir=None, t_end=0.25, steps=None, tables="generic", plots=True, echo=print) -> dict:
    """Both setups, both methods; writes hydro_report.txt/json and the plots into ``out_dir``.

    Returns {"passed": no run blew up and the sphprep runs lost no particle, "results": [...]} ."""
    echo("hydrostatic tank (stiff WCSPH, Tait gamma=7, c0 = 10 sqrt(2 g H)):")
    results = []
    for setup in (TANK, OBSTACLE):
        results += run_setup(setup, t_end=t_end, steps=steps, tables=tables, echo=echo)
    report = format_report(results)
    echo(report)
    passed = all(r.finite for r in results) and all(r.penetrated == 0 for r in results if r.method.startswith("sphprep"))
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "hydro_report.txt").write_text(report + "\n")
        (out_dir / "hydro_report.json").write_text(json.dumps([r.summary() for r in results], indent=1))
        if plots:
            plot(results, out_dir)
    return {"passed": passed, "results": results, "report": report}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None, help="folder for hydro_report.* and the plots (e.g. docs/img)")
    ap.add_argument("--t-end", type=float, default=0.25, help="simulated time in seconds [0.25]")
    ap.add_argument("--steps", type=int, default=None, help="run exactly this many steps instead")
    ap.add_argument("--tables", choices=("generic", "scene"), default="generic",
                    help="shipped generic tables (baked scene tables if they are absent) or scene tables")
    ap.add_argument("--no-plots", action="store_true")
    a = ap.parse_args(argv)
    out = run_all(a.out, a.t_end, a.steps, a.tables, not a.no_plots)
    return 0 if out["passed"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
