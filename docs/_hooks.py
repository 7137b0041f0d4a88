"""mkdocs hook: the API reference is generated from the packages' re-exports.

The public API is exactly what ``jaxshape/__init__.py`` and the subpackages' ``__init__.py``
re-export (``from .x import name as name``). This file reads those re-exports statically
(by ``ast``, importing nothing, so JAX never runs during ``mkdocs build``) and

- expands ``<!-- api-rest: jaxshape.crane -->`` in an API page into one ``:::`` entry for
  every public name of that package the page does not list explicitly, under a "More"
  heading (a name another engineer adds appears in the reference without an edit here);
  ``<!-- api-list: jaxshape -->`` does the same without the heading;
- expands ``<!-- api-module: jaxshape.mirror.electrostatics -->`` into the entry of a
  re-exported module, listing its public members that the package does not re-export
  itself (those are documented once, at the package level);
- logs a warning, which fails ``mkdocs build --strict``, for a public name without a
  docstring (except the ones in `KNOWN_UNDOCUMENTED`, reported to their owners).

`tests/test_docs.py` uses the same functions to check that every public name is in the
API pages and has a docstring.
"""

from __future__ import annotations

import ast
import logging
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("jaxshape", "jaxshape.crane", "jaxshape.mirror", "jaxshape.numerics",
            "jaxshape.report")
API_DIR = ROOT / "docs" / "api"
# Public names whose docstring is missing in a module another engineer owns. The strict
# build tolerates exactly these; remove a name once it has a docstring.
KNOWN_UNDOCUMENTED: set[str] = set()

_REST = re.compile(r"^<!--\s*api-(rest|list):\s*([\w.]+)\s*-->\s*$", re.M)
_MODULE = re.compile(r"^<!--\s*api-module:\s*([\w.]+)\s*-->\s*$", re.M)
_ENTRY = re.compile(r"^:::\s*([\w.]+)", re.M)
_PUBLIC = re.compile(r"^<!--\s*public:\s*([\w.]+)\s*-->", re.M)

log = logging.getLogger("mkdocs.hooks.jaxshape_api")


# ------------------------------------------------------------------ static reading
def module_file(modname: str) -> Path | None:
    """The source file of ``modname`` (a package's ``__init__.py`` or a module), or None."""
    p = ROOT.joinpath(*modname.split("."))
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    if p.with_suffix(".py").is_file():
        return p.with_suffix(".py")
    return None


def _parse(modname: str) -> ast.Module:
    path = module_file(modname)
    if path is None:
        raise FileNotFoundError(f"no source for module {modname!r}")
    return ast.parse(path.read_text(), filename=str(path))


def _is_package(modname: str) -> bool:
    f = module_file(modname)
    return f is not None and f.name == "__init__.py"


def _absolute(modname: str, node: ast.ImportFrom) -> str:
    """The absolute module an ``ImportFrom`` in ``modname`` imports from."""
    if not node.level:
        return node.module or ""
    base = modname.split(".")
    if not _is_package(modname):
        base = base[:-1]
    if node.level > 1:
        base = base[: -(node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def reexports(package: str) -> list[tuple[str, str, str]]:
    """Public re-exports of ``package``: ``(name, kind, target)`` in source order.

    ``kind`` is "module" (target: the module's dotted name) or "object" (target: the
    dotted name of the object in the module that defines or imports it). Names starting
    with ``_`` are not public.
    """
    out = []
    for node in _parse(package).body:
        if not isinstance(node, ast.ImportFrom):
            continue
        src = _absolute(package, node)
        for a in node.names:
            name = a.asname or a.name
            if name.startswith("_") or name == "*":
                continue
            if module_file(f"{src}.{a.name}") is not None:
                out.append((name, "module", f"{src}.{a.name}"))
            else:
                out.append((name, "object", f"{src}.{a.name}"))
    return out


def public_names() -> list[str]:
    """Every public dotted name ``jaxshape.<pkg>.<name>`` of the packages in `PACKAGES`."""
    return [f"{pkg}.{name}" for pkg in PACKAGES for name, _, _ in reexports(pkg)]


def _find(modname: str, name: str, depth: int = 0):
    """(module, AST node) defining ``name`` in ``modname``, following imports."""
    if depth > 10:
        return None
    body = _parse(modname).body
    for i, node in enumerate(body):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            if node.name == name:
                return modname, node, None
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == name for t in targets):
                nxt = body[i + 1] if i + 1 < len(body) else None
                return modname, node, nxt
    for node in body:  # imports last: a later definition would shadow them anyway
        if isinstance(node, ast.ImportFrom):
            for a in node.names:
                if (a.asname or a.name) == name:
                    src = _absolute(modname, node)
                    if module_file(f"{src}.{a.name}") is not None:
                        return f"{src}.{a.name}", _parse(f"{src}.{a.name}"), None
                    if module_file(src) is None:
                        return None  # a third-party object: not ours to document
                    return _find(src, a.name, depth + 1)
    return None


def docstring(target: str, kind: str = "object") -> str | None:
    """The docstring of a dotted ``target`` read from source (None if it has none)."""
    if kind == "module":
        return ast.get_docstring(_parse(target))
    modname, _, name = target.rpartition(".")
    found = _find(modname, name)
    if found is None:
        return None
    _, node, nxt = found
    if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return ast.get_docstring(node)
    # an attribute: the string literal right after the assignment (griffe's convention)
    if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) \
            and isinstance(nxt.value.value, str):
        return nxt.value.value
    return None


def undocumented() -> list[str]:
    """Public names (dotted) whose docstring is missing or empty."""
    out = []
    for pkg in PACKAGES:
        for name, kind, target in reexports(pkg):
            doc = docstring(target, kind)
            if not (doc and doc.strip()):
                out.append(f"{pkg}.{name}")
    return out


def module_members(modname: str) -> list[str]:
    """Public top-level definitions of a module (``__all__`` if it has one)."""
    tree = _parse(modname)
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            try:
                return [str(x) for x in ast.literal_eval(node.value)]
            except ValueError:
                break
    names = []
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.append(node.name)
    return [n for n in names if not n.startswith("_")]


# ------------------------------------------------------------------ page expansion
def _entry(dotted: str) -> str:
    return f"::: {dotted}\n"


def _module_entry(modname: str) -> str:
    package = modname.rpartition(".")[0]
    shown = {name for name, _, _ in reexports(package)} if package in PACKAGES else set()
    members = [m for m in module_members(modname) if m not in shown]
    lines = [f"::: {modname}", "    options:", "        show_root_heading: true"]
    if members:
        lines.append("        members:")
        lines += [f"            - {m}" for m in members]
    else:
        lines.append("        members: false")
    return "\n".join(lines) + "\n"


def _shadowed(dotted: str) -> str | None:
    """The defining path of a public object whose name is also a submodule's.

    ``jaxshape.crane.simulate`` is at run time the function (the ``from .simulate import
    simulate as simulate`` rebinds the attribute), but griffe resolves the dotted path to
    the module ``jaxshape/crane/simulate.py``; the entry must name the function itself.
    """
    pkg, _, name = dotted.rpartition(".")
    if pkg not in PACKAGES:
        return None
    for n, kind, target in reexports(pkg):
        if n == name and kind == "object" and module_file(f"{pkg}.{name}") is not None:
            return target
    return None


def _fix_shadowed(markdown: str) -> str:
    lines = markdown.split("\n")
    out = []
    for i, line in enumerate(lines):
        m = _ENTRY.match(line)
        target = _shadowed(m.group(1)) if m else None
        has_options = i + 1 < len(lines) and lines[i + 1].strip() == "options:"
        if target is None or has_options:
            out.append(line)
            continue
        dotted = m.group(1)
        out += [f"<!-- public: {dotted} -->", f"::: {target}", "    options:",
                f'        heading: "{dotted}"', f"        toc_label: {dotted.rpartition('.')[2]}"]
    return "\n".join(out)


def expand(markdown: str) -> str:
    """Expand the ``<!-- api-... -->`` markers of one page (see the module docstring).

    An ``api-rest`` marker with names to add becomes a "More" section, one with none
    disappears; ``api-list`` gives the entries without a heading."""
    listed = set(_ENTRY.findall(markdown)) | {m for m in _MODULE.findall(markdown)}

    def rest(match):
        more_heading = match.group(1) == "rest"  # "list": the entries only
        pkg = match.group(2)
        if pkg not in PACKAGES:
            raise ValueError(f"api-rest: {pkg!r} is not one of {PACKAGES}")
        out = []
        for name, kind, target in reexports(pkg):
            dotted = f"{pkg}.{name}"
            if dotted in listed or (kind == "module" and target in listed):
                continue
            if kind == "module" and target in PACKAGES:
                continue  # a subpackage has its own page
            out.append(_module_entry(target) if kind == "module" else _entry(dotted))
        if not out or not more_heading:
            return "\n".join(out)
        return ("## More\n\nPublic names added since this page was last arranged (generated "
                "from the re-exports):\n\n" + "\n".join(out))

    markdown = _MODULE.sub(lambda m: _module_entry(m.group(1)), markdown)
    return _fix_shadowed(_REST.sub(rest, markdown))


def api_pages() -> dict[str, str]:
    """Every API page, expanded: {file name: markdown}."""
    return {p.name: expand(p.read_text()) for p in sorted(API_DIR.glob("*.md"))}


def documented_names(pages: dict[str, str] | None = None) -> set[str]:
    """Dotted names with a ``:::`` entry in the (expanded) API pages."""
    pages = api_pages() if pages is None else pages
    return {name for md in pages.values()
            for name in _ENTRY.findall(md) + _PUBLIC.findall(md)}


def missing_from_pages(pages: dict[str, str] | None = None) -> list[str]:
    """Public names without an entry in the API pages (a re-exported module counts as
    documented by its own entry, a subpackage by its page)."""
    have = documented_names(pages)
    out = []
    for pkg in PACKAGES:
        for name, kind, target in reexports(pkg):
            dotted = f"{pkg}.{name}"
            if dotted in have or (kind == "module" and (target in have or target in PACKAGES)):
                continue
            out.append(dotted)
    return out


# ------------------------------------------------------------------ mkdocs hooks
def on_pre_build(config):  # noqa: ARG001
    for name in undocumented():
        if name not in KNOWN_UNDOCUMENTED:
            log.warning("public name %s has no docstring (the API reference lists it)", name)
    for name in missing_from_pages():
        log.warning("public name %s is missing from the API pages", name)


def on_page_markdown(markdown, page, config, files):  # noqa: ARG001
    if page.file.src_uri.startswith("api/"):
        return expand(markdown)
    return markdown
