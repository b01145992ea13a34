"""The scene HDF5 schema in one place (docs/scene-format.md): the field list, atomic write, validated read.

:class:`SceneData` declares every array of a scene ONCE, each field with its dataset path, stored
dtype, trailing shape and the count its first axis must equal; :func:`write_scene` and
:func:`read_scene` derive the file layout from those declarations. Only numpy and h5py are used,
so the runtime reads scene files with this module alone (``sphprep.prep.Scene`` subclasses
:class:`SceneData` with mesh preparation and reporting).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ._version import __version__
from .errors import SphprepError, check_h
from .h5io import SCHEMA_VERSIONS, atomic_h5, attr_str, open_h5, read_verified

#: the kernels a scene may name (the same list as sphprep.tables_file.KERNEL_NAMES)
KERNEL_NAMES = ("poly6", "cubic", "wendland")

FLUID_SIDES = ("outside", "inside")
REGENERATE = "regenerate it with `sphprep mesh`"


def _array(path: str, dtype: str, trailing: tuple[int, ...], count: str, optional: bool = False) -> Any:
    """A scene array field: stored at ``path`` as ``dtype``, shape (count, *trailing). An ``optional``
    field may be absent from a file (older writers) and is then computed on reading (:data:`DEFAULTS`)."""
    meta = {"path": path, "dtype": dtype, "trailing": trailing, "count": count, "optional": optional}
    if optional:
        return field(default=None, metadata=meta)
    return field(metadata=meta)


@dataclass(eq=False)
class SceneData:
    """The arrays and attributes of a scene file (counts: V vertices, F faces, B bodies, K open
    edges, P facets, E shared edges, S shared vertices, N = sum of valences)."""

    vertices: np.ndarray = _array("mesh/vertices", "f8", (3,), "V")
    faces: np.ndarray = _array("mesh/faces", "i8", (3,), "F")
    face_normals: np.ndarray = _array("mesh/face_normals", "f8", (3,), "F")
    face_facet: np.ndarray = _array("mesh/face_facet", "i8", (), "F")
    face_body: np.ndarray = _array("mesh/face_body", "i8", (), "F")
    body_closed: np.ndarray = _array("mesh/body_closed", "bool", (), "B")
    body_depth: np.ndarray = _array("mesh/body_depth", "i8", (), "B")
    open_edges: np.ndarray = _array("mesh/open_edges", "i8", (2,), "K")
    edge_pseudonormal: np.ndarray = _array("mesh/edge_pseudonormal", "f8", (3, 3), "F")
    vertex_pseudonormal: np.ndarray = _array("mesh/vertex_pseudonormal", "f8", (3,), "V")
    facet_normal: np.ndarray = _array("facets/normal", "f8", (3,), "P")
    facet_point: np.ndarray = _array("facets/point", "f8", (3,), "P")
    facet_area: np.ndarray = _array("facets/area", "f8", (), "P")
    facet_offset: np.ndarray = _array("facets/offset", "f8", (), "P")
    edge_facets: np.ndarray = _array("edges/facets", "i8", (2,), "E")
    edge_points: np.ndarray = _array("edges/points", "f8", (2, 3), "E")
    edge_vertices: np.ndarray = _array("edges/vertices", "i8", (2,), "E")
    edge_beta: np.ndarray = _array("edges/beta", "f8", (), "E")
    edge_theta_deg: np.ndarray = _array("edges/theta_deg", "f8", (), "E")
    edge_convex: np.ndarray = _array("edges/convex", "bool", (), "E")
    vertex_index: np.ndarray = _array("vertices/index", "i8", (), "S")
    vertex_position: np.ndarray = _array("vertices/position", "f8", (3,), "S")
    vertex_type: np.ndarray = _array("vertices/type", "i1", (), "S")
    vertex_offsets: np.ndarray = _array("vertices/offsets", "i8", (), "S+1")
    vertex_facets: np.ndarray = _array("vertices/facets", "i8", (), "N")
    vertex_edges: np.ndarray = _array("vertices/edges", "i8", (), "N")
    vertex_rays: np.ndarray = _array("vertices/rays", "f8", (3,), "N")
    vertex_sector_angle: np.ndarray = _array("vertices/sector_angle", "f8", (), "N")
    #: largest distance (world units) of a facet's vertices from its plane; computed when absent
    facet_deviation: np.ndarray = _array("facets/deviation", "f8", (), "P", optional=True)
    # root attributes
    fluid: str = "outside"
    n_bodies: int = 0
    source_name: str = ""
    source_sha256: str = ""
    signed_volume: float = 0.0
    h: float | None = None
    kernel: str | None = None
    tolerances: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    fingerprint: str = ""
    sphprep_version: str = __version__
    created: str = ""

    def __post_init__(self):
        if self.facet_deviation is None and self.vertices is not None:
            self.facet_deviation = facet_deviation(self.vertices, self.faces, self.face_facet, self.facet_normal,
                                                   self.facet_offset)

    # ---- counts ----------------------------------------------------------------------------
    @property
    def n_facets(self) -> int:
        return len(self.facet_area)

    @property
    def n_edges(self) -> int:
        return len(self.edge_beta)

    @property
    def n_shared_vertices(self) -> int:
        return len(self.vertex_index)

    @property
    def watertight(self) -> bool:
        return len(self.open_edges) == 0

    @property
    def container(self) -> bool:
        """The container test: a negative signed volume means the solid is unbounded (fluid inside)."""
        return is_container(self.signed_volume)

    def vertex_slice(self, s: int) -> slice:
        """Slice of ``vertex_facets`` / ``vertex_edges`` / ``vertex_rays`` belonging to shared vertex ``s``."""
        return slice(int(self.vertex_offsets[s]), int(self.vertex_offsets[s + 1]))

    def array_fields(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in ARRAY_FIELDS}

    def other_fields(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(SceneData) if "path" not in f.metadata}


#: the array fields of :class:`SceneData`, in file order
ARRAY_FIELDS = tuple(f for f in dataclasses.fields(SceneData) if "path" in f.metadata)
#: root attributes every scene file carries (beyond h5io's provenance)
ROOT_ATTRS = ("source_name", "source_sha256", "fingerprint", "fluid", "n_bodies", "h", "kernel", "signed_volume",
              "tolerances", "warnings", "stats")


def is_container(signed_volume: float) -> bool:
    """The container test, in one place: the oriented mesh's signed volume is negative."""
    return float(signed_volume) < 0.0


def scene_fingerprint(vertices: np.ndarray, faces: np.ndarray, fluid: str) -> str:
    """SHA-256 over vertices (float64, C order), faces (int64, C order) and the fluid side (UTF-8)."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    digest.update(fluid.encode("utf-8"))
    return digest.hexdigest()


#: facets farther than this (units of h) from their plane take the runtime's exact path: an offset
#: delta moves S1 by up to ~1.7 delta/h, so 1e-7 h keeps that below the tables' error
PLANAR_TOL = 1e-7


def facet_deviation(vertices, faces, face_facet, facet_normal, facet_offset) -> np.ndarray:
    """(P,) largest ``|n . v - offset|`` over the vertices of each facet's faces (world units): how far
    the facet is from planar. The runtime sends facets beyond PLANAR_TOL h to its exact path."""
    V = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    ff = np.asarray(face_facet, dtype=np.int64).reshape(-1)
    fn = np.asarray(facet_normal, dtype=np.float64).reshape(-1, 3)
    foff = np.asarray(facet_offset, dtype=np.float64).reshape(-1)
    out = np.zeros(len(fn))
    if len(F):
        dev = np.abs(np.einsum("fkj,fj->fk", V[F], fn[ff]) - foff[ff][:, None]).max(axis=1)
        np.maximum.at(out, ff, dev)
    return out


#: |n_i . n_j| tolerance for calling a trihedral vertex orthogonal: the baker serves such vertices,
#: and the runtime looks them up, from the octant table (docs/method.md §3)
ORTHOGONAL_TOL = 1e-6
#: the orthogonal vertices the octant table serves, by their number of solid octants: a corner (1
#: convex, 7 concave) or a saddle (3 or 5); the table records each kind's residual support. An even
#: count is no trihedral vertex: the octants join into a wedge or a half-space there.
OCTANT_SOLID_KIND = {1: "corner", 7: "corner", 3: "saddle", 5: "saddle"}


def orthogonal_octants(rays: np.ndarray, normals: np.ndarray, tol: float = ORTHOGONAL_TOL) -> np.ndarray | None:
    """Solid octants (8,) bool of an orthogonal trihedral vertex, indexed 4 (s_0<0) + 2 (s_1<0) + (s_2<0)
    for the octant {sign(n_k . x) = s_k}, or None if the vertex is not one.

    The quadrant of plane k bounding an octant either lies on facet k (then the octant is solid
    exactly when it is behind n_k) or not (then it joins the octant across plane k)."""
    if len(normals) != 3 or np.max(np.abs(normals @ normals.T - np.eye(3))) > tol:
        return None
    signs = np.array([[1 - 2 * ((o >> (2 - k)) & 1) for k in range(3)] for o in range(8)], dtype=np.float64)
    parent = list(range(8))

    def find(o):
        while parent[o] != o:
            o = parent[o]
        return o

    fixed = []
    for o in range(8):
        for k in range(3):
            w = sum(signs[o, j] * normals[j] for j in range(3) if j != k)
            r0, r1, n = rays[k], rays[(k + 1) % 3], normals[k]
            span = np.arctan2(n @ np.cross(r0, r1), r0 @ r1) % (2 * np.pi) or 2 * np.pi
            ang = np.arctan2(n @ np.cross(r0, w), r0 @ w) % (2 * np.pi)
            if 0.0 < ang < span:
                fixed.append((o, signs[o, k] < 0))
            else:
                parent[find(o)] = find(o ^ (1 << (2 - k)))
    label: dict[int, bool] = {}
    for o, solid in fixed:
        if label.setdefault(find(o), solid) != solid:
            return None
    if any(find(o) not in label for o in range(8)):
        return None
    return np.array([label[find(o)] for o in range(8)], dtype=bool)


def write_scene(path: str | os.PathLike, scene: SceneData, force: bool = False) -> Path:
    """Write a scene file atomically (temporary file, then rename); refuse to overwrite without ``force``."""
    path = Path(path)
    with atomic_h5(path, "scene", force=force) as f:
        for fd in ARRAY_FIELDS:
            dtype = "u1" if fd.metadata["dtype"] == "bool" else fd.metadata["dtype"]
            group, name = fd.metadata["path"].split("/")
            f.require_group(group).create_dataset(name, data=np.asarray(getattr(scene, fd.name)).astype(dtype))
        f["vertices/type"].attrs["codes"] = "0 concave, 1 convex, 2 saddle"
        f["edges/convex"].attrs["codes"] = "1 convex (theta > 180 deg), 0 concave"
        f.attrs["source_name"] = scene.source_name
        f.attrs["source_sha256"] = scene.source_sha256
        f.attrs["fingerprint"] = scene.fingerprint
        f.attrs["fluid"] = scene.fluid
        f.attrs["n_bodies"] = int(scene.n_bodies)
        f.attrs["h"] = float("nan") if scene.h is None else float(scene.h)
        f.attrs["kernel"] = scene.kernel or ""
        f.attrs["signed_volume"] = float(scene.signed_volume)
        f.attrs["tolerances"] = json.dumps(scene.tolerances)
        f.attrs["warnings"] = json.dumps(list(scene.warnings))
        f.attrs["stats"] = json.dumps(scene.stats)
    return path


def read_scene_fields(path: str | os.PathLike) -> dict[str, Any]:
    """Every field of a scene file as keyword arguments of :class:`SceneData` (or a subclass),
    validated: kind, version, completeness, shapes, sizes, value ranges, the fingerprint and the
    content checksum (h5io), so a damaged file is refused in one line and never read as other data."""
    path = Path(path)
    with open_h5(path, "scene") as f:
        return read_verified(f, path, lambda: _read_fields(f, path))


def _read_fields(f, path: Path) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for fd in ARRAY_FIELDS:
        where, trailing = fd.metadata["path"], fd.metadata["trailing"]
        if where not in f:
            if fd.metadata["optional"]:
                continue
            raise SphprepError(f"{path} is not a complete scene file: dataset /{where} is missing; {REGENERATE}")
        ds = f[where]
        if not isinstance(ds, h5py.Dataset):
            raise SphprepError(f"{path}: /{where} is not a dataset; {REGENERATE}")
        data = ds[()]
        if not isinstance(data, np.ndarray) or data.ndim == 0 or data.shape[1:] != trailing:
            raise SphprepError(f"{path}: dataset /{where} has shape {np.shape(data)}, expected (n, "
                               f"{', '.join(map(str, trailing))}); {REGENERATE}")
        if data.dtype.kind not in "biuf":
            raise SphprepError(f"{path}: dataset /{where} holds {data.dtype} values, not numbers; {REGENERATE}")
        values[fd.name] = data.astype(fd.metadata["dtype"])
    missing = [a for a in ROOT_ATTRS if a not in f.attrs]
    if missing:
        raise SphprepError(f"{path} is not a complete scene file: attributes {', '.join(missing)} are missing; "
                           f"{REGENERATE}")
    attrs = {a: f.attrs[a] for a in ROOT_ATTRS}
    version = attr_str(f.attrs.get("sphprep_version", ""))
    created = attr_str(f.attrs.get("created", ""))
    try:
        h = float(attrs["h"])
        kernel = attr_str(attrs["kernel"])
        values.update(
            fluid=attr_str(attrs["fluid"]), n_bodies=_count(attrs["n_bodies"]),
            source_name=attr_str(attrs["source_name"]), source_sha256=attr_str(attrs["source_sha256"]),
            signed_volume=float(attrs["signed_volume"]), h=None if np.isnan(h) else h, kernel=kernel or None,
            tolerances=_json(attrs["tolerances"], dict), warnings=_json(attrs["warnings"], list),
            stats=_json(attrs["stats"], dict), fingerprint=attr_str(attrs["fingerprint"]),
            sphprep_version=version, created=created)
    except (TypeError, ValueError, OverflowError) as exc:
        raise SphprepError(f"{path} has unreadable scene attributes ({exc}); {REGENERATE}") from None
    check_consistent(values, path)
    if values.get("facet_deviation") is None:  # written before /facets/deviation existed
        values["facet_deviation"] = facet_deviation(values["vertices"], values["faces"], values["face_facet"],
                                                    values["facet_normal"], values["facet_offset"])
    return values


def _count(value) -> int:
    n = int(value)
    if n != value or n < 0:
        raise ValueError(f"n_bodies = {value!r}")
    return n


def _json(value, kind: type):
    out = json.loads(attr_str(value))
    if not isinstance(out, kind):
        raise ValueError(f"expected a JSON {kind.__name__}")
    return out


def read_scene(path: str | os.PathLike) -> SceneData:
    """Read and validate a scene file into plain arrays (no mesh-preparation code involved)."""
    return SceneData(**read_scene_fields(path))


def check_consistent(values: dict[str, Any], path: Path) -> None:
    """Sizes agree with each other and the content hash matches: the file is what was written."""
    offsets = values["vertex_offsets"]
    sizes = {"V": len(values["vertices"]), "F": len(values["faces"]), "B": values["n_bodies"],
             "K": len(values["open_edges"]), "P": len(values["facet_normal"]), "E": len(values["edge_facets"]),
             "S": len(values["vertex_index"]), "N": int(offsets[-1]) if len(offsets) else -1}
    sizes["S+1"] = sizes["S"] + 1
    for fd in ARRAY_FIELDS:
        if values.get(fd.name) is None:  # an optional field the file lacks
            continue
        n, want = len(values[fd.name]), sizes[fd.metadata["count"]]
        if n != want:
            raise SphprepError(f"{path}: {fd.name} has {n} rows, expected {want}; the file is inconsistent, "
                               f"{REGENERATE}")
    if values["fluid"] not in FLUID_SIDES:
        raise SphprepError(f"{path}: fluid attribute is {values['fluid']!r}, expected 'outside' or 'inside'")
    check_ranges(values, sizes, path)
    if scene_fingerprint(values["vertices"], values["faces"], values["fluid"]) != values["fingerprint"]:
        raise SphprepError(f"{path}: the mesh does not match its fingerprint (the file was modified or damaged); "
                           f"{REGENERATE}")


#: index arrays and the count their entries index into (-1 never allowed)
INDEX_RANGES = {"faces": "V", "face_facet": "P", "face_body": "B", "open_edges": "V", "edge_facets": "P",
                "edge_vertices": "V", "vertex_index": "V", "vertex_facets": "P", "vertex_edges": "E"}
#: float arrays that must hold unit vectors (rows)
UNIT_FIELDS = ("face_normals", "facet_normal", "vertex_rays")


def check_ranges(values: dict[str, Any], sizes: dict[str, int], path: Path) -> None:
    """Every value lies where the format says it can (a damaged or hand-edited file is refused here)."""
    def bad(what: str) -> None:
        raise SphprepError(f"{path}: {what}; the file is damaged, {REGENERATE}")

    for fd in ARRAY_FIELDS:
        arr = values.get(fd.name)
        if arr is not None and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            bad(f"{fd.name} holds non-finite values")
    for name, count in INDEX_RANGES.items():
        arr = values[name]
        if arr.size and (arr.min() < 0 or arr.max() >= sizes[count]):
            bad(f"{name} holds indices outside [0, {sizes[count]})")
    for name in UNIT_FIELDS:
        arr = values[name]
        if arr.size and np.max(np.abs(np.einsum("ij,ij->i", arr, arr) - 1.0)) > 1e-6:
            bad(f"{name} holds vectors that are not of unit length")
    offsets = values["vertex_offsets"]
    if len(offsets) == 0 or offsets[0] != 0 or np.any(np.diff(offsets) < 0):
        bad("vertex_offsets do not start at 0 and increase")
    beta = values["edge_beta"]
    if beta.size and not (beta.min() > 0 and beta.max() < np.pi):
        bad("edges/beta lies outside (0, pi)")
    theta = values["edge_theta_deg"]
    if theta.size and not (theta.min() > 0 and theta.max() < 360):
        bad("edges/theta_deg lies outside (0, 360)")
    if values["vertex_type"].size and not np.isin(values["vertex_type"], (0, 1, 2)).all():
        bad("vertices/type holds codes other than 0, 1, 2")
    angle = values["vertex_sector_angle"]
    if angle.size and not (angle.min() > 0 and angle.max() <= 2 * np.pi + 1e-9):
        bad("vertices/sector_angle lies outside (0, 2 pi]")
    for name in ("facet_area", "facet_deviation"):
        arr = values.get(name)
        if arr is not None and arr.size and arr.min() < 0:
            bad(f"{name} is negative")
    if values["h"] is not None:
        check_h(values["h"], f"{path}: attribute h")
    if not np.isfinite(values["signed_volume"]):
        bad("signed_volume is not finite")
    if values["kernel"] is not None and values["kernel"] not in KERNEL_NAMES:
        bad(f"kernel attribute {values['kernel']!r} is not one of {', '.join(KERNEL_NAMES)}")


SCHEMA_VERSION = SCHEMA_VERSIONS["scene"]
