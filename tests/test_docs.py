"""The documentation site: every public name is in the API reference and has a docstring.

Public = what ``jaxshape/__init__.py`` and the subpackages' ``__init__.py`` re-export. The
API pages are expanded by ``docs/_hooks.py`` (the mkdocs hook); these tests use the same
functions, so what they check is what ``mkdocs build --strict`` renders. The build itself
runs in CI (``.ci/run``).
"""

import importlib
import importlib.util
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _hooks():
    spec = importlib.util.spec_from_file_location("jaxshape_docs_hooks",
                                                  ROOT / "docs" / "_hooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


hooks = _hooks()


def test_static_reexports_match_the_runtime_packages():
    """The hook reads the re-exports by ``ast``: it must find exactly the runtime names."""
    for pkg in hooks.PACKAGES:
        mod = importlib.import_module(pkg)
        names = [n for n, _, _ in hooks.reexports(pkg)]
        assert names, pkg
        for name in names:
            assert hasattr(mod, name), f"{pkg}.{name} is not an attribute at run time"
        for name, kind, target in hooks.reexports(pkg):
            obj = getattr(mod, name)
            assert isinstance(obj, types.ModuleType) == (kind == "module"), (pkg, name)
            if kind == "module":
                assert obj.__name__ == target, (pkg, name)


def test_every_public_name_is_in_the_api_pages():
    missing = hooks.missing_from_pages()
    assert missing == [], f"public names without an API entry: {missing}"
    # and the pages name nothing that is not public (a renamed name breaks the build)
    public = set(hooks.public_names())
    for entry in hooks.documented_names():
        if entry.startswith("jaxshape.") and entry not in hooks.PACKAGES:
            ok = entry in public or any(entry == t for pkg in hooks.PACKAGES
                                        for _, _, t in hooks.reexports(pkg))
            assert ok, f"API page entry {entry} is not a public name"


def test_api_rest_marker_adds_a_new_name(tmp_path, monkeypatch):
    """A name re-exported later appears under "More" without editing the page."""
    page = "::: jaxshape.report.Row\n\n<!-- api-rest: jaxshape.report -->\n"
    out = hooks.expand(page)
    assert "::: jaxshape.report.compare" in out and out.count("::: jaxshape.report.Row") == 1


def test_no_public_name_is_shadowed_by_a_module():
    """Implementation modules are private, so ``jaxshape.crane.simulate`` is the function
    and no public module of the same name hides it (the hook still rewrites a shadowed
    name should one appear)."""
    for name in hooks.public_names():
        pkg, _, attr = name.rpartition(".")
        folder = ROOT / pkg.replace(".", "/")
        assert not (folder / f"{attr}.py").exists() or attr == "electrostatics", name
    out = hooks.expand("::: jaxshape.crane.simulate\n")
    assert "::: jaxshape.crane.simulate" in out


@pytest.mark.parametrize("name", hooks.public_names())
def test_public_name_has_a_docstring(name):
    pkg, _, attr = name.rpartition(".")
    kind, target = next((k, t) for n, k, t in hooks.reexports(pkg) if n == attr)
    doc = hooks.docstring(target, kind)
    if name in hooks.KNOWN_UNDOCUMENTED and not (doc and doc.strip()):
        pytest.xfail(f"{name} has no docstring yet (reported to its module's owner)")
    assert doc and doc.strip(), f"{name} ({target}) has no docstring"


def test_docstring_reader_follows_aliases_and_attributes():
    assert "Integrate" in hooks.docstring("jaxshape.crane._simulate.simulate")
    assert "held out" in hooks.docstring("jaxshape.report.rows.HELD_OUT")
    assert hooks.docstring("jaxshape.report.rows.no_such_name") is None


def test_mkdocs_config_and_pages_exist():
    import re

    cfg = (ROOT / "mkdocs.yml").read_text()
    assert "strict: true" in cfg and "docs/_hooks.py" in cfg
    for page in re.findall(r":\s*([\w/.-]+\.md)\s*$", cfg, re.M):
        assert (ROOT / "docs" / page).is_file(), f"nav page {page} is missing"


@pytest.mark.slow
def test_getting_started_code_runs():
    """The Python blocks of docs/getting-started.md run as written (each in a fresh
    namespace), so the page can be followed without reading the source."""
    import re

    md = (ROOT / "docs" / "getting-started.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", md, re.S)
    assert len(blocks) >= 2
    for code in blocks:
        exec(compile(code, "getting-started.md", "exec"), {})
