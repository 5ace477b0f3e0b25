// Top-down map of the car on its track (docs/course.md): the track's surface and borders from
// GET /api/world/track, the car, its trail and the Smith ghost from GET /api/world, 10 times a
// second. The map keeps the trail and asks only for the points after those it has
// (trail_since). Self-contained: it only reads the API and draws into #map-canvas.

import { get } from "./api.js";
import { writeText } from "./dom.js";

const POLL_MS = 100;
const canvas = document.getElementById("map-canvas");
const info = document.getElementById("map-info");
const ctx = canvas.getContext("2d");
let geometry = null; // {name, centre, left, right, length_m}
let trackName = null;
let view = null; // {scale, ox, oy}: world metres -> canvas pixels

function fit(points) {
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of points) {
    x0 = Math.min(x0, x); x1 = Math.max(x1, x);
    y0 = Math.min(y0, y); y1 = Math.max(y1, y);
  }
  const pad = 20;
  const scale = Math.min((canvas.width - 2 * pad) / (x1 - x0 || 1), (canvas.height - 2 * pad) / (y1 - y0 || 1));
  // centred; y up in the world, down on the canvas
  const ox = pad + (canvas.width - 2 * pad - scale * (x1 - x0)) / 2 - scale * x0;
  const oy = canvas.height - pad - (canvas.height - 2 * pad - scale * (y1 - y0)) / 2 + scale * y0;
  return { scale, ox, oy };
}

const px = ([x, y]) => [view.ox + view.scale * x, view.oy - view.scale * y];

// The points as lines added to target's current path (a new subpath).
function trace(points, close, target) {
  points.forEach((p, i) => {
    const [u, v] = px(p);
    if (i === 0) target.moveTo(u, v); else target.lineTo(u, v);
  });
  if (close) target.closePath();
}

function path(points, close, target = ctx) {
  target.beginPath();
  trace(points, close, target);
}

function car(pose, fill, stroke) {
  const [u, v] = px(pose);
  const size = Math.max(6, 0.5 * view.scale);
  ctx.save();
  ctx.translate(u, v);
  ctx.rotate(-pose[2]);
  ctx.beginPath();
  ctx.moveTo(size, 0);
  ctx.lineTo(-0.6 * size, 0.5 * size);
  ctx.lineTo(-0.6 * size, -0.5 * size);
  ctx.closePath();
  if (fill) { ctx.fillStyle = fill; ctx.fill(); }
  if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 2; ctx.stroke(); }
  ctx.restore();
}

// The track's surface and borders, drawn once per track into a canvas of their own, which
// each redraw copies instead of stroking every border point again.
let background = null;

function drawTrack(target) {
  // the surface: both borders as one even-odd path (a ring on a loop)
  target.beginPath();
  for (const edge of [geometry.left, geometry.right]) trace(edge, true, target);
  target.fillStyle = "#39424f";
  target.fill("evenodd");
  target.strokeStyle = "#d8dee9";
  target.lineWidth = 1.5;
  for (const edge of [geometry.left, geometry.right]) { path(edge, true, target); target.stroke(); }
  target.setLineDash([4, 6]);
  target.strokeStyle = "#7b8595";
  path(geometry.centre, true, target);
  target.stroke();
  target.setLineDash([]);
}

function setData(key, value) {
  if (canvas.dataset[key] !== value) canvas.dataset[key] = value;
}

// The trail as the map holds it: points numbered trailFirst onwards (the station numbers them).
let trail = [];
let trailFirst = 0;

// Keep the held points the station still has before the answer's first, then append its own.
function mergeTrail(state) {
  const keep = trail.slice(
    Math.max(0, state.trail_start - trailFirst),
    Math.max(0, state.trail_from - trailFirst),
  );
  trailFirst = keep.length ? Math.max(state.trail_start, trailFirst) : state.trail_from;
  trail = keep.concat(state.trail);
}

let drawnKey = null;

function draw(state) {
  // nothing moved: the canvas already shows this state
  const key = JSON.stringify([trackName, view, state.pose, state.ghost, state.off_track, trailFirst, trail.length]);
  if (key === drawnKey) return;
  drawnKey = key;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!view) return;
  let drawn = 0;
  if (geometry) {
    if (!background) {
      background = document.createElement("canvas");
      background.width = canvas.width;
      background.height = canvas.height;
      drawTrack(background.getContext("2d"));
    }
    ctx.drawImage(background, 0, 0);
    drawn += geometry.left.length + geometry.right.length;
  }
  if (trail.length > 1) {
    ctx.strokeStyle = "#4fa3ff";
    ctx.lineWidth = 2;
    path(trail, false);
    ctx.stroke();
  }
  if (state.ghost) car(state.ghost, null, "#f0a028");
  if (state.pose) car(state.pose, state.off_track ? "#e5484d" : "#4fa3ff", "#ffffff");
  setData("track", trackName || "");
  setData("trackPoints", String(drawn));
  setData("trail", String(trail.length));
  setData("trailEnd", String(trailFirst + trail.length));
  setData("car", state.pose ? state.pose.map((v) => v.toFixed(3)).join(",") : "");
  setData("ghost", state.ghost ? "1" : "");
}

async function poll() {
  try {
    const state = await get(`/api/world?trail_since=${trailFirst + trail.length}`);
    mergeTrail(state);
    if (state.track !== trackName) {
      trackName = state.track;
      geometry = state.track_known ? await get("/api/world/track") : null;
      view = geometry ? fit(geometry.left.concat(geometry.right)) : null;
      background = null;
    }
    if (!view && state.pose) view = fit([[state.pose[0] - 10, state.pose[1] - 10], [state.pose[0] + 10, state.pose[1] + 10]]);
    if (state.pose) {
      const lap = geometry ? ` of ${geometry.length_m.toFixed(1)} m` : "";
      const text = `${trackName || "unknown track"} · progress ${state.progress_m.toFixed(1)} m${lap}` +
        (state.off_track ? " · OFF TRACK" : "") + (state.ghost ? " · ghost: Smith prediction" : "");
      writeText(info, text);
    }
    draw(state);
  } catch (e) {
    info.textContent = `map: ${e.message}`;
  }
  setTimeout(poll, POLL_MS);
}

poll();
