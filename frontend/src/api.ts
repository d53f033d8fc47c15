// The server's REST API as the UI uses it: JSON with the session cookie plus the CSRF
// header on state-changing requests, and raw little-endian arrays (shape and dtype in
// headers) for everything bulky.

export interface User {
  id: number;
  username: string;
  role: string;
}

export interface Dataset {
  id: number;
  name: string;
  n_scans: number;
  hidden: boolean;
  manifest: Record<string, unknown>;
}

export interface TrajectoryInfo {
  id: number;
  kind: string;
  method: string;
  run_id: string;
  n_poses: number;
  meta: Record<string, unknown>;
}

export interface ServerRange {
  first: number;
  last: number;
  label: "valid" | "invalid";
  comment?: string;
}

export interface Annotation {
  id: number;
  trajectory_id: number;
  user_id: number;
  username: string;
  state: string;
  version: number;
  ranges: ServerRange[];
  review_comment: string;
  updated_at: string;
}

export interface Consensus {
  quorum: number;
  n_scans: number;
  n_valid: number;
  ranges: [number, number][];
  annotation_ids: number[];
  agreement: Record<string, unknown>;
  votes_valid?: number[];
  votes_invalid?: number[];
}

export class ApiError extends Error {
  constructor(
    readonly status: number,
    message: string,
    readonly body: Record<string, unknown>,
    /** seconds the server asks to wait (429 rate limit or quota, 503 time limit), from Retry-After */
    readonly retryAfter: number | null = null,
  ) {
    super(message);
  }
}

// For answers without the API's JSON detail (e.g. a reverse proxy's own error page).
const STATUS_TEXT: Record<number, string> = {
  408: "the request took too long",
  413: "the request is larger than the server accepts",
  429: "too many requests",
  502: "the server is not reachable",
  503: "the server did not answer in time or is unavailable",
  504: "the server did not answer in time",
};

/** The request never got an answer (server down, connection reset, offline): status 0. */
export class NetworkError extends ApiError {
  constructor(url: string, cause: unknown) {
    super(0, `network failure: no answer from the server for ${url} (${cause instanceof Error ? cause.message : String(cause)})`, {});
  }
}

/** 404 (or 405, an endpoint this server does not have): the thing is not there. */
export const isMissing = (e: unknown): boolean => e instanceof ApiError && (e.status === 404 || e.status === 405);

/** 403: there, but not for this user (e.g. a hidden dataset part). */
export const isForbidden = (e: unknown): boolean => e instanceof ApiError && e.status === 403;

/** A fetch that ended in one of three ways the UI must keep apart: got it, the server
 * says it is not there, or the request failed (5xx, network, anything else) and may be retried. */
export type Loaded<T> =
  | { state: "ok"; value: T }
  | { state: "missing"; why: "not found" | "forbidden" }
  | { state: "failed"; error: Error };

/** The outcome of `load()` as a Loaded (403 counts as missing only when `forbiddenIsMissing`). */
export async function settle<T>(load: () => Promise<T>, forbiddenIsMissing = true): Promise<Loaded<T>> {
  try {
    return { state: "ok", value: await load() };
  } catch (e) {
    if (isMissing(e)) return { state: "missing", why: "not found" };
    if (forbiddenIsMissing && isForbidden(e)) return { state: "missing", why: "forbidden" };
    return { state: "failed", error: e instanceof Error ? e : new Error(String(e)) };
  }
}

export const valueOf = <T>(l: Loaded<T>): T | null => (l.state === "ok" ? l.value : null);

/** fetch(), with a refused connection turned into a NetworkError naming the URL. */
async function send(url: string, init: RequestInit): Promise<Response> {
  try {
    return await fetch(url, init);
  } catch (e) {
    if (e instanceof DOMException && e.name === "AbortError") throw e;
    throw new NetworkError(url, e);
  }
}

export interface NumArray {
  data: Float32Array | Float64Array | Int32Array | Uint8Array;
  shape: number[];
}

let csrf: string | null = null;

export function setCsrf(token: string | null): void {
  csrf = token;
}

export async function errorOf(r: Response): Promise<ApiError> {
  let body: Record<string, unknown> = {};
  try {
    body = (await r.json()) as Record<string, unknown>;
  } catch {
    /* not JSON */
  }
  const wait = Number.parseInt(r.headers.get("Retry-After") ?? "", 10);
  const retryAfter = Number.isFinite(wait) ? wait : null;
  let detail = typeof body.detail === "string" ? body.detail : `${r.status} ${STATUS_TEXT[r.status] ?? r.statusText}`;
  if (retryAfter !== null && !/try again|next slot/.test(detail)) detail += ` (try again in ${retryAfter} s)`;
  return new ApiError(r.status, detail, body, retryAfter);
}

export async function request<T>(method: string, url: string, body?: unknown): Promise<T> {
  const headers: Record<string, string> = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (method !== "GET" && csrf) headers["X-CSRF-Token"] = csrf;
  const r = await send(url, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
    credentials: "same-origin",
  });
  if (!r.ok) throw await errorOf(r);
  if (r.status === 204) return undefined as T;
  return (await r.json()) as T;
}

export const get = <T>(url: string) => request<T>("GET", url);
export const post = <T>(url: string, body?: unknown) => request<T>("POST", url, body ?? {});
export const put = <T>(url: string, body: unknown) => request<T>("PUT", url, body);

const TYPED: Record<string, (b: ArrayBuffer) => NumArray["data"]> = {
  float32: (b) => new Float32Array(b),
  float64: (b) => new Float64Array(b),
  int32: (b) => new Int32Array(b),
  // Offsets and counts often come as int64; the UI indexes with plain numbers.
  int64: (b) => Float64Array.from(new BigInt64Array(b), Number),
  uint8: (b) => new Uint8Array(b),
  bool: (b) => new Uint8Array(b),
};

export function parseArray(buf: ArrayBuffer, shapeHeader: string | null, dtype: string | null): NumArray {
  const make = TYPED[dtype ?? "float32"];
  if (!make) throw new Error(`array dtype ${dtype} not supported by the UI`);
  const data = make(buf);
  const shape = (shapeHeader ?? String(data.length))
    .split(",")
    .filter((s) => s.trim() !== "")
    .map(Number);
  return { data, shape };
}

export async function getArray(url: string): Promise<NumArray> {
  const r = await send(url, { credentials: "same-origin" });
  if (!r.ok) throw await errorOf(r);
  return parseArray(await r.arrayBuffer(), r.headers.get("X-Array-Shape"), r.headers.get("X-Array-Dtype"));
}

/** The array, or null when the server answers 404 (not there, or no such endpoint yet);
 * any other failure (5xx, network) is thrown: it is not "no data". */
export async function getArrayOrNull(url: string): Promise<NumArray | null> {
  try {
    return await getArray(url);
  } catch (e) {
    if (isMissing(e)) return null;
    throw e;
  }
}

export async function getOrNull<T>(url: string): Promise<T | null> {
  try {
    return await get<T>(url);
  } catch (e) {
    if (isMissing(e)) return null;
    throw e;
  }
}

/** An array as a Loaded: missing on 404 / 403, failed on anything else. */
export const loadArray = (url: string): Promise<Loaded<NumArray>> => settle(() => getArray(url));

export async function me(): Promise<User | null> {
  try {
    const r = await get<{ user: User; csrf_token: string | null }>("/api/auth/me");
    setCsrf(r.csrf_token);
    return r.user;
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) return null;
    throw e;
  }
}

export async function login(username: string, password: string): Promise<User> {
  const r = await post<{ user: User; csrf_token: string }>("/api/auth/login", { username, password });
  setCsrf(r.csrf_token);
  return r.user;
}

export async function logout(): Promise<void> {
  await post("/api/auth/logout");
  setCsrf(null);
}
