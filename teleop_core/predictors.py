"""Vehicle-side predictors that bridge the forward delay (MATH.md, "Minimum-jerk predictor").

Each predictor sees the samples the vehicle receives (sender timestamp, value) and predicts the
value the operator is sending *now*, ``horizon = now - stamp`` ahead of the newest sample:

* :class:`HoldPredictor`: zero-order hold, the paper's "uses the previously received value";
* :class:`LinearPredictor`: slope of the last two recorded samples, extrapolated;
* :class:`MinimumJerkPredictor`: the bounded minimum-jerk predictor.

Values are ``(n, C)`` arrays (n elements, C channels), each channel with its own range
``±scale``. Samples are recorded at most every ``record_period_s`` (sender time), which bounds the
fitting work independently of the loop rate.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def min_jerk_profile(gamma: ArrayLike) -> Array:
    """``s(γ) = 10γ³ - 15γ⁴ + 6γ⁵`` (Flash & Hogan 1985; the paper's eq. mj), unclamped."""
    g = np.asarray(gamma, dtype=np.float64)
    return g * g * g * (10.0 + g * (-15.0 + 6.0 * g))


def min_jerk(x1: ArrayLike, x2: ArrayLike, t1: ArrayLike, t2: ArrayLike, t: ArrayLike) -> Array:
    """The minimum-jerk movement from ``x1`` at ``t1`` to ``x2`` at ``t2``, evaluated at ``t``
    with ``γ`` clamped to [0, 1] (the paper's literal extrapolation past ``t2`` diverges)."""
    a, b = np.asarray(x1, dtype=np.float64), np.asarray(x2, dtype=np.float64)
    start, end = np.asarray(t1, dtype=np.float64), np.asarray(t2, dtype=np.float64)
    g = (np.asarray(t, dtype=np.float64) - start) / (end - start)
    out: Array = a + (b - a) * min_jerk_profile(np.minimum(np.maximum(g, 0.0), 1.0))
    return out


class HoldPredictor:
    """Zero-order hold: the newest received value. Also the base of the others: it records the
    received samples and keeps the newest one."""

    def __init__(
        self,
        n: int,
        channels: int,
        scale: ArrayLike,
        record_period_s: float = 0.01,
        window: int = 160,
        max_horizon_s: ArrayLike = 2.0,
    ) -> None:
        cap = np.broadcast_to(np.asarray(max_horizon_s, dtype=np.float64), (n,)).copy()
        if record_period_s <= 0 or window < 2 or np.any(~(cap >= 0)):
            raise ValueError("require record_period_s > 0, window >= 2, max_horizon_s >= 0")
        self.n, self.channels = n, channels
        self.scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (n, channels)).copy()
        self.record_period_s = record_period_s
        self.window = window
        self.max_horizon_s = cap
        """Per-element cap on the prediction horizon, s."""
        self.latest_t = np.full(n, -np.inf)
        self.latest_x = np.zeros((n, channels))
        self.t = np.full((n, window), -np.inf)
        self.x = np.zeros((n, window, channels))
        self.count = np.zeros(n, dtype=np.int64)
        self._next_record = np.full(n, -np.inf)
        self._rows = np.arange(n)

    def reset(self) -> None:
        self.latest_t[:] = -np.inf
        self.latest_x[...] = 0.0
        self.t[...] = -np.inf
        self.x[...] = 0.0
        self.count[:] = 0
        self._next_record[:] = -np.inf

    def set_scale(self, scale: ArrayLike) -> None:
        """Change the channels' range (the wave scale changes with ``b``)."""
        self.scale = np.broadcast_to(
            np.asarray(scale, dtype=np.float64), (self.n, self.channels)
        ).copy()

    def observe(self, new: ArrayLike, stamp_s: ArrayLike, value: ArrayLike) -> NDArray[np.bool_]:
        """Take the newest received sample of the elements in mask ``new``; returns the mask of
        those recorded into the history (at most one per ``record_period_s``)."""
        new = np.asarray(new, dtype=bool)
        # count_nonzero, not any()/all(): a quarter of the cost, in a live tick before its send
        n_new = np.count_nonzero(new)
        if not n_new:
            return new
        stamp = np.asarray(stamp_s, dtype=np.float64)
        val = np.asarray(value, dtype=np.float64)
        if n_new == new.size:
            self.latest_t = stamp.copy()
            self.latest_x = val.copy()
        else:
            self.latest_t = np.where(new, stamp, self.latest_t)
            self.latest_x = np.where(new[:, None], val, self.latest_x)
        rec = new & (stamp >= self._next_record)
        if np.count_nonzero(rec):
            self._next_record = np.where(
                rec, stamp + self.record_period_s * (1 - 1e-9), self._next_record
            )
            idx = np.flatnonzero(rec)
            slot = self.count[idx] % self.window
            self.t[idx, slot] = stamp[idx]
            self.x[idx, slot] = val[idx]
            self.count[idx] += 1
            self._recorded(idx)
        return rec

    def _recorded(self, idx: NDArray[np.int64]) -> None:
        """Hook for subclasses: elements ``idx`` have a new recorded sample."""

    def fit_pending(self) -> None:
        """Run the work a predictor built with ``defer_fit`` postponed (none here)."""

    def horizon(self, now_s: ArrayLike) -> Array:
        h = np.asarray(now_s, dtype=np.float64) - self.latest_t
        return np.where(np.isfinite(h), np.minimum(np.maximum(h, 0.0), self.max_horizon_s), 0.0)

    def predict(self, now_s: ArrayLike) -> Array:
        return self.latest_x.copy()

    def _clip(self, x: Array) -> Array:
        return np.minimum(np.maximum(x, -self.scale), self.scale)


class LinearPredictor(HoldPredictor):
    """Linear extrapolation from the slope of the last two recorded samples, clamped to range."""

    def predict(self, now_s: ArrayLike) -> Array:
        i1 = (self.count - 1) % self.window
        i0 = (self.count - 2) % self.window
        t1, t0 = self.t[self._rows, i1], self.t[self._rows, i0]
        ok = (self.count >= 2) & np.isfinite(t0) & (t1 > t0)
        span = np.where(ok, t1 - np.where(ok, t0, 0.0), 1.0)
        slope = np.where(
            ok[:, None], (self.x[self._rows, i1] - self.x[self._rows, i0]) / span[:, None], 0.0
        )
        return self._clip(self.latest_x + slope * self.horizon(now_s)[:, None])


class MinimumJerkPredictor(HoldPredictor):
    """Bounded minimum-jerk predictor (MATH.md).

    The received signal since its last rest is taken as a partial minimum-jerk movement
    ``x(t) = x1 + A s((t - t0)/D)`` from the rest value ``x1``. At each recorded sample the start
    ``t0`` (up to ``max_lead_s`` before the rest was seen to end, since a movement starts with
    zero velocity and is noticed late) and the duration ``D`` (a grid over the human movement
    durations ``[min_duration_s, max_duration_s]``) are chosen by least squares, the amplitude
    ``A`` in closed form for each pair; end points outside the range are rejected. The prediction
    is the newest value plus the model's increment over the horizon, with ``γ`` clamped to
    [0, 1] and the result clamped to the range. With no movement, or too little of it, it holds
    the last value.

    A channel is *at rest* while its recorded samples move less than ``rest_tol · scale`` per
    record period for ``rest_s``; every rest sample moves the origin ``(t1, x1)``.

    With ``defer_fit`` the least-squares fit (milliseconds, the bulk of the work) runs at
    :meth:`fit_pending` instead of inside :meth:`observe`: a live loop observes, predicts with
    the fit it has (from the previous recorded sample, one record period old), sends its output,
    and only then refits, so the fit never delays what the loop sends; the rest bookkeeping of a
    recorded sample waits with it (it changes nothing the prediction reads until the fit). The
    newest value itself is used at once either way. Without it (the bench) each fit is used
    from the sample it was made at.
    """

    REFINEMENTS = 4
    """Rounds of local 5x5 grid refinement after the coarse grid (each 2.5 times finer)."""

    def __init__(
        self,
        n: int,
        channels: int,
        scale: ArrayLike,
        record_period_s: float = 0.01,
        window: int = 160,
        max_horizon_s: ArrayLike = 2.0,
        rest_s: float = 0.05,
        rest_tol: float = 5e-4,
        min_samples: int = 3,
        min_duration_s: float = 0.2,
        max_duration_s: float = 2.0,
        max_lead_s: float = 0.3,
        n_durations: int = 4,
        n_leads: int = 8,
        defer_fit: bool = False,
    ) -> None:
        super().__init__(n, channels, scale, record_period_s, window, max_horizon_s)
        self.defer_fit = defer_fit
        self._unbooked: NDArray[np.int64] | None = None
        self._pending: tuple[NDArray[np.int64], NDArray[np.bool_]] | None = None
        if not 0 < min_duration_s <= max_duration_s or max_lead_s < 0:
            raise ValueError("require 0 < min_duration_s <= max_duration_s and max_lead_s >= 0")
        self.rest_s, self.rest_tol, self.min_samples = rest_s, rest_tol, min_samples
        self.max_lead_s = max_lead_s
        self.min_duration_s, self.max_duration_s = min_duration_s, max_duration_s
        durations = np.geomspace(min_duration_s, max_duration_s, n_durations)
        leads = np.linspace(0.0, max_lead_s, n_leads)
        self._n_leads = n_leads
        self._dur_ratio = float(durations[1] / durations[0]) if n_durations > 1 else 1.0
        self._dur = np.repeat(durations, n_leads)  # (J,)
        self._lead = np.tile(leads, n_durations)
        local = np.linspace(-1.0, 1.0, 5)
        self._local_lead, self._local_dur = (g.ravel() for g in np.meshgrid(local, local))
        self._scratch = np.empty((3, n * channels * window * max(self._dur.size, local.size**2)))
        self.origin_t = np.full((n, channels), -np.inf)
        self.origin_x = np.zeros((n, channels))
        self.quiet = np.zeros((n, channels), dtype=np.int64)
        self.fit_a = np.zeros((n, channels))
        self.fit_t0 = np.zeros((n, channels))
        self.fit_d = np.ones((n, channels))
        self.moving = np.zeros((n, channels), dtype=bool)

    def reset(self) -> None:
        super().reset()
        self.origin_t[...] = -np.inf
        self.origin_x[...] = 0.0
        self.quiet[...] = 0
        self.fit_a[...] = 0.0
        self.fit_t0[...] = 0.0
        self.fit_d[...] = 1.0
        self.moving[...] = False
        self._unbooked = None
        self._pending = None

    def observe(self, new: ArrayLike, stamp_s: ArrayLike, value: ArrayLike) -> NDArray[np.bool_]:
        self._book_pending()  # a deferred record's bookkeeping reads the history as it was
        return super().observe(new, stamp_s, value)

    def _recorded(self, idx: NDArray[np.int64]) -> None:
        if self.defer_fit:
            # nothing here changes this tick's prediction: the rest bookkeeping waits too
            self._unbooked = idx
        else:
            self._apply_fit(idx, self._book(idx))

    def _book_pending(self) -> None:
        idx, self._unbooked = self._unbooked, None
        if idx is not None:
            self._pending = (idx, self._book(idx))  # a newer sample supersedes an unfitted one

    def _book(self, idx: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Rest bookkeeping for the newly recorded samples of elements ``idx``: their quiet
        count and origin; returns which channels move enough to fit."""
        slot = (self.count[idx] - 1) % self.window
        prev = (self.count[idx] - 2) % self.window
        t_new = self.t[idx, slot]
        x_new = self.x[idx, slot]
        x_prev = np.where((self.count[idx] >= 2)[:, None], self.x[idx, prev], x_new)
        still = np.abs(x_new - x_prev) <= self.rest_tol * self.scale[idx]
        self.quiet[idx] = np.where(still, self.quiet[idx] + 1, 0)
        first = ~np.isfinite(self.origin_t[idx])
        at_rest = (self.quiet[idx] * self.record_period_s >= self.rest_s - 1e-12) | first
        self.origin_t[idx] = np.where(at_rest, t_new[:, None], self.origin_t[idx])
        self.origin_x[idx] = np.where(at_rest, x_new, self.origin_x[idx])
        t1 = self.origin_t[idx]
        n_in = (self.t[idx][:, None, :] > t1[:, :, None]).sum(axis=2)
        amplitude = np.abs(self.latest_x[idx] - self.origin_x[idx])
        moving = (~at_rest) & (n_in >= self.min_samples)
        moving &= amplitude > self.rest_tol * self.scale[idx]
        out: NDArray[np.bool_] = moving
        return out

    def fit_pending(self) -> None:
        self._book_pending()
        pending, self._pending = self._pending, None
        if pending is not None:
            self._apply_fit(*pending)

    def _apply_fit(self, idx: NDArray[np.int64], moving: NDArray[np.bool_]) -> None:
        self.moving[idx] = moving
        if np.any(moving):
            m_idx, c_idx = np.nonzero(moving)
            self._fit(idx[m_idx], c_idx)

    def _fit(self, rows: NDArray[np.int64], chans: NDArray[np.int64]) -> None:
        t1 = self.origin_t[rows, chans]  # (k,)
        x1 = self.origin_x[rows, chans]
        # only the newest samples that can belong to the movement (ring order does not matter)
        since = self.t[rows] > (t1 - self.max_lead_s)[:, None]
        m = int(since.sum(axis=1).max())
        back = (self.count[rows][:, None] - 1 - np.arange(m)[None, :]) % self.window
        tt = np.take_along_axis(self.t[rows], back, axis=1)  # (k, m)
        xx = np.take_along_axis(self.x[rows, :, chans], back, axis=1)
        w = np.isfinite(tt) & (tt > (t1 - self.max_lead_s)[:, None])
        d = np.where(w, xx - x1[:, None], 0.0)
        # samples outside the movement at -inf: their profile is exactly 0, no mask to apply
        t_used = np.where(w, tt, -np.inf)
        bound = self.scale[rows, chans][:, None] * (1 + 1e-9)
        k = rows.size
        # coarse grid over (start, duration), then finer grids around the best pair
        t0 = t1[:, None] - self._lead[None, :]
        dur = np.broadcast_to(self._dur, (k, self._dur.size))
        a, resid = self._least_squares(t_used, d, x1, t0, dur, bound)
        pick = np.arange(k)
        lo_t0 = (t1 - self.max_lead_s)[:, None]
        lead_step = self.max_lead_s / max(self._n_leads - 1, 1)
        log_ratio = np.log(self._dur_ratio)
        f0, f1 = self._local_lead, self._local_dur
        for _ in range(self.REFINEMENTS):
            # the grid's centre is the incumbent pair, so a refinement never makes the fit worse
            best = np.argmin(resid, axis=1)
            c0, c1 = t0[pick, best], dur[pick, best]
            t0 = np.clip(c0[:, None] + f0[None, :] * lead_step, lo_t0, t1[:, None])
            dur = np.clip(
                c1[:, None] * np.exp(f1[None, :] * log_ratio),
                self.min_duration_s,
                self.max_duration_s,
            )
            a, resid = self._least_squares(t_used, d, x1, t0, dur, bound)
            lead_step /= 2.5
            log_ratio /= 2.5
        best = np.argmin(resid, axis=1)
        ok = np.isfinite(resid[pick, best])
        self.fit_a[rows, chans] = np.where(ok, a[pick, best], 0.0)
        self.fit_t0[rows, chans] = np.where(ok, t0[pick, best], t1)
        self.fit_d[rows, chans] = np.where(ok, dur[pick, best], 1.0)
        self.moving[rows, chans] = ok

    def _work(self, k: int, w: int, j: int) -> tuple[Array, Array, Array]:
        """Three ``(k, w, j)`` scratch arrays, views of buffers allocated once (``__init__`` sizes
        them for the largest fit: every channel, a full window, the larger grid): the fit runs at
        every recorded sample for the life of the process, and fresh temporaries of this size
        (tens of kB each) fragment the allocator's heap."""
        size = k * w * j
        g, s, p = (buf[:size].reshape(k, w, j) for buf in self._scratch)
        return g, s, p

    def _least_squares(
        self, t: Array, d: Array, x1: Array, t0: Array, dur: Array, bound: Array
    ) -> tuple[Array, Array]:
        """Amplitude (closed form) and residual of ``d ≈ A s((t - t0)/D)`` per candidate.

        ``t, d``: ``(k, W)`` samples (``t = -inf`` where a sample does not count); ``t0, dur``:
        ``(k, J)`` candidates. Candidates whose end
        point ``x1 + A`` leaves the range get an infinite residual.
        """
        g, s, p = self._work(t.shape[0], t.shape[1], t0.shape[1])
        # min_jerk_profile(clip(g, 0, 1)) in place, the same operations in the same order
        np.subtract(t[:, :, None], t0[:, None, :], out=g)
        g /= dur[:, None, :]
        np.maximum(g, 0.0, out=g)
        np.minimum(g, 1.0, out=g)
        np.multiply(g, g, out=s)
        s *= g
        np.multiply(g, 6.0, out=p)
        p += -15.0
        p *= g
        p += 10.0
        s *= p
        ss = np.einsum("kwj,kwj->kj", s, s)
        sd = np.einsum("kwj,kw->kj", s, d)
        dd = np.einsum("kw,kw->k", d, d)[:, None]
        a = sd / np.maximum(ss, 1e-300)
        resid = np.where((ss > 0) & (np.abs(x1[:, None] + a) <= bound), dd - a * sd, np.inf)
        return a, resid

    def predict(self, now_s: ArrayLike) -> Array:
        h = self.horizon(now_s)[:, None]
        t_last = self.latest_t[:, None]

        def model(t: Array) -> Array:
            g = np.minimum(np.maximum((t - self.fit_t0) / self.fit_d, 0.0), 1.0)
            return self.fit_a * min_jerk_profile(g)

        if not np.count_nonzero(self.moving):
            return self._clip(self.latest_x)
        with np.errstate(invalid="ignore"):
            increment = np.where(self.moving, model(t_last + h) - model(t_last), 0.0)
        return self._clip(self.latest_x + increment)
