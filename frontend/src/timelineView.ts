// The timeline under the map: signal tracks (uPlot) and range tracks (one canvas) over
// the scan index, a cursor at the current scan and drag-to-select. All tracks share
// timeline.ts's axis so a scan sits at the same x in every row.
import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import { type Axis, dragRange, scanAt, xOf } from "./timeline";
import type { ScanRange } from "./ranges";

export const LABEL_W = 150;

export interface Signal {
  name: string;
  values: ArrayLike<number>;
  colour: string;
}

export interface RangeTrack {
  name: string;
  ranges: ScanRange[] | [number, number][]; // labelled, or plain [first, last] pairs
  colour?: string; // for plain pairs
  note?: string;
}

const COLOURS = { valid: "#3fae5a", invalid: "#d9463b" };

export class TimelineView {
  private readonly el: HTMLElement;
  private readonly signalBox: HTMLElement;
  private readonly canvas: HTMLCanvasElement;
  private readonly cursor: HTMLElement;
  private readonly sel: HTMLElement;
  private plots: uPlot[] = [];
  private tracks: RangeTrack[] = [];
  private drag: { x0: number; moved: boolean } | null = null;
  onScan: (scan: number) => void = () => {};
  onSelect: (first: number, last: number) => void = () => {};

  constructor(
    parent: HTMLElement,
    readonly nScans: number,
  ) {
    this.el = document.createElement("div");
    this.el.className = "timeline";
    this.signalBox = document.createElement("div");
    this.canvas = document.createElement("canvas");
    this.canvas.className = "tracks";
    this.canvas.dataset.testid = "timeline";
    this.cursor = document.createElement("div");
    this.cursor.className = "cursor";
    this.sel = document.createElement("div");
    this.sel.className = "selection";
    this.el.append(this.signalBox, this.canvas, this.sel, this.cursor);
    parent.append(this.el);
    this.canvas.addEventListener("mousedown", (e) => this.down(e));
    window.addEventListener("mousemove", (e) => this.move(e));
    window.addEventListener("mouseup", (e) => this.up(e));
    new ResizeObserver(() => this.layout()).observe(this.el);
  }

  axis(): Axis {
    return { nScans: this.nScans, width: Math.max(10, this.el.clientWidth - LABEL_W), left: LABEL_W };
  }

  private localX(e: MouseEvent): number {
    return e.clientX - this.el.getBoundingClientRect().left;
  }

  private down(e: MouseEvent): void {
    if (this.localX(e) < LABEL_W) return;
    this.drag = { x0: this.localX(e), moved: false };
    e.preventDefault();
  }

  private move(e: MouseEvent): void {
    if (!this.drag) return;
    const x = this.localX(e);
    if (Math.abs(x - this.drag.x0) > 3) this.drag.moved = true;
    if (this.drag.moved) {
      const [a, b] = dragRange(this.axis(), this.drag.x0, x);
      this.showSelection(a, b);
    }
  }

  private up(e: MouseEvent): void {
    if (!this.drag) return;
    const x = this.localX(e);
    if (this.drag.moved) {
      const [a, b] = dragRange(this.axis(), this.drag.x0, x);
      this.onSelect(a, b);
    } else this.onScan(scanAt(this.axis(), x));
    this.drag = null;
  }

  setSignals(signals: Signal[], emptyNote: string): void {
    for (const p of this.plots) p.destroy();
    this.plots = [];
    this.signalBox.replaceChildren();
    if (!signals.length) {
      const row = document.createElement("div");
      row.className = "track-note";
      row.textContent = emptyNote;
      this.signalBox.append(row);
      return;
    }
    const xs = Float64Array.from({ length: this.nScans }, (_, i) => i + 1);
    for (const s of signals) {
      const row = document.createElement("div");
      row.className = "signal-row";
      const label = document.createElement("div");
      label.className = "track-label";
      label.textContent = s.name;
      const box = document.createElement("div");
      row.append(label, box);
      this.signalBox.append(row);
      const ys = Float64Array.from({ length: this.nScans }, (_, i) => Number(s.values[i] ?? NaN));
      const opts: uPlot.Options = {
        width: this.axis().width,
        height: 44,
        padding: [2, 0, 2, 0],
        legend: { show: false },
        cursor: { show: false },
        scales: { x: { time: false, range: [0.5, this.nScans + 0.5] } },
        axes: [{ show: false }, { show: false }],
        series: [{}, { stroke: s.colour, width: 1.2, fill: s.colour + "33" }],
      };
      this.plots.push(new uPlot(opts, [xs as unknown as number[], ys as unknown as number[]], box));
    }
  }

  setTracks(tracks: RangeTrack[]): void {
    this.tracks = tracks;
    this.drawTracks();
  }

  private layout(): void {
    for (const p of this.plots) p.setSize({ width: this.axis().width, height: 44 });
    this.drawTracks();
  }

  private drawTracks(): void {
    const rowH = 18;
    const w = this.el.clientWidth;
    const h = Math.max(rowH, this.tracks.length * rowH + 4);
    const dpr = window.devicePixelRatio || 1;
    this.canvas.width = Math.max(1, Math.round(w * dpr));
    this.canvas.height = Math.round(h * dpr);
    this.canvas.style.width = `${w}px`;
    this.canvas.style.height = `${h}px`;
    const g = this.canvas.getContext("2d");
    if (!g) return;
    g.scale(dpr, dpr);
    g.clearRect(0, 0, w, h);
    const ax = this.axis();
    const sw = ax.width / this.nScans;
    g.font = "12px system-ui, sans-serif";
    this.tracks.forEach((t, i) => {
      const y = 2 + i * rowH;
      g.fillStyle = i % 2 ? "#f3f4f7" : "#fafbfc";
      g.fillRect(LABEL_W, y, ax.width, rowH - 2);
      g.fillStyle = "#333";
      g.fillText(t.name, 4, y + 12, LABEL_W - 8);
      for (const r of t.ranges) {
        const [first, last, colour] = Array.isArray(r)
          ? [r[0], r[1], t.colour ?? "#888"]
          : [r.first, r.last, COLOURS[r.label]];
        g.fillStyle = colour;
        g.fillRect(xOf(ax, first), y + 2, Math.max(1, (last - first + 1) * sw), rowH - 6);
      }
      if (t.note && !t.ranges.length) {
        g.fillStyle = "#888";
        g.fillText(t.note, LABEL_W + 6, y + 12);
      }
    });
    this.cursor.style.height = `${this.el.clientHeight}px`;
  }

  setCursor(scan: number): void {
    const ax = this.axis();
    const sw = ax.width / this.nScans;
    this.cursor.style.transform = `translateX(${xOf(ax, scan) + sw / 2 - 1}px)`;
    this.cursor.style.height = `${this.el.clientHeight}px`;
  }

  showSelection(first: number | null, last: number | null): void {
    if (first === null || last === null) {
      this.sel.style.display = "none";
      return;
    }
    const ax = this.axis();
    const sw = ax.width / this.nScans;
    this.sel.style.display = "block";
    this.sel.style.left = `${xOf(ax, Math.min(first, last))}px`;
    this.sel.style.width = `${Math.max(2, (Math.abs(last - first) + 1) * sw)}px`;
    this.sel.style.height = `${this.el.clientHeight}px`;
  }
}
