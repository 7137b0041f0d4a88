"""The package's shape: experiments, benchmarks and examples use only public names; no
import cycle inside the package; importing the library changes no JAX configuration."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "jaxshape"
CLIENTS = [p for d in ("experiments", "benchmarks", "examples") for p in
           sorted((ROOT / d).rglob("*.py"))]


def _private_uses(path: Path) -> list[str]:
    """Imports of a `_`-prefixed jaxshape module or name, and attribute access to a
    `_` name of a jaxshape module alias."""
    tree = ast.parse(path.read_text(), str(path))
    bad, aliases = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and \
                node.module.split(".")[0] == "jaxshape":
            parts = node.module.split(".")
            if any(p.startswith("_") for p in parts):
                bad.append(f"{path.name}:{node.lineno} from {node.module} import ...")
            for a in node.names:
                if a.name.startswith("_"):
                    bad.append(f"{path.name}:{node.lineno} from {node.module} import {a.name}")
                aliases.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "jaxshape":
                    if any(p.startswith("_") for p in a.name.split(".")):
                        bad.append(f"{path.name}:{node.lineno} import {a.name}")
                    aliases.add((a.asname or a.name).split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and \
                not node.attr.startswith("__"):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in aliases:
                bad.append(f"{path.name}:{node.lineno} .{node.attr}")
    return bad


def test_clients_use_only_public_names():
    assert CLIENTS, "no experiments/benchmarks/examples found"
    bad = [b for p in CLIENTS for b in _private_uses(p)]
    assert not bad, "private jaxshape names used outside the package:\n" + "\n".join(bad)


def test_private_use_detector_can_fail(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("import jaxshape.mirror as m\nfrom jaxshape.mirror.rom import _fold\n"
                 "from jaxshape.crane._impulse import EI\nm.rom._prepare(1)\n")
    assert len(_private_uses(f)) == 3


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _import_graph() -> dict[str, set[str]]:
    mods = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        is_pkg = path.name == "__init__.py"
        package = name if is_pkg else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                targets.append(mod)
                targets += [f"{mod}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets += [a.name for a in node.names]
            for t in targets:
                if t in mods and t != name:
                    graph[name].add(t)
    return graph


def _cycles(graph):
    out, state, stack = [], {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            # a package's __init__ importing its own submodules is how re-exports work
            if n.startswith(m + ".") and m == n.rpartition(".")[0]:
                continue
            if state.get(m) == 1:
                out.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    # an __init__ -> submodule edge closes a "cycle" through the package only when a
    # module imports its own package __init__ back: keep those; drop pure re-export loops
    return [c for c in out if not all(b.startswith(a + ".") or a.startswith(b + ".")
                                      for a, b in zip(c, c[1:]))]


def test_no_import_cycle():
    cycles = _cycles(_import_graph())
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_cycle_detector_can_fail():
    g = {"p": set(), "p.a": {"p.b"}, "p.b": {"p.a"}}
    assert _cycles(g)


def test_import_changes_no_jax_configuration():
    code = ("import jax; before = (jax.config.jax_enable_x64, "
            "jax.config.jax_compilation_cache_dir); import jaxshape, jaxshape.crane, "
            "jaxshape.mirror, jaxshape.numerics, jaxshape.report; "
            "after = (jax.config.jax_enable_x64, jax.config.jax_compilation_cache_dir); "
            "assert before == after, (before, after); print('ok')")
    env = {k: v for k, v in __import__("os").environ.items()
           if k not in ("JAX_ENABLE_X64",)}
    env["JAX_PLATFORMS"] = "cpu"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=env, timeout=120)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr[-2000:]


def test_library_modules_never_update_jax_config():
    # Only the command line (and the user-called cache helper) may change JAX's config.
    allowed = {"cli.py", "_bench.py", "_cache.py"}
    bad = []
    for p in PKG.rglob("*.py"):
        if p.name in allowed or "cli" in p.relative_to(PKG).parts:
            continue
        for node in ast.walk(ast.parse(p.read_text(), str(p))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                    node.func.attr == "update" and isinstance(node.func.value, ast.Attribute) \
                    and node.func.value.attr == "config":
                bad.append(f"{p.relative_to(ROOT)}:{node.lineno}")
    assert not bad, "jax.config.update in library code:\n" + "\n".join(bad)


def test_no_library_module_is_huge():
    # Issue 15 asks for about 600 lines at most. The modules still above it are listed
    # with the size they had when they were listed: they may shrink, never grow, and no
    # other module may cross the limit.
    limit = 600
    sizes = {str(p.relative_to(ROOT)): len(p.read_text().splitlines())
             for p in PKG.rglob("*.py")}
    over = {k: v for k, v in sizes.items() if v > limit and v > KNOWN_LARGE.get(k, limit)}
    assert not over, f"library modules over {limit} lines (or over their listed size): {over}"


# To be split (issue 15): a lumped/ROM-generic mirror shaping and resonance, the crane
# feedback into linear theory / controller / closed loop / tuning, the robust crane design.
KNOWN_LARGE = {
    "jaxshape/crane/_impulse.py": 620,
}
