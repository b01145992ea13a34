"""The scene file: round trip, validation on load, atomic and non-clobbering writes (sphprep.prep.scene)."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

import meshgen
from sphprep import SphprepError, load_scene, prepare_mesh
from sphprep.prep.scene import Scene
from sphprep.scene_file import ARRAY_FIELDS, read_scene, scene_fingerprint


def assert_same_scene(a: Scene, b: Scene):
    for name in (fd.name for fd in ARRAY_FIELDS):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
    for name in ("fluid", "n_bodies", "source_name", "source_sha256", "signed_volume", "h", "kernel", "tolerances",
                 "warnings", "stats", "fingerprint"):
        assert getattr(a, name) == getattr(b, name), name


@pytest.fixture
def lscene():
    return prepare_mesh(meshgen.l_prism(), fluid="inside", h=0.4)


def test_round_trip_restores_an_identical_scene(tmp_path, lscene):
    path = lscene.save(tmp_path / "l.scene.h5")
    back = load_scene(path)
    assert_same_scene(lscene, back)
    assert back.summary() == lscene.summary()
    assert back.sphprep_version and back.created.endswith("+00:00")
    # with no h and several bodies too
    two = prepare_mesh(meshgen.combine(meshgen.box(), meshgen.box((3, 0, 0), (4, 1, 1))))
    assert_same_scene(two, load_scene(two.save(tmp_path / "two.h5")))
    assert load_scene(tmp_path / "two.h5").h is None
    # the runtime's reader gives the same arrays without the preparation code
    plain = read_scene(path)
    assert type(plain).__name__ == "SceneData" and np.array_equal(plain.vertex_rays, lscene.vertex_rays)


def test_scene_file_carries_the_runtime_geometry(lscene):
    """Schema 2: vertex rays and sector angles per cone entry, pseudo-normals per face edge and vertex."""
    from sphprep.geometry import sector_angles

    s = lscene
    n_entries = int(s.vertex_offsets[-1])
    assert s.vertex_rays.shape == (n_entries, 3) and s.vertex_sector_angle.shape == (n_entries,)
    assert np.allclose(np.linalg.norm(s.vertex_rays, axis=1), 1.0)
    for v in range(s.n_shared_vertices):
        ring = s.vertex_slice(v)
        normals = s.facet_normal[s.vertex_facets[ring]]
        assert np.allclose(s.vertex_sector_angle[ring], sector_angles(s.vertex_rays[ring], normals))
    # an L-prism's angles are all quarter or three-quarter turns
    assert np.allclose(np.minimum(np.abs(s.vertex_sector_angle - np.pi / 2), np.abs(s.vertex_sector_angle - 1.5 * np.pi)), 0)
    assert s.edge_pseudonormal.shape == (len(s.faces), 3, 3) and s.vertex_pseudonormal.shape == (len(s.vertices), 3)
    assert np.allclose(np.linalg.norm(s.edge_pseudonormal, axis=2), 1.0)
    # on a flat interior edge of a facet the pseudo-normal is the face normal
    flat = np.einsum("fkc,fc->fk", s.edge_pseudonormal, s.face_normals) > 1 - 1e-12
    assert flat.any() and s.container  # fluid inside: a container, negative signed volume


def test_file_is_readable_with_plain_h5py(tmp_path, lscene):
    path = lscene.save(tmp_path / "l.h5")
    with h5py.File(path, "r") as f:
        assert f.attrs["sphprep_kind"] == "scene" and f.attrs["schema_version"] == 2
        assert f.attrs["fluid"] == "inside" and f.attrs["h"] == 0.4
        assert f["mesh/vertices"].dtype == np.float64 and f["mesh/faces"].dtype == np.int64
        assert f["edges/points"].shape == (18, 2, 3)
        assert f["vertices/type"].dtype == np.int8
        n = f["facets/normal"][()]
        d = f["facets/offset"][()]
        x = np.array([0.5, 0.5, 0.5])  # inside the L: positive signed distance to every facet plane
        assert np.all(x @ n.T - d > 0)
        assert json.loads(f.attrs["tolerances"])["coplanar_tol_deg"] == 0.01
        assert f.attrs["fingerprint"] == scene_fingerprint(f["mesh/vertices"][()], f["mesh/faces"][()], "inside")


def test_never_overwrites_without_force_and_leaves_no_temporary(tmp_path, lscene):
    path = tmp_path / "s.h5"
    path.write_bytes(b"precious")
    with pytest.raises(SphprepError, match="already exists.*--force"):
        lscene.save(path)
    assert path.read_bytes() == b"precious"
    lscene.save(path, force=True)
    assert load_scene(path).fingerprint == lscene.fingerprint
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]


def test_failed_write_leaves_nothing(tmp_path):
    bad = prepare_mesh(meshgen.box())
    bad.tolerances = {"not serialisable": object()}  # json.dumps fails mid-write
    with pytest.raises(TypeError):
        bad.save(tmp_path / "x.h5")
    assert list(tmp_path.iterdir()) == []


def test_load_refuses_damaged_or_foreign_files(tmp_path, lscene):
    good = lscene.save(tmp_path / "good.h5")
    # not HDF5 at all
    txt = tmp_path / "notes.h5"
    txt.write_text("hello")
    with pytest.raises(SphprepError, match="not an HDF5 file"):
        load_scene(txt)
    # HDF5 but not sphprep
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    with pytest.raises(SphprepError, match="not a sphprep file"):
        load_scene(foreign)
    # wrong kind, wrong version
    for attr, value, pattern in (("sphprep_kind", "tables", "not a scene file"),
                                 ("schema_version", 99, "schema version 99")):
        p = tmp_path / f"{attr}.h5"
        p.write_bytes(good.read_bytes())
        with h5py.File(p, "a") as f:
            f.attrs[attr] = value
        with pytest.raises(SphprepError, match=pattern):
            load_scene(p)
    # a missing dataset
    p = tmp_path / "missing.h5"
    p.write_bytes(good.read_bytes())
    with h5py.File(p, "a") as f:
        del f["edges/beta"]
    with pytest.raises(SphprepError, match=r"/edges/beta is missing"):
        load_scene(p)
    # a moved vertex: the fingerprint no longer matches
    p = tmp_path / "tampered.h5"
    p.write_bytes(good.read_bytes())
    with h5py.File(p, "a") as f:
        f["mesh/vertices"][0, 0] += 1e-9
    with pytest.raises(SphprepError, match="fingerprint"):
        load_scene(p)
    # inconsistent sizes
    p = tmp_path / "sizes.h5"
    p.write_bytes(good.read_bytes())
    with h5py.File(p, "a") as f:
        data = f["facets/area"][()]
        del f["facets/area"]
        f["facets/area"] = data[:-1]
    with pytest.raises(SphprepError, match="facet_area has 7 rows, expected 8"):
        load_scene(p)
    # truncated file
    p = tmp_path / "truncated.h5"
    p.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(SphprepError):
        load_scene(p)


def test_fingerprint_depends_on_content_only(tmp_path):
    a = prepare_mesh(meshgen.box())
    b = prepare_mesh(meshgen.box(), h=0.5)
    c = prepare_mesh(meshgen.box(), fluid="inside")
    assert a.fingerprint == b.fingerprint != c.fingerprint
    assert a.fingerprint == scene_fingerprint(a.vertices, a.faces, "outside")


def test_from_arrays_and_trimesh_input_agree():
    v, f = meshgen.pyramid()
    a = Scene.from_arrays(v, f)
    b = prepare_mesh(meshgen.to_trimesh(v, f))
    assert a.fingerprint == b.fingerprint and a.summary()["shared_edges"] == b.summary()["shared_edges"]
    assert a.source_name == "<arrays>" and b.source_name == "<trimesh.Trimesh>"
    assert a.source_sha256 == b.source_sha256 and len(a.source_sha256) == 64
