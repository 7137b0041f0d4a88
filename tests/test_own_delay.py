"""examples/own_system/delayed_plant.py run small: a mass-spring-damper under delayed
position feedback, each number against its independent reference."""

import importlib.util
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape import numerics

PATH = pathlib.Path(__file__).resolve().parents[1] / "examples" / "own_system" / "delayed_plant.py"


def _load():
    spec = importlib.util.spec_from_file_location("own_system_delayed_plant", PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_delayed_plant_example():
    ex = _load()
    out = ex.run(n_gain=9, n_delay=12, steps=100)
    got, ref = out["root g=0 [1/s]"]
    assert abs(got - ref) < 1e-12                     # damped oscillator, closed form
    agree, total = out["chart stable points agreeing with argument principle"]
    assert agree == total == 4
    best, (coarse, fine) = out["best decay rate [1/s] vs coarse chart, fine grid around it"]
    assert best >= coarse and best > fine - 2e-3       # no grid point beats the optimum
    (left, right), _ = out["roots right of Re s* -/+ 1e-3 at the best (2 pairs tie at an optimum)"]
    assert right == 0 and left >= 2                  # argument principle: s* is rightmost
    sim, root = out["decay rate: simulation vs -Re s [1/s]"]
    assert abs(sim - root) < 1e-3 * abs(root) and root > 0


def test_delayed_plant_root_vs_mpmath():
    mpmath = pytest.importorskip("mpmath")
    sys = _load().SpringMass().system(jnp.array([0.5, 2.0]))
    s = complex(numerics.delay_rightmost_root(sys))
    A, B, tau = np.asarray(sys.A), np.asarray(sys.B[0]), float(sys.delays[0])
    mpmath.mp.dps = 30

    def det(z):  # (s - A11)(s - A22 - B22 e) - (A12 + B12 e)(A21 + B21 e), e = e^{-s tau}
        e = mpmath.exp(-z * tau)
        return ((z - A[0, 0] - B[0, 0] * e) * (z - A[1, 1] - B[1, 1] * e)
                - (A[0, 1] + B[0, 1] * e) * (A[1, 0] + B[1, 0] * e))

    ref = complex(mpmath.findroot(det, mpmath.mpc(s.real + 1e-3, s.imag + 1e-3)))
    assert abs(s - ref) < 1e-12 * abs(ref), (s, ref)
