"""The compile options shared by the runtime's compiled functions: plain inner calls, inlined pieces
(with or without numba's division checks), max and min lowered in place (``fmax``, ``fmin``), and
the freshness of their disk cache."""
import hashlib
import operator
import os
from pathlib import Path

import numba
from numba.core import types
from numba.core.caching import FunctionCache
from numba.core.typing import signature
from numba.extending import lower_builtin, type_callable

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

# No fast-math flag at all, not even the fusion of a multiply and an add: LLVM fuses where the
# surrounding code lets it, so two copies of one function (the one a function's own library holds and
# the one linked into its caller's, or a process that compiled the runtime and one that loaded it
# from the cache) would round apart. Measured: with fusion allowed, a process that compiled
# the exact path and one that loaded it disagreed in the last bit for 282 of 20,000 bunny
# particles; fusion was 0.91 of the time of a crossing triangle. Without it every copy, vectorised or
# not, does the same IEEE operations in the same order, so both triangles of an edge round alike and
# every rank, worker and process gets the same bits. Where a fused multiply-add pays, the exact path
# asks for one by name (``exact_path._fma``, LLVM's fma intrinsic): that is fused in every copy.

#: the inlined form without numba's division checks (x / 0 is inf or NaN, as in numpy, not an
#: exception): each check is an exit from the loop it sits in, and LLVM vectorises no loop with
#: exits. For the exact path's per-triangle frame and edge intervals, which its batch loops
#: vectorise; a degenerate triangle's NaN is skipped by the callers
inlined_unchecked = numba.njit(**_INNER, forceinline=True, error_model="numpy")


def fmax(a, b):
    """Python's max(a, b), NaN and all (b if b > a else a). Compiled callers lower it in place:
    numba's builtin max and min are overloads, compiled once per signature and per caller's
    compile options (38 small compiles in the runtime, about 1 s of a cold first call)."""
    return b if b > a else a


def fmin(a, b):
    """Python's min(a, b) (b if b < a else a); compiled in place, as :func:`fmax`."""
    return b if b < a else a


def _in_place(fn, op):
    @type_callable(fn)
    def typer(context):
        def result(a, b):
            if isinstance(a, types.Number) and isinstance(b, types.Number):
                return context.unify_types(a, b)
        return result

    @lower_builtin(fn, types.Number, types.Number)
    def lower(context, builder, sig, args):
        ty = sig.return_type
        x, y = (context.cast(builder, v, t, ty) for v, t in zip(args, sig.args))
        return builder.select(context.get_function(op, signature(types.boolean, ty, ty))(builder, (y, x)), y, x)


_in_place(fmax, operator.gt)
_in_place(fmin, operator.lt)


def _sources_digest() -> str:
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


#: SHA-256 over every source file of the runtime, and the file that records it beside a cache
SOURCES_DIGEST = _sources_digest()
CACHE_STAMP = "sphprep-runtime-sources.sha256"


def drop_stale_cache(module_file: str) -> None:
    """Remove numba's cached code in the cache folder of the module ``module_file`` when the runtime's sources
    differ from those it was compiled from. numba checks only each function's own file: a caller
    cached before a callee in another file changed (an upgrade or a ``git pull`` that changes
    exact_path.py but not algorithm.py) would keep running the old callee, inlined. Best effort: an
    unwritable or odd cache folder is left as it is."""
    try:
        # numba's own choice of folder (beside the module, or a user-wide one when that is read-only),
        # for a function of that file
        namespace: dict = {}
        exec(compile("def located():\n    pass\n", module_file, "exec"), namespace)
        folder = Path(FunctionCache(namespace["located"])._cache_path)
        stamp = folder / CACHE_STAMP
        if stamp.is_file() and stamp.read_text() == SOURCES_DIGEST:
            return
        for cached in folder.glob("*.nb[ic]"):
            cached.unlink(missing_ok=True)
        folder.mkdir(parents=True, exist_ok=True)
        part = folder / f"{CACHE_STAMP}.{os.getpid()}"
        part.write_text(SOURCES_DIGEST)
        os.replace(part, stamp)
    except (OSError, RuntimeError, AttributeError):
        pass


drop_stale_cache(__file__)
