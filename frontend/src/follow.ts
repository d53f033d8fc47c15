// Follow mode's scale: the map centred on the current pose with about `metres` across its
// shorter side, remembered per user in localStorage.

export const FOLLOW_DEFAULT_METRES = 40;
export const FOLLOW_MIN_METRES = 5;
export const FOLLOW_MAX_METRES = 2000;

export interface FollowPrefs {
  metres: number;
}

type Store = Pick<Storage, "getItem" | "setItem">;

const key = (user: string) => `refpath.follow.${user}`;

export const clampMetres = (m: number): number =>
  Number.isFinite(m) ? Math.min(FOLLOW_MAX_METRES, Math.max(FOLLOW_MIN_METRES, m)) : FOLLOW_DEFAULT_METRES;

export function loadFollowPrefs(store: Store | null, user: string): FollowPrefs {
  try {
    const raw = store?.getItem(key(user));
    const v = raw ? (JSON.parse(raw) as Partial<FollowPrefs>) : null;
    return { metres: clampMetres(Number(v?.metres ?? FOLLOW_DEFAULT_METRES)) };
  } catch {
    return { metres: FOLLOW_DEFAULT_METRES }; // storage off or a corrupt entry
  }
}

export function saveFollowPrefs(store: Store | null, user: string, p: FollowPrefs): void {
  try {
    store?.setItem(key(user), JSON.stringify({ metres: clampMetres(p.metres) }));
  } catch {
    /* storage full or disabled: the scale lasts for this page only */
  }
}

/** deck.gl's orthographic zoom (log2 pixels per metre) showing `metres` across `px` pixels. */
export const zoomFor = (metres: number, px: number): number => Math.log2(Math.max(1, px) / clampMetres(metres));

/** The inverse: metres across `px` pixels at `zoom`. */
export const metresAt = (zoom: number, px: number): number => Math.max(1, px) / 2 ** zoom;
