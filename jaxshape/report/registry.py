"""Experiment registration and execution for ``jaxshape reproduce``.

An experiment is a function ``fn(ctx: Context) -> list[Row]`` registered under the
dissertation artifact it reproduces::

    @experiment("table-6.2", title="Pull-in: exact solution")
    def table_6_2(ctx):
        ...
        ctx.savefig(fig, "fig-6.1.png")
        return [compare("table-6.2/exact/V_p", "pull-in voltage", vp, 17.74, unit="V")]

It computes everything it reports; the dissertation's numbers enter only as references.
Experiments live in the top-level ``experiments/`` folder, one module per artifact group,
and are discovered by `load_experiments`.
"""

import dataclasses
import importlib.util
import os
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from .rows import Row

_REGISTRY: dict[str, "Experiment"] = {}


@dataclasses.dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    fn: Callable[["Context"], list[Row]]
    module: str


def experiment(name: str, *, title: str = ""):
    """Register ``fn`` as the experiment reproducing artifact ``name`` (e.g. "fig-6.2")."""

    def decorator(fn):
        if name in _REGISTRY and _REGISTRY[name].fn.__qualname__ != fn.__qualname__:
            raise ValueError(f"experiment {name!r} is registered twice")
        _REGISTRY[name] = Experiment(name, title or fn.__doc__ or name, fn, fn.__module__)
        return fn

    return decorator


def _release_compiled() -> None:
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


def registered() -> dict[str, Experiment]:
    """The registered experiments, ``{artifact id: Experiment}`` (a copy); experiments
    register themselves with `experiment` when their module is imported
    (`load_experiments` imports the ``experiments/`` folder)."""
    return dict(_REGISTRY)


class Context:
    """What an experiment gets: the output folder, figure saving and progress.

    `savefig` writes a PNG and an SVG copy beside it, and checks the figure's layout with
    `figure_layout_problems` (overlapping or clipped labels are recorded in
    ``figure_problems`` and shown in report.md under the figure)."""

    def __init__(self, out_dir: Path, *, quick: bool = False, verbose: bool = True):
        self.out_dir = Path(out_dir)
        self.quick = quick
        self.verbose = verbose
        self.figures: list[str] = []
        # {figure name: layout problems found by `figure_layout_problems`} (only those with some)
        self.figure_problems: dict[str, list[str]] = {}
        # {figure name: its own title (suptitle, or the title of its only axes)}: report.md
        # captions each figure of an experiment that writes several with it
        self.figure_titles: dict[str, str] = {}
        self._t0 = time.perf_counter()
        self.current = ""

    def savefig(self, fig, name: str) -> Path:
        import matplotlib.pyplot as plt

        from .render import figure_layout_problems

        # overlapping or clipped labels are recorded (status "figure_problems", report.md)
        problems = figure_layout_problems(fig)
        if problems:
            self.figure_problems[name] = problems
            self.progress(f"{name}: {len(problems)} layout problem(s): {problems[0]}"
                          + (" ..." if len(problems) > 1 else ""))
        title = fig._suptitle.get_text() if fig._suptitle is not None else ""
        if not title and len(fig.axes) == 1:
            title = fig.axes[0].get_title()
        if title.strip():
            self.figure_titles[name] = " ".join(title.split())
        path = self.out_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=130, bbox_inches="tight")
        # a vector copy beside the bitmap, for papers (report.md links it)
        fig.savefig(path.with_suffix(".svg"), bbox_inches="tight")
        plt.close(fig)
        self.figures.append(name)
        self.progress(f"wrote {name}")
        return path

    def progress(self, msg: str) -> None:
        if self.verbose:
            dt = time.perf_counter() - self._t0
            print(f"  [{dt:7.1f}s] {self.current}: {msg}", flush=True)


def _default_experiment_dirs() -> list[Path]:
    dirs = []
    env = os.environ.get("JAXSHAPE_EXPERIMENTS")
    if env:
        dirs += [Path(p) for p in env.split(os.pathsep)]
    # Source checkout / editable install: <repo>/experiments beside the package.
    dirs.append(Path(__file__).resolve().parents[2] / "experiments")
    dirs.append(Path.cwd() / "experiments")
    seen, out = set(), []
    for d in dirs:
        d = d.resolve()
        if d not in seen and d.is_dir():
            seen.add(d)
            out.append(d)
    return out


def load_experiments(dirs: list[Path] | None = None) -> dict[str, Experiment]:
    """Import every ``experiments/*.py`` module so that its experiments register."""
    for d in dirs or _default_experiment_dirs():
        for path in sorted(d.glob("*.py")):
            if path.name.startswith("_"):
                continue
            modname = f"jaxshape_experiments.{path.stem}"
            if modname in sys.modules:
                continue
            spec = importlib.util.spec_from_file_location(modname, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[modname] = module
            spec.loader.exec_module(module)
    return registered()


def _matches(e: Experiment, o: str) -> bool:
    short_mod = e.module.rsplit(".", 1)[-1]
    # exact name, module name, or a name followed by a dash-suffix (table-6.2 also
    # selects table-6.2-rom) -- but fig-9.1 does not select fig-9.10
    return e.name == o or e.name.startswith(o + "-") or short_mod == o


def _selected(exps: dict[str, Experiment], only: list[str] | None) -> list[Experiment]:
    """The experiments named by ``only`` (all when empty). A name that selects nothing
    is an error (ValueError) listing the nearest registered names: a misspelt name must
    not silently drop its experiment from the report."""
    if not only:
        return list(exps.values())
    unknown = [o for o in only if not any(_matches(e, o) for e in exps.values())]
    if unknown:
        import difflib

        choices = sorted(set(exps) | {e.module.rsplit(".", 1)[-1] for e in exps.values()})
        parts = []
        for o in unknown:
            near = difflib.get_close_matches(o, choices, n=5, cutoff=0.6)
            parts.append(f"{o!r} (did you mean {', '.join(near)}?)" if near else repr(o))
        raise ValueError(
            f"--only: no experiment named {'; '.join(parts)}; "
            "`jaxshape reproduce --list` lists the registered experiments")
    return [e for e in exps.values() if any(_matches(e, o) for o in only)]


def _run_one(e: Experiment, ctx: Context, verbose: bool) -> tuple[list[Row], dict]:
    ctx.current = e.name
    t0 = time.perf_counter()
    n_fig = len(ctx.figures)
    n_prob = set(ctx.figure_problems)
    try:
        new = e.fn(ctx)
        err = None
    except Exception as exc:  # an experiment failure is reported, not hidden
        new = []
        err = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        print(f"  !! {e.name} failed: {err}", flush=True)
        if verbose:
            traceback.print_exc()
    dt = time.perf_counter() - t0
    # Free the experiment's compiled executables: a full run compiles thousands of
    # XLA programs in one process, and keeping them all crossed the kernel's limit on
    # memory maps (LLVM "Cannot allocate memory", then a crash in sec-10-opt, with
    # 17 GB free). Compilation is deterministic, so no value changes.
    _release_compiled()
    return list(new), dict(name=e.name, title=e.title, seconds=round(dt, 2), rows=len(new),
                           error=err, figures=ctx.figures[n_fig:],
                           figure_problems={k: v for k, v in ctx.figure_problems.items()
                                            if k not in n_prob},
                           figure_titles={k: ctx.figure_titles[k]
                                          for k in ctx.figures[n_fig:] if k in ctx.figure_titles})


def _run_named(name: str, out_dir: Path, quick: bool, verbose: bool):
    # in a worker process: the experiments register on import there too
    e = load_experiments()[name]
    return _run_one(e, Context(out_dir, quick=quick, verbose=verbose), verbose)


_TIMINGS = ".timings.json"  # seconds per experiment of the last run in that folder


def _order(exps: list[Experiment], out_dir: Path) -> list[Experiment]:
    """Longest first (by the last run's timings in ``out_dir``), so that the workers
    finish together; the report keeps the registration order whatever runs first."""
    import json

    try:
        last = json.loads((Path(out_dir) / _TIMINGS).read_text())
    except (OSError, ValueError):
        return exps
    return sorted(exps, key=lambda e: -float(last.get(e.name, 0.0)))


def run_experiments(
    out_dir: Path, only: list[str] | None = None, *, quick: bool = False,
    verbose: bool = True, jobs: int = 1, worker_setup: Callable[[], None] | None = None,
) -> tuple[list[Row], list[dict]]:
    """Run the selected experiments; returns (rows, per-experiment status records).

    ``jobs`` > 1 runs them in that many worker processes (spawned, each set up by
    ``worker_setup``, e.g. float64 and the compilation cache: the library itself never
    changes JAX's configuration). The rows and status come back in registration order
    and every value is the same as in one process (each experiment computes from its own
    inputs only; XLA's CPU compilation is deterministic).
    """
    import json

    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"run_experiments: jobs = {jobs!r} is invalid: must be an integer "
                         ">= 1")
    exps = _selected(load_experiments(), only)
    results: dict[str, tuple[list[Row], dict]] = {}
    if jobs == 1 or len(exps) == 1:
        ctx = Context(out_dir, quick=quick, verbose=verbose)
        for i, e in enumerate(exps, 1):
            if verbose:
                print(f"[{i}/{len(exps)}] {e.name}: {e.title}", flush=True)
            results[e.name] = _run_one(e, ctx, verbose)
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        # spawn, not fork: a forked JAX runtime can deadlock
        with cf.ProcessPoolExecutor(min(jobs, len(exps)), mp.get_context("spawn"),
                                    initializer=worker_setup) as pool:
            futures = {pool.submit(_run_named, e.name, Path(out_dir), quick, verbose): e
                       for e in _order(exps, out_dir)}
            for done, fut in enumerate(cf.as_completed(futures), 1):
                e = futures[fut]
                results[e.name] = fut.result()
                if verbose:
                    st = results[e.name][1]
                    print(f"[{done}/{len(exps)} done] {e.name}: {e.title} "
                          f"({st['seconds']:.1f} s{', FAILED' if st['error'] else ''})",
                          flush=True)
    rows: list[Row] = []
    status = []
    for e in exps:
        new, st = results[e.name]
        rows.extend(new)
        status.append(st)
    try:
        path = Path(out_dir) / _TIMINGS
        old = json.loads(path.read_text()) if path.exists() else {}
        old.update({st["name"]: st["seconds"] for st in status})
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(old, indent=0, sort_keys=True))
    except (OSError, ValueError):
        pass  # timings only order the next run
    return rows, status
