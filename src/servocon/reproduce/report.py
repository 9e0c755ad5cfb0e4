"""The report of a reproduction: one list of sections, rendered as Markdown and as a self-contained HTML page.

The HTML page embeds its figures as base64 PNG data URIs and has no script, no external style sheet and no
link it needs to load: it opens as it is from a file, an e-mail or an archive, and under any content security
policy.  (The browser test checks the rendering of the images from outside the page.)
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Table:
    """A titled table: an introduction, a header and rows of cells (text)."""

    title: str
    intro: str
    header: list[str]
    rows: list[list[str]]


@dataclass(frozen=True)
class FigureEntry:
    """A figure of the report: its file (relative to the report), caption and PNG bytes."""

    path: str
    title: str
    caption: str
    png: bytes


@dataclass
class Document:
    """Everything the report shows, in order."""

    title: str
    summary: list[str]
    tables: list[Table]
    figures: list[FigureEntry]
    notes: list[str] = field(default_factory=list)


def verdict(ok: bool | None) -> str:
    return "-" if ok is None else ("yes" if ok else "**NO**")


def comparison_table(comparisons) -> Table:
    rows = [
        [c.quantity, c.source, c.paper, c.servocon, "-" if c.difference is None else f"{c.difference:.2e}",
         "-" if c.tolerance is None else f"{c.tolerance:.1e}", verdict(c.ok), c.note]
        for c in comparisons
    ]  # fmt: skip
    return Table(
        "Numbers the paper states",
        "Each number the paper states beside servocon's value and the difference. Tolerances: half a unit in the "
        "last printed digit of a printed number; rounding for positions, which a flat problem fixes algebraically; "
        "for velocities and inputs at t = τ, the O(Δt) error of the paper's scheme (backward Euler) at the kink of "
        "the inputs, stated in the note.",
        ["quantity", "source", "paper", "servocon", "difference", "tolerance", "agrees", "note"],
        rows,
    )


def classification_table(classifications) -> Table:
    def flat(value: bool) -> str:
        return "flat" if value else "non-flat"

    rows = [
        [c.case, c.paper[0], c.servocon[0], flat(c.paper[1]), flat(c.servocon[1]) + (
            "" if c.servocon[3] is None else f" (r = {c.servocon[3]})"), c.paper[2], str(c.servocon[2]),
         c.servocon[4], verdict(c.ok)]
        for c in classifications
    ]  # fmt: skip
    return Table(
        "Realization, index and flatness of each case",
        "The paper's classification (Sects. 3.4 and 4, Table 2) beside servocon's analysis (`problem.analyze()`). "
        "The paper gives the index of DAE (11) as 3 for orthogonal realization and larger otherwise.",
        ["case", "realization (paper)", "realization (servocon)", "flatness (paper)", "flatness (servocon)",
         "index (paper)", "index (servocon)", "internal dynamics (servocon)", "agrees"],
        rows,
    )  # fmt: skip


def _relative(error: float, scale: float) -> str:
    return f"{error:.2e} ({error / scale:.1e} rel.)" if scale > 0 else f"{error:.2e}"


def accuracy_table(runs, references) -> Table:
    """Each solve against its closed form, the independent verification's verdict and the solve's settings."""
    rows = []
    for key, run in runs.items():
        r, closed = run.result, references.get(key)
        p = r.provenance
        errors = ["-", "-", "-"]
        if closed is not None:
            errors = [
                _relative(float(np.max(np.abs(a - b))), float(np.max(np.abs(b))))
                for a, b in ((r.q, closed.q), (r.v, closed.v), (r.u, closed.u))
            ]
        check = r.verification
        rows.append(
            [f"{run.case.model}, {run.case.label}", f"{p.get('formulation')}, {p.get('method')}, Δt = {p.get('dt')}",
             str(len(r.t)), closed.label if closed is not None else "none (no closed form)", *errors,
             "-" if check is None else ("ok" if check.ok else "**FAILED**"), "-" if check is None else str(check)]
        )  # fmt: skip
    return Table(
        "What servocon adds: accuracy and verification",
        "Each solve against a closed form that shares nothing with servocon's models or solvers "
        "(`servocon.reproduce.closed_forms`: derived from Newton's laws of each body with sympy; the damped "
        "two-mass system's internal dynamics integrated by scipy's DOP853), and the independent verification of "
        "each result (equations of motion with independently computed derivatives, tracking, and a forward "
        "simulation of the plant driven by the computed inputs). The arm has no closed form: its verification "
        "is the check.",
        ["case", "formulation, method, step", "points", "closed form", "max |q - q_cf|", "max |v - v_cf|",
         "max |u - u_cf|", "verification", "verification details"],
        rows,
    )  # fmt: skip


def timing_table(runs, figure_seconds: float, total_seconds: float) -> Table:
    rows = [
        [f"{run.case.model}, {run.case.label}", *(f"{run.seconds[k]:.3f}" for k in ("load", "analyze", "solve"))]
        for run in runs.values()
    ]
    rows.append(["figures (all)", "-", "-", f"{figure_seconds:.3f}"])
    rows.append(["whole reproduction", "-", "-", f"{total_seconds:.3f}"])
    return Table(
        "Timings",
        "Wall-clock seconds on this machine (the first load of a model includes its symbolic derivation and "
        "compilation unless servocon's disk cache holds them).",
        ["case", "load [s]", "analyze [s]", "solve [s]"],
        rows,
    )


# -- Markdown -------------------------------------------------------------------------------------------------
def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown(document: Document) -> str:
    lines = [f"# {document.title}", ""]
    for paragraph in document.summary:
        lines += [paragraph, ""]
    for table in document.tables:
        lines += [f"## {table.title}", "", table.intro, ""]
        lines.append("| " + " | ".join(_md_cell(h) for h in table.header) + " |")
        lines.append("|" + "---|" * len(table.header))
        lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in table.rows]
        lines.append("")
    lines += ["## Figures", ""]
    for figure in document.figures:
        lines += [f"### {figure.title}", "", f"![{figure.title}]({figure.path})", "", figure.caption, ""]
    if document.notes:
        lines += ["## Notes", "", *(f"- {n}" for n in document.notes), ""]
    return "\n".join(lines)


# -- HTML ------------------------------------------------------------------------------------------------------
STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1150px; margin: 1.5em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.82em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
td.no { background: #fdd; font-weight: bold; }
td.yes { background: #dfd; }
figure { margin: 1.5em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #444; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""


def _inline(text: str) -> str:
    """HTML of a cell: escaped, with Markdown's `code` and **bold** kept."""
    out = html.escape(str(text))
    parts = out.split("`")
    out = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    parts = out.split("**")
    return "".join(f"<strong>{p}</strong>" if i % 2 else p for i, p in enumerate(parts))


def _html_cell(text: str) -> str:
    css = {"yes": ' class="yes"', "ok": ' class="yes"', "**NO**": ' class="no"', "**FAILED**": ' class="no"'}
    return f"<td{css.get(text, '')}>{_inline(text)}</td>"


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def html_page(document: Document) -> str:
    body = [f"<h1>{_inline(document.title)}</h1>", *(f"<p>{_inline(s)}</p>" for s in document.summary)]
    for table in document.tables:
        body += [f"<h2>{_inline(table.title)}</h2>", f"<p>{_inline(table.intro)}</p>", "<table>"]
        body.append("<tr>" + "".join(f"<th>{_inline(h)}</th>" for h in table.header) + "</tr>")
        body += ["<tr>" + "".join(_html_cell(c) for c in row) + "</tr>" for row in table.rows]
        body.append("</table>")
    body.append("<h2>Figures</h2>")
    for figure in document.figures:
        body += [
            "<figure>",
            f'<img src="{data_uri(figure.png)}" alt="{html.escape(figure.title)}">',
            f"<figcaption><strong>{_inline(figure.title)}.</strong> {_inline(figure.caption)}</figcaption>",
            "</figure>",
        ]
    if document.notes:
        body += ["<h2>Notes</h2>", "<ul>", *(f"<li>{_inline(n)}</li>" for n in document.notes), "</ul>"]
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(document.title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )
