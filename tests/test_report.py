"""The reproduction report: rows, verdicts, writers, determinism (issues 2 and 9)."""

import json

import numpy as np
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


def _deterministic_runs(tmp_path, jobs, setup=None, only=("table-6.4",), quick=False):
    outs, statuses = [], []
    for k, j in enumerate(jobs):
        d = tmp_path / f"run{k}"
        rows, status = run_experiments(d, list(only), verbose=False, jobs=j,
                                       worker_setup=setup, quick=quick)
        assert all(s["error"] is None for s in status) and len(rows) >= 3
        write_report(d, rows, status, {})
        outs.append((d / "report.json").read_bytes())
        statuses.append(status)
    assert outs[0] == outs[1]
    return json.loads(outs[0]), statuses


# Cheap experiments at --quick size (a delay-equation root solve with its gradient ascent,
# and optimistix constraint solves of the damped EI family): two runs of them give the
# determinism check, and their figures the layout check. Together their figures use what
# the report's figures use: several panels under constrained layout, colour bars, shared
# axes, legends inside and beside the axes, suptitles.
_CHEAP = ("fig-3.7", "damped-ei")


def test_reproduce_is_deterministic(tmp_path):
    """Two runs of the same experiments (`run_experiments` frees the compiled executables
    after each experiment, so the second run compiles again) give byte-identical
    report.json numbers; and every figure they write has no overlapping or clipped tick
    labels, axis labels, titles or legends (checked by `Context.savefig`; a full
    `jaxshape reproduce` records the same check per figure in report.md). One test, so
    that the experiments run once (pytest-xdist may place two tests on two workers)."""
    data, statuses = _deterministic_runs(tmp_path, [1, 1], only=_CHEAP, quick=True)
    assert [s["name"] for s in statuses[0]] == list(_CHEAP)
    assert {r["id"].split("/")[0] for r in data} == set(_CHEAP)
    for status in statuses:
        assert sorted(f for s in status for f in s["figures"]) == ["damped-ei.png",
                                                                    "fig-3.7.png"]
        problems = {k: v for s in status for k, v in s["figure_problems"].items()}
        assert problems == {}, problems


@pytest.mark.slow  # two spawned workers compile the ROM again: ~1.5 min
def test_reproduce_in_worker_processes_is_identical(tmp_path, jax_cache_env):
    """One process and two spawned worker processes (``jaxshape reproduce --jobs 2``)
    give byte-identical report.json numbers."""
    import functools

    from jaxshape.cli import _worker_setup

    setup = functools.partial(_worker_setup, "JAXSHAPE_CACHE" in jax_cache_env,
                              jax_cache_env.get("JAXSHAPE_CACHE"))
    data, statuses = _deterministic_runs(tmp_path, [1, 2], setup)
    # "table-6.4" selects table-6.4 and table-6.4-rom
    assert sorted(s["name"] for s in statuses[0]) == ["table-6.4", "table-6.4-rom"]
    vp = next(r for r in data if r["id"] == "table-6.4/exact/V_p")
    assert vp["reference"] == "held out" and vp["verdict"] == "computed (held out)"
    assert 10.0 < vp["value"] < 100.0


def test_run_experiments_rejects_bad_jobs(tmp_path):
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="jobs"):
            run_experiments(tmp_path, ["table-6.4"], jobs=bad)


def test_only_selects_names_modules_and_dash_suffixes_not_number_prefixes():
    from jaxshape.report.registry import Experiment, _selected

    exps = {n: Experiment(name=n, title=n, fn=None, module=f"experiments.{m}")
            for n, m in [("fig-9.1", "mirror_frequencies"), ("fig-9.10", "mirror_resonance"),
                         ("table-6.2", "mirror_statics"), ("table-6.2-rom", "mirror_rom")]}
    names = lambda only: sorted(e.name for e in _selected(exps, only))
    assert names(["fig-9.1"]) == ["fig-9.1"]
    assert names(["table-6.2"]) == ["table-6.2", "table-6.2-rom"]
    assert names(["mirror_resonance"]) == ["fig-9.10"]


def test_natural_sort_and_chapters():
    from jaxshape.report.render import chapter_of, natural_key

    names = ["fig-10.3", "fig-2.4", "fig-9.10", "fig-9.3", "table-6.2-rom", "table-6.2"]
    assert sorted(names, key=natural_key) == ["fig-2.4", "fig-9.3", "fig-9.10", "fig-10.3",
                                              "table-6.2", "table-6.2-rom"]
    assert [chapter_of(n) for n in ("fig-3.8", "table-6.2-rom", "sec-10-opt", "fig-4.3-4.4",
                                    "rom-convergence", "fig-12.1")] == [3, 6, 10, 4, None, None]


def test_report_grouped_by_chapter_with_inline_figures(tmp_path):
    """report.md: chapters in order with a verdict summary each, experiments in natural
    order, each figure inline after its own experiment's rows, vector copies linked."""
    rows = [compare("fig-10.3/a/x", "q", 1.0, 1.0),                 # exp fig-10.3
            compare("fig-2.4/a/x", "q", 1.0, 2.0, reason="typo"),   # exp fig-2.4
            compare("fig-2.4/b/y", "q", 3.0),
            compare("catalogue/zv/t", "q", 1.0, HELD_OUT)]          # exp catalogue
    status = [dict(name="fig-10.3", title="peak time", seconds=1, rows=1, error=None,
                   figures=["fig-10.3.png", "fig-10.3-b.png"],
                   figure_titles={"fig-10.3.png": "$\\omega_1$ of the ROM",
                                  "fig-10.3-b.png": "the command"},
                   figure_problems={"fig-10.3-b.png": ["axes 0 legend overlaps axes 0 x tick '1'"]}),
              dict(name="fig-2.4", title="sway", seconds=1, rows=2, error=None),
              dict(name="catalogue", title="shapers", seconds=1, rows=1, error=None,
                   figures=["catalogue-sensitivity.png"])]
    for f in ("fig-10.3.png", "fig-10.3-b.png", "fig-2.4.png", "fig-2.4.svg", "catalogue-sensitivity.png",
              "stray.png", "fig-10.1.png", "fig-2.4-detail.png"):
        (tmp_path / f).write_bytes(b"x")
    write_report(tmp_path, rows, status, {})
    md = (tmp_path / "report.md").read_text()
    # json keeps run order
    assert [d["id"] for d in json.loads((tmp_path / "report.json").read_text())] == \
        [r.id for r in rows]
    pos = lambda s: md.index(s)  # noqa: E731
    assert pos("## Chapter 2:") < pos("## Chapter 10:") < pos("## Other experiments")
    # chapter summaries: chapter 2 has one reproduced-free differ and one computed row
    ch2 = md[pos("## Chapter 2:"):pos("## Chapter 10:")]
    assert "2 rows: 0 reproduced, 1 differ, 0 computed (held out), 1 computed" in ch2
    assert "| `fig-2.4/a/x` |" in ch2 and "differs: typo" in ch2
    # the figure sits after its rows, inside its chapter, with a caption and the SVG link
    assert pos("| `fig-2.4/b/y` |") < pos("![sway](fig-2.4.png)") < pos("## Chapter 10:")
    assert "*Figure `fig-2.4`: sway.* ([SVG](fig-2.4.svg))" in ch2
    ch10 = md[pos("## Chapter 10:"):pos("## Other experiments")]
    # an experiment's several figures are told apart by their own titles (mathtext
    # stripped); a layout problem found when the figure was saved is shown under it
    assert "![peak time; omega_1 of the ROM](fig-10.3.png)" in ch10
    assert "![peak time; the command](fig-10.3-b.png)" in ch10
    assert ("Layout check of `fig-10.3-b.png`: 1 problem(s): axes 0 legend overlaps axes 0 "
            "x tick '1'.") in ch10
    assert "Layout check of `fig-10.3.png`" not in md
    assert "**1 figure(s) with layout problems** (listed under each)." in md
    # a single figure keeps the experiment's title
    assert "![sway](fig-2.4.png)" in ch2
    other = md[pos("## Other experiments"):]
    assert "![shapers](catalogue-sensitivity.png)" in other
    assert pos("### Other figures") < pos("![stray](stray.png)")
    # an unclaimed figure goes to the end of its own chapter; a dash-suffixed one to the
    # experiment it extends
    assert pos("### fig-10.3") < pos("### Other figures of this chapter") \
        < pos("![fig-10.1](fig-10.1.png)") < pos("## Other experiments")
    assert pos("![sway](fig-2.4.png)") < pos("![sway](fig-2.4-detail.png)") < pos("## Chapter 10:")
    # summary table by chapter
    assert ("| [2. Mathematical Modeling of Quay-Side Container Cranes](#chapter-2) "
            "| 1 | 2 | 0 | 1 | 0 | 1 | 0 |") in md


def test_failed_experiment_is_reported_in_its_chapter(tmp_path):
    status = [dict(name="fig-6.7", title="tilt", seconds=0.1, rows=0, error="ValueError: x")]
    write_report(tmp_path, [], status, {})
    md = (tmp_path / "report.md").read_text()
    assert "1 experiment(s) failed" in md and "**FAILED**: ValueError: x" in md
    assert md.index("## Chapter 6:") < md.index("**FAILED**")


@pytest.mark.slow
def test_fig_6_7_and_10_2_experiments(tmp_path):
    """The two figures added for issue 19 run and show what the text says: the ROM follows
    the exact static curve (Fig. 6.7); the peak time grows with the step voltage and the
    first-order solution tracks the numerical one better than the linear solution at high
    voltage (Fig. 10.2)."""
    rows, status = run_experiments(tmp_path, ["fig-6.7", "fig-10.2"], quick=True,
                                   verbose=False)
    assert [s["error"] for s in status] == [None, None]
    by = {r.id: r for r in rows}
    assert by["fig-6.7/rom/max_deviation_over_pull_in_angle"].value < 0.05
    assert 0.1 < by["fig-6.7/exact/pull_in_angle_deg"].value < 1.0
    assert by["fig-10.2/numerical/t_p_high_us"].value > by["fig-10.2/numerical/t_p_low_us"].value
    assert by["fig-10.2/first-order/max_rel_error"].value \
        < by["fig-10.2/linear/max_rel_error"].value
    assert (tmp_path / "fig-6.7.png").exists() and (tmp_path / "fig-10.2.png").exists()


# ------------------------------------------------------------------ figure layout (issue 19)
def test_figure_layout_check_finds_overlaps_and_clipping():
    """figure_layout_problems flags crowded tick labels, a label leaving the canvas and a
    legend on the axis labels, and passes a clean figure."""
    from jaxshape.report import figure_layout_problems, figure_style

    plt = figure_style()
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0.0, 1e-3], [0.0, 1.0], label="a")
    ax.set(xlabel="sigma [1/T]", ylabel="a [1]", title="clean")
    ax.legend()
    assert figure_layout_problems(fig) == []
    # crowded plain tick labels overlap each other
    fig, ax = plt.subplots(figsize=(2.5, 2))
    ax.plot([0.0, 1e-3], [0.0, 1.0])
    ax.ticklabel_format(axis="x", style="plain")
    ax.set_xticks(np.linspace(0.0, 1e-3, 9))
    probs = figure_layout_problems(fig)
    assert probs and all("x tick" in p and "overlaps" in p for p in probs)
    # a detached "1e-3" multiplier instead of plain units
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0.0, 1e-3], [0.0, 1.0])
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-2, 2))
    assert any("x offset text" in p and "plain units" in p for p in figure_layout_problems(fig))
    # without a layout engine a long label leaves the canvas
    fig, ax = plt.subplots(figsize=(2, 2), layout="none")
    ax.set_ylabel("a y label far too long for a figure two inches high")
    assert any("y-label leaves the figure" in p for p in figure_layout_problems(fig))
    # a legend placed over the x tick labels
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [0, 1], label="a long legend entry")
    ax.legend(loc="center", bbox_to_anchor=(0.5, -0.02))
    assert any("legend" in p and "tick" in p for p in figure_layout_problems(fig))
    plt.close("all")
