"""Every public name has a docstring and its place in the API reference (docs/reference/).

A public name is a name in the ``__all__`` of a public module: ``rxspike`` or any module under
it whose dotted path has no part starting with an underscore. Its place is the module that
defines it (for a name defined in a private module: the public module that exports it), where
the reference renders it: one ``::: module`` directive per public module, whose ``members``
list names what is rendered there, one page per subpackage.

The pages are generated from the package: ``python tests/test_api_reference.py`` rewrites them
(run it after adding or removing a public name). The definitions are read from the source, as
mkdocstrings reads them: a class's or a function's docstring, and for a constant the string
literal right after its assignment.
"""

from __future__ import annotations

import ast
import importlib
import re
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "docs" / "reference"

# an Args entry documenting several parameters at once, which griffe cannot parse
GROUPED = re.compile(r"^(?:Args|Parameters):\n(?:(?: {4}.*)?\n)*? {4}\w+(?:, \w+)+:", re.M)

MODULE = "MODULE"  # the "docstring" of a place that is a module (checked as a module)


def public_modules() -> list[str]:
    """Every public module of the package, sorted."""
    out = []
    for path in sorted((ROOT / "rxspike").rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        if not any(part.startswith("_") for part in parts):
            out.append(".".join(parts))
    return out


def _source(module: str) -> Path:
    path = ROOT.joinpath(*module.split("."))
    return path / "__init__.py" if path.is_dir() else path.with_suffix(".py")


@cache
def _tree(module: str) -> ast.Module:
    return ast.parse(_source(module).read_text())


def _statements(body: list[ast.stmt]) -> list[ast.stmt]:
    """A module's top-level statements, with those inside ``if`` and ``try`` blocks."""
    out: list[ast.stmt] = []
    for stmt in body:
        if isinstance(stmt, ast.If | ast.Try):
            out += _statements(stmt.body)
            for handler in getattr(stmt, "handlers", []):
                out += _statements(handler.body)
            out += _statements(stmt.orelse)
        else:
            out.append(stmt)
    return out


@cache
def _definitions(module: str) -> tuple[dict[str, str | None], dict[str, tuple[str, str]]]:
    """(docstring of each name the module defines, (module, name) of each name it imports)."""
    path = _source(module)
    body = _statements(_tree(module).body)
    defined: dict[str, str | None] = {}
    imported: dict[str, tuple[str, str]] = {}
    for i, stmt in enumerate(body):
        if isinstance(stmt, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            defined[stmt.name] = ast.get_docstring(stmt)
        elif isinstance(stmt, ast.Assign | ast.AnnAssign):
            after = body[i + 1] if i + 1 < len(body) else None
            doc = None
            if (
                isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                doc = after.value.value
            targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
            for target in targets:
                if isinstance(target, ast.Name):
                    defined[target.id] = doc
        elif isinstance(stmt, ast.ImportFrom):
            base = stmt.module or ""
            if stmt.level:
                package = module.split(".")
                if path.name != "__init__.py":
                    package.pop()
                package = package[: len(package) - stmt.level + 1]
                base = ".".join([*package, *([stmt.module] if stmt.module else [])])
            for alias in stmt.names:
                imported[alias.asname or alias.name] = (base, alias.name)
    return defined, imported


def _module_docstring(module: str) -> str | None:
    return ast.get_docstring(_tree(module))


def _is_module(name: str) -> bool:
    return name.startswith("rxspike") and _source(name).exists()


def definition(module: str, name: str) -> tuple[str, str | None]:
    """(module, docstring) of the definition of ``module.name``; a module's docstring is
    ``MODULE`` and its place is its own directive (so the first item is the module's name)."""
    defined, imported = _definitions(module)
    if name in defined:
        return module, defined[name]
    if name in imported:
        base, original = imported[name]
        if _is_module(f"{base}.{original}"):
            return f"{base}.{original}", MODULE
        if _is_module(base):
            return definition(base, original)
    value = getattr(importlib.import_module(module), name)  # e.g. rxspike's lazy names
    if hasattr(value, "__file__") and _is_module(value.__name__):  # a subpackage
        return value.__name__, MODULE
    home = getattr(value, "__module__", None)
    if home and home != module and _is_module(home):
        return definition(home, name)
    raise AssertionError(f"{module}.{name}: cannot find where it is defined")


def public_names() -> list[tuple[str, str]]:
    """(module, name) of every name in the ``__all__`` of a public module."""
    return [(module, name) for module in public_modules() for name in _all(module)]


@cache
def _all(module: str) -> tuple[str, ...]:
    """A module's ``__all__``: read from the source where it is a literal (no import), else
    from the imported module."""
    for stmt in _tree(module).body:
        if isinstance(stmt, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in stmt.targets
        ):
            try:
                return tuple(ast.literal_eval(stmt.value))
            except ValueError:
                break
    names = getattr(importlib.import_module(module), "__all__", None)
    assert names is not None, f"{module} has no __all__"
    return tuple(names)


def _is_private(module: str) -> bool:
    return any(part.startswith("_") for part in module.split("."))


def places() -> dict[str, list[str]]:
    """The names each public module's directive renders, by module (every public module)."""
    out: dict[str, list[str]] = {module: [] for module in public_modules()}
    exporter: dict[tuple[str, str], str] = {}  # of a name defined in a private module: the first
    for module, name in public_names():
        home, doc = definition(module, name)
        if doc == MODULE:
            continue  # a module: rendered by its own directive
        place = exporter.setdefault((home, name), module) if _is_private(home) else home
        if name not in out[place]:
            out[place].append(name)
    return out


def page_of(module: str) -> str:
    """The reference page of a module: one page per subpackage (and top-level module)."""
    parts = module.split(".")
    return "index.md" if len(parts) == 1 else f"{parts[1]}.md"


def pages() -> dict[str, str]:
    """The text of every reference page, by file name."""
    by_page: dict[str, list[str]] = {}
    placed = places()
    for module in placed:
        by_page.setdefault(page_of(module), []).append(module)
    out = {}
    for page, modules in by_page.items():
        title = modules[0]
        lines = [
            f"# `{title}`",
            "",
            "<!-- generated by `python tests/test_api_reference.py` from the package's __all__ -->",
            "",
        ]
        for module in modules:
            members = placed[module]
            lines.append(f"::: {module}")
            lines += ["    options:", "      members:" + ("" if members else " []")]
            lines += [f"        - {name}" for name in members]
            lines.append("")
            exported = _exported(module)
            if exported:
                lines += [f"`{module}` exports " + ", ".join(exported) + ".", ""]
        out[page] = "\n".join(lines)
    return out


def _exported(module: str) -> list[str]:
    """Links to the names of a package's ``__all__`` that are rendered elsewhere."""
    if _source(module).name != "__init__.py":
        return []
    out = []
    for name in _all(module):
        home, doc = definition(module, name)
        if doc == MODULE:
            out.append(f"[`{name}`][{home}]")
        elif home != module and not _is_private(home):
            out.append(f"[`{name}`][{home}.{name}]")
    return out


DIRECTIVE = re.compile(
    r"^::: ([\w.]+)\n    options:\n(?:      members:( \[\])?\n((?:        - \w+\n)*))?", re.M
)


def _rendered() -> dict[str, tuple[str, list[str]]]:
    """(page, members) of every ``::: module`` directive of the reference, by module."""
    out: dict[str, tuple[str, list[str]]] = {}
    for path in sorted(REFERENCE.glob("*.md")):
        for m in DIRECTIVE.finditer(path.read_text()):
            module = m.group(1)
            assert _is_module(module), f"{path.name}: ::: {module} is not a module"
            assert module not in out, f"{module} has two directives"
            out[module] = (path.name, re.findall(r"- (\w+)", m.group(3) or ""))
    return out


def test_every_public_name_has_a_docstring() -> None:
    gaps = set()
    for module, name in public_names():
        home, doc = definition(module, name)
        if doc == MODULE:
            doc = _module_docstring(home)
            home, name = home.rsplit(".", 1)
        if not (doc and doc.strip()) or GROUPED.search(doc):
            gaps.add(f"{home}.{name}")
    assert not gaps, f"public names without a docstring, or grouping parameters: {sorted(gaps)}"


def test_every_public_module_has_a_docstring() -> None:
    missing = [m for m in public_modules() if not _module_docstring(m)]
    assert not missing, f"public modules without a docstring: {missing}"


def test_every_public_name_has_its_place_in_the_reference() -> None:
    rendered = _rendered()
    fix = " (run `python tests/test_api_reference.py` to regenerate docs/reference/)"
    placed = places()
    missing = {
        m: sorted(set(names) - set(rendered[m][1])) if m in rendered else "no directive"
        for m, names in placed.items()
    }
    missing = {m: names for m, names in missing.items() if names}
    assert not missing, f"not in the API reference: {missing}{fix}"
    stale = {m: sorted(set(names) - set(placed.get(m, []))) for m, (_, names) in rendered.items()}
    stale = {m: names for m, names in stale.items() if names or m not in placed}
    assert not stale, f"in the API reference but not public there: {stale}{fix}"
    wrong = {m: page for m, (page, _) in rendered.items() if page != page_of(m)}
    assert not wrong, f"on the wrong page: {wrong}{fix}"


def test_every_reference_page_is_in_the_nav() -> None:
    nav = (ROOT / "mkdocs.yml").read_text()
    missing = [p.name for p in sorted(REFERENCE.glob("*.md")) if f"reference/{p.name}" not in nav]
    assert not missing, f"reference pages missing from mkdocs.yml's nav: {missing}"


if __name__ == "__main__":
    REFERENCE.mkdir(exist_ok=True)
    for old in REFERENCE.glob("*.md"):
        old.unlink()
    for page, text in pages().items():
        (REFERENCE / page).write_text(text)
    print(f"wrote {len(pages())} pages into {REFERENCE}")
