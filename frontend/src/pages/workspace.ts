// The supervision workspace: map with the reference (MCL) path, the current scan's
// virtual 2D scan coloured by distance to the nearest wall, particles and covariance;
// the timeline with signal and range tracks; marking with mouse and keyboard; my
// annotation saved with optimistic locking; everyone's ranges and the consensus pushed
// by server-sent events (polled where those fail).
import {
  type Annotation,
  ApiError,
  type Consensus,
  type Dataset,
  type NumArray,
  type TrajectoryInfo,
  type User,
  get,
  getArray,
  getArrayOrNull,
  getOrNull,
  post,
  put,
} from "../api";
import { h, toast } from "../dom";
import {
  type Poses2D,
  SegmentIndex,
  covarianceEllipse,
  distanceColour,
  odometryDisagreement,
  particleSpread,
  posesFrom7,
  rangesWhere,
  sliceScan,
  transformPoints,
} from "../geom";
import { SHORTCUTS, actionFor, clampScan } from "../keys";
import { MapView, type PathSpec, type ScanFrame } from "../mapview";
import { type Label, type ScanRange, applyRange, normalise, setComment } from "../ranges";
import { AnnotationSession, EDITABLE } from "../session";
import { type RangeTrack, type Signal, TimelineView } from "../timelineView";
import { type ViewerInfo, viewerRange, viewerRequest } from "../viewer3d";
import { LiveFeed, type Snapshot, browserDeps } from "../live";

declare global {
  interface Window {
    __refpath?: { firstFrameMs?: number; steps: number[]; renders: number[]; ready: boolean; scan: number; frames: () => number; live?: string };
  }
}

const PATH_COLOURS: [number, number, number][] = [
  [32, 88, 200],
  [230, 120, 20],
  [20, 150, 140],
  [150, 60, 170],
  [120, 120, 120],
  [200, 40, 120],
];

// Arrays the MCL run keeps per scan (the server does not expose them yet: see the report).
const MCL_ARRAYS = ["landmarks", "ess", "n_modes", "covariances", "particles", "weights", "particle_offsets",
  "virtual_points", "virtual_offsets"] as const;
type McArrays = Partial<Record<(typeof MCL_ARRAYS)[number], NumArray>>;

function scanFromHash(): number | null {
  const m = /scan=(\d+)/.exec(location.hash);
  return m ? Number(m[1]) : null;
}

function toFlat(p: Poses2D): Float32Array {
  const out = new Float32Array(p.n * 2);
  for (let i = 0; i < p.n; i++) {
    out[2 * i] = p.x[i]!;
    out[2 * i + 1] = p.y[i]!;
  }
  return out;
}

async function loadMcl(trajId: number): Promise<McArrays | null> {
  const first = await getArrayOrNull(`/api/trajectories/${trajId}/arrays/landmarks.bin`);
  if (!first) return null;
  const out: McArrays = { landmarks: first };
  await Promise.all(
    MCL_ARRAYS.filter((n) => n !== "landmarks").map(async (n) => {
      const a = await getArrayOrNull(`/api/trajectories/${trajId}/arrays/${n}.bin`);
      if (a) out[n] = a;
    }),
  );
  return out;
}

/** Raw scans cut to a wall slice, fetched on demand and around the current scan. */
class SliceCache {
  private done = new Map<number, Float32Array>();
  private inflight = new Map<number, Promise<void>>();
  onLoaded: (scan: number) => void = () => {};
  constructor(private readonly url: (scan: number) => string, private readonly n: number) {}

  get(scan: number): Float32Array | null {
    return this.done.get(scan) ?? null;
  }

  ensure(scan: number): void {
    if (scan < 1 || scan > this.n || this.done.has(scan) || this.inflight.has(scan)) return;
    if (this.inflight.size >= 4) return;
    const p = getArray(this.url(scan))
      .then((a) => {
        this.done.set(scan, sliceScan(a.data as Float32Array));
        this.onLoaded(scan);
      })
      .catch(() => {
        this.done.set(scan, new Float32Array(0));
      })
      .finally(() => this.inflight.delete(scan));
    this.inflight.set(scan, p);
  }

  prefetch(scan: number, ahead = 6): void {
    this.ensure(scan);
    for (let k = 1; k <= ahead; k++) {
      this.ensure(scan + k);
      if (k <= 3) this.ensure(scan - k);
    }
  }
}

/** One scan's MCL arrays (virtual 2D scan, particles, covariance), cut out by the server:
 * the first frame needs a few KB of them, not the whole run's megabytes. */
interface ScanMcl { scan: number; points: Float32Array; particles: Float32Array | null; cov: ArrayLike<number> | null }
async function loadScanMcl(base: string, scan: number): Promise<ScanMcl | null> {
  const one = (a: string, f32 = true) => getArrayOrNull(`${base}/${a}.bin?scan=${scan}${f32 ? "&dtype=float32" : ""}`).catch(() => null);
  const [v, p, c] = await Promise.all([one("virtual_scans"), one("particles"), one("covariances", false)]);
  if (!v) return null;
  return { scan, points: v.data as Float32Array, particles: p ? (p.data as Float32Array) : null, cov: c ? c.data : null };
}

export async function workspacePage(root: HTMLElement, user: User, name: string): Promise<void> {
  const t0 = performance.now();
  const enc = encodeURIComponent(name);
  const [ds, trajs] = await Promise.all([
    get<Dataset>(`/api/datasets/${enc}`),
    get<TrajectoryInfo[]>(`/api/datasets/${enc}/trajectories`),
  ]);
  const n = ds.n_scans;
  const q = new URLSearchParams(location.search);
  const wanted = Number(q.get("traj") ?? NaN);
  const ref =
    trajs.find((t) => t.id === wanted) ?? trajs.find((t) => t.kind === "reference") ?? trajs[0] ?? null;

  const optional = (url: string) => getArrayOrNull(url).catch(() => null); // 403 on hidden parts
  // The first frame needs only the map, the reference path and the current scan: fetch
  // those first (and together); streams, other runs and signals follow after the frame.
  const slices = new SliceCache((s) => `/api/datasets/${enc}/scans/${s}.bin`, n);
  const startScan = clampScan(scanFromHash() ?? 1, n);
  const initialP: Promise<Annotation[]> = ref
    ? get<Annotation[]>(`/api/datasets/${enc}/annotations?trajectory_id=${ref.id}`).catch(() => [])
    : Promise.resolve([]);
  // An MCL reference's artifact (mcl/<run_id>): its arrays cut per scan for the first frame.
  const mclBase = ref && ref.method === "mcl" && ref.run_id
    ? `/api/datasets/${enc}/artifacts/mcl/${encodeURIComponent(ref.run_id)}` : null;
  if (!mclBase) slices.ensure(startScan); // no MCL run: the raw scan's wall slice, at once
  const [mapArr, refArr, firstMcl] = await Promise.all([
    optional(`/api/datasets/${enc}/map.bin`),
    ref ? optional(`/api/trajectories/${ref.id}/poses.bin`) : Promise.resolve(null),
    mclBase ? loadScanMcl(mclBase, startScan) : Promise.resolve(null),
  ]);
  // The whole run's arrays (all scans' virtual scans and particles, the signals): after the
  // first frame when it came per scan; before it only when the per-scan route had nothing.
  let mcl: McArrays | null = null;
  const loadAll = (): Promise<McArrays | null> => (ref ? loadMcl(ref.id).catch(() => null) : Promise.resolve(null));
  let mclAll: Promise<McArrays | null> | null = null;
  if (!firstMcl && mclBase) {
    mclAll = loadAll();
    mcl = await mclAll;
    if (!mcl?.virtual_points) slices.ensure(startScan);
  }
  const later = Promise.all([
    optional(`/api/datasets/${enc}/odometry.bin`),
    optional(`/api/datasets/${enc}/odometry_gyro.bin`),
    optional(`/api/datasets/${enc}/truth.bin`),
    Promise.all(trajs.filter((t) => t !== ref).map(async (t) => ({ t, a: await optional(`/api/trajectories/${t.id}/poses.bin`) }))),
  ]);
  const refPoses = refArr ? posesFrom7(refArr.data, refArr.shape[0] ?? 0) : null;
  const segments = mapArr ? (mapArr.data as Float32Array) : new Float32Array(0);
  const walls = new SegmentIndex(segments, 2.0, 4);

  // ---------- layout ----------
  const mapBox = h("div", { class: "map", "data-testid": "map" });
  const status = h("div", { class: "status", "data-testid": "scan-status" });
  const legend = h("div", { class: "legend" });
  mapBox.append(status, legend);
  const side = h("div", { class: "side" });
  const bottom = h("div", { class: "bottom" });
  const toolbar = h("div", { class: "toolbar" });
  bottom.append(toolbar);
  root.replaceChildren(h("div", { class: "ws" }, mapBox, side, bottom));

  // ---------- map ----------
  let bounds: [number, number, number, number] = [Infinity, Infinity, -Infinity, -Infinity];
  const grow = (x: number, y: number) => {
    bounds = [Math.min(bounds[0], x), Math.min(bounds[1], y), Math.max(bounds[2], x), Math.max(bounds[3], y)];
  };
  for (let i = 0; i + 1 < segments.length; i += 2) grow(segments[i]!, segments[i + 1]!);
  if (refPoses) for (let i = 0; i < refPoses.n; i++) grow(refPoses.x[i]!, refPoses.y[i]!);
  if (!isFinite(bounds[0])) bounds = [-50, -50, 50, 50];
  const view = new MapView(mapBox, bounds);
  view.setMap(segments);

  const paths: PathSpec[] = [];
  if (refPoses)
    paths.push({ id: "ref", path: toFlat(refPoses), colour: [32, 88, 200], width: 2.5, visible: true });
  const streamPath = (id: string, a: NumArray | null, colour: [number, number, number]) => {
    if (a) paths.push({ id, path: toFlat(posesFrom7(a.data, a.shape[0] ?? 0)), colour, width: 1.5, visible: false });
  };
  const pathName = (id: string) =>
    id === "ref"
      ? `${ref?.method || ref?.kind} #${ref?.id} (reference)`
      : id.startsWith("traj-")
        ? (() => {
            const t = trajs.find((x) => `traj-${x.id}` === id);
            return `${t?.method || t?.kind} #${t?.id} (${t?.kind})`;
          })()
        : id;
  view.setPaths(paths);

  // ---------- state ----------
  let scan = startScan;
  let sel: { first: number; last: number } | null = null;
  let playing: number | null = null;
  let annotations: Annotation[] = [];
  let consensus: Consensus | null = null;
  let externalVersion: number | null = null;
  const versions = new Map<number, number>();

  const hasVirtual = () => !!(mcl?.virtual_points && mcl.virtual_offsets);
  const mclExpected = () => hasVirtual() || !!firstMcl; // no raw-scan fallback then

  const sessionApi = {
    create: (ranges: ScanRange[]) =>
      post<Annotation>(`/api/datasets/${enc}/annotations`, { trajectory_id: ref!.id, ranges }),
    update: (id: number, version: number, ranges: ScanRange[]) => put<Annotation>(`/api/annotations/${id}`, { version, ranges }),
    transition: (id: number, action: string, version: number) =>
      post<Annotation>(`/api/annotations/${id}/${action}`, { version }),
  };
  const initial = await initialP;
  annotations = initial;
  // A new annotation starts with every scan valid: supervisors mark what is wrong.
  const allValid = (): ScanRange[] => [{ first: 1, last: n, label: "valid", comment: "" }];
  const session = new AnnotationSession(sessionApi, initial.find((a) => a.user_id === user.id) ?? null, n, allValid());
  const canEdit = user.role === "supervisor" || user.role === "admin";

  // ---------- signals ----------
  let suggested: [number, number][] = [];
  let suggestNote = "";
  const timeline = new TimelineView(bottom, n);
  const computeSignals = (odo: Poses2D | null) => {
    const signals: Signal[] = [];
    if (mcl) {
      const lm = mcl.landmarks!.data;
      signals.push({ name: "landmarks", values: lm, colour: "#2058c8" });
      if (mcl.covariances) {
        const c = mcl.covariances.data;
        signals.push({
          name: "particle spread (m)",
          values: Float64Array.from({ length: n }, (_, i) => Math.sqrt(Math.max(0, c[i * 9]! + c[i * 9 + 4]!))),
          colour: "#9050dc",
        });
      }
      if (mcl.ess) signals.push({ name: "ESS", values: mcl.ess.data, colour: "#14968c" });
      if (mcl.n_modes) signals.push({ name: "modes", values: mcl.n_modes.data, colour: "#e67814" });
      const sorted = Array.from(lm).sort((a, b) => a - b);
      const med = sorted[sorted.length >> 1] ?? 0;
      const modes = mcl.n_modes?.data;
      suggested = rangesWhere(
        Float64Array.from({ length: n }, (_, i) => (lm[i]! < 0.3 * med || (modes && modes[i]! > 1) ? 1 : 0)),
        (v) => v > 0,
      );
      suggestNote = "landmarks < 30 % of the median, or several modes";
    } else if (refPoses && odo && refPoses.n === n && Number.isFinite(refPoses.t[0])) {
      const d = odometryDisagreement(refPoses, odo);
      signals.push({ name: "jump vs odometry (m)", values: d, colour: "#d9463b" });
      const sorted = Array.from(d).sort((a, b) => a - b);
      const thr = Math.max(0.3, 5 * (sorted[sorted.length >> 1] ?? 0));
      suggested = rangesWhere(d, (v) => v > thr);
      suggestNote = `reference increment differs from odometry by > ${thr.toFixed(2)} m`;
    }
    timeline.setSignals(signals, "no signals: no MCL run arrays on the server and no odometry to compare with");
  };
  computeSignals(null);

  // ---------- frame ----------
  const frameFor = (s: number): ScanFrame => {
    const f: ScanFrame = { points: null, colours: null, particles: null, ellipse: null, pose: null, selection: null };
    if (!refPoses || s > refPoses.n) return f;
    const i = s - 1;
    const pose: [number, number, number] = [refPoses.x[i]!, refPoses.y[i]!, refPoses.yaw[i]!];
    f.pose = pose;
    let local: Float32Array | null = null;
    const first = firstMcl && firstMcl.scan === s && !hasVirtual() ? firstMcl : null;
    if (hasVirtual()) {
      const off = mcl!.virtual_offsets!.data;
      local = (mcl!.virtual_points!.data as Float32Array).subarray(2 * off[i]!, 2 * off[i + 1]!);
    } else if (first) {
      local = first.points;
    } else if (!mclExpected()) {
      local = slices.get(s);
      // Neighbours only after the first frame: on two cores they would slow the first scan.
      if (perf.ready) slices.prefetch(s);
      else slices.ensure(s);
    }
    if (local) {
      const pts = transformPoints(local, pose[0], pose[1], pose[2]);
      const col = new Uint8Array((pts.length / 2) * 3);
      for (let k = 0; k < pts.length / 2; k++) {
        const c = distanceColour(walls.distance(pts[2 * k]!, pts[2 * k + 1]!));
        col.set(c, 3 * k);
      }
      f.points = pts;
      f.colours = col;
    }
    const allParticles = mcl?.particles && mcl.particle_offsets ? mcl : null;
    if (allParticles || first?.particles) {
      const off = allParticles ? allParticles.particle_offsets!.data : null;
      const p = off ? allParticles!.particles!.data.subarray(3 * off[i]!, 3 * off[i + 1]!) : first!.particles!;
      const xy = new Float32Array((p.length / 3) * 2);
      for (let k = 0; k < p.length / 3; k++) {
        xy[2 * k] = p[3 * k]!;
        xy[2 * k + 1] = p[3 * k + 1]!;
      }
      f.particles = xy;
      if (!mcl?.covariances && !first?.cov) {
        const w = off && mcl?.weights ? mcl.weights.data.subarray(off[i]!, off[i + 1]!) : null;
        const [mx, my, sxx, sxy, syy] = particleSpread(p, w);
        if (Number.isFinite(mx)) f.ellipse = covarianceEllipse(mx!, my!, sxx!, sxy!, syy!);
      }
    }
    if (mcl?.covariances) {
      const c = mcl.covariances.data;
      f.ellipse = covarianceEllipse(pose[0], pose[1], c[i * 9]!, c[i * 9 + 1]!, c[i * 9 + 4]!);
    } else if (first?.cov && first.cov.length >= 9) {
      const c = first.cov;
      f.ellipse = covarianceEllipse(pose[0], pose[1], c[0]!, c[1]!, c[4]!);
    }
    if (sel) {
      const [a, b] = normalise(sel.first, sel.last);
      const lo = Math.max(0, a - 1);
      const hi = Math.min(refPoses.n, b);
      f.selection = toFlat(refPoses).subarray(2 * lo, 2 * hi);
    }
    return f;
  };

  const perf = { steps: [] as number[], renders: [] as number[], ready: false, scan, firstFrameMs: undefined as number | undefined, frames: () => view.frames };
  window.__refpath = perf;
  let pendingStep: number | null = null;
  const draw = async (): Promise<void> => {
    const tDraw = performance.now();
    const f = frameFor(scan);
    status.textContent = `scan ${scan} / ${n}` + (f.pose ? `  x ${f.pose[0].toFixed(2)}  y ${f.pose[1].toFixed(2)}  yaw ${((f.pose[2] * 180) / Math.PI).toFixed(1)}°` : "");
    status.dataset.scan = String(scan);
    timeline.setCursor(scan);
    timeline.showSelection(sel?.first ?? null, sel?.last ?? null);
    await view.render(f);
    const full = !!f.points || !refPoses;
    if (full) perf.renders.push(performance.now() - tDraw);
    if (pendingStep !== null && full) {
      perf.steps.push(performance.now() - pendingStep);
      pendingStep = null;
    }
    if (perf.firstFrameMs === undefined && full) {
      perf.firstFrameMs = performance.now();
      perf.ready = true;
      performance.mark("refpath-first-frame");
      if (!mclExpected()) slices.prefetch(scan);
    }
  };
  // Redraws for data that arrived (not for a step): at most one per animation frame, as
  // each costs a full WebGL frame (and, in software rendering, a read-back).
  let redrawQueued = false;
  const redraw = () => {
    if (redrawQueued) return;
    redrawQueued = true;
    requestAnimationFrame(() => {
      redrawQueued = false;
      void draw();
    });
  };
  slices.onLoaded = (s) => {
    if (s === scan) void draw();
  };

  const goto = (s: number) => {
    const next = clampScan(s, n);
    if (next === scan) return;
    scan = next;
    perf.scan = scan;
    pendingStep = performance.now();
    history.replaceState(null, "", `${location.pathname}${location.search}#scan=${scan}`);
    void draw();
    renderSide();
  };
  window.addEventListener("hashchange", () => {
    const s = scanFromHash();
    if (s !== null && s !== scan) goto(s);
  });

  // ---------- tracks ----------
  const refreshTracks = () => {
    const tracks: RangeTrack[] = [
      { name: "suggested invalid", ranges: suggested, colour: "#f0a030", note: suggestNote ? "none" : "no signal to suggest from" },
      { name: `mine (${session.annotation?.state ?? "new"})`, ranges: session.ranges, note: "nothing marked" },
    ];
    for (const a of annotations)
      if (a.user_id !== user.id)
        tracks.push({ name: `${a.username} (${a.state})`, ranges: a.ranges as ScanRange[], note: "nothing marked" });
    if (consensus) {
      // Valid ranges green; scans some annotation voted on but not valid red.
      const vv = consensus.votes_valid ?? [];
      const vi = consensus.votes_invalid ?? [];
      const invalid = rangesWhere(
        Float64Array.from({ length: n }, (_, i) => ((vv[i] ?? 0) + (vi[i] ?? 0) > 0 ? 1 : 0)),
        (v) => v > 0,
      ).flatMap(([a, b]) => {
        // subtract the consensus-valid ranges
        let parts: [number, number][] = [[a, b]];
        for (const [va, vb] of consensus!.ranges)
          parts = parts.flatMap(([x, y]): [number, number][] =>
            vb < x || va > y ? [[x, y]] : ([x < va ? [x, va - 1] : null, y > vb ? [vb + 1, y] : null].filter(Boolean) as [number, number][]),
          );
        return parts;
      });
      tracks.push({
        name: `consensus (${consensus.annotation_ids.length})`,
        ranges: [
          ...consensus.ranges.map(([a, b]) => ({ first: a, last: b, label: "valid" as Label, comment: "" })),
          ...invalid.map(([a, b]) => ({ first: a, last: b, label: "invalid" as Label, comment: "" })),
        ],
        note: "no submitted or approved annotations yet",
      });
    }
    timeline.setTracks(tracks);
    timeline.setCursor(scan);
  };

  // ---------- editing ----------
  const label = (l: Label) => {
    if (!canEdit || !ref) return toast("your role cannot mark ranges");
    const [a, b] = sel ? normalise(sel.first, sel.last) : [scan, scan];
    const ok = session.edit((r) => applyRange(r, { first: a, last: b, label: l, comment: "" }));
    if (!ok) return toast(session.conflict ? "resolve the conflict first" : `your annotation is ${session.annotation?.state}; reopen it to edit`);
    sel = null;
    void draw();
  };

  session.onChange = () => {
    refreshTracks();
    renderSide();
  };
  session.onConflict = () => renderSide();
  session.onError = (m) => toast(`could not save: ${m}`, 6000);

  const act = (e: KeyboardEvent) => {
    const tgt = e.target as HTMLElement | null;
    if (tgt && /^(INPUT|TEXTAREA|SELECT)$/.test(tgt.tagName)) return;
    const a = actionFor(e);
    if (!a) return;
    e.preventDefault();
    switch (a.kind) {
      case "step":
        goto(scan + a.delta);
        break;
      case "home":
        goto(1);
        break;
      case "end":
        goto(n);
        break;
      case "setStart":
        sel = { first: scan, last: sel && sel.last >= scan ? sel.last : scan };
        void draw();
        renderSide();
        break;
      case "setEnd":
        sel = { first: sel && sel.first <= scan ? sel.first : scan, last: scan };
        void draw();
        renderSide();
        break;
      case "label":
        label(a.label);
        break;
      case "playPause":
        togglePlay();
        break;
      case "undo":
        if (!session.undo()) toast("nothing to undo");
        break;
      case "redo":
        if (!session.redo()) toast("nothing to redo");
        break;
      case "help":
        showHelp();
        break;
    }
  };
  window.addEventListener("keydown", act);

  timeline.onScan = (s) => goto(s);
  timeline.onSelect = (a, b) => {
    sel = { first: a, last: b };
    void draw();
    renderSide();
  };

  // ---------- play ----------
  const speed = h("select", { "data-testid": "speed", title: "scans per second" },
    ...[1, 2, 5, 10, 20].map((v) => h("option", { value: String(v), ...(v === 5 ? { selected: true } : {}) }, `${v} scans/s`)));
  const playBtn = h("button", { onclick: () => togglePlay() }, "▶ play");
  function togglePlay(): void {
    if (playing !== null) {
      window.clearInterval(playing);
      playing = null;
      playBtn.textContent = "▶ play";
      return;
    }
    playing = window.setInterval(() => {
      if (scan >= n) togglePlay();
      else goto(scan + 1);
    }, 1000 / Number(speed.value));
    playBtn.textContent = "⏸ pause";
  }
  speed.addEventListener("change", () => {
    if (playing !== null) {
      togglePlay();
      togglePlay();
    }
  });

  function showHelp(): void {
    const o = h("div", { class: "overlay", "data-testid": "help", onclick: () => o.remove() },
      h("div", { class: "card" }, h("h3", {}, "Keyboard shortcuts"),
        h("table", {}, ...SHORTCUTS.map((s) => h("tr", {}, h("td", {}, h("span", { class: "kbd" }, s.keys)), h("td", {}, s.what)))),
        h("p", { class: "muted" }, "Drag on the timeline to select a range. A new annotation starts with every scan valid."),
        h("button", {}, "Close")));
    document.body.append(o);
  }

  toolbar.append(
    h("button", { onclick: () => goto(scan - 1), title: "←" }, "◀"),
    h("button", { onclick: () => goto(scan + 1), title: "→" }, "▶"),
    playBtn,
    speed,
    h("span", { class: "muted" }, " | "),
    h("button", { onclick: () => act(new KeyboardEvent("keydown", { key: "[" })) }, "[ start"),
    h("button", { onclick: () => act(new KeyboardEvent("keydown", { key: "]" })) }, "] end"),
    h("button", { onclick: () => label("valid") }, "V valid"),
    h("button", { onclick: () => label("invalid") }, "I invalid"),
    h("button", { onclick: () => session.undo() }, "undo"),
    h("button", { onclick: () => session.redo() }, "redo"),
    h("button", { onclick: () => showHelp() }, "?"),
  );

  // ---------- side panel ----------
  // The panel is rebuilt on every change (a save finishing, a live update): a comment being
  // typed survives that, with its focus and caret, until it is saved or the range changes.
  let commentDraft: { key: string; text: string } | null = null;
  function renderSide(): void {
    const me = session.annotation;
    const cur = session.ranges.find((r) => r.first <= scan && scan <= r.last) ?? null;
    const comment = h("textarea", { rows: "2", style: "width:100%", "data-testid": "comment", placeholder: "why (e.g. MCL lost track under the trees)" });
    const commentKey = cur ? `${cur.first}-${cur.last}` : "";
    const typing = document.activeElement?.getAttribute("data-testid") === "comment";
    const caret = typing ? (document.activeElement as HTMLTextAreaElement).selectionStart : 0;
    comment.value = commentDraft && commentDraft.key === commentKey ? commentDraft.text : (cur?.comment ?? "");
    comment.addEventListener("input", () => { commentDraft = { key: commentKey, text: comment.value }; });
    if (typing) queueMicrotask(() => { comment.focus(); comment.setSelectionRange(caret, caret); });
    const banners: HTMLElement[] = [];
    if (session.conflict) {
      const c = session.conflict;
      banners.push(h("div", { class: "banner conflict", role: "alert", "data-testid": "conflict" },
        h("strong", {}, "Conflict: "),
        `your annotation changed meanwhile (you edited version ${me?.version}, the server has version ${c.version}, ${c.state}). Your last change is not saved.`,
        h("div", { class: "toolbar" },
          h("button", { onclick: () => void session.resolve("merge"), "data-testid": "merge" }, "Merge (my changed scans win)"),
          h("button", { onclick: () => void session.resolve("mine") }, "Keep mine"),
          h("button", { onclick: () => void session.resolve("theirs") }, "Take theirs"))));
    } else if (externalVersion !== null && me && externalVersion > me.version && !session.pending) {
      banners.push(h("div", { class: "banner warn" }, `Your annotation was changed in another window (version ${externalVersion}). `,
        h("button", { onclick: async () => { session.adopt(await get<Annotation>(`/api/annotations/${me.id}`)); externalVersion = null; } }, "Load it")));
    }
    if (!ref) banners.push(h("div", { class: "banner warn" }, "No reference run (MCL) for this dataset yet: nothing to supervise. Run MCL first."));
    if (!mcl && ref) banners.push(h("div", { class: "banner info" }, "No MCL run arrays on the server (virtual scans, particles, signals): showing a wall slice of the raw 3D scan at the reference pose instead."));
    const ag = consensus?.agreement ?? {};
    side.replaceChildren(
      ...banners,
      h("h3", {}, "Dataset"),
      h("div", {}, `${ds.name}: ${n} scans`),
      h("h3", {}, "Reference run"),
      trajs.length
        ? (() => {
            const s = h("select", { "data-testid": "traj" }, ...trajs.map((t) => h("option", { value: String(t.id), ...(t === ref ? { selected: true } : {}) }, `#${t.id} ${t.method || t.kind} (${t.kind})`)));
            s.addEventListener("change", () => {
              const p = new URLSearchParams(location.search);
              p.set("traj", s.value);
              location.search = p.toString();
            });
            return s;
          })()
        : h("div", { class: "muted" }, "no trajectories"),
      h("h3", {}, "Layers"),
      ...paths.map((p) => {
        const cb = h("input", { type: "checkbox", ...(p.visible ? { checked: true } : {}) });
        cb.addEventListener("change", () => {
          p.visible = cb.checked;
          view.setPaths(paths);
          void draw();
        });
        return h("label", { style: "display:block" }, cb, ` ${pathName(p.id)}`);
      }),
      h("h3", {}, `Scan ${scan}`),
      sel ? h("div", { "data-testid": "selection" }, `selection ${Math.min(sel.first, sel.last)}–${Math.max(sel.first, sel.last)} (V / I to label)`) : h("div", { class: "muted" }, "no selection ( [ and ] )"),
      cur
        ? h("div", {}, `in my range ${cur.first}–${cur.last}: `, h("strong", {}, cur.label), comment,
            h("button", {
              onclick: () => {
                const text = comment.value, draft = commentDraft;
                commentDraft = null;
                if (!session.edit((r) => setComment(r, scan, text))) {
                  commentDraft = draft;  // keep what was typed
                  toast("not editable now");
                }
              },
              "data-testid": "save-comment",
            }, "Save comment"))
        : h("div", { class: "muted" }, "not in any of my ranges"),
      h("h3", {}, "My annotation"),
      h("div", { "data-testid": "my-state" },
        me ? h("span", { class: `pill ${me.state}` }, me.state) : h("span", { class: "pill" }, "not started"),
        me ? ` version ${me.version}` : "", session.conflict ? " · NOT saved (conflict)" : session.pending ? " · saving…" : me ? " · saved" : ""),
      me?.review_comment ? h("div", {}, `review: ${me.review_comment}`) : "",
      h("div", { class: "toolbar", style: "padding:4px 0" },
        me && !EDITABLE.has(me.state)
          ? h("button", { onclick: () => void session.transition("reopen").catch((e) => toast(e.message)) }, "Reopen")
          : h("button", {
              class: "primary", "data-testid": "submit", ...(canEdit && ref ? {} : { disabled: true }),
              onclick: () => void session.transition("submit").then(() => toast("submitted for review")).catch((e) => toast(e.message)),
            }, "Submit for review"),
        h("button", { onclick: () => void openViewer(), "data-testid": "open-viewer3d" }, "Open 3D view")),
      h("h3", {}, "Consensus"),
      consensus
        ? h("div", { "data-testid": "consensus" },
            `${consensus.n_valid} of ${consensus.n_scans} scans valid, from ${consensus.annotation_ids.length} annotation(s) (submitted or approved; quorum ${consensus.quorum})`,
            ag.fleiss_kappa !== undefined && ag.fleiss_kappa !== null ? h("div", {}, `Fleiss' κ ${Number(ag.fleiss_kappa).toFixed(2)}, unanimous ${(100 * Number(ag.unanimous_fraction)).toFixed(0)} %`) : null,
            Array.isArray(ag.contested_ranges) && ag.contested_ranges.length ? h("div", {}, `contested: ${(ag.contested_ranges as number[][]).map((r) => r.join("–")).join(", ")}`) : null)
        : h("div", { class: "muted" }, "—"),
      h("h3", {}, "Supervisors"),
      ...annotations.map((a) => h("div", { "data-annotation": a.username }, `${a.username}: `, h("span", { class: `pill ${a.state}` }, a.state), ` v${a.version}, ${a.ranges.filter((r) => r.label === "invalid").length} invalid range(s) `,
        a.state === "submitted" && a.user_id !== user.id && canEdit
          ? h("span", {},
              h("button", { onclick: () => review(a, "approve"), "data-testid": `approve-${a.username}` }, "Approve"), " ",
              h("button", { onclick: () => review(a, "reject") }, "Reject"))
          : "")),
      canEdit && ref
        ? h("div", { class: "toolbar", style: "padding:6px 0" },
            h("button", { onclick: () => void release(), "data-testid": "release" }, "Release mask from approved"))
        : "",
    );
    legend.replaceChildren(
      h("div", {}, h("span", { style: "color:#28c83c" }, "●"), " on a wall ", h("span", { style: "color:#ffc828" }, "●"), " 0.5 m ", h("span", { style: "color:#ff1e28" }, "●"), " ≥ 1 m from a wall"),
      h("div", {}, mclExpected() ? "virtual 2D scan of the MCL run" : "wall slice (0.8–3 m) of the raw scan"),
      mcl?.particles ? h("div", {}, h("span", { style: "color:#9650dc" }, "●"), " particles, 2σ ellipse") : h("div", { class: "muted" }, "no particles (MCL arrays not on the server)"),
    );
  }

  async function review(a: Annotation, action: "approve" | "reject"): Promise<void> {
    const comment = action === "reject" ? (window.prompt(`Why send ${a.username}'s ranges back?`) ?? "") : "";
    try {
      await post(`/api/annotations/${a.id}/${action}`, { version: a.version, comment });
      toast(`${action === "approve" ? "approved" : "rejected"} ${a.username}'s annotation`);
    } catch (e) {
      toast(e instanceof ApiError && e.status === 409 ? `${a.username} changed it meanwhile; look again` : String(e), 6000);
    }
    await poll();
  }

  async function release(): Promise<void> {
    try {
      const m = await post<{ version: number; ranges: number[][] }>(`/api/datasets/${enc}/masks`, { trajectory_id: ref!.id });
      toast(`released mask version ${m.version} (${m.ranges.length} valid range(s))`, 5000);
    } catch (e) {
      toast(e instanceof Error ? e.message : String(e), 6000);
    }
  }

  async function openViewer(): Promise<void> {
    // viser runs on the server's loopback interface; the app starts it and forwards
    // /viewer3d/{id}/ (page and websocket) for this session only.
    if (!ref) return toast("no reference run: nothing to place the scans with");
    const range = viewerRange(sel, scan, n);
    const body = viewerRequest(ref.id, range, paths.filter((p) => p.visible).map((p) => p.id));
    // Opened now, inside the click, so popup blockers let it through; pointed at the viewer once it runs.
    const win = window.open("about:blank", "_blank");
    const status = h("p", { "data-testid": "viewer3d-status" }, "starting the 3D viewer…");
    const o: HTMLElement = h("div", { class: "overlay", "data-testid": "viewer3d", onclick: (e: Event) => e.target === o && o.remove() },
      h("div", { class: "card" }, h("h3", {}, `3D view of scans ${range[0]}–${range[1]}`), status,
        h("p", { class: "muted" }, "Scans coloured by class: ground brown, walls blue, other green; trajectories as lines."),
        h("button", { onclick: () => o.remove() }, "Close")));
    document.body.append(o);
    try {
      const v = await post<ViewerInfo>("/api/viewers", body);
      status.replaceChildren(`${v.reused ? "running" : "started"}: ${v.n_points.toLocaleString()} points. `,
        h("a", { href: v.url, target: "_blank", rel: "noopener", "data-testid": "viewer3d-link" }, "Open the 3D view"),
        " (stops after 10 min unused)");
      if (win) win.location.href = v.url;
    } catch (e) {
      win?.close();
      status.textContent = `could not start the 3D view: ${e instanceof Error ? e.message : String(e)}`;
    }
  }

  // ---------- live updates (server-sent events, else polling) ----------
  async function fetchSnapshot(): Promise<Snapshot> {
    try {
      const [anns, cons] = await Promise.all([
        get<Annotation[]>(`/api/datasets/${enc}/annotations?trajectory_id=${ref!.id}`),
        getOrNull<Consensus>(`/api/datasets/${enc}/consensus?trajectory_id=${ref!.id}&include_submitted=true&per_scan=true`),
      ]);
      return { annotations: anns, consensus: cons };
    } catch (e) {
      if (e instanceof ApiError && e.status === 401) location.reload();
      throw e;
    }
  }
  function applySnapshot(snap: Snapshot): void {
    const anns = snap.annotations;
    for (const a of anns) {
      const before = versions.get(a.id);
      if (before !== undefined && before !== a.version && a.user_id !== user.id) toast(`${a.username} changed their ranges (${a.state})`);
      versions.set(a.id, a.version);
      if (a.user_id === user.id && session.annotation && a.id === session.annotation.id && a.version > session.annotation.version && !session.pending)
        externalVersion = a.version;
    }
    annotations = anns;
    consensus = snap.consensus;
    refreshTracks();
    renderSide();
  }
  const live = ref
    ? new LiveFeed(`/api/datasets/${enc}/annotations/stream?trajectory_id=${ref.id}`, browserDeps(fetchSnapshot), applySnapshot)
    : null;
  async function poll(): Promise<void> {
    await live?.refresh().catch(() => {});
  }
  window.addEventListener("pagehide", () => live?.stop());
  if (window.__refpath) Object.defineProperty(window.__refpath, "live", { get: () => live?.mode ?? "none", configurable: true });

  renderSide();
  refreshTracks();
  await draw();
  live?.start(); // after the first frame: the stream must not queue ahead of the frame's arrays
  // After the first frame: the whole MCL run (every scan's virtual scan and particles, the
  // signals), the other paths, and the signals that need the odometry.
  if (!mcl) {
    mclAll ??= loadAll();
    void mclAll.then((all) => {
      if (!all) return;
      mcl = all;
      computeSignals(null);
      refreshTracks();
      renderSide();
      redraw();
    });
  }
  void Promise.all([later, mclAll ?? Promise.resolve(null)]).then(([[odoArr, gyroArr, truthArr, others]]) => {
    streamPath("odometry", odoArr, [120, 120, 120]);
    streamPath("odometry_gyro", gyroArr, [160, 140, 90]);
    streamPath("truth", truthArr, [20, 160, 60]);
    others.forEach(({ t, a }, i) => streamPath(`traj-${t.id}`, a, PATH_COLOURS[(i + 1) % PATH_COLOURS.length]!));
    view.setPaths(paths);
    computeSignals(odoArr ? posesFrom7(odoArr.data, odoArr.shape[0] ?? 0) : null);
    refreshTracks();
    renderSide();
    redraw();
  });
  console.info(`workspace ready in ${(performance.now() - t0).toFixed(0)} ms`);
}
