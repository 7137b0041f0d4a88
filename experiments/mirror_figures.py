"""Two computed figures of the dissertation without an experiment elsewhere: Fig. 6.7
(mirror rotation angle against the driving voltage, Table 6.3 mirror) and Fig. 10.2 (peak
time t_p of the step response against the step voltage V_dc, Chapter 10 mirror).

Public API only (`jaxshape.mirror`).

Fig. 6.7 compares, for the mirror of Degani et al. (Table 6.3), the exact solution, the
reduced-order model and the experiment. The exact curve is `equilibrium_branches` (both
branches, no root solve in V), the ROM curve `rom_static_equilibrium` (9 odd torsion + 3
bending modes). The experimental points and Table 6.4's values are not given in the text
(held out), so nothing is overlaid; the rows report the computed pull-in angles and the
ROM's deviation from the exact curve.

Fig. 10.2 compares three peak times of the step response from rest (10.5): the linear
solution about the equilibrium at V_dc, the first-order nonlinear (multiple-scales)
solution (10.1)-(10.4), and the numerical solution of the lumped model (7.8). Both
approximations are built from `mirror.modal_expansion` (linear modes, mass-normalised,
and the non-resonant cubic coefficients kappa about the equilibrium): with the state at
rest at t = 0, q_i(t) = a_i cos((omega_i + beta_i') t), beta_i' = -sum_m kappa_im a_m^2 /
(8 omega_i) (zero for the linear solution), theta(t) = theta_s + sum_i Phi_0i q_i(t); t_p
is the first zero of d theta/dt after a quarter of the first period. The numerical t_p is
the first maximum of theta in `simulate_command` (undamped). The text: for V_dc <= 12.5 V
the linear t_p is "very accurate", above it the nonlinear solution is needed; that
threshold is overlaid.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxshape.mirror import (
    LumpedMirror,
    MirrorParams,
    equilibrium_branches,
    exact_pull_in,
    galerkin_model,
    modal_expansion,
    rom_pull_in,
    rom_static_equilibrium,
    simulate_command,
    static_equilibrium,
)
from jaxshape.report import HELD_OUT, compare, experiment, figure_style

V_LINEAR_OK = 12.5  # Fig. 10.2 text: the linear t_p suffices for V_dc <= 12.5 V (reference)
REL_ACCURATE = 0.01  # our reading of "very accurate" (the text states no criterion)


# =========================================================================== Fig. 6.7
@experiment("fig-6.7", title="Mirror rotation angle vs driving voltage (Table 6.3 mirror)")
def fig_6_7(ctx):
    p = MirrorParams.table_6_3()
    deg = math.degrees(float(p.theta_cr))  # theta (units of theta_cr) -> degrees
    br = equilibrium_branches(p, 400)  # explicit in r, no solve: cheap at any size
    V, th, st = np.asarray(br.voltage), np.asarray(br.theta), np.asarray(br.stable)
    pi = exact_pull_in(p)
    rom_model = galerkin_model(p)  # 9 odd torsion + 3 bending modes
    rp = rom_pull_in(rom_model)
    n = 12 if ctx.quick else 40
    v_rom = np.linspace(0.0, 0.995 * float(rp.voltage), n)
    rom = rom_static_equilibrium(rom_model, jnp.asarray(v_rom))
    rom_deg = np.asarray(rom.theta) * deg
    ctx.progress(f"exact V_p = {float(pi.voltage):.3f} V, ROM V_p = {float(rp.voltage):.3f} V")

    # ROM against the exact stable equilibrium at the same voltages (below both V_p),
    # relative to the exact pull-in angle (a relative error at V -> 0, where both -> 0,
    # would measure nothing)
    ok = v_rom < 0.95 * min(float(pi.voltage), float(rp.voltage))
    order = np.argsort(V[st])
    exact_at = np.interp(v_rom[ok], np.concatenate([[0.0], V[st][order]]),
                         np.concatenate([[0.0], th[st][order]])) * deg
    dev = float(np.max(np.abs(rom_deg[ok] - exact_at)) / (float(pi.theta) * deg))

    plt = figure_style()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(V[st], th[st] * deg, "C0-", label="exact, stable")
    ax.plot(V[~st], th[~st] * deg, "C0--", label="exact, unstable")
    ax.plot(v_rom, rom_deg, "C1o", ms=4, label="ROM (n = 9, m = 3)")
    ax.plot([float(pi.voltage)], [float(pi.theta) * deg], "ks", label="exact pull-in")
    ax.plot([float(rp.voltage)], [float(rp.theta) * deg], "k^", label="ROM pull-in")
    ax.set_xlabel("driving voltage V [V]")
    ax.set_ylabel("mirror rotation angle [deg]")
    ax.set_title("Fig. 6.7: Table 6.3 mirror, exact solution and ROM")
    ax.legend(loc="center left")
    ctx.savefig(fig, "fig-6.7.png")
    return [
        compare("fig-6.7/exact/pull_in_angle_deg", "exact pull-in rotation angle",
                math.degrees(float(pi.angle)), HELD_OUT, unit="deg",
                note="Table 6.4 gives theta_p (held out); this is theta_p theta_cr in degrees"),
        compare("fig-6.7/rom/pull_in_angle_deg", "ROM (9, 3) pull-in rotation angle",
                math.degrees(float(rp.angle)), HELD_OUT, unit="deg"),
        compare("fig-6.7/rom/max_deviation_over_pull_in_angle", "max abs(ROM - exact "
                "rotation angle) below 0.95 V_p, over the exact pull-in angle", dev,
                note=f"{int(ok.sum())} voltages in [0, 0.95 V_p]"),
        compare("fig-6.7/exact/angle_half_Vp_deg", "exact rotation angle at V_p / 2",
                float(np.interp(0.5 * float(pi.voltage), V[st][order], th[st][order])) * deg,
                unit="deg"),
    ]


# ========================================================================== Fig. 10.2
def _chapter_10_params():
    # the Chapter 10 mirror (experiments/mirror_shaping.py): l = 45 um, alpha = 0.3, beta = 1
    return MirrorParams.table_6_1(beam_length=45e-6, alpha=0.3, beta=1.0)


def _peak_time_modal(me, x0, nonlinear: bool, n_scan: int = 4000):
    """t_p of theta(t) = theta_s + sum_i Phi_0i a_i cos((omega_i + beta_i') t) [T]."""
    omega, phi = np.asarray(me.omega), np.asarray(me.phi)
    a = np.linalg.solve(phi, np.asarray(x0) - np.asarray(me.x_s))
    shift = -(np.asarray(me.kappa) @ a**2) / (8.0 * omega) if nonlinear else 0.0 * omega
    w = omega + shift
    T1 = 2.0 * math.pi / w[0]
    t = np.linspace(0.25 * T1, 1.5 * T1, n_scan)
    dth = -(phi[0, :] * a * w) @ np.sin(np.outer(w, t))
    idx = np.nonzero((dth[:-1] > 0) & (dth[1:] <= 0))[0]
    if idx.size == 0:
        return float("nan")
    k = idx[0]
    return float(t[k] + (t[k + 1] - t[k]) * dth[k] / (dth[k] - dth[k + 1]))


def _peak_time_numerical(resp):
    """First maximum of theta(t) (parabola through the three samples around it) [T]."""
    t, th = np.asarray(resp.t), np.asarray(resp.theta)
    if bool(resp.collapsed):
        return float("nan")
    d = np.diff(th)
    idx = np.nonzero((d[:-1] > 0) & (d[1:] <= 0))[0]
    if idx.size == 0:
        return float("nan")
    k = idx[0] + 1
    y0, y1, y2 = th[k - 1], th[k], th[k + 1]
    den = y0 - 2 * y1 + y2
    off = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float(t[k] + off * (t[k + 1] - t[k]))


@experiment("fig-10.2", title="Peak time t_p vs step voltage V_dc: linear, first-order, numerical")
def fig_10_2(ctx):
    p = _chapter_10_params()
    T_us = float(p.time_scale) * 1e6
    V_p = float(exact_pull_in(p).voltage)
    model = LumpedMirror(p)
    rest = static_equilibrium(p, 0.0)
    x0 = np.array([float(rest.theta), float(rest.u)])
    volts = np.linspace(2.0, 0.9 * V_p, 10 if ctx.quick else 30)
    # one voltage at a time (each function compiles once for all of them)
    expand = jax.jit(lambda v, x: modal_expansion(model, v, x))
    t_lin, t_nl, t_num = [], [], []
    n_save = 1500 if ctx.quick else 4000
    for v in volts:
        eq = static_equilibrium(p, float(v))
        me = expand(jnp.asarray(float(v)), jnp.stack([eq.theta, eq.u]))
        t_lin.append(_peak_time_modal(me, x0, nonlinear=False))
        t_nl.append(_peak_time_modal(me, x0, nonlinear=True))
    t_lin, t_nl = np.array(t_lin), np.array(t_nl)
    # numerical: the lumped model from rest, one step, undamped; one t_end for all (so one
    # compilation): 1.6 x the longest linear t_p
    t_end = float(1.6 * np.nanmax(t_lin))
    for v in volts:
        resp = simulate_command(model, jnp.asarray([float(v)]), jnp.zeros((0,)), t_end=t_end,
                                n_save=n_save)
        t_num.append(_peak_time_numerical(resp))
    t_num = np.array(t_num)
    ctx.progress(f"t_p at {volts[0]:.1f} V: linear {t_lin[0]:.3f}, first order {t_nl[0]:.3f}, "
                 f"numerical {t_num[0]:.3f} T; at {volts[-1]:.2f} V: {t_lin[-1]:.3f}, "
                 f"{t_nl[-1]:.3f}, {t_num[-1]:.3f} T")

    err_lin = np.abs(t_lin - t_num) / t_num
    err_nl = np.abs(t_nl - t_num) / t_num
    bad = np.nonzero(err_lin > REL_ACCURATE)[0]
    v_thr = float(volts[bad[0]]) if bad.size else float("nan")

    plt = figure_style()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(volts, t_lin * T_us, "C0--", label="linear solution")
    ax.plot(volts, t_nl * T_us, "C1-", label="first-order nonlinear (multiple scales)")
    ax.plot(volts, t_num * T_us, "ko", ms=4, label="numerical (lumped model 7.8)")
    ax.axvline(V_LINEAR_OK, ls=":", c="gray",
               label=f"text: linear accurate for V_dc <= {V_LINEAR_OK} V")
    ax.set_xlabel("step voltage V_dc [V]")
    ax.set_ylabel("peak time t_p [us]")
    ax.set_title("Fig. 10.2: l = 45 um, alpha = 0.3, beta = 1, undamped")
    ax.legend(loc="upper left")
    ctx.savefig(fig, "fig-10.2.png")
    i_mid = int(np.argmin(np.abs(volts - V_LINEAR_OK)))
    return [
        compare("fig-10.2/linear/threshold_V", f"lowest V_dc where the linear t_p is off the "
                f"numerical one by > {REL_ACCURATE:.0%}", v_thr, V_LINEAR_OK, unit="V",
                tolerance=0.15,
                reason="the text does not state its accuracy criterion; 1 % assumed, on a "
                       f"{volts.size}-voltage grid",
                note=f"grid {volts[0]:.1f}-{volts[-1]:.2f} V (0.9 V_p); V_p = {V_p:.3f} V"),
        compare("fig-10.2/linear/max_rel_error", "max relative error of the linear t_p",
                float(np.nanmax(err_lin))),
        compare("fig-10.2/first-order/max_rel_error", "max relative error of the first-order "
                "nonlinear t_p", float(np.nanmax(err_nl))),
        compare("fig-10.2/numerical/t_p_low_us", f"numerical t_p at {volts[0]:.1f} V",
                t_num[0] * T_us, unit="us"),
        compare("fig-10.2/numerical/t_p_high_us", f"numerical t_p at {volts[-1]:.2f} V "
                "(0.9 V_p)", t_num[-1] * T_us, unit="us"),
        compare("fig-10.2/first-order/rel_error_near_12.5V", f"first-order t_p error at "
                f"{volts[i_mid]:.2f} V", float(err_nl[i_mid])),
    ]
