"""numerics.frequency_response: harmonic balance and shooting on user oscillators."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape import numerics


class Duffing(numerics.AbstractForcedOscillator):
    w0: float = 1.0
    zeta: float = 0.02
    k3: float = 0.4
    F: float = 0.05

    def vector_field(self, t, y, W):
        x, v = y
        return jnp.stack([v, -2 * self.zeta * self.w0 * v - self.w0**2 * x
                          - self.k3 * x**3 + self.F * jnp.cos(W * t)])

    def rest_state(self):
        return jnp.zeros(2)


def closed_form_folds(w0, zeta, k3, F):
    """HB folds of Duffing: A^2 [(w0^2 - W^2 + 3/4 k3 A^2)^2 + (2 zeta w0 W)^2] = F^2 with
    dW/dA = 0 -> 3 z2 k3 u^5 + 4 z2 w0^2 u^4 - F^2 u^3 + 8 z2 F^2/(3 k3) u^2
    + 4 F^4/(9 k3^2) = 0 (u = A^2, z2 = zeta^2 w0^2), W^2 = w0^2 + 3/4 k3 u + 2F^2/(3k3u^2)."""
    z2 = zeta**2 * w0**2
    u = np.roots([3 * z2 * k3, 4 * z2 * w0**2, -F**2, 8 * z2 * F**2 / (3 * k3), 0.0,
                  4 * F**4 / (9 * k3**2)])
    u = np.sort(u.real[(abs(u.imag) < 1e-12) & (u.real > 0)])
    for _ in range(3):   # polish the roots in float64 (Newton on the quintic)
        p = np.polynomial.Polynomial([4 * F**4 / (9 * k3**2), 0.0, 8 * z2 * F**2 / (3 * k3),
                                      -F**2, 4 * z2 * w0**2, 3 * z2 * k3])
        u = u - p(u) / p.deriv()(u)
    return np.sqrt(w0**2 + 0.75 * k3 * u + 2 * F**2 / (3 * k3 * u**2)), np.sqrt(u)


@pytest.fixture(scope="module")
def hb_curve():
    return numerics.frequency_response(Duffing(), (0.6, 1.6))


def test_hb_folds_closed_form(hb_curve):
    w, a = closed_form_folds(1.0, 0.02, 0.4, 0.05)
    i = np.argsort(hb_curve.fold_frequency)
    np.testing.assert_allclose(hb_curve.fold_frequency[i], w, rtol=1e-10)
    np.testing.assert_allclose(hb_curve.fold_amplitude[i], a, rtol=1e-10)
    # the branch between the folds is unstable, outside it stable
    ws, st = hb_curve.frequency, hb_curve.stable
    assert np.all(st[(ws < w[0] - 1e-3)]) and not np.all(st)
    # jumps: the up sweep falls from the upper fold onto the low-amplitude branch
    up = hb_curve.fold_sweep == 1
    assert hb_curve.fold_frequency[up][0] == pytest.approx(w[1], rel=1e-10)
    assert hb_curve.jump_amplitude[up][0] < 0.3 * hb_curve.fold_amplitude[up][0]
    # the HB amplitude relation holds at every point of the curve
    A, W = hb_curve.amplitude, hb_curve.frequency
    lhs = A**2 * ((1 - W**2 + 0.3 * A**2) ** 2 + (0.04 * W) ** 2)
    np.testing.assert_allclose(lhs, 0.05**2, rtol=1e-9)


def test_hb_linear_exact():
    lin = Duffing(k3=0.0)
    r = numerics.frequency_response(lin, (0.5, 1.5))
    W = r.frequency
    exact = 0.05 / np.sqrt((1 - W**2) ** 2 + (0.04 * W) ** 2)
    np.testing.assert_allclose(r.amplitude, exact, rtol=1e-10)
    assert np.all(r.stable) and r.fold_frequency.size == 0


def test_hb_fold_gradient(hb_curve):
    """d(fold frequency)/dF by implicit differentiation of fold_point on the public HB
    residual, against central differences of the closed form."""
    hb = numerics.HarmonicBalance()
    j = int(np.argmax(hb_curve.fold_frequency))
    c, w = hb_curve.state[0] * 0, hb_curve.fold_frequency[j]
    k = int(np.argmin(np.abs(hb_curve.frequency - w) + 10 * ~(hb_curve.amplitude > 0.8)))
    c = jnp.asarray(hb_curve.state[k])

    def fold_w(F):
        return numerics.fold_point(hb.residual, c, jnp.asarray(w), Duffing(F=F)).parameter

    g = jax.grad(fold_w)(0.05)
    h = 1e-6
    fd = (closed_form_folds(1.0, 0.02, 0.4, 0.05 + h)[0][1]
          - closed_form_folds(1.0, 0.02, 0.4, 0.05 - h)[0][1]) / (2 * h)
    assert float(g) == pytest.approx(fd, rel=1e-6)
    assert float(fold_w(0.05)) == pytest.approx(w, rel=1e-12)


def _hb_fold_guess(hb_curve):
    j = int(np.argmax(hb_curve.fold_frequency))
    k = int(np.argmin(np.abs(hb_curve.frequency - hb_curve.fold_frequency[j])
                      + 10 * ~(hb_curve.amplitude > 0.8)))
    c = hb_curve.state[k]
    return jnp.asarray(c[:2] + c[2:4]), jnp.asarray(hb_curve.fold_frequency[j])


def test_shooting_fold_is_a_floquet_fold(hb_curve):
    """fold_point on the public shooting residual, from the HB fold: one Floquet
    multiplier is +1 there (independent: numerics.floquet_multipliers), and the curve's
    located shooting fold is the same point."""
    y0, w0 = _hb_fold_guess(hb_curve)
    fp = numerics.fold_point(numerics.Shooting(num_steps=64).residual, y0, w0, Duffing())
    assert fp.result == numerics.RESULTS.successful
    w = float(fp.parameter)
    mu = numerics.floquet_multipliers(lambda t, y, a: Duffing().vector_field(t, y, a),
                                      fp.x, 2 * np.pi / w, w, num_steps=64)
    assert np.min(np.abs(np.asarray(mu) - 1.0)) < 1e-8
    assert abs(w / float(w0) - 1) < 5e-3                      # first-order HB error


@pytest.mark.slow
def test_shooting_fold_convergence(hb_curve):
    """Shooting folds converge at the order of Tsit5 in the steps per period."""
    y0, w0 = _hb_fold_guess(hb_curve)
    ws = []
    for n in (16, 32, 64):
        fp = numerics.fold_point(numerics.Shooting(num_steps=n).residual, y0, w0, Duffing())
        assert fp.result == numerics.RESULTS.successful
        ws.append(float(fp.parameter))
    d1, d2 = abs(ws[0] - ws[1]), abs(ws[1] - ws[2])
    assert d1 / d2 > 16, ws                           # 5th-order method: ~32


def test_plain_function_wrapper(hb_curve):
    def f(t, y, W, p):
        return jnp.stack([y[1], -p[0] * y[1] - y[0] - p[1] * y[0] ** 3 + p[2] * jnp.cos(W * t)])

    osc = numerics.ForcedOscillator(f, jnp.zeros(2), jnp.array([0.04, 0.4, 0.05]))
    r = numerics.frequency_response(osc, (0.6, 1.6))
    np.testing.assert_allclose(np.sort(r.fold_frequency), np.sort(hb_curve.fold_frequency),
                               rtol=1e-10)


def test_bad_input():
    class Wrong(Duffing):
        def vector_field(self, t, y, W):
            return jnp.zeros(3)

    with pytest.raises(ValueError, match=r"vector_field returned shape \(3,\); expected \(2,\)"):
        numerics.frequency_response(Wrong(), (0.6, 1.6))

    class NoRest(numerics.AbstractForcedOscillator):
        def vector_field(self, t, y, W):
            return y

    with pytest.raises(TypeError, match="rest_state"):
        NoRest()
    with pytest.raises(ValueError, match="F = nan"):
        Duffing(F=float("nan"))
    with pytest.raises(ValueError, match="omega_span"):
        numerics.frequency_response(Duffing(), (0.6, -1.0))
    with pytest.raises(TypeError, match="method"):
        numerics.frequency_response(Duffing(), (0.6, 1.6), method="shooting")
    with pytest.raises(ValueError, match="num_steps"):
        numerics.Shooting(num_steps=2)
