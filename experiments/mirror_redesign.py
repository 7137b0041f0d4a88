"""Section 9.3: redesign of the microscanner to avoid the 2:1 internal resonance
(Figs 9.11-9.14), and the gradient redesign with its Pareto front (beyond the text).

Frequencies: lumped model (7.8) linearised about the exact statics (6.8); equilibria:
exact statics. "Increase" rows are (design - original) / original in percent.
"""

import numpy as np

from jaxshape.mirror import (LumpedMirror, MirrorParams, equilibrium_branches, exact_pull_in,
                             frequency_curve, frequency_sweep, galerkin_model,
                             optimize_design, rom_pull_in)
from jaxshape.report import HELD_OUT, compare, experiment, figure_style

ORIGINAL = dict(beam_length=65e-6, alpha=0.06, beta=0.84)
N_CURVE = 64  # points on the stable branch for every frequency curve (one compilation)
DESIGNS = {
    "l65": ORIGINAL,
    "l45": dict(beam_length=45e-6, alpha=0.06, beta=0.84),
    "l45-a0.2-b1": dict(beam_length=45e-6, alpha=0.2, beta=1.0),
}
LABEL = {"l65": "l = 65 um, alpha = 0.06, beta = 0.84",
         "l45": "l = 45 um, alpha = 0.06, beta = 0.84",
         "l45-a0.2-b1": "l = 45 um, alpha = 0.2, beta = 1.0"}


def _figs(ctx, a, b, curves, fig_f, fig_e):
    plt = figure_style()
    fig, ax = plt.subplots(figsize=(7, 5))
    for key, ls in ((a, "-"), (b, "--")):
        c = curves[key]
        v = np.asarray(c.voltage)
        hz = np.asarray(c.hertz) / 1e3
        ax.plot(v, hz[:, 0], "C0" + ls, label=f"omega_1, {LABEL[key]}")
        ax.plot(v, hz[:, 1], "C1" + ls, label=f"omega_2, {LABEL[key]}")
        ax.plot(v, 2 * hz[:, 0], "C2" + ls, lw=0.8, label=f"2 omega_1, {LABEL[key]}")
    ax.set_xlabel("DC voltage V [V]")
    ax.set_ylabel("natural frequency [kHz]")
    # below the axes: inside, it covered the omega_1 curves near pull-in
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=2)
    ctx.savefig(fig, f"{fig_f}.png")
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, ls in ((a, "-"), (b, "--")):
        p = MirrorParams.table_6_1(**DESIGNS[key])
        br = equilibrium_branches(p, 300)
        st = np.asarray(br.stable)
        ax.plot(np.asarray(br.voltage)[st], np.asarray(br.theta)[st] * float(p.theta_cr)
                * 180 / np.pi, "k" + ls, label=LABEL[key])
        pi = exact_pull_in(p)
        ax.plot([float(pi.voltage)], [float(pi.angle) * 180 / np.pi], "ko")
    ax.set_xlabel("DC voltage V [V]")
    ax.set_ylabel("stable tilt angle theta_m [deg]")
    ax.legend(fontsize=8, title="dots: pull-in")
    ctx.savefig(fig, f"{fig_e}.png")


@experiment("fig-9.11", title="Sec. 9.3 redesign: l = 65 -> 45 um, then alpha, beta = 0.2, 1 "
            "(Figs 9.11-9.14)")
def redesign(ctx):
    curves, pis = {}, {}
    for key, kw in DESIGNS.items():
        ctx.progress(f"frequencies and pull-in, {key}")
        p = MirrorParams.table_6_1(**kw)
        curves[key] = frequency_curve(LumpedMirror(p), N_CURVE)
        pis[key] = exact_pull_in(p)
    _figs(ctx, "l65", "l45", curves, "fig-9.11", "fig-9.12")
    _figs(ctx, "l65", "l45-a0.2-b1", curves, "fig-9.13", "fig-9.14")
    v0, t0 = float(pis["l65"].voltage), float(pis["l65"].theta)
    inc = lambda key: 100 * (float(pis[key].voltage) - v0) / v0
    inc_t = lambda key: 100 * (float(pis[key].theta) - t0) / t0
    rows = [
        compare("sec-9.3/l45/V_p_increase", "pull-in voltage increase, l = 45 um, original "
                "electrodes", inc("l45"), HELD_OUT, unit="%"),
        compare("sec-9.3/l45/theta_p_increase", "pull-in angle increase, l = 45 um, original "
                "electrodes", inc_t("l45"), HELD_OUT, unit="%"),
        compare("sec-9.3/l45-a0.2-b1/V_p_increase", "pull-in voltage increase, l = 45 um, "
                "alpha = 0.2, beta = 1", inc("l45-a0.2-b1"), 1.1, unit="%", tolerance=0.1,
                reason="like for like (exact vs exact, ROM vs ROM (+2.07 %), tan/sec vs "
                "tan/sec (+1.89 %)) the increase is 1.9-2.1 %; only a mixed baseline gives "
                "~1.1 %: the new design's exact V_p over the original's ROM V_p (ours "
                "+1.01 %, Table 6.2's printed 17.83 V +1.05 %), see the V_p_increase_* "
                "rows; the text does not print its V_p values, so this is the likely "
                "cause, not a proof",
                note=f"V_p = {float(pis['l45-a0.2-b1'].voltage):.4f} V vs {v0:.4f} V"),
        compare("sec-9.3/l45-a0.2-b1/theta_p_increase", "pull-in angle increase, l = 45 um, "
                "alpha = 0.2, beta = 1", inc_t("l45-a0.2-b1"), unit="%"),
    ]
    vps_rom = {}
    for key in DESIGNS:
        c = curves[key]
        r = np.asarray(c.ratio)
        k = int(np.argmin(r))
        ref = 40.0 if key != "l65" else None
        rows.append(compare(
            f"sec-9.3/{key}/min_ratio_margin", "min over [0, V_p) of omega_2/(2 omega_1) - 1",
            100 * (r[k] - 1), ref, unit="%", tolerance=0.1,
            reason="not reproduced: the ratio is smallest at V = 0, where it is mechanical "
            "(lumped: sqrt(k22 I / (k11 M)) / 2), and both the lumped model and the ROM "
            "(next row) put it below 1.4 for l = 45 um; the text's 40 % is a reading of "
            "its Fig. 9.11, not a printed number; cause not traced",
            note=f"at V = {float(c.voltage[k]):.3f} V; V_p = {float(c.pull_in_voltage):.4f} V"))
        rows.append(compare(f"sec-9.3/{key}/V_p", "pull-in voltage", float(pis[key].voltage),
                            unit="V"))
        rows.append(compare(f"sec-9.3/{key}/ratio_at_pull_in", "omega_2/(2 omega_1) - 1 at "
                            "the end of the stable branch (lumped)", 100 * (r[-1] - 1),
                            unit="%", note=f"max over [0, V_p): {100 * (r.max() - 1):.2f} %"))
        # The same ratio on the Galerkin ROM (9 odd torsion + 3 bending modes).
        p = MirrorParams.table_6_1(**DESIGNS[key])
        vp_rom = rom_pull_in(galerkin_model(p)).voltage
        vps_rom[key] = float(vp_rom)
        vs = float(vp_rom) * np.linspace(0.0, 0.995, 40)
        om = frequency_sweep(galerkin_model(p), vs, num_modes=2).omega
        rr = np.asarray(om[:, 1] / (2 * om[:, 0]))
        kr = int(np.nanargmin(rr))
        rows.append(compare(
            f"sec-9.3/{key}/min_ratio_margin_rom", "min over [0, V_p) of omega_2/(2 omega_1) "
            "- 1, Galerkin ROM (n = 9 odd torsion, 3 bending)", 100 * (rr[kr] - 1), ref,
            unit="%", tolerance=0.1,
            reason="not reproduced on the ROM either (see the lumped row)",
            note=f"at V = {vs[kr]:.3f} V; ROM V_p = {float(vp_rom):.4f} V"))
    # Trace of the text's +1.1 %: the new design's V_p against every baseline the text
    # could have used (exact statics, ROM, Table 6.2's printed values, tan/sec forces).
    p_new = MirrorParams.table_6_1(**DESIGNS["l45-a0.2-b1"])
    p_old = MirrorParams.table_6_1(**ORIGINAL)
    v_new, v_new_rom = float(pis["l45-a0.2-b1"].voltage), vps_rom["l45-a0.2-b1"]
    v_new_ts = float(exact_pull_in(p_new, electrostatics="exact").voltage)
    v_old_ts = float(exact_pull_in(p_old, electrostatics="exact").voltage)
    cands = [
        ("exact-vs-exact-l45", "exact new vs exact l = 45 um, original electrodes", v_new,
         float(pis["l45"].voltage)),
        ("rom-vs-rom", "ROM (9, 3) new vs ROM (9, 3) original", v_new_rom, vps_rom["l65"]),
        ("exact-vs-rom", "exact new vs ROM (9, 3) original", v_new, vps_rom["l65"]),
        ("rom-vs-exact", "ROM (9, 3) new vs exact original", v_new_rom, v0),
        ("exact-vs-table-6.2-exact", "exact new vs Table 6.2's printed exact 17.74 V", v_new,
         17.74),
        ("exact-vs-table-6.2-rom", "exact new vs Table 6.2's printed ROM 17.83 V", v_new,
         17.83),
        ("rom-vs-table-6.2-rom", "ROM (9, 3) new vs Table 6.2's printed ROM 17.83 V",
         v_new_rom, 17.83),
        ("tansec-vs-tansec", "tan/sec electrostatics (5.9), new vs original", v_new_ts,
         v_old_ts),
    ]
    for tag, what, a, b in cands:
        rows.append(compare(f"sec-9.3/l45-a0.2-b1/V_p_increase_{tag}",
                            f"V_p increase of the alpha 0.2, beta 1 design, {what}",
                            100 * (a / b - 1), unit="%",
                            note=f"{a:.4f} V vs {b:.4f} V; text: +1.1 %"))
    return rows


@experiment("sec-9.3-opt", title="Gradient redesign of (l, alpha, beta): min V_p with "
            "omega_2/(2 omega_1) >= 1 + margin, Pareto front")
def gradient_redesign(ctx):
    base = MirrorParams.table_6_1(**ORIGINAL)
    margins = [0.4] if ctx.quick else [0.2, 0.3, 0.35, 0.4]
    steps = 60 if ctx.quick else 250
    hand = MirrorParams.table_6_1(**DESIGNS["l45-a0.2-b1"])
    hand_c = frequency_curve(LumpedMirror(hand), N_CURVE)
    hand_margin = float(np.min(np.asarray(hand_c.ratio))) - 1
    # The hand design's margin rides in the same vmapped run (one compilation, one scan).
    ctx.progress(f"optax redesign, margins {margins} + the hand design's {hand_margin:.4f} "
                 f"(one vmapped run), {steps} steps")
    res = optimize_design(LumpedMirror(base), margins + [hand_margin],
                          vary=("l", "alpha", "beta"), steps=steps, learning_rate=0.05,
                          n_grid=16)
    res, at_hand = res[:-1], res[-1]
    plt = figure_style()
    r04 = next(r for r in res if abs(r.margin - 0.4) < 1e-12)
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.6))
    ax[0].plot(r04.history["V_p"], label="V_p [V]")
    ax[0].set_xlabel("Adam step")
    ax[0].set_ylabel("pull-in voltage V_p [V]")
    a2 = ax[0].twinx()
    a2.plot(r04.history["min_ratio"], "C1", label="min omega_2/(2 omega_1)")
    a2.axhline(1.4, color="C1", ls=":", label="required 1.4")
    a2.set_ylabel("min omega_2/(2 omega_1) [1]")
    # one legend for both y axes, below the panel (inside, it covered the ratio curve)
    h1, l1 = ax[0].get_legend_handles_labels()
    h2, l2 = a2.get_legend_handles_labels()
    ax[0].legend(h1 + h2, l1 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3,
                 fontsize=8)
    ax[0].set_title("history, margin 0.4")
    ms = np.array([r.margin for r in res])
    vs = np.array([r.pull_in_voltage for r in res])
    ax[1].plot(ms * 100, vs, "o-", label="gradient optimum (l, alpha, beta)")
    ax[1].plot([hand_margin * 100], [float(hand_c.pull_in_voltage)], "s",
               label="hand design of Sec. 9.3 (l 45, alpha 0.2, beta 1)")
    ax[1].plot([100 * (float(np.min(np.asarray(frequency_curve(LumpedMirror(base),
                                                               N_CURVE).ratio))) - 1)],
               [float(exact_pull_in(base).voltage)], "^", label="original (l 65, 0.06, 0.84)")
    ax[1].set_xlabel("margin: min omega_2/(2 omega_1) - 1 [%]")
    ax[1].set_ylabel("pull-in voltage V_p [V]")
    ax[1].legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=8)
    ax[1].set_title("Pareto front (one vmapped optimization)")
    ctx.savefig(fig, "sec-9.3-opt.png")
    rows = []
    for r in res + [at_hand]:
        tag = f"margin-{r.margin:.3f}"
        # Verify on a finer grid than the optimization's.
        fine = float(np.min(np.asarray(frequency_curve(r.model, N_CURVE).ratio)))
        rows += [
            compare(f"sec-9.3-opt/{tag}/V_p", f"optimal pull-in voltage, margin {r.margin:.3f}",
                    r.pull_in_voltage, unit="V",
                    note="l = {:.3f} um, alpha = {:.4f}, beta = {:.4f}; feasible {}".format(
                        r.variables["l"] * 1e6, r.variables["alpha"], r.variables["beta"],
                        r.feasible)),
            compare(f"sec-9.3-opt/{tag}/min_ratio", "min omega_2/(2 omega_1) (64-point check)",
                    fine),
        ]
    rows.append(compare("sec-9.3-opt/hand/V_p", "hand design V_p (l 45, alpha 0.2, beta 1)",
                        float(hand_c.pull_in_voltage), unit="V"))
    rows.append(compare("sec-9.3-opt/at-hand-margin/V_p_vs_hand",
                        "gradient optimum at the hand design's margin, V_p change vs hand",
                        100 * (at_hand.pull_in_voltage / float(hand_c.pull_in_voltage) - 1),
                        unit="%"))
    return rows
