// My annotation of one reference run: local edits with undo/redo (history.ts), saved to
// the server one request at a time with the version I last saw (optimistic lock). A 409
// stops saving and hands the server's current annotation to `onConflict`, which resolves
// it with keepMine / takeTheirs / merge.
import { ApiError, type Annotation, type ServerRange } from "./api";
import { History } from "./history";
import { mergeThreeWay } from "./merge";
import { type ScanRange } from "./ranges";

export interface SessionApi {
  create(ranges: ServerRange[]): Promise<Annotation>;
  update(id: number, version: number, ranges: ServerRange[]): Promise<Annotation>;
  transition(id: number, action: "submit" | "reopen", version: number): Promise<Annotation>;
}

export const EDITABLE = new Set(["draft", "rejected"]);

export function fromServer(rs: ServerRange[]): ScanRange[] {
  return rs.map((r) => ({ first: r.first, last: r.last, label: r.label, comment: r.comment ?? "" }));
}

export class AnnotationSession {
  readonly history: History<ScanRange[]>;
  annotation: Annotation | null;
  private base: ScanRange[]; // the ranges at annotation.version
  private saving: Promise<void> | null = null;
  private dirty = false;
  conflict: Annotation | null = null;
  onChange: () => void = () => {};
  onConflict: (theirs: Annotation) => void = () => {};
  onError: (message: string) => void = () => {};

  constructor(
    private readonly api: SessionApi,
    annotation: Annotation | null,
    readonly nScans: number,
    blank: ScanRange[] = [], // what a new annotation starts from (e.g. every scan valid)
  ) {
    this.annotation = annotation;
    this.base = annotation ? fromServer(annotation.ranges) : blank;
    this.history = new History<ScanRange[]>(this.base);
  }

  get ranges(): ScanRange[] {
    return this.history.value;
  }

  get editable(): boolean {
    return !this.annotation || EDITABLE.has(this.annotation.state);
  }

  get pending(): boolean {
    return this.dirty || this.saving !== null;
  }

  /** Apply an edit (a function of the current ranges); false if the annotation is locked. */
  edit(f: (r: ScanRange[]) => ScanRange[]): boolean {
    if (!this.editable || this.conflict) return false;
    this.history.push(f(this.history.value));
    this.changed();
    return true;
  }

  undo(): boolean {
    if (!this.editable || !this.history.canUndo) return false;
    this.history.undo();
    this.changed();
    return true;
  }

  redo(): boolean {
    if (!this.editable || !this.history.canRedo) return false;
    this.history.redo();
    this.changed();
    return true;
  }

  private changed(): void {
    this.dirty = true;
    this.onChange();
    void this.flush();
  }

  /** Save until the server has what is on screen (or a conflict stops us). */
  async flush(): Promise<void> {
    if (this.saving) return this.saving;
    if (!this.dirty || this.conflict) return;
    // Not `finally { saving = null }` inside the IIFE alone: a body that finishes
    // synchronously would clear `saving` before it is assigned.
    let run: Promise<void> | null = null;
    run = (async () => {
      await Promise.resolve();
      try {
        while (this.dirty && !this.conflict) {
          this.dirty = false;
          const ranges = this.history.value;
          const body: ServerRange[] = ranges.map((r) => ({ ...r }));
          try {
            const a = this.annotation
              ? await this.api.update(this.annotation.id, this.annotation.version, body)
              : await this.api.create(body);
            this.annotation = a;
            this.base = ranges;
          } catch (e) {
            if (e instanceof ApiError && e.status === 409 && e.body.current) {
              this.conflict = e.body.current as Annotation;
              this.onConflict(this.conflict);
            } else {
              this.dirty = true;
              this.onError(e instanceof Error ? e.message : String(e));
              break;
            }
          }
        }
      } finally {
        if (this.saving === run) this.saving = null;
        this.onChange();
      }
    })();
    this.saving = run;
    return run;
  }

  /** Resolve a conflict: "mine" overwrites, "theirs" drops my edit, "merge" combines per scan. */
  async resolve(choice: "mine" | "theirs" | "merge"): Promise<void> {
    const theirs = this.conflict;
    if (!theirs) return;
    const theirRanges = fromServer(theirs.ranges);
    const next =
      choice === "mine"
        ? this.history.value
        : choice === "theirs"
          ? theirRanges
          : mergeThreeWay(this.base, this.history.value, theirRanges, this.nScans);
    this.annotation = theirs;
    this.base = theirRanges;
    this.conflict = null;
    if (choice === "theirs") {
      this.history.push(theirRanges);
      this.dirty = false;
      this.onChange();
      return;
    }
    this.history.push(next);
    this.dirty = true;
    await this.flush();
  }

  /** Adopt the server's state of my annotation (e.g. after a reload), dropping local history. */
  adopt(a: Annotation): void {
    this.annotation = a;
    this.base = fromServer(a.ranges);
    this.history.reset(this.base);
    this.conflict = null;
    this.dirty = false;
    this.onChange();
  }

  async transition(action: "submit" | "reopen"): Promise<void> {
    await this.flush();
    if (!this.annotation) {
      this.annotation = await this.api.create(this.history.value.map((r) => ({ ...r })));
    }
    try {
      this.annotation = await this.api.transition(this.annotation.id, action, this.annotation.version);
    } catch (e) {
      if (e instanceof ApiError && e.status === 409 && e.body.current) {
        this.conflict = e.body.current as Annotation;
        this.onConflict(this.conflict);
        return;
      }
      throw e;
    } finally {
      this.onChange();
    }
  }
}
