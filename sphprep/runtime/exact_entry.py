"""The exact path behind a C entry point, compiled on first use and called through its address.

One C function per kernel (a numba ``cfunc``, with numba's disk cache) runs
:func:`~sphprep.runtime.exact_path.triangle_sum9` (``mode`` 0, side +1) or
:func:`~sphprep.runtime.exact_path.solid_fraction9` (``mode`` 1) over C arrays and writes five
doubles. :func:`call_exact` is the call from compiled code, through the address that
:func:`entry_address` gives. Why not a plain call: numba links a callee's code into its caller's
module and optimises and generates it once more there, and evaluate_block then compiled the exact
path whether a scene needs it or not (7 s of a cold first call on a box, measured). Behind the
address, a scene whose particles the tables serve never compiles it, and one that needs it
compiles it once. evaluate_block answers "exact path wanted" when it meets address 0, and its
caller compiles the entry and resumes there.
"""
from __future__ import annotations

import threading

import numba
from numba.core import cgutils, types
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array

from .exact_path import kernel_tag, solid_fraction9, triangle_sum9

_I8P, _F8P = types.CPointer(types.int64), types.CPointer(types.float64)
#: (mode, x0, x1, x2, ids, n_ids, V, n_vertices, F, n_faces, h, inside, out[5])
SIGNATURE = types.void(types.int64, types.float64, types.float64, types.float64, _I8P, types.int64, _F8P,
                       types.int64, _I8P, types.int64, types.float64, types.int64, _F8P)


def _view(ndim):
    @intrinsic
    def view(typingctx, ptr, n):
        """C memory at ``ptr`` as an array of n entries (ndim 1) or n rows of 3, with no meminfo
        (the runtime runs without reference counting)."""
        array = types.Array(ptr.dtype, ndim, "C")

        def codegen(context, builder, signature, args):
            out = context.make_array(array)(context, builder)
            intp = context.get_value_type(types.intp)
            size = context.get_abi_sizeof(context.get_data_type(ptr.dtype))
            shape = [args[1]] if ndim == 1 else [args[1], intp(3)]
            strides = [intp(size)] if ndim == 1 else [intp(3 * size), intp(size)]
            populate_array(out, data=args[0], shape=shape, strides=strides, itemsize=intp(size), meminfo=None)
            return out._getvalue()
        return array(ptr, types.int64), codegen
    return view


_vector_at, _rows_at = _view(1), _view(2)


@numba.njit(inline="always")  # numba's IR inlining into the one-line entries below: no library of its own
def _entry(kernel, mode, x0, x1, x2, ids_p, n, v_p, nv, f_p, nf, h, inside, out_p):
    ids, V, F, out = _vector_at(ids_p, n), _rows_at(v_p, nv), _rows_at(f_p, nf), _vector_at(out_p, 5)
    if mode == 0:
        out[0], out[1], out[2], out[3], out[4] = triangle_sum9(x0, x1, x2, ids, n, V, F, h, kernel, 1.0)
    else:
        out[0], out[1], out[2], out[3] = solid_fraction9(x0, x1, x2, ids, n, V, F, h, kernel, inside != 0)


# one entry per kernel, the kernel a global (a type to numba: each compiles its own kernel only)
_POLY6, _CUBIC, _WENDLAND = (kernel_tag(k) for k in range(3))


def _poly6(mode, x0, x1, x2, ids_p, n, v_p, nv, f_p, nf, h, inside, out_p):
    _entry(_POLY6, mode, x0, x1, x2, ids_p, n, v_p, nv, f_p, nf, h, inside, out_p)


def _cubic(mode, x0, x1, x2, ids_p, n, v_p, nv, f_p, nf, h, inside, out_p):
    _entry(_CUBIC, mode, x0, x1, x2, ids_p, n, v_p, nv, f_p, nf, h, inside, out_p)


def _wendland(mode, x0, x1, x2, ids_p, n, v_p, nv, f_p, nf, h, inside, out_p):
    _entry(_WENDLAND, mode, x0, x1, x2, ids_p, n, v_p, nv, f_p, nf, h, inside, out_p)


_ENTRIES = (_poly6, _cubic, _wendland)
_COMPILED: dict[int, object] = {}  # kept for the process: the address lives as long as its cfunc
_LOCK = threading.Lock()


def entry_address(kernel: int, compile: bool = True) -> int:
    """The address of the exact path's C entry for kernel id ``kernel``, compiled (or loaded from
    numba's cache) on the first call; with ``compile`` False, 0 until then."""
    with _LOCK:
        if kernel not in _COMPILED:
            if not compile:
                return 0
            _COMPILED[kernel] = numba.cfunc(SIGNATURE, cache=True, _nrt=False)(_ENTRIES[kernel])
        return _COMPILED[kernel].address


@intrinsic
def call_exact(typingctx, address, mode, x0, x1, x2, ids, n, V, F, h, inside):
    """The entry at ``address`` (:func:`entry_address`) on the triangles F[ids[:n]] of the
    vertices V: (R, g0, g1, g2, min dist^2 / h^2) of triangle_sum9 for mode 0, (gamma', g0, g1,
    g2, 0) of solid_fraction9 for mode 1. ``ids``, V and F are C-contiguous int64, float64 (n,3)
    and int64 (n,3) arrays. An exception inside the entry (numba prints it as "Exception ignored")
    leaves all five NaN, so the particle's gamma is NaN, never stale memory."""
    result = types.UniTuple(types.float64, 5)

    def codegen(context, builder, signature, args):
        ts = signature.args
        arrays = {k: context.make_array(ts[k])(context, builder, args[k]) for k in (5, 7, 8)}

        def scalar(k, to):
            return context.cast(builder, args[k], ts[k], to)

        f8, i8 = types.float64, types.int64
        out = cgutils.alloca_once(builder, context.get_value_type(f8), size=5)
        for k in range(5):  # NaN unless the entry writes them: numba's C wrapper swallows an exception
            builder.store(context.get_constant(f8, float("nan")), builder.gep(out, [cgutils.int32_t(k)]))
        c_function = context.get_value_type(types.ExternalFunctionPointer(SIGNATURE, None))
        entry = builder.inttoptr(scalar(0, i8), c_function)
        builder.call(entry, [
            scalar(1, i8), scalar(2, f8), scalar(3, f8), scalar(4, f8), arrays[5].data, scalar(6, i8),
            arrays[7].data, cgutils.unpack_tuple(builder, arrays[7].shape)[0], arrays[8].data,
            cgutils.unpack_tuple(builder, arrays[8].shape)[0], scalar(9, f8), scalar(10, i8), out])
        return context.make_tuple(builder, result, [builder.load(builder.gep(out, [cgutils.int32_t(k)]))
                                                    for k in range(5)])
    return result(address, mode, x0, x1, x2, ids, n, V, F, h, inside), codegen
