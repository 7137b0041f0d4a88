"""Crane models and nonlinear frequency: Fig. 2.4, the (2.15) coefficients, the xi limit.

Dissertation Chapter 2. Full model = the four-bar DAE (2.1)-(2.3) (`FourBar`); the
coefficients of (2.15) come from the Taylor expansion of the autodiff equation of motion of
the constrained double pendulum (`frequency_coefficients`), the printed closed forms are the
references; (2.28) is used with the seed's correction. kbar = 1.0 m (not in the text).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxshape.crane import (
    CraneParams, FourBar, PiecewiseConstantAcceleration, frequency_coefficients, simulate,
)
from jaxshape.crane import (
    from_rest_amplitude, measured_frequency, nonlinear_frequency, printed_coefficients,
    sway_approximation,
)
from jaxshape.numerics import sweep
from jaxshape.report import compare, experiment, figure_style

L_FIG = 17.5  # cable length of Fig. 2.4 [m]
XI_FIG = 0.1  # s^-2
XI_LIMIT_TEXT = 0.1  # "this approximation holds for xi <= 0.1 s^-2" (reference only)


def _fig_params():
    # xi = 0.1 s^-2 means fddot = 1.74 m/s^2 held indefinitely: far beyond the drive
    # limits of the 65-t crane (0.5 m/s^2, 3 m/s), so Fig. 2.4 is run without them.
    return CraneParams.full_scale(max_trolley_acceleration=math.inf,
                                  max_trolley_velocity=math.inf)


@experiment("fig-2.4", title="Sway under constant acceleration: full model vs linear and "
            "nonlinear (2.28) frequency approximations")
def fig_2_4(ctx):
    p = _fig_params()
    c = frequency_coefficients(p, L_FIG)
    acc = XI_FIG * c.k3
    t_end = 60.0 if ctx.quick else 120.0
    ts = np.linspace(0.0, t_end, 1201 if ctx.quick else 2401)
    trolley = PiecewiseConstantAcceleration([0.0], [float(acc)])
    sol = simulate(FourBar(), p, trolley, L_FIG, (0.0, t_end), saveat=ts, rtol=1e-11,
                   atol=1e-11)
    full = np.asarray(sol.sway)
    lin = np.asarray(sway_approximation(c, XI_FIG, ts, nonlinear=False))
    nl = np.asarray(sway_approximation(c, XI_FIG, ts, nonlinear=True))
    omega_sim, phi_ext = measured_frequency(p, L_FIG, XI_FIG)
    a = from_rest_amplitude(c, XI_FIG)
    omega_nl = nonlinear_frequency(c, a, XI_FIG)
    ctx.progress(f"omega: full {float(omega_sim):.6f}, (2.28) {float(omega_nl):.6f}, "
                 f"linear {float(c.omega_o):.6f} rad/s; drift {np.abs(sol.constraint_residual).max():.2e} m")

    plt = figure_style()
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    ax.plot(ts, np.degrees(full), "k-", lw=1.6, label="full four-bar model (2.2), diffrax")
    ax.plot(ts, np.degrees(nl), "C0--", lw=1.2, label="nonlinear approx. (2.27)-(2.28)")
    ax.plot(ts, np.degrees(lin), "C3:", lw=1.2, label=r"linear approx. ($\omega=\omega_o$)")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(r"sway angle $\phi$ [deg]")
    ax.set_title(r"Fig. 2.4: L = 17.5 m, R = 2.5 m, $\xi$ = 0.1 s$^{-2}$, from rest "
                 r"($\bar k$ = 1 m)")
    # below the axes: inside, it covered the sway curves
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, fontsize=8)
    ctx.savefig(fig, "fig-2.4.png")

    rows = [
        compare("fig-2.4/full/omega", "sway frequency of the full model (simulated period)",
                omega_sim, unit="rad/s", note="DoublePendulum half period; FourBar agrees"),
        compare("fig-2.4/nonlinear/omega", "nonlinear frequency (2.28), corrected", omega_nl,
                unit="rad/s"),
        compare("fig-2.4/linear/omega", "linear frequency omega_o", c.omega_o, unit="rad/s"),
        compare("fig-2.4/nonlinear/rel_frequency_error", "(2.28) relative error vs full",
                float(omega_nl / omega_sim - 1.0)),
        compare("fig-2.4/linear/rel_frequency_error", "omega_o relative error vs full",
                float(c.omega_o / omega_sim - 1.0)),
        compare("fig-2.4/nonlinear/max_sway_error", "max abs(phi_(2.27) - phi_full) over the plot",
                float(np.max(np.abs(nl - full))), unit="rad"),
        compare("fig-2.4/linear/max_sway_error", "max abs(phi_linear - phi_full) over the plot",
                float(np.max(np.abs(lin - full))), unit="rad"),
        compare("fig-2.4/full/constraint_drift", "max cable-length error of the DAE solution",
                float(np.max(np.abs(sol.constraint_residual))), unit="m"),
        compare("fig-2.4/full/extreme_sway", "extreme sway angle (first turning point)",
                phi_ext, unit="rad"),
    ]
    return rows


_C1_REASON = ("printed c1 of (2.15) is wrong beyond the seed's list (even for k1 = 1); the "
              "autodiff value is confirmed by the phi phidot^2 coefficient and by the xi^4 "
              "convergence of (2.28) against simulation")


@experiment("eq-2.15", title="Coefficients of (2.15): autodiff Taylor expansion vs the "
            "printed closed forms")
def eq_2_15(ctx):
    cases = {
        "full-scale": (CraneParams.full_scale(), 17.5),
        "full-scale-L32.5": (CraneParams.full_scale(), 32.5),
        "scale-model": (CraneParams.scale_model(), 2.0),
        "k1=0.5": (CraneParams.full_scale(spreader_spacing=2.825 / 1.5), 17.5),
    }
    rows = []
    for case, (p, L) in cases.items():
        c = frequency_coefficients(p, L)
        pr = printed_coefficients(p, L)
        pc = printed_coefficients(p, L, corrected=True)
        k1 = float(p.k1)
        ctx.progress(f"{case}: k1 = {k1:.3g}, omega_o = {float(c.omega_o):.6f}, "
                     f"c1..c4 = {float(c.c1):.6f} {float(c.c2):.6f} {float(c.c3):.6f} "
                     f"{float(c.c4):.6f}")
        unit = dict(omega_o="rad/s", c1="1", c2="1", c3="1/s^2", c4="1")
        for f in ("omega_o", "c1", "c2", "c3", "c4"):
            v, ref, corr = (float(getattr(x, f)) for x in (c, pr, pc))
            if f in ("omega_o", "c4") and abs(k1 - 1) < 1e-12:
                reason = ""
            elif f == "omega_o":
                reason = ("printed omega_o has 2 k4 where the linearisation gives 2 k1^2 k4 "
                          "(right only for k1 = 1; erratum beyond the seed's list)")
            elif f == "c1":
                reason = _C1_REASON
            elif f == "c2":
                reason = ("printed c2's 6 k4 reads 6 k1^2 k4 / k3 (seed erratum); corrected "
                          f"form gives {corr:.10g}")
            elif f == "c3":
                reason = ("printed c3 misses -48 k1 k2 k4 (seed erratum); corrected form gives "
                          f"{corr:.10g}" + ("" if abs(k1 - 1) < 1e-12 else
                                            "; for k1 != 1 it is still off"))
            else:
                reason = "printed form assumes k1 = 1"
            rows.append(compare(
                f"eq-2.15/{case}/{f}", f"{f} of (2.15), k1 = {k1:.3g}, L = {L} m", v, ref,
                unit=unit[f], tolerance=1e-9, reason=reason,
                note=f"reference = printed closed form evaluated; seed-corrected form {corr:.10g}"))
        rows.append(compare(f"eq-2.15/{case}/c1_velocity",
                            "phi phidot^2 coefficient (must equal c1)", c.c1_velocity,
                            float(c.c1), tolerance=1e-9,
                            note="reference = autodiff c1: structure check of (2.15)"))
        rows.append(compare(f"eq-2.15/{case}/unmodelled",
                            "largest coefficient of a monomial (2.15) omits", c.unmodelled))
    return rows


@experiment("sec-2.4", title="Accuracy limit of the nonlinear frequency (2.28) in xi")
def sec_2_4_xi_limit(ctx):
    p = _fig_params()
    c = frequency_coefficients(p, L_FIG)
    xis = np.geomspace(0.01, 0.3, 8 if ctx.quick else 24)
    omega_sim, _ = sweep(lambda x: measured_frequency(p, L_FIG, x), jnp.asarray(xis))
    omega_sim = np.asarray(omega_sim)
    a = from_rest_amplitude(c, xis)
    omega_nl = np.asarray(nonlinear_frequency(c, a, xis))
    err_nl = np.abs(omega_nl / omega_sim - 1.0)
    err_lin = np.abs(float(c.omega_o) / omega_sim - 1.0)

    def crossing(err, level):
        i = int(np.argmax(err > level))
        if err[i] <= level or i == 0:
            return float("nan")
        x0, x1, e0, e1 = np.log(xis[i - 1]), np.log(xis[i]), np.log(err[i - 1]), np.log(err[i])
        return float(np.exp(x0 + (np.log(level) - e0) * (x1 - x0) / (e1 - e0)))

    xi_1e3 = crossing(err_nl, 1e-3)
    xi_ratio = crossing(err_nl / err_lin, 0.1)
    slope = np.polyfit(np.log(xis[:4]), np.log(err_nl[:4]), 1)[0]
    ctx.progress(f"xi(err 1e-3) = {xi_1e3:.4f}, xi(err > 10% of linear) = {xi_ratio:.4f}, "
                 f"small-xi slope {slope:.2f}")

    plt = figure_style()
    fig, ax = plt.subplots()
    ax.loglog(xis, err_nl, "C0o-", label="nonlinear (2.28), corrected")
    ax.loglog(xis, err_lin, "C3s-", label=r"linear $\omega_o$")
    ax.axhline(1e-3, color="0.5", ls=":", lw=1)
    ax.axvline(XI_LIMIT_TEXT, color="k", ls="--", lw=1, label=r"text: holds for $\xi \leq$ 0.1")
    ax.set_xlabel(r"normalised trolley acceleration $\xi = \ddot f / k_3$ [s$^{-2}$]")
    ax.set_ylabel("relative frequency error vs full model [1]")
    ax.set_title("L = 17.5 m, full-scale crane, from rest")
    ax.legend()
    ctx.savefig(fig, "sec-2.4-xi-limit.png")

    note = ("full model frequency from the simulated half period (DoublePendulum = four-bar "
            "in one coordinate); sweep over 0.01-0.3 s^-2")
    return [
        compare("sec-2.4/xi-limit/xi_err_1e-3", "xi where (2.28)'s frequency error reaches 0.1 %",
                xi_1e3, XI_LIMIT_TEXT, unit="1/s^2", tolerance=0.3,
                reason="the text states no error criterion; 0.1 % is ours", note=note),
        compare("sec-2.4/xi-limit/xi_ratio_0.1",
                "xi where (2.28)'s error reaches 10 % of the linear approximation's error",
                xi_ratio, XI_LIMIT_TEXT, unit="1/s^2", tolerance=0.3,
                reason="the text states no error criterion; this one is ours", note=note),
        compare("sec-2.4/xi-limit/err_at_0.1", "(2.28) relative frequency error at xi = 0.1",
                float(np.interp(np.log(0.1), np.log(xis), err_nl))),
        compare("sec-2.4/xi-limit/small_xi_slope", "d log(err) / d log(xi) for small xi "
                "(4 = (2.28) is exact to its order)", slope, 4.0, tolerance=0.1,
                reason="higher-order terms already visible at the smallest xi"),
    ]
