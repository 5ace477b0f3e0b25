// Who drives the car and which cars are up: the observer banner (this station observes a car
// another station drives; ask for it, or, as the owner, release it to a station that asks) and
// the fleet table (GET /api/vehicles: every car whose liveliness token is up), with a button to
// drive or observe another car when not driving. Polls once a second; independent of the
// telemetry socket so that it keeps working while that reconnects.

import { ApiError, get, post } from "./api.js";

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

function renderTable() {
  const body = $("#fleet-table tbody");
  const c = fleet.control;
  const driving = c && c.role === "owner";
  const rows = fleet.vehicles.map((v) => {
    const tr = document.createElement("tr");
    tr.dataset.vehicle = v.id;
    if (v.selected) tr.classList.add("selected");
    const cells = [
      v.id + (v.selected ? " (this station)" : ""),
      v.owner || (v.free === false ? "another station" : "free"),
      fmt(v.speed, 2, " m/s"),
      v.delay_forward_s === null || v.delay_forward_s === undefined
        ? "–" : fmt(v.delay_forward_s * 1000, 1, " ms"),
      v.latch || "none",
      v.state || "–",
    ];
    for (const text of cells) {
      const td = document.createElement("td");
      td.textContent = text;
      tr.append(td);
    }
    const td = document.createElement("td");
    if (!v.selected) {
      const b = document.createElement("button");
      b.textContent = v.owner && v.free === false ? "Observe" : "Drive";
      b.className = "fleet-switch";
      b.disabled = Boolean(driving && $("#arm-badge")?.textContent === "armed");
      b.addEventListener("click", () => switchTo(v.id));
      td.append(b);
    }
    tr.append(td);
    return tr;
  });
  body.replaceChildren(...rows);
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
