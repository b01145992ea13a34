"""The runtime's targets (issue 11), each as a ratio against the exact reference measured in the same run.

    python benchmarks/bench_runtime.py [--quick] [--threads 2] [--out DIR] [--only NAME ...] [--kernel poly6]

Sections (``--only`` picks some): ``box`` (box container, h = 0.05, scene tables: particles within h
of one wall, of an edge, of a corner, and a uniform 10^6 tank), ``real`` (bunny and spot at h = 1
and 4 mean edges, generic tables: error and time per band particle), ``exact`` (fandisk and plates
of thickness h/3 and h/6, corners included: max error), ``memory`` (10^7 particles: peak memory
above the input and output arrays), ``compile`` (first call in a fresh numba cache and with the
cache), ``tank`` (a 10 m x 5 m x 3 m tank at h = 5 mm: prepare, build, evaluate). ``--kernel``
(poly6, cubic or wendland) is the kernel of the ``real`` and ``exact`` sections (and of their
reference); the others use poly6. Results go to
stdout as Markdown and to DIR/bench_runtime.json. The machine is shared: compare ratios, not
absolute figures, across runs. The band particles' times and the reference's are the best of
rounds that alternate between them (:func:`interleaved_best`); the real meshes' one-thread time
is given too, since two-thread runs on the shared machine are bimodal.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

import sphprep
from sphprep.exact.reference import Reference
from sphprep.prep.scene import prepare_mesh
from sphprep.runtime.boundary import Boundary, path_shares

SHARED = Path(__file__).resolve().parents[2] / "shared" / "meshes"
rows: list[dict] = []
#: the kernel of the real and exact sections (--kernel)
KERNEL = "poly6"


def best_time(fn, repeat=3):
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def interleaved_best(fns, rounds=9):
    """The best time of each of ``fns``, run in turn ``rounds`` times after one warm-up each, so
    that a slow spell of the machine reaches every candidate alike. On the two shared cores of
    the development machine two-thread runs alternate between spells of ~1.9x and ~1.25x one
    thread's speed, each a few seconds long (one-thread runs keep their speed): more rounds
    make it likelier that the best two-thread time comes from a fast spell."""
    for fn in fns:
        fn()
    best = [np.inf] * len(fns)
    for _ in range(rounds):
        for k, fn in enumerate(fns):
            t = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t)
    return best


def report(section, name, **values):
    rows.append({"section": section, "case": name, **values})
    text = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in values.items())
    print(f"| {section} | {name} | {text} |", flush=True)


def box_section(quick, threads):
    h = 0.05
    sc = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]]), fluid="inside", h=h)
    tabs = sphprep.bake_tables(h, "poly6", scene=sc)
    b = Boundary(sc, tabs, threads=threads)
    ref = Reference(sc.vertices, sc.faces, h)
    rng = np.random.default_rng(0)
    n = 50_000 if quick else 400_000
    bands = {
        "within h of one wall": lambda: box_band("wall", h, n, rng),
        "within h of an edge": lambda: box_band("edge", h, n, rng),
        "within h of a corner": lambda: box_band("corner", h, n, rng),
        "uniform tank (10^6)": lambda: rng.uniform(0, 1, (10**5 if quick else 10**6, 3)),
    }
    for name, make in bands.items():
        p = make()
        sub = p[: 2000 if quick else 5000]
        t, tr = interleaved_best([lambda: b.gamma(p), lambda: ref.gamma(sub)], rounds=3 if quick else 5)
        tr /= len(sub)
        err = float(np.abs(b.gamma(sub) - ref.gamma(sub)).max())
        shares = path_shares(b.diagnostics(p)["path"])
        ns = t / len(p) * 1e9
        report("box", name, sphprep_ns=ns, Mparticles_per_s=len(p) / t / 1e6, reference_ns=tr * 1e9,
               ratio=tr * 1e9 / ns, max_error=err, table_share=shares["table"], exact_share=shares["exact"])


def box_band(kind, h, n, rng):
    """n particles of the unit box within h of one wall, of an edge or of a corner (``kind``:
    wall, edge, corner), away from the other features by h."""
    if kind == "wall":
        return np.c_[rng.uniform(2 * h, 1 - 2 * h, (n, 2)), rng.uniform(0, h, n)]
    if kind == "edge":
        return np.c_[rng.uniform(2 * h, 1 - 2 * h, n), rng.uniform(0, h, (n, 2))]
    return rng.uniform(0, h, (n, 3))


def band_points(mesh, h, n, seed=0):
    pts, fid = trimesh.sample.sample_surface(mesh, n, seed=seed)
    rng = np.random.default_rng(seed)
    return np.ascontiguousarray(pts + mesh.face_normals[fid] * rng.uniform(-h, h, n)[:, None])


def _kernel_note():
    return "" if KERNEL == "poly6" else f" ({KERNEL})"


def real_section(quick, threads):
    for name in ("bunny.off", "spot.ply"):
        path = SHARED / name
        if not path.exists():
            report("real", name, skipped="not in ../shared/meshes")
            continue
        mesh = trimesh.load(path, force="mesh")
        edge = float(mesh.edges_unique_length.mean())
        for mult in (1.0, 4.0):
            h = mult * edge
            sc = prepare_mesh(path, h=h)
            b = Boundary(sc, sphprep.default_tables(KERNEL, h=h), threads=threads)
            ref = Reference(sc.vertices, sc.faces, h, KERNEL)
            p = band_points(trimesh.Trimesh(sc.vertices, sc.faces, process=False), h, 2000 if quick else 20000)
            # the same particles sorted by cell of side h, as an SPH code's neighbour search keeps them
            key = np.floor((p - p.min(axis=0)) / h).astype(np.int64) @ np.array([1 << 42, 1 << 21, 1])
            ps = np.ascontiguousarray(p[np.argsort(key)])
            sub = p[:1000 if quick else 3000]
            t, t_sorted, tr = interleaved_best([lambda: b.evaluate(p), lambda: b.evaluate(ps),
                                                lambda: ref.evaluate(sub)], rounds=3 if quick else 15)
            tr /= len(sub)
            g = b.evaluate(sub)
            want, wgrad = ref.evaluate(sub)
            us = t / len(p) * 1e6
            b1 = Boundary(sc, sphprep.default_tables(KERNEL, h=h), threads=1)
            (t1,) = interleaved_best([lambda: b1.evaluate(p)], rounds=2 if quick else 5)
            report("real", f"{name} h = {mult:g} edges{_kernel_note()}", us_per_band_particle=us, reference_us=tr * 1e6,
                   us_one_thread=t1 / len(p) * 1e6, ratio_one_thread=tr / (t1 / len(p)),
                   ratio=tr * 1e6 / us, us_sorted_by_cell=t_sorted / len(p) * 1e6, max_error=float(np.abs(g.gamma - want).max()),
                   max_grad_error_h=float(np.abs(g.gradient - wgrad).max() * h),
                   exact_share=path_shares(b.diagnostics(p)["path"])["exact"])


def exact_section(quick, threads):
    cases = []
    fandisk = SHARED / "fandisk.obj"
    if fandisk.exists():
        mesh = trimesh.load(fandisk, force="mesh")
        cases.append(("fandisk h = 2 edges", mesh, 2.0 * float(mesh.edges_unique_length.mean())))
    for frac in (3, 6):
        h = 0.3
        cases.append((f"plate h/{frac} (corners incl.)", trimesh.creation.box(bounds=[[0, 0, 0], [3, 3, h / frac]]), h))
    for name, mesh, h in cases:
        sc = prepare_mesh(mesh, h=h)
        b = Boundary(sc, sphprep.default_tables(KERNEL, h=h), threads=threads)
        ref = Reference(sc.vertices, sc.faces, h, KERNEL)
        p = band_points(trimesh.Trimesh(sc.vertices, sc.faces, process=False), h, 1500 if quick else 6000)
        p = np.vstack([p, sc.vertex_position + np.random.default_rng(1).normal(0, 0.3 * h, sc.vertex_position.shape)])
        r = b.evaluate(p)
        want, wgrad = ref.evaluate(p)
        report("exact", name + _kernel_note(), max_error=float(np.abs(r.gamma - want).max()),
               max_grad_error_h=float(np.abs(r.gradient - wgrad).max() * h),
               exact_share=path_shares(b.diagnostics(p)["path"])["exact"])


def _rss_peak_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM"):
                return int(line.split()[1]) / 1024
    return float("nan")


def memory_section(quick, threads):
    code = f"""
import numpy as np, time, sys, trimesh
import sphprep
from sphprep.prep.scene import prepare_mesh
from sphprep.runtime.boundary import Boundary
h = 0.05
sc = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]]), fluid="inside", h=h)
b = Boundary(sc, sphprep.bake_tables(h, "poly6", scene=sc), threads={threads})
b.gamma(np.random.default_rng(0).uniform(0, 1, (1000, 3)))
n = {10**6 if quick else 10**7}
p = np.random.default_rng(1).uniform(0, 1, (n, 3))
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) / 1024
base = status("VmRSS")
import resource
seen = []
t = time.perf_counter()
r = b.evaluate(p, gradient=True, progress=lambda done, total: seen.append(status("VmRSS")))
dt = time.perf_counter() - t
io = (r.gamma.nbytes + r.gradient.nbytes) / 2**20
print(max(seen) - base - io, len(seen), dt)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    report("memory", f"{'10^6' if quick else '10^7'} particles, gamma + gradient",
           MB_above_inputs_and_outputs=float(out[0]), progress_reports=int(out[1]), seconds=float(out[2]))


def compile_section(quick, threads):
    # a box, whose particles the tables serve (the exact path stays uncompiled), and the bunny,
    # whose near particles all take the exact path (compiled on their first call)
    code = """
import sys, time, numpy as np, trimesh
import sphprep
from sphprep.prep.scene import prepare_mesh
from sphprep.runtime.boundary import Boundary
if sys.argv[1] == "box":
    h, mesh, fluid = 0.2, trimesh.creation.box(), "inside"
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (100, 3))
else:
    mesh = trimesh.load(sys.argv[1])
    h, fluid = float(mesh.edges_unique_length.mean()), "outside"
    points = mesh.vertices[:100] + 0.3 * h
sc = prepare_mesh(mesh, fluid=fluid, h=h)
tabs = sphprep.default_tables("poly6", h=h)
tb = time.perf_counter()
b = Boundary(sc, tabs)
t1 = time.perf_counter()
b.evaluate(points, diagnostics=True)
print(t1 - tb, time.perf_counter() - t1)
"""
    cases = [("box", "box")] + ([("bunny", str(SHARED / "bunny.off"))] if (SHARED / "bunny.off").is_file() else [])
    for name, arg in cases:
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            runs = [[float(v) for v in subprocess.run([sys.executable, "-c", code, arg], env=env, capture_output=True,
                                                       text=True, check=True).stdout.split()[-2:]] for _ in range(2)]
        # the build compiles the index and far-field code, the first evaluate() call the per-particle code
        report("compile", f"{name}: first evaluate() call", fresh_cache_s=runs[0][1], cached_s=runs[1][1],
               build_fresh_cache_s=runs[0][0], build_cached_s=runs[1][0], first_use_fresh_cache_s=sum(runs[0]))


def tank_section(quick, threads):
    h = 0.005
    t = time.perf_counter()
    sc = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [10, 5, 3]]), fluid="inside", h=h)
    t_prep = time.perf_counter() - t
    tabs = sphprep.default_tables("poly6", h=h)
    t = time.perf_counter()
    b = Boundary(sc, tabs, threads=threads)
    t_build = time.perf_counter() - t
    rng = np.random.default_rng(0)
    n = 10**5 if quick else 10**6
    p = rng.uniform([0, 0, 0], [10, 5, 3], (n, 3))
    wall = np.c_[rng.uniform(0, 10, n), rng.uniform(0, 5, n), rng.uniform(0, h, n)]
    t_eval = best_time(lambda: b.gamma(p))
    t_wall = best_time(lambda: b.gamma(wall))
    ref = Reference(sc.vertices, sc.faces, h)
    err = float(np.abs(b.gamma(wall[:2000]) - ref.gamma(wall[:2000])).max())
    report("tank", "10 m x 5 m x 3 m, h = 5 mm (2000 h)", prepare_s=t_prep, build_s=t_build,
           model_MB=b.nbytes / 2**20, uniform_Mparticles_per_s=n / t_eval / 1e6,
           floor_band_Mparticles_per_s=n / t_wall / 1e6, floor_max_error=err)


def machine_section(quick, threads):
    """What the figures were measured on: absolute times differ by 3x between the machines this
    benchmark has run on, and the ratios by up to 1.4x (the exact path is compute-bound, the numpy
    reference much less)."""
    cpu = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "cpu family", "model", "cpu MHz") and key.strip() not in cpu:
                cpu[key.strip()] = value.strip()
    except OSError:
        cpu["model name"] = platform.processor() or platform.machine()
    import numba
    report("machine", cpu.get("model name", "?"), cpu_family=cpu.get("cpu family", "?"), cpu_model=cpu.get("model", "?"),
           MHz=cpu.get("cpu MHz", "?"), cores=os.cpu_count(), threads=threads, numba=numba.__version__,
           numpy=np.__version__, python=platform.python_version())


SECTIONS = {"box": box_section, "real": real_section, "exact": exact_section, "memory": memory_section,
            "compile": compile_section, "tank": tank_section}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer particles (a smoke run)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="out/bench-runtime")
    ap.add_argument("--only", nargs="*", choices=sorted(SECTIONS))
    ap.add_argument("--kernel", default="poly6", choices=["poly6", "cubic", "wendland"])
    args = ap.parse_args(argv)
    global KERNEL
    KERNEL = args.kernel
    print("| section | case | figures |\n| --- | --- | --- |")
    machine_section(args.quick, args.threads)
    for name in args.only or SECTIONS:
        SECTIONS[name](args.quick, args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_runtime.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
