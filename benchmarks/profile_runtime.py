"""Profile the compiled runtime with perf: name the jitted functions, then run one case in a loop.

    perf record -F 4000 -o perf.data -- python benchmarks/profile_runtime.py [bunny|spot|box|corner] [H_EDGES] [SECONDS]
    perf report -i perf.data --no-children --sort symbol

The set-up and the compile (about 30 s) are recorded too: give SECONDS well above that (default
30), or attach ``perf record -p PID`` once the script prints its map.

perf cannot name code that numba compiled at run time. This script writes ``/tmp/perf-PID.map``
(the format perf reads for JIT code: start, size, name per line) with the address of every
function in the code library of ``evaluate_block`` and of the libraries linked into it, after the
first call has compiled them, so that ``perf report`` shows ``_core``, ``triangle_sum9``, ``evaluate_block``
and so on. A function that LLVM inlined into its caller has no address of its own: its time is
its caller's. Sizes are the distance to the next function (the map cannot know more).

The map needs the code compiled in this process (code loaded from numba's cache carries no module
to list), so the script compiles into a fresh temporary cache, about 25 s, unless NUMBA_CACHE_DIR
is set.

Cases: band particles of ../shared/meshes/bunny.off or spot.ply at ``H_EDGES`` mean edges (default
4), generic tables; or ``box`` (``corner``): particles within h of an edge (a corner) of the unit
box container, h = 0.05, scene tables. One thread.
"""
from __future__ import annotations

import os
import re
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_CACHE_DIR", tempfile.mkdtemp(prefix="sphprep-profile-"))  # before numba loads

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sphprep  # noqa: E402
from bench_runtime import SHARED, band_points, box_band  # noqa: E402
from sphprep.prep.scene import prepare_mesh  # noqa: E402
from sphprep.runtime import algorithm, exact_entry  # noqa: E402
from sphprep.runtime.boundary import Boundary  # noqa: E402


def case(name: str, mult: float):
    if name in ("box", "corner"):
        h = 0.05
        sc = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]]), fluid="inside", h=h)
        rng = np.random.default_rng(0)
        p = box_band("corner" if name == "corner" else "edge", h, 20000, rng)
        return Boundary(sc, sphprep.bake_tables(h, "poly6", scene=sc), threads=1), p
    path = SHARED / {"bunny": "bunny.off", "spot": "spot.ply"}[name]
    if not path.exists():
        sys.exit(f"needs {path}")
    h = mult * float(trimesh.load(path, force="mesh").edges_unique_length.mean())
    sc = prepare_mesh(path, h=h)
    p = band_points(trimesh.Trimesh(sc.vertices, sc.faces, process=False), h, 20000)
    return Boundary(sc, sphprep.default_tables("poly6", h=h), threads=1), p


def _qualified_name(mangled: str) -> str:
    """``sphprep.runtime.exact_path._core`` from numba's Itanium-style name (length-prefixed parts
    after ``_ZN``; the ABI tags after the last part are dropped)."""
    at = mangled.find("_ZN")
    if at < 0:
        return mangled[:60]
    prefix = mangled[:at]  # "cpython." for the Python-facing wrapper
    at += 3
    parts = []
    while True:
        m = re.match(r"\d+", mangled[at:])
        if not m:
            break
        n = int(m.group())
        at += len(m.group())
        parts.append(mangled[at:at + n])
        at += n
    return prefix + ".".join(parts) if parts else mangled[:60]


def write_perf_map() -> int:
    """Write /tmp/perf-PID.map for every compiled function reachable from evaluate_block and from the
    exact path's C entries; their count."""
    symbols = set()
    libraries = [cres.library for cres in algorithm.evaluate_block.overloads.values()]
    libraries += [entry._library for entry in exact_entry._COMPILED.values()]
    for library in libraries:
        for fn in library._final_module.functions:  # the linked module: callees included
            if fn.is_declaration:
                continue
            address = library.get_pointer_to_function(fn.name)
            if address:
                symbols.add((address, _qualified_name(fn.name)))
    rows = sorted(symbols)
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as out:
        for k, (address, name) in enumerate(rows):
            size = rows[k + 1][0] - address if k + 1 < len(rows) else 1 << 16
            out.write(f"{address:x} {size:x} {name}\n")
    return len(rows)


def main():
    name = sys.argv[1] if len(sys.argv) > 1 else "bunny"
    mult = float(sys.argv[2]) if len(sys.argv) > 2 else 4.0
    seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 30.0
    boundary, points = case(name, mult)
    boundary.evaluate(points[:10])  # compiles (or loads the cache)
    n = write_perf_map()
    if n == 0:
        sys.exit("no compiled functions to name: unset NUMBA_CACHE_DIR so that the runtime compiles here")
    print(f"/tmp/perf-{os.getpid()}.map: {n} functions; evaluating for {seconds:g} s", flush=True)
    t0 = time.perf_counter()
    rounds = 0
    while time.perf_counter() - t0 < seconds:
        boundary.evaluate(points)
        rounds += 1
    print(f"{(time.perf_counter() - t0) / (rounds * len(points)) * 1e9:.0f} ns per particle")


if __name__ == "__main__":
    main()
