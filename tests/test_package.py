"""Package structure (CONTRIBUTING.md, "The package map" and "Import rules"): import directions,
heavy imports, public API, no module cycles, no private names across packages or in examples,
small modules."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import jaxmorph

ROOT = Path(jaxmorph.__file__).parent

# Which internal packages each package may import (CONTRIBUTING.md, "The package
# map").  Packages not yet written are listed so the rule is ready.
ALLOWED = {
    "nurbs": set(),
    "rbf": set(),
    "brep": {"nurbs"},
    "morph": {"rbf", "nurbs", "brep"},
    "repair": {"nurbs", "brep", "rbf"},
    "grid": {"nurbs", "brep", "rbf"},
    "volume": {"rbf"},
    "design": {"nurbs", "rbf", "brep", "morph", "repair", "grid", "volume"},
    "io": {"nurbs", "brep", "grid"},
    "cli": {"io", "design"},
    "openmdao": {"design", "io"},  # optional extra: nothing imports it
}
HEAVY = {"OCP", "cadquery", "meshio", "matplotlib"}
HEAVY_ALLOWED = {"io", "cli"}
OPTIONAL = {"openmdao", "mphys"}  # the optional extra's frameworks: only in jaxmorph.openmdao


def _imports(path: Path, package: str):
    """(internal packages, external top-level modules) imported by a module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    internal, external = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                top = alias.name.split(".")
                if top[0] == "jaxmorph" and len(top) > 1:
                    internal.add(top[1])
                else:
                    external.add(top[0])
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                parts = (node.module or "").split(".")
                if parts[0] == "jaxmorph":
                    if len(parts) > 1:
                        internal.add(parts[1])
                else:
                    external.add(parts[0])
            elif node.level == 1:
                continue  # same package
            else:  # from ..x import y
                mod = (node.module or "").split(".")[0]
                if mod:
                    internal.add(mod)
                else:
                    internal.update(a.name for a in node.names)
    internal.discard(package)
    return internal, external


def test_packages_import_only_what_design_allows():
    packages = [p for p in ROOT.iterdir() if p.is_dir() and (p / "__init__.py").exists()]
    assert {p.name for p in packages} <= set(ALLOWED), "a package missing from ALLOWED"
    assert any(p.name == "nurbs" for p in packages)
    problems = []
    for pkg in packages:
        for module in pkg.rglob("*.py"):
            internal, external = _imports(module, pkg.name)
            bad = internal - ALLOWED[pkg.name]
            if bad:
                problems.append(f"{module.relative_to(ROOT)} imports {sorted(bad)}")
            heavy = external & HEAVY
            if heavy and pkg.name not in HEAVY_ALLOWED:
                problems.append(f"{module.relative_to(ROOT)} imports {sorted(heavy)}")
            optional = external & OPTIONAL
            if optional and pkg.name != "openmdao":
                problems.append(f"{module.relative_to(ROOT)} imports {sorted(optional)}")
            if "openmdao" in internal:
                problems.append(f"{module.relative_to(ROOT)} imports jaxmorph.openmdao")
    assert not problems, "\n".join(problems)


def test_init_files_only_reexport():
    for init in ROOT.rglob("__init__.py"):
        if init.parent == ROOT:
            continue
        tree = ast.parse(init.read_text())
        for node in tree.body:
            ok = isinstance(node, (ast.ImportFrom, ast.Import)) or (
                isinstance(node, (ast.Expr, ast.Assign))  # docstring, __all__
            )
            assert ok, f"{init.relative_to(ROOT)} holds code: {ast.dump(node)[:80]}"


def test_import_jaxmorph_does_not_load_occ():
    modules = ("OCP", "cadquery", "meshio", "openmdao", "mphys")
    code = f"import sys, jaxmorph; print(sorted(m for m in {modules!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_public_api():
    assert jaxmorph.NurbsCurve is jaxmorph.nurbs.NurbsCurve
    assert jaxmorph.NurbsSurface is jaxmorph.nurbs.NurbsSurface
    for name in jaxmorph.nurbs.__all__:
        assert hasattr(jaxmorph.nurbs, name)
    assert (ROOT / "py.typed").exists()


# ----------------------------------------------------------------------------- modules (issue 23)

#: Largest module, in lines (CONTRIBUTING.md: small files, one concept each).
MAX_LINES = 700

# Allowlists: modules that still break one of the rules below while others fix them (issue 23:
# jaxmorph/repair/ and jaxmorph/design/ are being split and cleaned up in parallel).  Each entry
# names its module; remove it when the module is fixed (the tests fail for an entry that no
# longer applies, so the lists only shrink).  Nothing else may be added: fix the module instead.
LONG_MODULES = {  # module: its line count when listed
    "design/_constraints.py": 1186,  # five constraints, their own NURBS evaluator, a Newton solver
    "repair/_retrim.py": 771,  # Retrim and its junction fit
}
PRIVATE_IMPORTS: set[tuple[str, str]] = set()  # (importing module, private module or name): none left
EXAMPLE_PRIVATE_IMPORTS: set[tuple[str, str]] = set()  # (example file, private module): none left
MODULE_CYCLES: set[frozenset[str]] = set()  # sets of modules importing each other: none left


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _imported(path: Path, name: str, modules) -> list[tuple[str, list[str]]]:
    """Every jaxmorph import of a module, wherever it is (inside functions too): per import the
    module it names (resolved, absolute) and the names taken from it."""
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names if a.name.split(".")[0] == "jaxmorph"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "jaxmorph":
                continue
            names = [a.name for a in node.names]
            # `from . import x` names a submodule x where there is one
            subs = [n for n in names if f"{target}.{n}" in modules]
            out += [(f"{target}.{n}", []) for n in subs]
            rest = [n for n in names if n not in subs]
            if rest or not subs:
                out.append((target, rest))
    return out


def _owner(module: str) -> str:
    """The package a module belongs to (``jaxmorph.grid`` for ``jaxmorph.grid._cache``)."""
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 and (ROOT / parts[1]).is_dir() else "jaxmorph"


def _is_private(module: str) -> bool:
    return any(p.startswith("_") and p != "__init__" for p in module.split(".")[1:])


def test_no_module_cycle():
    """No two modules import each other, directly or through others (imports in functions count)."""
    modules = _modules()
    graph = {name: {t for t, _ in _imported(path, name, modules) if t in modules and t != name}
             for name, path in modules.items()}
    # Tarjan's strongly connected components
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                on.discard(w)
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                cycles.append(frozenset(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    new = [sorted(c) for c in cycles if c not in MODULE_CYCLES]
    assert not new, "module cycles: " + "; ".join(" <-> ".join(c) for c in new)
    assert not MODULE_CYCLES - set(cycles), f"fixed, remove from MODULE_CYCLES: {MODULE_CYCLES - set(cycles)}"


def test_no_private_name_across_packages():
    """A package uses another only through its public names (its ``__init__``)."""
    modules = _modules()
    found = set()
    for name, path in modules.items():
        for target, names in _imported(path, name, modules):
            if _owner(target) == _owner(name):
                continue
            if _is_private(target):
                found.add((str(path.relative_to(ROOT)), target))
            found.update((str(path.relative_to(ROOT)), f"{target}.{n}") for n in names if n.startswith("_"))
    new = found - PRIVATE_IMPORTS
    assert not new, "\n".join(f"{m} imports {t}" for m, t in sorted(new))
    assert not PRIVATE_IMPORTS - found, f"fixed, remove from PRIVATE_IMPORTS: {PRIVATE_IMPORTS - found}"


def test_examples_use_public_modules_only():
    examples = ROOT.parent / "examples"
    found = set()
    for path in sorted(examples.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets = [(a.name, []) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets = [(node.module, [a.name for a in node.names])]
            else:
                continue
            rel = str(path.relative_to(ROOT.parent))
            for target, names in targets:
                if target.split(".")[0] != "jaxmorph":
                    continue
                if _is_private(target):
                    found.add((rel, target))
                found.update((rel, f"{target}.{n}") for n in names if n.startswith("_"))
    new = found - EXAMPLE_PRIVATE_IMPORTS
    assert not new, "\n".join(f"{e} imports {t}" for e, t in sorted(new))
    gone = EXAMPLE_PRIVATE_IMPORTS - found
    assert not gone, f"fixed, remove from EXAMPLE_PRIVATE_IMPORTS: {gone}"


def test_modules_are_small():
    lengths = {str(p.relative_to(ROOT)): len(p.read_text().splitlines()) for p in ROOT.rglob("*.py")}
    long = {m: n for m, n in lengths.items() if n > MAX_LINES and m not in LONG_MODULES}
    assert not long, f"modules over {MAX_LINES} lines (split them by concept): {long}"
    fixed = {m for m in LONG_MODULES if lengths.get(m, 0) <= MAX_LINES}
    assert not fixed, f"now within {MAX_LINES} lines, remove from LONG_MODULES: {sorted(fixed)}"
