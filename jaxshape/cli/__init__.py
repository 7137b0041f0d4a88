"""The ``jaxshape`` command: ``reproduce``, ``design``, ``bench``.

The CLI (unlike the library) enables float64, selects the CPU unless told otherwise and
turns on JAX's persistent compilation cache (`jaxshape.enable_compilation_cache`; folder
``--cache-dir``, else ``$JAXSHAPE_CACHE``, else ``~/.cache/jaxshape/jax``; ``--no-cache``
turns it off). A bad argument is one line ``jaxshape ...: error: ...`` naming it, and exit
status 2.
"""

import argparse
import contextlib
import os
import sys
import time
from pathlib import Path


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``prog: error: message (see prog --help)``, status 2."""

    def error(self, message):
        _one_line_error(self.prog, message)


def _one_line_error(prog: str, message) -> "None":
    msg = " ".join(str(message).split())  # one line, whatever the message held
    sys.stderr.write(f"{prog}: error: {msg} (see {prog} --help)\n")
    sys.exit(2)


def _argparse_error(self, message):  # for the delegated parsers (design crane/mirror)
    _one_line_error(self.prog, message)


@contextlib.contextmanager
def _one_line_argparse_errors():
    # `design crane` / `design mirror` build their own argparse parsers (in
    # jaxshape/cli/design_crane.py, jaxshape/cli/design_mirror.py); while they run from here their
    # usage errors are one line too.
    old = argparse.ArgumentParser.error
    argparse.ArgumentParser.error = _argparse_error
    try:
        yield
    finally:
        argparse.ArgumentParser.error = old


def _setup_jax(args) -> None:
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import jax

    jax.config.update("jax_enable_x64", True)
    if getattr(args, "cache", True):
        from .._cache import enable_compilation_cache

        try:
            enable_compilation_cache(getattr(args, "cache_dir", None))
        except OSError as exc:  # the cache is an optimisation only
            print(f"jaxshape: compilation cache disabled ({exc})", file=sys.stderr)


def _worker_setup(cache: bool, cache_dir) -> None:
    # a `reproduce --jobs` worker process: the same JAX setup as the parent
    import argparse as _ap

    _setup_jax(_ap.Namespace(cache=cache, cache_dir=cache_dir))


def _jobs(value: str) -> int:
    if value == "auto":
        return max(1, min(os.cpu_count() or 1, 4))
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"invalid value {value!r}: an integer >= 1 or 'auto'")
    return n


def _reproduce(args) -> int:
    _setup_jax(args)
    import jax

    from ..report import run_experiments, write_report, load_experiments

    if args.list:
        for name, e in sorted(load_experiments().items()):
            print(f"{name:24s} {e.title}")
        return 0
    if args.only:
        from ..report.registry import _selected

        _selected(load_experiments(), args.only)  # unknown names: error before any work
    out = Path(args.out)
    from .._bench import _check_writable

    _check_writable(out / "report.json")  # before the experiments run, not after
    t0 = time.perf_counter()
    import functools

    setup = functools.partial(_worker_setup, getattr(args, "cache", True),
                              getattr(args, "cache_dir", None))
    rows, status = run_experiments(out, args.only, quick=args.quick, jobs=args.jobs,
                                   worker_setup=setup)
    wall = time.perf_counter() - t0
    from .. import __version__

    meta = {
        "jaxshape": __version__, "jax": jax.__version__,
        "backend": jax.default_backend(), "float64": bool(jax.config.jax_enable_x64),
        "experiments": len(status), "worker processes": args.jobs,
        "wall time (s)": f"{wall:.1f}",
    }
    write_report(out, rows, status, meta)
    n_fail = sum(s["error"] is not None for s in status)
    n_diff = sum(r.verdict.startswith("differs") for r in rows)
    print(f"\nwrote {out / 'report.md'} and {out / 'report.json'}: {len(rows)} rows, "
          f"{n_diff} differ, {n_fail} experiments failed, {wall:.1f} s")
    return 1 if n_fail else 0


def _design(args) -> int:
    _setup_jax(args)
    if args.system == "mirror":
        from . import design_mirror as mod
    else:
        from . import design_crane as mod
    main = getattr(mod, "cli_main", None)
    if main is None:
        print(f"jaxshape design {args.system}: not available in this version", file=sys.stderr)
        return 2
    with _one_line_argparse_errors():
        return int(main(list(args.options)) or 0)


def _bench(args) -> int:
    _setup_jax(args)
    from .. import _bench

    return int(_bench.main(args.only, args.out, quick=args.quick, json_out=args.json) or 0)


def _cache_options(p, top: bool = False) -> None:
    # On the subcommands too (`jaxshape reproduce --no-cache`); SUPPRESS there so that a
    # subcommand's default does not override `jaxshape --no-cache reproduce`.
    kw = {} if top else {"default": argparse.SUPPRESS}
    p.add_argument("--no-cache", dest="cache", action="store_false",
                   help="do not use JAX's persistent compilation cache", **kw)
    p.add_argument("--cache-dir", metavar="DIR", dest="cache_dir",
                   help="compilation cache folder (default: $JAXSHAPE_CACHE or "
                        "~/.cache/jaxshape/jax)", **kw)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxshape", description=__doc__.splitlines()[0],
                     epilog="`jaxshape COMMAND --help` lists the options of each command.")
    _cache_options(parser, top=True)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=_Parser)

    p = sub.add_parser("reproduce", help="run the registered experiments and write the report",
                       description="Run the registered experiments (experiments/*.py) and "
                                   "write report.md / report.json and the figures.")
    p.add_argument("--only", nargs="+", metavar="NAME",
                   help="experiment names (e.g. table-6.2), name prefixes or module names; "
                        "an unknown name is an error")
    p.add_argument("--out", default="results", help="output folder (default: results/)")
    p.add_argument("--quick", action="store_true", help="coarser grids (for smoke tests)")
    p.add_argument("--list", action="store_true", help="list the registered experiments")
    p.add_argument("--jobs", "-j", type=_jobs, default="auto", metavar="N",
                   help="worker processes (default: auto = the CPU count, at most 4; the "
                        "values do not depend on it; each process needs ~2 GB)")
    _cache_options(p)

    d = sub.add_parser("design", help="gradient-based design (crane shapers, mirror redesign)",
                       usage="jaxshape design [-h] [--no-cache] [--cache-dir DIR] "
                             "{crane,mirror} [OPTIONS ...]",
                       description="Gradient-based design. Options after SYSTEM go to it: "
                                   "`jaxshape design crane --help`, "
                                   "`jaxshape design mirror --help`.")
    d.add_argument("system", choices=["crane", "mirror"], metavar="SYSTEM", nargs="?",
                   help="crane (shaped trolley commands) or mirror (micromirror redesign)")
    d.set_defaults(subparser=d)
    # Everything after SYSTEM, --help included, belongs to that system's own parser.
    d.add_argument("options", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    _cache_options(d)

    b = sub.add_parser("bench", help="run benchmarks/ and print one table",
                       description="Run the scripts in benchmarks/ (each in this process) "
                                   "and print one table of their rows.")
    b.add_argument("--only", nargs="+", metavar="NAME",
                   help="benchmark names (file stems, e.g. rom first_call); an unknown name "
                        "is an error")
    b.add_argument("--out", default="results/bench.json",
                   help="JSON file for the full results (default: results/bench.json)")
    b.add_argument("--json", action="store_true",
                   help="print the table's rows as JSON on standard output (progress and "
                        "the text table go to standard error)")
    b.add_argument("--quick", action="store_true", help="smaller problem sizes")
    _cache_options(b)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``jaxshape`` command with ``argv`` (default: ``sys.argv[1:]``); returns the
    exit status. A usage error raises ``SystemExit(2)`` after one line on stderr."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "design" and args.system is None:
        args.subparser.error("argument SYSTEM: required, one of crane, mirror")
    prog = f"jaxshape {args.command}" + (f" {args.system}" if args.command == "design" else "")
    run = {"reproduce": _reproduce, "design": _design, "bench": _bench}[args.command]
    try:
        return run(args)
    except SystemExit as exc:
        # sys.exit("message") in a subcommand: a usage error, reported as one line.
        if exc.code is None or isinstance(exc.code, int):
            raise
        _one_line_error(prog, exc.code)
    except (ValueError, TypeError) as exc:
        # An invalid option value rejected by the library (its message names the
        # argument and its valid range): one line, not a traceback (JAXSHAPE_DEBUG=1
        # shows the traceback).
        if os.environ.get("JAXSHAPE_DEBUG"):
            raise
        _one_line_error(prog, exc)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
