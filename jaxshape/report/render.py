"""Writers for report.md / report.json, and the figure style shared by experiments."""

import json
import math
import re
from pathlib import Path

from .rows import Row

# The dissertation's chapters (its table of contents): report.md has one section each.
CHAPTERS = {
    2: "Mathematical Modeling of Quay-Side Container Cranes",
    3: "Control of Container Cranes",
    4: "Experimental Validation of the Controllers",
    5: "Modeling of Torsional Micromirrors",
    6: "Static Response of Torsional Micromirrors",
    7: "Natural Frequencies and Mode Shapes of Torsional Micromirrors",
    8: "Response of Torsional Micromirrors to Primary Resonance Excitations Away from "
       "Internal Resonances",
    9: "Nonlinear Interactions in Torsional Micromirrors",
    10: "Input-Shaping Control of Torsional Micromirrors",
}
_OTHER = None  # chapter key of experiments named outside the dissertation's numbering
_VECTOR = (".svg", ".pdf")


def figure_style():
    """Select the non-interactive backend and a readable default style."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({
        "figure.figsize": (6.4, 4.4), "axes.grid": True, "grid.alpha": 0.3,
        "font.size": 10, "legend.fontsize": 8, "savefig.dpi": 130,
        # keep labels, ticks and legends inside the canvas and apart from each other
        "figure.constrained_layout.use": True,
        "svg.fonttype": "none", "pdf.fonttype": 42,
    })
    return plt


def natural_key(text: str):
    """Sort key that orders the numbers in a name numerically: fig-2.4 < fig-10.3,
    fig-9.3 < fig-9.10 (plain text sorting puts "10" before "2")."""
    return [(0, int(t), "") if t.isdigit() else (1, 0, t.lower())
            for t in re.split(r"(\d+)", text) if t]


def chapter_of(name: str):
    """The dissertation chapter of an artifact name ("fig-3.8", "table-6.2-rom",
    "sec-10-opt" -> 3, 6, 10), or None for names outside its numbering."""
    m = re.match(r"(?:fig|table|sec|eq|figure|section)[-_ ]?(\d+)", name, re.I)
    if m and int(m.group(1)) in CHAPTERS:
        return int(m.group(1))
    return _OTHER


def _fmt(x) -> str:
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    ax = abs(x)
    if 1e-3 <= ax < 1e5:
        return f"{x:.6g}"
    return f"{x:.4e}"


def _row_line(r: Row) -> str:
    rd = "—" if r.rel_diff is None else f"{100 * r.rel_diff:.3g} %"
    tol = "—" if r.tolerance is None else f"{100 * r.tolerance:.3g} %"
    note = r.note.replace("|", "/").replace("\n", " ")
    return (f"| `{r.id}` | {r.quantity} | {r.unit} | {_fmt(r.reference)} | "
            f"{_fmt(r.value)} | {rd} | {tol} | {r.verdict} | {note} |")


_ROW_HEAD = ["| id | quantity | unit | dissertation | jaxshape | rel. diff | tol. | verdict "
             "| note |",
             "|---|---|---|---|---|---|---|---|---|"]


def _counts(rows: list[Row]) -> dict[str, int]:
    c = {"reproduced": 0, "differ": 0, "held out": 0, "computed": 0}
    for r in rows:
        if r.verdict == "reproduced":
            c["reproduced"] += 1
        elif r.verdict.startswith("differs"):
            c["differ"] += 1
        elif r.verdict == "computed (held out)":
            c["held out"] += 1
        else:
            c["computed"] += 1
    return c


def _summary(rows: list[Row]) -> str:
    c = _counts(rows)
    return (f"{len(rows)} rows: {c['reproduced']} reproduced, {c['differ']} differ, "
            f"{c['held out']} computed (held out), {c['computed']} computed without a "
            "published value")


def _split_rows(rows: list[Row], status: list[dict]) -> list[list[Row]]:
    """Rows per experiment: `run_experiments` appends each experiment's rows in order and
    records their number in its status record."""
    out, i = [], 0
    for s in status:
        n = int(s.get("rows", 0) or 0)
        out.append(rows[i:i + n])
        i += n
    if i < len(rows):  # rows without a status record (a hand-built report)
        out.append(rows[i:])
    return out


def _artifact(row_id: str) -> str:
    return row_id.split("/", 1)[0]


def _assign_figures(figures: list[str], status: list[dict], per_exp: list[list[Row]]):
    """{experiment index: [figure names]} and the figures no experiment claims.

    An experiment's own list (``status[i]["figures"]``, the names it saved through
    `Context.savefig`) wins; otherwise a figure belongs to the experiment of the same name,
    else to the one whose row ids start with the figure's name (fig-3.14.png and rows
    ``fig-3.14/...``), else to the one whose name extends it or that it extends after a
    dash (fig-4.3-4.4.png and experiment fig-4.3). The rest are placed at the end of
    their chapter (by the figure's own number) or of the report.
    """
    by_exp: dict[int, list[str]] = {}
    claimed = set()
    for i, s in enumerate(status):
        for f in s.get("figures") or []:
            by_exp.setdefault(i, []).append(f)
            claimed.add(f)
    rest = []
    for f in figures:
        if f in claimed:
            continue
        stem = Path(f).stem
        idx = next((i for i, s in enumerate(status) if s.get("name") == stem), None)
        if idx is None:
            idx = next((i for i, rs in enumerate(per_exp[:len(status)])
                        if any(_artifact(r.id) == stem for r in rs)), None)
        if idx is None:  # dash-aware: fig-4.3-4.4 -> fig-4.3, never fig-9.1 -> fig-9.10
            idx = next((i for i, s in enumerate(status)
                        if str(s.get("name", "")).startswith(stem + "-")
                        or stem.startswith(str(s.get("name", "\0")) + "-")), None)
        if idx is None:
            rest.append(f)
        else:
            by_exp.setdefault(idx, []).append(f)
    stem_key = lambda f: natural_key(Path(f).stem)  # noqa: E731  fig-2.4 < fig-2.4-detail
    for v in by_exp.values():
        v.sort(key=stem_key)
    return by_exp, sorted(rest, key=stem_key)


def _plain(text: str) -> str:
    """A figure title as caption text: without mathtext markup and markdown specials."""
    text = re.sub(r"\\(mathrm|rm|mathit|bar|hat)\b", "", text)
    for ch in "$\\{}[]|*`":
        text = text.replace(ch, "")
    return " ".join(text.split())


def _figure_lines(out_dir: Path, name: str, caption: str) -> list[str]:
    stem = Path(name).with_suffix("")
    vec = [f"[{ext[1:].upper()}]({stem}{ext})" for ext in _VECTOR
           if (out_dir / f"{stem}{ext}").exists()]
    extra = f" ({', '.join(vec)})" if vec else ""
    return [f"![{caption}]({name})", "", f"*Figure `{Path(name).stem}`: {caption}.*{extra}", ""]


def write_report(out_dir: Path, rows: list[Row], status: list[dict], meta: dict) -> None:
    """Write ``report.json`` (the rows, in run order) and ``report.md`` into ``out_dir``.

    ``report.md`` opens with the run's ``meta`` and the verdict counts, then one section
    per dissertation chapter (in order; experiments outside its numbering last), each with
    its verdict summary, and in it each experiment (natural order: fig-2.4 before
    fig-10.3) with its status, its rows and its figures inline with captions (PNG, with
    links to SVG/PDF copies found beside them). ``status`` is `run_experiments`'s list of
    per-experiment records (name, title, seconds, rows, error, optionally figures).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(
        json.dumps([r.to_json() for r in rows], indent=1, sort_keys=False) + "\n"
    )
    per_exp = _split_rows(rows, status)
    figures = sorted((p.name for p in out_dir.glob("*.png")), key=natural_key)
    fig_of, loose = _assign_figures(figures, status, per_exp)

    # experiments (index into status) grouped by chapter, natural order inside
    entries = [(i, s.get("name", f"experiment {i}")) for i, s in enumerate(status)]
    if len(per_exp) > len(status):
        entries.append((len(status), "other rows"))
    chapters: dict[object, list[int]] = {}
    for i, name in entries:
        ch = chapter_of(name)
        if ch is _OTHER:  # named otherwise ("rom-convergence"): use its rows' artifacts
            arts = {chapter_of(_artifact(r.id)) for r in per_exp[i]} - {_OTHER}
            ch = min(arts) if len(arts) == 1 else _OTHER
        chapters.setdefault(ch, []).append(i)
    for v in chapters.values():
        v.sort(key=lambda i: natural_key(entries[i][1]))
    # figures no experiment claims go to the end of their own chapter (fig-6.1 -> 6)
    loose_by_ch: dict[object, list[str]] = {}
    for f in loose:
        ch = chapter_of(Path(f).stem)
        loose_by_ch.setdefault(ch, []).append(f)
        chapters.setdefault(ch, [])
    order = sorted((c for c in chapters if c is not _OTHER)) \
        + ([_OTHER] if _OTHER in chapters else [])

    lines = ["# jaxshape reproduction report", ""]
    for k, v in meta.items():
        lines.append(f"- {k}: {v}")
    n_fail = sum(s.get("error") is not None for s in status)
    n_layout = sum(len(s.get("figure_problems") or {}) for s in status)
    lines += ["", f"**{_summary(rows)}.**"
              + (f" **{n_fail} experiment(s) failed.**" if n_fail else "")
              + (f" **{n_layout} figure(s) with layout problems** (listed under each)."
                 if n_layout else ""), ""]
    lines += ["## Summary by chapter", "",
              "| chapter | experiments | rows | reproduced | differ | held out | computed "
              "| failed |",
              "|---|---|---|---|---|---|---|---|"]
    for ch in order:
        idx = chapters[ch]
        rs = [r for i in idx for r in per_exp[i]]
        c = _counts(rs)
        fails = sum(status[i].get("error") is not None for i in idx if i < len(status))
        label = f"[{ch}. {CHAPTERS[ch]}](#chapter-{ch})" if ch is not _OTHER \
            else "[beyond the dissertation's numbering](#other)"
        lines.append(f"| {label} | {len(idx)} | {len(rs)} | {c['reproduced']} | "
                     f"{c['differ']} | {c['held out']} | {c['computed']} | {fails} |")
    lines.append("")

    for ch in order:
        idx = chapters[ch]
        rs = [r for i in idx for r in per_exp[i]]
        if ch is _OTHER:
            lines += ['<a id="other"></a>', "", "## Other experiments", ""]
        else:
            lines += [f'<a id="chapter-{ch}"></a>', "", f"## Chapter {ch}: {CHAPTERS[ch]}", ""]
        lines += [f"**{_summary(rs)}.**", ""]
        for i in idx:
            if i < len(status):
                s = status[i]
                st = "ok" if s.get("error") is None else f"**FAILED**: {s['error']}"
                lines += [f"### {s.get('name', '')}: {s.get('title', '')}", "",
                          f"{len(per_exp[i])} rows, {s.get('seconds', '—')} s, {st}.", ""]
                title = s.get("title", "") or s.get("name", "")
            else:
                lines += ["### Other rows", ""]
                title = ""
            if per_exp[i]:
                lines += _ROW_HEAD + [_row_line(r) for r in per_exp[i]] + [""]
            probs = (status[i].get("figure_problems") or {}) if i < len(status) else {}
            own = (status[i].get("figure_titles") or {}) if i < len(status) else {}
            several = len(fig_of.get(i, [])) > 1
            for f in fig_of.get(i, []):
                cap = title or Path(f).stem
                if several and own.get(f):  # tell an experiment's figures apart
                    cap = f"{cap}; {_plain(own[f])}"
                lines += _figure_lines(out_dir, f, cap)
                if probs.get(f):
                    lines += [f"Layout check of `{f}`: {len(probs[f])} problem(s): "
                              + "; ".join(probs[f][:5]).replace("|", "/")
                              + (" ..." if len(probs[f]) > 5 else "") + ".", ""]
        if loose_by_ch.get(ch):
            lines += ["### Other figures of this chapter" if ch is not _OTHER
                      else "### Other figures", ""]
            for f in loose_by_ch[ch]:
                lines += _figure_lines(out_dir, f, Path(f).stem)
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------ figure layout check
def _texts_of(fig):
    """(label, artist-or-bbox) for every piece of text a reader must be able to read: the
    figure's titles and texts, and per axes its titles, axis labels, visible tick labels,
    offset texts, annotations and legends (a legend counts as one box)."""
    out = []
    for t in fig.texts:
        out.append(("figure text", t))
    for leg in fig.legends:
        out.append(("figure legend", leg))
    for k, ax in enumerate(fig.axes):
        if not ax.get_visible():
            continue
        name = f"axes {k}" + (f" ({ax.get_title()!r})" if ax.get_title() else "")
        for loc in ("left", "center", "right"):
            t = ax.get_title(loc)
            if t:
                out.append((f"{name} title", {"left": ax._left_title, "center": ax.title,
                                              "right": ax._right_title}[loc]))
        for axis_name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            if not axis.get_visible():
                continue
            out.append((f"{name} {axis_name}-label", axis.label))
            out.append((f"{name} {axis_name} offset text", axis.get_offset_text()))
            lo, hi = sorted(ax.get_xlim() if axis_name == "x" else ax.get_ylim())
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                if not (lo - 1e-9 * (hi - lo) <= tick.get_loc() <= hi + 1e-9 * (hi - lo)):
                    continue  # ticks outside the view are not drawn
                for lab in (tick.label1, tick.label2):
                    if lab.get_visible() and lab.get_text():
                        out.append((f"{name} {axis_name} tick {lab.get_text()!r}", lab))
        for t in ax.texts:
            out.append((f"{name} text {t.get_text()[:30]!r}", t))
        leg = ax.get_legend()
        if leg is not None and leg.get_visible():
            out.append((f"{name} legend", leg))
    return [(lab, a) for lab, a in out
            if a.get_visible() and (not hasattr(a, "get_text") or a.get_text().strip())]


def figure_layout_problems(fig, *, pad: float = 0.5) -> list[str]:
    """The layout problems of a matplotlib figure, as sentences (empty: none).

    Draws the figure (without rendering pixels) and checks, in display coordinates, that
    no two readable texts overlap -- tick labels, axis labels, offset texts, titles, the
    figure's suptitle and texts, annotations, and legends (each legend as one box) --,
    that none leaves the figure's canvas, and that no axis carries an offset or
    scientific-notation label (a "1e-3" at the axis end, apart from the unit in the axis
    label). ``pad`` [pixels] is the overlap two boxes may
    have before it counts (antialiasing slack). `Context.savefig` runs it on every figure
    an experiment saves and records what it finds; the test suite asserts it finds nothing.
    """
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    canvas = fig.bbox
    boxes = []
    for label, artist in _texts_of(fig):
        try:
            bb = artist.get_window_extent(renderer)
        except (RuntimeError, ValueError):
            continue
        if bb.width <= 0 or bb.height <= 0:
            continue
        boxes.append((label, bb))
    problems = []
    for label, artist in _texts_of(fig):
        if label.endswith("offset text"):  # "1e-3" detached from the axis label's unit
            problems.append(f"{label} {artist.get_text()!r}: show the axis in plain units "
                            "(scale the data and name the scale in the axis label)")
    for label, bb in boxes:
        if (bb.x0 < canvas.x0 - pad or bb.y0 < canvas.y0 - pad
                or bb.x1 > canvas.x1 + pad or bb.y1 > canvas.y1 + pad):
            problems.append(f"{label} leaves the figure")
    for i in range(len(boxes)):
        la, a = boxes[i]
        for j in range(i + 1, len(boxes)):
            lb, b = boxes[j]
            w = min(a.x1, b.x1) - max(a.x0, b.x0)
            h = min(a.y1, b.y1) - max(a.y0, b.y0)
            if w > pad and h > pad:
                problems.append(f"{la} overlaps {lb}")
    return problems
