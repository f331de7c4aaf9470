// The job page, live: polls GET /jobs/{id} and its events (after the last id seen) once a
// second and updates status, progress, the event log and the learning curve in place, without
// reloading the page; stops once the job has finished.
"use strict";
(function () {
  const main = document.getElementById("main");
  const id = main.dataset.jobId;
  let after = Number(main.dataset.lastEvent || 0);
  let metrics = Number(document.getElementById("metric-count").textContent || 0);
  let curveAt = metrics;  // the metric points the figure on the page shows
  let lastCurve = 0;
  const TERMINAL = ["succeeded", "failed", "canceled"];
  const text = (elId, value) => { const el = document.getElementById(elId); if (el) el.textContent = value; };
  const when = (iso) => iso ? new Date(iso).toISOString().replace("T", " ").replace(/\.\d+Z$/, " UTC") : "—";

  function showJob(job) {
    const status = document.getElementById("job-status");
    status.textContent = job.status;
    status.className = "status status-" + job.status;
    const bar = document.getElementById("job-progress");
    if (job.progress) {
      bar.max = job.progress.total || Math.max(job.progress.step, 1);
      bar.value = job.progress.step;
      text("job-progress-text", job.progress.step + (job.progress.total ? " / " + job.progress.total : ""));
    }
    text("job-attempt", job.attempt + " of " + job.max_attempts);
    text("job-worker", job.worker || "—");
    text("job-started", when(job.started_at));
    text("job-heartbeat", when(job.heartbeat_at));
    text("job-finished", when(job.finished_at));
    if (job.error) {
      const err = document.getElementById("job-error");
      err.hidden = false;
      err.textContent = job.error.code + ": " + job.error.message;
    }
    const res = job.result;
    // one registered version, or a sweep's (its members')
    const entries = res && Array.isArray(res.members) ? res.members : res ? [res] : [];
    const versions = entries.filter((e) => e && typeof e.library === "string" && Number.isInteger(e.version));
    if (versions.length) {
      const cell = document.getElementById("job-registered");
      cell.replaceChildren();
      versions.forEach((e, i) => {
        if (i) cell.appendChild(document.createTextNode(", "));
        const a = document.createElement("a");
        a.href = "/ui/libraries/" + encodeURIComponent(e.library) + "/versions/" + e.version;
        a.textContent = e.library + "@" + e.version;
        cell.appendChild(a);
      });
    }
    if (res) text("job-result", JSON.stringify(res, null, 2));
    if (TERMINAL.includes(job.status)) {
      const form = document.getElementById("cancel-form");
      if (form) form.remove();
    }
  }

  function showEvents(page) {
    const body = document.querySelector("#event-log tbody");
    for (const e of page.items) {
      if (e.type === "metric") { metrics += 1; continue; }
      const tr = document.createElement("tr");
      for (const v of [when(e.created_at), String(e.attempt), e.message || ""]) {
        const td = document.createElement("td");
        td.textContent = v;
        tr.appendChild(td);
      }
      body.appendChild(tr);
    }
    if (page.next_after !== null && page.next_after !== undefined) after = page.next_after;
    text("metric-count", String(metrics));
  }

  // A new figure when new metric points came (at most every 2 s while the job runs).
  function refreshCurve(force) {
    const now = Date.now();
    if (metrics === curveAt || (!force && now - lastCurve < 2000)) return;
    curveAt = metrics;
    lastCurve = now;
    // Loaded aside, then shown: the figure on the page is never a half-loaded one.
    const next = new Image();
    next.onload = function () { document.getElementById("curve").src = next.src; };
    next.src = "/ui/jobs/" + encodeURIComponent(id) + "/curve.png?after=" + after;
  }

  // Cancel without leaving the page (the form still works without script).
  const cancel = document.getElementById("cancel-form");
  if (cancel) {
    cancel.addEventListener("submit", async function (ev) {
      ev.preventDefault();
      const note = document.getElementById("cancel-note");
      const r = await fetch(cancel.action, { method: "POST", body: new URLSearchParams(new FormData(cancel)) });
      note.textContent = r.ok ? "cancel requested" : (r.status === 401 ? "that token is not valid" : "could not cancel (" + r.status + ")");
    });
  }

  async function poll() {
    try {
      const [jr, er] = await Promise.all([
        fetch("/jobs/" + encodeURIComponent(id)),
        fetch("/jobs/" + encodeURIComponent(id) + "/events?limit=1000&after=" + after),
      ]);
      if (!jr.ok || !er.ok) throw new Error("status " + jr.status + "/" + er.status);
      const job = await jr.json();
      showEvents(await er.json());
      showJob(job);
      const done = TERMINAL.includes(job.status);
      refreshCurve(done);
      if (!done) window.setTimeout(poll, 1000);
      else main.dataset.terminal = "true";
    } catch (e) {
      window.setTimeout(poll, 3000);
    }
  }

  if (main.dataset.terminal !== "true") window.setTimeout(poll, 1000);
})();
