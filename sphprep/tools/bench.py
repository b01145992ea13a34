"""Error against run time: every boundary method of :mod:`sphprep.tools.peers` on the same particles.

Owns the benchmark harness behind ``sphprep bench``:

- :func:`sample_particles`: particles uniform in the band within h of the surface on the fluid
  side (rejection sampling in the bounding box grown by h), plus points exactly on faces, on
  shared edges and on shared vertices;
- :func:`continuity_paths`: random straight paths with a small step through the band, for the
  continuity figure (largest change of gamma between consecutive path points on the fluid side,
  next to the largest change the exact reference shows over the same steps);
- :func:`run_scene` / :func:`run_bench`: per scene x method x setting, errors against the exact
  reference (max, p99, RMS of |gamma - exact|), time per million particles (median of several
  runs, with min and max), set-up time and memory, and the continuity figure;
- :func:`write_results`, :func:`markdown_table`, :func:`plot_error_vs_time` (matplotlib, the
  optional ``sphprep[plot]`` extra): ``results.csv``, ``results.json``, ``error_vs_time.png``.

Timing excludes set-up (bakes, grid builds, particle generation), which is reported separately.
"""
from __future__ import annotations

import csv
import json
import time
import traceback
from pathlib import Path
from typing import Callable

import numpy as np

from sphprep.errors import SphprepError
from sphprep.exact.reference import Reference
from sphprep.tools.scenes import prepare
from sphprep.tools.peers import (Akinci, BoundaryParticles, ExactReference, GridMap, Method, PlanesOnly,
                    SphprepTables, SplishSplash, surface_query)

#: The keys every result row has (results.json / results.csv), in column order.
ROW_KEYS = ("scene", "method", "setting", "max_error", "p99_error", "rms_error", "seconds_per_million",
            "setup_seconds", "memory_bytes", "max_jump")
#: Extra keys of every row: the timing spread, the reference's own largest step change on the
#: same paths, the particle counts and a free-text note.
EXTRA_KEYS = ("seconds_per_million_min", "seconds_per_million_max", "reference_max_jump", "n_particles",
              "n_path_steps", "note")
#: Step of the continuity paths, in units of h, and their length (each path runs from -L to +L
#: around a band particle).
PATH_STEP_H = 1e-3
PATH_HALF_LENGTH_H = 1.0

Progress = Callable[[str], None]


# ------------------------------------------------------------------------------------------
# particles
# ------------------------------------------------------------------------------------------
def sample_particles(scene, h: float, n_band: int, seed: int = 0, query=None) -> tuple[np.ndarray, np.ndarray]:
    """(points (N,3), kind (N,) int8): ``n_band`` points uniform in the fluid-side band within h of the
    surface (kind 0), then points exactly on faces (kind 1, n_band/10, area-weighted), on shared edges
    (kind 2, n_band/20, length-weighted) and at shared vertices (kind 3, up to n_band/20)."""
    if n_band < 1:
        raise SphprepError(f"the number of particles must be positive, got {n_band}")
    rng = np.random.default_rng(seed)
    query = query if query is not None else surface_query(scene, h)
    V = np.asarray(scene.vertices, float)
    lo, hi = V.min(axis=0) - h, V.max(axis=0) + h
    band = []
    have = 0
    batch = max(4 * n_band, 4096)
    for _ in range(1000):  # rejection sampling; each round draws a batch sized from the acceptance so far
        x = rng.uniform(lo, hi, (batch, 3))
        dist, solid = query.query(x)
        keep = x[np.isfinite(dist) & ~solid]
        band.append(keep)
        have += len(keep)
        if have >= n_band:
            break
        rate = max(have, 1) / (batch * len(band))
        batch = int(min(max(2 * (n_band - have) / rate, 4096), 2_000_000))
    else:
        raise SphprepError("could not sample the fluid-side band (is the mesh closed and the fluid side right?)")
    parts = [np.concatenate(band)[:n_band]]
    kinds = [np.zeros(n_band, np.int8)]
    # on faces
    tri = V[np.asarray(scene.faces, np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    m = max(1, n_band // 10)
    f = rng.choice(len(tri), size=m, p=area / area.sum())
    u, v = rng.random(m), rng.random(m)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    parts.append(tri[f, 0] + u[:, None] * (tri[f, 1] - tri[f, 0]) + v[:, None] * (tri[f, 2] - tri[f, 0]))
    kinds.append(np.full(m, 1, np.int8))
    # on shared edges
    seg = np.asarray(scene.edge_points, float).reshape(-1, 2, 3)
    if len(seg):
        length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
        m = max(1, n_band // 20)
        e = rng.choice(len(seg), size=m, p=length / length.sum())
        t = rng.random(m)[:, None]
        parts.append(seg[e, 0] + t * (seg[e, 1] - seg[e, 0]))
        kinds.append(np.full(m, 2, np.int8))
    # at shared vertices
    vp = np.asarray(scene.vertex_position, float).reshape(-1, 3)
    if len(vp):
        m = min(len(vp), max(1, n_band // 20))
        parts.append(vp[rng.choice(len(vp), size=m, replace=False)])
        kinds.append(np.full(m, 3, np.int8))
    return np.concatenate(parts), np.concatenate(kinds)


def continuity_paths(band_points: np.ndarray, h: float, n_paths: int, seed: int = 0, query=None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(points (n_paths * n_steps, 3), valid (n_paths * n_steps - 1,) bool): straight paths of step
    ``PATH_STEP_H`` h from -h to +h around random band particles in random directions; ``valid``
    marks consecutive pairs on the same path with both points on the fluid side."""
    rng = np.random.default_rng(seed + 7919)
    start = band_points[rng.choice(len(band_points), size=n_paths, replace=len(band_points) < n_paths)]
    direction = rng.normal(size=(n_paths, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    t = np.arange(-PATH_HALF_LENGTH_H, PATH_HALF_LENGTH_H + 0.5 * PATH_STEP_H, PATH_STEP_H) * h
    pts = (start[:, None, :] + t[None, :, None] * direction[:, None, :]).reshape(-1, 3)
    fluid = np.ones(len(pts), bool)
    if query is not None:
        _, solid = query.query(pts)
        fluid = ~solid
    same_path = np.ones((n_paths, len(t)), bool)
    same_path[:, -1] = False  # the last point of a path does not pair with the next path's first
    valid = fluid[:-1] & fluid[1:] & same_path.reshape(-1)[:-1]
    return pts, valid


def max_jump(values: np.ndarray, valid: np.ndarray) -> float:
    """Largest |values[i+1] - values[i]| over the valid consecutive pairs."""
    if not valid.any():
        return float("nan")
    return float(np.max(np.abs(np.diff(values))[valid]))


# ------------------------------------------------------------------------------------------
# methods
# ------------------------------------------------------------------------------------------
#: Scenes with more faces than this are "heavy" (the real meshes): the bench runs them with a
#: quarter of the particles, half the paths and without the h/8 peer settings (their set-up alone
#: takes minutes there: measured on fandisk at 25 h, a h/8 grid map 103 s, a h/8 lattice 53 s).
HEAVY_FACES = 2000
#: Scene tables are not baked for scenes with more shared vertices than this (each vertex shape gets
#: its own table: measured, fandisk's 2058 vertices ran 260 s and then failed, bunny's 3485 longer).
SCENE_BAKE_MAX_VERTICES = 400


def default_methods(quick: bool = False, shared: dict | None = None, heavy: bool = False) -> list[Method]:
    """The methods and settings of the bench (``quick``: a few settings for a smoke test; ``heavy``:
    no h/8 peer settings).

    ``shared`` (a dict) lets settings reuse one bake / grid build; each still reports the set-up
    time of that build."""
    shared = {} if shared is None else shared
    methods: list[Method] = []
    for res in ([None] if quick else [16, None]):
        label = f"{'res=' + str(res) if res else 'default res'} cubic"
        methods.append(SphprepTables("scene", resolution=res, setting=label, shared=shared))
    for res in ([None] if quick else [None, 16]):
        label = f"{'res=' + str(res) if res else 'shipped'} cubic"
        methods.append(SphprepTables("generic", resolution=res, setting=label, shared=shared))
    methods.append(ExactReference())
    methods.append(PlanesOnly())
    fine = () if (quick or heavy) else (0.125,)
    for frac in (0.5, 0.25) + fine:
        methods.append(BoundaryParticles(frac))
    for frac in ((0.5,) if quick else (0.5, 0.25) + fine):
        methods.append(Akinci(frac))
    for frac in ((0.25,) if quick else (0.5, 0.25) + fine):
        for order in (1, 3):
            methods.append(GridMap(frac, order, shared=shared))
    if not quick:  # SPlisHSPlasH's own maps at its default resolution (sphprep[peers]; else a note says why)
        methods += [SplishSplash("density"), SplishSplash("volume")]
    return methods


def _timed(fn, points, repeats):
    times = []
    out = None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn(points)
        times.append(time.perf_counter() - t0)
    return np.asarray(out, dtype=np.float64), np.asarray(times)


def run_scene(spec, h: float, kernel: str = "poly6", n_particles: int = 10000, methods=None,
              repeats: int = 3, n_paths: int = 16, seed: int = 0, quick: bool = False,
              progress: Progress | None = None) -> tuple[list[dict], list[str]]:
    """All methods on one scene (a :class:`sphprep.tools.scenes.SceneSpec`): result rows and notes."""
    say = progress or (lambda msg: None)
    notes: list[str] = []
    try:
        scene = prepare(spec, h=h)
    except SphprepError:
        raise
    except Exception as exc:  # the h-dependent warnings failed: keep going without them, and say so
        notes.append(f"{spec.name}: prepare_mesh(h={h:g}) failed ({exc.__class__.__name__}: {exc}); "
                     "prepared without h, so the scene's support warnings are missing")
        scene = prepare(spec, h=None)
    for w in getattr(scene, "warnings", []) or []:
        notes.append(f"{spec.name}: scene warning: {w}")
    query = surface_query(scene, h)
    points, kinds = sample_particles(scene, h, n_particles, seed=seed, query=query)
    paths, valid = continuity_paths(points[kinds == 0], h, n_paths, seed=seed, query=query)
    ref = Reference(scene.vertices, scene.faces, h, kernel)
    exact = ref.gamma(points)
    ref_jump = max_jump(ref.gamma(paths), valid)
    say(f"{spec.name}: {len(points)} particles ({int(np.sum(kinds == 0))} in the band), "
        f"{int(valid.sum())} path steps; reference max step change {ref_jump:.3g}")
    rows = []
    shared: dict = {}
    n_vertices = len(np.asarray(scene.vertex_position).reshape(-1, 3))
    skipped_bake = False
    for method in (methods if methods is not None else default_methods(quick, shared)):
        label = method.label
        if method.method == "sphprep-scene" and n_vertices > SCENE_BAKE_MAX_VERTICES:
            if not skipped_bake:
                notes.append(f"{spec.name}: sphprep-scene skipped: {n_vertices} shared vertices, more than the "
                             f"bench's bake limit of {SCENE_BAKE_MAX_VERTICES} (one vertex table per vertex shape)")
                skipped_bake = True
            continue
        try:
            t0 = time.perf_counter()
            method.setup(scene, h, kernel)
            setup_seconds = getattr(method, "setup_seconds", None) or (time.perf_counter() - t0)
            values, times = _timed(method.gamma, points, repeats)
            jump = max_jump(method.gamma(paths), valid)
        except Exception as exc:  # a method that cannot run is skipped with its reason, never faked
            msg = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
            notes.append(f"{spec.name}: {label} skipped: {exc.__class__.__name__}: {msg}")
            say(f"{spec.name}: {label} skipped ({exc.__class__.__name__}: {msg})")
            if not isinstance(exc, (SphprepError, ImportError)):
                say(traceback.format_exc(limit=3))
            continue
        if values.shape != exact.shape or not np.all(np.isfinite(values)):
            notes.append(f"{spec.name}: {label} skipped: it returned non-finite or misshaped gamma")
            continue
        err = np.abs(values - exact)
        per_million = times / len(points) * 1e6
        row = {
            "scene": spec.name, "method": method.method, "setting": method.setting,
            "max_error": float(err.max()), "p99_error": float(np.percentile(err, 99)),
            "rms_error": float(np.sqrt(np.mean(err**2))),
            "seconds_per_million": float(np.median(per_million)),
            "setup_seconds": float(setup_seconds), "memory_bytes": int(method.memory_bytes()),
            "max_jump": jump,
            "seconds_per_million_min": float(per_million.min()), "seconds_per_million_max": float(per_million.max()),
            "reference_max_jump": ref_jump, "n_particles": int(len(points)), "n_path_steps": int(valid.sum()),
            "note": ", ".join(f"{k}={v}" for k, v in method.info.items()),
        }
        rows.append(row)
        say(f"{spec.name}: {label:34s} max {row['max_error']:.2e}  rms {row['rms_error']:.2e}  "
            f"{row['seconds_per_million']:.3g} s/M  setup {row['setup_seconds']:.2f} s  jump {jump:.2e}")
    return rows, notes


def run_bench(specs, h: float = 1.0, kernel: str = "poly6", n_particles: int = 10000, repeats: int = 3,
              n_paths: int = 16, seed: int = 0, quick: bool = False, methods_factory=None,
              progress: Progress | None = None) -> tuple[list[dict], list[str]]:
    """:func:`run_scene` over several scene specs (each at its own ``spec.h`` when set, else ``h``);
    returns all rows and all notes.

    ``methods_factory(quick, shared, heavy) -> list[Method]`` replaces :func:`default_methods`;
    scenes with more than ``HEAVY_FACES`` faces run reduced (see there), with a note."""
    factory = methods_factory or default_methods
    rows, notes = [], []
    for spec in specs:
        heavy = len(spec.mesh.faces) > HEAVY_FACES
        n, paths = (max(500, n_particles // 4), max(4, n_paths // 2)) if heavy else (n_particles, n_paths)
        if heavy:
            notes.append(f"{spec.name}: heavy scene ({len(spec.mesh.faces)} faces): {n} band particles, {paths} "
                         "paths, no h/8 peer settings")
        try:
            r, nt = run_scene(spec, spec.h or h, kernel, n, factory(quick, {}, heavy), repeats, paths, seed,
                              quick, progress)
        except Exception as exc:  # one scene that cannot run must not stop the others
            notes.append(f"scene {spec.name} skipped: {exc.__class__.__name__}: {exc}")
            if progress:
                progress(f"scene {spec.name} skipped: {exc}")
            continue
        rows += r
        notes += nt
    return rows, notes


# ------------------------------------------------------------------------------------------
# output
# ------------------------------------------------------------------------------------------
def _json_value(v):
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def write_results(rows: list[dict], out_dir: str | Path, notes: list[str] | None = None) -> dict[str, Path]:
    """Write ``results.json`` (a list of rows), ``results.csv`` and, with notes, ``notes.txt``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    keys = list(ROW_KEYS) + list(EXTRA_KEYS)
    clean = [{k: _json_value(r.get(k)) for k in keys} for r in rows]
    paths = {"json": out / "results.json", "csv": out / "results.csv"}
    paths["json"].write_text(json.dumps(clean, indent=1) + "\n")
    with open(paths["csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in clean:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in keys})
    if notes:
        paths["notes"] = out / "notes.txt"
        paths["notes"].write_text("\n".join(notes) + "\n")
    return paths


def _fmt(v, spec=".2e"):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return format(v, spec)


def _bytes(n):
    n = float(n)
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024


def markdown_table(rows: list[dict]) -> str:
    """One Markdown table: a row per scene x method x setting."""
    head = ("| scene | method | setting | max err | p99 err | RMS err | s / M particles (min-max) | setup s "
            "| memory | max jump (ref) |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        spread = f"{r['seconds_per_million']:.3g} ({r['seconds_per_million_min']:.3g}-{r['seconds_per_million_max']:.3g})"
        lines.append(
            f"| {r['scene']} | {r['method']} | {r['setting']} | {_fmt(r['max_error'])} | {_fmt(r['p99_error'])} | "
            f"{_fmt(r['rms_error'])} | {spread} | {r['setup_seconds']:.3g} | {_bytes(r['memory_bytes'])} | "
            f"{_fmt(r['max_jump'])} ({_fmt(r['reference_max_jump'])}) |")
    return "\n".join(lines)


#: Errors below this are drawn at this value on the log axis (the exact reference's error is 0).
PLOT_ERROR_FLOOR = 1e-16
MARKERS = {"sphprep-scene": ("o", "tab:blue"), "sphprep-generic": ("s", "tab:cyan"),
           "exact-reference": ("*", "black"),
           "planes-only": ("v", "tab:gray"), "boundary-particles": ("^", "tab:red"),
           "akinci": ("<", "tab:orange"), "grid-map": ("P", "tab:green"),
           "splishsplash-density": ("D", "tab:purple"), "splishsplash-volume": ("d", "tab:brown")}


def pareto_front(times: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Indices of the points no other point beats in both time and error, sorted by time."""
    order = np.lexsort((errors, times))
    front, best = [], np.inf
    for i in order:
        if errors[i] < best:
            front.append(i)
            best = errors[i]
    return np.asarray(front, np.int64)


def _import_pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise SphprepError("the error-vs-time plot needs matplotlib, which is not installed; "
                           "install the plot extra: pip install 'sphprep[plot]'") from None
    return plt


def plot_error_vs_time(rows: list[dict], path: str | Path, error_key: str = "max_error") -> Path:
    """Log-log error against time per particle, one marker per method setting, one panel per scene,
    the Pareto front as a dashed line.  Needs matplotlib (``pip install 'sphprep[plot]'``)."""
    plt = _import_pyplot()
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    if not scenes:
        raise SphprepError("no results to plot")
    ncol = min(3, len(scenes))
    nrow = -(-len(scenes) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.2 * nrow), squeeze=False)
    for ax, name in zip(axes.ravel(), scenes):
        sub = [r for r in rows if r["scene"] == name]
        t = np.array([r["seconds_per_million"] * 1e-6 for r in sub])
        e = np.maximum(np.array([r[error_key] for r in sub], float), PLOT_ERROR_FLOOR)
        for method, (marker, colour) in MARKERS.items():
            idx = [i for i, r in enumerate(sub) if r["method"] == method]
            if idx:
                ax.scatter(t[idx], e[idx], marker=marker, color=colour, s=60 if marker == "*" else 34,
                           label=method, zorder=3, edgecolors="k", linewidths=0.4)
        front = pareto_front(t, e)
        ax.plot(t[front], e[front], "--", color="0.4", lw=1, zorder=2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(name)
        ax.set_xlabel("seconds per particle")
        ax.set_ylabel(f"{error_key.replace('_', ' ')} |gamma - exact|")
        ax.grid(True, which="major", alpha=0.3)
    for ax in axes.ravel()[len(scenes):]:
        ax.axis("off")
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    seen = dict(zip(labels, handles))
    for ax in axes.ravel()[1:len(scenes)]:
        for hd, lb in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lb, hd)
    fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", ncol=min(8, len(seen)), frameon=False)
    fig.suptitle(f"{error_key.replace('_', ' ')} against time per particle (dashed: Pareto front; errors below "
                 f"{PLOT_ERROR_FLOOR:g}, i.e. the exact reference's 0, drawn at {PLOT_ERROR_FLOOR:g})", fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
