"""The ``jaxshape`` command line (issues 17 and 18): every subcommand's --help lists its
options; usage errors are one line naming the argument with exit status 2, never a
traceback; unknown experiment / benchmark names list near matches; ``bench --json``.

In-process through `jaxshape.cli.main` (one subprocess checks the installed script).
"""

import json
import subprocess
import sys
import textwrap

import pytest

from jaxshape import _bench, cli


def _run(argv, capsys):
    # --no-cache: in-process, the CLI must not move the suite's compilation cache
    try:
        code = cli.main(["--no-cache"] + argv)
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(err: str, *words):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "error:" in lines[0] and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.mark.parametrize("argv, options", [
    ([], ["reproduce", "design", "bench", "--no-cache", "--cache-dir"]),
    (["reproduce", "--help"], ["--only", "--out", "--quick", "--list", "--no-cache"]),
    (["bench", "--help"], ["--only", "--out", "--json", "--quick"]),
    (["design", "--help"], ["crane", "mirror"]),
    (["design", "crane", "--help"], ["--distance", "--hoist", "--robust", "--steps"]),
    (["design", "mirror", "--help"], ["--margin", "--vary", "--steps", "--grid", "--params",
                                      "--load", "--save", "--model", "--beam-length",
                                      "--progress"]),
])
def test_help_of_each_subcommand_lists_its_options(argv, options, capsys):
    code, out, err = _run(argv + (["--help"] if not argv else []), capsys)
    assert code == 0, err
    for o in options:
        assert o in out, (o, out)
    if argv[:1] == ["design"] and len(argv) == 3:  # the system's own parser, not the parent
        assert f"jaxshape design {argv[1]}" in out.splitlines()[0]


@pytest.mark.parametrize("argv, words", [
    (["frobnicate"], ["invalid choice", "frobnicate"]),
    (["reproduce", "--bogus"], ["--bogus"]),
    (["bench", "--quick", "extra"], ["extra"]),
    (["design"], ["SYSTEM"]),
    (["design", "tower"], ["tower"]),
    (["design", "crane", "--distance", "far"], ["--distance", "far"]),
    (["design", "crane", "--hoist", "35", "--out", "/tmp/_jaxshape_cli_unused"],
     ["--hoist", "35"]),
    (["design", "mirror", "--steps", "1.5"], ["--steps", "1.5"]),
    (["design", "mirror", "--bogus"], ["--bogus"]),
    (["design", "mirror", "--model", "fem"], ["--model", "fem"]),
    (["design", "mirror", "--beam-length", "long"], ["--beam-length", "long"]),
    (["design", "mirror", "--params", "/nonexistent/mirror.toml"], ["--params", "TOML"]),
    (["design", "mirror", "--margin", "nan"], ["margin"]),
])
def test_bad_arguments_one_line_status_2(argv, words, capsys):
    code, out, err = _run(argv, capsys)
    assert code == 2, (code, out, err)
    _one_line_error(err, *words)


def test_value_error_of_a_subcommand_is_one_line(monkeypatch, capsys):
    from jaxshape.cli import design_crane as design

    def bad(argv):
        raise ValueError("distance must be > 0 (m), got -1.0")

    monkeypatch.setattr(design, "cli_main", bad)
    code, out, err = _run(["design", "crane", "--distance", "-1"], capsys)
    assert code == 2
    _one_line_error(err, "jaxshape design crane: error:", "distance must be > 0")


def test_unknown_experiment_lists_near_matches(capsys):
    code, out, err = _run(["reproduce", "--only", "tabel-6.2", "table-6.4",
                           "--out", "/tmp/_jaxshape_cli_unused"], capsys)
    assert code == 2, (out, err)
    line = _one_line_error(err, "tabel-6.2", "did you mean", "table-6.2")
    assert "'table-6.4'" not in line  # a valid name is not reported


def test_selected_rejects_any_unknown_name():
    from jaxshape.report.registry import Experiment, _selected

    exps = {n: Experiment(name=n, title=n, fn=None, module=f"experiments.{m}")
            for n, m in [("fig-9.1", "mirror_frequencies"), ("table-6.2", "mirror_statics")]}
    assert [e.name for e in _selected(exps, ["fig-9.1", "mirror_statics"])] == \
        ["fig-9.1", "table-6.2"]
    with pytest.raises(ValueError, match=r"'fig-9\.2' \(did you mean fig-9\.1\?\)"):
        _selected(exps, ["table-6.2", "fig-9.2"])  # one good name does not hide a bad one
    with pytest.raises(ValueError, match="'zzz';"):
        _selected(exps, ["zzz"])


@pytest.fixture
def toy_benchmarks(tmp_path, monkeypatch):
    bench = tmp_path / "benchmarks"
    bench.mkdir()
    (bench / "toy.py").write_text(textwrap.dedent("""
        def main(quick=False):
            print("toy: timing")  # a benchmark's own chatter must not reach --json stdout
            return {"benchmark": "toy", "jaxshape_s": 0.5, "baseline_s": 10.0,
                    "speedup": 20.0, "compile_s": 1.0, "target": 10.0, "quick": quick,
                    "cases": [{"case": "single", "jaxshape_s": 0.5, "baseline_s": 10.0,
                               "speedup": 20.0, "target": 10.0},
                              {"case": "gradient", "speedup": 5.0, "target": 4.0,
                               "lower_is_better": True}]}
    """))
    monkeypatch.setattr(_bench, "_bench_dir", lambda: bench)
    return tmp_path


def test_bench_json_prints_rows_on_stdout(toy_benchmarks, capsys):
    out_file = toy_benchmarks / "b.json"
    code, out, err = _run(["bench", "--only", "toy", "--quick", "--json",
                           "--out", str(out_file)], capsys)
    assert code == 0, err
    rows = json.loads(out)  # stdout is exactly one JSON document
    assert [(r["benchmark"], r["status"]) for r in rows] == [("toy/single", "met"),
                                                             ("toy/gradient", "not met")]
    assert rows[0]["speedup"] == 20.0 and rows[1]["lower_is_better"] is True
    assert "toy: timing" in err and "toy/single" in err  # chatter and table on stderr
    full = json.loads(out_file.read_text())
    assert full[0]["quick"] is True and len(full[0]["cases"]) == 2


def test_bench_unknown_name_lists_near_matches(toy_benchmarks, capsys):
    code, out, err = _run(["bench", "--only", "tyo"], capsys)
    assert code == 2
    _one_line_error(err, "'tyo'", "did you mean toy")


def test_installed_script_help_exits_0_and_bad_option_2():
    r = subprocess.run([sys.executable, "-m", "jaxshape.cli", "design", "crane", "--help"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "--distance" in r.stdout, r.stderr
    r = subprocess.run([sys.executable, "-m", "jaxshape.cli", "bench", "--frob"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--frob" in r.stderr, r.stderr
    # `python -m jaxshape` is the same command
    r = subprocess.run([sys.executable, "-m", "jaxshape", "reproduce", "--help"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "--only" in r.stdout, r.stderr


_CACHE_SCRIPT = textwrap.dedent("""
    import json, os, sys
    import jax
    import jaxshape
    events = []
    jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
    before = jax.config.jax_compilation_cache_dir  # importing jaxshape sets nothing
    a = jaxshape.enable_compilation_cache(min_compile_time_secs=0)  # $JAXSHAPE_CACHE
    jax.jit(lambda x: jax.numpy.sin(x) * 3.0)(1.0).block_until_ready()
    hits_a = events.count("/jax/compilation_cache/cache_hits")
    b = jaxshape.enable_compilation_cache(sys.argv[1], min_compile_time_secs=0)
    jax.jit(lambda x: jax.numpy.cos(x) * 5.0)(1.0).block_until_ready()
    print(json.dumps({"before": before, "a": str(a), "b": str(b), "hits_a": hits_a,
                      "hits": events.count("/jax/compilation_cache/cache_hits"),
                      "dir": jax.config.jax_compilation_cache_dir}))
""")


def test_enable_compilation_cache_writes_then_loads(tmp_path):
    import os

    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXSHAPE_CACHE=str(tmp_path / "a"))

    def run():
        r = subprocess.run([sys.executable, "-c", _CACHE_SCRIPT, str(tmp_path / "b")],
                           env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr[-2000:]
        return json.loads(r.stdout.strip().splitlines()[-1])

    first = run()
    assert first["before"] is None  # the library never turns the cache on by itself
    assert first["a"] == str((tmp_path / "a").resolve()) and first["dir"] == first["b"]
    assert first["hits"] == 0
    assert any((tmp_path / "a").iterdir()) and any((tmp_path / "b").iterdir())
    second = run()  # a fresh process loads both executables instead of compiling them
    assert second["hits_a"] == 1 and second["hits"] == 2
    with pytest.raises(ValueError, match="min_compile_time_secs"):
        import jaxshape

        jaxshape.enable_compilation_cache(tmp_path / "c", min_compile_time_secs=-1)


@pytest.mark.parametrize("argv, cache, folder", [
    (["reproduce"], True, None),
    (["--no-cache", "reproduce"], False, None),  # a subcommand's default must not undo it
    (["reproduce", "--no-cache"], False, None),
    (["--cache-dir", "/tmp/a", "bench"], True, "/tmp/a"),
    (["design", "--cache-dir", "/tmp/b", "crane", "--steps", "2"], True, "/tmp/b"),
])
def test_cache_options_before_or_after_the_subcommand(argv, cache, folder):
    args = cli._parser().parse_args(argv)
    assert args.cache is cache and args.cache_dir == folder
    if args.command == "design":
        assert args.options == ["--steps", "2"]
