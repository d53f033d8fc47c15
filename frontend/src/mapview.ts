// The workspace's map: deck.gl in an OrthographicView over the local metric map frame
// (x east, y north, metres; flipY off so north is up). Static layers (map, paths) keep
// their data objects between frames so deck.gl does not re-upload them when the scan
// changes; only the small per-scan layers get new data.
import { Deck, OrthographicView, type Layer } from "@deck.gl/core";
import { LineLayer, PathLayer, ScatterplotLayer } from "@deck.gl/layers";
import type { PredictedEllipse } from "./uncertainty";

export interface PathSpec {
  id: string;
  path: Float32Array; // x0 y0 x1 y1 ...
  colour: [number, number, number];
  width: number;
  visible: boolean;
}

export interface ScanFrame {
  points: Float32Array | null; // map frame, x y ...
  colours: Uint8Array | null; // rgb per point
  particles: Float32Array | null; // map frame x y ...
  ellipse: [number, number][] | null;
  pose: [number, number, number] | null;
  selection: Float32Array | null; // path of the selected range on the reference path
  seenWalls?: Float32Array | null; // map segments (x1 y1 x2 y2 ...) the current scan sees
  predicted?: PredictedEllipse | null; // the reference's predicted 2σ ellipse at the pose
}

export interface MapViewState {
  target: [number, number, number];
  zoom: number;
}

/** What moved the view: the user dragging it (pan) or zooming it (wheel, pinch, double click). */
export type ViewChange = "pan" | "zoom";

const segmentData = (segments: Float32Array) => ({
  length: segments.length / 4,
  attributes: {
    getSourcePosition: { value: segments, size: 2, stride: 16, offset: 0 },
    getTargetPosition: { value: segments, size: 2, stride: 16, offset: 8 },
  },
});

export class MapView {
  readonly deck: Deck<OrthographicView>;
  private staticLayers: Layer[] = [];
  private mapLayer: Layer | null = null;
  private waiters: (() => void)[] = [];
  frames = 0;

  private viewState: MapViewState;
  /** The user moved the view; answers the view state to show (follow mode keeps the centre). */
  onUserView: (vs: MapViewState, change: ViewChange) => MapViewState = (vs) => vs;

  constructor(private readonly parent: HTMLDivElement, bounds: [number, number, number, number]) {
    const [x0, y0, x1, y1] = bounds;
    const w = parent.clientWidth || 800;
    const h = parent.clientHeight || 600;
    const zoom = Math.log2(Math.min(w / Math.max(1, x1 - x0), h / Math.max(1, y1 - y0)) * 0.9);
    this.viewState = { target: [(x0 + x1) / 2, (y0 + y1) / 2, 0], zoom };
    this.deck = new Deck({
      parent,
      // keyboard off: the arrow keys step through scans, they must not pan the map
      views: new OrthographicView({ id: "map", flipY: false, controller: { keyboard: false } }),
      viewState: { ...this.viewState, minZoom: -4, maxZoom: 9 },
      onViewStateChange: ({ viewState, interactionState }) => {
        const vs = viewState as unknown as MapViewState;
        const change: ViewChange = interactionState?.isDragging || interactionState?.isPanning ? "pan" : "zoom";
        this.setView(this.onUserView({ target: [vs.target[0], vs.target[1], 0], zoom: vs.zoom }, change));
      },
      controller: { keyboard: false },
      layers: [],
      useDevicePixels: true,
      // No MSAA and no preserved drawing buffer: in software WebGL (SwiftShader) they double the
      // GPU process's work per frame; lines and dots stay legible without them.
      deviceProps: { webgl: { antialias: false, preserveDrawingBuffer: false } },
      onAfterRender: () => {
        this.frames++;
        const ws = this.waiters;
        this.waiters = [];
        for (const w of ws) w();
      },
      getTooltip: null as never,
    });
  }

  /** The ids of the layers of the last frame (what is drawn: for tests and benchmarks). */
  layerIds(): string[] {
    return ((this.deck.props.layers ?? []) as Layer[]).map((l) => l.id);
  }

  /** The view's centre and zoom (log2 pixels per metre). */
  view(): MapViewState {
    return { target: [...this.viewState.target], zoom: this.viewState.zoom };
  }

  /** The map's size in CSS pixels. */
  size(): { width: number; height: number } {
    return { width: this.parent.clientWidth || 800, height: this.parent.clientHeight || 600 };
  }

  setView(vs: MapViewState): void {
    this.viewState = { target: [vs.target[0], vs.target[1], 0], zoom: Math.min(9, Math.max(-4, vs.zoom)) };
    this.deck.setProps({ viewState: { ...this.viewState, minZoom: -4, maxZoom: 9 } });
  }

  setMap(segments: Float32Array): void {
    this.mapLayer = new LineLayer({
      id: "map",
      data: segmentData(segments),
      getColor: [120, 130, 150],
      getWidth: 1.5,
      widthUnits: "pixels",
    });
  }

  setPaths(paths: PathSpec[]): void {
    this.staticLayers = paths.map(
      (p) =>
        new PathLayer({
          id: `path-${p.id}`,
          data: [p],
          getPath: (d: PathSpec) => d.path as unknown as number[],
          positionFormat: "XY",
          getColor: p.colour,
          getWidth: p.width,
          widthUnits: "pixels",
          visible: p.visible,
          jointRounded: true,
        }),
    );
  }

  /** Draw a frame with the given per-scan content; resolves once deck.gl has rendered it. */
  render(f: ScanFrame): Promise<void> {
    const dynamic: Layer[] = [];
    if (f.seenWalls && f.seenWalls.length >= 4)
      dynamic.push(
        new LineLayer({
          id: "seen-walls",
          data: segmentData(f.seenWalls),
          getColor: [20, 130, 70],
          getWidth: 3,
          widthUnits: "pixels",
        }),
      );
    if (f.selection && f.selection.length >= 4)
      dynamic.push(
        new PathLayer({
          id: "selection",
          data: [f.selection],
          getPath: (d: Float32Array) => d as unknown as number[],
          positionFormat: "XY",
          getColor: [255, 170, 0, 200],
          getWidth: 7,
          widthUnits: "pixels",
        }),
      );
    if (f.particles && f.particles.length)
      dynamic.push(
        new ScatterplotLayer({
          id: "particles",
          data: { length: f.particles.length / 2, attributes: { getPosition: { value: f.particles, size: 2 } } },
          getFillColor: [150, 80, 220, 120],
          getRadius: 2.4,
          radiusUnits: "pixels",
        }),
      );
    if (f.ellipse)
      dynamic.push(
        new PathLayer({
          id: "ellipse",
          data: [f.ellipse],
          getPath: (d: [number, number][]) => d,
          getColor: [130, 60, 210],
          getWidth: 2.5,
          widthUnits: "pixels",
        }),
      );
    if (f.predicted)
      dynamic.push(
        new PathLayer({
          id: "predicted-ellipse",
          data: [f.predicted.ring],
          getPath: (d: [number, number][]) => d,
          getColor: [230, 90, 20],
          getWidth: 2,
          widthUnits: "pixels",
        }),
      );
    if (f.points && f.points.length && f.colours)
      dynamic.push(
        new ScatterplotLayer({
          id: "scan",
          data: {
            length: f.points.length / 2,
            attributes: {
              getPosition: { value: f.points, size: 2 },
              getFillColor: { value: f.colours, size: 3, normalized: true },
            },
          },
          getRadius: 3,
          radiusUnits: "pixels",
          stroked: true,
          getLineColor: [30, 35, 45, 160],
          getLineWidth: 0.5,
          lineWidthUnits: "pixels",
        }),
      );
    if (f.pose) {
      const [x, y, yaw] = f.pose;
      dynamic.push(
        new LineLayer({
          id: "heading",
          data: [0],
          getSourcePosition: () => [x, y],
          getTargetPosition: () => [x + 3 * Math.cos(yaw), y + 3 * Math.sin(yaw)],
          getColor: [220, 30, 30],
          getWidth: 3,
          widthUnits: "pixels",
        }),
        new ScatterplotLayer({
          id: "pose",
          data: [0],
          getPosition: () => [x, y],
          // a ring, not a disc: a converged particle cloud (a few cm) stays visible inside it
          filled: false,
          getLineColor: [220, 30, 30],
          stroked: true,
          lineWidthUnits: "pixels",
          getLineWidth: 2,
          getRadius: 7,
          radiusUnits: "pixels",
        }),
      );
    }
    // No deck.redraw() here: deck.gl takes new layers in its next animation frame, so a redraw now
    // would draw the previous scan once more (two frames per step, docs/benchmarks-ui.md). The
    // promise resolves on the frame that shows this scan; should deck.gl find nothing to draw,
    // a redraw after two animation frames (the layers are taken by then) ends the wait.
    return new Promise((resolve) => {
      this.waiters.push(resolve);
      this.deck.setProps({ layers: [...(this.mapLayer ? [this.mapLayer] : []), ...this.staticLayers, ...dynamic] });
      const before = this.frames;
      requestAnimationFrame(() => requestAnimationFrame(() => {
        if (this.frames === before) this.deck.redraw("scan");
      }));
    });
  }
}
