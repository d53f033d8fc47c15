// Score tables as the paper prints them (Tables I and II: position and yaw error per
// method), and their CSV / LaTeX text for download.

export interface ScoreRow {
  rank: number | string;
  method: string;
  user: string;
  scores: Record<string, unknown>;
}

export interface Column { key: string; head: string; latex: string; digits: number }

export const COLUMNS: Column[] = [
  { key: "rms_pos", head: "σ pos (m)", latex: "$\\sigma_{pos}$ [m]", digits: 3 },
  { key: "max_pos", head: "max pos (m)", latex: "max [m]", digits: 3 },
  { key: "rms_yaw_deg", head: "σ yaw (°)", latex: "$\\sigma_{yaw}$ [deg]", digits: 2 },
  { key: "max_yaw_deg", head: "max yaw (°)", latex: "max [deg]", digits: 2 },
  { key: "coverage", head: "coverage", latex: "coverage", digits: 3 },
  { key: "n", head: "scans", latex: "scans", digits: 0 },
];

/** The paper's two tables, printed apart as it prints them: Table I the position error
 * (σ and e_max, metres), Table II the yaw error (σθ and eθ,max, degrees). */
export interface PaperTable { roman: string; title: string; slug: string; columns: Column[] }
const col = (key: string) => COLUMNS.find((c) => c.key === key)!;
export const PAPER_TABLES: PaperTable[] = [
  { roman: "I", title: "Position errors [m]", slug: "position",
    columns: [{ ...col("rms_pos"), head: "σ [m]", latex: "$\\sigma$ [m]" }, { ...col("max_pos"), head: "e_max [m]", latex: "$e_{max}$ [m]" }] },
  { roman: "II", title: "Orientation (yaw) errors [deg]", slug: "yaw",
    columns: [{ ...col("rms_yaw_deg"), head: "σθ [deg]", latex: "$\\sigma_\\theta$ [deg]" },
      { ...col("max_yaw_deg"), head: "eθ,max [deg]", latex: "$e_{\\theta,max}$ [deg]" }] },
];

/** A score's verdict: resolvable when its error is at least the factor x the reference's predicted sigma. */
export function verdictText(v: unknown): string {
  return v === true ? "resolvable" : v === false ? "not resolvable" : "n/a";
}

export function fmt(v: unknown, digits: number): string {
  if (typeof v !== "number" || !Number.isFinite(v)) return "–";
  return v.toFixed(digits);
}

function csvCell(s: string): string {
  return /[",\n]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s;
}

export function toCsv(rows: ScoreRow[], columns: Column[] = COLUMNS): string {
  const head = ["rank", "method", "user", ...columns.map((c) => c.key)];
  const lines = rows.map((r) =>
    [String(r.rank), r.method, r.user, ...columns.map((c) => {
      const v = r.scores[c.key];
      return typeof v === "number" ? String(v) : "";
    })].map(csvCell).join(","),
  );
  return [head.join(","), ...lines].join("\n") + "\n";
}

function latexEscape(s: string): string {
  return s.replace(/([\\&%$#_{}])/g, "\\$1").replace(/~/g, "\\textasciitilde{}");
}

export function toLatex(rows: ScoreRow[], caption: string, columns: Column[] = COLUMNS, label = ""): string {
  const cols = "l" + "r".repeat(columns.length);
  const body = rows
    .map((r) => [latexEscape(r.method), ...columns.map((c) => fmt(r.scores[c.key], c.digits).replace("–", "--"))].join(" & ") + " \\\\")
    .join("\n");
  return [
    "\\begin{table}[t]",
    "\\centering",
    `\\caption{${latexEscape(caption)}}`,
    ...(label ? [`\\label{${label}}`] : []),
    `\\begin{tabular}{${cols}}`,
    "\\hline",
    ["method", ...columns.map((c) => c.latex)].join(" & ") + " \\\\",
    "\\hline",
    body,
    "\\hline",
    "\\end{tabular}",
    "\\end{table}",
    "",
  ].join("\n");
}

export function download(name: string, text: string | Blob, type = "text/plain"): void {
  const blob = typeof text === "string" ? new Blob([text], { type }) : text;
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  a.click();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}
