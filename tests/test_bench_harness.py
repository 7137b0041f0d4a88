"""`jaxshape bench`: the harness runs every benchmark module and prints one row per case."""

import json
import textwrap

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
