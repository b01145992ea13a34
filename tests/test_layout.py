"""The layout's one-way flow: the runtime stands alone, and no import goes against the layer order.

Layers, in order (each may import only the layers before it and itself): the top-level modules
(errors, h5io, geometry, scene_file, tables_file, probe_child, _version), prep, exact, bake, runtime, the facade
(sphprep/__init__.py, sphprep/facade.py), tools, cli. The runtime may import, of the top-level
modules, only errors, h5io, scene_file and tables_file.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sphprep"
ORDER = ["top", "prep", "exact", "bake", "runtime", "facade", "tools", "cli"]
RUNTIME_MAY_IMPORT = {"sphprep.errors", "sphprep.h5io", "sphprep.scene_file", "sphprep.tables_file",
                      "sphprep._version", "sphprep"}
FORBIDDEN_FOR_RUNTIME = ("sphprep.prep", "sphprep.exact", "sphprep.bake", "sphprep.tools", "sphprep.facade",
                         "sphprep.geometry", "trimesh", "scipy")


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(module: str) -> str:
    parts = module.split(".")
    if module in ("sphprep", "sphprep.facade"):
        return "facade"
    if len(parts) >= 2 and parts[1] in ORDER:
        return parts[1]
    return "top"


def _imports(path: Path) -> list[tuple[str, int, bool]]:
    """(imported sphprep module, line, inside a function) for every import of sphprep code in a file."""
    tree = ast.parse(path.read_text(), str(path))
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    out = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno, inside) for a in child.names if a.name.split(".")[0] == "sphprep")
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[:len(base) - (child.level - 1)]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                if target.split(".")[0] == "sphprep":
                    for a in child.names:  # `from sphprep.x import y` may import the submodule y
                        sub = f"{target}.{a.name}"
                        known = (PACKAGE.parent / (sub.replace(".", "/") + ".py")).exists() or \
                            (PACKAGE.parent / sub.replace(".", "/")).is_dir()
                        out.append((sub if known else target, child.lineno, inside))
            visit(child, inside)

    visit(tree, False)
    return out


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def test_no_import_goes_against_the_layer_order():
    bad = []
    for path in _modules():
        src = _module_name(path)
        src_layer = _layer(src)
        for target, line, _ in _imports(path):
            if target == src:
                continue
            dst_layer = _layer(target)
            if src == "sphprep" and target in ("sphprep._version", "sphprep.errors"):
                continue
            if ORDER.index(dst_layer) > ORDER.index(src_layer):
                bad.append(f"{path.relative_to(ROOT)}:{line} ({src_layer}) imports {target} ({dst_layer})")
            if src_layer == "runtime" and dst_layer == "top" and target not in RUNTIME_MAY_IMPORT:
                bad.append(f"{path.relative_to(ROOT)}:{line}: the runtime imports {target}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_no_import_inside_functions():
    """Imports of sphprep code sit at module level (the lazy facade in sphprep/__init__ uses importlib)."""
    bad = [f"{p.relative_to(ROOT)}:{line} imports {t}" for p in _modules() for t, line, inside in _imports(p)
           if inside]
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    graph: dict[str, set[str]] = {}
    names = {_module_name(p) for p in _modules()}
    for path in _modules():
        src = _module_name(path)
        deps = set()
        for target, _, inside in _imports(path):
            while target not in names and "." in target:
                target = target.rsplit(".", 1)[0]
            if target in names and target != src and not (src == "sphprep" and inside):
                deps.add(target)
        graph[src] = deps
    # a module that imports a submodule also runs its package's __init__: packages count as nodes too
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                dfs(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            dfs(node)


def _fresh(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


def _runtime_modules() -> list[str]:
    # every module of the compiled runtime
    return ["sphprep.runtime"] + sorted(f"sphprep.runtime.{p.stem}" for p in (ROOT / "sphprep" / "runtime").glob("*.py")
                                        if p.stem != "__init__")


#: what the runtime's own dependencies load is not counted: numba imports scipy when it is installed
#: (and more of it when it compiles or loads compiled code), so scipy is forbidden only where numba
#: does not load it; the static test below checks that the runtime itself never imports it
BASELINE = ("import sys, numpy, numba, h5py\nbase = set(sys.modules)\n"
            f"forbidden = tuple(m for m in {FORBIDDEN_FOR_RUNTIME!r} if m not in base)\n")
#: the only third-party packages the runtime's modules import
RUNTIME_THIRD_PARTY = {"numpy", "numba", "h5py"}


def test_the_runtime_imports_alone():
    mods = _runtime_modules()
    code = (BASELINE + "".join(f"import {m}\n" for m in mods) +
            "bad = sorted(m for m in set(sys.modules) - base if m.startswith(forbidden))\n"
            "print(' '.join(bad))\n")
    assert _fresh(code).strip() == ""


def test_the_runtime_imports_only_numpy_numba_h5py_and_the_standard_library():
    bad = []
    for path in sorted((PACKAGE / "runtime").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            for name in names:
                top = name.split(".")[0]
                if top not in RUNTIME_THIRD_PARTY | {"sphprep"} and top not in sys.stdlib_module_names:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {name}")
    assert not bad, "\n".join(bad)


def test_reading_a_scene_file_through_the_runtime_imports_no_prep_code(tmp_path):
    from sphprep.prep.scene import prepare_mesh

    import meshgen

    path = prepare_mesh(meshgen.box(), fluid="inside", h=0.25).save(tmp_path / "box.h5")
    code = (BASELINE +
            "from sphprep.scene_file import read_scene\n"
            "from sphprep.tables_file import load_tables\n"
            "from sphprep.runtime.boundary import Boundary\n"
            f"scene = read_scene({str(path)!r})\n"
            f"tables = load_tables({str(ROOT / 'tables' / 'generic-poly6.h5')!r}).with_h(0.25)\n"
            "b = Boundary(scene, tables)\n"
            "g = b.gamma([[0.5, 0.5, 0.5], [0.5, 0.5, 0.01]])\n"
            "assert abs(g[0] - 1.0) < 1e-12 and 0 < g[1] < 1, g\n"
            "bad = sorted(m for m in set(sys.modules) - base if m.startswith(forbidden))\n"
            "print(' '.join(bad))\n")
    assert _fresh(code).strip() == ""
