"""The Tables container and its HDF5 schema: round trips, refusals, shipped defaults, compatibility checks."""
from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

import meshgen
from sphprep import SphprepError
from sphprep.bake import tables as bake
from sphprep.runtime.boundary import Boundary
from sphprep.prep.scene import prepare_mesh
from sphprep.bake.spline import GridStack
from sphprep.exact.integrals import S2
from sphprep.facade import boundary_for, default_table_path, default_tables
from sphprep.tables_file import check_compatible, describe, load_tables

SMALL = {"edge": (8, 8), "octant": 8, "slice": 8, "vertex": 8, "plane": 64}
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def generic_small():
    return bake.bake_tables(0.25, kernel="poly6", resolution=SMALL, validation=200, storage="float32")


@pytest.fixture(scope="module")
def box_scene():
    return prepare_mesh(meshgen.box(), fluid="outside", h=0.25)


@pytest.fixture(scope="module")
def box_tables(box_scene):
    return bake.bake_tables(0.25, kernel="poly6", scene=box_scene, resolution=SMALL, validation=200)


@pytest.fixture(scope="module")
def prism_tables():
    """Scene tables with vertex shape tables (a triangle prism's vertices are not orthogonal)."""
    sc = prepare_mesh(meshgen.triangle_prism(30.0), fluid="outside", h=0.25)
    return bake.bake_tables(0.25, kernel="poly6", scene=sc, resolution=SMALL, validation=200)


def test_round_trip_keeps_values_grids_errors_and_maps(tmp_path, generic_small, box_tables, prism_tables):
    assert "octant" in box_tables.entries and "vertices/shape_000" in prism_tables.entries
    for k, tables in enumerate((generic_small, box_tables, prism_tables)):
        path = tables.save(tmp_path / f"{tables.scope}{k}.h5")
        back = load_tables(path)
        assert (back.kernel, back.h, back.scope) == (tables.kernel, tables.h, tables.scope)
        assert list(back.entries) == list(tables.entries)
        for name, e in tables.entries.items():
            b = back.entries[name]
            assert b.kind == e.kind and b.axes == e.axes
            # stored as float32 or float64: the in-memory values were already rounded to the storage dtype
            assert np.array_equal(b.values, e.values)
            assert np.array_equal(b.grid_lo, e.grid_lo) and np.array_equal(b.grid_step, e.grid_step)
            assert b.max_error == e.max_error and b.rms_error == e.rms_error
            assert b.attrs["n_validation"] == 200
        assert back.left_out == tables.left_out
        if tables.scope == "scene":
            for key, arr in tables.scene_map.items():
                assert np.array_equal(back.scene_map[key], arr)
            assert back.scene_fingerprint == tables.scene_fingerprint


def test_plain_h5py_sees_the_documented_layout(tmp_path, generic_small):
    path = generic_small.save(tmp_path / "g.h5")
    with h5py.File(path, "r") as f:
        assert f.attrs["sphprep_kind"] == "tables" and int(f.attrs["schema_version"]) == 2
        assert f.attrs["kernel"] == "poly6" and float(f.attrs["h"]) == 0.25 and f.attrs["units"] == "h"
        ds = f["edge"]
        n = np.array(ds.shape)
        assert np.allclose(ds.attrs["grid_lo"] + ds.attrs["grid_step"] * (n - 1), ds.attrs["grid_hi"])
        assert list(ds.attrs["domain_lo"]) == [0.0, -1.0, 0.0]
        assert ds.dtype == np.float32
        # large tables are stored with the built-in shuffle + deflate filters, small ones plainly
        assert ds.compression == ("gzip" if ds.size >= 4096 else None)
        # the file stores cubic B-spline coefficients: at node (beta_i, a_j, b_k) the documented tensor
        # sum (weights 1/6, 4/6, 1/6 at a node) read with plain h5py is the wedge integral there
        assert ds.attrs["stored"] == "bspline3_coefficients"
        i, j, k = 5, 3, 4
        beta, a, b = ds.attrs["grid_lo"] + ds.attrs["grid_step"] * np.array([i, j, k])
        d1, d2 = np.sin(beta / 2) * a + np.cos(beta / 2) * b, np.sin(beta / 2) * a - np.cos(beta / 2) * b
        w = np.array([1.0, 4.0, 1.0]) / 6.0
        value = np.einsum("i,j,k,ijk->", w, w, w, ds[i - 1:i + 2, j - 1:j + 2, k - 1:k + 2].astype(float))
        assert abs(value - S2(beta, d1, d2, "poly6", 1.0)) < 2 * ds.attrs["max_error"] + 1e-7


def test_non_hdf5_truncated_corrupted_and_wrong_version_files_are_refused(tmp_path, generic_small):
    good = generic_small.save(tmp_path / "good.h5")
    text = tmp_path / "text.h5"
    text.write_text("not a table\n")
    with pytest.raises(SphprepError, match="not an HDF5 file"):
        load_tables(text)

    truncated = tmp_path / "truncated.h5"
    data = good.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(SphprepError) as err:
        load_tables(truncated)
    assert "\n" not in str(err.value)

    # flip bytes inside the octant's stored data: its checksum (or the deflate stream) must catch it
    with h5py.File(good, "r") as f:
        ds = f["octant"].id
        offset = ds.get_chunk_info(0).byte_offset if f["octant"].chunks else ds.get_offset()
    corrupted = tmp_path / "corrupted.h5"
    shutil.copy(good, corrupted)
    with open(corrupted, "r+b") as fh:
        fh.seek(offset + 200)
        chunk = bytearray(fh.read(64))
        fh.seek(offset + 200)
        fh.write(bytes(c ^ 0x5A for c in chunk))
    with pytest.raises(SphprepError, match="corrupted|damaged"):
        load_tables(corrupted)

    wrong = tmp_path / "wrong_version.h5"
    shutil.copy(good, wrong)
    with h5py.File(wrong, "r+") as f:
        f.attrs["schema_version"] = 1
    with pytest.raises(SphprepError, match="schema version 1, this sphprep reads version 2; regenerate it with "
                                           "`sphprep tables`"):
        load_tables(wrong)

    missing = tmp_path / "missing.h5"
    shutil.copy(good, missing)
    with h5py.File(missing, "r+") as f:
        del f["octant"]
    with pytest.raises(SphprepError, match="/octant is missing"):
        load_tables(missing)


def test_a_scene_file_is_not_a_tables_file(tmp_path, box_scene):
    path = box_scene.save(tmp_path / "box.scene.h5")
    with pytest.raises(SphprepError, match="scene file, not a tables file"):
        load_tables(path)


def test_no_overwrite_without_force(tmp_path, generic_small):
    path = generic_small.save(tmp_path / "t.h5")
    with pytest.raises(SphprepError, match="already exists"):
        generic_small.save(path)
    generic_small.save(path, force=True)
    assert load_tables(path).kernel == "poly6"


def test_describe_lists_tables_and_errors(tmp_path, box_tables, prism_tables):
    text = describe(box_tables.save(tmp_path / "box.h5"))
    assert "scene" in text and "edges/slice_000" in text and "octant" in text
    assert f"{box_tables.entries['octant'].max_error:.2e}" in text and "the octant table serves them" in text
    text = describe(prism_tables.save(tmp_path / "prism.h5"))
    assert "vertices/shape_000" in text and f"{prism_tables.entries['vertices/shape_000'].max_error:.2e}" in text


def test_kernel_h_and_scene_mismatches_are_detected_when_combined(box_scene, box_tables, generic_small):
    check_compatible(box_scene, box_tables)  # the pair it was baked for
    Boundary(box_scene, box_tables)
    with pytest.raises(SphprepError, match="h = 0.25 but the tables are set for h = 0.5"):
        Boundary(box_scene, generic_small.with_h(0.5))
    stand_in = SimpleNamespace(kernel="cubic", h=None, fingerprint=box_scene.fingerprint)
    with pytest.raises(SphprepError, match="kernel 'cubic'"):
        check_compatible(stand_in, box_tables)
    other = prepare_mesh(meshgen.box(hi=(2.0, 1.0, 1.0)), fluid="outside", h=0.25)
    with pytest.raises(SphprepError, match="baked for another scene"):
        Boundary(other, box_tables)
    # a scene without h takes the tables' h
    loose = prepare_mesh(meshgen.box(), fluid="outside")
    Boundary(loose, generic_small.with_h(0.1))
    with pytest.raises(SphprepError, match="baked for another scene"):
        boundary_for(other, box_tables)


@pytest.mark.parametrize("kernel", ["poly6", "cubic", "wendland"])
def test_shipped_defaults_match_what_the_baker_produces_now(kernel):
    path = REPO / "tables" / f"generic-{kernel}.h5"
    if not path.exists():
        pytest.skip(f"{path} is not in this checkout")
    shipped = load_tables(path)
    assert shipped.scope == "generic" and shipped.kernel == kernel and shipped.storage_dtype == "float32"
    res = bake.DEFAULT_RESOLUTION
    plane, edge, octant = (shipped.entries[k] for k in ("plane", "edge", "octant"))
    assert plane.attrs["resolution"].tolist() == [res["plane"]]
    assert edge.attrs["resolution"].tolist() == [res["edge"][0], res["edge"][1], res["edge"][1] // 2]
    assert octant.attrs["resolution"].tolist() == [res["octant"]] * 3
    # the grids the baker would lay out now
    lo, step, shape = bake._edge_grid(*res["edge"])
    assert edge.shape == shape and np.allclose(edge.grid_lo, lo) and np.allclose(edge.grid_step, step)
    lo, step, shape = bake._cube_grid(1.0, res["octant"])
    assert octant.shape == shape and np.allclose(octant.grid_lo, lo) and np.allclose(octant.grid_step, step)
    rng = np.random.default_rng(7)
    for e, exact in ((edge, lambda p: bake.exact_edge(kernel, p[:, 0], p[:, 1], p[:, 2])),
                     (octant, lambda p: bake.exact_octant(kernel, p))):
        # the stored B-spline coefficients interpolate the exact node values (domain nodes; ghosts beyond)
        idx = np.stack([rng.integers(bake.GHOST, n - bake.GHOST, 40) for n in e.shape], axis=1)
        coords = e.grid_lo + idx * e.grid_step
        assert e.stored == "bspline3_coefficients"
        interpolated, _ = GridStack(e.values[None], e.grid_lo, e.grid_step)(coords)
        # float32 coefficients round by at most 2^-24 relative each
        assert np.max(np.abs(interpolated - exact(coords))) < 5e-7, e.name
    u = plane.grid_lo[0] + plane.grid_step[0] * np.arange(plane.shape[0])
    s1, ds1 = bake.exact_plane(kernel, u)
    assert np.max(np.abs(plane.values - s1)) < 1.2e-7
    # the recorded errors are what the README and report quote: better than 2e-6 everywhere
    for e in (plane, edge, octant):
        assert e.max_error < 2e-6 and not any(k.endswith("_linear") for k in e.attrs)
    assert octant.attrs["support_corner"] == pytest.approx(1.01)
    assert 1.4142 <= octant.attrs["support_saddle"] <= 1.45


def test_default_tables_sets_h_and_finds_files(tmp_path, monkeypatch):
    if not (REPO / "tables" / "generic-poly6.h5").exists():
        pytest.skip("shipped tables are not in this checkout")
    t = default_tables("poly6", h=0.02)
    assert t.h == 0.02 and t.kernel == "poly6"
    with pytest.raises(SphprepError, match="pass h="):
        default_tables("poly6")
    with pytest.raises(SphprepError, match="unknown kernel"):
        default_tables("gauss", h=1.0)
    with pytest.raises(SphprepError, match="positive"):
        default_tables("poly6", h=-1.0)
    # an installed package looks in $SPHPREP_TABLES_DIR first
    shutil.copy(REPO / "tables" / "generic-poly6.h5", tmp_path / "generic-poly6.h5")
    monkeypatch.setenv("SPHPREP_TABLES_DIR", str(tmp_path))
    assert default_table_path("poly6") == tmp_path / "generic-poly6.h5"
    monkeypatch.setenv("SPHPREP_TABLES_DIR", str(tmp_path / "nowhere"))
    assert default_table_path("poly6").parent.name in ("tables", "data")
