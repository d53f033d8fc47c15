import { describe, expect, it } from "vitest";
import { errorOf } from "../src/api";

const reply = (status: number, body: string, headers: Record<string, string> = {}) =>
  new Response(body, { status, headers });

describe("errors of the server's limits", () => {
  it("keeps the server's message naming the limit and reads Retry-After", async () => {
    const e = await errorOf(reply(429, JSON.stringify({ detail: "submission quota used up: 2 per day; next slot in 80000 s", code: "quota" }),
      { "Retry-After": "80000", "Content-Type": "application/json" }));
    expect(e.status).toBe(429);
    expect(e.retryAfter).toBe(80000);
    expect(e.message).toBe("submission quota used up: 2 per day; next slot in 80000 s");
    expect(e.body.code).toBe("quota");
  });

  it("adds the wait when the message does not say it", async () => {
    const e = await errorOf(reply(503, JSON.stringify({ detail: "the server did not answer within the limit of 30 s" }),
      { "Retry-After": "5" }));
    expect(e.message).toBe("the server did not answer within the limit of 30 s (try again in 5 s)");
  });

  it("says what a proxy's bare 413 or 504 means", async () => {
    expect((await errorOf(reply(413, "<html>too large</html>"))).message).toBe("413 the request is larger than the server accepts");
    const e = await errorOf(reply(504, ""));
    expect(e.message).toBe("504 the server did not answer in time");
    expect(e.retryAfter).toBeNull();
  });
});
