"""Your own system: forced Duffing x'' + 2 zeta w0 x' + w0^2 x + k3 x^3 = F cos(W t).
Response curve by harmonic balance and by shooting; folds vs the closed-form HB folds
and vs a brute-force diffrax sweep up and down. Run: python examples/own_system/duffing.py
"""

import diffrax
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np

from jaxshape import numerics


class Duffing(numerics.AbstractForcedOscillator):
    w0: float = 1.0; zeta: float = 0.02; k3: float = 0.4; F: float = 0.05

    def vector_field(self, t, y, W):
        x, v = y
        return jnp.stack([v, -2 * self.zeta * self.w0 * v - self.w0**2 * x
                          - self.k3 * x**3 + self.F * jnp.cos(W * t)])

    def rest_state(self):
        return jnp.zeros(2)


def hb_folds(d):
    """Closed form: A^2 [(w0^2 - W^2 + 3/4 k3 A^2)^2 + (2 zeta w0 W)^2] = F^2; dW/dA = 0
    gives a quintic in u = A^2 and W^2 = w0^2 + 3/4 k3 u + 2 F^2 / (3 k3 u^2)."""
    z2, w2 = d.zeta**2 * d.w0**2, d.w0**2
    u = np.roots([3 * z2 * d.k3, 4 * z2 * w2, -d.F**2, 8 * z2 * d.F**2 / (3 * d.k3), 0.0,
                  4 * d.F**4 / (9 * d.k3**2)])
    u = np.sort(u.real[(abs(u.imag) < 1e-12) & (u.real > 0)])
    return np.sqrt(w2 + 0.75 * d.k3 * u + 2 * d.F**2 / (3 * d.k3 * u**2)), np.sqrt(u)


def sweep(d, omegas, periods=150, steps=64):
    """`periods` periods at each frequency of each row of `omegas` in turn (rows in
    parallel, vmap); first-harmonic amplitude over the last period."""
    def one(y, W):
        T = 2 * jnp.pi / W
        ts = T * (periods - 1 + jnp.arange(steps) / steps)
        sol = diffrax.diffeqsolve(diffrax.ODETerm(lambda t, y, a: d.vector_field(t, y, W)),
                                  diffrax.Tsit5(), 0.0, periods * T, T / steps, y,
                                  saveat=diffrax.SaveAt(ts=ts, t1=True),
                                  max_steps=periods * steps + 1)
        amp = 2 * jnp.abs(jnp.mean(sol.ys[:-1, 0] * jnp.exp(-1j * W * ts)))
        return sol.ys[-1], amp
    return np.asarray(jax.vmap(lambda w: jax.lax.scan(one, jnp.zeros(2), w)[1])(omegas))


def jumps(omegas, amps):  # [W_k, W_k+1] around the largest amplitude jump of a sweep
    k = int(np.argmax(np.abs(np.diff(np.log(amps)))))
    return np.sort(omegas[k:k + 2])


def run(d=None, dw=0.005, periods=150):
    d = Duffing() if d is None else d
    hb = numerics.frequency_response(d, (0.6, 1.6), method=numerics.HarmonicBalance())
    sh = numerics.frequency_response(d, (0.6, 1.6), method=numerics.Shooting())
    w_cf, a_cf = hb_folds(d)
    up = np.arange(0.95, 1.25, dw)
    a_up, a_down = sweep(d, np.stack([up, up[::-1]]), periods)  # both sweeps at once
    bracket_up, bracket_down = jumps(up, a_up), jumps(up[::-1], a_down)
    i = np.argsort(sh.fold_frequency)
    return {"hb_fold_W": (np.sort(hb.fold_frequency), w_cf),
            "hb_fold_A": (hb.fold_amplitude[np.argsort(hb.fold_frequency)], a_cf),
            "shooting_fold_W": sh.fold_frequency[i], "shooting_fold_A": sh.fold_amplitude[i],
            "sweep_down_jump": bracket_down, "sweep_up_jump": bracket_up, "hb": hb,
            "shooting": sh}


if __name__ == "__main__":
    import jaxshape

    jaxshape.enable_compilation_cache()
    r = run()
    print(r["hb"], r["shooting"], sep="\n")
    for k in ("hb_fold_W", "hb_fold_A"):
        got, ref = r[k]
        print(f"{k}: {got} closed form {ref}, rel. diff {np.max(np.abs(got / ref - 1)):.1e}")
    lo, hi = r["shooting_fold_W"]
    for name, (a, b), w in (("up", r["sweep_up_jump"], hi), ("down", r["sweep_down_jump"], lo)):
        print(f"sweep {name}: jump between {a:.4f} and {b:.4f} rad/s; shooting fold "
              f"{w:.6f} rad/s {'inside' if a <= w <= b else 'OUTSIDE'}")
