"""The layer rules of docs/ARCHITECTURE.md, checked on the source: an import arrow that points
the wrong way fails the suite.

Every first-party import goes through the one namespace ``hybrid_handeye``; the repository
root's own modules (``transforms``, ...) are the ground floor, which every layer may import and
which imports no layer."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "hybrid_handeye"
LAYERS = ("drivers", "recordings", "calibrate", "acquire")
GROUND = "ground"  # hybrid_handeye's own root-level modules
# Which first-party packages each layer may import.
ALLOWED = {
    "drivers": set(),
    "recordings": set(),
    "calibrate": {"recordings"},
    "acquire": {"drivers", "recordings", "calibrate"},
}
HARDWARE_MODULES = ("rtde_control", "rtde_receive", "rtde_io", "depthai")


def _unit(dotted: str) -> str:
    """The layer (or ``ground``) a first-party module belongs to; other modules keep their top-level name."""
    parts = dotted.split(".")
    if parts[0] != PACKAGE:
        return parts[0]
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else GROUND


def _imports(path: Path) -> list[tuple[str, int, bool]]:
    """(layer or top-level module, line, at module level?) for every import in a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    top_level = {id(n) for n in tree.body}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                out.append((_unit(alias.name), node.lineno, id(node) in top_level))
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == PACKAGE:  # from hybrid_handeye import transforms / calibrate
                for alias in node.names:
                    unit = alias.name if alias.name in LAYERS else GROUND
                    out.append((unit, node.lineno, id(node) in top_level))
            else:
                out.append((_unit(node.module), node.lineno, id(node) in top_level))
    return out


def _files(layer: str):
    if layer == GROUND:
        return sorted(ROOT.glob("*.py"))
    return sorted((ROOT / layer).rglob("*.py"))


def _all_sources():
    for f in sorted(ROOT.rglob("*.py")):
        rel = f.relative_to(ROOT)
        if rel.parts[0] not in (".venv", "build", ".git"):
            yield f, rel


def test_first_party_imports_go_through_the_namespace():
    """A bare ``import calibrate`` would load a second copy of a layer (or somebody else's package)."""
    bad = []
    for f, rel in _all_sources():
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else [])
            bad += [f"{rel}:{node.lineno} imports {n}" for n in names if n.split(".")[0] in LAYERS]
            if isinstance(node, ast.ImportFrom) and node.level > 0:
                bad.append(f"{rel}:{node.lineno} uses a relative import")
    assert not bad, "import through hybrid_handeye:\n" + "\n".join(bad)


def test_ground_floor_imports_no_layer():
    bad = []
    for f in _files(GROUND):
        for mod, line, _ in _imports(f):
            if mod in LAYERS:
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    assert _files(GROUND), "the ground floor has no modules"
    assert not bad, "the ground floor imports a layer:\n" + "\n".join(bad)


def test_layers_import_only_downwards():
    bad = []
    for layer in LAYERS:
        for f in _files(layer):
            for mod, line, _ in _imports(f):
                if mod in LAYERS and mod != layer and mod not in ALLOWED[layer]:
                    bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, "layer rule broken:\n" + "\n".join(bad)


def test_nothing_imports_acquire():
    bad = []
    for layer in ("drivers", "recordings", "calibrate"):
        for f in _files(layer):
            bad += [f"{f.relative_to(ROOT)}:{ln}" for mod, ln, _ in _imports(f) if mod == "acquire"]
    assert not bad


def test_hardware_libraries_only_in_drivers_and_lazily():
    bad = []
    for f, rel in _all_sources():
        if rel.parts[0] == "tests":
            continue
        for mod, line, module_level in _imports(f):
            if mod in HARDWARE_MODULES:
                if rel.parts[0] != "drivers":
                    bad.append(f"{rel}:{line} imports {mod} outside drivers/")
                elif module_level:
                    bad.append(f"{rel}:{line} imports {mod} at module level (import it lazily)")
    assert not bad, "\n".join(bad)


def test_checker_sees_a_reversed_arrow(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("import os\nfrom hybrid_handeye.acquire.cli import main\nfrom hybrid_handeye import transforms\n"
                 "\ndef g():\n    import depthai\n")
    found = _imports(f)
    assert ("acquire", 2, True) in found and (GROUND, 3, True) in found and ("depthai", 6, False) in found


def test_install_puts_only_hybrid_handeye_at_top_level():
    """pyproject maps the root onto hybrid_handeye and lists every package under it: a new
    subpackage left out of the list would be missing from a normal (non-editable) install."""
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
    assert cfg["package-dir"] == {PACKAGE: "."}
    listed = set(cfg["packages"])
    assert all(p == PACKAGE or p.startswith(PACKAGE + ".") for p in listed)
    on_disk = {PACKAGE} | {
        ".".join((PACKAGE, *init.parent.relative_to(ROOT).parts))
        for layer in LAYERS for init in (ROOT / layer).rglob("__init__.py")}
    assert listed == on_disk, f"pyproject packages differ from the folders: {sorted(listed ^ on_disk)}"
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["scripts"]
    assert scripts["handeye"].startswith(PACKAGE + ".")


def test_the_ur_driver_loads_no_simulated_device():
    """A user's ``import hybrid_handeye.drivers.ur`` (and the factory that picks it) must not load
    the loopback controller or the simulated robot: test doubles stay out of the runtime path."""
    import subprocess
    import sys

    code = ("import sys, hybrid_handeye.drivers.ur, hybrid_handeye.drivers.factory; "
            "print(sorted(m for m in sys.modules if m.startswith('hybrid_handeye.drivers.sim')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout


def test_calibration_yaml_has_one_module_that_writes_and_reads_it():
    """Only recordings/calibration_file.py names the file in a path or parses it: every other
    module goes through it (CALIBRATION_FILE, write_calibration_file, read_calibration_file)."""
    import ast

    owner = ROOT / "recordings" / "calibration_file.py"
    offenders = []
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        if path == owner or rel.parts[0] in ("tests", "benchmarks", ".venv") or "node_modules" in rel.parts:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            # a path built to the file: <folder> / "calibration.yaml"
            if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) and \
                    isinstance(node.right, ast.Constant) and node.right.value == "calibration.yaml":
                offenders.append(f"{rel}:{node.lineno}")
    assert not offenders, offenders
    text = owner.read_text(encoding="utf-8")
    assert "def write_calibration_file" in text and "def read_calibration_file" in text
