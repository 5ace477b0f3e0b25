// Scripted runs: start, watch, metrics, and the plot of y_o and y_r from the run's CSV.

import { ApiError, get, post } from "./api.js";
import { decimate, drawPlot } from "./plot.js";

const METRICS = [
  ["final", "final, m/s", 3],
  ["settling_time_s", "settling time, s", 2],
  ["overshoot_pct", "overshoot, %", 1],
  ["steady_state_error_pct", "steady-state error, %", 1],
  ["iae", "IAE", 3],
];

// RFC 4180 rows (quoted fields may hold commas, quotes and newlines: the /config column is JSON).
export function parseCsv(text) {
  const rows = [];
  let row = [];
  let field = "";
  let quoted = false;
  for (let i = 0; i < text.length; i++) {
    const c = text[i];
    if (quoted) {
      if (c === '"') {
        if (text[i + 1] === '"') {
          field += '"';
          i++;
        } else quoted = false;
      } else field += c;
    } else if (c === '"') quoted = true;
    else if (c === ",") {
      row.push(field);
      field = "";
    } else if (c === "\n") {
      row.push(field);
      rows.push(row);
      row = [];
      field = "";
    } else if (c !== "\r") field += c;
  }
  if (field !== "" || row.length) {
    row.push(field);
    rows.push(row);
  }
  return rows;
}

// {operator: {t, y}, vehicle: {t, y}} speeds, with t from the run's first operator tick.
export function speedSeries(text) {
  const rows = parseCsv(text);
  const head = rows[0] || [];
  const col = (name) => head.indexOf(name);
  const [cTopic, cT, cYo, cYr] = [col("topic"), col("t_station_s"), col("y_o.speed"), col("y_r.speed")];
  if ([cTopic, cT, cYo, cYr].some((c) => c < 0)) throw new Error("the CSV lacks the speed columns");
  const op = { t: [], y: [] };
  const veh = { t: [], y: [] };
  for (let i = 1; i < rows.length; i++) {
    const r = rows[i];
    if (r[cTopic] === "/operator") {
      op.t.push(Number(r[cT]));
      op.y.push(Number(r[cYo]));
    } else if (r[cTopic] === "/vehicle") {
      veh.t.push(Number(r[cT]));
      veh.y.push(Number(r[cYr]));
    }
  }
  const t0 = op.t.length ? op.t[0] : 0;
  const rel = (s) => {
    const out = { t: [], y: [] };
    s.t.forEach((t, i) => {
      if (t >= t0 && Number.isFinite(s.y[i])) {
        out.t.push(t - t0);
        out.y.push(s.y[i]);
      }
    });
    return out;
  };
  return { operator: rel(op), vehicle: rel(veh) };
}

export class RunsPanel {
  constructor(el, { onError }) {
    this.el = el;
    this.form = el.querySelector("#run-form");
    this.status = el.querySelector("#run-status");
    this.progress = el.querySelector("#run-progress");
    this.table = el.querySelector("#metrics");
    this.canvas = el.querySelector("#run-plot");
    this.links = el.querySelector("#run-links");
    this.list = el.querySelector("#run-list");
    this.onError = onError;
    this.watching = null; // the run shown
    this.polling = null; // the run being followed until it ends
    this.form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.start();
    });
    this.refreshList();
  }

  clearErrors() {
    this.form.querySelectorAll(".err").forEach((e) => (e.textContent = ""));
    this.form.querySelectorAll(".invalid").forEach((e) => e.classList.remove("invalid"));
  }

  async start() {
    this.clearErrors();
    const f = this.form.elements;
    const body = {
      scenario: f.scenario.value,
      duration_s: f.duration_s.valueAsNumber,
      step: f.step.valueAsNumber,
      target_speed: f.target_speed.valueAsNumber,
    };
    for (const k of ["duration_s", "step", "target_speed"]) if (Number.isNaN(body[k])) body[k] = null;
    try {
      const { id } = await post("/api/runs", body);
      this.watch(id);
    } catch (e) {
      this.showError(e);
    }
  }

  showError(e) {
    const general = this.form.querySelector('[data-err="run"]');
    const fields = e instanceof ApiError ? e.fieldErrors() : [];
    if (!fields.length) {
      general.textContent = e.message;
      this.onError(e);
      return;
    }
    general.textContent = fields.map(({ field, msg }) => `${field}: ${msg}`).join("; ");
    for (const { field } of fields) {
      const input = this.form.elements[field];
      if (input) input.classList.add("invalid");
    }
  }

  // Follows a run until it ends (one started here, or seen in the telemetry).
  watch(id) {
    if (this.polling === id) return; // the telemetry may report our own run before the POST returns
    this.polling = id;
    this.watching = id;
    this.table.classList.add("hidden");
    this.links.textContent = "";
    this.progress.classList.remove("hidden");
    this.progress.value = 0;
    const started = performance.now();
    this.status.textContent = `${id}: running`;
    this.status.dataset.status = "running";
    const poll = async () => {
      if (this.watching !== id) {
        if (this.polling === id) this.polling = null;
        return;
      }
      let run;
      try {
        run = await get(`/api/runs/${id}`);
      } catch (e) {
        this.status.textContent = `${id}: ${e.message}`;
        setTimeout(poll, 1000);
        return;
      }
      if (run.status === "running") {
        const duration = run.config.run.duration_s;
        const el = (performance.now() - started) / 1000;
        this.progress.value = duration ? Math.min(1, el / duration) : 0;
        this.status.textContent = `${id}: running, ${el.toFixed(1)} s of ${duration} s`;
        setTimeout(poll, 500);
        return;
      }
      this.polling = null;
      this.progress.classList.add("hidden");
      this.show(run);
      this.refreshList();
    };
    poll();
  }

  async show(run) {
    this.watching = run.id;
    this.status.dataset.status = run.status;
    this.status.textContent =
      `${run.id}: ${run.status}` + (run.error ? ` (${run.error})` : "") +
      ` (${run.config.run.scenario}, ${run.config.run.duration_s} s, ${run.config.live.mode}, ` +
      `delay ${run.config.live.delay_s} s)`;
    this.renderMetrics(run.metrics);
    this.links.innerHTML = "";
    for (const [label, href] of [["recording.mcap", run.recording.mcap], ["recording.csv", run.recording.csv]]) {
      const a = document.createElement("a");
      a.href = href; // GETs: no token needed
      a.textContent = label;
      a.download = `${run.id}.${label.split(".")[1]}`;
      this.links.append(a, " ");
    }
    try {
      const res = await fetch(run.recording.csv, { cache: "no-store" });
      if (!res.ok) throw new Error(`CSV: HTTP ${res.status}`);
      const series = speedSeries(await res.text());
      this.plot(series, run.metrics ? run.metrics.target : null, run.config.run.duration_s);
    } catch (e) {
      this.links.append(` (plot: ${e.message})`);
    }
  }

  renderMetrics(m) {
    const body = this.table.querySelector("tbody");
    body.innerHTML = "";
    if (!m) return;
    const cell = (side, key, digits) => {
      const v = m[side] ? m[side][key] : null;
      return v === null || v === undefined ? "–" : Number(v).toFixed(digits);
    };
    const target = document.createElement("tr");
    target.innerHTML = `<th>target, m/s</th><td colspan="2">${Number(m.target).toFixed(3)}</td>`;
    body.append(target);
    for (const [key, label, digits] of METRICS) {
      const tr = document.createElement("tr");
      tr.dataset.metric = key;
      tr.innerHTML = `<th>${label}</th><td data-side="operator">${cell("operator", key, digits)}</td>` +
        `<td data-side="vehicle">${cell("vehicle", key, digits)}</td>`;
      body.append(tr);
    }
    this.table.classList.remove("hidden");
  }

  plot(series, target, duration) {
    const n = Math.max(200, this.canvas.clientWidth * 2);
    const op = decimate(series.operator.t, series.operator.y, n);
    const veh = decimate(series.vehicle.t, series.vehicle.y, n);
    const lines = [
      { label: "y_o (operator)", color: "#4fc3f7", ...op },
      { label: "y_r (vehicle)", color: "#ffb74d", ...veh },
    ];
    if (target !== null) lines.push({ label: "target", color: "#9e9e9e", dash: [5, 4], t: [0, duration], y: [target, target] });
    this.canvas.classList.remove("hidden");
    drawPlot(this.canvas, lines, { xlabel: "t, s", ylabel: "speed, m/s", xmin: 0, xmax: duration });
    this.canvas.dataset.operator = String(series.operator.t.length);
    this.canvas.dataset.vehicle = String(series.vehicle.t.length);
  }

  async refreshList() {
    let runs;
    try {
      runs = await get("/api/runs");
    } catch {
      return;
    }
    this.list.innerHTML = "";
    for (const r of runs.slice().reverse()) {
      const li = document.createElement("li");
      const b = document.createElement("button");
      b.textContent = `${r.id} (${r.config.run.scenario}, ${r.status})`;
      b.disabled = r.status === "running";
      b.addEventListener("click", () => this.show(r));
      li.append(b);
      this.list.append(li);
    }
  }
}
