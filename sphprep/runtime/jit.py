"""The compile options shared by the runtime's compiled functions: plain inner calls, and inlined pieces
(and the exact path's fused-multiply-add variants of both)."""
import numba

#: a function that only compiled code calls: no CPython or C wrapper to build (a 2 to 4 s shorter
#: first call on a cold cache, measured), and no reference counting (none of them allocates)
_INNER = dict(no_cpython_wrapper=True, no_cfunc_wrapper=True, cache=True, _nrt=False)
inner = numba.njit(**_INNER)

#: a piece that LLVM must inline at every call site (its ``alwaysinline`` attribute, numba's
#: ``forceinline``): the exact path's per-triangle work, so that the triangle loop is one body that
#: LLVM schedules whole (9 to 11 % off the curved meshes' exact path, against calls), and the clean
#: cells' blocks, whose ~20 array arguments of 7 to 11 words each cost more to push than their
#: lookups (edge and corner bands 0.87 and 0.78 inlined). Numba's own ``inline="always"`` did the
#: same at 2 s more cold compile: it deep-copies and retypes the callee's IR at each call site.
#: Compiled callers only (no wrappers), no reference counting.
inlined = numba.njit(**_INNER, forceinline=True)

#: the exact path's forms of both: LLVM may fuse a multiply and an add into one fused multiply-add
#: (one rounding instead of two, never less exact), 0.91 of the time per crossing triangle (bunny,
#: h = 1 edge, benchmarks/bench_exact_triangles.py). Only there: the rest of the runtime breaks
#: distance ties by comparing values that two copies of one expression compute, and fusion may
#: round two copies differently. No other fast-math flag: reassociation or finite-math assumptions
#: would undo the cancellation and the NaN and infinity handling the code is written for.
CONTRACT = {"contract"}
inner_fused = numba.njit(**_INNER, fastmath=CONTRACT)
inlined_fused = numba.njit(**_INNER, forceinline=True, fastmath=CONTRACT)
