// Live annotations and consensus for the workspace: server-sent events when the server
// and browser have them, else (or when the stream fails) polling every few seconds.
import type { Annotation, Consensus } from "./api";

export interface Snapshot {
  annotations: Annotation[];
  consensus: Consensus | null;
}

/** The part of EventSource used here (tests pass a fake). */
export interface EventSourceLike {
  readonly readyState: number; // 0 connecting, 1 open, 2 closed
  onopen: ((e: Event) => void) | null;
  onerror: ((e: Event) => void) | null;
  addEventListener(type: string, fn: (e: MessageEvent) => void): void;
  close(): void;
}

export interface LiveDeps {
  makeSource: ((url: string) => EventSourceLike) | null; // null: no EventSource in this browser
  poll: () => Promise<Snapshot>;
  every: (fn: () => void, ms: number) => number;
  cancel: (id: number) => void;
  after: (fn: () => void, ms: number) => number;
}

export const browserDeps = (poll: () => Promise<Snapshot>): LiveDeps => ({
  makeSource: typeof EventSource === "undefined" ? null : (url) => new EventSource(url),
  poll,
  every: (fn, ms) => window.setInterval(fn, ms),
  cancel: (id) => window.clearInterval(id),
  after: (fn, ms) => window.setTimeout(fn, ms),
});

const CLOSED = 2;

export class LiveFeed {
  mode: "idle" | "sse" | "polling" | "stopped" = "idle";
  private source: EventSourceLike | null = null;
  private timer: number | null = null;
  private failures = 0; // errors since the last message: the stream keeps failing to connect

  constructor(
    private readonly url: string,
    private readonly deps: LiveDeps,
    private readonly onSnapshot: (s: Snapshot) => void,
    // openTimeoutMs: the server sends a snapshot at once; none by then (a buffering proxy,
    // a request queued behind the page's array downloads for too long): poll instead.
    private readonly opts = { pollMs: 2000, openTimeoutMs: 15000, maxFailures: 3 },
  ) {}

  start(): void {
    if (!this.deps.makeSource) return this.startPolling();
    const es = this.deps.makeSource(this.url);
    this.source = es;
    this.mode = "sse";
    let opened = false; // a snapshot arrived
    let connected = false; // the response started
    es.onopen = () => {
      connected = true;
    };
    es.addEventListener("snapshot", (e) => {
      opened = true;
      this.failures = 0;
      this.onSnapshot(JSON.parse(e.data) as Snapshot);
    });
    es.onerror = () => {
      // Refused (401/403/404: closed for good) or a stream that never gets going: poll
      // instead. A stream that ends normally is reopened by EventSource itself.
      this.failures++;
      if (es.readyState === CLOSED || !connected || this.failures >= this.opts.maxFailures) this.fallBack();
    };
    this.deps.after(() => {
      if (this.source === es && !opened) this.fallBack();
    }, this.opts.openTimeoutMs);
  }

  /** One snapshot now, whatever the mode (e.g. right after my own review action). */
  async refresh(): Promise<void> {
    this.onSnapshot(await this.deps.poll());
  }

  stop(): void {
    this.source?.close();
    this.source = null;
    if (this.timer !== null) this.deps.cancel(this.timer);
    this.timer = null;
    this.mode = "stopped";
  }

  private fallBack(): void {
    if (this.mode !== "sse") return;
    this.source?.close();
    this.source = null;
    this.startPolling();
  }

  private startPolling(): void {
    this.mode = "polling";
    const tick = () => void this.deps.poll().then(this.onSnapshot, () => {});
    tick();
    this.timer = this.deps.every(tick, this.opts.pollMs);
  }
}
