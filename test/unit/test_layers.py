"""The import direction of the layers: a folder imports only the layers below it, and the
simulator only the bottom, the protocol, geometry and kinematics (a check shared with the client
would make a wrong check pass every test). The order is README.md's "Layout"."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

PACKAGE = Path(__file__).resolve().parents[2] / "rci_driver"

# Bottom to top. A layer may import itself and any layer before it.
BOTTOM = ("errors", "spec", "geometry", "scheduling", "numeric")
LAYERS = ("protocol", "kinematics", "description", "motion", "shaping", "client", "realtime",
          "controllers", "recording", "node", "sim", "tools")
SIM_MAY_IMPORT = frozenset(BOTTOM + ("protocol", "geometry", "kinematics", "sim"))
# Flat modules at the top: `python -m rci_driver.<name>` names that forward to a tool, nothing more.
ENTRY_POINTS = ("bringup",)


def layer_of(module: str) -> str:
    """'rci_driver.client.robot' -> 'client'; a bottom module is its own layer."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def rank(layer: str) -> int:
    if layer in BOTTOM:
        return BOTTOM.index(layer)  # the bottom modules are ordered among themselves too
    if layer in ENTRY_POINTS:
        return len(BOTTOM) + len(LAYERS)
    return len(BOTTOM) + LAYERS.index(layer)


def imports_of(path: Path, package_dir: Path = PACKAGE) -> list[tuple[int, str]]:
    """(line, absolute module) for every rci_driver import in the file."""
    rel = path.relative_to(package_dir.parent).with_suffix("")
    package = list(rel.parts[:-1])
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module == "rci_driver":  # from rci_driver import x: x is the module
                found += [(node.lineno, f"rci_driver.{a.name}") for a in node.names]
            elif module.startswith("rci_driver."):
                found.append((node.lineno, module))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("rci_driver.")]
    return found


def modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py")
                  if p.name != "__init__.py" or p.parent != PACKAGE)


def test_every_module_is_in_a_known_layer():
    unknown = sorted({layer_of(".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts))
                      for p in modules()} - set(BOTTOM) - set(LAYERS) - set(ENTRY_POINTS))
    assert not unknown, f"add these to the layer order (README.md, Layout) or move them: {unknown}"


def test_no_layer_imports_one_above_it():
    wrong = []
    for path in modules():
        me = layer_of(".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts))
        for line, module in imports_of(path):
            other = layer_of(module)
            if other and rank(other) > rank(me):
                wrong.append(f"{path.relative_to(PACKAGE.parent)}:{line} ({me}) imports {module}")
    assert not wrong, "imports that go up a layer:\n" + "\n".join(wrong)


def test_the_simulator_shares_no_checks_with_the_client():
    wrong = []
    for path in sorted((PACKAGE / "sim").rglob("*.py")):
        for line, module in imports_of(path):
            if layer_of(module) not in SIM_MAY_IMPORT:
                wrong.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {module}")
    assert not wrong, ("the simulator may import only " + ", ".join(sorted(SIM_MAY_IMPORT))
                       + ":\n" + "\n".join(wrong))


def test_the_checker_sees_a_violation(tmp_path):
    """The tests above could not fail if imports_of missed relative or `from rci_driver import`
    forms: a probe module in a tree of the same shape must show all three."""
    probe = tmp_path / "rci_driver" / "protocol" / "probe.py"
    probe.parent.mkdir(parents=True)
    probe.write_text("from rci_driver.node import driver\nfrom ..client import robot\n"
                     "from rci_driver import sim\n")
    found = [m for _, m in imports_of(probe, tmp_path / "rci_driver")]
    assert found == ["rci_driver.node", "rci_driver.client", "rci_driver.sim"]
    assert all(rank(layer_of(m)) > rank("protocol") for m in found)


def test_the_readme_layout_lists_every_layer_in_order():
    """README.md's Layout is the map a newcomer reads: every folder and bottom module, in the
    order the import rule uses, and nothing that is not there."""
    readme = (PACKAGE.parent / "README.md").read_text()
    layout = readme[readme.index("## Layout"):]
    layout = layout[:layout.index("\n## ")]
    listed = [line.split()[0].rstrip("/") for line in layout.splitlines()
              if line.startswith("  ") and line.split()[0].endswith("/")]
    assert listed == list(LAYERS), listed
    bottom_line = next(line for line in layout.splitlines() if line.strip().startswith("errors.py"))
    assert bottom_line.split() == [f"{m}.py" for m in BOTTOM]
    folders = sorted(p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists())
    assert folders == sorted(LAYERS)
    flat = sorted(p.stem for p in PACKAGE.glob("*.py") if p.name != "__init__.py")
    assert set(flat) <= set(BOTTOM + ENTRY_POINTS), \
        f"flat modules outside the bottom: {set(flat) - set(BOTTOM + ENTRY_POINTS)}"


def test_an_entry_point_only_forwards_to_a_tool():
    for name in ENTRY_POINTS:
        found = {m for _, m in imports_of(PACKAGE / f"{name}.py")}
        assert found == {f"rci_driver.tools.{name}"}, found
