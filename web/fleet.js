// Who drives the car and which cars are up: the observer banner (this station observes a car
// another station drives; ask for it, or, as the owner, release it to a station that asks) and
// the fleet table (GET /api/vehicles: every car whose liveliness token is up), with a button to
// drive or observe another car when not driving. Polls once a second; independent of the
// telemetry socket so that it keeps working while that reconnects.

import { ApiError, get, post } from "./api.js";
import { writeText } from "./dom.js";

const $ = (sel) => document.querySelector(sel);
const POLL_MS = 1000;

const fleet = { control: null, vehicles: [], error: "" };

function fmt(v, digits, unit = "") {
  return v === null || v === undefined ? "–" : `${Number(v).toFixed(digits)}${unit}`;
}

function message(e) {
  return e instanceof ApiError ? e.message : String(e);
}

function renderBanner() {
  const el = $("#control-banner");
  const text = $("#control-text");
  const ask = $("#control-request");
  const release = $("#control-release");
  const c = fleet.control;
  const observer = c && c.role === "observer";
  const asked = c && c.role === "owner" && c.requests.length > 0;
  el.classList.toggle("hidden", !(observer || asked));
  el.classList.toggle("observer", Boolean(observer));
  document.body.classList.toggle("observer", Boolean(observer));
  ask.classList.toggle("hidden", !observer);
  release.classList.toggle("hidden", !asked);
  if (observer) {
    text.textContent = `Observer: ${c.refusal}. This station shows the car and drives nothing.`;
    ask.disabled = c.requesting;
    ask.textContent = c.requesting ? "Asked for the car…" : "Ask for the car";
  } else if (asked) {
    const who = c.requests.map((r) => r.station).join(", ");
    text.textContent = `${who} asks for ${c.vehicle_id}` + (c.releasing
      ? ": released, the car changes hands once disarmed and standing"
      : ": disarm, stop, then release it");
    release.disabled = c.releasing;
  }
  $("#control-msg").textContent = fleet.error;
}

// The table's rows by car id. A row and its button stay the same elements while the car is
// up, and a cell is written only when its text changes: a table rebuilt on every poll would
// replace the button under the operator's pointer (a press on one and a release on the next
// is no click).
const rows = new Map();

function row(id) {
  let r = rows.get(id);
  if (r === undefined) {
    const tr = document.createElement("tr");
    tr.dataset.vehicle = id;
    const cells = Array.from({ length: 6 }, () => tr.appendChild(document.createElement("td")));
    const td = tr.appendChild(document.createElement("td"));
    const button = document.createElement("button");
    button.className = "fleet-switch";
    button.addEventListener("click", () => switchTo(id));
    td.append(button);
    r = { tr, cells, button };
    rows.set(id, r);
  }
  return r;
}

function renderTable() {
  const body = $("#fleet-table tbody");
  const c = fleet.control;
  const driving = c && c.role === "owner";
  const armed = Boolean(driving && $("#arm-badge")?.textContent === "armed");
  const up = new Set(fleet.vehicles.map((v) => v.id));
  for (const [id, r] of rows) {
    if (!up.has(id)) {
      r.tr.remove();
      rows.delete(id);
    }
  }
  fleet.vehicles.forEach((v, i) => {
    const r = row(v.id);
    r.tr.classList.toggle("selected", Boolean(v.selected));
    const texts = [
      v.id + (v.selected ? " (this station)" : ""),
      v.owner || (v.free === false ? "another station" : "free"),
      fmt(v.speed, 2, " m/s"),
      v.delay_forward_s === null || v.delay_forward_s === undefined
        ? "–" : fmt(v.delay_forward_s * 1000, 1, " ms"),
      v.latch || "none",
      v.state || "–",
    ];
    texts.forEach((text, k) => writeText(r.cells[k], text));
    r.button.classList.toggle("hidden", Boolean(v.selected));
    writeText(r.button, v.selected ? "" : v.owner && v.free === false ? "Observe" : "Drive");
    if (r.button.disabled !== armed) r.button.disabled = armed;
    if (body.children[i] !== r.tr) body.insertBefore(r.tr, body.children[i] || null);
  });
  $("#fleet-empty").classList.toggle("hidden", fleet.vehicles.length > 0);
}

async function switchTo(id) {
  try {
    await post("/api/vehicle", { vehicle_id: id });
    fleet.error = "";
  } catch (e) {
    fleet.error = message(e);
  }
  await poll();
}

async function poll() {
  try {
    const [control, vehicles] = await Promise.all([get("/api/control"), get("/api/vehicles")]);
    fleet.control = control;
    fleet.vehicles = vehicles;
  } catch (e) {
    fleet.error = message(e);
  }
  renderBanner();
  renderTable();
}

$("#control-request").addEventListener("click", async () => {
  try {
    fleet.control = await post("/api/control/request");
    fleet.error = "";
  } catch (e) {
    fleet.error = message(e);
  }
  renderBanner();
});

$("#control-release").addEventListener("click", async () => {
  try {
    fleet.control = await post("/api/control/release");
    fleet.error = "";
  } catch (e) {
    fleet.error = message(e);
  }
  renderBanner();
});

poll();
setInterval(poll, POLL_MS);
