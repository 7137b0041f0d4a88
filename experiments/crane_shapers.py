"""Crane input shaping: Figs. 3.3-3.5, Table 3.1, Figs. 3.12-3.16, Figs. 4.3-4.4 (in
simulation), the linear shaper catalogue and the gradient-optimised / robust shapers.

Dissertation Sections 3.1, 3.3 and 4.2 (issue 7). Every simulation is the four-bar DAE
(2.1)-(2.3) (`FourBar`) unless the figure is about the simplified model (Fig. 3.3:
`DoublePendulum`). "Sway" in mm is the horizontal offset of the payload CG from the
trolley midpoint (the quantity whose after-acceleration value the DS design drives to zero).

Assumptions where the text is silent (also in the report notes):
- Table 3.1 / Figs. 3.14-3.16 hoist profile: 0.75 m/s^2 to 1.5 m/s, trapezoidal; the hoist
  starts at t = 0 and the trolley at t = 2 s ("after the hoist acceleration is concluded in
  the first two seconds"); Fig. 3.16 lowers 5 m right after the 15 m hoist; Table 3.1's and
  the figures' L are CG depths (cable vertical height + R).
- Figs. 3.3-3.5: L = 17.5 m is the cable length, n = 1 (tau_s = 8 s), a_max = 2 m/s^2
  (xi <= 0.1 s^-2 binds), v_max unbounded (the text's SS example ignores it).
- Figs. 3.12-3.13: L = 32.5 m CG depth, a = 1 m/s^2, v = 3 m/s.
- Figs. 4.3-4.4 (scale model, Table 4.1 limits): trolley and hoist start together at t = 0;
  the 1.5 m hoist moves are triangular at 0.5 m/s^2 (1 m/s is not reached); Fig. 4.4
  lowers right after it hoists.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxshape.crane as sh
from jaxshape.crane import ShaperOptimizer, optimize_shaper, robust_samples
from jaxshape.crane import DoublePendulum, FourBar
from jaxshape.crane import CraneParams
from jaxshape.crane import PiecewiseConstantAcceleration
from jaxshape.crane import simulate
from jaxshape.report import HELD_OUT, compare, experiment, figure_style

# Dissertation values: references only.
TABLE_3_1 = {
    "35-20": (2.5762, 3.6751, 3.9538, 7.3777),
    "20-20": (3.0000, 3.1859, 3.3717, 6.3717),
    "20-25": HELD_OUT,
    "20-35": HELD_OUT,
}
FIG_3_14_16 = {  # total time [s], sway after acceleration [m], residual [m]
    "fig-3.14": (25.6, 0.0122, 0.0154),
    "fig-3.15": (26.3, 0.0125, 0.0114),
    "fig-3.16": (28.0, 0.0154, 0.025),
}
NT, NH, NSAVE = 20, 8, 1200  # padded switch counts and output samples: one compilation
_EXACT = sh.DoubleStep(method="exact")  # switching times that zero the linear model's residual
_EXACT_FB = sh.DoubleStep(method="exact", frequency="four-bar")  # ... with omega_o of (2.15)

_TABLE_REASON = (
    "(3.21)-(3.47) with the seed's errata and the stated hoist profile give these times; "
    "no constant-speed hoist plan and neither exponent sign reproduces the printed row "
    "(least-squares over start length and hoist speed leaves >1e-2 s), so the printed row "
    "was computed with a profile or a variant of (3.31)-(3.47) the text does not state")


def _pad(prof: PiecewiseConstantAcceleration, n: int) -> PiecewiseConstantAcceleration:
    """Append zero-jump switches at the last switching time (same motion, fixed shape)."""
    k = prof.switch_times.shape[0]
    if k > n:
        raise ValueError(f"profile has {k} switches > {n}")
    t = jnp.concatenate([prof.switch_times, jnp.full((n - k,), prof.switch_times[-1])])
    lv = jnp.concatenate([prof.levels, jnp.full((n - k,), prof.levels[-1])])
    return PiecewiseConstantAcceleration(t, lv, prof.initial_position, prof.initial_velocity,
                                         prof.start_time)


def _run(params, trolley, hoist, t_end, model=None, check=False):
    model = FourBar() if model is None else model
    ts = jnp.linspace(0.0, t_end, NSAVE)
    sol = simulate(model, params, _pad(trolley, NT), _pad(hoist.profile, NH), (0.0, t_end),
                   saveat=ts, rtol=1e-9, atol=1e-9, check_limits=check)
    return np.asarray(ts), np.asarray(sol.payload_offset[:, 0]), sol


def _metrics(ts, x, accel_end, decel_start, stop):
    mid = (ts > accel_end) & (ts < decel_start)
    return dict(after=float(np.max(np.abs(x[mid]))) if mid.any() else float("nan"),
                residual=float(np.max(np.abs(x[ts >= stop]))),
                transient=float(np.max(np.abs(x))),
                within5=float(np.max(np.abs(x[ts >= stop + 5.0]))))


def _padded(plan):
    """The same hoist plan with NH switches (all plans then share compiled code)."""
    return eqx.tree_at(lambda h: h.profile, plan, _pad(plan.profile, NH))


def _full():
    return CraneParams.full_scale()


def _hoist_plan(p, depths, acc=0.75, vel=1.5):
    L = [float(p.cable_length_for_cg_depth(d)) for d in depths]
    return _padded(sh.HoistPlan.moves(p, L[0], L[1:], max_acceleration=acc, max_velocity=vel))


# ====================================================================== Figs 3.3-3.5
_SS_LIMITS = sh.TrolleyLimits(2.0, 100.0, 8.0)
_L_SS = 17.5


@experiment("fig-3.3", title="SS shaper (LDP vs NDP) on the simplified model, L = 17.5 m")
def fig_3_3(ctx):
    p = _full()
    plan = _padded(sh.HoistPlan.constant(p, _L_SS))
    plt = figure_style()
    fig, ax = plt.subplots(2, 1, figsize=(7, 5.5))
    rows = []
    refs = {"LDP": 0.10, "NDP": 0.0}
    for v in ("LDP", "NDP"):
        c = sh.SingleStep(v).command(p, 50.0, plan, _SS_LIMITS)
        te = float(c.end_time)
        ts, _, sol = _run(p, c.trolley, plan, te + 30.0, model=DoublePendulum())
        phi = np.asarray(sol.sway)
        # sway displacement of the CG, from the DoublePendulum's exact CG position
        x = np.asarray(sol.payload_offset[:, 0])
        m = _metrics(ts, x, 0, 0, te)
        ax[0].plot(ts, np.asarray(c.trolley.acceleration(jnp.asarray(ts))), label=v)
        ax[1].plot(ts, 100 * x, label=v)
        rows += [compare(f"fig-3.3/{v}/residual_m", f"SS-{v} residual sway amplitude",
                         m["residual"], refs[v] if v == "LDP" else None, unit="m",
                         tolerance=0.5,
                         reason="the text gives only 'approximately 10 cm' (read off a plot)",
                         note="DoublePendulum model; max |CG offset| after the stop; n = 1"),
                 compare(f"fig-3.3/{v}/acceleration", "shaped acceleration f''",
                         c.switching_times[4], unit="m/s^2"),
                 compare(f"fig-3.3/{v}/t3", "end of the deceleration t_3", te, unit="s")]
        ctx.progress(f"{v}: f'' = {float(c.switching_times[4]):.4f} m/s^2, residual "
                     f"{1e3 * m['residual']:.2f} mm")
        del phi
    rows.append(compare("fig-3.3/NDP/residual_mm_text", "NDP residual (text: 'almost zero')",
                        rows[3].value * 1e3, unit="mm"))
    ax[0].set_ylabel("trolley acceleration [m/s$^2$]")
    ax[0].set_xlabel("time [s]")
    ax[1].set_ylabel("payload sway [cm]")
    ax[1].set_xlabel("time [s]")
    ax[1].axhline(10, ls=":", c="gray", label="text: ~10 cm (LDP)")
    ax[1].axhline(-10, ls=":", c="gray")
    for a in ax:
        a.legend()
    ctx.savefig(fig, "fig-3.3.png")
    return rows


@experiment("fig-3.4", title="SS shapers NSP / LDP / NDP on the four-bar model, L = 17.5 m")
def fig_3_4(ctx):
    p = _full()
    plan = _padded(sh.HoistPlan.constant(p, _L_SS))
    plt = figure_style()
    fig, ax = plt.subplots(2, 1, figsize=(7, 5.5))
    rows = []
    for v in ("NSP", "LDP", "NDP"):
        c = sh.SingleStep(v).command(p, 50.0, plan, _SS_LIMITS)
        te = float(c.end_time)
        ts, x, _ = _run(p, c.trolley, plan, te + 30.0)
        m = _metrics(ts, x, 0, 0, te)
        ax[0].plot(ts, np.asarray(c.trolley.acceleration(jnp.asarray(ts))), label=v)
        ax[1].plot(ts, 100 * x, label=v)
        rows += [compare(f"fig-3.4/{v}/residual_m", f"SS-{v} residual sway, four-bar",
                         m["residual"], unit="m"),
                 compare(f"fig-3.4/{v}/transient_m", f"SS-{v} max sway", m["transient"],
                         unit="m")]
        if v == "NSP":
            rows.append(compare("fig-3.4/NSP/residual_over_transient",
                                "NSP residual / transient (text: residual larger than the "
                                "transient)", m["residual"] / m["transient"]))
        ctx.progress(f"{v}: residual {1e3 * m['residual']:.1f} mm")
    ax[0].set_ylabel("trolley acceleration [m/s$^2$]")
    ax[0].set_xlabel("time [s]")
    ax[1].set_ylabel("payload sway [cm]")
    ax[1].set_xlabel("time [s]")
    for a in ax:
        a.legend()
    ctx.savefig(fig, "fig-3.4.png")
    return rows


@experiment("fig-3.5", title="SS-NDP sensitivity to the cable length (four-bar)")
def fig_3_5(ctx):
    p = _full()
    c = sh.SingleStep("NDP").command(p, 50.0, _padded(sh.HoistPlan.constant(p, _L_SS)),
                                     _SS_LIMITS)
    te = float(c.end_time)
    dls = [-1.0, -0.5, 0.0, 0.5, 1.0]
    plt = figure_style()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    rows = []
    for dl in dls:
        plan = _padded(sh.HoistPlan.constant(p, _L_SS + dl))
        ts, x, _ = _run(p, c.trolley, plan, te + 30.0)
        m = _metrics(ts, x, 0, 0, te)
        ax.plot(ts, 100 * x, label=f"L = {_L_SS + dl:g} m")
        rows.append(compare(f"fig-3.5/dL={dl:+g}/residual_m",
                            f"NDP (designed for 17.5 m) residual, cable {dl:+g} m", m["residual"],
                            unit="m"))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("payload sway [cm]")
    ax.legend()
    ctx.savefig(fig, "fig-3.5.png")
    return rows


# ====================================================================== Table 3.1
def _table_case(key):
    a, b = (float(x) for x in key.split("-"))
    return a, b


@experiment("table-3.1", title="DS switching times for hoisting from L_i to L_f")
def table_3_1(ctx):
    p = _full()
    lim = sh.TrolleyLimits.of(p)
    rows = []
    names = ("t_a1", "t_o", "t_c1", "t_a2")
    for key, ref in TABLE_3_1.items():
        a, b = _table_case(key)
        plan = _hoist_plan(p, [a, b])
        c = sh.DoubleStep().command(p, 50.0, plan, lim, start=2.0)
        z = np.asarray(c.switching_times)
        ctx.progress(f"{key}: {np.round(z[:4], 4).tolist()}")
        for i, nm in enumerate(names):
            r = ref if isinstance(ref, str) else ref[i]
            rows.append(compare(f"table-3.1/{key}/{nm}", f"DS {nm}, CG depth {a:g} -> {b:g} m",
                                z[i], r, unit="s", tolerance=1e-4 if key == "20-20" else 1e-4,
                                reason=_TABLE_REASON if key == "35-20" else "see note",
                                note="hoist 0.75 m/s^2 to 1.5 m/s from t = 0, trolley from "
                                     "t = 2 s (times relative to the trolley start); "
                                     "a = 0.5 m/s^2, v = 3 m/s, kbar = 1.0 m"))
        rows += _table_exact(ctx, p, lim, plan, key, ref, z)
        if key == "35-20":
            cp = sh.DoubleStep(printed_signs=True).command(p, 50.0, plan, lim, start=2.0)
            rows.append(compare("table-3.1/35-20/t_a1_printed_signs",
                                "t_a1 with the printed exponent signs of (3.31)-(3.35)",
                                cp.switching_times[0], ref[0], unit="s", tolerance=1e-4,
                                reason="the printed signs are further off (seed erratum)"))
            cw = sh.DoubleStep(wkb_amplitude=True).command(p, 50.0, plan, lim, start=2.0)
            rows.append(compare("table-3.1/35-20/t_a1_wkb",
                                "t_a1 with the WKB q^(-1/4) amplitude factor (beyond the text)",
                                cw.switching_times[0], ref[0], unit="s", tolerance=1e-4,
                                reason="the text drops q^(-1/4); including it overshoots the "
                                       "printed value on the other side"))
            rows += _table_alternatives(p, lim, plan, a, b, z, np.asarray(ref))
    return rows


_TABLE_VERDICT = 0.005  # [s]: a set of times "explains" a printed row within this


def _stage_sway(p, plan, zz, t0=2.0, a=0.5, coast=12.0):
    """Four-bar sway after ONE DS acceleration stage (times zz relative to t0), trolley then
    coasting: max |payload offset| [m] over `coast` s after t0 + t_a2 (what Table 3.1's
    times are for: zero oscillation at the end of the acceleration stage)."""
    prof = PiecewiseConstantAcceleration(
        jnp.asarray([t0, t0 + zz[0], t0 + zz[2], t0 + zz[3]]), jnp.asarray([a, 0, a, 0.0]),
        start_time=t0)
    end = t0 + float(zz[3])
    ts, x, _ = _run(p, prof, plan, end + coast)
    return float(np.max(np.abs(x[ts >= end])))


def _table_exact(ctx, p, lim, plan, key, ref, z):
    """Table 3.1 row by the exact DS beside the approximate (3.45)-(3.47) and (for 35->20)
    its printed-sign and WKB variants: per time its difference from the printed value
    (verdict within 0.005 s), the max difference per set of times, and the four-bar sway
    each set leaves after the acceleration stage."""
    names = ("t_a1", "t_o", "t_c1", "t_a2")
    held = isinstance(ref, str)
    ze = np.asarray(_EXACT.command(p, 50.0, plan, lim, start=2.0).switching_times)
    rows = []
    why = ("the exact linear solution differs from the printed time by more than 0.005 s: "
           "the printed row is not the linear model's exact DS")
    for i, nm in enumerate(names):
        r = ref if held else ref[i]
        rows.append(compare(f"table-3.1/{key}/exact/{nm}",
                            f"exact DS {nm} (zero residual of the linear model (3.21)-(3.22))",
                            ze[i], r, unit="s",
                            tolerance=None if held else _TABLE_VERDICT / abs(r), reason=why,
                            note=("" if held else f"exact - printed = {ze[i] - r:+.4f} s; ")
                            + f"approximate (3.45)-(3.47): {z[i]:.4f} s"))
    sets = {"approximate": z[:4], "exact": ze[:4],
            "exact-fourbar": np.asarray(_EXACT_FB.command(p, 50.0, plan, lim,
                                                          start=2.0).switching_times)[:4]}
    if key == "35-20":
        for tag, kw in (("printed-signs", {"printed_signs": True}),
                        ("wkb", {"wkb_amplitude": True})):
            sets[tag] = np.asarray(sh.DoubleStep(**kw).command(
                p, 50.0, plan, lim, start=2.0).switching_times)[:4]
        sets["printed"] = np.asarray(ref)
    for tag, zz in sets.items():
        if not held and tag != "printed":
            err = float(np.max(np.abs(zz - np.asarray(ref))))
            rows.append(compare(
                f"table-3.1/{key}/{tag}/max_abs_error_s",
                f"max |t - printed| over t_a1..t_a2 ({tag} DS)", err, unit="s",
                note=f"explains the printed row within {_TABLE_VERDICT} s: "
                     f"{err <= _TABLE_VERDICT}; times " + ", ".join(f"{t:.4f}" for t in zz)))
        sway = _stage_sway(p, plan, zz)
        rows.append(compare(f"table-3.1/{key}/{tag}/fourbar_sway_after_stage_mm",
                            f"four-bar sway after the acceleration stage with the {tag} times",
                            1e3 * sway, unit="mm",
                            note="trolley coasting at v_max for 12 s after t_a2"))
        ctx.progress(f"{key} {tag}: {np.round(zz, 4).tolist()}, four-bar {1e3 * sway:.2f} mm")
    return rows


def _table_alternatives(p, lim, plan, a, b, z, ref):
    """Diagnosis of the 35->20 row: the max |error| of (t_a1, t_o, t_c1, t_a2) for the hoist
    assumptions the text leaves open. (An off-repo scan, /tmp/S/fit.py in the issue-7 report,
    also froze omega and mu per step or per stage, dropped the l'' term of (3.22) and read l
    as the cable length or the CG depth: every variant is further off than the adopted one.)"""
    alts = {
        "adopted (CG depth, trolley at t = 2 s)": ("adopted", z),
        "trolley and hoist start together": (
            "trolley-with-hoist",
            sh.DoubleStep().command(p, 50.0, plan, lim, start=0.0).switching_times),
        "35 and 20 m read as cable lengths": (
            "L-is-cable-length",
            sh.DoubleStep().command(p, 50.0, _padded(sh.HoistPlan.moves(
                p, a, [b], max_acceleration=0.75, max_velocity=1.5)), lim,
                start=2.0).switching_times),
    }
    rows = []
    for what, (tag, zz) in alts.items():
        zz = np.asarray(zz)[:4]
        rows.append(compare(f"table-3.1/35-20/alt-{tag}/max_abs_error_s",
                            f"max |t - printed| over t_a1..t_a2: {what}",
                            float(np.max(np.abs(zz - ref))), unit="s",
                            note="times " + ", ".join(f"{t:.4f}" for t in zz)))
    return rows


# ====================================================================== Figs 3.12-3.13
@experiment("fig-3.12", title="DS shaper, fixed length L = 32.5 m, a = 1 m/s^2 (Figs 3.12-3.13)")
def fig_3_12(ctx):
    p = _full()
    lim = sh.TrolleyLimits(1.0, 3.0)
    plan = _hoist_plan(p, [32.5, 32.5])
    plt = figure_style()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    rows = []
    for freq in ("linear", "nonlinear"):
        c = sh.DoubleStep(frequency=freq).command(p, 50.0, plan, lim)
        z = np.asarray(c.switching_times)
        te = float(c.end_time)
        ts, x, sol = _run(p, c.trolley, plan, te + 30.0)
        m = _metrics(ts, x, z[3], z[4], te)
        ax[0].plot(1e3 * np.asarray(sol.sway), 1e3 * np.asarray(sol.sway_rate), lw=0.8,
                   label=freq)
        ax[1].plot(ts, 1e3 * x, label=freq)
        rows += [compare(f"fig-3.13/{freq}/residual_m", f"DS ({freq} frequency) residual",
                         m["residual"], unit="m"),
                 compare(f"fig-3.12/{freq}/t_a1", "t_a1", z[0], unit="s"),
                 compare(f"fig-3.12/{freq}/total_time", "transfer time", te, unit="s")]
        ctx.progress(f"{freq}: residual {1e3 * m['residual']:.2f} mm")
    ax[0].set_xlabel("sway angle phi [mrad]")
    ax[0].set_ylabel("sway rate [mrad/s]")
    ax[1].set_xlabel("time [s]")
    ax[1].set_ylabel("payload sway [mm]")
    for a in ax:
        a.legend()
    ctx.savefig(fig, "fig-3.12.png")
    return rows


# ====================================================================== Figs 3.14-3.16
_TRANSFERS = {
    "fig-3.14": ([35.0, 20.0], "15 m hoisting"),
    "fig-3.15": ([20.0, 35.0], "15 m lowering"),
    "fig-3.16": ([35.0, 20.0, 25.0], "15 m hoisting then 5 m lowering"),
}


def _transfer(key):
    p = _full()
    depths, _ = _TRANSFERS[key]
    plan = _hoist_plan(p, depths)
    lim = sh.TrolleyLimits.of(p)
    c = sh.DoubleStep().command(p, 50.0, plan, lim, start=2.0)
    return p, plan, lim, c


def _stage_profile(z, t0, T, a=0.5):
    """The DS trolley profile of switching times z = (t_a1, t_o, t_c1, t_a2 | T | ...)."""
    tp = jnp.asarray([t0, t0 + z[0], t0 + z[2], t0 + z[3], T, T + z[5], T + z[7], T + z[8]])
    return PiecewiseConstantAcceleration(tp, jnp.asarray([a, 0, a, 0, -a, 0, -a, 0.0]),
                                         start_time=t0)


def _transfer_experiment(key):
    def run(ctx):
        p, plan, lim, c = _transfer(key)
        z = np.asarray(c.switching_times)
        te = float(c.end_time)
        ts, x, sol = _run(p, c.trolley, plan, te + 20.0, check=True)
        m = _metrics(ts, x, 2.0 + z[3], z[4], te)
        ref = FIG_3_14_16[key]
        ce = _EXACT.command(p, 50.0, plan, lim, start=2.0)
        ze = np.asarray(ce.switching_times)
        tee = float(ce.end_time)
        tse, xe, sole = _run(p, ce.trolley, plan, tee + 20.0, check=True)
        me = _metrics(tse, xe, 2.0 + ze[3], ze[4], tee)
        cf = _EXACT_FB.command(p, 50.0, plan, lim, start=2.0)
        zf = np.asarray(cf.switching_times)
        tef = float(cf.end_time)
        tsf, xf, _ = _run(p, cf.trolley, plan, tef + 20.0, check=True)
        mf = _metrics(tsf, xf, 2.0 + zf[3], zf[4], tef)
        plt = figure_style()
        fig, ax = plt.subplot_mosaic([["acc", "path"], ["sway", "phase"], ["res", "res"]],
                                     figsize=(10, 9.5), layout="constrained")
        tt = jnp.asarray(ts)
        ax["acc"].plot(ts, np.asarray(c.trolley.acceleration(tt)), label="trolley (approx. DS)")
        ax["acc"].plot(ts, np.asarray(ce.trolley.acceleration(tt)), "--",
                       label="trolley (exact DS)")
        ax["acc"].plot(ts, np.asarray(plan.profile.acceleration(tt)), label="hoist")
        ax["acc"].set_ylabel("acceleration [m/s$^2$]")
        ax["acc"].set_xlabel("time [s]")
        ax["acc"].set_title("(a) trolley and hoist acceleration", fontsize=9)
        # upper right is empty (all accelerations 0 after the stop); lower left covered
        # the hoist pulse
        ax["acc"].legend(loc="upper right", fontsize=7)
        ax["path"].plot(np.asarray(sol.payload_position[:, 0]),
                        -np.asarray(sol.payload_position[:, 1]))
        ax["path"].set_xlabel("payload x [m]")
        ax["path"].set_ylabel("payload CG height, trolley at 0 [m]")
        ax["path"].set_title("(b) motion profile (approx. DS)", fontsize=9)
        ax["sway"].plot(ts, 1e3 * x, label="approx. DS (3.45)-(3.47)")
        ax["sway"].plot(tse, 1e3 * xe, "--", label="exact DS")
        ax["sway"].set_ylabel("payload sway [mm]")
        ax["sway"].set_xlabel("time [s]")
        ax["sway"].set_title("(c) payload sway", fontsize=9)
        ax["sway"].legend(loc="upper right", fontsize=7)
        ax["phase"].plot(1e3 * np.asarray(sol.sway), 1e3 * np.asarray(sol.sway_rate), lw=0.8,
                         label="approx. DS")
        ax["phase"].plot(1e3 * np.asarray(sole.sway), 1e3 * np.asarray(sole.sway_rate), "--",
                         lw=0.8, label="exact DS")
        ax["phase"].set_xlabel("sway angle phi [mrad]")
        ax["phase"].set_ylabel("sway rate [mrad/s]")
        ax["phase"].set_title("(d) phase portrait", fontsize=9)
        ax["phase"].legend(loc="upper center", fontsize=7)  # between the two loops
        for tt_, xx_, t_end, mm_, ls, lab in (
                (ts, x, te, m, "-", "approx. DS"), (tse, xe, tee, me, "--", "exact DS (3.22)"),
                (tsf, xf, tef, mf, "-.", "exact DS, four-bar omega_o")):
            sel = tt_ >= t_end
            ax["res"].plot(tt_[sel] - t_end, 1e3 * xx_[sel], ls,
                           label=f"{lab} ({1e3 * mm_['residual']:.1f} mm)")
        ax["res"].axhline(1e3 * ref[2], ls=":", c="gray",
                          label=f"text: residual {1e3 * ref[2]:g} mm")
        ax["res"].axhline(-1e3 * ref[2], ls=":", c="gray")
        ax["res"].set_xlabel("time after the trolley stops [s]")
        ax["res"].set_ylabel("residual sway [mm]")
        ax["res"].set_title("(e) residual sway after the stop (four-bar)", fontsize=9)
        ax["res"].legend(loc="upper center", fontsize=7, ncol=4, bbox_to_anchor=(0.5, -0.18))
        ctx.savefig(fig, f"{key}.png")
        why = ("our DS times differ from the dissertation's (see table-3.1/35-20); with the "
               "printed Table 3.1 times our four-bar gives 11.3 mm after acceleration, "
               "close to the text's 12.2 mm")
        ctx.progress(f"{key}: {te:.2f} s, after accel {1e3 * m['after']:.1f} mm, residual "
                     f"{1e3 * m['residual']:.1f} mm; exact DS {tee:.2f} s, after accel "
                     f"{1e3 * me['after']:.1f} mm, residual {1e3 * me['residual']:.1f} mm")
        cw = sh.DoubleStep(wkb_amplitude=True).command(p, 50.0, plan, lim, start=2.0)
        zw = np.asarray(cw.switching_times)
        ts2, x2, _ = _run(p, cw.trolley, plan, float(cw.end_time) + 20.0)
        mw = _metrics(ts2, x2, 2.0 + zw[3], zw[4], float(cw.end_time))
        diag = []
        if key == "fig-3.14":
            # Diagnosis: the same transfer with the dissertation's printed Table 3.1 switching
            # times for the acceleration stage (our deceleration stage and T).
            zp = z.copy()
            zp[:4] = TABLE_3_1["35-20"]
            prof = _stage_profile(zp, 2.0, z[4])
            tp = np.asarray(prof.switch_times)
            ts3, x3, _ = _run(p, prof, plan, float(tp[-1]) + 20.0)
            m3 = _metrics(ts3, x3, float(tp[3]) + 0.5, float(tp[4]), float(tp[-1]))
            diag = [compare(f"{key}/DS-printed-times/sway_after_acceleration_m",
                            "diagnosis: sway after acceleration with the printed Table 3.1 "
                            "35->20 times", m3["after"], ref[1], unit="m", tolerance=0.3,
                            reason="see note",
                            note="the printed times are better on the four-bar than what "
                                 "(3.45)-(3.47) give: the text's design used something unstated"),
                    compare(f"{key}/DS-printed-times/residual_mm",
                            "diagnosis: residual after the stop, printed Table 3.1 35->20 times "
                            "for the acceleration stage, approx. DS deceleration stage",
                            1e3 * m3["residual"], 1e3 * ref[2], unit="mm", tolerance=0.3,
                            reason="the deceleration stage is the approximate DS's",
                            note=f"transfer time {float(tp[-1]):.3f} s")]
        exact_note = (f"exact DS (DoubleStep(method='exact')): switching times zero the "
                      f"linear model's residual; four-bar residual {1e3 * me['residual']:.2f} mm"
                      f" vs the text's {1e3 * ref[2]:g} mm: at most the text's = "
                      f"{me['residual'] <= ref[2]}")
        exact = [
            compare(f"{key}/exact-ds/residual_mm", "exact DS: max residual sway after the stop",
                    1e3 * me["residual"], 1e3 * ref[2], unit="mm", tolerance=0.3,
                    reason=("smaller than the text's: the exact design cancels the linear "
                            "model's residual, what is left is the four-bar's nonlinearity"
                            if me["residual"] <= ref[2] else "larger than the text's"),
                    note=exact_note),
            compare(f"{key}/exact-ds/sway_after_acceleration_mm",
                    "exact DS: max sway after the acceleration stage", 1e3 * me["after"],
                    1e3 * ref[1], unit="mm", tolerance=0.3,
                    reason=("smaller than the text's (see residual_mm)"
                            if me["after"] <= ref[1] else "larger than the text's")),
            compare(f"{key}/exact-ds/total_time", "exact DS: transfer time", tee, ref[0],
                    unit="s", tolerance=0.02, reason="see note"),
            compare(f"{key}/exact-ds/t_a1", "exact DS t_a1 (trolley-relative)", ze[0], unit="s"),
            compare(f"{key}/exact-ds-fourbar/residual_mm",
                    "exact DS with the four-bar's omega_o (2.15): max residual after the stop",
                    1e3 * mf["residual"], 1e3 * ref[2], unit="mm", tolerance=0.3,
                    reason=("smaller than the text's: (3.22)'s l ~ L drops the 2 k_4 term of "
                            "(2.15) (omega_o 0.14 % low at 17.5 m), the rest is nonlinearity"
                            if mf["residual"] <= ref[2] else "larger than the text's"),
                    note=f"at most the text's = {mf['residual'] <= ref[2]}; transfer time "
                         f"{tef:.3f} s; DoubleStep(method='exact', frequency='four-bar')"),
            compare(f"{key}/exact-ds-fourbar/sway_after_acceleration_mm",
                    "exact DS with the four-bar's omega_o: max sway after the accel. stage",
                    1e3 * mf["after"], 1e3 * ref[1], unit="mm", tolerance=0.3,
                    reason=("smaller than the text's" if mf["after"] <= ref[1]
                            else "larger than the text's")),
            compare(f"{key}/DS/residual_mm", "approx. DS: max residual sway after the stop",
                    1e3 * m["residual"], 1e3 * ref[2], unit="mm", tolerance=0.3, reason=why),
        ]
        return diag + exact + [
            compare(f"{key}/DS-wkb/sway_after_acceleration_m",
                    "DS with the WKB amplitude factor: sway after the accel. stage", mw["after"],
                    unit="m"),
            compare(f"{key}/DS-wkb/residual_m", "DS with the WKB amplitude factor: residual",
                    mw["residual"], unit="m"),
            compare(f"{key}/DS/total_time", "transfer time", te, ref[0], unit="s",
                    tolerance=0.02, reason="see note"),
            compare(f"{key}/DS/sway_after_acceleration_m", "max sway after the accel. stage",
                    m["after"], ref[1], unit="m", tolerance=0.3, reason=why),
            compare(f"{key}/DS/residual_m", "max residual sway after the stop", m["residual"],
                    ref[2], unit="m", tolerance=0.3, reason=why),
            compare(f"{key}/DS/t_a1", "DS t_a1 (trolley-relative)", z[0], unit="s"),
        ]

    run.__name__ = key.replace("-", "_").replace(".", "_")
    return run


for _key, (_d, _title) in _TRANSFERS.items():
    experiment(_key, title=f"DS transfer, 50 m with {_title} (four-bar)")(
        _transfer_experiment(_key))


# ====================================================================== Figs 4.3-4.4
_SCALE = {
    "fig-4.3": ([2.0, 3.5], 8.4, 0.0045, "5 m transfer with 1.5 m lowering"),
    "fig-4.4": ([3.5, 2.0, 3.5], 9.2, 0.0045, "5 m transfer, 1.5 m hoisting then lowering"),
}


@experiment("fig-4.3", title="Scale-model automated transfers, Figs 4.3-4.4 (simulation)")
def fig_4_3(ctx):
    p = CraneParams.scale_model()
    lim = sh.TrolleyLimits.of(p)
    rows = []
    plt = figure_style()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for i, (key, (depths, t_ref, r_ref, title)) in enumerate(_SCALE.items()):
        plan = _hoist_plan(p, depths, acc=0.5, vel=1.0)
        c = sh.DoubleStep().command(p, 5.0, plan, lim, start=0.0)
        z = np.asarray(c.switching_times)
        te = float(c.end_time)
        ts, x, _ = _run(p, c.trolley, plan, te + 8.0, check=True)
        m = _metrics(ts, x, z[3], z[4], te)
        ax[i].plot(ts, 1e3 * x)
        ax[i].axhline(4.5, ls=":", c="gray", label="text: < 4.5 mm (experiment)")
        ax[i].axhline(-4.5, ls=":", c="gray")
        ax[i].set_title(title, fontsize=9)
        ax[i].set_xlabel("time [s]")
        ax[i].set_ylabel("payload sway [mm]")
        ax[i].legend()
        rows += [
            compare(f"{key}/DS/total_time", "transfer time (simulation)", te, t_ref, unit="s",
                    tolerance=0.05, reason="the experiment's time includes its own hoist/trolley "
                    "timing (not stated) and drive dynamics; our hoist and trolley start together"),
            compare(f"{key}/DS/residual_m", "max residual sway (simulation; experiment < 4.5 mm)",
                    m["residual"], unit="m",
                    note=f"below the experiment's bound: {m['residual'] < r_ref}"),
            compare(f"{key}/DS/sway_after_acceleration_m", "max sway after the accel. stage",
                    m["after"], unit="m"),
        ]
        ctx.progress(f"{key}: {te:.2f} s, residual {1e3 * m['residual']:.2f} mm")
    ctx.savefig(fig, "fig-4.3-4.4.png")
    return rows


# ====================================================================== catalogue
_PUBLISHED_HALF_BAND = {"ZV": 0.05, "ZVD": 0.15, "EI": 0.20, "2-hump EI": 0.35}


@experiment("catalogue", title="Linear shaper catalogue: sensitivity, 5 % bands, on the crane")
def catalogue(ctx):
    rows = []
    plt = figure_style()
    fig, ax = plt.subplots(figsize=(8, 4))
    r = np.linspace(0.4, 1.6, 1201)
    for name, s in sh.CATALOGUE.items():
        V = np.asarray(sh.residual_vibration(s, 1.0, jnp.asarray(r)))
        ax.plot(r, 100 * V, label=name)
        lo, hi = sh.insensitivity_band(s)
        half = 0.5 * (hi - lo)
        A, t = s.impulses(2 * np.pi)
        rows += [compare(f"catalogue/robustness/{name}/band_lo", "5 % band lower edge "
                         "omega/omega_design", lo),
                 compare(f"catalogue/robustness/{name}/band_hi", "5 % band upper edge", hi),
                 compare(f"catalogue/robustness/{name}/half_width", "5 % band half-width",
                         half, _PUBLISHED_HALF_BAND.get(name), tolerance=0.12,
                         reason="the exact ZV band is |cos(pi r/2)| <= 0.05: +-3.2 % "
                                "(Singhose's I_5% = 0.064); the issue's '+-5 %' is loose"),
                 compare(f"catalogue/robustness/{name}/duration", "shaper duration",
                         float(t[-1]), unit="T")]
    ax.axhline(5, ls=":", c="k", label="5 %")
    ax.set_xlabel("actual / design frequency [1]")
    ax.set_ylabel("residual vibration [% of unshaped]")
    ax.set_ylim(0, 60)
    # beside the axes: inside, it covered the curves (they fill the whole panel)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    ctx.savefig(fig, "catalogue-sensitivity.png")

    # on the crane: fixed 20 m CG depth, and the 35 -> 20 hoisting transfer
    p = _full()
    lim = sh.TrolleyLimits.of(p)
    for case, depths, start in (("fixed-20", [20.0, 20.0], 2.0), ("hoist-35-20", [35.0, 20.0], 2.0)):
        plan = _hoist_plan(p, depths)
        cmds = {n: sh.Convolved(s).command(p, 50.0, plan, lim, start=start)
                for n, s in sh.CATALOGUE.items()}
        cmds["DS"] = sh.DoubleStep().command(p, 50.0, plan, lim, start=start)
        bt, bj = sh.rigid_body_command(50.0, lim, start)
        rb = PiecewiseConstantAcceleration(bt, jnp.cumsum(bj), start_time=start)
        for n, c in list(cmds.items()) + [("rigid-body", None)]:
            prof = rb if c is None else c.trolley
            te = float(prof.switch_times[-1])
            ts, x, _ = _run(p, prof, plan, te + 20.0)
            m = _metrics(ts, x, 0, 0, te)
            rows += [compare(f"catalogue/crane-{case}/{n}/residual_m",
                             f"{n}: residual sway on the four-bar ({case})", m["residual"],
                             unit="m"),
                     compare(f"catalogue/crane-{case}/{n}/total_time", f"{n}: transfer time",
                             te, unit="s")]
        ctx.progress(f"crane {case}: done")
    return rows


# ====================================================================== optimised shapers
def _steps(ctx, normal, quick=None):
    return (max(4, normal // 4) if quick is None else quick) if ctx.quick else normal


def _rigid(lim, start):
    bt, bj = sh.rigid_body_command(50.0, lim, start)
    return PiecewiseConstantAcceleration(bt, jnp.cumsum(bj), start_time=start)


def _every(ctx, k=10):
    """The progress convention's callable, a status line to ``ctx`` every ``k`` steps."""
    def progress(done, total, message):
        if done % k == 1 or done == total:
            ctx.progress(f"{done}/{total}: {message}")
    return progress


def _cost(res, which):
    h = res.history
    return h[0]["loss"] if which == "initial" else min(x["loss"] for x in h)


@experiment("design", title="Shapers optimised through the four-bar DAE vs DS and rigid body")
def design(ctx):
    """Per transfer, all from the DS shaper and on the same cost
    J = (r / r_DS)^2 + 0.02 t_end / t_DS (DS: J = 1.02):
    "optimized": switching intervals by Levenberg-Marquardt (forward-mode Jacobian through
    diffrax); "adam-times": intervals by Adam (cosine-decayed rate); "adam-levels": intervals
    AND the four step levels by projected Adam (levels kept in [0.25, 1] a_max), same steps
    and rate: the gain from freeing the levels is adam-levels vs adam-times."""
    rows = []
    n_adam = _steps(ctx, 40, 4)
    for key in _TRANSFERS:
        p, plan, lim, c = _transfer(key)
        res = optimize_shaper(p, 50.0, plan, lim, start=2.0, progress=_every(ctx),
                              optimizer=ShaperOptimizer(steps=_steps(ctx, 25, 6)))
        res_t = optimize_shaper(p, 50.0, plan, lim, start=2.0, progress=_every(ctx),
                                optimizer=ShaperOptimizer("adam", steps=n_adam))
        res_lv = optimize_shaper(p, 50.0, plan, lim, start=2.0, progress=_every(ctx),
                                 optimizer=ShaperOptimizer(levels=True, steps=n_adam))
        rb = _rigid(lim, 2.0)
        runs = {"optimized": res.profile, "adam-times": res_t.profile,
                "adam-levels": res_lv.profile, "DS": c.trolley, "rigid-body": rb}
        ms = {}
        for nm, prof in runs.items():
            zt = np.asarray(prof.switch_times)
            te = float(zt[-1])
            ts, x, _ = _run(p, prof, plan, te + 20.0)
            ms[nm] = m = (_metrics(ts, x, 0, 0, te) if nm == "rigid-body"
                          else _metrics(ts, x, zt[3], zt[4], te))
            rows += [compare(f"design/{key}/{nm}/residual_m", f"{nm}: residual sway",
                             m["residual"], unit="m"),
                     compare(f"design/{key}/{nm}/total_time", f"{nm}: transfer time", te,
                             unit="s")]
        lv = np.asarray(res_lv.design.levels)
        rows += [compare(f"design/{key}/optimized/lm_steps", "Levenberg-Marquardt iterations",
                         res.num_steps),
                 compare(f"design/{key}/optimized/cost", "J at the LM optimum (DS: 1.02; "
                         "the time term alone is about 0.02)", _cost(res, "best"))]
        for nm, r in (("adam-times", res_t), ("adam-levels", res_lv)):
            rows.append(compare(f"design/{key}/{nm}/cost", f"best J seen in {n_adam} Adam "
                                "steps", _cost(r, "best")))
        rows.append(compare(f"design/{key}/adam-levels/cost_gain",
                            "relative decrease of J from freeing the levels (Adam vs Adam)",
                            1 - _cost(res_lv, "best") / _cost(res_t, "best")))
        rows += [compare(f"design/{key}/adam-levels/level_{i}", f"step level {nm} / a_max",
                         lv[i])
                 for i, nm in enumerate(("accel 1", "accel 2", "decel 1", "decel 2"))]
        ctx.progress(f"{key}: LM {ms['optimized']['residual'] * 1e3:.2f} mm / "
                     f"{float(runs['optimized'].switch_times[-1]):.3f} s; Adam "
                     f"{ms['adam-times']['residual'] * 1e3:.2f} mm, +levels "
                     f"{ms['adam-levels']['residual'] * 1e3:.2f} mm (levels "
                     f"{np.round(lv, 3).tolist()}); DS {1e3 * ms['DS']['residual']:.1f} mm; "
                     f"rigid {1e3 * ms['rigid-body']['residual']:.0f} mm")
    return rows


_INDUSTRIAL = 0.05  # +-50 mm within 5 s of the trolley stopping


@experiment("robust", title="Robust shaper over cable-length and kbar samples (answers Fig 3.5)")
def robust(ctx):
    """Robust two-step shaper: Levenberg-Marquardt on the sample-mean cost over cable
    offsets {-1, 0, +1} m x kbar {0.8, 1.2} m (6 vmapped four-bar simulations), vs DS, ZVD
    and NDP, each designed for the nominal 20 m CG depth. Residual vs cable-length error,
    and the industrial acceptance test (|sway| <= 50 mm from 5 s after the stop on)."""
    p = _full()
    lim = sh.TrolleyLimits.of(p)
    plan = _hoist_plan(p, [20.0, 20.0])
    samples = robust_samples(p, [-1.0, 0.0, 1.0], [0.8, 1.2])
    res = optimize_shaper(p, 50.0, plan, lim, start=0.0, samples=samples, progress=_every(ctx),
                          optimizer=ShaperOptimizer(steps=_steps(ctx, 30, 6), time_weight=0.01))
    robust_prof = res.profile
    ds = sh.DoubleStep().command(p, 50.0, plan, lim)
    zvd = sh.Convolved(sh.ZVD()).command(p, 50.0, plan, lim)
    ndp = sh.SingleStep("NDP").command(p, 50.0, plan, sh.TrolleyLimits(0.5, 3.0, 8.0))
    dls = np.linspace(-1.5, 1.5, 7) if not ctx.quick else np.array([-1.0, 0.0, 1.0])
    curves, c5 = {}, {}
    rows = [compare("robust/robust/lm_steps", "Levenberg-Marquardt iterations",
                    res.num_steps),
            compare("robust/robust/sample_rms_mean_m", "mean RMS residual over the 6 design "
                    "samples (DS start: see note)", float(np.mean(res.residual_rms)),
                    unit="m", note=f"initial {float(np.mean(res.initial_residual_rms)):.4g} m")]
    for name, prof in (("robust", robust_prof), ("DS", ds.trolley), ("ZVD", zvd.trolley),
                       ("NDP", ndp.trolley)):
        te = float(prof.switch_times[-1])
        out, out5 = [], []
        for dl in dls:
            pl = eqx.tree_at(lambda h: h.profile.initial_position, plan,
                             plan.profile.initial_position + dl)
            ts, x, _ = _run(p, prof, pl, te + 20.0)
            m = _metrics(ts, x, 0, 0, te)
            out.append(m["residual"])
            out5.append(m["within5"])
            if abs(dl) in (0.0, 1.0):
                rows.append(compare(f"robust/{name}/dL={dl:+g}/residual_m",
                                    f"{name}: residual with cable error {dl:+g} m",
                                    m["residual"], unit="m"))
                rows.append(compare(f"robust/{name}/dL={dl:+g}/sway_5s_after_stop_m",
                                    f"{name}: max sway from 5 s after the stop, cable error "
                                    f"{dl:+g} m (target 50 mm)", m["within5"], unit="m",
                                    note=f"meets +-50 mm: {m['within5'] <= _INDUSTRIAL}"))
            if dl == 0.0:
                rows += [compare(f"robust/{name}/total_time", f"{name}: transfer time", te,
                                 unit="s"),
                         compare(f"robust/{name}/sway_5s_after_stop_m",
                                 f"{name}: max sway from 5 s after the stop (target 50 mm)",
                                 m["within5"], unit="m",
                                 note=f"meets +-50 mm: {m['within5'] <= _INDUSTRIAL}")]
        ok = [d for d, s in zip(dls, out5) if s <= _INDUSTRIAL]
        rows.append(compare(f"robust/{name}/industrial_pass_fraction",
                            "fraction of the cable errors in [-1.5, 1.5] m meeting +-50 mm "
                            "within 5 s of the stop", len(ok) / len(dls),
                            note="passes at dL = " + ", ".join(f"{d:+g}" for d in ok)))
        curves[name], c5[name] = out, out5
        ctx.progress(f"{name}: {te:.2f} s, residual vs dL {np.round(1e3 * np.array(out), 1)}"
                     f" mm; 5 s after stop {np.round(1e3 * np.array(out5), 1)} mm")
    plt = figure_style()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.4))
    for name in curves:
        ax[0].semilogy(dls, 1e3 * np.array(curves[name]), "o-", label=name)
        ax[1].semilogy(dls, 1e3 * np.array(c5[name]), "o-", label=name)
    for a_ in ax:
        a_.axhline(50, ls=":", c="k", label="industrial +-50 mm")
        a_.set_xlabel("cable length error [m]")
    ax[0].set_ylabel("max residual sway after the stop [mm]")
    ax[1].set_ylabel("max sway from 5 s after the stop [mm]")
    # one legend for both panels, below them (inside, it covered the ZVD points)
    fig.legend(*ax[0].get_legend_handles_labels(), loc="outside lower center", ncol=5,
               fontsize=8)
    fig.suptitle("CG depth 20 m, S = 50 m (robust: L +-1 m, kbar 0.8/1.2 m)", fontsize=9)
    ctx.savefig(fig, "robust-sensitivity.png")
    return rows
