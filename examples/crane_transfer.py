"""A crane engineer's own transfer: shapers compared on the full nonlinear crane.

The story: a quay crane with its own drive limits and payload moves a container 40 m
while hoisting it from a 30 m to a 22 m cable. Which trolley command leaves the least
residual sway, and how long does each take?

1. Describe the crane (`CraneParams`: SI fields, drive limits) and the transfer: the
   distance, the cable lengths and the hoist plan (`HoistPlan.move`).
2. Build every candidate trolley command: the unshaped minimum-time move
   (`rigid_body_command`), the linear impulse shapers ZV, ZVD and EI applied to it
   (`Convolved`), and the nonlinear double-step shaper designed for the hoisting
   (`DoubleStep`).
3. `simulate` each command on the four-bar crane model (`FourBar`, the full DAE of
   Chapter 2) and measure the residual sway after the trolley stops.
4. Check how sensitive the linear shapers are to an error in the cable length
   (`residual_vibration` over a frequency band).

Run ``python examples/crane_transfer.py`` (about a minute on a laptop CPU; ``--quick``:
fewer output samples and a shorter tail) and look at ``crane_transfer.png``.
Only public names of ``jaxshape.crane`` are used.
"""

import argparse
import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # jaxshape's solvers need float64

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxshape.crane as crane  # noqa: E402


def rigid_body(params, distance, hoist, limits, start):
    """The unshaped minimum-time move as a `ShapedCommand`-like pair (trolley, end time)."""
    times, jumps = crane.rigid_body_command(distance, limits, start)
    levels = jnp.cumsum(jumps)  # acceleration after each switch: a_max, 0, -a_max, 0
    return crane.PiecewiseConstantAcceleration(times, levels), times[-1]


def padded(profile, n: int = 24):
    """The same trolley motion with ``n`` switching times (zero-jump switches appended).

    `simulate` compiles once per pytree shape: giving every command the same number of
    switches lets all of them share one compilation (seconds each on a CPU).
    """
    k = profile.switch_times.shape[0]
    times = jnp.concatenate([profile.switch_times, jnp.full((n - k,), profile.switch_times[-1])])
    levels = jnp.concatenate([profile.levels, jnp.full((n - k,), profile.levels[-1])])
    return crane.PiecewiseConstantAcceleration(
        times, levels, profile.initial_position, profile.initial_velocity, profile.start_time)


def main(quick: bool = False, out_dir: Path | str = ".") -> dict:
    # 1. The crane and the transfer. Everything in SI units: m, s, kg, m/s, m/s^2.
    params = crane.CraneParams.full_scale(
        payload_mass=40.0e3,  # a 40 t container
        max_trolley_acceleration=0.4, max_trolley_velocity=2.5,
        max_hoist_acceleration=0.6, max_hoist_velocity=1.2,
    )
    distance = 40.0  # trolley travel [m]
    L_start, L_end = 30.0, 22.0  # cable length L of (2.1) at the start and end [m]
    trolley_start = 2.0  # the trolley starts when the hoist has accelerated [s]
    hoist = crane.HoistPlan.move(params, L_start, L_end)  # trapezoidal at the hoist limits
    limits = crane.TrolleyLimits.of(params)  # 0.4 m/s^2, 2.5 m/s from the params

    # 2. Candidate trolley commands. The linear shapers are designed at the frequency of
    # the starting cable length (Convolved's default); the double-step shaper follows the
    # hoisting cable (Section 3.3).
    commands = {"unshaped": rigid_body(params, distance, hoist, limits, trolley_start)}
    shapers = {
        "ZV": crane.Convolved(crane.ZV()),
        "ZVD": crane.Convolved(crane.ZVD()),
        "EI": crane.Convolved(crane.EI()),
        "double-step": crane.DoubleStep(),
    }
    for name, shaper in shapers.items():
        cmd = shaper.command(params, distance, hoist, limits, start=trolley_start)
        commands[name] = (cmd.trolley, cmd.end_time)

    # 3. Simulate each on the four-bar DAE. The residual sway is the largest horizontal
    # offset of the payload from the trolley after the trolley has stopped.
    tail = 15.0 if quick else 30.0  # seconds simulated after the stop
    n_save = 300 if quick else 1500
    model = crane.FourBar()
    results = {}
    for name, (trolley, end) in commands.items():
        end = float(end)
        t_end = max(end, float(hoist.end_time())) + tail
        ts = jnp.linspace(0.0, t_end, n_save)
        sol = crane.simulate(model, params, padded(trolley), hoist.profile, (0.0, t_end), saveat=ts,
                             rtol=1e-8, atol=1e-8)
        offset = np.asarray(sol.payload_offset[:, 0])  # payload x relative to trolley [m]
        after = np.asarray(ts) >= end
        results[name] = dict(move_time_s=end - trolley_start,
                             residual_mm=1e3 * float(np.max(np.abs(offset[after]))),
                             ts=np.asarray(ts), offset=offset)
        print(f"{name:12s} move time {end - trolley_start:6.2f} s   residual sway "
              f"{results[name]['residual_mm']:7.1f} mm")

    # 4. Robustness of the linear shapers to a wrong cable length: residual vibration of
    # the impulse sequence (fraction of the unshaped one) against the true frequency.
    omega_design = 2.0 * np.pi / 11.0  # a representative sway frequency [rad/s]
    ratio = np.linspace(0.6, 1.4, 81)
    sens = {name: np.asarray(jax.vmap(
        lambda w: crane.residual_vibration(s.shaper, omega_design, w))(omega_design * ratio))
        for name, s in shapers.items() if isinstance(s, crane.Convolved)}

    # The figure: sway against time for each command; sensitivity curves.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 5.2), layout="constrained")
    for name, r in results.items():
        ax0.plot(r["ts"], 1e3 * r["offset"],
                 label=f"{name}: {r['move_time_s']:.1f} s, {r['residual_mm']:.0f} mm")
    ax0.set_xlabel("time [s]")
    ax0.set_ylabel("payload offset from trolley [mm]")
    ax0.set_title("40 m transfer, cable 30 m -> 22 m (four-bar model)")
    ax0.legend(title="move time, residual sway", loc="upper center",
               bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=8)
    for name, v in sens.items():
        ax1.plot(ratio, 100 * v, label=name)
    ax1.axhline(5, ls=":", c="gray", label="5 % tolerance")
    ax1.set_xlabel(r"true / design sway frequency $\omega/\omega_d$ [-]")
    ax1.set_ylabel("residual vibration [% of unshaped]")
    ax1.set_title("linear shapers: sensitivity to the frequency")
    ax1.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=4, fontsize=8)
    path = Path(out_dir) / "crane_transfer.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")
    return {k: {kk: vv for kk, vv in v.items() if kk in ("move_time_s", "residual_mm")}
            for k, v in results.items()}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    default=bool(os.environ.get("JAXSHAPE_EXAMPLES_QUICK")),
                    help="small size (also JAXSHAPE_EXAMPLES_QUICK=1)")
    ap.add_argument("--out", default=".", help="folder for the figure")
    args = ap.parse_args()
    main(quick=args.quick, out_dir=args.out)
