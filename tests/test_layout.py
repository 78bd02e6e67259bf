"""The package's rooms import one way (docs/layout.md): each module imports only the rooms
listed above its own in LAYERS, and nothing in the package points outside the repository."""
import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "contactprep"
# Bottom first: a room may import the rooms before it (and the package root's __version__).
LAYERS = ["skeletons", "io", "ik", "footpath", "manifest", "humanml3d", "body", "contacts", "match",
          "label_pool", "label_motion", "label", "features", "cleanup", "footfit", "metrics",
          "runtime",
          "model", "data", "train", "evaluate", "generate", "plots", "synth", "demo", "cli",
          "__main__"]


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "contactprep"


def _imports(path: Path, module: str) -> set[str]:
    """Every contactprep module that ``path`` imports (absolute or relative, at any depth)."""
    pkg = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1] if node.level else []
            name = ".".join(base + ([node.module] if node.module else []))
            out |= {name} | {f"{name}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return {m for m in out if m == "contactprep" or m.startswith("contactprep.")}


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        yield path, ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_every_room_is_in_the_table():
    assert {_room(m) for _, m in _modules()} - {"contactprep"} == set(LAYERS)


def test_imports_point_down_the_table():
    known = {m for _, m in _modules()}
    wrong = set()
    for path, module in _modules():
        here = _room(module)
        for dep in _imports(path, module):
            while dep not in known and "." in dep:  # from pkg import name -> pkg
                dep = dep.rsplit(".", 1)[0]
            there = _room(dep)
            if there in (here, "contactprep"):
                continue
            if here == "contactprep" or LAYERS.index(there) > LAYERS.index(here):
                wrong.add(f"{module} imports {dep}")
    assert not wrong, "imports against docs/layout.md's order:\n" + "\n".join(sorted(wrong))


def test_io_and_skeletons_import_nothing_of_ours():
    for path, module in _modules():
        room = _room(module)
        if room in ("io", "skeletons"):
            assert {_room(d) for d in _imports(path, module)} <= {room}, module


def test_the_package_stands_alone():
    """No text in the package points at files a user who clones the repository lacks, or
    at the team's process."""
    pattern = re.compile(r"DESIGN\.md|\.\./shared|\bissue #?\d|\(#\d+\)|owner [A-Z]\b")
    hits = [f"{p.relative_to(PACKAGE.parent)}:{i}: {line.strip()}"
            for p, _ in _modules() for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if pattern.search(line)]
    assert not hits, "\n".join(hits)


def test_every_package_is_installed():
    """pyproject.toml lists its packages by hand: a new sub-package missing there would work
    in the editable install the README uses and be absent from a wheel."""
    try:
        import tomllib
    except ImportError:  # Python 3.10: pytest itself depends on tomli there
        import tomli as tomllib
    conf = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text(encoding="utf-8"))
    listed = set(conf["tool"]["setuptools"]["packages"]) - {"contactprep.data_manifest"}
    found = {".".join(p.parent.relative_to(PACKAGE.parent).parts) for p in PACKAGE.rglob("__init__.py")}
    assert listed == found
