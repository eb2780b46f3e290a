"""Package structure: import directions (DESIGN.md), heavy imports, public API."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import jaxmorph

ROOT = Path(jaxmorph.__file__).parent

# Which internal packages each package may import (DESIGN.md, "Packages and
# their rooms").  Packages not yet written are listed so the rule is ready.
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
