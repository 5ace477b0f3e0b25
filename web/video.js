// The car's camera: the MJPEG stream in an <img>, with the frame age and rate overlaid and a
// message over it when frames stop (GET /api/video every 0.25 s).

import { get, token } from "./api.js";
import { writeText } from "./dom.js";

const POLL_MS = 250;
const RETRY_MS = 1000;

const img = document.querySelector("#video-img");
const info = document.querySelector("#video-info");
const outage = document.querySelector("#video-outage");

function streamUrl() {
  const t = token();
  return `/api/video.mjpeg${t ? `?token=${encodeURIComponent(t)}` : ""}`;
}

// The stream is opened once the station has a frame to show, not before: a stream that sends
// nothing keeps the page loading and compositing, and without a camera it never would send.
let hasFrame = false;
let loaded = document.readyState === "complete";

// (Re)open the stream, e.g. after the token changed or the station came back.
export function restartVideo() {
  if (hasFrame && loaded) img.src = streamUrl();
}

img.addEventListener("error", () => setTimeout(restartVideo, RETRY_MS));

function show(v) {
  const latest = v.latest;
  if (latest && !hasFrame) {
    hasFrame = true;
    restartVideo();
  }
  if (latest) {
    const age = latest.age_s;
    writeText(
      info,
      `age ${age.toFixed(3)} s · ${v.fps.toFixed(1)} fps · ${latest.width}×${latest.height}` +
      (v.age_s.p99 !== null ? ` · served age p99 ${v.age_s.p99.toFixed(3)} s` : ""),
    );
  } else {
    writeText(info, "no frame yet");
  }
  let text = "";
  if (v.outage) {
    text = latest
      ? `NO VIDEO: no frame for ${latest.released_age_s.toFixed(1)} s`
      : "NO VIDEO: no frame from the car yet (is it started with --camera?)";
    if (v.camera === "failed") text += " · the car's camera failed (see the car's log)";
  }
  writeText(outage, text);
  outage.classList.toggle("hidden", !v.outage);
  img.classList.toggle("stale", v.outage);
}

async function poll() {
  try {
    show(await get("/api/video"));
  } catch (e) {
    info.textContent = "station unreachable";
    outage.textContent = "NO VIDEO: station unreachable";
    outage.classList.remove("hidden");
  }
}

setInterval(poll, POLL_MS);
poll();
// after the page's load event, so that a stream waiting for its next frame cannot hold it
if (!loaded) {
  window.addEventListener("load", () => {
    loaded = true;
    restartVideo();
  }, { once: true });
}
