/* The page's state, shared by every module, and its constants.
 *
 * window.studio exposes the state (used by the end-to-end tests): fitState, result,
 * rolloutCount, lastRollout, frames, streamlineCount, demos.
 */

export const $ = (id) => document.getElementById(id);

export const ASPECT = 4 / 3;
const DEFAULT_VIEW = { xmin: 0, xmax: 100 * ASPECT, ymin: 0, ymax: 100 };
export const MIN_SAMPLE_MS = 4;    // drawn samples closer in time than this are dropped
export const POLL_MS = 150;
export const DEMO_COLORS = ["#2563eb", "#db2777", "#059669", "#d97706", "#7c3aed", "#0891b2",
                            "#dc2626", "#65a30d", "#9333ea", "#0d9488"];
export const METRIC_LABELS = [
  ["rmse", "velocity RMSE"], ["edot", "cosine dissimilarity ė"], ["dtwd", "DTW distance"],
  ["frechet", "Fréchet distance"], ["swept_area", "swept error area"],
  ["final_distance", "final distance to target"],
  ["converged_fraction", "arrived within 3× demo duration (demo starts)"],
  ["time_to_target_ratio_max", "time to target / demo duration, max (demo starts)"],
  ["grid_converged_fraction", "arrived within 3× demo duration (grid starts)"],
  ["grid_time_to_target_ratio_max", "time to target / demo duration, max (grid starts)"],
];

export const S = {
  mode: "draw",
  view: { ...DEFAULT_VIEW },
  demos: [],               // {points: [[x, y]], times: [s], velocities?: [[vx, vy]], source}
  dataset: null,           // {name, attractor} of a loaded dataset
  stroke: null,            // stroke being drawn: {points, stamps (ms)}
  methods: [],
  jobId: null,
  fitState: "idle",        // idle | fitting | evaluating | done | failed | cancelled
  result: null,            // last fit result
  field: null,             // {xs, ys, u, v, lyapunov}: the grid being drawn
  targetOffset: [0, 0],    // δ: the target (and the field) moved by the user
  robot: null,             // {mode: path|held|pending|done, pos, trail, path, t0, k}
  drag: null,              // {kind: stroke|robot|target, ...}
  rolloutToken: 0,         // the answer to the latest rollout request is the one used
  liveRollout: false,      // a rollout requested while the target is dragged is on its way
  rolloutCount: 0,
  lastRollout: null,
  frames: 0,
  streamlineCount: 0,
  streamlines: [],
  levels: [],
  bgDirty: true,
  W: 0, H: 0, dpr: 1,
};
window.studio = S;

/* Where the target is now: the model's attractor moved by δ (null before a fit). */
export function target() {
  if (!S.result) return null;
  return [S.result.attractor[0] + S.targetOffset[0], S.result.attractor[1] + S.targetOffset[1]];
}

/* Where the demonstrations end (the target drawn before a fit). */
export function demoTarget() {
  if (S.dataset && S.demos.every((d) => d.source === "dataset")) return S.dataset.attractor;
  if (!S.demos.length) return null;
  const ends = S.demos.map((d) => d.points[d.points.length - 1]);
  return [ends.reduce((s, p) => s + p[0], 0) / ends.length,
          ends.reduce((s, p) => s + p[1], 0) / ends.length];
}
