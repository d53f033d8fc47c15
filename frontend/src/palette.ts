// One colour per trajectory, by its id, so that a method has the same colour on the
// workspace's map, the results page's map and its error charts (for every user, whatever
// subset of the runs they may see).
export const PALETTE: [number, number, number][] = [
  [32, 88, 200], // blue
  [230, 120, 20], // orange
  [20, 150, 140], // teal
  [150, 60, 170], // purple
  [110, 150, 30], // olive
  [200, 40, 120], // magenta
  [60, 170, 230], // sky
  [140, 90, 50], // brown
  [220, 170, 0], // amber
  [120, 120, 120], // grey
]; // neighbours differ in hue: runs and submissions made one after the other have adjacent ids

export const rgbHex = ([r, g, b]: [number, number, number]): string =>
  `#${[r, g, b].map((v) => v.toString(16).padStart(2, "0")).join("")}`;

/** The colour of trajectory `id` (the palette's first when there is none). */
export function trajectoryColour(id: number | null): [number, number, number] {
  return PALETTE[id === null ? 0 : ((id % PALETTE.length) + PALETTE.length) % PALETTE.length]!;
}
