"""Micromirror Galerkin reduced-order model: Figs. 6.4-6.6, Table 6.2 (ROM row), Table 6.4
(ROM row, held out), convergence of the pull-in with the number of modes.

Dissertation Section 6.3. The ROM is (5.29)-(5.30) built from the Lagrangian (5.26) with
n odd torsion modes and m symmetric bending modes (`jaxshape/mirror/_rom.py`). Every ROM
point solves the full (n + m) system. To share one XLA compilation between different n,
the odd modes are padded with even ones, which vanish at mid-span and decouple exactly
(`jaxshape.mirror.padded_torsion_indices`); the reported models are the n-odd-mode
ROMs.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxshape.mirror import (
    MirrorParams, equilibrium_branches, exact_pull_in, galerkin_model,
    padded_torsion_indices, rom_pull_in, rom_static_equilibrium, static_equilibrium,
)
from jaxshape.report import HELD_OUT, compare, experiment, figure_style

# Dissertation values: references only.
TABLE_6_2_ROM = dict(V_p=17.83, theta_p=0.420137, u_p=0.0790955)
TABLE_6_2_EXACT = dict(V_p=17.74, theta_p=0.418593, u_p=0.0797966)

_PAD = 129  # common length of the padded torsion bases (one compilation)


def _pad(n):
    return padded_torsion_indices(n, _PAD)


_REASON_ROM = (
    "a Galerkin ROM of these beams is stiffer than the exact solution in torsion "
    "(S_t(n) < 1/8 for every n) and converged in bending (3 modes: 1e-5), so its "
    "kappa_eff = S_t/S_b < kappa: u_p must come out ABOVE the exact u_p and theta_p "
    "below; the published ROM row moves the other way from the published exact row "
    "(u_p -0.9 %, theta_p +0.4 %), which no truncation of this basis gives. Our ROM-exact "
    "differences follow from the compliances alone (checked by an independent scipy solve "
    "in tests/test_mirror_rom.py)"
)


@experiment("table-6.2-rom", title="Pull-in of the reduced-order model (n = 9, m = 3)")
def table_6_2_rom(ctx):
    p = MirrorParams.table_6_1()
    ex = exact_pull_in(p)
    rom = rom_pull_in(galerkin_model(p, _pad(9), 3))
    ctx.progress(f"ROM(9,3): V_p = {float(rom.voltage):.6f} V, theta_p = "
                 f"{float(rom.theta):.6f}, u_p = {float(rom.u):.7f}")
    m = galerkin_model(p, 9, 3)
    s_t, s_b = (float(v) for v in m.compliances)
    rows = [
        compare("table-6.2/rom/V_p", "ROM (n=9, m=3) pull-in voltage", rom.voltage,
                TABLE_6_2_ROM["V_p"], unit="V", tolerance=0.005, reason=_REASON_ROM,
                note="fold of grad Pi = 0 in the 12 modal coordinates (fold_point); "
                     f"exact (jaxshape) {float(ex.voltage):.5f} V"),
        compare("table-6.2/rom/theta_p", "ROM pull-in angle theta_p/theta_cr", rom.theta,
                TABLE_6_2_ROM["theta_p"], tolerance=0.005, reason=_REASON_ROM),
        compare("table-6.2/rom/u_p", "ROM pull-in deflection u_p/d", rom.u,
                TABLE_6_2_ROM["u_p"], tolerance=0.005, reason=_REASON_ROM),
    ]
    pct = lambda a, b: 100.0 * (float(a) / float(b) - 1.0)
    pub = lambda q: 100.0 * (TABLE_6_2_ROM[q] / TABLE_6_2_EXACT[q] - 1.0)
    for q, a, b in (("V_p", rom.voltage, ex.voltage), ("theta_p", rom.theta, ex.theta),
                    ("u_p", rom.u, ex.u)):
        rows.append(compare(f"table-6.2/error/{q}", f"ROM vs exact, {q} [%]", pct(a, b),
                            unit="%",
                            note=f"published '% error' row: {pub(q):+.2f} % (signed, from "
                                 "the published rows)"))
    rows += [
        compare("table-6.2/rom/S_t_ratio", "ROM torsion compliance S_t(9) / (1/8) (exact)",
                s_t / 0.125, note="sum over odd i <= 17 of 8/(i pi)^2; the missing tail "
                                  "makes the ROM stiffer in torsion"),
        compare("table-6.2/rom/S_b_ratio", "ROM bending compliance S_b(3) / exact",
                s_b * 384 * float(p.gamma_2)),
    ]
    return rows


@experiment("table-6.4-rom", title="ROM pull-in of the Degani et al. mirror (Table 6.3)")
def table_6_4_rom(ctx):
    p = MirrorParams.table_6_3()
    rom = rom_pull_in(galerkin_model(p, _pad(9), 3))
    ex = exact_pull_in(p)
    ctx.progress(f"Table 6.3 ROM(9,3): V_p = {float(rom.voltage):.5f} V")
    return [
        compare("table-6.4/rom/V_p", "ROM (9, 3) pull-in voltage, Table 6.3", rom.voltage,
                HELD_OUT, unit="V",
                note=f"exact (jaxshape) {float(ex.voltage):.5f} V, ROM/exact - 1 = "
                     f"{100 * (float(rom.voltage) / float(ex.voltage) - 1):+.3f} %"),
        compare("table-6.4/rom/theta_p", "ROM pull-in angle theta_p/theta_cr", rom.theta,
                HELD_OUT),
        compare("table-6.4/rom/u_p", "ROM pull-in deflection u_p/d", rom.u, HELD_OUT),
        compare("table-6.4/rom/angle_deg", "ROM pull-in angle", np.degrees(float(rom.angle)),
                unit="deg"),
    ]


@experiment("rom-convergence", title="Convergence of the ROM pull-in with n (m = 3) and m")
def rom_convergence(ctx):
    p = MirrorParams.table_6_1()
    ex = exact_pull_in(p)
    vp_ex = float(ex.voltage)
    ns = [1, 2, 3, 5, 9, 17, 33, 65, 129] if not ctx.quick else [1, 3, 9, 33, 129]
    res = []
    for n in ns:
        r = rom_pull_in(galerkin_model(p, _pad(n), 3))
        res.append((float(r.voltage), float(r.theta), float(r.u)))
        ctx.progress(f"n = {n:3d}: V_p = {res[-1][0]:.6f} V")
    res = np.array(res)
    err = np.abs(res[:, 0] / vp_ex - 1.0)
    ns_a = np.asarray(ns, float)
    fit = ns_a >= 9
    rate = -np.polyfit(np.log(ns_a[fit]), np.log(err[fit]), 1)[0]
    # modes for 0.1 %: the error is monotone in n; bracket from the computed ladder, then
    # check every n in the bracket with the full ROM
    hi = next(n for n, e in zip(ns, err) if e <= 1e-3)
    lo = max(n for n, e in zip(ns, err) if e > 1e-3)
    n01 = None
    for n in range(lo + 1, hi + 1):
        e = abs(float(rom_pull_in(galerkin_model(p, _pad(n), 3)).voltage) / vp_ex - 1.0)
        if e <= 1e-3:
            n01 = n
            break
    ctx.progress(f"rate {rate:.3f}; 0.1 % of V_p needs n = {n01} odd modes")
    # bending: m at n = 129 (torsion nearly converged)
    ms = [1, 3]  # each m is its own compilation (basis size); m = 2 adds nothing new
    em = []
    for m in ms:
        r = rom_pull_in(galerkin_model(p, _pad(129), m))
        em.append(float(r.voltage))

    plt = figure_style()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.loglog(ns, 100 * err, "o-", label="|V_p(n, m=3) / V_p,exact - 1|")
    ax.loglog(ns, 100 * np.abs(res[:, 1] / float(ex.theta) - 1), "s--", label="theta_p")
    ax.loglog(ns, 100 * np.abs(res[:, 2] / float(ex.u) - 1), "^--", label="u_p")
    ax.loglog(ns_a, 100 * err[fit][0] * ns_a[fit][0] / ns_a, "k:", label="1/n")
    ax.axhline(0.1, color="grey", lw=0.8)
    ax.set_xlabel("number of odd torsion modes n [-]")
    ax.set_ylabel("relative error vs exact pull-in [%]")
    ax.set_title("ROM pull-in convergence (Table 6.1)")
    ax.legend()
    ctx.savefig(fig, "rom-convergence.png")

    rows = [compare(f"rom-convergence/n{n}/V_p", f"ROM pull-in voltage, n={n}, m=3", v,
                    unit="V", note=f"error vs exact {100 * e:.4f} %")
            for n, v, e in zip(ns, res[:, 0], err)]
    rows += [
        compare("rom-convergence/rate/V_p", "observed convergence rate of V_p in n (n >= 9)",
                rate, note="error ~ n^-rate; the sine basis cannot represent the kink of "
                           "theta at xi = 1/2, so the torsion tail ~ 1/(4 pi^2 n)"),
        compare("rom-convergence/modes_for_0.1pct/n", "odd torsion modes for |V_p error| "
                "<= 0.1 % (m = 3)", float(n01) if n01 else float("nan"),
                note="dissertation stops at n = 9 (error there "
                     f"{100 * err[ns.index(9)]:.3f} %)"),
    ]
    rows += [compare(f"rom-convergence/m{m}/V_p", f"ROM pull-in voltage, n=129, m={m}", v,
                     unit="V", note=f"vs m=3: {100 * (v / em[-1] - 1):+.2e} %")
             for m, v in zip(ms, em)]
    return rows


@experiment("fig-6.4", title="ROM equilibrium branches vs exact (Figs. 6.4-6.5)")
def fig_6_4(ctx):
    p = MirrorParams.table_6_1()
    ex = equilibrium_branches(p, num=300)
    cases = [(1, 3), (3, 3), (9, 3), (33, 3)]  # padded to one basis size: one compilation
    rom_br = {}
    rows = []
    for n, m in cases:
        # ROM branches from the fold of each model and its condensed branch parameter,
        # expanded to the full (p, q): see jaxshape/mirror/_rom.py (exact algebra)
        rom_br[(n, m)] = _rom_branch(p, n, m)
    plt = figure_style()
    for fig_id, idx, lab in (("fig-6.4", 1, "mirror rotation theta_m / theta_cr [-]"),
                             ("fig-6.5", 2, "mirror deflection u_m / d [-]")):
        fig, ax = plt.subplots(figsize=(6, 4.2))
        y = ex.theta if idx == 1 else ex.u
        st = np.asarray(ex.stable)
        ax.plot(np.asarray(ex.voltage)[st], np.asarray(y)[st], "k-", lw=2, label="exact, stable")
        ax.plot(np.asarray(ex.voltage)[~st], np.asarray(y)[~st], "k--", lw=2,
                label="exact, unstable")
        for (n, m), br in rom_br.items():
            ax.plot(br[0], br[idx], "-", lw=1, label=f"ROM n={n}, m={m}")
        ax.set_xlabel("voltage V [V]")
        ax.set_ylabel(lab)
        ax.set_title(f"{'Fig. 6.4' if idx == 1 else 'Fig. 6.5'}: ROM vs exact equilibria")
        ax.legend(fontsize=8)
        ctx.savefig(fig, f"{fig_id}.png")
    # numbers: the stable branch at 5, 10, 15 V (full-ROM Newton solves) against exact
    volts = np.array([5.0, 10.0, 15.0])
    eqs = {c: rom_static_equilibrium(galerkin_model(p, _pad(c[0]), c[1]), volts)
           for c in cases}
    for k, v in enumerate(volts):
        e = static_equilibrium(p, v)
        for n, m in cases:
            th, u = float(eqs[(n, m)].theta[k]), float(eqs[(n, m)].u[k])
            rows.append(compare(f"fig-6.4/rom-{n}-{m}/theta_at_{v:g}V",
                                f"ROM ({n},{m}) theta_m at {v:g} V", th,
                                note=f"exact {float(e.theta):.6f} "
                                     f"({100 * (th / float(e.theta) - 1):+.3f} %)"))
            rows.append(compare(f"fig-6.5/rom-{n}-{m}/u_at_{v:g}V",
                                f"ROM ({n},{m}) u_m at {v:g} V", u,
                                note=f"exact {float(e.u):.6f} "
                                     f"({100 * (u / float(e.u) - 1):+.3f} %)"))
    return rows


@eqx.filter_jit
def _branch_core(model, rs):
    g6, x, stable = model.equilibrium_curve(rs)
    res = jax.vmap(model.residual)(x, g6)
    th_m, u_m = jax.vmap(model.mirror_state)(x)
    return g6, th_m, u_m, stable, jnp.max(jnp.abs(res))


def _rom_branch(p, n, m, num=240):
    """(V, theta_m, u_m, stable) along the ROM's equilibrium curve (full-model points)."""
    model = galerkin_model(p, _pad(n), m)
    # r = beta theta/(1-u), geometric near 0 so that low voltages are resolved
    rs = jnp.asarray(np.concatenate([np.geomspace(1e-4, 0.05, 60, endpoint=False),
                                     np.linspace(0.05, 0.995, num)]))
    g6, th_m, u_m, stable, res = _branch_core(model, rs)
    # every point is an equilibrium of the FULL model (condensation is exact algebra)
    assert float(res) < 1e-9, float(res)
    volts = np.sqrt(np.asarray(g6) / float(p.gamma_6))
    return volts, np.asarray(th_m), np.asarray(u_m), np.asarray(stable)


@experiment("fig-6.6", title="Beam deformation at V = 10 V, ROM vs exact (6.4)-(6.5)")
def fig_6_6(ctx):
    p = MirrorParams.table_6_1()
    e = static_equilibrium(p, 10.0)
    xi = np.linspace(0.0, 0.5, 201)
    th_ex = 2.0 * float(e.theta) * xi                       # (6.5)
    # (6.4) with the seed's correction and Theta_m = 0: u = -16 u_m xi^3 + 12 u_m xi^2
    u_ex = float(e.u) * (12.0 * xi**2 - 16.0 * xi**3)
    plt = figure_style()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(xi, th_ex, "k-", lw=2, label="exact (6.5)")
    a2.plot(xi, u_ex, "k-", lw=2, label="exact (6.4)")
    rows = []
    cases = [(1, 3), (3, 3), (9, 3), (33, 3)]
    for n, m in cases:
        model = galerkin_model(p, _pad(n), m)
        eq = rom_static_equilibrium(model, np.array([5.0, 10.0, 15.0]))
        th, u = model.shapes(eq.x[1], xi)
        th, u = np.asarray(th), np.asarray(u)
        a1.plot(xi, th, "--", label=f"ROM n={n}, m={m}")
        a2.plot(xi, u, "--", label=f"ROM n={n}, m={m}")
        rows.append(compare(f"fig-6.6/rom-{n}-{m}/theta_max_err",
                            f"max |theta(xi) - exact| / theta_m, ROM ({n},{m})",
                            np.max(np.abs(th - th_ex)) / float(e.theta)))
        rows.append(compare(f"fig-6.6/rom-{n}-{m}/u_max_err",
                            f"max |u(xi) - exact| / u_m, ROM ({n},{m})",
                            np.max(np.abs(u - u_ex)) / float(e.u)))
    for a, lab in ((a1, "rotation theta / theta_cr [-]"), (a2, "deflection u / d [-]")):
        a.set_xlabel("position along the beam xi = z / (2 l) [-]")
        a.set_ylabel(lab)
        a.legend(fontsize=8)
    a1.set_title("Fig. 6.6(a): rotation, V = 10 V")
    a2.set_title("Fig. 6.6(b): deflection, V = 10 V")
    ctx.savefig(fig, "fig-6.6.png")
    return rows
