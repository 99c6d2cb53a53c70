"""Layering read from the source: geometry never imports the I/O package, owrt never imports service
(except the CLI, which hands ``owrt serve`` over to it)."""

import ast
from pathlib import Path

import pytest

OWRT = Path(__file__).resolve().parents[2] / "owrt"


def imported_modules(path: Path) -> set[str]:
    """Every module an ``import`` or ``from ... import`` in ``path`` names (relative ones made absolute)."""
    package = ".".join(path.relative_to(OWRT.parent).with_suffix("").parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(p for p in (base, node.module) if p)
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)  # from owrt import sources
    return names


def within(names: set[str], package: str) -> set[str]:
    return {n for n in names if n == package or n.startswith(f"{package}.")}


@pytest.mark.parametrize("path", sorted([*(OWRT / "geometry").glob("*.py"), OWRT / "records.py"]), ids=lambda p: p.name)
def test_geometry_and_records_do_not_import_sources(path):
    assert not within(imported_modules(path), "owrt.sources")


@pytest.mark.parametrize(
    "path", sorted(set(OWRT.rglob("*.py")) - {OWRT / "cli.py"}), ids=lambda p: str(p.relative_to(OWRT))
)
def test_owrt_does_not_import_service(path):
    assert not within(imported_modules(path), "service")


def test_the_check_sees_imports():
    placement = imported_modules(OWRT / "geometry" / "placement.py")
    assert "owrt.records.BuildingRecord" in placement and "owrt.geometry.grid" in placement


@pytest.mark.parametrize("path", sorted((OWRT / "sources").glob("*.py")), ids=lambda p: p.name)
def test_sources_do_not_import_geometry(path):
    """Sources produce records, geometry consumes them: neither imports the other."""
    assert not within(imported_modules(path), "owrt.geometry")


def test_the_cli_imports_service_only_where_it_hands_over():
    """``owrt serve`` and ``owrt worker`` are the service's: only ``_service`` imports it, inside itself."""
    tree = ast.parse((OWRT / "cli.py").read_text())
    holders = []
    for function in ast.walk(tree):
        if isinstance(function, ast.FunctionDef):
            for node in ast.walk(function):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                    if any(n == "service" or n.startswith("service.") for n in names):
                        holders.append(function.name)
    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not any("service" in ast.dump(n) for n in top)
    assert holders and set(holders) == {"_service"}
