"""A normal (non-editable) install works: the wheel ships the generic tables and the README's
Python example runs from another directory against the installed package.

The wheel is built offline from this checkout (``pip wheel --no-deps --no-build-isolation``) and
installed with ``--no-deps`` into a fresh virtual environment whose only other import path is the
current environment's site-packages (for numpy, trimesh, ...), added by a plain ``.pth`` line so
that the current environment's editable install of sphprep is NOT visible there.

The installed runtime starts with a copy of the checkout's numba cache (``sphprep/runtime/__pycache__``),
so that these tests do not spend a minute compiling the same code a second time. numba keys its cache
on a SHA-256 of each source file's content, so the copy is used only where the installed file is the
same as the checkout's, and anything else compiles as on a user's machine. The cold compile itself is
what the checkout's own tests (on a fresh clone) and ``benchmarks/bench_runtime.py``'s compile case
measure.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import venv
from pathlib import Path

import pytest

from sphprep.runtime.jit import CACHE_STAMP

ROOT = Path(__file__).resolve().parents[1]


def test_pyproject_lists_every_package():
    """pyproject names the packages explicitly (to map tables/ as sphprep.data): none may be missing."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "sphprep").rglob("__init__.py")}
    assert on_disk <= listed, f"packages missing from pyproject.toml: {sorted(on_disk - listed)}"
    assert config["package-dir"]["sphprep.data"] == "tables"
    assert sorted(p.name for p in (ROOT / "tables").glob("generic-*.h5")) == [
        "generic-cubic.h5", "generic-poly6.h5", "generic-wendland.h5"]


def _run(cmd, **kw):
    proc = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert proc.returncode == 0, f"{cmd} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def _seed_numba_cache(checkout: Path, installed: Path) -> None:
    """Copy numba's index and data files (``*.nbi``, ``*.nbc``) from the checkout's cache folder, and the
    stamp of the sources they were compiled from (without it the installed runtime drops them)."""
    installed.mkdir(parents=True, exist_ok=True)
    for p in [*checkout.glob("*.nb[ic]"), checkout / CACHE_STAMP]:  # none when the folder does not exist
        if p.is_file():
            shutil.copyfile(p, installed / p.name)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, sphprep script, a working directory outside the checkout) of a fresh install."""
    base = tmp_path_factory.mktemp("install")
    wheels = base / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
          "-w", str(wheels), str(ROOT)])
    wheel = next(wheels.glob("sphprep-*.whl"))
    env_dir = base / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    # the dependencies come from this environment (a plain path line: its .pth files, among them
    # the editable install of sphprep, are not processed)
    (site / "zz_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index", "-q",
          str(wheel)])
    _seed_numba_cache(ROOT / "sphprep" / "runtime" / "__pycache__", site / "sphprep" / "runtime" / "__pycache__")
    work = base / "work"
    shutil.copytree(ROOT / "examples", work / "examples")
    return python, env_dir / "bin" / "sphprep", work


@pytest.mark.slow
def test_installed_package_is_the_wheel_and_ships_the_tables(installed):
    python, _, work = installed
    code = ("import sphprep, sphprep.facade as f, importlib.resources as r; print(sphprep.__file__); "
            "print(f.default_table_path('wendland')); "
            "print(sorted(p.name for p in r.files('sphprep.data').iterdir() if p.name.endswith('.h5')))")
    out = _run([str(python), "-c", code], cwd=work).stdout.splitlines()
    assert str(ROOT) not in out[0] and "site-packages" in out[0]
    assert "site-packages" in out[1] and out[1].endswith("sphprep/data/generic-wendland.h5")
    assert out[2] == "['generic-cubic.h5', 'generic-poly6.h5', 'generic-wendland.h5']"


@pytest.mark.slow
def test_readme_python_example_runs_from_an_installed_wheel(installed):
    python, _, work = installed
    block = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)[0]
    (work / "example.py").write_text(block)
    out = _run([str(python), "example.py"], cwd=work).stdout.strip().splitlines()
    assert float(out[-1]) < 1e-4


@pytest.mark.slow
def test_installed_cli_evaluates_with_shipped_tables_and_help_names_no_missing_file(installed):
    python, sphprep, work = installed
    _run([str(sphprep), "mesh", "examples/step_tank.obj", "--fluid", "inside", "--h", "0.1", "-o", "s.h5"], cwd=work)
    out = _run([str(sphprep), "eval", "s.h5", "examples/step_tank_particles.npy", "-o", "g.npy"], cwd=work)
    assert (work / "g.npy").is_file(), out.stdout
    for command in ("mesh", "tables", "eval", "info"):
        text = _run([str(sphprep), command, "--help"], cwd=work).stdout
        # an installed package has no docs/ folder: a docs file is named only as part of the source repository
        for mention in re.finditer(r"docs/\S+", text):
            before = " ".join(text[:mention.start()].split()[-4:])
            assert "source repository" in " ".join(text[mention.start():].split()[:6]) or "repository" in before, \
                f"`sphprep {command} --help` points at {mention.group()}, which an install lacks"
