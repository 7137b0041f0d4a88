"""A controls researcher's delayed-position feedback: stability chart, rightmost root,
closed-loop simulation.

The story: the crane's trolley position is fed back with a delay,
f = f_o + khat sin(phi(t - tau)) (Section 3.2, (3.10)). Linearised, the loop is the
neutral delay equation (3.11) with three nondimensional numbers: the loop gain K, the delay
gamma = tau / T (T the sway period) and the damping nu = mu / omega_o. You want to

1. see where in the (K, gamma) plane the loop is stable: the real part sigma of the
   rightmost characteristic root on a grid (`stability_chart`);
2. find the gain and delay of maximum damping in the first pocket (`max_damping`, by
   gradient through the implicit rightmost root) and check the root (`rightmost_root`);
3. close the loop on the nonlinear crane with those values (`DelayedFeedback`,
   `simulate_feedback`) from an initial sway, and compare the decay with the root's rate.

Run ``python examples/delayed_feedback.py`` (``--quick``: a coarser chart and a shorter
simulation) and look at ``delayed_feedback.png``. Only public names of ``jaxshape.crane``
are used.
"""

import argparse
import math
import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # jaxshape's solvers need float64

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxshape.crane as crane  # noqa: E402


def main(quick: bool = False, out_dir: Path | str = ".") -> dict:
    # The plant: the dissertation's full-scale crane (CraneParams.full_scale, SI fields)
    # with a 20 m cable, no damping (nu = 0).
    params = crane.CraneParams.full_scale()
    L = 20.0  # cable length [m]
    coeffs = crane.frequency_coefficients(params, L)
    omega_o = float(coeffs.omega_o)  # linear sway frequency [rad/s]
    T = 2.0 * math.pi / omega_o  # sway period [s]
    c4 = float(coeffs.c4)  # the trolley-acceleration coefficient of (2.15)
    nu = float(params.damping) / (2.0 * omega_o)
    print(f"sway period T = {T:.3f} s, c4 = {c4:.4f}")

    # 1. Stability chart: sigma = Re z of the rightmost root, in units of omega_o.
    n = 40 if quick else 160
    K_grid = jnp.linspace(0.0, 1.2, n)
    gamma_grid = jnp.linspace(0.02, 1.5, n)
    chart = crane.stability_chart(nu, K_grid, gamma_grid)
    sigma = np.asarray(chart.sigma)  # [i_gamma, i_K]
    print(f"chart {n} x {n}: {np.mean(sigma < 0):.0%} of the cells stable")

    # 2. Maximum damping in the pocket around (K, gamma) = (0.4, 0.28), and its root.
    opt = crane.max_damping(nu, 0.4, 0.28, steps=100 if quick else 300)
    K, gamma = float(opt.K), float(opt.gamma)
    z = complex(crane.rightmost_root(K, gamma, nu))
    print(f"most damped: K = {K:.4f}, gamma = {gamma:.4f}; rightmost root z = "
          f"{z.real:.4f} + {z.imag:.4f} i  (decay rate {-z.real * omega_o:.4f} 1/s)")

    # 3. The closed loop on the nonlinear double-pendulum crane model, from a 3 degree sway
    # with the trolley at rest. The chart's K is the LOOP gain; DelayedFeedback's ``gain``
    # is khat / k3, and the crane model multiplies it by c4 (see DelayedFeedback), so pass
    # K / c4. switch_on = 0: the feedback acts from the start (the history before t = 0 is
    # the initial state), ramped in over one sway period (``ramp``) so that the trolley
    # motion starts smoothly and the trolley comes back to its target (here: where it is).
    model = crane.DoublePendulum()
    phi0 = math.radians(3.0)
    y0 = model.initial_state(params, L, sway=phi0)
    ramp = T
    feedback = crane.DelayedFeedback(gain=K / c4, delay=gamma * T, switch_on=0.0, ramp=ramp)
    t_end = (5.0 if quick else 9.0) * T
    sol = crane.simulate_feedback(model, params, 0.0, L, feedback, (0.0, t_end), y0=y0)
    ts, phi = np.asarray(sol.ts), np.asarray(sol.sway)
    x_trolley = np.asarray(sol.trolley_position)
    # measured decay once the feedback is fully on: the sway amplitude over the first period
    # after the ramp against the last period
    first = np.max(np.abs(phi[(ts >= ramp) & (ts <= ramp + T)]))
    last = np.max(np.abs(phi[ts >= t_end - T]))
    rate = math.log(first / last) / (t_end - T - ramp)
    envelope = first * np.exp(z.real * omega_o * (ts - ramp))
    print(f"closed loop: sway {math.degrees(first):.3f} deg after the ramp -> "
          f"{math.degrees(last):.4f} deg at {t_end:.1f} s; measured decay rate {rate:.4f} 1/s; "
          f"trolley travel peak {np.max(np.abs(x_trolley)):.3f} m, final {x_trolley[-1]:+.4f} m")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.3), layout="constrained")
    lim = min(float(np.nanmax(np.abs(sigma))), 1.0)  # the colour scale near sigma = 0
    im = ax0.pcolormesh(np.asarray(K_grid), np.asarray(gamma_grid), sigma, cmap="RdBu_r",
                        vmin=-lim, vmax=lim, shading="auto")
    ax0.contour(np.asarray(K_grid), np.asarray(gamma_grid), sigma, levels=[0.0], colors="k",
                linewidths=1.0)
    ax0.plot([K], [gamma], "k*", ms=10, label=f"max damping ({K:.2f}, {gamma:.2f})")
    fig.colorbar(im, ax=ax0, label=r"$\sigma$ = Re z [units of $\omega_o$]")
    ax0.set_xlabel("loop gain K [-]")
    ax0.set_ylabel(r"delay $\gamma = \tau / T$ [-]")
    ax0.set_title(r"stability chart ($\sigma < 0$: stable; black: $\sigma = 0$)")
    ax0.legend(loc="upper right")
    ax1.plot(ts, np.degrees(phi), label="sway, closed loop (DoublePendulum)")
    after = ts >= ramp
    ax1.plot(ts[after], np.degrees(envelope[after]), "k--", lw=1,
             label="rightmost-root envelope")
    ax1.plot(ts[after], -np.degrees(envelope[after]), "k--", lw=1)
    ax1.axvspan(0.0, ramp, color="gray", alpha=0.15, label="feedback ramping in")
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("sway angle [deg]")
    ax1.set_title("delayed feedback from a 3 deg sway")
    ax1.legend(loc="upper right")
    path = Path(out_dir) / "delayed_feedback.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")
    return dict(K=K, gamma=gamma, sigma=z.real, omega_o=omega_o, predicted_rate=-z.real * omega_o,
                measured_rate=rate, stable_fraction=float(np.mean(sigma < 0)),
                final_trolley=float(x_trolley[-1]), final_sway=float(last))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    default=bool(os.environ.get("JAXSHAPE_EXAMPLES_QUICK")),
                    help="small size (also JAXSHAPE_EXAMPLES_QUICK=1)")
    ap.add_argument("--out", default=".", help="folder for the figure")
    args = ap.parse_args()
    main(quick=args.quick, out_dir=args.out)
