"""A MEMS designer's own mirror: pull-in, frequencies against voltage, a shaped command.

The story: you have a torsional micromirror of your own: longer suspension beams and a
wider gap than the dissertation's Table 6.1 design. You want to know

1. its pull-in voltage and tilt (`exact_pull_in`), and the tilt against voltage up to
   pull-in, both equilibrium branches (`equilibrium_branches`);
2. how its natural frequencies fall as the voltage rises (`natural_frequencies`, the
   Galerkin reduced-order model of Chapter 7), in Hz;
3. a voltage command that moves it to half its pull-in tilt without residual ringing:
   the two-step shaped command of Chapter 10 (`shape_voltage`) against a plain step,
   both simulated on the lumped model (`simulate_command`).

Run ``python examples/own_mirror.py`` (``--quick``: coarser sweeps; ``--no-shaping``
stops after step 2, which the default test suite runs: the shaper's first call compiles
for tens of seconds). It writes ``own_mirror.png``. Only public names of
``jaxshape.mirror`` are used. Units: SI at the boundary (m, V, rad, Hz after the
conversion shown); the time-domain functions of `jaxshape.mirror` work in the
nondimensional time t / T of Section 5.3, T = ``params.time_scale`` seconds.
"""

import argparse
import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # jaxshape's solvers need float64

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxshape.mirror as mirror  # noqa: E402


def main(quick: bool = False, shaping: bool = True, out_dir: Path | str = ".") -> dict:
    # Your mirror: Table 6.1 with 80 um beams instead of 65 um and a 3 um gap instead of
    # 2.75 um. Every field is SI (m, Pa, kg/m^3); a bad value raises a ValueError naming it.
    params = mirror.MirrorParams.table_6_1(beam_length=80e-6, gap=3.0e-6)
    T = float(params.time_scale)  # the nondimensional time unit [s]

    # 1. Pull-in and the static curve. `angle` is the tilt in rad; `theta` the tilt
    # normalised by the critical angle theta_cr (the plate edge touching the electrode).
    pull_in = mirror.exact_pull_in(params)
    V_p = float(pull_in.voltage)
    print(f"pull-in voltage {V_p:.3f} V at a tilt of {np.degrees(float(pull_in.angle)):.4f} deg")
    branches = mirror.equilibrium_branches(params, 100 if quick else 400)
    tilt_deg = np.degrees(np.asarray(branches.theta) * float(params.theta_cr))
    stable = np.asarray(branches.stable)

    # 2. Natural frequencies of the ROM (n odd torsion modes, m bending modes) from 0 V to
    # just below pull-in. They come back in units of 1/T: divide by 2 pi T for Hz.
    voltages = jnp.linspace(0.0, 0.99 * V_p, 12 if quick else 60)
    rom = mirror.galerkin_model(params, n_torsion=3 if quick else 9,
                                n_bending=1 if quick else 3)
    freqs = mirror.natural_frequencies(rom, voltages)
    freq_khz = np.asarray(freqs.frequency_hz) / 1e3
    print(f"first two natural frequencies at 0 V: {freq_khz[0, 0]:.2f} kHz, "
          f"{freq_khz[0, 1]:.2f} kHz; at {float(voltages[-1]):.2f} V: {freq_khz[-1, 0]:.2f} kHz")
    result = dict(pull_in_voltage=V_p, pull_in_angle_deg=float(np.degrees(pull_in.angle)),
                  f0_khz=float(freq_khz[0, 0]), f_near_pull_in_khz=float(freq_khz[-1, 0]))

    # 3. Shaped command to half the pull-in tilt (theta_d is normalised like `theta`).
    shaped = None
    if shaping:
        theta_d = 0.5 * float(pull_in.theta)
        lumped = mirror.LumpedMirror(params)  # undamped two-degree-of-freedom model (7.8)
        cmd = mirror.shape_voltage(lumped, theta_d, simulate=False)
        V1, V2 = (float(v) for v in cmd.voltages)
        t_switch = float(cmd.times[1])  # the peak time t_p of the first step [T]
        print(f"shaped command: {V1:.3f} V until t_p = {1e6 * t_switch * T:.2f} us, "
              f"then {V2:.3f} V")
        t_end = t_switch * (3.0 if quick else 6.0)
        n_save = 300 if quick else 1200
        resp = mirror.simulate_command(lumped, cmd.voltages, cmd.times[1:], t_end=t_end,
                                       n_save=n_save)
        step = mirror.simulate_command(lumped, cmd.voltages[1:], jnp.zeros((0,)),
                                       t_end=t_end, n_save=n_save)
        after = np.asarray(resp.t) >= t_switch
        ring = lambda r: float(np.max(np.abs(np.asarray(r.theta)[after] - theta_d)))  # noqa: E731
        print(f"residual tilt oscillation after t_p: shaped {ring(resp) / theta_d:.2%}, "
              f"plain step {ring(step) / theta_d:.2%} of the target")
        result.update(V1=V1, V2=V2, t_p_us=1e6 * t_switch * T,
                      shaped_residual=ring(resp) / theta_d, step_residual=ring(step) / theta_d)
        shaped = (resp, step, theta_d, t_switch)

    # The figure.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncol = 3 if shaped else 2
    fig, ax = plt.subplots(1, ncol, figsize=(4.6 * ncol, 4.0), layout="constrained")
    V = np.asarray(branches.voltage)
    ax[0].plot(V[stable], tilt_deg[stable], label="stable")
    ax[0].plot(V[~stable], tilt_deg[~stable], "--", label="unstable")
    ax[0].plot([V_p], [np.degrees(float(pull_in.angle))], "ko", label=f"pull-in {V_p:.2f} V")
    ax[0].set_xlabel("voltage [V]")
    ax[0].set_ylabel("tilt angle [deg]")
    ax[0].set_title("static tilt")
    ax[0].legend()
    for k, name in enumerate(("mode 1", "mode 2")):
        ax[1].plot(np.asarray(voltages), freq_khz[:, k], "o-", ms=3, label=name)
    ax[1].set_xlabel("voltage [V]")
    ax[1].set_ylabel("natural frequency [kHz]")
    ax[1].set_title("the two lowest frequencies (ROM)")
    ax[1].legend()
    if shaped:
        resp, step, theta_d, t_switch = shaped
        us = 1e6 * T
        ax[2].plot(us * np.asarray(step.t), np.asarray(step.theta) / theta_d, label="plain step")
        ax[2].plot(us * np.asarray(resp.t), np.asarray(resp.theta) / theta_d, label="shaped")
        ax[2].axvline(us * t_switch, ls=":", c="gray", label="switch at $t_p$")
        ax[2].set_xlabel("time [us]")
        ax[2].set_ylabel(r"tilt / target $\theta/\theta_d$ [-]")
        ax[2].set_title("switching to half the pull-in tilt")
        ax[2].legend()
    path = Path(out_dir) / "own_mirror.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    default=bool(os.environ.get("JAXSHAPE_EXAMPLES_QUICK")),
                    help="small size (also JAXSHAPE_EXAMPLES_QUICK=1)")
    ap.add_argument("--no-shaping", action="store_true", help="stop after the frequencies")
    ap.add_argument("--out", default=".", help="folder for the figure")
    args = ap.parse_args()
    main(quick=args.quick, shaping=not args.no_shaping, out_dir=args.out)
