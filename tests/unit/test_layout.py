"""The package layering of docs/architecture.md ("Layers"), checked on every import of every module.

The allowed edges are read from the table in docs/architecture.md, so the document and this test cannot
disagree. Every import counts: module level, inside functions, ``if TYPE_CHECKING`` blocks, and module
names passed to ``importlib.import_module`` as string literals.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "architecture.md"
PACKAGES = ("hil_gateway", "plant_emulator")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, module: str) -> set[str]:
    """Every project module ``path`` imports (absolute names)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            out.add(name)
            out.update(f"{name}.{a.name}" for a in node.names)  # `from pkg import module`
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            out.add(node.args[0].value)
    return {n for n in out if n.split(".")[0] in PACKAGES}


def _layers() -> dict[str, set[str]]:
    """unit -> units it may import, from the "Layers" table of docs/architecture.md."""
    text = DOC.read_text()
    section = text.split("## Layers", 1)[1].split("\n## ", 1)[0]
    table: dict[str, set[str]] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 2 or not cells[0].startswith("`"):
            continue
        unit = cells[0].strip("`")
        deps = set(re.findall(r"`([\w.]+)`", cells[1]))
        table[unit] = deps
    return table


def _all_modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            mods[_module_name(path)] = path
    return mods


def _unit_of(module: str, units: set[str]) -> str | None:
    """The most specific unit of the table that contains ``module``."""
    best = None
    for unit in units:
        if (module == unit or module.startswith(unit + ".")) and (best is None or len(unit) > len(best)):
            best = unit
    return best


def test_doc_table_is_complete() -> None:
    layers = _layers()
    assert layers, "docs/architecture.md has no Layers table"
    units = set(layers)
    for unit, deps in layers.items():
        assert deps <= units, f"{unit}: unknown units {sorted(deps - units)} in the table"
    unclassified = sorted(m for m in _all_modules() if m != "hil_gateway" and _unit_of(m, units) is None)
    assert not unclassified, f"modules in no unit of the Layers table: {unclassified}"


def _edges() -> list[tuple[str, str, str, str]]:
    """(module, imported module, module's unit, imported unit) for every import across units."""
    layers = _layers()
    units = set(layers)
    mods = _all_modules()
    out = []
    for module, path in mods.items():
        src = _unit_of(module, units)
        for imported in sorted(_imports(path, module)):
            if imported not in mods and imported.rsplit(".", 1)[0] in mods:
                imported = imported.rsplit(".", 1)[0]  # `from module import name`
            if imported not in mods:
                continue
            dst = _unit_of(imported, units)
            if src is not None and dst is not None and src != dst:
                out.append((module, imported, src, dst))
    return out


def test_imports_follow_the_layers() -> None:
    layers = _layers()
    bad = [
        f"{module} imports {imported} ({src} -> {dst})"
        for module, imported, src, dst in _edges()
        if dst not in layers[src]
    ]
    assert not bad, "imports the layering forbids:\n" + "\n".join(bad)


def test_only_the_harness_imports_gateway_and_emulator() -> None:
    layers = _layers()
    both = [u for u, deps in layers.items() if "plant_emulator" in deps and "hil_gateway.service" in deps]
    assert set(both) <= {"hil_gateway.hil", "hil_gateway.commands"}, both


@pytest.mark.parametrize("unit", ["hil_gateway.model", "hil_gateway.world", "hil_gateway.can"])
def test_lower_layers_do_not_see_the_service(unit: str) -> None:
    assert "hil_gateway.service" not in _layers()[unit]


def test_the_checker_sees_imports_inside_functions(tmp_path: Path) -> None:
    """Positive control: a function-level import and an import_module string are both found."""
    path = ROOT / "hil_gateway" / "world" / "_probe.py"
    src = (
        "def f():\n    from hil_gateway.service.gateway import Gateway\n"
        "    import importlib\n    importlib.import_module('plant_emulator.physics')\n"
    )
    path_tmp = tmp_path / "probe.py"
    path_tmp.write_text(src)
    found = _imports(path_tmp, _module_name(path))
    assert {"hil_gateway.service.gateway", "plant_emulator.physics"} <= found


def test_library_modules_hold_no_argparse() -> None:
    offenders = []
    for module, path in _all_modules().items():
        if module.startswith(("hil_gateway.commands", "hil_gateway.cli", "plant_emulator.cli")):
            continue
        if "argparse" in _imports_any(path):
            offenders.append(module)
    assert not offenders, f"argparse outside command modules: {offenders}"


def _imports_any(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module.split(".")[0])
    return names
