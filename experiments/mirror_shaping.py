"""Chapter 10: nonlinear input shaping of the micromirror (Figs 10.3-10.6), and N-step
commands optimized by gradient through the simulation (beyond the dissertation).

Mirror of Chapter 10: l = 45 um, alpha = 0.3, beta = 1, other parameters Table 6.1.
Simulations: lumped model (7.8), small-angle electrostatics (as the statics (6.8));
Q applies to both modes (our stated choice; the text does not say; the Fig 10.5/10.6
diagnosis rows also run Q on torsion only). The side-by-side ROM is 9 odd torsion + 3
bending modes; the optimized commands of sec-10-opt run through the ROM of
`mirror.ROM_MODES` (3 odd torsion + 1 bending).
"""

import math

import jax.numpy as jnp
import numpy as np

from jaxshape import mirror
from jaxshape.mirror import (
    CommandOptimizer,
    LumpedMirror,
    MirrorParams,
    galerkin_model,
    target_voltage,
)
from jaxshape.report import HELD_OUT, compare, experiment, figure_style

BAND = 0.02  # settling band, fraction of the step


def _params():
    return MirrorParams.table_6_1(beam_length=45e-6, alpha=0.3, beta=1.0)


def _lumped(p, Q=None):
    return LumpedMirror(p, math.inf if Q is None else Q)


def _rom(p, Q=None, n_torsion=9, n_bending=3):
    return galerkin_model(p, n_torsion, n_bending,
                          quality_factor=None if Q is None else float(Q))


def _rom_static_tilt(rom, voltage):
    # where a command ending at ``voltage`` settles on the ROM
    return float(rom.mirror_state(rom.equilibrium(voltage))[0])


def _period(p, theta_d):
    tgt = target_voltage(_lumped(p), theta_d)
    w1 = float(LumpedMirror(p).frequencies_at(jnp.stack([tgt.theta, tgt.u]),
                                               tgt.voltage)[0])
    return 2 * math.pi / w1


def _plot_case(ctx, p, name, title, curves, cmds, Q, *, targets=(), text_iterations=None,
               text_levels=(), text_note=""):
    """curves: list of (label, Response); cmds: list of (label, ShapedCommand).

    Dissertation values overlaid: ``targets`` (theta_d lines), ``text_levels`` (label,
    tilt) dotted lines for the text's overshoot statements, ``text_iterations`` (the
    text's iteration count, a vertical line in (c)), ``text_note`` under the title."""
    plt = figure_style()
    fig, ax = plt.subplots(1, 3, figsize=(16, 5.4))
    styles = {"shaped": "-", "unshaped": "--"}
    for lab, r in curves:
        t = np.asarray(r.t_us)
        th = np.asarray(r.theta)
        rom = "ROM" in lab
        ax[0].plot(t, th, ":" if rom else styles.get(lab.split(" ")[0].rstrip(","), "-"),
                   lw=1.2 if rom else 1.5,
                   label=lab + (" (pulled in)" if bool(r.collapsed) else ""))
        if not rom:
            ax[1].plot(t, np.asarray(r.voltage), styles.get(lab.split(" ")[0].rstrip(","),
                                                            "-"), label=lab)
    for k, th in enumerate(targets):
        ax[0].axhline(th, color="k", lw=0.6, alpha=0.6,
                      label="target theta_d" if k == 0 else None)
    for k, (lab, th) in enumerate(text_levels):
        ax[0].axhline(th, color="gray", ls=(0, (1, 2)), lw=1.0, label=lab)
    ax[0].set_xlabel("time [us]")
    ax[0].set_ylabel("tilt theta_hat / theta_cr [1]")
    ax[0].set_title(f"(a) response, {title}" + (f"\n{text_note}" if text_note else ""),
                    fontsize=10)
    ax[1].set_xlabel("time [us]")
    ax[1].set_ylabel("voltage [V]")
    ax[1].set_title("(b) command", fontsize=10)
    for lab, c in cmds:
        ax[2].plot(np.arange(1, len(c.v1_history) + 1), c.v1_history, "o-", ms=4,
                   label=lab)
    if text_iterations is not None:
        ax[2].axvline(text_iterations, color="gray", ls=":",
                      label=f"text: converged within {text_iterations} iterations")
    ax[2].set_xlabel("iteration")
    ax[2].set_ylabel("V_1 [V]")
    ax[2].set_title("(c) first-impulse voltage V_1 per iteration"
                    + (f", Q = {Q:g}" if Q else ", undamped"), fontsize=10)
    # legends below the axes, never over the curves
    for a in ax:
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize=8,
                     frameon=False)
    ctx.savefig(fig, f"{name}.png")


# One n_save for every lumped simulation (and the shaper's own evaluation, 400): each
# distinct value would be another compilation.
N_SAVE = 400
N_SAVE_ROM = 300


def _simulate(p, c, t_end, Q, n_save=N_SAVE):
    m = _lumped(p, Q)
    shaped = mirror.shaped_response(m, c, t_end=t_end, n_save=n_save)
    unshaped = mirror.simulate_command(m, c.voltages[-1:], [], t_end=t_end,
                                   x0=jnp.array([c.theta_0, c.u_0]), n_save=n_save)
    return shaped, unshaped


def _rom_rows(fid, case, p, c, t_end, Q, curves):
    """Simulate the lumped-model shaper on the Galerkin ROM (9 odd torsion + 3 bending
    modes) side by side; metrics about the ROM's own equilibrium at V_2."""
    rom = _rom(p, Q)
    r = mirror.simulate_command(rom, c.voltages, c.times[1:], t_end=t_end, n_save=N_SAVE_ROM)
    ru = mirror.simulate_command(rom, c.voltages[-1:], [], t_end=t_end, n_save=N_SAVE_ROM)
    th_rom = _rom_static_tilt(rom, c.voltages[-1])
    m = mirror.response_metrics(r, c.theta_0, th_rom, c.times[1], band=BAND)
    mu = mirror.response_metrics(ru, c.theta_0, th_rom, 0.0, band=BAND)
    curves += [("shaped, ROM", r), ("unshaped, ROM", ru)]
    return [
        compare(f"{fid}/{case}/theta_static_rom", "ROM static tilt at V_2 (where the ROM "
                "settles)", th_rom, note=f"lumped/exact statics: {c.theta_d}"),
        compare(f"{fid}/{case}/overshoot_shaped_rom", "overshoot of the shaped command on "
                "the ROM (about the ROM's equilibrium)", m.overshoot, unit="%"),
        compare(f"{fid}/{case}/residual_amplitude_shaped_rom", "max abs(theta - theta_rom) after "
                "t_p on the ROM", m.residual_amplitude),
        compare(f"{fid}/{case}/overshoot_unshaped_rom", "overshoot of the unshaped step on "
                "the ROM", mu.overshoot, unit="%",
                note="inf: pulls in" if mu.collapsed else ""),
    ]


def _metric_rows(fid, case, c, note=""):
    m, u = c.metrics, c.unshaped
    T = float(c.times_s[1] / c.times[1])
    return [
        compare(f"{fid}/{case}/V1", "first-impulse voltage V_1", c.voltages[0], unit="V",
                note=note),
        compare(f"{fid}/{case}/V2", "second-impulse (static) voltage V_2", c.voltages[1],
                unit="V"),
        compare(f"{fid}/{case}/t_p", "switching (peak) time t_p", c.times[1], unit="T",
                note=f"= {c.times_s[1] * 1e6:.4f} us (T = {T * 1e9:.3f} ns)"),
        compare(f"{fid}/{case}/iterations", "iterations to abs(dV_1) < 1e-10 V_1",
                c.iterations),
        compare(f"{fid}/{case}/overshoot_shaped", "overshoot, shaped (lumped model)",
                m.overshoot, unit="%"),
        compare(f"{fid}/{case}/residual_amplitude_shaped",
                "max abs(theta - theta_d) after t_p, shaped", m.residual_amplitude),
        compare(f"{fid}/{case}/settling_time_shaped",
                f"settling time to +-{BAND:.0%} of the step, shaped", m.settling_time_s * 1e6,
                unit="us"),
        compare(f"{fid}/{case}/residual_energy_shaped", "residual vibration energy at t_p",
                m.residual_energy, unit="J"),
        compare(f"{fid}/{case}/overshoot_unshaped", "overshoot, unshaped step to V_2",
                u.overshoot, unit="%",
                note="inf: the unshaped step pulls the mirror in" if u.collapsed else ""),
    ]


@experiment("fig-10.3", title="Shaped vs unshaped command to theta_d = 0.15, undamped")
def fig_10_3(ctx):
    p = _params()
    ctx.progress("energy-balance shaper theta_d = 0.15")
    c = mirror.shape_voltage(_lumped(p), 0.15, band=BAND)
    t_end = c.times[1] + 6 * _period(p, 0.15)
    shaped, unshaped = _simulate(p, c, t_end, None)
    curves = [("shaped", shaped), ("unshaped", unshaped)]
    ctx.progress("ROM side by side")
    rom = _rom_rows("fig-10.3", "theta-0.15", p, c, t_end, None, curves)
    _plot_case(ctx, p, "fig-10.3", "theta_d = 0.15", curves, [("energy balance", c)], None,
               targets=[0.15], text_iterations=5,
               text_note="text: zero residual vibration with shaping")
    tol_it = next(i for i, v in enumerate(c.v1_history, 1)
                  if abs(v - c.v1_history[-1]) < 1e-3)
    rows = [
        compare("sec-10.2.1/theta-0.15/V1_first_iteration", "V_1, first iteration (u = udot = 0)",
                c.v1_history[0], HELD_OUT, unit="V"),
        compare("sec-10.2.1/theta-0.15/V1_converged", "V_1, converged", c.v1_history[-1],
                HELD_OUT, unit="V"),
        compare("fig-10.3/theta-0.15/iterations_to_1mV", "iterations until V_1 is within 1 mV "
                "of its converged value", tol_it, 5, tolerance=0.0,
                reason="the text's stopping rule is not stated",
                note="text: 'within five iterations'"),
    ]
    return rows + _metric_rows("fig-10.3", "theta-0.15", c) + rom


@experiment("fig-10.4", title="theta_d = 0.35 near pull-in, undamped, with/without bending")
def fig_10_4(ctx):
    p = _params()
    ctx.progress("energy-balance shaper theta_d = 0.35 (with and without bending)")
    c = mirror.shape_voltage(_lumped(p), 0.35, band=BAND)
    cn = mirror.shape_voltage(_lumped(p), 0.35, method="no-bending", band=BAND)
    t_end = max(c.times[1], cn.times[1]) + 6 * _period(p, 0.35)
    shaped, unshaped = _simulate(p, c, t_end, None)
    shaped_nb = mirror.shaped_response(_lumped(p), cn, t_end=t_end, n_save=N_SAVE)
    curves = [("shaped (bending energy included)", shaped),
              ("shaped, bending energy neglected", shaped_nb), ("unshaped", unshaped)]
    ctx.progress("ROM side by side")
    rom = _rom_rows("fig-10.4", "theta-0.35", p, c, t_end, None, curves)
    _plot_case(ctx, p, "fig-10.4", "theta_d = 0.35", curves,
               [("with bending", c), ("bending neglected", cn)], None, targets=[0.35],
               text_note="text: unshaped unstable; bending neglected: large residual "
               "oscillations")
    rows = _metric_rows("fig-10.4", "theta-0.35", c) + rom
    rows += [
        compare("fig-10.4/theta-0.35-no-bending/V1", "V_1, bending energy neglected",
                cn.voltages[0], unit="V"),
        compare("fig-10.4/theta-0.35-no-bending/t_p", "t_p, bending energy neglected",
                cn.times[1], unit="T"),
        compare("fig-10.4/theta-0.35-no-bending/overshoot_shaped",
                "overshoot, shaper without bending energy", cn.metrics.overshoot, unit="%",
                note="text: 'large residual oscillations'"),
        compare("fig-10.4/theta-0.35-no-bending/residual_amplitude_shaped",
                "max abs(theta - theta_d) after t_p, shaper without bending energy",
                cn.metrics.residual_amplitude),
        compare("fig-10.4/theta-0.35/unshaped_pulls_in", "unshaped step pulls in (1 = yes)",
                float(c.unshaped.collapsed), 1.0, tolerance=0.0,
                reason="the unshaped step did not pull in"),
    ]
    return rows


@experiment("fig-10.5", title="theta_d = 0.30 with Q = 5: damping losses in the balance")
def fig_10_5(ctx):
    p = _params()
    ctx.progress("energy-balance shaper theta_d = 0.30, Q = 5")
    c = mirror.shape_voltage(_lumped(p, 5.0), 0.30, band=BAND)
    t_end = c.times[1] + 4 * _period(p, 0.30)
    shaped, unshaped = _simulate(p, c, t_end, 5.0)
    curves = [("shaped", shaped), ("unshaped", unshaped)]
    ctx.progress("ROM side by side")
    rom = _rom_rows("fig-10.5", "theta-0.30-Q5", p, c, t_end, 5.0, curves)
    _plot_case(ctx, p, "fig-10.5", "theta_d = 0.30, Q = 5", curves,
               [("energy balance with EL", c)], 5.0, targets=[0.30],
               text_levels=[("text: overshoot < 0.9 %", 0.30 * 1.009)], text_iterations=8,
               text_note="text: unshaped unstable, shaped overshoot < 0.9 %")
    rows = _metric_rows("fig-10.5", "theta-0.30-Q5", c)
    rows[4] = compare("fig-10.5/theta-0.30-Q5/overshoot_shaped",
                      "overshoot, shaped (lumped model)", c.metrics.overshoot, 0.9, unit="%",
                      reason="above the text's bound (< 0.9 %) with the iteration on the "
                      "first-order solution (10.1); the diagnosis rows show the cause: "
                      "(10.8) with the printed 1/2 (7 %) and Q on torsion only (1.8 %) are "
                      "worse, while the same balance fed by the simulated t_p, u, udot, EL "
                      "gives 0.21 %, below the bound: the gap is the accuracy of the "
                      "first-order solution at theta_d = 0.3, Q = 5, which the text does "
                      "not show (not a documented reading, so not adopted)",
                      note="text: less than 0.9 %")
    rows += [
        compare("fig-10.5/theta-0.30-Q5/EL", "damping loss EL (10.8, no 1/2) at convergence",
                c.el_history[-1], unit="J"),
        compare("fig-10.5/theta-0.30-Q5/iterations_to_1mV",
                "iterations until V_1 is within 1 mV of its converged value",
                next(i for i, v in enumerate(c.v1_history, 1)
                     if abs(v - c.v1_history[-1]) < 1e-3), 8, tolerance=0.0,
                reason="the text's stopping rule is not stated",
                note="text: 'converges within 8 iterations'"),
        compare("fig-10.5/theta-0.30-Q5/unshaped_pulls_in", "unshaped step pulls in (1 = yes)",
                float(c.unshaped.collapsed), 1.0, tolerance=0.0,
                reason="the unshaped step did not pull in", note="text: unshaped unstable"),
    ]
    # Where the overshoot happens: before t_p (the step V_1 overshoots theta_d when the
    # first-order t_p is late) or after (residual vibration about V_2).
    t = np.asarray(shaped.t)
    thr = np.asarray(shaped.theta)
    exc = (thr - 0.30) / 0.30 * 100
    k = int(np.argmax(exc))
    rows.append(compare("fig-10.5/theta-0.30-Q5/overshoot_time", "time of the maximum "
                        "excursion beyond theta_d / t_p (1 = at the switch)",
                        float(t[k] / c.times[1]),
                        note=f"max before t_p {max(0.0, exc[t < c.times[1]].max()):.3f} %, "
                        f"after t_p {max(0.0, exc[t >= c.times[1]].max()):.3f} %"))
    ctx.progress("diagnosis: (10.8) with the printed 1/2; Q on torsion only")
    for tag, kw, q in [("EL-half", dict(damping_loss_factor=0.5), 5.0),
                       ("Q-torsion-only", {}, (5.0, math.inf)),
                       ("EL-half-Q-torsion-only", dict(damping_loss_factor=0.5),
                        (5.0, math.inf)),
                       ("simulated", dict(method="simulated"), 5.0)]:
        cd = mirror.shape_voltage(_lumped(p, q), 0.30, band=BAND, **kw)
        rows.append(compare(
            f"fig-10.5/diagnosis-{tag}/overshoot_shaped", "overshoot, shaped (lumped), "
            + {"EL-half": "(10.8) as printed (with 1/2)",
               "Q-torsion-only": "Q = 5 on torsion only (bending undamped)",
               "EL-half-Q-torsion-only": "(10.8) with 1/2 and Q on torsion only",
               "simulated": "t_p, u, udot, EL from the lumped simulation instead of the "
               "first-order solution (10.1)"}[tag],
            cd.metrics.overshoot, unit="%",
            note=f"text: < 0.9 %; V1 {cd.voltages[0]:.4f} V, t_p {cd.times[1]:.2f} T, "
            f"{cd.iterations} iterations; unshaped pulls in: {cd.unshaped.collapsed}"))
    return rows + rom


@experiment("fig-10.6", title="Successive switching 0.2 -> 0.1 -> 0.25 at Q = 5")
def fig_10_6(ctx):
    p = _params()
    Q = 5.0
    seq = [0.2, 0.1, 0.25]

    def successive(q, **kw):
        x0 = None
        cmds = []
        for th in seq:
            ctx.progress(f"shaper to theta_d = {th}")
            c = mirror.shape_voltage(_lumped(p, q), th, x0=x0, band=BAND, simulate=False,
                                 **kw)
            cmds.append(c)
            x0 = jnp.array([c.theta_d, c.u_d])
        # Hold each target for a dwell of 3 linear periods after its switch, then go on.
        dwell = [c.times[1] + 3 * _period(p, c.theta_d) for c in cmds]
        starts = np.concatenate([[0.0], np.cumsum(dwell)[:-1]])
        levels, switches = [], []
        for s, c in zip(starts, cmds):
            levels += [c.voltages[0], c.voltages[1]]
            switches += [s, s + c.times[1]]
        t_end = starts[-1] + dwell[-1]
        shaped = mirror.simulate_command(_lumped(p, q), levels, switches[1:], t_end=t_end,
                                     n_save=N_SAVE)
        return cmds, starts, t_end, shaped

    cmds, starts, t_end, shaped = successive(Q)
    unshaped = mirror.simulate_command(_lumped(p, Q), [c.voltages[1] for c in cmds], starts[1:],
                                   t_end=t_end, n_save=N_SAVE)
    _plot_case(ctx, p, "fig-10.6", "0.2 -> 0.1 -> 0.25, Q = 5",
               [("shaped", shaped), ("unshaped", unshaped)],
               [(f"to {c.theta_d}", c) for c in cmds], Q, targets=seq,
               text_levels=[("text: unshaped first step M_p = 75 %", 0.2 * 1.75)],
               text_note="text: M_p = 0.75 % shaped, 75 % unshaped (first step)")

    def max_overshoot(resp, starts_):
        t = np.asarray(resp.t)
        th = np.asarray(resp.theta)
        out = []
        prev = 0.0
        for k, c in enumerate(cmds):
            lo = starts_[k]
            hi = starts_[k + 1] if k + 1 < len(cmds) else np.inf
            sel = (t >= lo) & (t < hi)
            sg = np.sign(c.theta_d - prev)
            out.append(max(0.0, np.max(sg * (th[sel] - c.theta_d))) / abs(c.theta_d - prev)
                       * 100)
            prev = c.theta_d
        return out

    ov_s = max_overshoot(shaped, starts)
    ov_u = max_overshoot(unshaped, starts)
    rows = [
        compare("fig-10.6/shaped/max_overshoot", "max overshoot over the three switches, "
                "shaped", max(ov_s), 0.75, unit="%", tolerance=0.1,
                reason="first-order-solution error, as in fig-10.5: see the diagnosis "
                "rows (simulated t_p, u, udot, EL)",
                note="per switch: " + ", ".join(f"{o:.3f}" for o in ov_s)),
        compare("fig-10.6/unshaped/first_step_overshoot", "overshoot of the first unshaped step "
                "(0 -> 0.2)", ov_u[0], 75.0, unit="%", tolerance=0.05,
                reason="model difference (damping model: Q on both modes)",
                note="per switch: " + ", ".join(f"{o:.2f}" for o in ov_u)),
    ]
    ctx.progress("diagnosis: (10.8) with the printed 1/2; Q on torsion only")
    labels = {"EL-half": "(10.8) with 1/2", "Q-torsion-only": "Q on torsion only",
              "simulated": "t_p, u, udot, EL from the lumped simulation"}
    for tag, kw, q in [("EL-half", dict(damping_loss_factor=0.5), Q),
                       ("Q-torsion-only", {}, (Q, math.inf)),
                       ("simulated", dict(method="simulated"), Q)]:
        cmds_d, starts_d, _, shaped_d = successive(q, **kw)
        cmds_keep, cmds[:] = list(cmds), cmds_d
        ov_d = max_overshoot(shaped_d, starts_d)
        cmds[:] = cmds_keep
        rows.append(compare(f"fig-10.6/diagnosis-{tag}/max_overshoot",
                            "max overshoot over the three switches, shaped, " +
                            labels[tag],
                            max(ov_d), unit="%", note="text: 0.75 %; per switch: " +
                            ", ".join(f"{o:.3f}" for o in ov_d)))
    for c in cmds:
        rows.append(compare(f"fig-10.6/to-{c.theta_d:g}/V1", f"V_1 to {c.theta_d} from "
                            f"{c.theta_0:.3g}", c.voltages[0], unit="V"))
        rows.append(compare(f"fig-10.6/to-{c.theta_d:g}/t_p", f"t_p to {c.theta_d}",
                            c.times[1], unit="T"))
    return rows


def _progress(ctx, what):
    # a status line every 25 steps (the progress convention: done, total, message)
    def cb(done, total, message):
        if done % 25 == 1 or done == total:
            ctx.progress(f"optimize {what}: step {done}/{total} {message}")
    return cb


@experiment("sec-10-opt", title="N-step commands (N = 2, 3, 4) optimized through the "
            "Galerkin ROM (theta_d = 0.15, undamped), robustness to +-5 % in h and d")
def optimized_commands(ctx):
    p = _params()
    th = 0.15
    nt, nb = mirror.ROM_MODES
    T = float(p.time_scale)
    rom = _rom(p, None, nt, nb)
    c = mirror.shape_voltage(_lumped(p), th, band=BAND, simulate=False)
    tg = target_voltage(rom, th)
    v2r = float(tg.voltage)
    e_scale = float(tg.energy_scale)
    steps = 25 if ctx.quick else 100
    Ns = (2, 4) if ctx.quick else (2, 3, 4)
    rows = []
    nominal = {}
    results = [("energy balance (N = 2)", c.voltages, c.times_s),
               ("energy balance, ROM V2 (N = 2)", np.array([c.voltages[0], v2r]), c.times_s)]
    for N in Ns:
        ctx.progress(f"optimize N = {N} through the ROM ({nt} odd torsion + {nb} bending)")
        o = mirror.optimize_command(rom, th, CommandOptimizer(n_steps=N, steps=steps,
                                                          check_gradient=True),
                                start=c, progress=_progress(ctx, f"N = {N}"))
        results.append((f"optimized N = {N}", o.voltages, o.times_s))
        nominal[N] = o
        # Gradient through the ROM simulation (reverse mode through Kvaerno5) vs central
        # finite differences of the same objective, every variable, at the start point.
        worst = max(o.gradient_check, key=lambda r: r[4])
        rows.append(compare(f"sec-10-opt/gradient-check-N{N}/max_relerr",
                            f"max over the {len(o.gradient_check)} variables of abs(AD/FD - "
                            "1), objective gradient through the ROM simulation (central FD, "
                            "step 1e-3 in the unconstrained variables)", worst[4], 0.0,
                            tolerance=1e-3, reason="AD and FD disagree beyond the FD noise "
                            "of the adaptive solves (rtol 1e-7)",
                            note="; ".join(f"{k}[{i}] AD {ad:.6e} FD {fd:.6e}"
                                           for k, i, ad, fd, _ in o.gradient_check)))
    Nr = 3 if not ctx.quick else 2
    ctx.progress(f"robust N = {Nr} through the ROM")
    # 9 perturbed sets per step: fewer steps, warm-started from the nominal optimum.
    o = mirror.optimize_command(rom, th, CommandOptimizer(n_steps=Nr, steps=max(steps * 3 // 5, 10),
                                                      robust=True),
                            start=c, init=nominal.get(Nr), progress=_progress(ctx, "robust"))
    results.append((f"robust N = {Nr}", o.voltages, o.times_s))
    plt = figure_style()
    fig, ax = plt.subplots(1, 2, figsize=(13, 5.6))
    t_end = c.times[1] + 6 * _period(p, th)
    for lab, lv, ts in results:
        r = mirror.simulate_command(rom, lv, np.asarray(ts[1:]) / T, t_end=t_end, n_save=400)
        th_eq = _rom_static_tilt(rom, lv[-1])
        m = mirror.response_metrics(r, 0.0, th_eq, float(ts[-1] / T), band=BAND)
        e_nom = float(mirror.command_residual_energy(rom, lv, ts))
        e_rob = mirror.robustness(rom, lv, ts).energies
        ax[0].plot(np.asarray(r.t) * T * 1e6, np.asarray(r.theta), label=lab)
        ax[1].plot(np.arange(len(e_rob)), e_rob / e_scale, "o-", label=lab)
        key = (lab.replace(" ", "").replace("=", "").replace("(", "-").replace(")", "")
               .replace(",", "-"))
        rows += [
            compare(f"sec-10-opt/{key}/overshoot", f"overshoot on the ROM, {lab}",
                    m.overshoot, unit="%",
                    note="levels " + ", ".join(f"{v:.4f}" for v in lv) + " V; switch times "
                    + ", ".join(f"{t * 1e6:.4f}" for t in ts) + f" us; settles at theta "
                    f"{th_eq:.5f}"),
            compare(f"sec-10-opt/{key}/settling_time", f"settling time (+-{BAND:.0%}) on the "
                    f"ROM, {lab}", m.settling_time_s * 1e6, unit="us"),
            compare(f"sec-10-opt/{key}/residual_energy", "ROM residual energy at the last "
                    f"switch / (sum Lambda_i p_i^2 at theta_d), {lab}", e_nom / e_scale),
            compare(f"sec-10-opt/{key}/worst_residual_pm5", "worst relative ROM residual "
                    f"energy over h, d in +-5 % (3 x 3 grid, vmap), {lab}",
                    float(np.max(e_rob)) / e_scale),
            compare(f"sec-10-opt/{key}/mean_residual_pm5", "mean relative ROM residual energy "
                    f"over h, d in +-5 %, {lab}", float(np.mean(e_rob)) / e_scale),
        ]
    ax[0].set_xlabel("time [us]")
    ax[0].set_ylabel("mirror tilt theta_m = theta_hat / theta_cr [1]")
    ax[0].axhline(th, color="k", lw=0.5, label=f"target theta_d = {th}")
    ax[0].set_title(f"(a) nominal response, ROM ({nt} odd torsion + {nb} bending)",
                    fontsize=10)
    ax[1].set_yscale("log")
    ax[1].set_xlabel("perturbed set 3 i + j: h x (1 + {-5, 0, 5} %)_i, d x (1 + {-5, 0, "
                     "5} %)_j")
    ax[1].set_ylabel("residual energy / sum Lambda_i p_i^2 [1]")
    ax[1].set_title("(b) robustness to beam thickness h and gap d (ROM)", fontsize=10)
    for a in ax:  # legends below the axes, never over the curves
        a.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=8,
                 frameon=False)
    ctx.savefig(fig, "sec-10-opt.png")
    return rows
