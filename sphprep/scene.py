"""The boundary Scene: the prepared mesh with its facets, shared edges and shared vertices.

Owns :class:`Scene` (arrays named as in docs/architecture.md), :func:`prepare_mesh`
(mesh -> Scene: ``sphprep.mesh`` then ``sphprep.features``), the versioned HDF5
scene file (:meth:`Scene.save`, :func:`load_scene`; layout in docs/scene-format.md)
and :meth:`Scene.summary`, the dict that ``sphprep mesh --json`` prints.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._version import __version__
from .errors import SphprepError
from .features import DEFAULT_COPLANAR_TOL_DEG, VERTEX_TYPE_NAMES, find_features, support_warnings
from .h5io import atomic_h5, attr_str, open_h5
from .mesh import FLUID_SIDES, clean_mesh, load_mesh

#: HDF5 layout: (group, dataset) -> (Scene attribute, dtype stored, trailing shape)
_LAYOUT = {
    ("mesh", "vertices"): ("vertices", "f8", (3,)),
    ("mesh", "faces"): ("faces", "i8", (3,)),
    ("mesh", "face_normals"): ("face_normals", "f8", (3,)),
    ("mesh", "face_facet"): ("face_facet", "i8", ()),
    ("mesh", "face_body"): ("face_body", "i8", ()),
    ("mesh", "body_closed"): ("body_closed", "u1", ()),
    ("mesh", "body_depth"): ("body_depth", "i8", ()),
    ("mesh", "open_edges"): ("open_edges", "i8", (2,)),
    ("facets", "normal"): ("facet_normal", "f8", (3,)),
    ("facets", "point"): ("facet_point", "f8", (3,)),
    ("facets", "area"): ("facet_area", "f8", ()),
    ("facets", "offset"): ("facet_offset", "f8", ()),
    ("edges", "facets"): ("edge_facets", "i8", (2,)),
    ("edges", "points"): ("edge_points", "f8", (2, 3)),
    ("edges", "vertices"): ("edge_vertices", "i8", (2,)),
    ("edges", "beta"): ("edge_beta", "f8", ()),
    ("edges", "theta_deg"): ("edge_theta_deg", "f8", ()),
    ("edges", "convex"): ("edge_convex", "u1", ()),
    ("vertices", "index"): ("vertex_index", "i8", ()),
    ("vertices", "position"): ("vertex_position", "f8", (3,)),
    ("vertices", "type"): ("vertex_type", "i1", ()),
    ("vertices", "offsets"): ("vertex_offsets", "i8", ()),
    ("vertices", "facets"): ("vertex_facets", "i8", ()),
    ("vertices", "edges"): ("vertex_edges", "i8", ()),
}
_BOOL_FIELDS = {"body_closed", "edge_convex"}
#: which count each array's first axis must equal (checked on load)
_SIZE_OF = {
    "vertices": "V", "faces": "F", "face_normals": "F", "face_facet": "F", "face_body": "F",
    "body_closed": "B", "body_depth": "B", "facet_normal": "P", "facet_point": "P", "facet_area": "P",
    "facet_offset": "P", "edge_facets": "E", "edge_points": "E", "edge_vertices": "E", "edge_beta": "E",
    "edge_theta_deg": "E", "edge_convex": "E", "vertex_index": "S", "vertex_position": "S", "vertex_type": "S",
    "vertex_facets": "N", "vertex_edges": "N",
}
_ROOT_ATTRS = ("source_name", "source_sha256", "fingerprint", "fluid", "n_bodies", "h", "signed_volume",
               "tolerances", "warnings", "stats")


def scene_fingerprint(vertices: np.ndarray, faces: np.ndarray, fluid: str) -> str:
    """SHA-256 over vertices (float64, C order), faces (int64, C order) and the fluid side (UTF-8)."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    digest.update(fluid.encode("utf-8"))
    return digest.hexdigest()


@dataclass(eq=False)
class Scene:
    """A prepared boundary: every array of docs/architecture.md plus provenance.

    Build one with :func:`prepare_mesh` (or :meth:`from_arrays`), write it with
    :meth:`save`, read it back with :func:`load_scene`.  ``vertex_type`` codes:
    0 concave, 1 convex, 2 saddle (``VERTEX_TYPE_NAMES``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_normals: np.ndarray
    face_facet: np.ndarray
    face_body: np.ndarray
    body_closed: np.ndarray
    body_depth: np.ndarray
    open_edges: np.ndarray
    facet_normal: np.ndarray
    facet_point: np.ndarray
    facet_area: np.ndarray
    facet_offset: np.ndarray
    edge_facets: np.ndarray
    edge_points: np.ndarray
    edge_vertices: np.ndarray
    edge_beta: np.ndarray
    edge_theta_deg: np.ndarray
    edge_convex: np.ndarray
    vertex_index: np.ndarray
    vertex_position: np.ndarray
    vertex_type: np.ndarray
    vertex_offsets: np.ndarray
    vertex_facets: np.ndarray
    vertex_edges: np.ndarray
    fluid: str
    n_bodies: int
    source_name: str
    source_sha256: str
    signed_volume: float
    h: float | None = None
    tolerances: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    fingerprint: str = ""
    sphprep_version: str = __version__
    created: str = ""

    ARRAY_FIELDS = tuple(name for name, _, _ in _LAYOUT.values())

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(cls, vertices, faces, fluid: str = "outside", weld_tol: float | None = None,
                    coplanar_tol_deg: float | None = None, h: float | None = None,
                    allow_open: bool = False) -> "Scene":
        """Prepare a Scene from in-memory (V,3) vertices and (F,3) triangles (see :func:`prepare_mesh`)."""
        return prepare_mesh((vertices, faces), fluid=fluid, weld_tol=weld_tol, coplanar_tol_deg=coplanar_tol_deg,
                            h=h, allow_open=allow_open)

    # ------------------------------------------------------------------ counts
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

    def vertex_slice(self, s: int) -> slice:
        """Slice of ``vertex_facets`` / ``vertex_edges`` belonging to shared vertex ``s``."""
        return slice(int(self.vertex_offsets[s]), int(self.vertex_offsets[s + 1]))

    # ------------------------------------------------------------------ reporting
    def summary(self) -> dict:
        """Counts, angle histogram, tolerances and warnings; exactly what ``sphprep mesh --json`` prints."""
        theta = np.round(self.edge_theta_deg, 2)
        values, counts = np.unique(theta, return_counts=True)
        hist = {f"{v:.2f}": int(c) for v, c in zip(values, counts)}
        types = np.bincount(self.vertex_type.astype(np.int64), minlength=3)
        return {
            "vertices": int(len(self.vertices)),
            "faces": int(len(self.faces)),
            "facets": self.n_facets,
            "bodies": int(self.n_bodies),
            "fluid": self.fluid,
            "watertight": bool(self.watertight),
            "open_edges": int(len(self.open_edges)),
            "welded_vertices": int(self.stats.get("welded_vertices", 0)),
            "removed_faces": int(self.stats.get("removed_faces", 0)),
            "removed_degenerate_faces": int(self.stats.get("degenerate_faces", 0)),
            "removed_duplicate_faces": int(self.stats.get("duplicate_faces", 0)),
            "shared_edges": {
                "total": self.n_edges,
                "concave": int(np.count_nonzero(~self.edge_convex)),
                "convex": int(np.count_nonzero(self.edge_convex)),
                "fluid_angles_deg": hist,
            },
            "shared_vertices": {
                "total": self.n_shared_vertices,
                **{name: int(types[k]) for k, name in enumerate(VERTEX_TYPE_NAMES)},
            },
            "vertex_type_codes": {name: k for k, name in enumerate(VERTEX_TYPE_NAMES)},
            "signed_volume": float(self.signed_volume),
            "h": self.h,
            "tolerances": dict(self.tolerances),
            "source": {"name": self.source_name, "sha256": self.source_sha256},
            "fingerprint": self.fingerprint,
            "warnings": list(self.warnings),
        }

    def report(self) -> str:
        """Short human-readable report: counts, bodies, fluid-angle histogram, warnings."""
        s = self.summary()
        lines = [
            f"source      {self.source_name}  (sha256 {self.source_sha256[:12]}...)",
            f"fluid       {self.fluid} ({'obstacle: normals outward' if self.fluid == 'outside' else 'container: normals inward'})",
            f"mesh        {s['vertices']} vertices, {s['faces']} faces, {s['bodies']} "
            f"bod{'y' if s['bodies'] == 1 else 'ies'}"
            + (f" ({int(np.count_nonzero(self.body_depth))} nested)" if np.any(self.body_depth) else "")
            + f", {'closed' if s['watertight'] else str(s['open_edges']) + ' open edges'}",
            f"cleaning    welded {s['welded_vertices']} vertices, removed {s['removed_degenerate_faces']} degenerate "
            f"and {s['removed_duplicate_faces']} duplicate faces",
            f"facets      {s['facets']}",
            f"edges       {s['shared_edges']['total']} shared ({s['shared_edges']['concave']} concave, "
            f"{s['shared_edges']['convex']} convex)",
            f"vertices    {s['shared_vertices']['total']} shared ({s['shared_vertices']['concave']} concave, "
            f"{s['shared_vertices']['convex']} convex, {s['shared_vertices']['saddle']} saddle)",
        ]
        if self.n_edges:
            lines.append("fluid opening angles (deg):")
            lines.extend(_histogram_lines(self.edge_theta_deg))
        if self.h is not None:
            lines.append(f"support radius h = {self.h:g}")
        if self.warnings:
            lines.append(f"warnings ({len(self.warnings)}):")
            lines.extend(f"  - {w}" for w in self.warnings)
        else:
            lines.append("warnings    none" + ("" if self.h is not None else " (pass --h to check thin walls and small features)"))
        return "\n".join(lines)

    # ------------------------------------------------------------------ file
    def save(self, path: str | os.PathLike, force: bool = False) -> Path:
        """Write the scene file atomically (temporary file, then rename); refuse to overwrite without ``force``."""
        path = Path(path)
        with atomic_h5(path, "scene", force=force) as f:
            for (group, name), (attr, dtype, _) in _LAYOUT.items():
                data = np.asarray(getattr(self, attr)).astype(dtype)
                f.require_group(group).create_dataset(name, data=data)
            f["vertices/type"].attrs["codes"] = "0 concave, 1 convex, 2 saddle"
            f["edges/convex"].attrs["codes"] = "1 convex (theta > 180 deg), 0 concave"
            f.attrs["source_name"] = self.source_name
            f.attrs["source_sha256"] = self.source_sha256
            f.attrs["fingerprint"] = self.fingerprint
            f.attrs["fluid"] = self.fluid
            f.attrs["n_bodies"] = int(self.n_bodies)
            f.attrs["h"] = float("nan") if self.h is None else float(self.h)
            f.attrs["signed_volume"] = float(self.signed_volume)
            f.attrs["tolerances"] = json.dumps(self.tolerances)
            f.attrs["warnings"] = json.dumps(list(self.warnings))
            f.attrs["stats"] = json.dumps(self.stats)
        return path


def _histogram_lines(theta_deg: np.ndarray, max_rows: int = 12) -> list[str]:
    values, counts = np.unique(np.round(theta_deg, 2), return_counts=True)
    if len(values) > max_rows:  # too many distinct angles (curved surfaces): bin them by 15 degrees
        edges = np.arange(0.0, 375.0, 15.0)
        counts, _ = np.histogram(theta_deg, bins=edges)
        rows = [(f"{edges[k]:5.0f}-{edges[k + 1]:.0f}", c) for k, c in enumerate(counts) if c]
    else:
        rows = [(f"{v:8.2f}", c) for v, c in zip(values, counts)]
    top = max(c for _, c in rows)
    return [f"  {label:>10s} {c:7d} {'#' * max(1, round(30 * c / top))}" for label, c in rows]


def prepare_mesh(source, fluid: str = "outside", weld_tol: float | None = None,
                 coplanar_tol_deg: float | None = None, h: float | None = None,
                 allow_open: bool = False) -> Scene:
    """Turn a mesh into a boundary Scene (DESIGN §2).

    ``source`` is a file path (any format trimesh reads), a ``trimesh.Trimesh`` or
    a (vertices, faces) pair.  ``fluid`` is "outside" (an obstacle; normals
    outward) or "inside" (a container; normals inward).  ``weld_tol`` is a length
    (default 1e-7 times the bounding-box diagonal), ``coplanar_tol_deg`` the largest
    angle between neighbouring faces of one facet (default 1e-2 degrees).  With
    ``h`` the scene also carries warnings about what the evaluator handles only
    approximately at that support radius.  Every refusal is a SphprepError.
    """
    if fluid not in FLUID_SIDES:
        raise SphprepError(f"fluid must be 'outside' (an obstacle) or 'inside' (a container), not {fluid!r}")
    if coplanar_tol_deg is None:
        coplanar_tol_deg = DEFAULT_COPLANAR_TOL_DEG
    coplanar_tol_deg = float(coplanar_tol_deg)
    if not (0.0 <= coplanar_tol_deg < 90.0):
        raise SphprepError(f"coplanar tolerance must be in [0, 90) degrees, got {coplanar_tol_deg}")
    if h is not None:
        h = float(h)
        if not (np.isfinite(h) and h > 0):
            raise SphprepError(f"support radius h must be a positive length, got {h}")
    raw = load_mesh(source)
    clean = clean_mesh(raw, fluid=fluid, weld_tol=weld_tol, allow_open=allow_open)
    feats = find_features(clean.vertices, clean.faces, clean.topology, coplanar_tol_deg,
                          length_tol=clean.tolerances["weld_tol"])
    warnings = list(clean.warnings) + list(feats.warnings)
    if h is not None:
        warnings += support_warnings(clean.vertices, clean.faces, feats, clean.open_edges, h)
    tolerances = dict(clean.tolerances)
    tolerances["coplanar_tol_deg"] = coplanar_tol_deg
    tri = clean.vertices[clean.faces]
    centre = clean.vertices.mean(axis=0)
    t = tri - centre
    signed_volume = float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)
    return Scene(
        vertices=clean.vertices, faces=clean.faces, face_normals=feats.face_normals, face_facet=feats.face_facet,
        face_body=clean.face_body, body_closed=clean.body_closed, body_depth=clean.body_depth,
        open_edges=clean.open_edges.astype(np.int64),
        facet_normal=feats.facet_normal, facet_point=feats.facet_point, facet_area=feats.facet_area,
        facet_offset=feats.facet_offset, edge_facets=feats.edge_facets, edge_points=feats.edge_points,
        edge_vertices=feats.edge_vertices, edge_beta=feats.edge_beta, edge_theta_deg=feats.edge_theta_deg,
        edge_convex=feats.edge_convex, vertex_index=feats.vertex_index, vertex_position=feats.vertex_position,
        vertex_type=feats.vertex_type, vertex_offsets=feats.vertex_offsets, vertex_facets=feats.vertex_facets,
        vertex_edges=feats.vertex_edges, fluid=fluid, n_bodies=clean.n_bodies, source_name=raw.source_name,
        source_sha256=raw.source_sha256, signed_volume=signed_volume, h=h, tolerances=tolerances,
        warnings=warnings, stats=clean.stats,
        fingerprint=scene_fingerprint(clean.vertices, clean.faces, fluid))


def load_scene(path: str | os.PathLike) -> Scene:
    """Read a scene file written by :meth:`Scene.save`, validating kind, version, contents and fingerprint."""
    path = Path(path)
    values: dict = {}
    with open_h5(path, "scene") as f:
        for (group, name), (attr, dtype, trailing) in _LAYOUT.items():
            if f"{group}/{name}" not in f:
                raise SphprepError(f"{path} is not a complete scene file: dataset /{group}/{name} is missing; "
                                   "regenerate it with `sphprep mesh`")
            data = f[f"{group}/{name}"][()]
            if data.shape[1:] != trailing:
                raise SphprepError(f"{path}: dataset /{group}/{name} has shape {data.shape}, expected (n, "
                                   f"{', '.join(map(str, trailing))}); regenerate it with `sphprep mesh`")
            data = data.astype(bool) if attr in _BOOL_FIELDS else data.astype(dtype)
            values[attr] = data
        missing = [a for a in _ROOT_ATTRS if a not in f.attrs]
        if missing:
            raise SphprepError(f"{path} is not a complete scene file: attributes {', '.join(missing)} are missing; "
                               "regenerate it with `sphprep mesh`")
        attrs = {a: f.attrs[a] for a in _ROOT_ATTRS}
        version = attr_str(f.attrs.get("sphprep_version", ""))
        created = attr_str(f.attrs.get("created", ""))
    try:
        h = float(attrs["h"])
        scene = Scene(
            **values,
            fluid=attr_str(attrs["fluid"]), n_bodies=int(attrs["n_bodies"]),
            source_name=attr_str(attrs["source_name"]), source_sha256=attr_str(attrs["source_sha256"]),
            signed_volume=float(attrs["signed_volume"]), h=None if np.isnan(h) else h,
            tolerances=json.loads(attr_str(attrs["tolerances"])), warnings=json.loads(attr_str(attrs["warnings"])),
            stats=json.loads(attr_str(attrs["stats"])), fingerprint=attr_str(attrs["fingerprint"]),
            sphprep_version=version, created=created)
    except (TypeError, ValueError) as exc:
        raise SphprepError(f"{path} has unreadable scene attributes ({exc}); regenerate it with `sphprep mesh`") from None
    _check_consistent(scene, path)
    return scene


def _check_consistent(scene: Scene, path: Path) -> None:
    """Sizes agree with each other and the content hash matches: the file is what was written."""
    sizes = {"V": len(scene.vertices), "F": len(scene.faces), "B": scene.n_bodies, "P": len(scene.facet_normal),
             "E": len(scene.edge_facets), "S": len(scene.vertex_index), "N": int(scene.vertex_offsets[-1])
             if len(scene.vertex_offsets) else -1}
    for attr, key in _SIZE_OF.items():
        if len(getattr(scene, attr)) != sizes[key]:
            raise SphprepError(f"{path}: {attr} has {len(getattr(scene, attr))} rows, expected {sizes[key]}; "
                               "the file is inconsistent, regenerate it with `sphprep mesh`")
    if len(scene.vertex_offsets) != sizes["S"] + 1:
        raise SphprepError(f"{path}: vertex_offsets has {len(scene.vertex_offsets)} entries, expected "
                           f"{sizes['S'] + 1}; regenerate it with `sphprep mesh`")
    if scene.fluid not in FLUID_SIDES:
        raise SphprepError(f"{path}: fluid attribute is {scene.fluid!r}, expected 'outside' or 'inside'")
    if scene_fingerprint(scene.vertices, scene.faces, scene.fluid) != scene.fingerprint:
        raise SphprepError(f"{path}: the mesh does not match its fingerprint (the file was modified or damaged); "
                           "regenerate it with `sphprep mesh`")


def describe(path: str | os.PathLike) -> str:
    """Text for ``sphprep info`` on a scene file: provenance and what it holds."""
    scene = load_scene(path)
    s = scene.summary()
    head = [
        f"file        {path}",
        f"kind        scene (schema version 1), written by sphprep {scene.sphprep_version} at {scene.created}",
        f"fingerprint {scene.fingerprint}",
        f"tolerances  weld {scene.tolerances.get('weld_tol', float('nan')):.3g}, coplanar "
        f"{scene.tolerances.get('coplanar_tol_deg', float('nan')):g} deg",
        f"volume      {s['signed_volume']:.6g} (signed; negative for a container)",
    ]
    return "\n".join(head + [scene.report()])
