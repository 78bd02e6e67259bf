"""Which benchmark figures in BENCHMARKS.md may be stale: code they measure changed since.

    python benchmarks/freshness.py              # every script under benchmarks/
    python benchmarks/freshness.py clean_feet   # some of them
    python benchmarks/freshness.py --all        # list every commit, not the last three

A figure is only as fresh as the last change to what it measures. For each script this
finds

- *what it measures*: the script, the local helpers it imports (``_shards``,
  ``label_throughput``, ``tests.*``) and every ``contactprep`` module those import, followed
  through the package's own imports (absolute and relative; a package's ``__init__`` comes
  with each of its modules; a compiled module brings its ``.c`` source). A script that runs
  ``python -m contactprep`` measures ``contactprep.cli``, which imports every stage;
- *when its figure was recorded*: the last commit that added or removed a line of
  BENCHMARKS.md that records one (``git log -G``): a heading or a table row naming the
  script, a paragraph that starts with its name, or a command line running it. A sentence
  that only mentions it ("x.py was not rerun") does not count;
- which of those files' *code* differs now from that commit's: the AST without docstrings,
  so comment and docstring edits do not count (a ``.c`` file: any change), and the commits
  that touched them.

"stale" means only that the code a figure ran has changed since: whether the change can
move the figure is for a reader of the commits listed. The last line is ``stale=<k>/<n>``. Needs git and the
repository's history (a shallow clone has none to read).
"""
from __future__ import annotations

import argparse
import ast
import functools
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "contactprep"


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True,
                          text=True).stdout


def module_file(root: Path, name: str) -> Path | None:
    """The source of dotted module ``name`` under ``root`` (module, package ``__init__`` or
    the ``.c`` of a compiled module), or None when it is not a file there."""
    base = root.joinpath(*name.split("."))
    for p in (base.with_suffix(".py"), base / "__init__.py", base.with_suffix(".c")):
        if p.is_file():
            return p
    return None


def _module_name(root: Path, path: Path) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imported_names(root: Path, path: Path) -> set[str]:
    """Dotted names a source file imports (anywhere in it, relative imports resolved
    against its own package; ``from a import b`` gives both ``a`` and ``a.b``), plus
    ``contactprep.cli`` where it runs ``python -m contactprep``."""
    if path.suffix != ".py":
        return set()
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = _module_name(root, path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    names, strings = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".") if package else []
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base:
                names.add(base)
            names.update(f"{base}.{a.name}" if base else a.name for a in node.names)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            strings.add(node.value)
    if "-m" in strings and PACKAGE in strings:
        names.add(f"{PACKAGE}.cli")
    return names


def measured_files(root: Path, script: Path) -> list[Path]:
    """The script and every file of ours it runs (see the module docstring), sorted."""
    seen, todo = set(), [script]
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for name in imported_names(root, path):
            parts = name.split(".")
            if parts[0] in (PACKAGE, "tests"):
                # a package's __init__ runs before any of its modules
                found = [module_file(root, ".".join(parts[:i])) for i in range(1, len(parts) + 1)]
            else:  # a helper beside the script (sys.path has benchmarks/)
                found = [module_file(script.parent, name)] if len(parts) == 1 else []
            todo.extend(f for f in found if f is not None and f not in seen)
    return sorted(seen)


def figure_line(script_name: str) -> str:
    """The (extended) regular expression of a BENCHMARKS.md line that records a figure of the
    script: a heading or a table row naming it, a paragraph that starts with its name
    (``**`clean_feet.py --timing`**``), or a command line running it. A sentence that merely
    mentions the script ("since then x.py was not rerun") is none of these; one that starts
    with its name is taken for a record."""
    name = re.escape(script_name)
    return "|".join([rf"^#.*{name}", rf"^\|.*{name}", rf"^\**`+(benchmarks/)?{name}",
                     rf"python[0-9.]* +([^ `]*/)?{name}"])


def figure_commit(root: Path, script_name: str, log: str = "BENCHMARKS.md") -> tuple[str, str] | None:
    """(commit, ISO date) of the last commit that added or removed a ``figure_line`` of the
    script in ``log``; None if none did."""
    out = _git(root, "log", "-1", "--format=%H %cI", "-E", "-G", figure_line(script_name), "--", log)
    if not out.strip():
        return None
    commit, date = out.split()
    return commit, date


def _code(root: Path, rel: str, commit: str | None):
    """What of a source file runs, at ``commit`` (None: the work tree): its AST without
    docstrings (comments are not in it); a non-Python file's text as it is. None where the
    file is not there or does not parse."""
    if commit is not None:
        return _committed_code(root, rel, commit)
    try:
        return _code_of((root / rel).read_text(encoding="utf-8"), rel)
    except OSError:
        return None


@functools.lru_cache(maxsize=None)
def _committed_code(root: Path, rel: str, commit: str):
    """``_code`` at a commit, cached: the scripts share most files and figure commits."""
    try:
        return _code_of(_git(root, "show", f"{commit}:{rel}"), rel)
    except subprocess.CalledProcessError:  # not in that commit
        return None


def _code_of(text: str, rel: str):
    if not rel.endswith(".py"):
        return text
    try:
        tree = ast.parse(text)
    except SyntaxError:
        return None
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def code_changed(root: Path, commit: str, files: list[Path]) -> list[Path]:
    """Those of ``files`` (as they are in the work tree) whose code differs from the file at
    ``commit``: new files, and files whose AST without docstrings differs. Edits of
    comments and docstrings alone do not count."""
    changed = []
    for f in files:
        rel = f.relative_to(root).as_posix()
        old = _code(root, rel, commit)
        if old is None or old != _code(root, rel, None):  # new, unparsable or changed
            changed.append(f)
    return changed


def commits_since(root: Path, commit: str, files: list[Path]) -> list[str]:
    """'<short hash> <date> <subject>' of commits after ``commit`` that touch ``files``."""
    if not files:
        return []
    rel = [str(f.relative_to(root)) for f in files]
    out = _git(root, "log", "--format=%h %cs %s", f"{commit}..HEAD", "--", *rel)
    return [ln for ln in out.splitlines() if ln.strip()]


def scripts(root: Path, wanted=()) -> list[Path]:
    """benchmarks/*.py that are scripts (not ``_helpers`` nor this one), or those named."""
    all_ = [p for p in sorted((root / "benchmarks").glob("*.py"))
            if not p.name.startswith("_") and p.name != Path(__file__).name]
    if not wanted:
        return all_
    by_name = {p.stem: p for p in all_}
    missing = [w for w in wanted if Path(w).stem not in by_name]
    if missing:
        raise SystemExit(f"no such benchmark script: {', '.join(missing)} "
                         f"(have: {', '.join(by_name)})")
    return [by_name[Path(w).stem] for w in wanted]


def main(argv=None, root: Path = ROOT) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="scripts to check (default: all)")
    ap.add_argument("--all", action="store_true", help="list every commit since the figure")
    a = ap.parse_args(argv)
    stale = 0
    todo = scripts(root, a.names)
    for script in todo:
        files = measured_files(root, script)
        fig = figure_commit(root, script.name)
        if fig is None:
            print(f"{script.name}: no figure in BENCHMARKS.md ({len(files)} files measured)")
            stale += 1
            continue
        changed = code_changed(root, fig[0], files)
        since = commits_since(root, fig[0], changed)
        if changed:
            names = ", ".join(f.relative_to(root).as_posix() for f in changed[:4])
            more = f" and {len(changed) - 4} more" if len(changed) > 4 else ""
            state = f"STALE: code changed in {names}{more}; {len(since)} commit(s)"
        else:
            state = "fresh"
        print(f"{script.name}: figure of {fig[0][:7]} ({fig[1][:16]}), {len(files)} files "
              f"measured; {state}")
        for ln in since if a.all else since[:3]:
            print(f"    {ln}")
        if len(since) > 3 and not a.all:
            print(f"    ... and {len(since) - 3} more (--all)")
        stale += bool(since)
    print(f"stale={stale}/{len(todo)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
