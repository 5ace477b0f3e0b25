// Line plots on a <canvas>: axes with ticks, one polyline per series, a legend.

const AXIS = "#8a94a6";
const GRID = "#2a3140";
const TEXT = "#c9d1de";

function niceStep(span, target) {
  const raw = span / Math.max(1, target);
  const mag = 10 ** Math.floor(Math.log10(raw));
  for (const m of [1, 2, 5, 10]) if (raw <= m * mag) return m * mag;
  return 10 * mag;
}

function ticks(lo, hi, target) {
  const step = niceStep(hi - lo, target);
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(v);
  return { step, values: out };
}

function fmt(v, step) {
  const digits = Math.max(0, -Math.floor(Math.log10(step)));
  return v.toFixed(Math.min(digits, 3));
}

// Fit the canvas's backing store to its CSS size (sharp on high-DPI screens); returns the
// context scaled to CSS pixels, and the CSS size.
function prepare(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || canvas.width;
  const h = canvas.clientHeight || canvas.height;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { ctx, w, h };
}

// series: [{label, color, t: number[], y: number[], dash?: number[]}]
// opts: {xlabel, ylabel, xmin, xmax, ymin, ymax}
export function drawPlot(canvas, series, opts = {}) {
  const { ctx, w, h } = prepare(canvas);
  ctx.clearRect(0, 0, w, h);
  const pad = { l: 44, r: 10, t: 20, b: 28 };
  const pw = w - pad.l - pad.r;
  const ph = h - pad.t - pad.b;
  let xmin = opts.xmin ?? Infinity;
  let xmax = opts.xmax ?? -Infinity;
  let ymin = opts.ymin ?? Infinity;
  let ymax = opts.ymax ?? -Infinity;
  for (const s of series) {
    for (let i = 0; i < s.t.length; i++) {
      if (opts.xmin === undefined) xmin = Math.min(xmin, s.t[i]);
      if (opts.xmax === undefined) xmax = Math.max(xmax, s.t[i]);
      if (opts.ymin === undefined) ymin = Math.min(ymin, s.y[i]);
      if (opts.ymax === undefined) ymax = Math.max(ymax, s.y[i]);
    }
  }
  if (!Number.isFinite(xmin) || !Number.isFinite(xmax)) [xmin, xmax] = [0, 1];
  if (!Number.isFinite(ymin) || !Number.isFinite(ymax)) [ymin, ymax] = [-1, 1];
  if (xmax - xmin < 1e-9) xmax = xmin + 1;
  if (ymax - ymin < 1e-9) [ymin, ymax] = [ymin - 0.5, ymax + 0.5];
  const margin = (ymax - ymin) * 0.06;
  if (opts.ymin === undefined) ymin -= margin;
  if (opts.ymax === undefined) ymax += margin;
  const X = (t) => pad.l + ((t - xmin) / (xmax - xmin)) * pw;
  const Y = (y) => pad.t + (1 - (y - ymin) / (ymax - ymin)) * ph;

  ctx.font = "11px system-ui, sans-serif";
  ctx.lineWidth = 1;
  const xt = ticks(xmin, xmax, Math.max(2, pw / 80));
  const yt = ticks(ymin, ymax, Math.max(2, ph / 40));
  ctx.strokeStyle = GRID;
  ctx.fillStyle = TEXT;
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  for (const v of xt.values) {
    ctx.beginPath();
    ctx.moveTo(X(v), pad.t);
    ctx.lineTo(X(v), pad.t + ph);
    ctx.stroke();
    ctx.fillText(fmt(v, xt.step), X(v), pad.t + ph + 4);
  }
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  for (const v of yt.values) {
    ctx.beginPath();
    ctx.moveTo(pad.l, Y(v));
    ctx.lineTo(pad.l + pw, Y(v));
    ctx.stroke();
    ctx.fillText(fmt(v, yt.step), pad.l - 4, Y(v));
  }
  ctx.strokeStyle = AXIS;
  ctx.strokeRect(pad.l, pad.t, pw, ph);
  if (opts.xlabel) {
    ctx.textAlign = "right";
    ctx.textBaseline = "bottom";
    ctx.fillText(opts.xlabel, w - pad.r, h - 1);
  }
  if (opts.ylabel) {
    ctx.textAlign = "left";
    ctx.textBaseline = "top";
    ctx.fillText(opts.ylabel, 4, 3);
  }

  ctx.save();
  ctx.beginPath();
  ctx.rect(pad.l, pad.t, pw, ph);
  ctx.clip();
  ctx.lineWidth = 1.6;
  for (const s of series) {
    ctx.strokeStyle = s.color;
    ctx.setLineDash(s.dash || []);
    ctx.beginPath();
    for (let i = 0; i < s.t.length; i++) {
      const x = X(s.t[i]);
      const y = Y(s.y[i]);
      if (i === 0) ctx.moveTo(x, y);
      else ctx.lineTo(x, y);
    }
    ctx.stroke();
  }
  ctx.restore();
  ctx.setLineDash([]);

  ctx.textAlign = "left";
  ctx.textBaseline = "middle";
  const widths = series.map((s) => 26 + ctx.measureText(s.label).width);
  let lx = pad.l + pw - widths.reduce((a, b) => a + b, 0);
  series.forEach((s, i) => {
    ctx.fillStyle = s.color;
    ctx.fillRect(lx, pad.t - 11, 14, 3);
    ctx.fillStyle = TEXT;
    ctx.fillText(s.label, lx + 18, pad.t - 10);
    lx += widths[i];
  });
}

// Keep at most n points of (t, y), taking every k-th (the plots are for the eye).
export function decimate(t, y, n) {
  if (t.length <= n) return { t, y };
  const k = Math.ceil(t.length / n);
  const ot = [];
  const oy = [];
  for (let i = 0; i < t.length; i += k) {
    ot.push(t[i]);
    oy.push(y[i]);
  }
  ot.push(t[t.length - 1]);
  oy.push(y[y.length - 1]);
  return { t: ot, y: oy };
}
