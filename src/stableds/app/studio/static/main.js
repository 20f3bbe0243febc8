/* stableds studio — the page's entry point. Plain JavaScript ES modules, no libraries, no
 * bundler, nothing from the network.
 *
 * What is computed where:
 *  - the server fits, evaluates f on a grid over the view, computes V(x) on that grid when the
 *    certificate has a quadratic Lyapunov function, and integrates every path: reproductions
 *    and the robot's rollouts (stableds.rollout.rollout with the real model; robot.js);
 *  - the page draws streamlines of the direction field interpolated on the grid and level sets
 *    of V by marching squares (canvas/field.js), and animates the server's paths.
 *
 * Modules: state.js (shared state, constants), api.js (HTTP), canvas/view.js (coordinates),
 * canvas/field.js (streamlines, level sets), canvas/draw.js (drawing), ui.js (panel and
 * messages), demos.js (demonstrations), robot.js (rollouts), input.js (pointer), fit.js.
 */
import { api } from "./api.js";
import { drawFrame } from "./canvas/draw.js";
import { resize } from "./canvas/view.js";
import { bindDemoControls } from "./demos.js";
import { cancelFit, fit } from "./fit.js";
import { bindPointer } from "./input.js";
import { advanceRobot } from "./robot.js";
import { $, S } from "./state.js";
import { methodChanged, say, setMode, updateDemoCount } from "./ui.js";

function frame(now) {
  resize();
  advanceRobot(now);
  drawFrame();
  requestAnimationFrame(frame);
}

function option(value, text, title) {
  const o = document.createElement("option");
  o.value = value; o.textContent = text;
  if (title) o.title = title;
  return o;
}

async function loadMethods() {
  const { methods } = await api("/api/methods");
  S.methods = methods;
  const sel = $("method");
  for (const m of methods) sel.append(option(m.name, m.name, m.description));
  sel.value = methods.some((m) => m.name === "lpvds-qlf") ? "lpvds-qlf" : methods[0].name;
  for (let k = 1; k <= 10; k++) $("k").append(option(String(k), String(k)));
  methodChanged();
}

async function loadDatasets() {
  const sets = await api("/api/datasets");
  const sel = $("dataset");
  const group = (label, names) => {
    if (!names.length) return;
    const g = document.createElement("optgroup");
    g.label = label;
    for (const n of names) g.append(option(n, n));
    sel.append(g);
  };
  group("built-in", sets.builtin);
  group("LASA handwriting", sets.lasa);
  if (sets.lasa_error) sel.title = `LASA unavailable: ${sets.lasa_error}`;
}

function bindControls() {
  bindPointer();
  bindDemoControls();
  $("mode-draw").addEventListener("click", () => setMode("draw"));
  $("mode-play").addEventListener("click", () => {
    if (!S.result) say("Fit a model first; then click on the canvas to start the robot.", "warning");
    setMode("play");
  });
  for (const id of ["show-field", "show-gaussians", "show-lyapunov", "show-repro", "show-demos"]) {
    $(id).addEventListener("change", () => { S.bgDirty = true; });
  }
  window.addEventListener("resize", () => { S.bgDirty = true; });
  $("method").addEventListener("change", methodChanged);
  $("fit").addEventListener("click", fit);
  $("cancel-fit").addEventListener("click", cancelFit);
}

async function init() {
  bindControls();
  try { await loadMethods(); } catch (err) { say(`Could not read the method list: ${err.message}`); }
  try { await loadDatasets(); } catch (err) { say(`Could not read the dataset list: ${err.message}`); }
  updateDemoCount();
  document.body.dataset.ready = "true";
}

init();
requestAnimationFrame(frame);
