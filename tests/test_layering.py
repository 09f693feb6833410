"""Layers point one way: a module imports only from lower layers, and a stage only from another
stage's package (its documented dataclasses), never from its internals.

The table here is the one in docs/architecture.md (the test checks that they agree). Imports
are read with ``ast`` (inside functions and ``TYPE_CHECKING`` blocks too: a lazy import is still
a dependency).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "torchrecon"

# (layer, name, units): a unit is a top-level module or package of torchrecon, or a module of
# one (``devices.protocols``) where a package spans two layers. The longest matching unit wins.
LAYERS: list[tuple[int, str, tuple[str, ...]]] = [
    (
        0,
        "ground floor",
        (
            "torchrecon",
            "errors",
            "shape_check",
            "image_values",
            "fileio",
            "config",
            "optim",
            "tensor_dataclass",
            "tof_frame",
            "devices.protocols",
            "devices.prompt",
        ),
    ),
    (1, "math", ("geometry", "eval")),
    (2, "virtual lab", ("sim",)),
    (3, "capture", ("capture",)),
    (4, "rig", ("calib", "devices")),
    (5, "stages", ("matting", "surface", "fullmodel", "tof")),
    (6, "learning and reports", ("data", "prior", "report")),
    (7, "command line", ("cli", "__main__")),
]
STAGE_LAYER = 5
PEER_LAYERS = {4, 5}  # units of these layers are peers: none imports another


def _unit_table() -> dict[str, int]:
    return {unit: layer for layer, _, units in LAYERS for unit in units}


def unit_of(module: str) -> str:
    """``torchrecon.surface.pnc`` -> ``surface``; ``torchrecon.devices.protocols`` ->
    ``devices.protocols``; ``torchrecon`` -> ``torchrecon``."""
    table = _unit_table()
    parts = module.split(".")
    if parts[0] != "torchrecon":
        raise ValueError(f"not a torchrecon module: {module}")
    for n in range(len(parts) - 1, 0, -1):
        name = ".".join(parts[1 : n + 1])
        if name in table:
            return name
    return "torchrecon"


def violation(importer: str, imported: str) -> str | None:
    """Why ``importer`` may not import ``imported`` (full module names), or None if it may."""
    table = _unit_table()
    a, b = unit_of(importer), unit_of(imported)
    if a == b:
        return None
    if b not in table or a not in table:
        return f"{importer} -> {imported}: a unit missing from the layer table"
    la, lb = table[a], table[b]
    if lb > la:
        return f"{importer} (layer {la}, {a}) imports upward {imported} (layer {lb}, {b})"
    if lb == la and la in PEER_LAYERS:
        if la == STAGE_LAYER and imported == f"torchrecon.{b}":
            return None  # a stage may use another stage's package (its documented dataclasses)
        what = "another stage's internals" if la == STAGE_LAYER else "a unit of its own layer"
        return f"{importer} ({a}) imports {what}: {imported}"
    return None


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, me: str | None = None) -> list[str]:
    """Every torchrecon module the file ``path`` (the module ``me``, by default named from its
    place in the package) imports; ``from a import b`` counts ``a.b`` where that is a module,
    else ``a``."""
    tree = ast.parse(path.read_text(), str(path))
    me = me or _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.split(".")[0] == "torchrecon"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "torchrecon":
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                is_module = (ROOT / Path(*sub.split("."))).with_suffix(".py").is_file() or (
                    ROOT / Path(*sub.split(".")) / "__init__.py"
                ).is_file()
                found.append(sub if is_module else mod)
    return found


def test_every_import_points_down():
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        me = _module_name(path)
        for imported in imports_of(path):
            why = violation(me, imported)
            if why:
                bad.append(f"{path.relative_to(ROOT)}: {why}")
    assert not bad, "layering violations:\n" + "\n".join(bad)


def test_every_package_is_in_the_table():
    table = _unit_table()
    units = {p.stem for p in PACKAGE.glob("*.py")} | {
        p.parent.name for p in PACKAGE.glob("*/__init__.py")
    }
    units.discard("__init__")
    missing = sorted(u for u in units if u not in table)
    assert not missing, f"add these to the layer table (here and docs/architecture.md): {missing}"


@pytest.mark.parametrize(
    ("importer", "imported", "expected"),
    [
        # the import the architecture step removed: the geometry core knew a file format
        ("torchrecon.geometry.calib", "torchrecon.capture.format", "imports upward"),
        ("torchrecon.sim.tof", "torchrecon.tof.frame", "imports upward"),
        ("torchrecon.capture.acquire", "torchrecon.devices.turntable_manual", "imports upward"),
        ("torchrecon.fullmodel.hull", "torchrecon.surface.pnc", "another stage's internals"),
        ("torchrecon.calib.camera", "torchrecon.devices.base", "a unit of its own layer"),
        ("torchrecon.fullmodel.hull", "torchrecon.surface", None),
        ("torchrecon.capture.acquire", "torchrecon.devices.protocols", None),
        ("torchrecon.sim.tof", "torchrecon.tof_frame", None),
        ("torchrecon.cli.surface", "torchrecon.surface.pnc", None),
    ],
)
def test_the_rule_catches_what_it_should(importer, imported, expected):
    why = violation(importer, imported)
    if expected is None:
        assert why is None
    else:
        assert why is not None and expected in why


def test_imports_are_read_from_function_bodies(tmp_path):
    """A lazy import inside a function counts (the upward imports this test exists for were
    all inside functions)."""
    src = tmp_path / "probe.py"
    src.write_text("def f():\n    from torchrecon.capture.format import CameraCalib\n")
    found = imports_of(src, "torchrecon.geometry.probe")
    assert found == ["torchrecon.capture.format"]
    assert violation("torchrecon.geometry.probe", found[0])


def test_docs_table_matches():
    """docs/architecture.md shows the same layers with the same units."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    rows = re.findall(r"^\|\s*(\d+)\s*\|\s*([^|]+?)\s*\|\s*([^|]+?)\s*\|", text, flags=re.M)
    documented = {
        int(layer): (name, tuple(u.strip(" `") for u in units.split(",")))
        for layer, name, units in rows
    }
    assert documented == {layer: (name, units) for layer, name, units in LAYERS}
