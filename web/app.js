// The dashboard: live status from /ws/telemetry, the configuration forms, arm and e-stop,
// browser driving over /ws/input, scripted runs and the viser view.

import { ApiError, Socket, get, patch, post, setToken, token } from "./api.js";
import { writeText } from "./dom.js";
import { restartVideo } from "./video.js";
import {
  Calibration, Keyboard, currentPad, describeCal, gamepads, isTyping, loadCalibration, readPad,
} from "./input.js";
import { drawPlot } from "./plot.js";
import { RunsPanel } from "./runs.js";
import { applySchema } from "./schema.js";

const $ = (sel) => document.querySelector(sel);
const INPUT_HZ = 50;
const LIVE_WINDOW_S = 10;

const state = {
  frame: null, // latest telemetry frame
  dirty: false, // a frame arrived since the last render
  config: null, // the server's configuration as last fetched
  configVersion: null,
  telemetry: "connecting",
  stationState: null, // GET /api/state, once a second (back-link counters)
  ui: { viser_port: null, token_required: false },
  live: { t: [], yo: [], yr: [] },
};

// ---- banner -------------------------------------------------------------------------------

function banner(text) {
  const b = $("#banner");
  b.textContent = text || "";
  b.classList.toggle("hidden", !text);
}

function reportError(e) {
  if (e instanceof ApiError && (e.status === 401 || e.status === 0)) banner(e.message);
}

// ---- configuration forms -------------------------------------------------------------------

const forms = Array.from(document.querySelectorAll("form.setting"));

function fieldValue(cfg, field) {
  return field.split(".").reduce((o, k) => (o == null ? undefined : o[k]), cfg);
}

function control(form) {
  return form.elements[form.dataset.field];
}

function showConfig(cfg, { force = [] } = {}) {
  for (const form of forms) {
    const field = form.dataset.field;
    const el = control(form);
    const value = fieldValue(cfg, field);
    if (!force.includes(field) && el.dataset.dirty && document.activeElement === el) continue;
    delete el.dataset.dirty;
    if (el.type === "checkbox") el.checked = Boolean(value);
    else el.value = value === null || value === undefined ? "" : String(value);
  }
  $("#config-version").textContent = String(state.configVersion ?? "–");
}

async function refreshConfig(force = []) {
  try {
    state.config = await get("/api/config");
    showConfig(state.config, { force });
  } catch (e) {
    reportError(e);
  }
}

function setError(field, msg) {
  const span = document.querySelector(`[data-err="${CSS.escape(field)}"]`);
  const form = forms.find((f) => f.dataset.field === field);
  if (span) span.textContent = msg || "";
  if (form) control(form).classList.toggle("invalid", Boolean(msg));
  return Boolean(span);
}

function patchBody(field, value) {
  const [head, sub] = field.split(".");
  return sub ? { [head]: { [sub]: value } } : { [head]: value };
}

async function submitSetting(form) {
  const field = form.dataset.field;
  const el = control(form);
  let value;
  if (el.type === "checkbox") value = el.checked;
  else if (el.type === "number") {
    if (el.value.trim() === "") {
      if (field !== "delay_back_s") {
        setError(field, "enter a number");
        return;
      }
      value = null; // back delay follows the forward delay
    } else value = el.valueAsNumber;
  } else value = el.value;
  try {
    state.config = await patch("/api/config", patchBody(field, value));
    setError(field, "");
    banner("");
    showConfig(state.config, { force: [field] });
  } catch (e) {
    const errors = e instanceof ApiError ? e.fieldErrors() : [];
    if (errors.length) {
      for (const { field: f, msg } of errors) if (!setError(f, msg)) setError(field, `${f}: ${msg}`);
    } else {
      setError(field, e.message);
      reportError(e);
    }
    await refreshConfig([field]);
  }
}

for (const form of forms) {
  const el = control(form);
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    submitSetting(form);
  });
  if (el.tagName === "SELECT" || el.type === "checkbox") {
    el.addEventListener("change", () => submitSetting(form));
  } else {
    el.addEventListener("input", () => (el.dataset.dirty = "1"));
  }
}

// ---- arm and e-stop ------------------------------------------------------------------------

async function safety(path, label) {
  const msg = $("#safety-msg");
  try {
    const r = await post(path);
    msg.textContent = `${label}: armed ${r.armed}, e-stop ${r.estop}`;
    banner("");
  } catch (e) {
    msg.textContent = `${label} failed: ${e.message}`;
    reportError(e);
  }
}

const estop = () => safety("/api/estop", "e-stop");
for (const [sel, path, label] of [["#estop", "/api/estop", "e-stop"], ["#arm", "/api/arm", "arm"],
  ["#disarm", "/api/disarm", "disarm"]]) {
  $(sel).addEventListener("click", (ev) => {
    ev.currentTarget.blur(); // a focused button would take the space bar
    safety(path, label);
  });
}

// ---- keyboard -------------------------------------------------------------------------------

const keyboard = new Keyboard();
const device = $("#device");
const driveHere = $("#drive-here");

window.addEventListener("keydown", (ev) => {
  if (isTyping(ev.target)) return;
  if (ev.code === "Space") {
    ev.preventDefault();
    if (!ev.repeat) estop();
    return;
  }
  if (device.value === "keyboard" && keyboard.key(ev.code, true)) ev.preventDefault();
}, true);
window.addEventListener("keyup", (ev) => {
  if (ev.code === "Space" && !isTyping(ev.target)) ev.preventDefault();
  if (keyboard.key(ev.code, false) && !isTyping(ev.target)) ev.preventDefault();
}, true);
window.addEventListener("blur", () => keyboard.releaseAll());

const kbMax = $("#kb-max");
const kbMaxOut = $("#kb-max-out");
const KB_MAX_KEY = "teleop.keyboard.max";
kbMax.value = localStorage.getItem(KB_MAX_KEY) || kbMax.value;
const applyKbMax = () => {
  keyboard.maxThrottle = Number(kbMax.value);
  kbMaxOut.textContent = keyboard.maxThrottle.toFixed(2);
  localStorage.setItem(KB_MAX_KEY, kbMax.value);
};
kbMax.addEventListener("input", applyKbMax);
applyKbMax();

const DEVICE_KEY = "teleop.input.device";
device.value = localStorage.getItem(DEVICE_KEY) || "keyboard";
device.addEventListener("change", () => localStorage.setItem(DEVICE_KEY, device.value));

// ---- gamepad and calibration ---------------------------------------------------------------

let calibration = loadCalibration();

function showCalibration() {
  $("#pad-mapping").textContent = calibration ? `calibrated for ${calibration.id}: ${describeCal(calibration)}` : "not calibrated";
}

const wizard = new Calibration(
  {
    box: $("#wizard"),
    text: $("#wizard-text"),
    axes: $("#wizard-axes"),
    next: $("#wizard-next"),
    cancel: $("#wizard-cancel"),
  },
  (cal, msg) => {
    if (cal) calibration = cal;
    $("#input-msg").textContent = msg;
    showCalibration();
  },
);
$("#calibrate").addEventListener("click", () => wizard.start());
showCalibration();

function padStatus() {
  const pads = gamepads();
  const pad = currentPad(calibration);
  $("#pad-status").textContent = pad
    ? `${pad.id} (${pad.axes.length} axes, ${pad.buttons.length} buttons)` +
      (pads.length > 1 ? `, ${pads.length} pads` : "")
    : "no gamepad seen (press a button on it)";
}
setInterval(padStatus, 500);
padStatus();

// ---- the input sender ----------------------------------------------------------------------

const inputSocket = new Socket("/ws/input", {
  onMessage: (text) => {
    const m = JSON.parse(text);
    if (m.error) $("#input-msg").textContent = `rejected: ${m.error}`;
  },
});

// A bar growing from the centre: right for positive values, left for negative. Written only
// when the value changed: each write restyles and repaints the page, 50 times a second.
function setBar(el, v) {
  const key = String(v);
  if (el.dataset.value === key) return;
  el.dataset.value = key;
  el.style.left = `${50 + Math.min(0, v) * 50}%`;
  el.style.width = `${Math.abs(v) * 50}%`;
}

function setBars(v) {
  setBar($("#bar-throttle"), v.throttle);
  setBar($("#bar-steering"), -v.steering); // positive steering is left
  setText("#v-throttle", v.throttle.toFixed(2));
  setText("#v-steering", v.steering.toFixed(2));
}

setInterval(() => {
  const kb = keyboard.step(performance.now());
  let value = null;
  let why = "";
  if (device.value === "keyboard") value = kb;
  else {
    const pad = currentPad(calibration);
    if (!pad) why = "no gamepad";
    else if (!calibration || calibration.id !== pad.id) why = "calibrate this gamepad first";
    else value = readPad(pad, calibration);
  }
  setBars(value || { throttle: 0, steering: 0 });
  const source = state.config ? state.config.input : null;
  let note = "";
  if (source !== "browser") {
    if (source !== null) note = `input source is “${source}”: this page does not drive`;
  } else if (!driveHere.checked) note = "this page does not drive (unchecked)";
  else if (value === null) note = why;
  else {
    note = `driving with the ${device.value}`;
    inputSocket.send(JSON.stringify({ throttle: value.throttle, steering: value.steering }));
  }
  const noteEl = $("#input-note");
  writeText(noteEl, note);
}, 1000 / INPUT_HZ);

// ---- runs -------------------------------------------------------------------------------------

const runs = new RunsPanel($("#runs"), { onError: reportError });

// ---- telemetry and status ------------------------------------------------------------------

const fmtS = (v) => (v === null || v === undefined ? "–" : `${v.toFixed(3)} s`);
const yes = (v, on = "yes", off = "no") => (v ? on : off);

function setText(sel, text, cls) {
  const el = $(sel);
  writeText(el, text);
  if (cls !== undefined && el.className !== cls) el.className = cls;
}

function lossText(lost, received) {
  if (lost === undefined || received === undefined) return "–";
  const n = lost + received;
  return n ? `${((100 * lost) / n).toFixed(1)} % (${lost})` : "0 %";
}

function render() {
  state.dirty = false;
  const f = state.frame;
  const online = state.telemetry === "open";
  setText(
    "#station-badge",
    online ? "station online" : state.telemetry === "refused" ? "station refused telemetry (token?)" : "station offline, retrying",
    `badge ${online ? "ok" : "bad"}`,
  );
  if (!f || !online) {
    setText("#vehicle-badge", "vehicle: unknown", "badge bad");
    return;
  }
  const vf = f.vehicle_flags;
  const vs = f.vehicle_status;
  setText("#vehicle-badge", vf.connected ? "vehicle connected" : "vehicle disconnected", `badge ${vf.connected ? "ok" : "bad"}`);
  setText("#arm-badge", f.armed ? "armed" : "disarmed", `badge ${f.armed ? "warn" : ""}`);
  const latched = f.estop || vf.estop;
  setText("#estop-badge", "E-STOP LATCHED", `badge bad${latched ? "" : " hidden"}`);
  setText("#s-vehicle", vf.connected ? "connected" : "DISCONNECTED", vf.connected ? "ok" : "bad");
  setText("#s-armed", yes(f.armed), f.armed ? "warn" : "");
  setText("#s-estop", yes(f.estop, "LATCHED", "no"), f.estop ? "bad" : "");
  setText("#s-v-armed", yes(vf.armed), vf.armed ? "warn" : "");
  setText("#s-v-estop", yes(vf.estop, "LATCHED", "no"), vf.estop ? "bad" : "");
  setText("#s-watchdog", yes(vf.watchdog_tripped, "TRIPPED", "ok"), vf.watchdog_tripped ? "bad" : "");
  const m = f.measured;
  setText("#m-delay-fwd", fmtS(m.delay_forward_s));
  setText("#m-delay-back", fmtS(m.delay_back_s));
  setText("#m-rtt", fmtS(m.round_trip_s));
  setText("#m-offset", m.clock_offset_s === null ? "–" : `${(m.clock_offset_s * 1000).toFixed(3)} ms`);
  const st = state.stationState;
  const fwd = vs ? lossText(vs.dropped.lost, vs.received) : "–";
  const back = st ? lossText(st.link.dropped.lost, st.link.received) : "–";
  setText("#m-loss", `${fwd} / ${back}`);
  setText("#s-mode", vs ? `${vs.mode}, ${vs.encoder}, ${vs.predictor}/${vs.steering_predictor ?? "zoh"}${vs.energy_guard ? ", guard" : ""}` : "–");
  setText("#s-b", vs ? `${vs.b.speed} / ${vs.b.steering}` : "–");
  setText("#s-speed", `${f.y_r[0].toFixed(2)} m/s (yaw ${f.y_r[1].toFixed(2)} rad/s)`);
  setText("#s-steer", vs ? `${vs.steering.toFixed(3)} rad` : "–");
  const inp = f.input;
  setText("#s-input", `${inp.name}${inp.connected ? "" : " (no data)"}${inp.warning ? `: ${inp.warning}` : ""}`,
    inp.warning ? "warn" : "");
  setText("#s-xo", `throttle ${f.x_o[0].toFixed(2)}, steering ${f.x_o[1].toFixed(2)}`);
  setText("#s-run", f.run ? `${f.run.id} ${f.run.status}` : "–");

  const L = state.live;
  const ago = L.t.map((t) => t - f.t); // the time axis is "seconds ago"
  drawPlot($("#live-plot"), [
    { label: "y_o", color: "#4fc3f7", t: ago, y: L.yo },
    { label: "y_r", color: "#ffb74d", t: ago, y: L.yr },
  ], { xlabel: "t, s", ylabel: "speed, m/s", xmin: -LIVE_WINDOW_S, xmax: 0 });
}

// Frames arrive at the telemetry rate (50 Hz); the page redraws at most RENDER_HZ times a second,
// with the newest frame: fast enough to watch, and each redraw (the status texts' layout, the
// plot) is what the page costs the machine it runs on.
const RENDER_HZ = 20;
let renderedAt = -Infinity;

function schedule() {
  if (state.dirty) return;
  state.dirty = true;
  const wait = Math.max(0, renderedAt + 1000 / RENDER_HZ - performance.now());
  setTimeout(() => requestAnimationFrame((t) => {
    renderedAt = t;
    render();
  }), wait);
}

function onFrame(text) {
  const f = JSON.parse(text);
  state.frame = f;
  if (f.config_version !== state.configVersion) {
    state.configVersion = f.config_version;
    refreshConfig();
  }
  if (f.run && runs.watching !== f.run.id && f.run.status === "running") runs.watch(f.run.id);
  const L = state.live;
  L.t.push(f.t);
  L.yo.push(f.y_o[0]);
  L.yr.push(f.y_r[0]);
  while (L.t.length && L.t[0] < f.t - LIVE_WINDOW_S) {
    L.t.shift();
    L.yo.shift();
    L.yr.shift();
  }
  schedule();
}

const telemetry = new Socket("/ws/telemetry", {
  onMessage: onFrame,
  onState: (s) => {
    state.telemetry = s;
    if (s === "open") refreshConfig();
    schedule();
  },
});

setInterval(async () => {
  try {
    state.stationState = await get("/api/state");
  } catch (e) {
    state.stationState = null;
  }
  if (state.telemetry !== "open") refreshConfig();
}, 1000);

// ---- token and viser ------------------------------------------------------------------------

const tokenInput = $("#token");
tokenInput.value = token();
$("#token-form").addEventListener("submit", (ev) => ev.preventDefault());
tokenInput.addEventListener("change", () => {
  setToken(tokenInput.value.trim());
  banner("");
  telemetry.reconnect();
  inputSocket.reconnect();
  restartVideo();
  refreshConfig();
});

async function loadUi() {
  try {
    state.ui = await get("/api/ui");
  } catch (e) {
    reportError(e);
    return;
  }
  if (state.ui.token_required && !token()) banner("this station requires a token: enter it at the top right");
  const port = state.ui.viser_port;
  if (port) {
    const url = `${location.protocol}//${location.hostname}:${port}/`;
    const link = $("#viser-link");
    link.href = url;
    link.classList.remove("hidden");
    $("#viser-msg").innerHTML = "";
    const a = document.createElement("a");
    a.href = url;
    a.target = "_blank";
    a.rel = "noopener";
    a.textContent = `open the live view (${url}) ↗`;
    $("#viser-msg").append(a);
    const embed = $("#viser-embed");
    embed.disabled = false;
    embed.addEventListener("change", () => {
      const frame = $("#viser-frame");
      frame.classList.toggle("hidden", !embed.checked);
      frame.src = embed.checked ? url : "about:blank";
    });
  }
}

applySchema(forms, $("#run-form"));
loadUi();
refreshConfig();
