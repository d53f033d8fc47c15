"""Score tables in the layout of the paper's Tables I and II (and the journal version's reference
validation tables), rendered as Markdown, CSV, LaTeX and JSON strings.

Table I: position errors [m], columns sigma and e_max; Table II: orientation errors [deg],
columns sigma_theta and e_theta,max. One row per method; a method without a score shows "-".
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field


@dataclass
class Column:
    key: str  # key in a row's scores
    text: str  # header in Markdown / CSV
    latex: str  # header in LaTeX
    digits: int | None = None  # fixed decimals; None: SIGNIFICANT digits per value (at least one decimal)


@dataclass
class Table:
    title: str
    caption: str
    columns: list[Column]
    rows: list[dict]  # {"method": str, <column key>: float, ...}
    label: str = ""
    notes: list[str] = field(default_factory=list)

    def _cell(self, row: dict, c: Column) -> str:
        v = row.get(c.key)
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return "-"
        if isinstance(v, str):
            return v
        if isinstance(v, int):
            return str(v)
        return f"{v:.{c.digits if c.digits is not None else decimals(v)}f}"

    def to_markdown(self) -> str:
        head = ["method"] + [c.text for c in self.columns]
        lines = [f"**{self.title}** {self.caption}".rstrip(), "",
                 "| " + " | ".join(head) + " |",
                 "|---|" + "|".join("---:" for _ in self.columns) + "|"]
        for r in self.rows:
            lines.append("| " + " | ".join([_md_escape(r["method"])] + [self._cell(r, c) for c in self.columns]) + " |")
        lines += [""] + [f"{n}" for n in self.notes]
        return "\n".join(lines).rstrip() + "\n"

    def to_csv(self) -> str:
        """Full precision; empty cells for missing scores."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["method"] + [c.key for c in self.columns])
        for r in self.rows:
            vals = []
            for c in self.columns:
                v = r.get(c.key)
                vals.append("" if v is None or (isinstance(v, float) and not math.isfinite(v))
                            else v if isinstance(v, str) else repr(v))
            w.writerow([r["method"]] + vals)
        return buf.getvalue()

    def to_latex(self) -> str:
        spec = "l" + "r" * len(self.columns)
        out = ["\\begin{table}[t]", "\\centering", f"\\caption{{{_tex(self.caption)}}}"]
        if self.label:
            out.append(f"\\label{{{self.label}}}")
        out += [f"\\begin{{tabular}}{{{spec}}}", "\\hline",
                " & ".join(["method"] + [c.latex for c in self.columns]) + " \\\\", "\\hline"]
        for r in self.rows:
            out.append(" & ".join([_tex(r["method"])] + [self._cell(r, c) for c in self.columns]) + " \\\\")
        out += ["\\hline", "\\end{tabular}", "\\end{table}"]
        return "\n".join(out) + "\n"

    def to_dict(self) -> dict:
        def clean(v):
            return None if isinstance(v, float) and not math.isfinite(v) else v

        return {"title": self.title, "caption": self.caption, "columns": [c.key for c in self.columns],
                "units": {c.key: c.text for c in self.columns}, "notes": list(self.notes),
                "rows": [{k: clean(v) for k, v in r.items()} for r in self.rows]}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    def render(self, fmt: str) -> str:
        try:
            return {"md": self.to_markdown, "csv": self.to_csv, "tex": self.to_latex, "json": self.to_json}[fmt]()
        except KeyError:
            raise ValueError(f"table format {fmt!r}: use md, csv, tex or json") from None


SIGNIFICANT = 3  # digits of a score: 1.23 m and 1.38 m stay apart, and a reference's 0.0541 m shows


def decimals(v: float, significant: int = SIGNIFICANT) -> int:
    """Decimals for `significant` digits of v, at least one (the paper's 5.2 m) and at most 6."""
    if v == 0 or not math.isfinite(v):
        return 1
    d = max(1, min(6, significant - 1 - math.floor(math.log10(abs(v)))))
    if d > 1 and round(abs(v), d) >= 10 ** (math.floor(math.log10(abs(v))) + 1):  # 9.9996 -> 10.0, not 10.00
        d -= 1
    return d


def _md_escape(s: str) -> str:
    return str(s).replace("|", "\\|")


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
        "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def _tex(s: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in str(s))


POSITION_COLUMNS = [Column("rms_pos", "σ [m]", r"$\sigma$"), Column("max_pos", "e_max [m]", r"$e_{max}$")]
ORIENTATION_COLUMNS = [Column("rms_yaw_deg", "σθ [deg]", r"$\sigma_\theta$"),
                       Column("max_yaw_deg", "eθ,max [deg]", r"$e_{\theta,max}$")]
EXTRA_COLUMNS = [Column("n", "n", "$n$", 0), Column("coverage", "coverage", "coverage", 3)]


def reference_error_columns(what: str, factor: float) -> list[Column]:
    """The columns beside a score against a reference with a predicted error (docs/reference-error.md):
    the reference's predicted sigma over the scans the method was scored on, the ratio, the verdict."""
    pos = what == "position"
    unit, sfx, sig, tex, tex_ref = (("m", "", "σ", r"\sigma", r"\sigma_{ref}") if pos else
                                    ("deg", "_yaw", "σθ", r"\sigma_\theta", r"\sigma_{\theta,ref}"))
    return [Column(f"reference_sigma{sfx}", f"ref. predicted {sig} [{unit}]", f"${tex_ref}$"),
            Column(f"ratio{sfx}", f"{sig} / ref. {sig}", f"${tex}/{tex_ref}$"),
            Column(f"resolvable{sfx}", f"resolvable (≥ {factor:g}x)", f"resolvable ($\\geq {factor:g}\\times$)")]


def _rows(scores: dict[str, dict], keys) -> list[dict]:
    return [{"method": name, **{k: s.get(k) for k in keys}} for name, s in scores.items()]


def position_table(scores: dict[str, dict], reference: str = "reference", extended: bool = False,
                   roman: str = "I") -> Table:
    """Table I: position errors [m] per method (scores: method -> paper_scores result)."""
    cols = POSITION_COLUMNS + (EXTRA_COLUMNS if extended else [])
    return Table(f"TABLE {roman}", f"Position errors [m] against {reference}.", cols,
                 _rows(scores, [c.key for c in cols]), label=f"tab:position-{_slug(reference)}")


def orientation_table(scores: dict[str, dict], reference: str = "reference", extended: bool = False,
                      roman: str = "II") -> Table:
    """Table II: orientation errors [deg] per method."""
    cols = ORIENTATION_COLUMNS + (EXTRA_COLUMNS if extended else [])
    return Table(f"TABLE {roman}", f"Orientation errors [deg] against {reference}.", cols,
                 _rows(scores, [c.key for c in cols]), label=f"tab:orientation-{_slug(reference)}")


def validation_tables(scores: dict[str, dict], reference: str = "truth") -> tuple[Table, Table]:
    """Tables III and IV (journal version): the reference methods (MCL, map ICP, ...) scored
    against an independent reference, position and orientation."""
    t3 = position_table(scores, reference, roman="III")
    t4 = orientation_table(scores, reference, roman="IV")
    t3.caption = f"Reference validation: position errors [m] against {reference}."
    t4.caption = f"Reference validation: orientation errors [deg] against {reference}."
    return t3, t4


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in s.lower()).strip("-") or "ref"
