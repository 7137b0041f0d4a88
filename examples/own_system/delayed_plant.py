"""Your own system: a mass-spring-damper m x'' + c x' + k x = u under delayed position
feedback u = -g x(t - tau). Stability chart over (g, tau), rightmost root, the (g, tau)
of fastest decay, and a time response; each against an independent reference.
Run: python examples/own_system/delayed_plant.py
"""

from itertools import pairwise

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np

from jaxshape import numerics


class SpringMass(numerics.AbstractDelayModel):  # SI units
    m: float = 1.0; c: float = 0.2; k: float = 4.0  # kg, N s/m, N/m

    def system(self, p):  # design p = (gain g [N/m], delay tau [s])
        A = jnp.array([[0.0, 1.0], [-self.k / self.m, -self.c / self.m]])
        B = jnp.array([[0.0, 0.0], [-p[0] / self.m, 0.0]])
        return numerics.LinearDelaySystem(A, B, p[1])


def roots_right_of(sys, sigma, n=40_000):
    """Argument principle (numpy): zeros of det(s I - A - B e^{-s tau}) with Re s > sigma,
    on a box that holds them all (|s| <= |A| + |B| e^{-sigma tau} there)."""
    A, B, tau = np.asarray(sys.A), np.asarray(sys.B[0]), float(sys.delays[0])
    R = 1 + np.linalg.norm(A, 2) + np.linalg.norm(B, 2) * np.exp(-sigma * tau)
    c = [sigma - 1j * R, R - 1j * R, R + 1j * R, sigma + 1j * R, sigma - 1j * R]
    s = np.concatenate([a + (b - a) * np.linspace(0, 1, n) for a, b in pairwise(c)])
    d = np.linalg.det(s[:, None, None] * np.eye(2) - A - np.exp(-s * tau)[:, None, None] * B)
    phase = np.unwrap(np.angle(d))
    return round((phase[-1] - phase[0]) / (2 * np.pi))


def decay_rate(sol, t_from):
    """Slope of log(peak x) over the peaks after t_from [1/s] (parabola through 3 samples)."""
    t, x = np.asarray(sol.ts), np.asarray(sol.ys[:, 0])
    k = np.array([i for i in range(1, len(t) - 1)
                  if t[i] > t_from and x[i - 1] < x[i] >= x[i + 1]])
    a, b, c = x[k - 1], x[k], x[k + 1]
    tp = t[k] + (a - c) / (2 * (a - 2 * b + c)) * (t[1] - t[0])
    xp = b - (c - a) ** 2 / (8 * (a - 2 * b + c))
    return float(np.polyfit(tp, np.log(xp), 1)[0])


def run(model=None, n_gain=25, n_delay=32, steps=150):
    model = SpringMass() if model is None else model
    s0 = complex(numerics.delay_rightmost_root(model.system(jnp.array([0.0, 1.0]))))
    z = model.c / (2 * model.m)  # no feedback: the damped oscillator's closed form
    out = {"root g=0 [1/s]": (s0, complex(-z, np.sqrt(model.k / model.m - z**2)))}
    chart = numerics.delay_stability_chart(model, np.linspace(0.0, 6.0, n_gain),
                                           np.linspace(0.05, 4.0, n_delay))
    i, j = np.unravel_index(np.argmin(chart.real_part), chart.real_part.shape)
    picks = [(a, b) for a in range(0, n_gain, 6) for b in range(0, n_delay, 8)]
    agree = sum(int(bool(chart.stable[a, b]) == (roots_right_of(
        model.system(jnp.array([chart.p1[a], chart.p2[b]])), 0.0) == 0)) for a, b in picks)
    out["chart stable points agreeing with argument principle"] = (agree, len(picks))
    best = numerics.maximize_decay_rate(model, jnp.array([chart.p1[i], chart.p2[j]]),
                                        [0.0, 0.05], [6.0, 4.0], steps=steps)
    g, tau = map(float, best.params)
    fine = numerics.delay_stability_chart(model, g + np.linspace(-0.1, 0.1, 10),
                                          tau + np.linspace(-0.1, 0.1, 10))
    out["best decay rate [1/s] vs coarse chart, fine grid around it"] = (
        -float(best.value), (-float(chart.real_part[i, j]), -float(jnp.min(fine.real_part))))
    out["best (gain [N/m], delay [s]) vs coarse chart"] = (
        (g, tau), (float(chart.p1[i]), float(chart.p2[j])))
    s = complex(numerics.delay_rightmost_root(model.system(best.params)))
    out["roots right of Re s* -/+ 1e-3 at the best (2 pairs tie at an optimum)"] = (
        (roots_right_of(model.system(best.params), s.real - 1e-3),
         roots_right_of(model.system(best.params), s.real + 1e-3)), (">= 2", 0))
    p = jnp.array([0.5, 2.0])  # a design whose rightmost pair is well separated
    s1 = complex(numerics.delay_rightmost_root(model.system(p)))
    sol = model.system(p).simulate(40.0, jnp.array([1.0, 0.0]), steps_per_delay=32)
    out["decay rate: simulation vs -Re s [1/s]"] = (-decay_rate(sol, 10.0), -s1.real)
    return out


if __name__ == "__main__":
    for name, (got, ref) in run().items():
        print(f"{name}: {got}  reference {ref}")
