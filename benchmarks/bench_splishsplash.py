"""SPlisHSPlasH's density and volume maps (through the library) next to sphprep, in one run.

    python benchmarks/bench_splishsplash.py [--scenes box-container] [--h 0.1] [--kernel cubic]
        [--particles 20000] [--resolutions default,40] [--out docs/img/bench-splishsplash]

Runs :func:`sphprep.tools.bench.run_scene` on the same particles for sphprep (scene and shipped
generic tables), the exact reference and ``splishsplash-density`` / ``splishsplash-volume`` at each
map resolution, writes ``results.json``/``results.csv``/``notes.txt`` and prints the bench table,
the library's own per-point lookup time and the ratios sphprep / SPlisHSPlasH. Needs
``pip install 'sphprep[peers]'``; without it the SPlisHSPlasH rows are skipped with the reason.
"""
from __future__ import annotations

import argparse
import sys

from sphprep.tools import bench, peers, scenes


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="box-container")
    ap.add_argument("--h", type=float, default=0.1)
    ap.add_argument("--kernel", default="cubic")
    ap.add_argument("--particles", type=int, default=20000)
    ap.add_argument("--resolutions", default="default,40")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", default="docs/img/bench-splishsplash")
    a = ap.parse_args(argv)
    res = [None if r == "default" else int(r) for r in a.resolutions.split(",")]
    specs, _ = scenes.standard_scenes(a.h, a.scenes.split(","))
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    rows, notes = [], []
    for spec in specs:
        methods = [peers.SphprepTables("scene", setting="default res cubic"), peers.SphprepTables("generic"),
                   peers.ExactReference()]
        methods += [peers.SplishSplash(kind, r) for r in res for kind in ("density", "volume")]
        r, n = bench.run_scene(spec, a.h, a.kernel, a.particles, methods, repeats=a.repeats, n_paths=4, progress=say)
        rows += r
        notes += n
    bench.write_results(rows, a.out, notes)
    print(bench.markdown_table(rows))
    print()
    print("| scene | SPlisHSPlasH row | library lookup (us / point) | sphprep-scene / it: time, max err, RMS err, memory, build |")
    print("|---|---|---|---|")
    for scene in dict.fromkeys(r["scene"] for r in rows):
        sp = next((r for r in rows if r["scene"] == scene and r["method"] == "sphprep-scene"), None)
        for r in rows:
            if r["scene"] != scene or not r["method"].startswith("splishsplash") or sp is None:
                continue
            q = dict(kv.split("=") for kv in r["note"].split(", ") if "=" in kv).get("library_query_us", "-")
            t = sp["seconds_per_million"] * 1e-6 / (float(q) * 1e-6) if q != "-" else float("nan")
            print(f"| {scene} | {r['method']} {r['setting']} | {q} | {t:.2g} (per lookup), "
                  f"{sp['max_error'] / r['max_error']:.1e}, {sp['rms_error'] / r['rms_error']:.1e}, "
                  f"{sp['memory_bytes'] / r['memory_bytes']:.2g}, {sp['setup_seconds'] / r['setup_seconds']:.2g} |")
    for n in notes:
        print("note:", n, file=sys.stderr)


if __name__ == "__main__":
    main()
