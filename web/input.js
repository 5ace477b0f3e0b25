// Browser driving: the keyboard with smooth ramps, or a wheel/gamepad through the Gamepad API
// with a calibration wizard (a G29's axis order and pedal direction are not standardized).
// Convention sent to /ws/input: throttle = throttle pedal - brake pedal in [-1, 1],
// steering positive = left.

const CAL_KEY = "teleop.gamepad.calibration";
const DEADZONE = 0.02;
const MIN_MOVE = 0.3; // an axis must move this much (of its [-1, 1] range) to be detected

const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));

// Tells the text fields (where keys type) from everything else (where keys drive).
export function isTyping(el) {
  if (!el || !el.tagName) return false;
  if (el.isContentEditable || el.tagName === "TEXTAREA") return true;
  if (el.tagName !== "INPUT") return false;
  return !["checkbox", "radio", "range", "button", "submit"].includes(el.type);
}

const KEYS = {
  ArrowUp: "up", KeyW: "up",
  ArrowDown: "down", KeyS: "down",
  ArrowLeft: "left", KeyA: "left",
  ArrowRight: "right", KeyD: "right",
};

export class Keyboard {
  // Rates in units per second: pressing ramps toward the target, releasing returns faster.
  constructor({ throttleRate = 1.5, steerRate = 2.5, returnRate = 4.0 } = {}) {
    this.held = new Set();
    this.maxThrottle = 0.5;
    this.throttle = 0;
    this.steering = 0;
    this.rates = { throttleRate, steerRate, returnRate };
    this.last = null;
  }

  // Returns true when the key is a driving key (the caller then prevents its default).
  key(code, down) {
    const what = KEYS[code];
    if (!what) return false;
    if (down) this.held.add(what);
    else this.held.delete(what);
    return true;
  }

  releaseAll() {
    this.held.clear();
  }

  step(nowMs) {
    const dt = this.last === null ? 0 : Math.min(0.1, (nowMs - this.last) / 1000);
    this.last = nowMs;
    const h = this.held;
    const tTarget = ((h.has("up") ? 1 : 0) - (h.has("down") ? 1 : 0)) * this.maxThrottle;
    const sTarget = (h.has("left") ? 1 : 0) - (h.has("right") ? 1 : 0);
    const { throttleRate, steerRate, returnRate } = this.rates;
    this.throttle = approach(this.throttle, tTarget, (tTarget === 0 ? returnRate : throttleRate) * dt);
    this.steering = approach(this.steering, sTarget, (sTarget === 0 ? returnRate : steerRate) * dt);
    return { throttle: this.throttle, steering: this.steering };
  }
}

function approach(v, target, maxStep) {
  if (Math.abs(target - v) <= maxStep) return target;
  return v + Math.sign(target - v) * maxStep;
}

export function gamepads() {
  const list = navigator.getGamepads ? navigator.getGamepads() : [];
  return Array.from(list || []).filter((g) => g && g.connected !== false);
}

export function loadCalibration() {
  try {
    return JSON.parse(localStorage.getItem(CAL_KEY) || "null");
  } catch {
    return null;
  }
}

function saveCalibration(cal) {
  localStorage.setItem(CAL_KEY, JSON.stringify(cal));
}

// The pad the calibration was made on if present, else the first one.
export function currentPad(cal) {
  const pads = gamepads();
  return (cal && pads.find((g) => g.id === cal.id)) || pads[0] || null;
}

function pedal(axes, p) {
  const span = p.pressed - p.rest;
  const v = (axes[p.axis] - p.rest) / span;
  return clamp(v < DEADZONE ? 0 : v, 0, 1);
}

// Calibrated {throttle, steering} from a pad, or null if the pad lacks a calibrated axis.
export function readPad(pad, cal) {
  if (!pad || !cal) return null;
  const a = pad.axes;
  for (const k of ["steering", "throttle", "brake"]) if (a[cal[k].axis] === undefined) return null;
  const s = cal.steering;
  let steering = (a[s.axis] - s.rest) / (s.left - s.rest);
  if (Math.abs(steering) < DEADZONE) steering = 0;
  return {
    throttle: clamp(pedal(a, cal.throttle) - pedal(a, cal.brake), -1, 1),
    steering: clamp(steering, -1, 1),
  };
}

function describeCal(cal) {
  const f = (x) => x.toFixed(2);
  return (
    `steering: axis ${cal.steering.axis} (rest ${f(cal.steering.rest)}, left ${f(cal.steering.left)}); ` +
    `throttle: axis ${cal.throttle.axis} (${f(cal.throttle.rest)} → ${f(cal.throttle.pressed)}); ` +
    `brake: axis ${cal.brake.axis} (${f(cal.brake.rest)} → ${f(cal.brake.pressed)})`
  );
}
export { describeCal };

const STEPS = [
  { key: "rest", text: "Let go of the wheel and both pedals (press each pedal once first), then Next." },
  { key: "steering", text: "Turn the wheel fully LEFT and hold it there, then Next." },
  { key: "throttle", text: "Release the wheel. Press the THROTTLE pedal fully and hold it, then Next." },
  { key: "brake", text: "Release the throttle. Press the BRAKE pedal fully and hold it, then Next." },
];

// The wizard: records the rest value of every axis, then for each control the axis that moved
// furthest from rest (among those not yet taken) and its extreme value.
export class Calibration {
  constructor(ui, onDone) {
    this.ui = ui; // {box, text, axes, next, cancel}
    this.onDone = onDone;
    this.timer = null;
    ui.next.addEventListener("click", () => this.next());
    ui.cancel.addEventListener("click", () => this.finish(null, "calibration cancelled"));
  }

  start() {
    const pad = currentPad(null);
    if (!pad) {
      this.onDone(null, "no gamepad seen: connect it and press a button or pedal, then retry");
      return;
    }
    this.id = pad.id;
    this.step = 0;
    this.rest = null;
    this.result = { id: pad.id };
    this.taken = new Set();
    this.ui.box.classList.remove("hidden");
    this.beginStep();
    this.timer = setInterval(() => this.sample(), 20);
  }

  pad() {
    return gamepads().find((g) => g.id === this.id) || null;
  }

  beginStep() {
    this.ui.text.textContent = `Step ${this.step + 1}/${STEPS.length}: ${STEPS[this.step].text}`;
    this.peak = null;
  }

  sample() {
    const pad = this.pad();
    if (!pad) {
      this.ui.axes.textContent = "gamepad lost";
      return;
    }
    const axes = Array.from(pad.axes);
    if (this.rest && STEPS[this.step].key !== "rest") {
      if (!this.peak) this.peak = axes.map((v) => ({ dev: 0, value: v }));
      axes.forEach((v, i) => {
        const dev = Math.abs(v - this.rest[i]);
        if (this.peak[i] && dev > this.peak[i].dev) this.peak[i] = { dev, value: v };
      });
    }
    this.ui.axes.textContent = axes.map((v, i) => `axis ${i}: ${v.toFixed(2)}`).join("\n");
  }

  next() {
    const pad = this.pad();
    if (!pad) return;
    const key = STEPS[this.step].key;
    if (key === "rest") {
      this.rest = Array.from(pad.axes);
    } else {
      let best = -1;
      (this.peak || []).forEach((p, i) => {
        if (!this.taken.has(i) && (best < 0 || p.dev > this.peak[best].dev)) best = i;
      });
      if (best < 0 || this.peak[best].dev < MIN_MOVE) {
        this.ui.text.textContent = `No axis moved enough. ${STEPS[this.step].text}`;
        this.peak = null;
        return;
      }
      this.taken.add(best);
      const extreme = this.peak[best].value;
      this.result[key] =
        key === "steering"
          ? { axis: best, rest: this.rest[best], left: extreme }
          : { axis: best, rest: this.rest[best], pressed: extreme };
    }
    this.step += 1;
    if (this.step === STEPS.length) {
      saveCalibration(this.result);
      this.finish(this.result, "calibrated");
    } else {
      this.beginStep();
    }
  }

  finish(cal, msg) {
    clearInterval(this.timer);
    this.timer = null;
    this.ui.box.classList.add("hidden");
    this.onDone(cal, msg);
  }
}
