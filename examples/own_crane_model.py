"""Your own crane model: subclass `AbstractCraneModel` and use every crane tool with it.

The story: your payload is light and bulky, and air drag on it matters. You write the
pendulum with quadratic drag as a model of your own, an `equinox.Module` implementing the
methods of `jaxshape.crane.AbstractCraneModel`, and then `simulate` it, compare it with the
built-in `SimplePendulum` under a shaped transfer, and differentiate the residual sway
with respect to your drag coefficient: `simulate`, the shapers and `jax.grad` only talk
to the model through the interface.

Run ``python examples/own_crane_model.py`` (``--quick``: fewer output samples). It writes
``own_crane_model.png``. Only public names of ``jaxshape.crane`` are used.
"""

import argparse
import os
from pathlib import Path
from typing import ClassVar

import jax

jax.config.update("jax_enable_x64", True)  # jaxshape's solvers need float64

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxshape.crane as crane  # noqa: E402


# --8<-- [start:model]
class DragPendulum(crane.AbstractCraneModel):
    """A point-mass pendulum of length L (the cable) on the trolley, with quadratic air
    drag on the payload: the drag deceleration is ``drag`` v |v| along the path, v = L
    thetadot [m/s], ``drag`` [1/m] = rho C_d A / (2 m).

        thetaddot = -(2 Ldot / L) thetadot - (fddot / L) cos theta - (g / L) sin theta
                    - drag L thetadot |thetadot|

    State y = (theta, thetadot); theta is the sway angle (positive ahead of the trolley).
    """

    state_size: ClassVar[int] = 2
    # An array, not a Python float: `simulate` is `equinox.filter_jit`-compiled, which
    # treats Python numbers as static (one compilation per value) and arrays as traced
    # (one compilation for all values, and differentiable).
    drag: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, dtype=float), default=0.0)

    def rhs(self, y, trolley_acc, L, Ldot, Lddot, params):
        th, thd = y[0], y[1]
        thdd = (-2.0 * Ldot / L * thd - trolley_acc / L * jnp.cos(th)
                - params.gravity / L * jnp.sin(th) - self.drag * L * thd * jnp.abs(thd))
        return jnp.stack([thd, thdd])

    def sway(self, y, L, params):
        return y[0]

    def sway_rate(self, y, L, Ldot, params):
        return y[1]

    def payload_position(self, y, L, params):
        return jnp.stack([L * jnp.sin(y[0]), L * jnp.cos(y[0])])

    def constraint_residual(self, y, L, params):
        return jnp.zeros((2,), dtype=jnp.result_type(y))  # no closure constraint

    def energy(self, y, L, params):
        m = params.payload_mass
        return 0.5 * m * (L * y[1]) ** 2 - m * params.gravity * L * jnp.cos(y[0])

    def initial_state(self, params, L, Ldot=0.0, sway=0.0, sway_rate=0.0):
        params.check_cable_length(L)
        return jnp.stack([jnp.asarray(sway, dtype=float), jnp.asarray(sway_rate, dtype=float)])
# --8<-- [end:model]


def main(quick: bool = False, out_dir: Path | str = ".") -> dict:
    params = crane.CraneParams.full_scale()
    L = 20.0  # cable length [m], fixed
    hoist = crane.HoistPlan.constant(params, L)
    limits = crane.TrolleyLimits.of(params)
    omega = float(jnp.sqrt(params.gravity / L))  # the simple pendulum's frequency [rad/s]
    # The ZV shaper is designed 10 % off the true frequency, so that sway remains after the
    # stop for the drag to damp.
    cmd = crane.Convolved(crane.ZV(), omega=1.1 * omega).command(params, 30.0, hoist, limits)
    t_stop = float(cmd.end_time)
    t_end = t_stop + 30.0
    ts = jnp.linspace(0.0, t_end, 300 if quick else 1500)
    after = ts >= t_stop

    def run(model):
        return crane.simulate(model, params, cmd.trolley, L, (0.0, t_end), saveat=ts)

    ref = run(crane.SimplePendulum())  # the built-in model, for comparison
    free = run(DragPendulum(drag=0.0))  # your model without drag: must agree with it
    damped = run(DragPendulum(drag=0.5))
    agree = float(jnp.max(jnp.abs(ref.sway - free.sway)))
    print(f"DragPendulum(drag=0) vs SimplePendulum: max sway difference {agree:.2e} rad")

    def decay(sol):
        """Sway amplitude in the last 10 s over that in the first 10 s after the stop."""
        first = jnp.max(jnp.where(after & (ts < t_stop + 10.0), jnp.abs(sol.sway), 0.0))
        last = jnp.max(jnp.where(ts > t_end - 10.0, jnp.abs(sol.sway), 0.0))
        return float(last / first)

    print(f"sway amplitude, last 10 s / first 10 s after the stop: no drag {decay(free):.3f}, "
          f"drag 0.5 1/m {decay(damped):.3f}")

    # d(rms residual sway)/d(drag) through simulate and your model, against a central
    # difference.
    def residual(drag_coefficient):
        sol = run(DragPendulum(drag=drag_coefficient))
        return jnp.sqrt(jnp.sum(jnp.where(after, sol.sway, 0.0) ** 2) / jnp.sum(after))

    r0, dr = jax.value_and_grad(residual)(0.1)
    h = 1e-4
    fd = (residual(0.1 + h) - residual(0.1 - h)) / (2 * h)
    print(f"rms residual sway {float(r0):.4e} rad at drag 0.1 1/m; d/d(drag) = "
          f"{float(dr):.4e} rad m (central difference {float(fd):.4e})")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
    ax.plot(ts, np.degrees(np.asarray(ref.sway)), label="SimplePendulum (built in)")
    ax.plot(ts, np.degrees(np.asarray(free.sway)), "--", label="DragPendulum, drag = 0")
    ax.plot(ts, np.degrees(np.asarray(damped.sway)), label="DragPendulum, drag = 0.5 1/m")
    ax.axvline(t_stop, ls=":", c="gray", label="trolley stops")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("sway angle [deg]")
    ax.set_title("30 m transfer, ZV shaper 10 % off, L = 20 m")
    ax.legend()
    path = Path(out_dir) / "own_crane_model.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")
    return dict(agree=agree, residual=float(r0), grad=float(dr), fd=float(fd),
                decay_free=decay(free), decay_drag=decay(damped))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    default=bool(os.environ.get("JAXSHAPE_EXAMPLES_QUICK")),
                    help="small size (also JAXSHAPE_EXAMPLES_QUICK=1)")
    ap.add_argument("--out", default=".", help="folder for the figure")
    args = ap.parse_args()
    main(quick=args.quick, out_dir=args.out)
