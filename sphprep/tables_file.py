"""The tables HDF5 schema (docs/tables-format.md, schema version 2): what a set of baked tables is.

This module owns the :class:`Tables` container (named uniform-grid tables, plane, edge and
vertex, with their grids, measured errors and provenance, plus the per-scene maps of scene
tables), saving (atomic, through :mod:`sphprep.h5io`), loading with validation (kind, version,
required datasets, shapes, checksums, what is stored), :func:`describe` for ``sphprep info``
and :func:`check_compatible` for pairing tables with a scene. numpy and h5py only: the runtime
reads tables with this module alone.

The plane table stores node values and slopes (cubic Hermite); every 2D/3D table stores cubic
B-spline coefficients (``stored = "bspline3_coefficients"``), evaluated without a prefilter.
Distances are in units of h; a table set records the h it was made for (``Tables.h``), and one
baked for h = 1 serves any h after scaling. Baking lives in :mod:`sphprep.bake`.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from sphprep.errors import SphprepError, check_h
from sphprep.h5io import atomic_h5, attr_str, open_h5, read_verified

#: the kernels a tables file may name (``sphprep.exact.kernels.KERNELS`` defines them)
KERNEL_NAMES = ("poly6", "cubic", "wendland")

#: table kinds of the JSON report and the ``kind`` attribute
KINDS = ("plane", "edge", "vertex")
#: datasets of each scope that must be present
REQUIRED = {"generic": ("plane", "plane_slope", "edge", "octant"), "scene": ("plane", "plane_slope")}
#: attributes every table dataset carries
TABLE_ATTRS = ("kind", "axes", "stored", "grid_lo", "grid_step", "domain_lo", "domain_hi",
               "max_error", "rms_error", "n_validation", "sha256")
#: what the ``stored`` attribute says: the plane table holds values (and /plane_slope the slopes),
#: every other table cubic B-spline coefficients
STORED_VALUES = "values"
STORED_BSPLINE = "bspline3_coefficients"
#: root attributes (beyond h5io's provenance) every tables file carries
ROOT_ATTRS = ("kernel", "h", "scope", "units", "storage_dtype", "tol",
              "scene_fingerprint", "scene_sha256", "scene_source_name", "left_out")
#: relative tolerance on h when a scene and tables are combined
H_RTOL = 1e-9


@dataclass
class TableEntry:
    """One table on a uniform grid plus what it is and how good it is.

    ``values`` is the stored array: node values for the plane table (``kind == "plane"``, with
    the slopes in ``extra["slope"]``), cubic B-spline coefficients for every other table
    (:attr:`stored`). Node j on axis m is at ``grid_lo[m] + j * grid_step[m]`` (units of h; beta in
    radians). The grid includes ghost nodes beyond ``[domain_lo, domain_hi]``,
    the region where the table is valid and was validated.
    """

    name: str
    kind: str
    values: np.ndarray
    axes: tuple[str, ...]
    grid_lo: np.ndarray
    grid_step: np.ndarray
    domain_lo: np.ndarray
    domain_hi: np.ndarray
    attrs: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    #: as read from a file: the dataset's dtype and its ``shape`` attribute (None for baked tables)
    raw_dtype: Any = None
    file_shape: Any = None

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(int(n) for n in self.values.shape)

    @property
    def stored(self) -> str:
        return STORED_VALUES if self.kind == "plane" else STORED_BSPLINE

    @property
    def max_error(self) -> float:
        return float(self.attrs.get("max_error", math.nan))

    @property
    def rms_error(self) -> float:
        return float(self.attrs.get("rms_error", math.nan))


@dataclass
class Tables:
    """A set of baked tables for one kernel (generic, or for one scene).

    ``entries`` maps the HDF5 path of each table to a :class:`TableEntry`:
    ``plane``; generic tables add ``edge`` (beta, a, b) and ``octant`` (a, b, c);
    scene tables add ``edges/slice_NNN`` (a, b) per distinct beta and
    ``vertices/shape_NNN`` (x, y, z) per vertex shape, and ``scene_map``
    holds, per scene edge and vertex, which slice/shape it uses.
    """

    kernel: str
    h: float
    scope: str = "generic"
    entries: dict = field(default_factory=dict)
    scene_map: dict | None = None
    scene_fingerprint: str = ""
    scene_sha256: str = ""
    scene_source_name: str = ""
    storage_dtype: str = "float64"
    tol: float | None = None
    left_out: list = field(default_factory=list)
    info: dict = field(default_factory=dict)
    path: str = ""
    #: bytes each table (with its extra datasets) takes in the file, and the file's size; known once
    #: the tables were saved or loaded (what the reports print), empty/None before
    disk_bytes: dict = field(default_factory=dict)
    file_bytes: int | None = None

    # ---- views ---------------------------------------------------------------------------------
    def with_h(self, h: float) -> "Tables":
        """The same tables (units of h) set for another support radius."""
        h = check_h(h)
        out = copy.copy(self)
        out.h = h
        return out

    def table_list(self) -> list[dict]:
        """One JSON-able record per table: name, kind, shape, ``bytes`` (in the file, after compression,
        once saved or loaded; else as in memory), ``memory_bytes`` (uncompressed, in the storage dtype), errors."""
        rows = []
        for name, e in self.entries.items():
            nbytes = self._memory_bytes(e)
            row = {"name": name, "kind": e.kind, "shape": list(e.shape),
                   "bytes": int(self.disk_bytes.get(name, nbytes)), "memory_bytes": int(nbytes),
                   "max_error": _num(e.attrs.get("max_error")), "rms_error": _num(e.attrs.get("rms_error"))}
            for key in ("beta_deg", "radius", "support", "vertices", "edges", "max_grad_error", "tol_met"):
                if key in e.attrs:
                    val = e.attrs[key]
                    row[key] = bool(val) if key == "tol_met" else _num(val)
            rows.append(row)
        return rows

    def _memory_bytes(self, e: TableEntry) -> int:
        itemsize = _entry_dtype(e, np.dtype(self.storage_dtype)).itemsize
        return int(e.values.size * itemsize + sum(a.size * itemsize for a in e.extra.values()))

    @property
    def memory_bytes(self) -> int:
        """Bytes of the stored arrays uncompressed (what a reader holds in memory)."""
        return int(sum(self._memory_bytes(e) for e in self.entries.values()))

    #: the in-memory size (kept under its old name for callers that measure memory)
    total_bytes = memory_bytes

    @property
    def size_on_disk(self) -> int | None:
        """The file's size in bytes (None before the tables were saved or loaded)."""
        return self.file_bytes

    def describe(self) -> str:
        """Human-readable multi-line summary (what ``sphprep info`` prints)."""
        lines = [f"sphprep tables: {self.scope}, kernel {self.kernel}, h = {self.h:g} "
                 f"(distances stored in units of h), cubic B-spline coefficients "
                 f"stored as {self.storage_dtype}"]
        if self.path:
            lines[0] = f"{self.path}: " + lines[0]
        if self.scope == "scene":
            lines.append(f"  scene {self.scene_source_name or '?'}  fingerprint {self.scene_fingerprint[:16]}...  "
                         f"file sha256 {(self.scene_sha256 or '-')[:16]}")
        if self.tol is not None:
            lines.append(f"  tolerance {self.tol:g}")
        for r in self.table_list():
            extra = ""
            if "beta_deg" in r:
                extra = f"  beta {r['beta_deg']:.6g} deg"
            if "radius" in r:
                extra = f"  radius {r['radius']:.3g} h, support {r.get('support', float('nan')):.3g} h"
            lines.append(f"  {r['name']:<22s} {r['kind']:<6s} {'x'.join(map(str, r['shape'])):>14s} "
                         f"{r['bytes'] / 1024:9.1f} KiB{' on disk' if self.disk_bytes else ''}  max err {r['max_error']:.2e}  rms {r['rms_error']:.2e}"
                         + extra)
        if self.file_bytes is not None:
            lines.append(f"  file {self.file_bytes / 1024:.1f} KiB on disk ({self.memory_bytes / 1024:.1f} KiB "
                         f"uncompressed in memory)")
        else:
            lines.append(f"  total {self.memory_bytes / 1024:.1f} KiB uncompressed (not saved yet)")
        for item in self.left_out:
            lines.append(f"  left out: {item}")
        return "\n".join(lines)

    # ---- writing -------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, force: bool = False) -> Path:
        """Write the tables to ``path`` (schema of docs/tables-format.md); atomic, no overwrite without force."""
        path = Path(path)
        dtype = np.dtype(self.storage_dtype)
        with atomic_h5(path, "tables", force) as f:
            f.attrs["kernel"] = self.kernel
            f.attrs["h"] = float(self.h)
            f.attrs["scope"] = self.scope
            f.attrs["units"] = "h"
            f.attrs["storage_dtype"] = dtype.name
            f.attrs["tol"] = math.nan if self.tol is None else float(self.tol)
            f.attrs["scene_fingerprint"] = self.scene_fingerprint
            f.attrs["scene_sha256"] = self.scene_sha256
            f.attrs["scene_source_name"] = self.scene_source_name
            f.attrs["left_out"] = json.dumps(list(self.left_out))
            f.attrs["info"] = json.dumps(self.info, default=_json_default)
            for name, e in self.entries.items():
                data = np.ascontiguousarray(e.values, dtype=_entry_dtype(e, dtype))
                ds = f.create_dataset(name, data=data, **_filters(data))
                ds.attrs["kind"] = e.kind
                ds.attrs["stored"] = e.stored
                ds.attrs["axes"] = json.dumps(list(e.axes))
                ds.attrs["grid_lo"] = np.asarray(e.grid_lo, dtype=np.float64)
                ds.attrs["grid_step"] = np.asarray(e.grid_step, dtype=np.float64)
                ds.attrs["grid_hi"] = np.asarray(e.grid_lo) + np.asarray(e.grid_step) * (np.array(e.shape) - 1)
                ds.attrs["domain_lo"] = np.asarray(e.domain_lo, dtype=np.float64)
                ds.attrs["domain_hi"] = np.asarray(e.domain_hi, dtype=np.float64)
                ds.attrs["shape"] = np.array(e.shape, dtype=np.int64)
                ds.attrs["sha256"] = _digest(data)
                for key, val in e.attrs.items():
                    if key in ("kind", "axes", "sha256", "stored"):
                        continue
                    ds.attrs[key] = _attr_value(val)
                for key, arr in e.extra.items():
                    xdata = np.ascontiguousarray(arr, dtype=_entry_dtype(e, dtype))
                    xs = f.create_dataset(f"{name}_{key}", data=xdata, **_filters(xdata))
                    xs.attrs["of"] = name
                    xs.attrs["sha256"] = _digest(xdata)
            if self.scene_map is not None:
                g = f.create_group("scene_map")
                for key, arr in self.scene_map.items():
                    g.create_dataset(key, data=np.asarray(arr))
        with h5py.File(path, "r") as f:
            self.disk_bytes = {name: _disk_bytes(f, name) for name in self.entries}
        self.file_bytes = path.stat().st_size
        return path


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------

def load_tables(path: str | os.PathLike) -> Tables:
    """Read a tables file, refusing (one-line SphprepError) anything corrupted, truncated or of another version.

    Checked: kind and version, completeness, per-dataset SHA-256, the file's content checksum over
    every dataset and attribute (h5io), shapes and the value ranges of the attributes the lookups use."""
    path = Path(path)
    with open_h5(path, "tables") as f:
        return read_verified(f, path, lambda: _load(f, path))


def _load(f, path: Path) -> Tables:
    missing = [a for a in ROOT_ATTRS if a not in f.attrs]
    if missing:
        raise SphprepError(f"{path} is not a complete tables file: root attributes {', '.join(missing)} "
                           "are missing; regenerate it with `sphprep tables`")
    kernel = attr_str(f.attrs["kernel"])
    if kernel not in KERNEL_NAMES:
        raise SphprepError(f"{path} names an unknown kernel {kernel!r}; regenerate it with "
                           f"`sphprep tables --kernel {KERNEL_NAMES[0]} --h 1 -o {path} --force` "
                           f"(kernels: {', '.join(KERNEL_NAMES)})")
    scope = attr_str(f.attrs["scope"])
    if scope not in REQUIRED:
        raise SphprepError(f"{path} has unknown table scope {scope!r}; regenerate it with `sphprep tables`")
    for name in REQUIRED[scope]:
        if name not in f:
            raise SphprepError(f"{path} is not a complete {scope} tables file: dataset /{name} is missing; "
                               "regenerate it with `sphprep tables`")
    tol = float(f.attrs["tol"])
    if not (math.isnan(tol) or (math.isfinite(tol) and tol > 0)):
        raise SphprepError(f"{path}: attribute tol = {tol!r} is not a positive number; regenerate the tables")
    storage = attr_str(f.attrs["storage_dtype"])
    if storage not in ("float64", "float32"):
        raise SphprepError(f"{path}: storage_dtype {storage!r} is not float64 or float32; regenerate the tables")
    tables = Tables(
        kernel=kernel, h=check_h(f.attrs["h"], str(path)), scope=scope, scene_fingerprint=attr_str(f.attrs["scene_fingerprint"]),
        scene_sha256=attr_str(f.attrs["scene_sha256"]), scene_source_name=attr_str(f.attrs["scene_source_name"]),
        storage_dtype=storage, tol=None if math.isnan(tol) else tol,
        left_out=list(json.loads(attr_str(f.attrs["left_out"]))),
        info=json.loads(attr_str(f.attrs.get("info", "{}"))), path=str(path))
    names = ["plane"]
    if scope == "generic":
        names += ["edge", "octant"]
    for group in ("edges", "vertices"):
        if group in f:
            names += [f"{group}/{k}" for k in sorted(f[group].keys()) if "of" not in f[group][k].attrs]
    if scope == "scene" and "octant" in f:  # a scene with orthogonal vertices (baked after the shapes)
        names.append("octant")
    for name in names:
        tables.entries[name] = _read_entry(f, name, path)
    tables.entries["plane"].extra["slope"] = _read_checked(f, "plane_slope", path)
    if scope == "scene":
        if "scene_map" not in f:
            raise SphprepError(f"{path} is a scene tables file without /scene_map; regenerate it")
        tables.scene_map = {k: f["scene_map"][k][()] for k in f["scene_map"].keys()}
        for key in ("edge_slice", "vertex_shape", "vertex_rotation", "vertex_support"):
            if key not in tables.scene_map:
                raise SphprepError(f"{path}: /scene_map/{key} is missing; regenerate the tables")
    tables.disk_bytes = {name: _disk_bytes(f, name) for name in tables.entries}
    tables.file_bytes = path.stat().st_size
    _check_entries(tables, path)
    _check_ranges(tables, path)
    return tables


def _read_checked(f, name: str, path: Path) -> np.ndarray:
    ds = f[name]
    data = ds[()]
    stored = attr_str(ds.attrs.get("sha256", ""))
    if stored != _digest(np.ascontiguousarray(data)):
        raise SphprepError(f"{path}: dataset /{name} fails its SHA-256 check (the file is corrupted); "
                           "regenerate it with `sphprep tables`")
    if not np.all(np.isfinite(data)):
        raise SphprepError(f"{path}: dataset /{name} holds non-finite values; regenerate it")
    return np.asarray(data, dtype=np.float64)


def _read_entry(f, name: str, path: Path) -> TableEntry:
    ds = f[name]
    missing = [a for a in TABLE_ATTRS if a not in ds.attrs]
    if missing:
        raise SphprepError(f"{path}: table /{name} lacks attributes {', '.join(missing)}; regenerate it")
    raw_dtype = ds.dtype
    values = _read_checked(f, name, path)
    attrs = {}
    for key, val in ds.attrs.items():
        if key in ("grid_lo", "grid_step", "grid_hi", "domain_lo", "domain_hi", "shape", "axes", "sha256", "stored"):
            continue
        attrs[key] = _from_attr(val)
    entry = TableEntry(
        name=name, kind=attr_str(ds.attrs["kind"]), values=values, axes=tuple(json.loads(attr_str(ds.attrs["axes"]))),
        grid_lo=np.asarray(ds.attrs["grid_lo"], dtype=np.float64),
        grid_step=np.asarray(ds.attrs["grid_step"], dtype=np.float64),
        domain_lo=np.asarray(ds.attrs["domain_lo"], dtype=np.float64),
        domain_hi=np.asarray(ds.attrs["domain_hi"], dtype=np.float64), attrs=attrs)
    entry.raw_dtype, entry.file_shape = raw_dtype, np.asarray(ds.attrs["shape"]) if "shape" in ds.attrs else None
    if entry.kind not in KINDS:
        raise SphprepError(f"{path}: table /{name} has unknown kind {entry.kind!r}; regenerate it")
    if attr_str(ds.attrs["stored"]) != entry.stored:
        raise SphprepError(f"{path}: table /{name} stores {attr_str(ds.attrs['stored'])!r}, expected "
                           f"{entry.stored!r}; regenerate it with `sphprep tables`")
    ndim = values.ndim
    if entry.grid_lo.shape != (ndim,) or entry.grid_step.shape != (ndim,) or len(entry.axes) != ndim:
        raise SphprepError(f"{path}: table /{name} grid attributes do not match its {ndim}-D shape; regenerate it")
    if np.any(entry.grid_step <= 0):
        raise SphprepError(f"{path}: table /{name} has a non-positive grid step; regenerate it")
    return entry


def _check_entries(tables: Tables, path: Path) -> None:
    """Shapes that the lookups rely on agree (slices of one family share a shape, maps fit)."""
    plane = tables.entries["plane"]
    if plane.extra["slope"].shape != plane.values.shape:
        raise SphprepError(f"{path}: /plane_slope does not match /plane; regenerate the tables")
    for family in ("edges/", "vertices/"):
        shapes = {e.shape for k, e in tables.entries.items() if k.startswith(family)}
        if len(shapes) > 1:
            raise SphprepError(f"{path}: the {family[:-1]} tables have different shapes {sorted(shapes)}; "
                               "regenerate the tables")
    if tables.scope == "scene":
        m = tables.scene_map
        n_slices = sum(k.startswith("edges/") for k in tables.entries)
        n_shapes = sum(k.startswith("vertices/") for k in tables.entries)
        es = np.asarray(m["edge_slice"])
        vs = np.asarray(m["vertex_shape"])
        if es.size and (es.max() >= n_slices or es.min() < -1):
            raise SphprepError(f"{path}: /scene_map/edge_slice refers to missing slices; regenerate the tables")
        if vs.size and (vs.max() >= n_shapes or vs.min() < -1):
            raise SphprepError(f"{path}: /scene_map/vertex_shape refers to missing shapes; regenerate the tables")
        if (np.asarray(m["vertex_rotation"]).shape != (vs.size, 3, 3)
                or np.asarray(m["vertex_support"]).shape != vs.shape):
            raise SphprepError(f"{path}: /scene_map arrays disagree in size; regenerate the tables")


#: expected (kind, number of axes) of each table by where it lives
_LAYOUT = {"plane": ("plane", 1), "edge": ("edge", 3), "octant": ("vertex", 3), "edges/": ("edge", 2),
           "vertices/": ("vertex", 3)}


def _layout(name: str) -> tuple[str, int]:
    return _LAYOUT.get(name) or _LAYOUT[name.split("/")[0] + "/"]


def _positive(value) -> bool:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return False
    return math.isfinite(v) and v > 0


def _check_ranges(tables: Tables, path: Path) -> None:
    """The attributes the lookups use lie where the format says (a damaged or hand-edited file is refused)."""
    def bad(what: str) -> None:
        raise SphprepError(f"{path}: {what}; the file is damaged, regenerate it with `sphprep tables`")

    for name, e in tables.entries.items():
        kind, ndim = _layout(name)
        if e.kind != kind or e.values.ndim != ndim:
            bad(f"table /{name} is a {e.values.ndim}-D {e.kind} table, expected a {ndim}-D {kind} table")
        want = np.float64 if kind == "plane" else np.dtype(tables.storage_dtype)
        for arr in (e.grid_lo, e.grid_step, e.domain_lo, e.domain_hi):
            if arr.shape != (ndim,) or not np.all(np.isfinite(arr)):
                bad(f"table /{name} has grid attributes that are not {ndim} finite numbers")
        if np.any(e.grid_step <= 0):
            bad(f"table /{name} has a non-positive grid step")
        if np.any(np.array(e.shape) < (2 if kind == "plane" else 4)):
            bad(f"table /{name} has too few nodes {e.shape}")
        grid_hi = e.grid_lo + e.grid_step * (np.array(e.shape) - 1)
        slack = 1e-9 * np.maximum(1.0, np.abs(grid_hi))
        if np.any(e.domain_lo >= e.domain_hi) or np.any(e.domain_lo < e.grid_lo - slack) \
                or np.any(e.domain_hi > grid_hi + slack):
            bad(f"table /{name} has a domain outside its grid")
        attr_shape = e.file_shape
        if attr_shape is not None and tuple(int(n) for n in np.ravel(attr_shape)) != e.shape:
            bad(f"table /{name} records shape {tuple(np.ravel(attr_shape))} but holds {e.shape}")
        if e.values.dtype != np.float64 or (e.raw_dtype is not None and e.raw_dtype != want):
            bad(f"table /{name} is stored as {e.raw_dtype}, expected {np.dtype(want).name}")
        for key in ("max_error", "rms_error"):
            v = _num(e.attrs.get(key))
            if not (math.isnan(v) or (math.isfinite(v) and v >= 0)):
                bad(f"table /{name} has {key} = {e.attrs.get(key)!r}")
        if name.startswith("edges/"):
            beta = _num(e.attrs.get("beta"))
            if not (0 < beta < math.pi):
                bad(f"edge slice /{name} has beta = {e.attrs.get('beta')!r}, outside (0, pi)")
        if name == "octant":
            for key in ("support_corner", "support_saddle"):
                if not _positive(e.attrs.get(key)):
                    bad(f"/octant has {key} = {e.attrs.get(key)!r}, not a positive radius")
        if name.startswith("vertices/"):
            for key in ("radius", "support"):
                if not _positive(e.attrs.get(key)):
                    bad(f"vertex table /{name} has {key} = {e.attrs.get(key)!r}, not a positive radius")
            rays, normals = (np.asarray(e.attrs.get(k, np.zeros(0)), dtype=np.float64)
                             for k in ("rays_local", "normals_local"))
            if rays.ndim != 2 or rays.shape[1:] != (3,) or rays.shape != normals.shape or len(rays) < 3 \
                    or not np.all(np.isfinite(rays)) or not np.all(np.isfinite(normals)):
                bad(f"vertex table /{name} has a malformed cone (rays_local, normals_local)")
    if tables.scope == "scene":
        m = tables.scene_map
        rot = np.asarray(m["vertex_rotation"], dtype=np.float64)
        sup = np.asarray(m["vertex_support"], dtype=np.float64)
        if rot.size and (not np.all(np.isfinite(rot))
                         or np.max(np.abs(np.einsum("sij,skj->sik", rot, rot) - np.eye(3))) > 1e-9
                         or np.min(np.linalg.det(rot)) < 0):
            bad("/scene_map/vertex_rotation holds matrices that are not rotations")
        if sup.size and not (np.all(np.isfinite(sup)) and sup.min() >= 0):
            bad("/scene_map/vertex_support holds negative or non-finite radii")
        for key in ("edge_slice", "vertex_shape"):
            if np.asarray(m[key]).dtype.kind not in "iu":
                bad(f"/scene_map/{key} does not hold integers")


def describe(path: str | os.PathLike) -> str:
    """Multi-line description of a tables file (used by ``sphprep info``)."""
    return load_tables(path).describe()


# ---------------------------------------------------------------------------------------------
# compatibility
# ---------------------------------------------------------------------------------------------

def check_compatible(scene: Any, tables: Tables) -> None:
    """Refuse a scene/tables pair whose kernel (when the scene records one), h (when the scene
    records one) or, for scene tables, scene differ. The one compatibility check: TableBlocks runs it."""
    kernel = getattr(scene, "kernel", None)
    if kernel and str(kernel) != tables.kernel:
        raise SphprepError(f"the scene was prepared for kernel {kernel!r} but the tables are for {tables.kernel!r}; "
                           "bake tables for the scene's kernel")
    h = getattr(scene, "h", None)
    if h is not None and not math.isclose(float(h), float(tables.h), rel_tol=H_RTOL, abs_tol=0.0):
        raise SphprepError(f"the scene was prepared for h = {float(h):g} but the tables are set for h = "
                           f"{float(tables.h):g}; use tables for the same h (default_tables(kernel, h={float(h):g}))")
    if tables.scope == "scene":
        fp = scene.fingerprint
        if fp != tables.scene_fingerprint:
            raise SphprepError(f"these tables were baked for another scene (fingerprint "
                               f"{tables.scene_fingerprint[:12]}, this scene {str(fp)[:12]}); "
                               "re-bake with `sphprep tables --scene`")
        m = tables.scene_map
        if len(m["edge_slice"]) != len(np.asarray(scene.edge_beta)) or \
                len(m["vertex_shape"]) != len(np.asarray(scene.vertex_position).reshape(-1, 3)):
            raise SphprepError("the scene tables' edge/vertex maps do not match this scene's features; re-bake them")


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------

def _entry_dtype(entry: TableEntry, storage: np.dtype) -> np.dtype:
    """The plane table (a few hundred values) stays float64: float32 rounding over its fine grid
    would cost 1e-5 in dS1/dd; ``storage_dtype`` applies to the 2D/3D tables."""
    return np.dtype(np.float64) if entry.kind == "plane" else np.dtype(storage)


#: datasets at least this large are stored with the standard shuffle + deflate filters
COMPRESS_MIN = 4096


def _filters(data: np.ndarray) -> dict:
    """Shuffle + gzip for large tables (built into every HDF5 build; ~45 % smaller on float32 tables)."""
    if data.size < COMPRESS_MIN:
        return {}
    return {"compression": "gzip", "compression_opts": 6, "shuffle": True, "chunks": data.shape}


def _disk_bytes(f, name: str) -> int:
    """Bytes a table's dataset and its extra datasets (e.g. /plane_slope) occupy in the file."""
    total = f[name].id.get_storage_size()
    parent = f[name].parent
    for key in parent.keys():
        obj = parent[key]
        if isinstance(obj, h5py.Dataset) and attr_str(obj.attrs.get("of", "")) == name:
            total += obj.id.get_storage_size()
    return int(total)


def _digest(data: np.ndarray) -> str:
    """SHA-256 of an array's bytes in little-endian order (what a C reader sees after H5Dread)."""
    arr = np.ascontiguousarray(data)
    if arr.dtype.byteorder == ">":
        arr = arr.byteswap().view(arr.dtype.newbyteorder("<"))
    return hashlib.sha256(arr.tobytes()).hexdigest()


def _num(val) -> float:
    try:
        return float(val)
    except (TypeError, ValueError):
        return math.nan


def _attr_value(val):
    if isinstance(val, (bool, np.bool_)):
        return np.int8(bool(val))
    if isinstance(val, (dict, list, tuple)) and not (isinstance(val, (list, tuple)) and val
                                                     and all(isinstance(v, (int, float)) for v in val)):
        return json.dumps(val, default=_json_default)
    if val is None:
        return math.nan
    return val


def _from_attr(val):
    if isinstance(val, (bytes, str)):
        s = attr_str(val)
        if s[:1] in "[{":
            try:
                return json.loads(s)
            except ValueError:
                return s
        return s
    if isinstance(val, np.ndarray):
        return val
    if isinstance(val, np.generic):
        return val.item()
    return val


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


__all__ = ["Tables", "TableEntry", "load_tables", "describe", "check_compatible", "KERNEL_NAMES"]
