"""The boundary Scene: the prepared mesh with its facets, shared edges and shared vertices.

Owns :class:`Scene` (the arrays of :class:`sphprep.scene_file.SceneData`, docs/scene-format.md,
plus reporting), :func:`prepare_mesh` (mesh -> Scene: ``prep.mesh`` then ``prep.features``, then
the vertex cones and pseudo-normals from :mod:`sphprep.geometry`), :func:`load_scene` and
:meth:`Scene.summary`, the dict that ``sphprep mesh --json`` prints. The file schema itself lives
in :mod:`sphprep.scene_file`.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sphprep.errors import SphprepError, check_h
from sphprep.geometry import (angle_weighted_normals, directed_edge_twins, edge_pseudonormals, signed_volume,
                              vertex_rays, vertex_sector_angles)
from sphprep.prep.features import DEFAULT_COPLANAR_TOL_DEG, VERTEX_TYPE_NAMES, find_features, support_warnings
from sphprep.prep.mesh import clean_mesh, load_mesh
from sphprep.scene_file import (FLUID_SIDES, PLANAR_TOL, SCHEMA_VERSION, SceneData, read_scene_fields,
                                scene_fingerprint, write_scene)
from sphprep.tables_file import KERNEL_NAMES

#: h must lie within these multiples of the mesh's bounding-box diagonal: beyond them the support
#: warnings' sampling and spatial searches overflow or run out of memory, and no SPH resolution fits
MIN_H_REL, MAX_H_REL = 1e-9, 1e6


class Scene(SceneData):
    """A prepared boundary: every array of docs/scene-format.md plus provenance.

    Build one with :func:`prepare_mesh` (or :meth:`from_arrays`), write it with
    :meth:`save`, read it back with :func:`load_scene`.  ``vertex_type`` codes:
    0 concave, 1 convex, 2 saddle (``VERTEX_TYPE_NAMES``).
    """

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(cls, vertices, faces, fluid: str = "outside", weld_tol: float | None = None,
                    coplanar_tol_deg: float | None = None, h: float | None = None,
                    allow_open: bool = False) -> "Scene":
        """Prepare a Scene from in-memory (V,3) vertices and (F,3) triangles (see :func:`prepare_mesh`)."""
        return prepare_mesh((vertices, faces), fluid=fluid, weld_tol=weld_tol, coplanar_tol_deg=coplanar_tol_deg,
                            h=h, allow_open=allow_open)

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
            "faces_split_at_caps": int(self.stats.get("faces_split_at_caps", 0)),
            "merged_bodies": int(self.stats.get("merged_bodies", 0)),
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
            "facet_deviation_max": float(self.facet_deviation.max()) if self.n_facets else 0.0,
            "facets_exact_path": self.facets_exact_path,
            "tolerances": dict(self.tolerances),
            "source": {"name": self.source_name, "sha256": self.source_sha256},
            "fingerprint": self.fingerprint,
            "warnings": list(self.warnings),
        }

    @property
    def facets_exact_path(self) -> int | None:
        """Facets farther than PLANAR_TOL h from planar (the runtime's exact path takes them); None without h."""
        if self.h is None:
            return None
        return int(np.count_nonzero(self.facet_deviation > PLANAR_TOL * self.h))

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
            f"and {s['removed_duplicate_faces']} duplicate faces"
            + (f", split {s['faces_split_at_caps']} faces where a zero-area cap had been (T-junctions)"
               if s["faces_split_at_caps"] else "")
            + (f", merged {s['merged_bodies']} overlapping or touching bodies into their union"
               if s["merged_bodies"] else ""),
            f"facets      {s['facets']}, largest deviation from planar {s['facet_deviation_max']:.3g}"
            + (f"; {s['facets_exact_path']} deviate more than {PLANAR_TOL:g} h (the evaluator integrates those "
               "exactly)" if s["facets_exact_path"] is not None else ""),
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
        return write_scene(path, self, force=force)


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
                 allow_open: bool = False, kernel: str | None = None, union: bool = True,
                 progress=None) -> Scene:
    """Turn a mesh into a boundary Scene (docs/method.md §2).

    ``source`` is a file path (any format trimesh reads), a ``trimesh.Trimesh`` or
    a (vertices, faces) pair.  ``fluid`` is "outside" (an obstacle; normals
    outward) or "inside" (a container; normals inward).  ``weld_tol`` is a length
    (default 1e-7 times the bounding-box diagonal), ``coplanar_tol_deg`` the largest
    angle between neighbouring faces of one facet (default 1e-2 degrees).  With
    ``h`` the scene also carries warnings about what the evaluator handles only
    approximately at that support radius; ``kernel`` (optional) is recorded as provenance and
    checked against the tables a Boundary pairs with the scene.  Closed bodies that overlap or
    touch each other are replaced by their union (``union=True``, counted in the summary's
    ``merged_bodies``) or refused, naming the bodies (``union=False``). ``progress(label, done, total)``
    (optional) is called as each step starts and when the last one ends. Every refusal is a SphprepError.
    """
    steps = ["loading the mesh", "welding, cleaning, orienting", "facets, shared edges and vertices",
             "support warnings", "vertex cones and pseudo-normals"]

    def step(k: int) -> None:
        if progress is not None:
            progress(steps[k] if k < len(steps) else "mesh prepared", k, len(steps))

    if fluid not in FLUID_SIDES:
        raise SphprepError(f"fluid must be 'outside' (an obstacle) or 'inside' (a container), not {fluid!r}")
    if coplanar_tol_deg is None:
        coplanar_tol_deg = DEFAULT_COPLANAR_TOL_DEG
    coplanar_tol_deg = float(coplanar_tol_deg)
    if not (0.0 <= coplanar_tol_deg < 90.0):
        raise SphprepError(f"coplanar tolerance must be in [0, 90) degrees, got {coplanar_tol_deg}")
    if h is not None:
        h = check_h(h)
    if kernel is not None and kernel not in KERNEL_NAMES:
        raise SphprepError(f"unknown kernel {kernel!r}; valid kernels: {', '.join(KERNEL_NAMES)}")
    step(0)
    raw = load_mesh(source)
    step(1)
    clean = clean_mesh(raw, fluid=fluid, weld_tol=weld_tol, allow_open=allow_open, union=union)
    diag = float(clean.stats["bbox_diagonal"])
    if h is not None and not (MIN_H_REL * diag <= h <= MAX_H_REL * diag):
        raise SphprepError(f"support radius h = {h:g} does not fit this mesh (bounding-box diagonal {diag:g}): give h "
                           f"between {MIN_H_REL:g} and {MAX_H_REL:g} times the diagonal, in the mesh's units")
    step(2)
    feats = find_features(clean.vertices, clean.faces, clean.topology, coplanar_tol_deg,
                          length_tol=clean.tolerances["weld_tol"])
    warnings = list(clean.warnings) + list(feats.warnings)
    if h is not None:
        step(3)
        warnings += support_warnings(clean.vertices, clean.faces, feats, clean.open_edges, h)
    tolerances = dict(clean.tolerances)
    tolerances["coplanar_tol_deg"] = coplanar_tol_deg
    step(4)
    rays = vertex_rays(feats)
    twins, _ = directed_edge_twins(clean.faces, len(clean.vertices))
    scene = Scene(
        vertices=clean.vertices, faces=clean.faces, face_normals=feats.face_normals, face_facet=feats.face_facet,
        face_body=clean.face_body, body_closed=clean.body_closed, body_depth=clean.body_depth,
        open_edges=clean.open_edges.astype(np.int64),
        edge_pseudonormal=edge_pseudonormals(feats.face_normals, twins),
        vertex_pseudonormal=angle_weighted_normals(clean.vertices, clean.faces, feats.face_normals),
        facet_normal=feats.facet_normal, facet_point=feats.facet_point, facet_area=feats.facet_area,
        facet_offset=feats.facet_offset, edge_facets=feats.edge_facets, edge_points=feats.edge_points,
        edge_vertices=feats.edge_vertices, edge_beta=feats.edge_beta, edge_theta_deg=feats.edge_theta_deg,
        edge_convex=feats.edge_convex, vertex_index=feats.vertex_index, vertex_position=feats.vertex_position,
        vertex_type=feats.vertex_type, vertex_offsets=feats.vertex_offsets, vertex_facets=feats.vertex_facets,
        vertex_edges=feats.vertex_edges, vertex_rays=rays, vertex_sector_angle=vertex_sector_angles(feats, rays),
        fluid=fluid, n_bodies=clean.n_bodies, source_name=raw.source_name,
        source_sha256=raw.source_sha256, signed_volume=signed_volume(clean.vertices, clean.faces), h=h,
        kernel=kernel, tolerances=tolerances,
        warnings=warnings, stats=clean.stats,
        fingerprint=scene_fingerprint(clean.vertices, clean.faces, fluid))
    step(len(steps))
    return scene


def load_scene(path: str | os.PathLike) -> Scene:
    """Read a scene file written by :meth:`Scene.save`, validating kind, version, contents and fingerprint."""
    return Scene(**read_scene_fields(path))


def describe(path: str | os.PathLike) -> str:
    """Text for ``sphprep info`` on a scene file: provenance and what it holds."""
    scene = load_scene(path)
    s = scene.summary()
    head = [
        f"file        {path}",
        f"kind        scene (schema version {SCHEMA_VERSION}), written by sphprep {scene.sphprep_version} at {scene.created}",
        f"fingerprint {scene.fingerprint}",
        f"tolerances  weld {scene.tolerances.get('weld_tol', float('nan')):.3g}, coplanar "
        f"{scene.tolerances.get('coplanar_tol_deg', float('nan')):g} deg",
        f"volume      {s['signed_volume']:.6g} (signed; negative for a container)",
    ]
    return "\n".join(head + [scene.report()])
