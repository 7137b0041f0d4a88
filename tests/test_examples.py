"""The tutorials in examples/ run at small size and tell the story they claim.

Each example is imported and its ``main(quick=True)`` called (one process: what the user
runs with ``python examples/<name>.py --quick``). The assertions are the physics each
tutorial relies on, checked against an independent expectation, so that a change in a
library default that breaks a tutorial's story fails here.
"""

import importlib.util
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


@pytest.fixture(autouse=True)
def clean_figures(monkeypatch):
    """Every figure an example saves has no overlapping or clipped labels, titles or
    legends (`jaxshape.report.figure_layout_problems`, checked as it is saved)."""
    import matplotlib.figure

    from jaxshape.report import figure_layout_problems

    found = {}
    savefig = matplotlib.figure.Figure.savefig

    def checked(fig, fname, *args, **kwargs):
        found[str(fname)] = figure_layout_problems(fig)
        return savefig(fig, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", checked)
    yield found
    bad = {k: v for k, v in found.items() if v}
    assert not bad, bad


def _load(name):
    spec = importlib.util.spec_from_file_location(f"jaxshape_example_{name}",
                                                  EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_examples_use_only_public_names():
    import ast

    for path in sorted(EXAMPLES.rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and "jaxshape" in node.module:
                assert node.module in ("jaxshape", "jaxshape.crane", "jaxshape.mirror",
                                       "jaxshape.numerics", "jaxshape.report"), (path, node.module)
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("jaxshape"):
                        assert a.name in ("jaxshape", "jaxshape.crane", "jaxshape.mirror",
                                          "jaxshape.numerics", "jaxshape.report"), (path, a.name)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                    and node.value.id in ("crane", "mirror", "numerics"):
                assert not node.attr.startswith("_"), (path, node.attr)


def test_every_example_has_a_docs_page_with_its_source():
    pages = {p.stem: p.read_text() for p in (ROOT / "docs").rglob("*.md")}
    for path in sorted(EXAMPLES.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        assert any(f'--8<-- "{rel}"' in md for md in pages.values()), rel


def test_crane_transfer(tmp_path):
    r = _load("crane_transfer").main(quick=True, out_dir=tmp_path)
    assert (tmp_path / "crane_transfer.png").stat().st_size > 10_000
    for name, v in r.items():
        assert math.isfinite(v["residual_mm"]) and v["move_time_s"] > 0, name
    # the shapers lengthen the move (ZVD twice the ZV's half period) and cut the sway
    assert r["ZV"]["move_time_s"] < r["ZVD"]["move_time_s"]
    assert r["double-step"]["residual_mm"] < 0.5 * r["unshaped"]["residual_mm"]
    assert r["ZVD"]["residual_mm"] < r["unshaped"]["residual_mm"]


def test_delayed_feedback(tmp_path):
    r = _load("delayed_feedback").main(quick=True, out_dir=tmp_path)
    assert (tmp_path / "delayed_feedback.png").stat().st_size > 10_000
    assert r["sigma"] < -0.1 and 0.05 < r["stable_fraction"] < 0.9
    # once the feedback is on, the nonlinear closed loop decays at (about) the linear
    # root's rate (a 3 degree sway is nearly linear; the amplitudes are peaks of a
    # two-root response, so 25 %), and the trolley comes back to where it started
    assert r["measured_rate"] == pytest.approx(r["predicted_rate"], rel=0.25)
    assert abs(r["final_trolley"]) < 0.02


def test_own_mirror_statics_and_frequencies(tmp_path):
    r = _load("own_mirror").main(quick=True, shaping=False, out_dir=tmp_path)
    assert (tmp_path / "own_mirror.png").stat().st_size > 10_000
    # longer beams and a wider gap than Table 6.1 (V_p = 17.7 V): softer spring (lower V_p
    # per unit gap^1.5 scaling is not exact, so only bounds) and electrostatic softening
    assert 5.0 < r["pull_in_voltage"] < 40.0
    assert r["f_near_pull_in_khz"] < 0.8 * r["f0_khz"]


@pytest.mark.slow
def test_own_mirror_shaped_command(tmp_path):
    r = _load("own_mirror").main(quick=True, out_dir=tmp_path)
    assert r["V1"] < r["V2"] < r["pull_in_voltage"]
    assert r["shaped_residual"] < 0.25 * r["step_residual"]


def test_own_crane_model(tmp_path):
    r = _load("own_crane_model").main(quick=True, out_dir=tmp_path)
    assert (tmp_path / "own_crane_model.png").stat().st_size > 10_000
    # the user's model with zero drag IS the simple pendulum (same equation)
    assert r["agree"] < 1e-8
    # without drag the sway after the stop keeps its amplitude; drag damps it; the gradient
    # through simulate matches a central difference
    assert abs(r["decay_free"] - 1.0) < 0.05 and r["decay_drag"] < 0.9 * r["decay_free"]
    assert r["grad"] < 0 and r["grad"] == pytest.approx(r["fd"], rel=1e-3)
