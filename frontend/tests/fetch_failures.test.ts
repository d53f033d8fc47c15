import { afterEach, describe, expect, it, vi } from "vitest";
import { ApiError, NetworkError, getArrayOrNull, loadArray, settle } from "../src/api";
import { failureText } from "../src/failures";

const bin = (status: number, body: BodyInit | null = null, headers: Record<string, string> = {}) =>
  vi.fn(async () => new Response(body, { status, headers }));

afterEach(() => vi.unstubAllGlobals());

describe("a failed request is not 'no data'", () => {
  it("a 404 is missing, a 403 is missing (forbidden)", async () => {
    vi.stubGlobal("fetch", bin(404, JSON.stringify({ detail: "no such array" })));
    expect(await loadArray("/a.bin")).toEqual({ state: "missing", why: "not found" });
    expect(await getArrayOrNull("/a.bin")).toBeNull();
    vi.stubGlobal("fetch", bin(403, "{}"));
    expect(await loadArray("/a.bin")).toEqual({ state: "missing", why: "forbidden" });
  });

  it("a 500 is a failure, and getArrayOrNull throws it", async () => {
    vi.stubGlobal("fetch", bin(500, JSON.stringify({ detail: "SystemError: AST constructor recursion depth mismatch" })));
    const r = await loadArray("/a.bin");
    expect(r.state).toBe("failed");
    const e = r.state === "failed" ? r.error : null;
    expect(e).toBeInstanceOf(ApiError);
    expect((e as ApiError).status).toBe(500);
    expect(failureText(e)).toBe("the server failed (500): SystemError: AST constructor recursion depth mismatch");
    await expect(getArrayOrNull("/a.bin")).rejects.toMatchObject({ status: 500 });
  });

  it("a dropped connection is a NetworkError naming the URL", async () => {
    vi.stubGlobal("fetch", vi.fn(async () => { throw new TypeError("Failed to fetch"); }));
    const r = await loadArray("/api/datasets/x/map.bin");
    expect(r.state).toBe("failed");
    const e = r.state === "failed" ? r.error : null;
    expect(e).toBeInstanceOf(NetworkError);
    expect((e as ApiError).status).toBe(0);
    expect(failureText(e)).toContain("/api/datasets/x/map.bin");
    expect(failureText(e)).toContain("Failed to fetch");
  });

  it("an array that arrives is ok with its shape", async () => {
    vi.stubGlobal("fetch", bin(200, new Float32Array([1, 2, 3, 4]).buffer, { "X-Array-Shape": "2,2", "X-Array-Dtype": "float32" }));
    const r = await loadArray("/a.bin");
    expect(r.state === "ok" && r.value.shape).toEqual([2, 2]);
  });

  it("settle keeps a 403 a failure where it must not pass for missing", async () => {
    const r = await settle(async () => { throw new ApiError(403, "forbidden", {}); }, false);
    expect(r.state).toBe("failed");
  });
});
