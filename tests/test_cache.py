"""numba's disk cache of the runtime is dropped when any runtime source changes (sphprep.runtime.jit).

numba checks each cached function against its own source file only, so a caller compiled before a
callee in another file changed would keep the old callee inlined. Truth: the files on disk.
"""
from __future__ import annotations

import subprocess
import sys

from sphprep.runtime import jit


def _module(tmp_path):
    module = tmp_path / "mod.py"
    module.write_text("def f():\n    return 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    return module, cache


def test_stale_cache_files_are_removed_and_the_stamp_written(tmp_path):
    module, cache = _module(tmp_path)
    old = [cache / "mod.f-1.py311.nbi", cache / "mod.f-1.py311.1.nbc"]
    for p in old:
        p.write_bytes(b"stale")
    (cache / "mod.cpython-311.pyc").write_bytes(b"kept")
    (cache / jit.CACHE_STAMP).write_text("0" * 64)  # compiled from other sources
    jit.drop_stale_cache(str(module))
    assert not any(p.exists() for p in old) and (cache / "mod.cpython-311.pyc").exists()
    assert (cache / jit.CACHE_STAMP).read_text() == jit.SOURCES_DIGEST
    # fresh: left alone
    for p in old:
        p.write_bytes(b"fresh")
    jit.drop_stale_cache(str(module))
    assert all(p.read_bytes() == b"fresh" for p in old)
    assert not list(cache.glob(f"{jit.CACHE_STAMP}.*"))  # no partial stamp left behind


def test_a_cache_without_a_stamp_is_dropped(tmp_path):
    module, cache = _module(tmp_path)
    (cache / "mod.f-1.py311.nbi").write_bytes(b"unknown origin")
    jit.drop_stale_cache(str(module))
    assert not (cache / "mod.f-1.py311.nbi").exists()
    assert (cache / jit.CACHE_STAMP).read_text() == jit.SOURCES_DIGEST


def test_the_digest_covers_every_runtime_source_and_the_runtime_folder_is_stamped():
    import hashlib
    from pathlib import Path

    folder = Path(jit.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    assert jit.SOURCES_DIGEST == digest.hexdigest()
    # importing the runtime stamps numba's cache folder of its modules
    code = ("import sphprep.runtime, sphprep.runtime.jit as j, pathlib; from numba.core.caching import FunctionCache; "
            "from sphprep.runtime.exact_path import kernel_id; "
            "print((pathlib.Path(FunctionCache(kernel_id)._cache_path) / j.CACHE_STAMP).read_text())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == jit.SOURCES_DIGEST
