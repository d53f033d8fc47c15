// Results of a dataset: the leaderboard as the paper prints it, Table I (position error)
// and Table II (yaw error) apart (CSV / LaTeX download each), per-scan position and yaw
// error plots with the invalid scans shaded (PNG / SVG download), and the trajectories
// over the map.
import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import { type TrajectoryInfo, type User, get, getArrayOrNull, getOrNull } from "../api";
import { h } from "../dom";
import { posesFrom7, rangesWhere } from "../geom";
import { PAPER_TABLES, type PaperTable, type ScoreRow, download, fmt, toCsv, toLatex } from "../tables";

interface Leaderboard {
  dataset: string;
  mask_version: number | null;
  metric_version: string;
  rank_by: string;
  rows: (ScoreRow & { score_id: number; trajectory_id: number | null; submission_id: number | null })[];
}

interface MaskRelease {
  version: number;
  ranges: [number, number][];
  n_scans: number;
  note: string;
  created_at: string;
}

const COLS = ["#2058c8", "#e67814", "#14968c", "#9650dc", "#d9463b", "#777"];

function errorPlot(box: HTMLElement, title: string, scans: Float64Array, epos: Float64Array, valid: Float64Array,
  label = "position error (m)", colour = "#2058c8"): uPlot {
  const invalid = rangesWhere(valid, (v) => v < 0.5).map(([a, b]) => [scans[a - 1]!, scans[b - 1]!] as const);
  const opts: uPlot.Options = {
    title,
    width: Math.min(1100, box.clientWidth || 900),
    height: 200,
    scales: { x: { time: false } },
    // three significant digits: uPlot's own labels round millidegree errors to "0"
    axes: [{ label: "scan" }, { label, values: (_u, ticks) => ticks.map((v) => String(Number(v.toPrecision(3)))) }],
    series: [{ label: "scan" }, { label: label.split(" (")[0]!, stroke: colour, width: 1.2 }],
    hooks: {
      drawClear: [
        (u) => {
          // Invalid scans (not in the mask) shaded, as in the paper's plots.
          const g = u.ctx;
          g.save();
          g.fillStyle = "#d9463b22";
          for (const [a, b] of invalid) {
            const x0 = u.valToPos(a - 0.5, "x", true);
            const x1 = u.valToPos(b + 0.5, "x", true);
            g.fillRect(x0, u.bbox.top, x1 - x0, u.bbox.height);
          }
          g.restore();
        },
      ],
    },
  };
  return new uPlot(opts, [Array.from(scans), Array.from(epos)], box);
}

function plotSvg(scans: Float64Array, epos: Float64Array, valid: Float64Array, title: string, unit = "m", colour = "#2058c8"): string {
  const W = 900;
  const H = 220;
  const m = 40;
  const maxE = Math.max(1e-6, ...Array.from(epos).filter(Number.isFinite));
  const x0 = scans[0] ?? 1;
  const x1 = scans[scans.length - 1] ?? 2;
  const X = (s: number) => m + ((s - x0) / Math.max(1, x1 - x0)) * (W - 2 * m);
  const Y = (e: number) => H - m - (e / maxE) * (H - 2 * m);
  const shade = rangesWhere(valid, (v) => v < 0.5)
    .map(([a, b]) => `<rect x="${X(scans[a - 1]! - 0.5)}" y="${m}" width="${X(scans[b - 1]! + 0.5) - X(scans[a - 1]! - 0.5)}" height="${H - 2 * m}" fill="#d9463b" fill-opacity="0.15"/>`)
    .join("");
  const pts = Array.from(scans).map((s, i) => `${X(s).toFixed(1)},${Y(epos[i]!).toFixed(1)}`).join(" ");
  return `<svg xmlns="http://www.w3.org/2000/svg" width="${W}" height="${H}"><text x="${m}" y="20" font-family="sans-serif">${title}</text>${shade}<polyline fill="none" stroke="${colour}" points="${pts}"/><line x1="${m}" y1="${H - m}" x2="${W - m}" y2="${H - m}" stroke="#333"/><line x1="${m}" y1="${m}" x2="${m}" y2="${H - m}" stroke="#333"/><text x="${W - m}" y="${H - 10}" text-anchor="end" font-family="sans-serif" font-size="12">scan</text><text x="4" y="${m - 6}" font-family="sans-serif" font-size="12">${maxE.toFixed(2)} ${unit}</text></svg>`;
}

async function mapCanvas(name: string, trajs: TrajectoryInfo[]): Promise<HTMLElement> {
  const enc = encodeURIComponent(name);
  const seg = await getArrayOrNull(`/api/datasets/${enc}/map.bin`).catch(() => null);
  const paths = await Promise.all(
    trajs.map(async (t) => ({ t, a: await getArrayOrNull(`/api/trajectories/${t.id}/poses.bin`).catch(() => null) })),
  );
  const c = h("canvas", { width: "900", height: "520", "data-testid": "results-map" });
  const g = c.getContext("2d");
  if (!g) return c;
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  const grow = (x: number, y: number) => {
    if (!Number.isFinite(x) || !Number.isFinite(y)) return;
    x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
  };
  const s = seg?.data ?? new Float32Array(0);
  for (let i = 0; i + 1 < s.length; i += 2) grow(s[i]!, s[i + 1]!);
  const ps = paths.filter((p) => p.a).map((p) => ({ t: p.t, p: posesFrom7(p.a!.data, p.a!.shape[0] ?? 0) }));
  for (const { p } of ps) for (let i = 0; i < p.n; i++) grow(p.x[i]!, p.y[i]!);
  if (!Number.isFinite(x0)) return h("p", { class: "muted" }, "no map and no trajectories to draw");
  const k = Math.min((c.width - 20) / Math.max(1, x1 - x0), (c.height - 20) / Math.max(1, y1 - y0));
  const X = (x: number) => 10 + (x - x0) * k;
  const Y = (y: number) => c.height - 10 - (y - y0) * k;
  g.fillStyle = "#fff";
  g.fillRect(0, 0, c.width, c.height);
  g.strokeStyle = "#46506a";
  g.beginPath();
  for (let i = 0; i + 3 < s.length; i += 4) {
    g.moveTo(X(s[i]!), Y(s[i + 1]!));
    g.lineTo(X(s[i + 2]!), Y(s[i + 3]!));
  }
  g.stroke();
  ps.forEach(({ t, p }, j) => {
    g.strokeStyle = COLS[j % COLS.length]!;
    g.lineWidth = 2;
    g.beginPath();
    for (let i = 0; i < p.n; i++) (i ? g.lineTo : g.moveTo).call(g, X(p.x[i]!), Y(p.y[i]!));
    g.stroke();
    g.fillStyle = g.strokeStyle;
    g.fillText(`${t.method || t.kind} #${t.id}`, 14, 18 + 14 * j);
  });
  return c;
}

function paperTable(t: PaperTable, rows: Leaderboard["rows"], name: string): HTMLElement {
  const caption = `${t.title} on ${name}`;
  return h("div", { "data-testid": `table-${t.roman}` },
    h("h3", {}, `Table ${t.roman}: ${t.title}`),
    h("table", {},
      h("tr", {}, h("th", {}, "#"), h("th", {}, "method"), h("th", {}, "by"), ...t.columns.map((c) => h("th", {}, c.head))),
      ...rows.map((r) =>
        h("tr", {}, h("td", {}, String(r.rank)), h("td", {}, r.method), h("td", {}, r.user),
          ...t.columns.map((c) => h("td", {}, fmt(r.scores[c.key], c.digits)))))),
    h("div", { class: "toolbar", style: "padding:8px 0 0" },
      h("button", { onclick: () => download(`${name}-table-${t.roman}-${t.slug}.csv`, toCsv(rows, t.columns), "text/csv") }, "CSV"),
      h("button", { onclick: () => download(`${name}-table-${t.roman}-${t.slug}.tex`, toLatex(rows, caption, t.columns, `tab:${t.slug}-${name}`)) }, "LaTeX")));
}

export async function resultsPage(root: HTMLElement, _user: User, name: string): Promise<void> {
  const enc = encodeURIComponent(name);
  const [board, masks, trajs] = await Promise.all([
    getOrNull<Leaderboard>(`/api/datasets/${enc}/leaderboard?include_runs=true`),
    getOrNull<MaskRelease[]>(`/api/datasets/${enc}/masks`),
    get<TrajectoryInfo[]>(`/api/datasets/${enc}/trajectories`),
  ]);
  const tableCard = h("div", { class: "card", "data-testid": "results-table" }, h("h2", {}, `Results: ${name}`));
  const plotsCard = h("div", { class: "card" }, h("h3", {}, "Per-scan position and yaw error (invalid scans shaded)"));
  const mapCard = h("div", { class: "card" }, h("h3", {}, "Trajectories over the map"));
  root.replaceChildren(tableCard, plotsCard, mapCard);

  const mask = masks?.length ? masks[masks.length - 1]! : null;
  tableCard.append(
    h("p", { class: "muted" },
      mask ? `Scored against mask version ${mask.version} (${mask.ranges.length} valid range(s) of ${mask.n_scans} scans).`
        : "No released mask yet: scores (if any) are against the unmasked reference.",
      board ? ` Metric ${board.metric_version}, ranked by ${board.rank_by}.` : ""),
  );
  if (!board) {
    tableCard.append(h("p", { class: "muted" }, "The server has no leaderboard for this dataset."));
  } else if (!board.rows.length) {
    tableCard.append(h("p", { class: "muted" }, "Nothing scored yet: upload a submission or run a method."));
  } else {
    for (const t of PAPER_TABLES) tableCard.append(paperTable(t, board.rows, name));
    tableCard.append(
      h("h3", {}, "Coverage"),
      h("table", { "data-testid": "table-coverage" },
        h("tr", {}, h("th", {}, "#"), h("th", {}, "method"), h("th", {}, "by"), h("th", {}, "scans scored"), h("th", {}, "coverage")),
        ...board.rows.map((r) => h("tr", {}, h("td", {}, String(r.rank)), h("td", {}, r.method), h("td", {}, r.user),
          h("td", {}, fmt(r.scores.n, 0)), h("td", {}, fmt(r.scores.coverage, 3))))),
      h("div", { class: "toolbar", style: "padding:8px 0 0" },
        h("button", { onclick: () => download(`${name}-results.csv`, toCsv(board.rows), "text/csv") }, "All columns as CSV")),
    );
    for (const r of board.rows.slice(0, 8)) {
      const err = await getArrayOrNull(`/api/scores/${r.score_id}/errors.bin`).catch(() => null);
      if (!err) continue;
      const k = err.shape[0] ?? 0;
      const col = (j: number) => Float64Array.from({ length: k }, (_, i) => Number(err.data[i * 4 + j]));
      const [scans, epos, valid] = [col(0), col(1), col(3)];
      const eyawDeg = Float64Array.from(col(2), (v) => Math.abs(v) * (180 / Math.PI));
      const title = `${r.method} (${r.user})`;
      for (const [what, values, label, unit, colour] of [
        ["position", epos, "position error (m)", "m", "#2058c8"],
        ["yaw", eyawDeg, "yaw error (deg)", "deg", "#e67814"],
      ] as const) {
        const box = h("div", { "data-plot": `${what}-${r.score_id}` });
        plotsCard.append(box);
        const u = errorPlot(box, `${title}: ${what}`, scans, values, valid, label, colour);
        box.append(h("div", { class: "toolbar" },
          h("button", { onclick: () => u.ctx.canvas.toBlob((b) => b && download(`${name}-${r.method}-${what}-errors.png`, b)) }, "PNG"),
          h("button", { onclick: () => download(`${name}-${r.method}-${what}-errors.svg`, plotSvg(scans, values, valid, `${title}: ${what}`, unit, colour), "image/svg+xml") }, "SVG")));
      }
    }
  }
  if (plotsCard.childElementCount === 1) plotsCard.append(h("p", { class: "muted" }, "no per-scan errors to plot"));
  mapCard.append(await mapCanvas(name, trajs));
}
