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


def _driver_unit(rel: Path) -> str:
    """A drivers module's unit in the import graph: the emulated controller's package is one unit."""
    parts = rel.with_suffix("").parts
    return "drivers.sim.controller" if parts[:3] == ("drivers", "sim", "controller") else ".".join(parts)


def test_no_import_loop_through_the_emulated_controller():
    """The emulated controller (drivers/sim/controller/) builds its arm through drivers.factory,
    which builds drivers.sim.emulated's mirror: so neither of those may import the controller,
    even lazily (a loop makes the import order matter)."""
    units = {}
    for f in sorted((ROOT / "drivers").rglob("*.py")):
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
        mods = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        mods += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
        unit = _driver_unit(f.relative_to(ROOT))
        units.setdefault(unit, set()).update(
            _driver_unit(Path(*m.split(".")[1:])) for m in mods if m.startswith(PACKAGE + ".drivers."))
    start = "drivers.sim.controller"
    seen, todo, loop = set(), [(u, (start, u)) for u in units[start] - {start}], None
    while todo and loop is None:
        unit, path = todo.pop()
        if unit == start:
            loop = path
        elif unit not in seen:
            seen.add(unit)
            todo += [(u, (*path, u)) for u in units.get(unit, ()) if u != unit]
    assert loop is None, "import loop: " + " -> ".join(loop)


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


# --------------------------------------------------------------------------- one owner per file format
# Each on-disk format and the modules that write and read it, with the library calls that do the
# reading and writing ("primitives", as dotted names after imports are resolved). A product module
# that calls a primitive must own a format that uses it, so a second module writing or reading a
# format (e.g. a yaml.safe_dump of a calibration outside its owner) fails the suite. Text built by
# hand and written with Path.write_text is not seen: keep each format's writer beside its reader.
YAML_IO = ("yaml.safe_load", "yaml.safe_dump", "yaml.load", "yaml.dump", "yaml.full_load",
           "yaml.load_all", "yaml.safe_load_all", "yaml.dump_all", "yaml.safe_dump_all")
CSV_IO = ("csv.reader", "csv.writer", "csv.DictReader", "csv.DictWriter",
          "numpy.loadtxt", "numpy.savetxt", "numpy.genfromtxt")
MCAP_READ = ("mcap.reader.make_reader", "mcap.reader.SeekingReader", "mcap.reader.NonSeekingReader",
             "mcap.stream_reader.StreamReader")
MCAP_WRITE = ("mcap.writer.Writer", "mcap_ros2.writer.Writer")
FORMATS = {
    "MCAP recording": (("recordings/writer.py", "recordings/reader.py"), MCAP_WRITE + MCAP_READ),
    "ROS 2 bag (read only)": (("recordings/rosbag.py",), MCAP_READ),
    "rig file": (("recordings/rig.py", "yaml_text.py"), YAML_IO),  # the ground floor parses it for every layer
    "calibration.yaml": (("recordings/calibration_file.py",), YAML_IO),
    "initial guess (X, Y as YAML)": (("calibrate/result.py",), YAML_IO),
    "pose table and samples.csv (CSV lines)": (("calibrate/csv_text.py",), CSV_IO),
    "accuracy study table (CSV)": (("calibrate/study.py",), CSV_IO),
}
# Second owners being removed, each with the reason; an entry that no longer calls its primitive fails
# (delete it then).
PENDING: dict[str, str] = {}


def _primitive_calls(path: Path, primitives: set[str]) -> list[tuple[str, int]]:
    """(primitive, line) for every use of a primitive in a file: ``yaml.safe_dump(...)`` after
    ``import yaml``, ``np.loadtxt`` after ``import numpy as np``, ``Writer(...)`` after ``from
    mcap.writer import Writer`` (any import, at module level or in a function)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: dict[str, str] = {}  # local name -> dotted name
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                names[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                names[a.asname or a.name] = f"{node.module}.{a.name}"

    def dotted(n) -> str | None:
        if isinstance(n, ast.Name):
            return names.get(n.id)
        if isinstance(n, ast.Attribute):
            base = dotted(n.value)
            return f"{base}.{n.attr}" if base else None
        return None

    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Name | ast.Attribute) and isinstance(getattr(node, "ctx", None), ast.Load):
            d = dotted(node)
            if d in primitives:
                found.append((d, node.lineno))
    return sorted(set(found), key=lambda x: x[1])


def _product_sources():
    for f, rel in _all_sources():
        if rel.parts[0] not in ("tests", "benchmarks", "examples", "docs", "scripts"):
            yield f, rel.as_posix()


def _format_violations(sources, formats=FORMATS, pending=PENDING) -> list[str]:
    every = {p for _, prims in formats.values() for p in prims}
    allowed: dict[str, set[str]] = {}  # module -> primitives its formats use
    for owners, prims in formats.values():
        for m in owners:
            allowed.setdefault(m, set()).update(prims)
    bad = []
    for f, rel in sources:
        if rel in pending:
            continue
        for prim, line in _primitive_calls(f, every):
            if prim not in allowed.get(rel, set()):
                owners = [n for n, (o, p) in formats.items() if prim in p]
                bad.append(f"{rel}:{line} calls {prim} (the owner of {' / '.join(owners)} does that)")
    return bad


def test_each_file_format_has_one_owner():
    bad = _format_violations(list(_product_sources()))
    assert not bad, "a file format is written or read outside its owner:\n" + "\n".join(bad)


def test_each_format_owner_and_pending_entry_is_true():
    """The table stays true: every owner exists and calls its primitives, and a pending second
    owner that no longer calls one is removed from PENDING."""
    stale = []
    for name, (owners, prims) in FORMATS.items():
        for m in owners:
            if not (ROOT / m).is_file() or not _primitive_calls(ROOT / m, set(prims)):
                stale.append(f"{name}: {m} does not exist or reads and writes nothing of it")
    every = {p for _, prims in FORMATS.values() for p in prims}
    for m in PENDING:
        if not (ROOT / m).is_file() or not _primitive_calls(ROOT / m, every):
            stale.append(f"PENDING {m} no longer reads or writes a format: remove it")
    assert not stale, "\n".join(stale)


def test_format_checker_sees_a_second_writer(tmp_path):
    """A second module dumping a calibration, reading a rig or writing MCAP is caught, whatever the
    import spelling; the owner itself is not."""
    second = tmp_path / "second.py"
    second.write_text("import yaml as y\nimport numpy as np\nfrom mcap.writer import Writer as W\n\n"
                      "def save(d, f):\n    y.safe_dump(d, f)\n\n"
                      "def rows(p):\n    return np.loadtxt(p)\n\n"
                      "def start(f):\n    from mcap.reader import make_reader\n    W(f)\n    return make_reader(f)\n")
    bad = _format_violations([(second, "calibrate/second.py")])
    assert [b.split(" calls ")[1].split(" ")[0] for b in bad] == [
        "yaml.safe_dump", "numpy.loadtxt", "mcap.writer.Writer", "mcap.reader.make_reader"], bad
    assert not _format_violations([(second, "calibrate/second.py")],
                                  {"x": (("calibrate/second.py",), YAML_IO + CSV_IO + MCAP_WRITE + MCAP_READ)})
    assert _format_violations([(ROOT / "recordings/rig.py", "recordings/rig.py")]) == []
    assert _format_violations([(ROOT / "recordings/rig.py", "acquire/rig_copy.py")])  # the same code elsewhere



MAX_FUNCTION_LINES = 80  # docs/ARCHITECTURE.md: no product function longer


def _long_functions(files, root: Path = ROOT) -> list[str]:
    """``path:line name (N lines)`` of every function (methods and nested ones too) over the limit."""
    out = []
    for f in files:
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    out.append(f"{f.relative_to(root)}:{node.lineno} {node.name} ({lines} lines)")
    return out


def test_no_product_function_is_over_80_lines():
    product = [f for f, rel in _all_sources() if rel.parts[0] not in ("tests", "benchmarks", "examples")]
    assert len(product) > 100, "the product's sources were not found"
    long = _long_functions(product)
    assert not long, f"split these into stages (at most {MAX_FUNCTION_LINES} lines each):\n" + "\n".join(long)


def test_function_length_checker_sees_a_long_function(tmp_path):
    n = MAX_FUNCTION_LINES
    fits = "def fits():\n" + "    x = 1\n" * (n - 2) + "    return x\n"  # n lines
    long = "class C:\n    def long(self):\n" + "        x = 1\n" * (n - 1) + "        return x\n"  # n + 1
    (tmp_path / "m.py").write_text(fits + "\n\n" + long)
    assert _long_functions([tmp_path / "m.py"], tmp_path) == [f"m.py:{n + 4} long ({n + 1} lines)"]


def _intrinsics_types(files, root: Path = ROOT) -> list[str]:
    """Product classes named ``...Intrinsics`` other than the ground floor's CameraIntrinsics."""
    out = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ClassDef) and node.name.endswith("Intrinsics"):
                if (path.relative_to(root).as_posix(), node.name) != ("intrinsics.py", "CameraIntrinsics"):
                    out.append(f"{path.relative_to(root)}:{node.lineno} {node.name}")
    return out


def test_one_intrinsics_type_for_every_layer():
    assert _intrinsics_types([f for f, _ in _product_sources()]) == []


def test_intrinsics_type_checker_sees_a_second_type(tmp_path):
    (tmp_path / "drivers").mkdir()
    (tmp_path / "drivers" / "base.py").write_text("class Intrinsics:\n    pass\n")
    assert _intrinsics_types([tmp_path / "drivers" / "base.py"], tmp_path) == ["drivers/base.py:1 Intrinsics"]
