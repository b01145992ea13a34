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

import numpy as np

from ._version import __version__
from .errors import SphprepError
from .h5io import SCHEMA_VERSIONS, atomic_h5, attr_str, open_h5

FLUID_SIDES = ("outside", "inside")
REGENERATE = "regenerate it with `sphprep mesh`"


def _array(path: str, dtype: str, trailing: tuple[int, ...], count: str) -> Any:
    """A scene array field: stored at ``path`` as ``dtype``, shape (count, *trailing)."""
    return field(metadata={"path": path, "dtype": dtype, "trailing": trailing, "count": count})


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
    validated: kind, version, completeness, shapes, sizes and the fingerprint."""
    path = Path(path)
    values: dict[str, Any] = {}
    with open_h5(path, "scene") as f:
        for fd in ARRAY_FIELDS:
            where, trailing = fd.metadata["path"], fd.metadata["trailing"]
            if where not in f:
                raise SphprepError(f"{path} is not a complete scene file: dataset /{where} is missing; {REGENERATE}")
            data = f[where][()]
            if data.shape[1:] != trailing:
                raise SphprepError(f"{path}: dataset /{where} has shape {data.shape}, expected (n, "
                                   f"{', '.join(map(str, trailing))}); {REGENERATE}")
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
            fluid=attr_str(attrs["fluid"]), n_bodies=int(attrs["n_bodies"]),
            source_name=attr_str(attrs["source_name"]), source_sha256=attr_str(attrs["source_sha256"]),
            signed_volume=float(attrs["signed_volume"]), h=None if np.isnan(h) else h, kernel=kernel or None,
            tolerances=json.loads(attr_str(attrs["tolerances"])), warnings=json.loads(attr_str(attrs["warnings"])),
            stats=json.loads(attr_str(attrs["stats"])), fingerprint=attr_str(attrs["fingerprint"]),
            sphprep_version=version, created=created)
    except (TypeError, ValueError) as exc:
        raise SphprepError(f"{path} has unreadable scene attributes ({exc}); {REGENERATE}") from None
    check_consistent(values, path)
    return values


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
        n, want = len(values[fd.name]), sizes[fd.metadata["count"]]
        if n != want:
            raise SphprepError(f"{path}: {fd.name} has {n} rows, expected {want}; the file is inconsistent, "
                               f"{REGENERATE}")
    if values["fluid"] not in FLUID_SIDES:
        raise SphprepError(f"{path}: fluid attribute is {values['fluid']!r}, expected 'outside' or 'inside'")
    if scene_fingerprint(values["vertices"], values["faces"], values["fluid"]) != values["fingerprint"]:
        raise SphprepError(f"{path}: the mesh does not match its fingerprint (the file was modified or damaged); "
                           f"{REGENERATE}")


SCHEMA_VERSION = SCHEMA_VERSIONS["scene"]
