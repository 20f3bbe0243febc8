/* Fitting: POST /api/fit, then poll the job; the result is shown as soon as the model is
 * fitted (state "evaluating"), the metrics when they are in (state "done"). Cancel sends
 * DELETE /api/job/<id>; the job then reads "cancelled". */
import { api, postJSON } from "./api.js";
import { box } from "./canvas/view.js";
import { demosBody } from "./demos.js";
import { $, POLL_MS, S } from "./state.js";
import { clearMessage, progressText, resetResult, say, showMetrics, showResult } from "./ui.js";

async function poll(jobId) {
  for (;;) {
    let job;
    try {
      job = await api(`/api/job/${jobId}`);
    } catch (err) {
      S.fitState = "failed";
      say(err.data && err.data.state === "failed" ? err.message : `Fit status unknown: ${err.message}`);
      return;
    }
    if (jobId !== S.jobId) return;
    $("progress-text").textContent = progressText(job);
    if (job.result && !S.result) { showResult(job.result); $("fit").disabled = false; }
    if (job.state === "evaluating") S.fitState = "evaluating";
    if (job.state === "done") {
      S.fitState = "done";
      showMetrics(job.result.metrics);
      return;
    }
    if (job.state === "cancelled") {
      S.fitState = "cancelled";
      say(`Fit cancelled: ${job.error}`);
      return;
    }
    await new Promise((r) => setTimeout(r, POLL_MS));
  }
}

export async function fit() {
  if (!S.demos.length) {
    say("There are no demonstrations: draw at least one stroke on the canvas (Draw mode) or load a dataset, then press Fit.");
    return;
  }
  const k = $("k").value;
  const body = { ...demosBody(), method: $("method").value, k: k === "auto" ? null : k,
                 box: box(), smooth: $("smooth").checked };
  clearMessage();
  resetResult();
  S.fitState = "fitting";
  $("fit").disabled = true;
  $("progress").hidden = false;
  $("progress-text").textContent = "sending…";
  try {
    const { job } = await postJSON("/api/fit", body);
    S.jobId = job;
    await poll(job);
  } catch (err) {
    S.fitState = "failed";
    say(`Fit not started: ${err.message}`);
  } finally {
    $("fit").disabled = false;
    $("progress").hidden = true;
  }
}

export async function cancelFit() {
  if (!S.jobId || !["fitting", "evaluating"].includes(S.fitState)) return;
  try {
    await api(`/api/job/${S.jobId}`, { method: "DELETE" });
  } catch (err) {
    say(`Could not cancel: ${err.message}`);
  }
}
