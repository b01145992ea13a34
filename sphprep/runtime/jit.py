"""The compile options shared by the runtime's compiled functions."""
import numba

#: a function that only compiled code calls: no CPython or C wrapper to build (a 2 to 4 s shorter
#: first call on a cold cache, measured), and no reference counting (none of them allocates)
inner = numba.njit(no_cpython_wrapper=True, no_cfunc_wrapper=True, cache=True, _nrt=False)
