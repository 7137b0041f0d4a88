"""Benchmark: ROM pull-in + a 200-voltage eigen sweep, jaxshape vs numpy/scipy.

The same reduced-order model (n = 9 odd torsion, m = 3 symmetric bending modes, Table 6.1)
in both: the numpy/scipy baseline takes the same basis data (mid-span values, Lambda,
Upsilon, Gram) and implements the printed, corrected (6.11)-(6.14) and (7.4):
`scipy.optimize.fsolve` on the extended fold system for the pull-in, then a
continuation over the voltages with `fsolve` (analytic Jacobian) for each equilibrium and
`scipy.linalg.eigh(K, M)` for the frequencies. jaxshape: `rom_pull_in` and
`natural_frequencies` on the voltage array (one jitted call: the equilibria from the
exact static condensation, then the eigenvalues of diag(d) - c S(V) c^T for all voltages
at once by `jaxshape.numerics.rank2_eigvalsh`, the electrostatic stiffness being a
rank-two update in whitened modal coordinates). Timings after compilation and 0.3 s of
warm-up calls on each side (minimum of many repeats for the sub-millisecond jaxshape
calls, of a few for the baseline); compile time reported separately.

    python benchmarks/rom.py [--quick]
"""

import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg as sla  # noqa: E402
from scipy.optimize import fsolve  # noqa: E402

from jaxshape.mirror import MirrorParams, galerkin_model, natural_frequencies, rom_pull_in  # noqa: E402


def _F(th, u, a, b):
    s_b, s_a = 1 - u - b * th, 1 - u - a * th
    Fp = (b / s_b - a / s_a + np.log(s_b / s_a) / th) / th
    Fq = (1 / s_b - 1 / s_a) / th
    return Fp, Fq


class NumpyROM:
    """(6.11)-(6.13) and (7.4) in numpy: residual R = K x - f(x) B^T, Jacobian analytic in
    x up to the 2x2 Hessian of the capacitance (central differences of F_p, F_q)."""

    def __init__(self, model):
        pr = model.params
        self.n = model.n_torsion
        self.psi = np.asarray(model.torsion.mid)
        self.phi = np.asarray(model.bending.mid)
        self.K = np.diag(np.concatenate([2 * np.asarray(model.torsion.Lambda),
                                         2 * float(pr.gamma_2) * np.asarray(model.bending.Upsilon)]))
        self.M = np.asarray(model.mass)
        self.a, self.b = float(pr.alpha), float(pr.beta)
        self.g5, self.g6v = float(pr.gamma_5), float(pr.gamma_6)
        N = self.K.shape[0]
        self.B = np.zeros((2, N))
        self.B[0, : self.n] = self.psi
        self.B[1, self.n:] = self.phi

    def residual(self, x, g6):
        th, u = self.B @ x
        Fp, Fq = _F(th, u, self.a, self.b)
        return self.K @ x - self.B.T @ np.array([g6 * Fp, self.g5 + g6 * Fq])

    def hess_c(self, th, u, h=1e-6):
        H = np.empty((2, 2))
        for j, (dt, du) in enumerate(((h, 0), (0, h))):
            fp1, fq1 = _F(th + dt, u + du, self.a, self.b)
            fp0, fq0 = _F(th - dt, u - du, self.a, self.b)
            H[:, j] = [(fp1 - fp0) / (2 * h), (fq1 - fq0) / (2 * h)]
        return 0.5 * (H + H.T)

    def jacobian(self, x, g6):
        th, u = self.B @ x
        return self.K - g6 * self.B.T @ self.hess_c(th, u) @ self.B

    def pull_in(self, x0, g0):
        N = x0.size

        def ext(z):
            x, v, g = z[:N], z[N:2 * N], z[2 * N]
            return np.concatenate([self.residual(x, g), self.jacobian(x, g) @ v,
                                   [v @ self.ell - 1]])

        J0 = self.jacobian(x0, g0)
        self.ell = np.linalg.svd(J0)[2][-1]
        z = fsolve(ext, np.concatenate([x0, self.ell, [g0]]), xtol=1e-12)
        return z[:N], z[2 * N]

    def sweep(self, volts):
        x = np.zeros(self.K.shape[0])
        x[0] = 1e-3  # off the removable singularity of the printed forms
        out = []
        for v in volts:
            g6 = self.g6v * v * v
            x = fsolve(lambda y: self.residual(y, g6), x,
                       fprime=lambda y: self.jacobian(y, g6), xtol=1e-12)
            w2 = sla.eigh(self.jacobian(x, g6), self.M, eigvals_only=True)
            out.append(np.sqrt(np.maximum(w2, 0)))
        return np.array(out)


def _warm(fn, seconds=0.3):
    """Call ``fn`` for ``seconds`` before timing it. The first ~200 calls of the jitted
    pair after compilation run ~20 % slower (0.71-0.73 ms against 0.58-0.60 ms from the
    300th call on, measured): without a warm-up the minimum of the next 100 calls
    still sits in that regime. Both sides get the same warm-up time."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()


def _best(fn, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def main(quick: bool = False) -> dict:
    p = MirrorParams.table_6_1()
    nv = 200
    repeats = 2 if quick else 5
    # sweep below the pull-in of the n = 9 ROM (17.838 V); from 1 V because the printed
    # F_p, F_q of the baseline are 0/0 at theta = 0 (jaxshape's capacitance is smooth there)
    volts = np.linspace(1.0, 17.5, nv)

    model = galerkin_model(p, 9, 3)  # built once, as the baseline's NumpyROM(model)

    def jx():
        pi = rom_pull_in(model)
        om = natural_frequencies(model, volts).omega
        return float(pi.voltage), np.asarray(jax.block_until_ready(om))

    t0 = time.perf_counter()
    jx()
    compile_s = time.perf_counter() - t0
    # sub-millisecond calls on a shared machine: the minimum of many repeats (the
    # 40-60 ms baseline needs few)
    fast = 20 if quick else 100
    _warm(jx, 0.05 if quick else 0.3)
    t_jax, (vp_jax, om_jax) = _best(jx, fast)

    base = NumpyROM(model)
    pi_guess = rom_pull_in(model)  # same starting region for the baseline fold solve
    th0, u0 = 0.9 * float(pi_guess.theta), 0.9 * float(pi_guess.u)
    # initial guess for the baseline: the linear-ish equilibrium at 0.95 V_p, from (6.11)
    g_guess = float(p.gamma_6) * (0.99 * vp_jax) ** 2
    x_guess = np.asarray(model.expand(th0, u0, g_guess))

    def bl():
        x, g6 = base.pull_in(x_guess, g_guess)
        return float(np.sqrt(g6 / base.g6v)), base.sweep(volts)

    _warm(bl, 0.05 if quick else 0.3)
    t_base, (vp_base, om_base) = _best(bl, max(1, repeats - 2))
    err_vp = abs(vp_base / vp_jax - 1)
    err_om = float(np.nanmax(np.abs(om_base[:, :3] / om_jax[:, :3] - 1)))
    speed = t_base / t_jax
    print(f"jaxshape: {t_jax * 1e3:.2f} ms (pull-in + {nv}-voltage eigen sweep), "
          f"compile {compile_s:.1f} s")
    print(f"numpy/scipy: {t_base * 1e3:.2f} ms; speedup {speed:.1f}x (target >= 50x)")
    print(f"agreement: V_p {err_vp:.1e}, omega_1..3 {err_om:.1e} (relative)")
    part_pi = lambda: float(rom_pull_in(model).voltage)  # noqa: E731
    part_sw = lambda: np.asarray(natural_frequencies(model, volts).omega)  # noqa: E731
    _warm(part_pi, 0.05 if quick else 0.2)
    t_pi, _ = _best(part_pi, fast)
    _warm(part_sw, 0.05 if quick else 0.2)
    t_sw, _ = _best(part_sw, fast)
    load = os.getloadavg()[0]
    print(f"jaxshape parts: rom_pull_in {t_pi * 1e3:.2f} ms, {nv}-voltage sweep "
          f"{t_sw * 1e3:.2f} ms; load average (1 min) {load:.2f}")
    return {"benchmark": "rom", "jaxshape_s": t_jax, "baseline_s": t_base, "speedup": speed,
            "compile_s": compile_s, "target": 50.0, "pull_in_s": t_pi, "sweep_s": t_sw,
            "load_avg": load}


if __name__ == "__main__":
    res = main(quick="--quick" in sys.argv)
    print(json.dumps(res))
