"""Single-byte corruption of scene and tables files (issue 12): every flipped byte either loads the
very same data or is refused with a one-line SphprepError, never another exception, never other data.

The files carry a content checksum over every dataset and attribute (sphprep.h5io.content_digest),
verified on load, and the readers check value ranges; these tests flip bytes at a dense set of
positions (a stride through the first 700 bytes: sphprep's checksum block and the HDF5 superblock, then
random positions through the rest) in a small scene file, a small generic and a small
scene tables file. ``SPHPREP_FLIP_ALL=1`` flips every byte position (slow: minutes).
"""
from __future__ import annotations

import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import h5py
import numpy as np
import pytest

import meshgen
from sphprep import SphprepError, bake_tables, load_scene, load_tables, prepare_mesh
from sphprep.h5io import DIGEST_ATTR, PROBE_ENV, PROBE_TIMEOUT, content_digest, file_seal, raise_for_verdict
from sphprep.probe_child import probe_verdict
from sphprep.scene_file import ARRAY_FIELDS, read_scene

FAST = dict(resolution="plane=16,edge=6x6,octant=6,slice=6,vertex=6", validation=100)
#: every HEAD_STRIDE-th byte of the first HEAD bytes, then SAMPLE random positions beyond (per file);
#: each changed file is read once or twice (0.1 s each, most of it h5py's per-dataset overhead), which
#: bounds the default sample
SAMPLE = int(os.environ.get("SPHPREP_FLIP_SAMPLE", "30"))
HEAD = 700
HEAD_STRIDE = int(os.environ.get("SPHPREP_FLIP_HEAD_STRIDE", "7"))


def _positions(size: int, seed: int) -> np.ndarray:
    """A stride through the checksum block and the HDF5 superblock, and SAMPLE random positions beyond."""
    if os.environ.get("SPHPREP_FLIP_ALL"):
        return np.arange(size)
    rest = np.arange(HEAD, size)
    if len(rest) > SAMPLE:
        rest = np.sort(np.random.default_rng(seed).choice(rest, SAMPLE, replace=False))
    return np.concatenate([np.arange(0, min(size, HEAD), HEAD_STRIDE), rest])


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def _scene_state(s) -> dict:
    out = {f.name: getattr(s, f.name) for f in ARRAY_FIELDS}
    out.update(s.other_fields())
    return out


def _tables_state(t) -> dict:
    out = {k: getattr(t, k) for k in ("kernel", "h", "scope", "scene_fingerprint", "scene_sha256",
                                      "scene_source_name", "storage_dtype", "tol", "left_out", "info")}
    for name, e in t.entries.items():
        out[name] = {"values": e.values, "kind": e.kind, "axes": e.axes, "grid_lo": e.grid_lo,
                     "grid_step": e.grid_step, "domain_lo": e.domain_lo, "domain_hi": e.domain_hi,
                     "attrs": e.attrs, "extra": e.extra}
    out["scene_map"] = t.scene_map
    return out


#: a flip whose file checksum fails is read as :func:`sphprep.h5io.probe` reads it, but in one long-lived
#: child process (0.1 s a read, where a fresh probe process takes 0.4 s more to start: numpy and h5py);
#: every PROBE_EVERY-th such flip goes through the real probe's own subprocess instead
PROBE_EVERY = 8


def _as_probe_child() -> None:
    os.environ[PROBE_ENV] = "1"


_EXPECTED: dict[str, object] = {}


def _read_here(victim: Path, load, state, expected) -> tuple[str, str]:
    """The load itself (in this process, a failed file checksum sends it to the probe's subprocess)."""
    try:
        loaded = load(victim)
    except SphprepError as exc:
        return "refused", str(exc)
    except Exception as exc:  # noqa: BLE001 - what this test is about
        return "other", f"{type(exc).__name__}: {exc}"[:200]
    return ("identical" if _same(state(loaded), expected) else "wrong"), ""


def _read_as_after_probe(victim: str, kind: str, load, state, good: str) -> tuple[str, str]:
    """In the child: probe()'s verdict, raised as probe() raises it, then the caller's own read."""
    if good not in _EXPECTED:
        _EXPECTED[good] = state(load(good))
    try:
        raise_for_verdict(victim, probe_verdict(victim, kind))
    except SphprepError as exc:
        return "refused", str(exc)
    return _read_here(Path(victim), load, state, _EXPECTED[good])


def _flip_all(path: Path, load, state, positions, tmp: Path) -> dict:
    """Flip one byte at each position (xor with a position-dependent non-zero mask) and load."""
    good = path.read_bytes()
    kind = "tables" if load is load_tables else "scene"
    tally = {"cases": 0, "refused": 0, "identical": 0, "other_exception": [], "wrong_success": [],
             "multi_line": [], "probed_here": 0}
    victim = tmp / ("flip" + path.suffix)
    expected = state(load(path))
    pool = None
    changed = 0
    try:
        for pos in positions:
            data = bytearray(good)
            data[pos] ^= (1 << (pos % 8)) | 0x80 if pos % 3 else 0xFF
            victim.write_bytes(bytes(data))
            tally["cases"] += 1
            outcome = None
            if file_seal(victim) == "changed":
                changed += 1
                # to the worker, but for the first and every PROBE_EVERY-th after it (the real probe, below)
                if (changed - 1) % PROBE_EVERY:
                    pool = pool or ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                                       initializer=_as_probe_child)
                    try:
                        outcome = pool.submit(_read_as_after_probe, str(victim), kind, load, state,
                                              str(path)).result(timeout=PROBE_TIMEOUT)
                    except BrokenProcessPool:  # libhdf5 crashed the child: the real probe must refuse it
                        pool = None
                else:
                    tally["probed_here"] += 1
            if outcome is None:
                outcome = _read_here(victim, load, state, expected)
            verdict, message = outcome
            if verdict == "refused":
                tally["refused"] += 1
                if "\n" in message:
                    tally["multi_line"].append(int(pos))
            elif verdict == "other":
                tally["other_exception"].append((int(pos), message))
            elif verdict == "identical":
                tally["identical"] += 1
            else:
                tally["wrong_success"].append(int(pos))
    finally:
        if pool is not None:
            pool.shutdown()
    assert path.read_bytes() == good  # the original is never touched
    return tally


def _check(tally: dict) -> None:
    assert tally["other_exception"] == [], tally["other_exception"][:5]
    assert tally["wrong_success"] == [], tally["wrong_success"][:20]
    assert tally["multi_line"] == []
    assert tally["refused"] + tally["identical"] == tally["cases"]
    assert tally["refused"] > 0.5 * tally["cases"]  # most bytes of these small files matter
    assert tally["probed_here"] > 0  # the real probe subprocess took some of them


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("corrupt")
    scene = prepare_mesh(meshgen.l_prism(), h=0.3, kernel="poly6")
    scene_path = scene.save(tmp / "l.scene.h5")
    generic = bake_tables(1.0, storage="float32", **FAST).save(tmp / "generic.h5")
    scene_tables = bake_tables(0.3, scene=scene_path, **FAST).save(tmp / "scene-tables.h5")
    return tmp, scene_path, generic, scene_tables


def test_files_carry_a_content_checksum_that_matches(files):
    _, *paths = files
    for p in paths:
        with h5py.File(p, "r") as f:
            assert f.attrs[DIGEST_ATTR] == content_digest(f)


def test_flipped_bytes_in_a_scene_file(files, tmp_path):
    _, scene_path, _, _ = files
    size = scene_path.stat().st_size
    tally = _flip_all(scene_path, load_scene, _scene_state, _positions(size, 1), tmp_path)
    _check(tally)
    # the runtime's own reader refuses the same way
    t2 = _flip_all(scene_path, read_scene, _scene_state, _positions(size, 2)[::10], tmp_path)
    _check(t2)


@pytest.mark.parametrize("which", ["generic", "scene"])
def test_flipped_bytes_in_a_tables_file(files, tmp_path, which):
    _, _, generic, scene_tables = files
    path = generic if which == "generic" else scene_tables
    tally = _flip_all(path, load_tables, _tables_state, _positions(path.stat().st_size, 3), tmp_path)
    _check(tally)


def _edit(path: Path, tmp: Path, edit, reseal: bool) -> Path:
    out = tmp / f"edited-{path.name}"
    out.write_bytes(path.read_bytes())
    with h5py.File(out, "r+") as f:
        edit(f)
        if reseal:
            f.attrs[DIGEST_ATTR] = content_digest(f)
    return out


def test_an_edited_attribute_is_refused_by_the_checksum(files, tmp_path):
    _, scene_path, _, scene_tables = files

    def beta(f):  # a plausible beta (in range) that is not the one baked: only the checksum sees it
        f["edges/slice_000"].attrs["beta"] = 1.2

    p = _edit(scene_tables, tmp_path, beta, reseal=False)
    with pytest.raises(SphprepError, match="content checksum"):
        load_tables(p)
    p = _edit(scene_path, tmp_path, lambda f: f.attrs.__setitem__("created", "yesterday"), reseal=False)
    with pytest.raises(SphprepError, match="content checksum"):
        load_scene(p)


@pytest.mark.parametrize("edit, needle", [
    (lambda f: f["edges/slice_000"].attrs.__setitem__("beta", 9e76), "outside \\(0, pi\\)"),
    (lambda f: f["edges/slice_000"].attrs.__setitem__("beta", 0.0), "outside \\(0, pi\\)"),
    (lambda f: f["edges/slice_000"].attrs.__setitem__("grid_step", np.array([0.1, -0.1])), "non-positive grid step"),
    (lambda f: f["edges/slice_000"].attrs.__setitem__("domain_hi", np.array([1.0, 50.0])), "domain outside"),
    (lambda f: f["octant"].attrs.__setitem__("support_saddle", float("nan")), "not a positive radius"),
    (lambda f: f.attrs.__setitem__("h", float("inf")), "support radius h must be a positive length"),
    (lambda f: f.attrs.__setitem__("tol", -1.0), "tol"),
    (lambda f: f["edges/slice_000"].attrs.__setitem__("max_error", -3.0), "max_error"),
    (lambda f: f["scene_map/vertex_rotation"].__setitem__((0, 0, 0), 2.0), "not rotations"),
    (lambda f: f["scene_map/vertex_support"].__setitem__(0, -1.0), "negative"),
])
def test_resealed_tables_with_values_out_of_range_are_refused(files, tmp_path, edit, needle):
    """Even with a valid checksum (someone re-sealed an edited file) the ranges are checked."""
    _, _, _, scene_tables = files
    with pytest.raises(SphprepError, match=needle):
        load_tables(_edit(scene_tables, tmp_path, edit, reseal=True))


def _set(name, index, value):
    def edit(f):
        data = f[name][()]
        data[index] = value
        del f[name]
        f[name] = data
    return edit


@pytest.mark.parametrize("edit, needle", [
    (_set("edges/beta", 0, 4.0), "outside \\(0, pi\\)"),
    (_set("facets/normal", (0, 0), 7.0), "not of unit length"),
    (_set("facets/area", 0, np.nan), "non-finite"),
    (_set("mesh/face_facet", 0, 999), "indices outside"),
    (_set("vertices/type", 0, 9), "codes other than"),
    (_set("vertices/offsets", 1, -5), "vertex_offsets"),
    (_set("facets/deviation", 0, -1.0), "negative"),
    (lambda f: f.attrs.__setitem__("h", -2.0), "positive length"),
    (lambda f: f.attrs.__setitem__("n_bodies", 1.5), "unreadable scene attributes"),
])
def test_resealed_scenes_with_values_out_of_range_are_refused(files, tmp_path, edit, needle):
    _, scene_path, _, _ = files
    with pytest.raises(SphprepError, match=needle):
        load_scene(_edit(scene_path, tmp_path, edit, reseal=True))


def test_a_file_without_checksum_is_refused_with_the_command_that_regenerates_it(files, tmp_path):
    _, scene_path, generic, _ = files
    for path, load, cmd in ((scene_path, load_scene, "sphprep mesh"), (generic, load_tables, "sphprep tables")):
        p = _edit(path, tmp_path, lambda f: f.attrs.__delitem__(DIGEST_ATTR), reseal=False)
        with pytest.raises(SphprepError, match=f"no content checksum.*`{cmd}`"):
            load(p)


def test_a_probe_verdict_becomes_one_line_refusal_or_nothing(tmp_path, monkeypatch):
    """probe()'s child answers OK, REFUSED or ERROR, or dies (libhdf5 crashed): each but a clean OK is
    one line that names the file and says to regenerate it."""
    f = tmp_path / "x.h5"
    assert raise_for_verdict(f, "OK", 0) is None
    cases = [("REFUSED x.h5 fails its content checksum; regenerate it", 0, "fails its content checksum"),
             ("ERROR KeyError: 'unable to open object'", 0, "reading it fails: KeyError"),
             ("", -11, "crashed the HDF5 library (exit status -11)"),
             ("OK", 1, "exit status 1")]
    for verdict, rc, needle in cases:
        with pytest.raises(SphprepError) as err:
            raise_for_verdict(f, verdict, rc)
        assert needle in str(err.value) and "\n" not in str(err.value) and "regenerate" in str(err.value)
    # and the child's own reader on a file that is not sphprep's
    with h5py.File(f, "w") as h:
        h["a"] = np.arange(3)
    monkeypatch.setenv(PROBE_ENV, "1")
    assert probe_verdict(f).startswith("REFUSED ") and "not a sphprep file" in probe_verdict(f)
