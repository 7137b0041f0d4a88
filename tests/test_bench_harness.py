"""`jaxshape bench`: the harness runs every benchmark module and prints one row per case."""

import json
import textwrap

import pytest

from jaxshape import _bench


def test_one_row_per_case_met_and_not_met(tmp_path, monkeypatch, capsys):
    bench = tmp_path / "benchmarks"
    bench.mkdir()
    (bench / "toy.py").write_text(textwrap.dedent("""
        def main(quick=False):
            return {"benchmark": "toy", "jaxshape_s": 0.5, "baseline_s": 10.0,
                    "speedup": 20.0, "compile_s": 1.0, "target": 10.0,
                    "cases": [{"case": "single", "jaxshape_s": 0.5, "baseline_s": 10.0,
                               "speedup": 20.0, "target": 10.0},
                              {"case": "gradient", "speedup": 5.0, "target": 4.0,
                               "lower_is_better": True}]}
    """))
    (bench / "broken.py").write_text("def main(quick=False):\n    raise RuntimeError('boom')\n")
    monkeypatch.setattr(_bench, "_bench_dir", lambda: bench)
    out = tmp_path / "bench.json"
    rc = _bench.main(None, str(out), quick=True)
    text = capsys.readouterr().out
    assert rc == 1  # a failing benchmark makes the command fail
    lines = {ln.split()[0]: ln for ln in text.splitlines() if ln.startswith(("toy", "broken"))}
    assert lines["toy/single"].rstrip().endswith(" met")
    assert lines["toy/gradient"].rstrip().endswith("not met")  # 5x > 4x, lower is better
    assert "FAILED: RuntimeError: boom" in lines["broken"]
    res = {r["benchmark"]: r for r in json.loads(out.read_text())}
    assert res["broken"]["status"] == "failed"
    assert [c["status"] for c in res["toy"]["cases"]] == ["met", "not met"]


def _first_call():
    return _bench._load(_bench._bench_dir() / "first_call.py")


def test_first_call_table_rows_and_failed_case():
    fc = _first_call()
    assert set(fc.QUICK) <= set(fc.CASES) and len(fc.CASES) == 14
    row = {"case": "mirror.exact_pull_in", "first_cold_s": 3.61, "first_warm_s": 0.42,
           "steady_s": 3.3e-4, "n_compiles": 2, "backend_compile_s": 2.9}
    out = {"cases": [row, {"case": "crane.simulate", "error": "boom"}],
           "load_avg_1min": [1.0, 2.5], "cpu_count": 2, "wall_s": 12.0}
    text = fc.markdown_table(out)
    assert "| `mirror.exact_pull_in` | 3.61 s | 0.42 s | 0.33 ms | 2 (2.9) |" in text
    assert "| `crane.simulate` | failed: boom" in text
    assert "load average 1.0-2.5" in text
    with pytest.raises(ValueError, match="unknown entry points"):
        fc.main(only=["nope"])


@pytest.mark.slow
def test_first_call_runs_fresh_processes_and_the_warm_cache_hits(monkeypatch):
    fc = _first_call()
    monkeypatch.setattr(fc, "CASES", {"toy": ("x = jnp.arange(3.0)", "jnp.sin(x) * 2", 2.0)})
    out = fc.main(only=["toy"], verbose=False)
    (c,) = out["cases"]
    assert c["first_cold_s"] > c["steady_s"] > 0 and c["n_compiles"] >= 1
    assert c["warm_cache_hits"] >= 1  # the second process loaded what the first compiled
    assert c["recompiles_in_steady_calls"] == 0 and c["met_cold"] in (True, False)
