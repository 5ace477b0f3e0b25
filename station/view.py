"""The viser live view (started by the station's lifespan): what the link is doing, as it does it.

- uPlot plots over a rolling 20 s window, redrawn 25 times a second while a browser watches:
  power variables ``x_o, y_o, x_r, y_r``; wave variables ``u_o, v_o, u_r, v_r``; channel energy,
  both ports' dissipation, the energy into the car and the wave energy its port took; measured
  forward and back delay. A selector picks the channel
  (speed/steering).
- 3D: the car's pose integrated from its measured speed and yaw rate on a grid and, with the
  Smith predictor on, a ghost at the pose the operator's prediction implies. When the car
  reports its pose on a track (the sim backend, :mod:`station.world`), the scene draws the
  track's surface, borders and centreline, the car at its reported pose, its trail, and the
  ghost from the Smith correction on poses.
- The car's camera as the station shows it (after the back-link emulation), at most
  ``viser_video_rate_hz`` frames a second, decoded at half size.
- Controls: delay and ``b`` sliders, mode and encoder dropdowns, arm and e-stop. They follow
  changes made elsewhere, so every browser shows the same values. Only the e-stop acts unless the
  station runs with ``viser_controls`` (viser's server checks no token, Host or Origin); then the
  others go through the station's one configuration path (:meth:`ConfigStore.patch`, as REST).

The control loop only appends to ring buffers (a post-tick listener); the view's own thread
paces the drawing. Every change to viser's GUI and scene runs on viser's event loop (its
``get_event_loop()``), whichever thread asks for it (the draw thread, REST's config changes,
viser's callbacks): viser's message buffers wake their senders with an ``asyncio.Event`` that
a push from another thread sets without the loop's lock, and two threads meeting there can
leave a browser's sender waiting forever: the page then stops following the station, with its
connection open.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import CancelledError, Future
from typing import Any, TypeVar

import numpy as np
import simplejpeg
import viser
import viser.uplot

from station.config import ConfigError, LiveConfig
from station.operator import Snapshot
from station.runtime import StationRuntime
from station.scene import PlanarPose
from station.world import polyline_segments, surface_mesh
from teleop_core.modes import Encoder, Mode

log = logging.getLogger(__name__)

WINDOW_S = 20.0
SAMPLE_HZ = 50.0
"""Rate at which ticks are kept for the plots."""
DRAW_HZ = 25.0
FOLLOW_EVERY = 5
"""Move the chase camera every this many frames (5 Hz)."""
CHANNELS = ("speed", "steering")
SIGNALS = (
    "x_o", "y_o", "x_r", "y_r", "u_o", "v_o", "u_r", "v_r", "channel", "diss_o", "diss_r",
    "term_r", "port_r",
)  # fmt: skip
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd")
PLOTS = (
    ("power", "power variables", ("x_o", "y_o", "x_r", "y_r")),
    ("waves", "wave variables", ("u_o", "v_o", "u_r", "v_r")),
    (
        "energy",
        "channel energy, port dissipation, energy into the car and its port",
        ("E_c", "D operator", "D vehicle", "E vehicle", "W vehicle port"),
    ),
    ("delay", "measured delay (s)", ("forward", "back")),
)
"""The plots: key, title and series labels (:meth:`LiveView.draw` fills them in this order)."""
BUILD_TIMEOUT_S = 30.0
"""Longest wait for viser's loop to build the GUI and the scene at start, s."""

T = TypeVar("T")


class History:
    """Ring buffers of the last ``WINDOW_S`` seconds at ``SAMPLE_HZ`` (thread-safe append/read)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._lock = threading.Lock()
        self.t = np.full(n, np.nan)
        self.pairs = np.full((len(SIGNALS), n, 2), np.nan)
        self.delays = np.full((2, n), np.nan)
        self.count = 0

    def append(self, s: Snapshot) -> None:
        i = self.count % self.n
        m = s.measured
        with self._lock:
            self.t[i] = s.t
            values = (
                s.x_o,
                s.y_o,
                s.x_r,
                s.y_r,
                s.u_o,
                s.v_o,
                s.u_r,
                s.v_r,
                s.channel_energy,
                s.dissipation_operator,
                s.dissipation_vehicle,
                s.vehicle_termination,
                s.vehicle_port,
            )
            for k, v in enumerate(values):
                self.pairs[k, i] = v
            self.delays[0, i] = math.nan if m.delay_forward_s is None else m.delay_forward_s
            self.delays[1, i] = math.nan if m.delay_back_s is None else m.delay_back_s
            self.count += 1

    def window(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Time (s, relative to now), pairs, delays, oldest first."""
        with self._lock:
            k = min(self.count, self.n)
            order = (np.arange(self.count - k, self.count)) % self.n
            t = self.t[order].copy()
            pairs = self.pairs[:, order].copy()
            delays = self.delays[:, order].copy()
        if k:
            t -= t[-1]
        return t, pairs, delays


SCALES: dict[str, viser.uplot.Scale] = {"x": viser.uplot.Scale(time=False, auto=True)}


def _series(labels: tuple[str, ...]) -> tuple[viser.uplot.Series, ...]:
    return (
        viser.uplot.Series(label="t (s)"),
        *(
            viser.uplot.Series(label=lab, stroke=COLORS[i % len(COLORS)], width=1.5)
            for i, lab in enumerate(labels)
        ),
    )


class LiveView:
    def __init__(self, runtime: StationRuntime, host: str, port: int) -> None:
        self.runtime = runtime
        self.server = viser.ViserServer(host=host, port=port, label="teleop-station", verbose=False)
        self.port = self.server.get_port()
        self.history = History(int(WINDOW_S * SAMPLE_HZ))
        self.pose, self.ghost_pose = PlanarPose(), PlanarPose()
        self._keep_every = max(1, round(runtime.settings.rate / SAMPLE_HZ))
        self._ticks = 0
        self._last_t: float | None = None
        self._syncing: int | None = None
        """The thread putting the GUI on a configuration (:meth:`_show`), whose own callbacks
        echo nothing back; a client's update in another thread meanwhile is not ignored."""
        self.frames = 0
        self.video_frames = 0
        """Camera frames shown in the view so far."""
        self._video_seq: int | None = None
        self._next_video_s = -math.inf
        self.track_drawn: str | None = None
        """The track whose geometry the scene shows (None: none yet)."""
        self.connects = 0
        """Browser connections opened so far (each is logged)."""
        self.disconnects = 0
        """Browser connections closed so far (each is logged)."""
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._loop = self.server.get_event_loop()
        self._closing = False
        """Set by :meth:`stop`: no change is handed to viser's loop after it."""
        self._submit(self._build).result(timeout=BUILD_TIMEOUT_S)
        runtime.listeners.append(self._on_tick)
        runtime.store.subscribe(self._on_config)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._draw_loop, name="viser-view", daemon=True)
        self._thread.start()

    # viser's loop --------------------------------------------------------------------------

    def _submit(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """Run ``fn(*args)`` on viser's event loop; its result (or exception) in the future."""
        fut: Future[T] = Future()
        if self._closing:  # the view is stopping: viser's buffers would drop it with a warning
            fut.cancel()
            return fut

        def run() -> None:
            if not fut.set_running_or_notify_cancel():
                return
            try:
                fut.set_result(fn(*args))
            except BaseException as exc:  # handed to whoever reads the future
                fut.set_exception(exc)

        try:
            self._loop.call_soon_threadsafe(run)
        except RuntimeError:  # viser's loop is closed: the view is stopping
            fut.cancel()
        return fut

    def _post(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """Run ``fn(*args)`` on viser's event loop, not waiting; a failure is logged."""
        fut = self._submit(fn, *args)
        fut.add_done_callback(_log_failure)
        return fut

    # gui ----------------------------------------------------------------------------------

    def _build(self) -> None:
        self._build_gui()
        self._build_scene()

    def _build_gui(self) -> None:
        gui = self.server.gui
        cfg = self.runtime.store.current
        self.status = gui.add_markdown(self._status_text())
        self.video: viser.GuiImageHandle | None = None
        """The camera image, added below the status with the first frame (a station whose car
        has no camera shows no empty box)."""
        # viser's server checks no token, Host or Origin: unless the operator asks for them, the
        # controls that arm or reconfigure the car only show the configuration (the dashboard
        # has them); the e-stop is always live, since stopping is safe from anyone
        off = not self.runtime.settings.viser_controls
        with gui.add_folder("Controls"):
            self.arm = gui.add_button("Arm", color="green", disabled=off)
            self.estop = gui.add_button("E-STOP", color="red")
            self.delay = gui.add_slider(
                "delay (s)", min=0.0, max=5.0, step=0.05, initial_value=cfg.delay_s, disabled=off
            )
            self.b_speed = gui.add_slider(
                "b speed", min=0.5, max=20.0, step=0.5, initial_value=cfg.b.speed, disabled=off
            )
            self.b_steer = gui.add_slider(
                "b steering",
                min=0.5,
                max=20.0,
                step=0.5,
                initial_value=cfg.b.steering,
                disabled=off,
            )
            self.mode = gui.add_dropdown(
                "mode", [m.value for m in Mode], initial_value=cfg.mode.value, disabled=off
            )
            self.encoder = gui.add_dropdown(
                "encoder", [e.value for e in Encoder], initial_value=cfg.encoder.value, disabled=off
            )
            self.error = gui.add_markdown("")
        self.channel = gui.add_dropdown("channel", CHANNELS, initial_value="speed")
        self.follow = gui.add_checkbox("camera follows the car", initial_value=True)
        self.plots = {
            name: gui.add_uplot(
                tuple(np.zeros(2) for _ in range(len(labels) + 1)),  # time, then each series
                _series(labels),
                title=title,
                aspect=2.0,
                scales=SCALES,
            )
            for name, title, labels in PLOTS
        }

        self.estop.on_click(lambda _: self._estop())
        if off:
            return
        self.arm.on_click(lambda _: self._arm())
        self.delay.on_update(lambda _: self._patch({"delay_s": float(self.delay.value)}))
        self.b_speed.on_update(lambda _: self._patch({"b": {"speed": float(self.b_speed.value)}}))
        self.b_steer.on_update(
            lambda _: self._patch({"b": {"steering": float(self.b_steer.value)}})
        )
        self.mode.on_update(lambda _: self._patch({"mode": self.mode.value}))
        self.encoder.on_update(lambda _: self._patch({"encoder": self.encoder.value}))

    def _on_connect(self, client: viser.ClientHandle) -> None:
        self.connects += 1
        log.info("live view: browser %d connected", client.client_id)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self.disconnects += 1
        log.info("live view: browser %d disconnected", client.client_id)

    def _arm(self) -> None:
        try:
            self.runtime.arm("viser")
        except RuntimeError as exc:  # an observer: another station drives the car
            self._post(self._set_error, f"**refused:** {exc}")

    def _set_error(self, text: str) -> None:
        self.error.content = text

    def _estop(self) -> None:
        self.runtime.estop("viser")

    def _patch(self, update: dict[str, Any]) -> None:
        if self._syncing == threading.get_ident():
            return
        try:
            self.runtime.store.patch(update, source="viser")
            self._post(self._set_error, "")
        except ConfigError as exc:
            self._post(self._set_error, f"**refused:** {exc}")
            self._post(self._show, self.runtime.store.current)

    def _on_config(self, old: LiveConfig, new: LiveConfig, source: str) -> None:
        self._post(self._show, new)

    def _show(self, cfg: LiveConfig) -> None:
        """Put the GUI on ``cfg`` without echoing the change back (on viser's loop: the
        handles' callbacks run in the assignment, in this thread)."""
        self._syncing = threading.get_ident()
        try:
            # viser types these handles' value read-only, but assigning it is its API
            self.delay.value = cfg.delay_s  # type: ignore[misc]
            self.b_speed.value = cfg.b.speed  # type: ignore[misc]
            self.b_steer.value = cfg.b.steering  # type: ignore[misc]
            self.mode.value = cfg.mode.value  # type: ignore[misc]
            self.encoder.value = cfg.encoder.value  # type: ignore[misc]
        finally:
            self._syncing = None

    def _status_text(self) -> str:
        rt = self.runtime
        s = rt.controller.snapshot
        m = s.measured

        def ms(v: float | None) -> str:
            return "—" if v is None else f"{v * 1000:.1f} ms"

        flags = []
        if s.estop or s.vehicle_estop:
            flags.append("**E-STOP latched**")
        if s.vehicle_watchdog:
            flags.append("**watchdog tripped**")
        flags.append("armed" if s.vehicle_armed else "disarmed")
        why = rt.refusal()
        if why is not None:
            flags.insert(0, f"**observer: {why}**")
        link = "vehicle connected" if s.vehicle_connected else "**vehicle disconnected**"
        return (
            f"**teleop-station** · {link} · {' · '.join(flags)}  \n"
            f"forward {ms(m.delay_forward_s)} · back {ms(m.delay_back_s)} · "
            f"offset {ms(m.clock_offset_s)} · mode {rt.store.current.mode}"
        )

    # scene --------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        scene = self.server.scene
        # no image-based lighting (viser's default HDRI): a grid and two boxes need only the
        # default lights, and without a GPU (software WebGL, as in headless Chromium or a VM)
        # the HDRI alone brings the view from ~30 to under 1 frame per second; a hemisphere light
        # keeps the boxes' sides visible
        scene.configure_environment_map(None)
        scene.add_light_hemisphere(
            "/sky", sky_color=(255, 255, 255), ground_color=(120, 120, 130), intensity=1.5
        )
        scene.add_grid("/grid", width=60.0, height=60.0, cell_size=1.0, section_size=5.0)
        self.car = scene.add_box(
            "/car", color=(30, 90, 200), dimensions=(0.5, 0.3, 0.15), position=(0.0, 0.0, 0.075)
        )
        self.ghost = scene.add_box(
            "/ghost",
            color=(240, 160, 40),
            dimensions=(0.5, 0.3, 0.15),
            opacity=0.35,
            position=(0.0, 0.0, 0.075),
            visible=False,
        )

    # the control loop's side ---------------------------------------------------------------

    def _on_tick(self, s: Snapshot) -> None:
        dt = (
            self.runtime.settings.period_s if self._last_t is None else max(s.t - self._last_t, 0.0)
        )
        self._last_t = s.t
        if self.runtime.world.pose is not None:
            pass  # the car reports its pose: the draw thread places car and ghost from it
        else:
            self.pose.step(s.y_r[0], s.y_r[1], dt)
            if self.runtime.controller.smith_on and not s.observer:
                self.ghost_pose.step(s.yhat[0], s.yhat[1], dt)
            else:
                self.ghost_pose.x, self.ghost_pose.y, self.ghost_pose.heading = (
                    self.pose.x,
                    self.pose.y,
                    self.pose.heading,
                )
        self._ticks += 1
        if self._ticks % self._keep_every == 0:
            self.history.append(s)

    # drawing ------------------------------------------------------------------------------

    def _draw_loop(self) -> None:
        period = 1.0 / DRAW_HZ
        pending: Future[None] | None = None
        while not self._stop.wait(period):
            # a frame viser's loop has not drawn yet is not queued behind: this one is skipped
            if pending is None or pending.done():
                pending = self._post(self._frame)

    def _frame(self) -> None:
        # no browser watches: nothing to draw for. viser would still build and keep every
        # frame's messages for the browsers to come (a few per cent of a core); a browser that
        # connects gets the last frame drawn, then the current one within a frame period
        if not self.server.get_clients():
            return
        self.draw()
        self.draw_video()

    def draw(self) -> None:
        """One frame of the plots, the scene and the status (on viser's loop)."""
        t, pairs, delays = self.history.window()
        if t.size < 2:
            return
        c = CHANNELS.index(self.channel.value)
        idx = {name: k for k, name in enumerate(SIGNALS)}

        def col(name: str) -> np.ndarray:
            out: np.ndarray = np.nan_to_num(pairs[idx[name], :, c])
            return out

        with self.server.atomic():
            self.plots["power"].data = (t, col("x_o"), col("y_o"), col("x_r"), col("y_r"))
            self.plots["waves"].data = (t, col("u_o"), col("v_o"), col("u_r"), col("v_r"))
            self.plots["energy"].data = (
                t, col("channel"), col("diss_o"), col("diss_r"), col("term_r"), col("port_r")
            )  # fmt: skip
            self.plots["delay"].data = (t, np.nan_to_num(delays[0]), np.nan_to_num(delays[1]))
            self._place_from_world()
            self.car.position = (self.pose.x, self.pose.y, 0.075)
            self.car.wxyz = self.pose.wxyz()
            ctl = self.runtime.controller
            self.ghost.visible = ctl.smith_on and not ctl.observer
            self.ghost.position = (self.ghost_pose.x, self.ghost_pose.y, 0.075)
            self.ghost.wxyz = self.ghost_pose.wxyz()
            self.status.content = self._status_text()
        if self.follow.value and self.frames % FOLLOW_EVERY == 0:
            self._follow()
        self.frames += 1

    def draw_video(self) -> None:
        """The newest camera frame, if there is one not shown yet and the rate allows."""
        shown = self.runtime.video.latest
        now = time.monotonic()
        rate = self.runtime.settings.viser_video_rate_hz
        if rate <= 0 or shown is None or shown.frame.seq == self._video_seq:
            return
        if now < self._next_video_s:
            return
        self._next_video_s = now + 1.0 / rate
        self._video_seq = shown.frame.seq
        f = shown.frame
        image = simplejpeg.decode_jpeg(
            f.jpeg,
            colorspace="RGB",
            fastdct=True,
            min_width=max(f.width // 2, 1),
            min_height=max(f.height // 2, 1),
        )
        if self.video is None:
            self.video = self.server.gui.add_image(
                image, label="camera", format="jpeg", order=self.status.order + 0.5
            )
        else:
            self.video.image = image
        self.video_frames += 1

    def _place_from_world(self) -> None:
        """With a pose from the car (a track world): draw the track once per track, the car and
        the ghost at the world's poses, and the trail (5 times a second)."""
        world = self.runtime.world
        state = world.state()
        if state["pose"] is None:
            return
        if state["track"] != self.track_drawn:
            self._draw_track(world.geometry())
            self.track_drawn = state["track"]
        self.pose.x, self.pose.y, self.pose.heading = state["pose"]
        ghost = state["ghost"] or state["pose"]
        self.ghost_pose.x, self.ghost_pose.y, self.ghost_pose.heading = ghost
        if self.frames % FOLLOW_EVERY == 0 and len(state["trail"]) > 1:
            self.server.scene.add_line_segments(
                "/trail",
                polyline_segments(state["trail"], False, 0.02),
                (80, 160, 255),
                thickness=0.04,
            )

    def _draw_track(self, geometry: dict[str, Any] | None) -> None:
        scene = self.server.scene
        if geometry is None:
            for name in ("/track/surface", "/track/left", "/track/right", "/track/centre"):
                scene.remove_by_name(name)
            return
        vertices, faces = surface_mesh(geometry, 0.001)
        scene.add_mesh_simple("/track/surface", vertices, faces, color=(70, 78, 90), side="double")
        for edge in ("left", "right"):
            scene.add_line_segments(
                f"/track/{edge}",
                polyline_segments(geometry[edge], True, 0.01),
                (235, 235, 235),
                thickness=0.05,
            )
        scene.add_line_segments(
            "/track/centre",
            polyline_segments(geometry["centre"][::2], True, 0.01),
            (150, 150, 150),
            thickness=0.02,
        )

    def _follow(self) -> None:
        """Chase camera: behind and above the car, looking at it."""
        p = self.pose
        target = (p.x, p.y, 0.0)
        eye = (p.x - 3.0 * math.cos(p.heading), p.y - 3.0 * math.sin(p.heading), 1.8)
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.position = eye
                client.camera.look_at = target

    def stop(self) -> None:
        """Stop drawing, let viser's loop finish the changes already handed to it (none is
        taken after this), then stop viser's server. Idempotent."""
        if self._closing:
            return
        self._stop.set()
        self._thread.join(2.0)
        if self._on_tick in self.runtime.listeners:
            self.runtime.listeners.remove(self._on_tick)
        barrier = self._submit(lambda: None)  # after every change submitted before it
        self._closing = True
        try:
            barrier.result(timeout=2.0)
        except CancelledError:  # viser's loop is closed already
            pass
        except TimeoutError:  # a loop that does not answer is stopped all the same
            log.warning("live view: viser's loop did not finish its changes in 2 s")
        self.server.stop()


def _log_failure(fut: Future[Any]) -> None:
    """A change to the view that failed is logged: a view must never take the station down."""
    if not fut.cancelled() and fut.exception() is not None:
        log.error("live view update failed", exc_info=fut.exception())
