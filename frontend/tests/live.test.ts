import { describe, expect, it } from "vitest";
import { type EventSourceLike, type LiveDeps, LiveFeed, type Snapshot } from "../src/live";

class FakeSource implements EventSourceLike {
  readyState = 0;
  onopen: ((e: Event) => void) | null = null;
  onerror: ((e: Event) => void) | null = null;
  closed = false;
  private handlers: Record<string, ((e: MessageEvent) => void)[]> = {};
  constructor(readonly url: string) {}
  addEventListener(type: string, fn: (e: MessageEvent) => void): void {
    (this.handlers[type] ??= []).push(fn);
  }
  close(): void {
    this.closed = true;
    this.readyState = 2;
  }
  open(): void {
    this.readyState = 1;
    this.onopen?.(new Event("open"));
  }
  emit(type: string, data: unknown): void {
    for (const fn of this.handlers[type] ?? []) fn(new MessageEvent(type, { data: JSON.stringify(data) }));
  }
  fail(readyState: number): void {
    this.readyState = readyState;
    this.onerror?.(new Event("error"));
  }
}

const snap = (v: number): Snapshot => ({ annotations: [{ id: 1, version: v } as never], consensus: null });

function harness(withSource = true) {
  const sources: FakeSource[] = [];
  const intervals: (() => void)[] = [];
  const timeouts: (() => void)[] = [];
  let polls = 0;
  const deps: LiveDeps = {
    makeSource: withSource ? (url) => { const s = new FakeSource(url); sources.push(s); return s; } : null,
    poll: async () => snap(100 + ++polls),
    every: (fn) => intervals.push(fn),
    cancel: () => {},
    after: (fn) => timeouts.push(fn),
  };
  const seen: number[] = [];
  const feed = new LiveFeed("/api/x/stream", deps, (s) => seen.push(s.annotations[0]!.version));
  return { feed, sources, intervals, timeouts, seen, polls: () => polls };
}

const flush = () => new Promise((r) => setTimeout(r, 0));

describe("LiveFeed", () => {
  it("uses server-sent events and does not poll while they flow", () => {
    const h = harness();
    h.feed.start();
    h.sources[0]!.open();
    h.sources[0]!.emit("snapshot", snap(1));
    h.sources[0]!.emit("snapshot", snap(2));
    h.timeouts.forEach((f) => f()); // the open timeout passes: the stream is open, nothing changes
    expect(h.feed.mode).toBe("sse");
    expect(h.seen).toEqual([1, 2]);
    expect(h.polls()).toBe(0);
    expect(h.intervals).toHaveLength(0);
  });

  it("keeps the stream when it drops after working (EventSource reconnects itself)", () => {
    const h = harness();
    h.feed.start();
    h.sources[0]!.open();
    h.sources[0]!.emit("snapshot", snap(1));
    h.sources[0]!.fail(0); // connecting again
    expect(h.feed.mode).toBe("sse");
    expect(h.sources[0]!.closed).toBe(false);
  });

  it("falls back to polling when the stream is refused", async () => {
    const h = harness();
    h.feed.start();
    h.sources[0]!.fail(2); // e.g. 404 from an older server
    await flush();
    expect(h.feed.mode).toBe("polling");
    expect(h.sources[0]!.closed).toBe(true);
    expect(h.seen).toEqual([101]); // polled at once
    h.intervals[0]!();
    await flush();
    expect(h.seen).toEqual([101, 102]);
  });

  it("falls back when the stream never opens, or keeps failing", async () => {
    const h = harness();
    h.feed.start();
    h.timeouts[0]!();
    expect(h.feed.mode).toBe("polling");
    const k = harness();
    k.feed.start();
    k.sources[0]!.open();
    k.sources[0]!.emit("snapshot", snap(1));
    for (let i = 0; i < 3; i++) k.sources[0]!.fail(0);
    expect(k.feed.mode).toBe("polling");
  });

  it("polls when the browser has no EventSource", async () => {
    const h = harness(false);
    h.feed.start();
    await flush();
    expect(h.feed.mode).toBe("polling");
    expect(h.seen).toEqual([101]);
  });
});
