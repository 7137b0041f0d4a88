"""Writers for report.md / report.json, and the figure style shared by experiments."""

import json
import math
from pathlib import Path

from .rows import Row


def figure_style():
    """Select the non-interactive backend and a readable default style."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({
        "figure.figsize": (6.4, 4.4), "axes.grid": True, "grid.alpha": 0.3,
        "font.size": 10, "legend.fontsize": 8, "savefig.dpi": 130,
    })
    return plt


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


def write_report(out_dir: Path, rows: list[Row], status: list[dict], meta: dict) -> None:
    """Write ``report.json`` and ``report.md`` into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(
        json.dumps([r.to_json() for r in rows], indent=1, sort_keys=False) + "\n"
    )
    lines = ["# jaxshape reproduction report", ""]
    for k, v in meta.items():
        lines.append(f"- {k}: {v}")
    n_rep = sum(r.verdict == "reproduced" for r in rows)
    n_diff = sum(r.verdict.startswith("differs") for r in rows)
    n_comp = len(rows) - n_rep - n_diff
    lines += ["", f"**{len(rows)} rows: {n_rep} reproduced, {n_diff} differ, "
              f"{n_comp} computed without a published value (held out or beyond the "
              "dissertation).**", ""]
    lines += ["## Experiments", "", "| experiment | title | rows | seconds | status |",
              "|---|---|---|---|---|"]
    for s in status:
        st = "ok" if s["error"] is None else f"FAILED: {s['error']}"
        lines.append(f"| {s['name']} | {s['title']} | {s['rows']} | {s['seconds']} | {st} |")
    lines += ["", "## Rows", "",
              "| id | quantity | unit | dissertation | jaxshape | rel. diff | tol. | verdict | note |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rd = "—" if r.rel_diff is None else f"{100 * r.rel_diff:.3g} %"
        tol = "—" if r.tolerance is None else f"{100 * r.tolerance:.3g} %"
        note = r.note.replace("|", "/").replace("\n", " ")
        lines.append(f"| `{r.id}` | {r.quantity} | {r.unit} | {_fmt(r.reference)} | "
                     f"{_fmt(r.value)} | {rd} | {tol} | {r.verdict} | {note} |")
    figs = sorted(p.name for p in out_dir.glob("*.png"))
    if figs:
        lines += ["", "## Figures", ""]
        lines += [f"![{f}]({f})" for f in figs]
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")
