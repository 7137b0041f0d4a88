"""``jaxshape bench``: run every script in ``benchmarks/`` and print one table.

Each benchmark module exposes ``main(quick: bool = False) -> dict`` with the keys
benchmark, jaxshape_s, baseline_s, speedup, compile_s, target (its baseline runs in the
same process). A benchmark is "met" when ``speedup >= target``; for the benchmarks whose
target is a cost ratio (gradient over forward, lower is better) the module sets
``"lower_is_better": True``.

``jaxshape bench --json`` prints the table's rows (`table_rows`) as one JSON list on
standard output, everything else on standard error, so that ``jaxshape bench --json |
python -m json.tool`` works; ``--out`` (default results/bench.json) always gets the full
results.
"""

import contextlib
import importlib.util
import json
import sys
import time
import traceback
from pathlib import Path


def _bench_dir() -> Path:
    for d in (Path(__file__).resolve().parents[1] / "benchmarks", Path.cwd() / "benchmarks"):
        if d.is_dir():
            return d
    raise SystemExit("jaxshape bench: no benchmarks/ folder found (run from a source checkout)")


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(f"jaxshape_benchmarks.{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _met(r: dict) -> str:
    s, t = r.get("speedup"), r.get("target")
    if not isinstance(s, (int, float)) or not isinstance(t, (int, float)):
        return "—"
    ok = s <= t if r.get("lower_is_better") else s >= t
    return "met" if ok else "not met"


def _fmt(x, spec=".3g"):
    if x is None:
        return "—"
    return format(x, spec) if isinstance(x, (int, float)) else str(x)


def _rows(r: dict) -> list[dict]:
    """One table row per case: a benchmark with several targets (single / batched /
    gradient cost, ...) returns ``"cases": [{"case", "jaxshape_s", "baseline_s",
    "speedup", "target", "lower_is_better"?, "compile_s"?}, ...]`` beside its summary."""
    cases = r.get("cases")
    if not cases:
        return [r]
    return [{**c, "benchmark": f"{r['benchmark']}/{c.get('case', i)}"}
            for i, c in enumerate(cases)]


def _select(paths: list[Path], only) -> list[Path]:
    if not only:
        return paths
    names = [p.stem for p in paths]
    unknown = [o for o in only if o not in names]
    if unknown:
        import difflib

        parts = []
        for o in unknown:
            near = difflib.get_close_matches(o, names, n=3, cutoff=0.6)
            parts.append(f"{o!r} (did you mean {', '.join(near)}?)" if near else repr(o))
        raise ValueError(f"--only: no benchmark named {'; '.join(parts)}; "
                         f"benchmarks: {', '.join(names)}")
    return [p for p in paths if p.stem in only]


def table_rows(results: list[dict]) -> list[dict]:
    """The rows of the printed table (one per case), as printed: benchmark (with
    ``/case``), jaxshape_s, baseline_s, speedup, compile_s, target, lower_is_better and
    status ("met", "not met", "—" or "failed"), plus any other keys of the case."""
    rows = []
    for r in results:
        if "error" in r:
            rows.append({"benchmark": r["benchmark"], "status": "failed", "error": r["error"]})
            continue
        for row in _rows(r):
            row = {k: v for k, v in row.items() if k not in ("cases", "case")}
            row.setdefault("lower_is_better", False)
            row["status"] = _met(row)
            rows.append(row)
    return rows


def _check_writable(out: Path) -> None:
    """A ValueError naming --out if the file ``out`` cannot be written (its folder cannot
    be made or written to)."""
    import tempfile

    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out.parent, prefix=".jaxshape-write-test-"):
            pass
    except OSError as exc:
        raise ValueError(f"--out {out}: cannot write there "
                         f"({exc.strerror or type(exc).__name__})") from exc


def main(only=None, out="results/bench.json", quick: bool = False,
         json_out: bool = False) -> int:
    """Run the benchmarks (all, or those named in ``only``), print the table, write the
    full results to ``out``; with ``json_out`` the table's rows go to standard output
    as one JSON list and everything else (progress, the text table) to standard error."""
    paths = _select(sorted(p for p in _bench_dir().glob("*.py") if not p.name.startswith("_")),
                    only)
    _check_writable(Path(out))  # before minutes of benchmarks, not after
    stdout = sys.stdout
    with contextlib.redirect_stdout(sys.stderr) if json_out else contextlib.nullcontext():
        results = _run_all(paths, quick)
        print(_table(results))
        for r in results:
            r["status"] = "failed" if "error" in r else _met(r)
            for c in r.get("cases") or []:
                c["status"] = _met(c)
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=1, default=_jsonable) + "\n")
        print(f"\nwrote {out}")
    if json_out:
        stdout.write(json.dumps(table_rows(results), indent=1, default=_jsonable) + "\n")
        stdout.flush()
    return 1 if any("error" in r for r in results) else 0


def _run_all(paths, quick) -> list[dict]:
    results = []
    for i, p in enumerate(paths, 1):
        print(f"[{i}/{len(paths)}] benchmarks/{p.name}", flush=True)
        t0 = time.perf_counter()
        try:
            r = _load(p).main(quick=quick)
            if "summary" in r and isinstance(r["summary"], dict):
                r = {**r["summary"], **{k: v for k, v in r.items() if k != "summary"}}
            r = {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
                 for k, v in r.items()}
            r.setdefault("benchmark", p.stem)
        except Exception as exc:
            traceback.print_exc()
            r = {"benchmark": p.stem, "error": f"{type(exc).__name__}: {exc}"}
        r["wall_s"] = time.perf_counter() - t0
        results.append(r)
    return results


def _table(results) -> str:
    w = max([28] + [len(row["benchmark"]) for r in results if "error" not in r
                    for row in _rows(r)])
    head = f"{'benchmark':{w}s} {'jaxshape s':>11s} {'baseline s':>11s} {'ratio':>9s} " \
           f"{'compile s':>10s} {'target':>8s}  status"
    lines = ["", head, "-" * len(head)]
    for r in results:
        if "error" in r:
            lines.append(f"{r['benchmark']:{w}s} FAILED: {r['error']}")
            continue
        for row in _rows(r):
            lines.append(f"{row['benchmark']:{w}s} {_fmt(row.get('jaxshape_s')):>11s} "
                         f"{_fmt(row.get('baseline_s')):>11s} {_fmt(row.get('speedup')):>9s} "
                         f"{_fmt(row.get('compile_s')):>10s} {_fmt(row.get('target')):>8s}  "
                         f"{_met(row)}")
    return "\n".join(lines)


def _jsonable(o):
    try:
        return float(o)
    except (TypeError, ValueError):
        return str(o)
