"""The reproduction report: rows, verdicts, writers, determinism (issues 2 and 9)."""

import json

import pytest

from jaxshape.report import HELD_OUT, compare, run_experiments, write_report


def test_compare_verdicts():
    r = compare("table-6.2/exact/V_p", "V_p", 17.684, 17.74, unit="V", tolerance=0.01)
    assert r.verdict == "reproduced" and r.rel_diff == pytest.approx(0.056 / 17.74)
    r = compare("x/y/z", "q", 1.3, 1.0, tolerance=0.1, reason="model difference")
    assert r.verdict == "differs: model difference"
    r = compare("x/y/z", "q", 2.0, HELD_OUT)
    assert r.verdict == "computed (held out)" and r.rel_diff is None
    r = compare("x/y/z", "q", 2.0)
    assert r.verdict == "computed" and r.reference is None
    r = compare("x/y/z", "q", float("nan"), 1.0, reason="solver failed")
    assert r.verdict.startswith("differs")


def test_report_files(tmp_path):
    rows = [compare("a/b/c", "q", 1.0, 1.0), compare("a/b/d", "q", 2.0, HELD_OUT)]
    write_report(tmp_path, rows, [dict(name="a", title="t", seconds=0.1, rows=2, error=None)],
                 {"jaxshape": "test"})
    data = json.loads((tmp_path / "report.json").read_text())
    assert [d["id"] for d in data] == ["a/b/c", "a/b/d"]
    assert set(data[0]) == {"id", "quantity", "unit", "reference", "value", "rel_diff",
                            "tolerance", "verdict", "note"}
    md = (tmp_path / "report.md").read_text()
    assert "| `a/b/d` |" in md and "held out" in md


def test_reproduce_is_deterministic(tmp_path):
    """Two runs of an experiment give byte-identical report.json numbers."""
    outs = []
    for k in range(2):
        d = tmp_path / f"run{k}"
        rows, status = run_experiments(d, ["table-6.4"], verbose=False)
        assert status[0]["error"] is None and len(rows) >= 3
        write_report(d, rows, status, {})
        outs.append((d / "report.json").read_bytes())
        assert (d / "report.json").exists()
    assert outs[0] == outs[1]
    data = json.loads(outs[0])
    vp = next(r for r in data if r["id"] == "table-6.4/exact/V_p")
    assert vp["reference"] == "held out" and vp["verdict"] == "computed (held out)"
    assert 10.0 < vp["value"] < 100.0


def test_only_selects_names_modules_and_dash_suffixes_not_number_prefixes():
    from jaxshape.report.registry import Experiment, _selected

    exps = {n: Experiment(name=n, title=n, fn=None, module=f"experiments.{m}")
            for n, m in [("fig-9.1", "mirror_frequencies"), ("fig-9.10", "mirror_resonance"),
                         ("table-6.2", "mirror_statics"), ("table-6.2-rom", "mirror_rom")]}
    names = lambda only: sorted(e.name for e in _selected(exps, only))
    assert names(["fig-9.1"]) == ["fig-9.1"]
    assert names(["table-6.2"]) == ["table-6.2", "table-6.2-rom"]
    assert names(["mirror_resonance"]) == ["fig-9.10"]
