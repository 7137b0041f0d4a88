"""One progress convention for every long-running public function (issue 19):
``progress`` is False/None (silent), True (a tqdm bar) or ``progress(done, total, message)``;
anything else is a TypeError. Each function's own test runs it small with a callable and
with True; this file checks that none is missing and that the shared helper behaves."""

import inspect

import pytest

from jaxshape import crane, mirror, numerics
from jaxshape._progress import Progress, check_progress

LONG_RUNNING = [
    numerics.optimize, numerics.sweep, numerics.delay_stability_chart,
    numerics.maximize_decay_rate,
    crane.optimize_shaper, crane.optimize_robust, crane.stability_chart,
    crane.pocket_optima, crane.trace_pocket_boundary, crane.tune_feedback,
    crane.simulate_feedback,
    mirror.pull_in_map, mirror.shape_voltage, mirror.optimize_command, mirror.robustness,
    mirror.optimize_design, mirror.frequency_response, mirror.force_response,
    mirror.steady_state_amplitudes, mirror.quasi_static_sweep,
]


@pytest.mark.parametrize("fn", LONG_RUNNING, ids=lambda f: f.__name__)
def test_long_running_functions_take_progress(fn):
    assert "progress" in inspect.signature(fn).parameters


def test_progress_helper_convention(capsys):
    calls = []
    with Progress(lambda d, t, m: calls.append((d, t, m)), total=3, desc="x") as bar:
        assert bar.active
        bar.update(1, value="1.0")
        bar.update(2, "done")
    assert calls == [(1, 3, "value 1.0"), (3, 3, "done")]
    with Progress(True, total=2, desc="bar") as bar:  # a tqdm bar, closed on exit
        bar.update(2)
    with Progress(None, total=2) as bar:
        assert not bar.active
        bar.update(2)
    for bad in (3, "yes", [1]):
        with pytest.raises(TypeError, match="progress"):
            check_progress(bad, "f")
