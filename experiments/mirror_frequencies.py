"""Micromirror natural frequencies and mode shapes: Figs. 7.1-7.7, 7.9-7.11, 9.1.

Dissertation Chapter 7 and Section 9.1. ROM = the Galerkin model (5.29)-(5.30) linearised
about its stable equilibrium with the autodiff Hessian of the potential
(`jaxshape/mirror/_rom.py`); lumped = (7.8) (`jaxshape.mirror.LumpedMirror`). Frequencies
are nondimensional (units 1/T, T = `MirrorParams.time_scale`), as in the text.

To share compilations between mode counts, the n odd torsion modes are padded with even
ones (they vanish at mid-span and decouple exactly, adding only frequencies 2 pi j).
"""

import numpy as np

from jaxshape.mirror import (
    LumpedMirror, MirrorParams, eigenfunctions, frequency_grid, frequency_sweep,
    galerkin_model, internal_resonance_voltage, modal_analysis, padded_torsion_indices,
)
from jaxshape.report import compare, experiment, figure_style

V_2TO1_TEXT = 13.2  # Section 9.1, "V_dc ~ 13.2 V" (read off Fig. 9.1)
TEXT_ORDER = "T B B T T T B"  # Section 7.1.1, ordering at V = 0

_PAD = 33


def _pad(n, length=_PAD):
    return padded_torsion_indices(n, length)


@experiment("fig-7.1", title="ROM natural frequencies vs V and their convergence (Figs 7.1-7.3)")
def fig_7_1(ctx):
    p = MirrorParams.table_6_1()
    T = float(p.time_scale)
    volts = np.linspace(0.0, 19.2, 60 if ctx.quick else 160)
    cases = [(1, 3), (3, 3), (8, 3), (9, 3), (33, 3)]
    res = {}
    for n, m in cases:
        sw = frequency_sweep(galerkin_model(p, _pad(n), m), volts)
        om, vp = sw.omega, sw.pull_in_voltage
        # only the odd-torsion / symmetric-bending spectrum: drop the padding's 2 pi j
        om0 = np.asarray(om)
        res[(n, m)] = (om0, float(vp))
    plt = figure_style()
    rows = []
    for k, fig_id in ((0, "fig-7.1"), (1, "fig-7.2")):
        fig, ax = plt.subplots(figsize=(6, 4.2))
        for (n, m), (om, vp) in res.items():
            ax.plot(volts, om[:, k], label=f"n={n}, m={m} (V_p={vp:.3f} V)")
        ax.set_xlabel("voltage V [V]")
        ax.set_ylabel(f"omega_{k + 1} [1/T] (T = {T * 1e6:.3f} us)")
        ax.set_title(f"Fig. {fig_id[4:]}: omega_{k + 1} of the ROM")
        ax.legend(fontsize=8)
        ctx.savefig(fig, f"{fig_id}.png")
    # Fig 7.3: omega_3..5 of the symmetric spectrum (n = 8, m = 3 as the text)
    n8 = _sym_spectrum(p, res[(8, 3)][0], 8, 3)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for k in (2, 3, 4):
        ax.plot(volts, n8[:, k], label=f"omega_{k + 1}")
    ax.set_yscale("log")
    ax.set_xlabel("voltage V [V]")
    ax.set_ylabel("omega [1/T]")
    ax.set_title("Fig. 7.3: omega_3, omega_4, omega_5 (n = 8, m = 3)")
    ax.legend()
    ctx.savefig(fig, "fig-7.3.png")

    for (n, m), (om, vp) in res.items():
        sym = _sym_spectrum(p, om, n, m)
        for k in range(min(5, sym.shape[1])):
            rows.append(compare(f"fig-7.{1 if k == 0 else 2 if k == 1 else 3}/rom-{n}-{m}/"
                                f"omega_{k + 1}_at_0V", f"omega_{k + 1} at V = 0, ROM ({n},{m})",
                                sym[0, k], unit="1/T",
                                note=f"{sym[0, k] / (2 * np.pi * T):.6g} Hz"))
        i15 = np.argmin(np.abs(volts - 15.0))
        rows.append(compare(f"fig-7.1/rom-{n}-{m}/omega_1_at_{volts[i15]:.2f}V",
                            f"omega_1 at {volts[i15]:.2f} V, ROM ({n},{m})", sym[i15, 0],
                            unit="1/T"))
        rows.append(compare(f"fig-7.1/rom-{n}-{m}/V_p", f"ROM ({n},{m}) pull-in voltage "
                            "(where omega_1 -> 0)", vp, unit="V"))
    ratio = res[(8, 3)][0][0, 2] / res[(8, 3)][0][0, 1]
    rows.append(compare("fig-7.3/rom-8-3/omega_3_over_omega_2", "omega_3 / omega_2 at V = 0",
                        ratio, note="text: 'two orders of magnitude larger'"))
    return rows


def _sym_spectrum(p, om, n, m):
    """Drop the padding's even-torsion frequencies 2 pi j (exactly V-independent)."""
    even = 2.0 * np.pi * np.arange(1, _PAD - n + 1)
    out = []
    for row in om:
        r = [w for w in row if not np.any(np.abs(w - even) < 1e-9 * w)] \
            if np.all(np.isfinite(row)) else list(row[: n + m])
        out.append((r + [np.nan] * (n + m))[: n + m])
    return np.asarray(out, float)


def _labels(model, vectors):
    p, q = model.split(np.asarray(vectors))
    share_t = np.sum(p**2, axis=0) / (np.sum(p**2, axis=0) + np.einsum(
        "ik,ij,jk->k", q, np.asarray(model.bending.gram), q))
    return ["T" if s > 0.5 else "B" for s in share_t], share_t


@experiment("sec-7.1.1", title="Mode ordering at V = 0 (Section 7.1.1)")
def mode_ordering(ctx):
    p = MirrorParams.table_6_1()
    rows = []
    # the symmetric basis the text uses (odd torsion, symmetric bending; n = 8, m = 3)
    mod_s = galerkin_model(p, 8, 3)
    mm = modal_analysis(mod_s, 0.0)
    lab, _ = _labels(mod_s, mm.vectors)
    sym_order = " ".join(lab[:7])
    # the complete basis: all torsion i = 1..16 and bending modes of both parities
    mod_f = galerkin_model(p, 16, 6, symmetric_only=False)
    mf = modal_analysis(mod_f, 0.0)
    labf, _ = _labels(mod_f, mf.vectors)
    full_order = " ".join(labf[:7])
    ctx.progress(f"symmetric basis: {sym_order}; complete basis: {full_order}")
    om = np.asarray(mm.frequencies)
    rows += [
        compare("sec-7.1.1/rom-8-3/ordering", "mode types at V = 0 (T torsion, B bending), "
                "odd torsion + symmetric bending", sym_order,
                note=f"text: '{TEXT_ORDER}'; holds: {sym_order == TEXT_ORDER}; omega = "
                     + ", ".join(f"{w:.4g}" for w in om[:7])),
        compare("sec-7.1.1/rom-16-6-full/ordering", "mode types at V = 0, complete basis "
                "(even torsion and antisymmetric bending included)", full_order,
                note="even torsion / antisymmetric bending decouple from the mirror by "
                     "symmetry (psi(1/2) = phi(1/2) = 0) and are V-independent; omega = "
                     + ", ".join(f"{w:.4g}" for w in np.asarray(mf.frequencies)[:7])),
    ]
    return rows


@experiment("fig-7.4", title="Evolution of the first four eigenfunctions with V (Figs 7.4-7.7)")
def fig_7_4(ctx):
    p = MirrorParams.table_6_1()
    n, m = 8, 3
    model = galerkin_model(p, n, m)
    vp = frequency_sweep(model, [0.0]).pull_in_voltage
    fr = np.array([0.0, 0.5, 0.8, 0.95, 0.995])
    volts = fr * float(vp)
    mm = modal_analysis(model, volts)
    xi = np.linspace(0.0, 0.5, 101)  # left beam
    plt = figure_style()
    rows = []
    for k in range(4):
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        parts = [eigenfunctions(model, mm.vectors[j][:, k:k + 1], xi)
                 for j in range(len(volts))]
        for a, i, name in ((a1, 0, "torsion"), (a2, 1, "bending")):
            ys = [np.asarray(pt[i])[:, 0] for pt in parts]
            # a bending mode's torsion part is ~1e-6: plot it scaled, the scale in the
            # label (plain tick values, no detached "1e-6" above the axis)
            top = max(float(np.max(np.abs(y))) for y in ys)
            e = int(np.floor(np.log10(top))) if 0 < top < 1e-2 else 0
            for y, v in zip(ys, volts):
                a.plot(xi, y / 10.0**e, label=f"V = {v:.2f} V")
            a.set_xlabel("xi = z / (2 l) (left beam) [-]")
            a.set_ylabel(f"{name} part of Psi " + (rf"[$\times 10^{{{e}}}$]" if e else "[-]"))
            a.legend(fontsize=7)
        a1.set_title(f"Fig. 7.{4 + k}(a): Psi_{k + 1}, torsion")
        a2.set_title(f"Fig. 7.{4 + k}(b): Psi_{k + 1}, bending")
        ctx.savefig(fig, f"fig-7.{4 + k}.png")
        _, share = _labels(model, mm.vectors[-1])
        _, share0 = _labels(model, mm.vectors[0])
        rows.append(compare(f"fig-7.{4 + k}/rom-8-3/torsion_share_at_0V",
                            f"torsion share of Psi_{k + 1} at V = 0", share0[k]))
        rows.append(compare(f"fig-7.{4 + k}/rom-8-3/torsion_share_at_0.995Vp",
                            f"torsion share of Psi_{k + 1} at V = 0.995 V_p", share[k],
                            note=f"V = {volts[-1]:.3f} V; share = |p|^2 / (|p|^2 + q^T G q)"))
    return rows


@experiment("fig-7.9", title="First two frequencies: lumped (7.8) vs ROM (Fig 7.9)")
def fig_7_9(ctx):
    p = MirrorParams.table_6_1()
    volts = np.linspace(0.0, 17.83, 60 if ctx.quick else 160)
    lumped = frequency_sweep(LumpedMirror(p), volts)
    rom = frequency_sweep(galerkin_model(p, _pad(9), 3), volts)
    oml, vpl = np.asarray(lumped.omega), lumped.pull_in_voltage
    omr = np.asarray(rom.omega)[:, :2]
    plt = figure_style()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for k, c in ((0, "C0"), (1, "C1")):
        ax.plot(volts, oml[:, k], c + "-", label=f"omega_{k + 1}, lumped (7.8)")
        ax.plot(volts, omr[:, k], c + "--", label=f"omega_{k + 1}, ROM n=9, m=3")
    ax.set_xlabel("voltage V [V]")
    ax.set_ylabel("omega [1/T]")
    ax.set_title("Fig. 7.9: lumped-mass model vs ROM")
    ax.legend(fontsize=8)
    ctx.savefig(fig, "fig-7.9.png")
    ok = volts <= 0.95 * float(vpl)
    d = np.abs(omr[ok] / oml[ok] - 1)
    return [
        compare("fig-7.9/lumped-vs-rom/omega_1_maxdiff", "max |ROM/lumped - 1|, omega_1, "
                "V <= 0.95 V_p", d[:, 0].max(),
                note="ROM(9,3) torsion is 2.3 % stiffer (mid-span kink) -> omega_1 +1.1 % "
                     "at V = 0; the lumped model neglects beam inertia"),
        compare("fig-7.9/lumped-vs-rom/omega_2_maxdiff", "max |ROM/lumped - 1|, omega_2",
                d[:, 1].max()),
        compare("fig-7.9/lumped/omega_1_at_0V", "lumped omega_1 at V = 0", oml[0, 0],
                unit="1/T", note=f"{oml[0, 0] / (2 * np.pi * float(p.time_scale)):.6g} Hz"),
        compare("fig-7.9/lumped/omega_2_at_0V", "lumped omega_2 at V = 0", oml[0, 1],
                unit="1/T", note=f"{oml[0, 1] / (2 * np.pi * float(p.time_scale)):.6g} Hz"),
    ]


@experiment("fig-7.10", title="Sensitivity of omega_1, omega_2 to alpha and beta (Figs 7.10-7.11)")
def fig_7_10(ctx):
    p = MirrorParams.table_6_1()
    fr = np.linspace(0.0, 0.995, 40 if ctx.quick else 100)
    rows = []
    plt = figure_style()
    for fig_id, alphas, betas, name, vals in (
            ("fig-7.10", [0.0, 0.15, 0.3], [0.84], "alpha", [0.0, 0.15, 0.3]),
            ("fig-7.11", [0.06], [0.7, 0.85, 1.0], "beta", [0.7, 0.85, 1.0])):
        grid = frequency_grid(galerkin_model(p, _pad(9), 3), alphas, betas, fr)
        V, om, vp = grid.voltage, grid.omega, grid.pull_in_voltage
        V, om, vp = (np.asarray(x).reshape((3,) + np.asarray(x).shape[2:]) for x in (V, om, vp))
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        for j, val in enumerate(vals):
            a1.plot(V[j], om[j, :, 0], label=f"{name} = {val:g} (V_p = {float(vp[j]):.2f} V)")
            a2.plot(V[j], om[j, :, 1], label=f"{name} = {val:g}")
            rows.append(compare(f"{fig_id}/rom-9-3/{name}={val:g}/V_p",
                                f"ROM (9,3) pull-in voltage, {name} = {val:g}", vp[j],
                                unit="V"))
            i9 = np.argmin(np.abs(fr - 0.9))
            for k in (0, 1):
                rows.append(compare(f"{fig_id}/rom-9-3/{name}={val:g}/omega_{k + 1}_drop_0.9Vp",
                                    f"omega_{k + 1}(0.9 V_p) / omega_{k + 1}(0), {name} = {val:g}",
                                    om[j, i9, k] / om[j, 0, k]))
        for a, k in ((a1, 1), (a2, 2)):
            a.set_xlabel("voltage V [V]")
            a.set_ylabel(f"omega_{k} [1/T]")
            a.legend(fontsize=8)
        a1.set_title(f"Fig. {fig_id[4:]}(a): omega_1 vs V, {name} varied")
        a2.set_title(f"Fig. {fig_id[4:]}(b): omega_2 vs V, {name} varied")
        ctx.savefig(fig, f"{fig_id}.png")
    return rows


@experiment("fig-9.1", title="Two-to-one internal resonance omega_2 = 2 omega_1 (Fig 9.1)")
def fig_9_1(ctx):
    p = MirrorParams.table_6_1()
    lump = internal_resonance_voltage(LumpedMirror(p))
    ns = [1, 3, 9, 17, 33, 65] if not ctx.quick else [1, 9, 33, 65]
    L = 65
    vs = []
    for n in ns:
        c = internal_resonance_voltage(galerkin_model(p, padded_torsion_indices(n, L), 3))
        vs.append(float(c.voltage))
        ctx.progress(f"ROM n = {n}: V_2to1 = {vs[-1]:.4f} V")
    vs = np.array(vs)
    v9 = vs[ns.index(9)]
    # the ROM error decays like 1/n (torsion tail): Richardson extrapolation from 33, 65
    v_inf = (65 * vs[ns.index(65)] - 33 * vs[ns.index(33)]) / (65 - 33)

    volts = np.linspace(0, 17.8, 140)
    oml = np.asarray(frequency_sweep(LumpedMirror(p), volts).omega)
    omr = np.asarray(frequency_sweep(galerkin_model(p, _pad(9), 3), volts).omega)
    plt = figure_style()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    a1.plot(volts, 2 * oml[:, 0], "C0-", label="2 omega_1, lumped")
    a1.plot(volts, oml[:, 1], "C1-", label="omega_2, lumped")
    a1.plot(volts, 2 * omr[:, 0], "C0--", label="2 omega_1, ROM (9,3)")
    a1.plot(volts, omr[:, 1], "C1--", label="omega_2, ROM (9,3)")
    a1.axvline(float(lump.voltage), color="C0", lw=0.8)
    a1.axvline(v9, color="C1", lw=0.8, ls="--")
    a1.axvline(V_2TO1_TEXT, color="k", lw=0.8, ls=":", label="text: 13.2 V")
    a1.set_xlabel("DC voltage V_dc [V]")
    a1.set_ylabel("frequency [1/T]")
    a1.set_title("Fig. 9.1: first two natural frequencies")
    a1.legend(fontsize=8)
    a2.semilogx(ns, vs, "o-", label="ROM (n, m = 3)")
    a2.axhline(float(lump.voltage), color="C0", label="lumped (7.8)")
    a2.axhline(V_2TO1_TEXT, color="k", ls=":", label="text: 13.2 V")
    a2.axhline(v_inf, color="C2", ls="--", label=f"ROM, n -> inf (Richardson) {v_inf:.3f} V")
    a2.set_xlabel("odd torsion modes n [-]")
    a2.set_ylabel("V where omega_2 = 2 omega_1 [V]")
    a2.set_title("sensitivity of the 2:1 crossing to the model")
    a2.legend(fontsize=8)
    ctx.savefig(fig, "fig-9.1.png")

    reason_rom = ("the 9-odd-mode ROM is 2.3 % too stiff in torsion (sine basis vs the "
                  "kink at mid-span), which raises omega_1 by ~1.1 % and moves the crossing "
                  f"by {v9 - v_inf:+.2f} V from the n -> inf value {v_inf:.3f} V; the "
                  "crossing converges like 1/n (rows fig-9.1/rom-n*/V_2to1)")
    rows = [
        compare("fig-9.1/lumped/V_2to1", "voltage of omega_2 = 2 omega_1, lumped (7.8)",
                lump.voltage, V_2TO1_TEXT, unit="V", tolerance=0.02,
                reason="text value read off a figure; lumped model",
                note=f"root solve along the stable branch; omega_1 = {float(lump.omega_1):.6g}"
                     f", omega_2 = {float(lump.omega_2):.6g} [1/T]"),
        compare("fig-9.1/rom/V_2to1", "voltage of omega_2 = 2 omega_1, ROM (9, 3)", v9,
                V_2TO1_TEXT, unit="V", tolerance=0.02, reason=reason_rom),
        compare("fig-9.1/rom-ninf/V_2to1", "ROM crossing extrapolated to n -> inf "
                "(Richardson in 1/n from n = 33, 65)", v_inf, unit="V",
                note="the converged beam model with distributed beam inertia"),
    ]
    rows += [compare(f"fig-9.1/rom-n{n}/V_2to1", f"ROM (n={n}, m=3) crossing voltage", v,
                     unit="V", note=f"vs lumped {v - float(lump.voltage):+.3f} V")
             for n, v in zip(ns, vs)]
    return rows
