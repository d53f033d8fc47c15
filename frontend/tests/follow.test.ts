import { describe, expect, it } from "vitest";
import { FOLLOW_DEFAULT_METRES, loadFollowPrefs, metresAt, saveFollowPrefs, zoomFor } from "../src/follow";

class MemStore {
  data = new Map<string, string>();
  getItem(k: string) { return this.data.get(k) ?? null; }
  setItem(k: string, v: string) { this.data.set(k, v); }
}

describe("follow mode's scale", () => {
  it("shows about 40 m by default and converts zoom both ways", () => {
    const s = new MemStore();
    expect(loadFollowPrefs(s, "ann").metres).toBe(FOLLOW_DEFAULT_METRES);
    const z = zoomFor(40, 640);
    expect(2 ** z).toBeCloseTo(16); // 16 px per metre
    expect(metresAt(z, 640)).toBeCloseTo(40);
  });

  it("is remembered per user and clamped", () => {
    const s = new MemStore();
    saveFollowPrefs(s, "ann", { metres: 25 });
    saveFollowPrefs(s, "bob", { metres: 1e9 });
    expect(loadFollowPrefs(s, "ann").metres).toBe(25);
    expect(loadFollowPrefs(s, "bob").metres).toBe(2000);
    s.setItem("refpath.follow.carl", "{not json");
    expect(loadFollowPrefs(s, "carl").metres).toBe(FOLLOW_DEFAULT_METRES);
    expect(loadFollowPrefs(null, "ann").metres).toBe(FOLLOW_DEFAULT_METRES);
  });
});
