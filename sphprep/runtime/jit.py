"""The compile options shared by the runtime's compiled functions: plain inner calls, and numba-inlined pieces."""
import numba

#: a function that only compiled code calls: no CPython or C wrapper to build (a 2 to 4 s shorter
#: first call on a cold cache, measured), and no reference counting (none of them allocates)
inner = numba.njit(no_cpython_wrapper=True, no_cfunc_wrapper=True, cache=True, _nrt=False)

#: a function of the exact path's per-triangle work that LLVM would leave as a call (too large for
#: its inliner): numba inlines it into its caller before typing, so that the triangle loop is one
#: body that LLVM schedules whole (measured: 9 to 11 % off the curved meshes' exact path, and no
#: longer cold compile). Costs one copy of the function's IR per call site for numba to type: for
#: small functions (_poly, 9 sites: 2 to 4 % when inlined) or one or two sites (_core loops over its
#: three edges so that _interval has one)
inlined = numba.njit(cache=True, _nrt=False, inline="always")
