"""One PNG per scenario and delay (and per off-nominal family), the modes overlaid."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from teleop_core import SPEED, STEERING
from teleop_core.sim import CaseOutcome, SimCase
from teleop_core.track import load_track


def group_key(c: SimCase) -> str:
    """File stem shared by the cases that differ only in mode or vehicle-side predictor (and,
    for courses, the track's name after the scenario)."""
    parts = [c.scenario] + ([Path(c.track).stem] if c.scenario == "course" else [])
    parts.append(f"{c.delay_s:g}s")
    if c.delay_back_s is not None and c.delay_back_s != c.delay_s:
        parts.append(f"back{c.delay_back_s:g}s")
    if c.encoder.value != "matched":
        parts.append(c.encoder.value)
    if c.jitter_s:
        parts.append(f"jitter{c.jitter_s * 1000:g}ms")
    if c.loss:
        parts.append(f"loss{c.loss * 100:g}pct")
    if c.energy_guard is not None:
        parts.append("guard" if c.energy_guard else "noguard")
    if c.model != c.vehicle:
        parts.append(
            "mismatch"
            + re.sub(r"[^0-9]", "", f"{c.model.time_constant_s / c.vehicle.time_constant_s:.2f}")
        )
    return "-".join(parts).replace(".", "p")


def _label(c: SimCase) -> str:
    return f"{c.mode} ({c.steering_predictor})" if c.scenario == "maneuver" else str(c.mode)


def plot_group(outcomes: Sequence[CaseOutcome], path: Path) -> None:
    """Vehicle speed, operator-side speed and channel energy (or, for maneuvers, the steering
    command against what the vehicle acted on; for courses, the driven paths over the track)
    for a group of cases."""
    if outcomes[0].case.scenario == "course":
        plot_course(outcomes, path)
        return
    maneuver = outcomes[0].case.scenario == "maneuver"
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for o in outcomes:
        tr, label = o.trace, _label(o.case)
        if maneuver:
            axes[0].plot(tr.t, tr.x_r[:, STEERING], label=label, lw=1)
            axes[1].plot(
                tr.t, tr.command_at_vehicle[:, STEERING] - tr.x_o[:, STEERING], label=label, lw=1
            )
        else:
            axes[0].plot(tr.t, tr.y_r[:, SPEED], label=label, lw=1.2)
            axes[1].plot(tr.t, tr.y_o[:, SPEED], label=label, lw=1.2)
        axes[2].plot(tr.t, tr.channel_energy[:, STEERING if maneuver else SPEED], label=label, lw=1)
    first = outcomes[0]
    if maneuver:
        axes[0].plot(
            first.trace.t, first.trace.x_o[:, STEERING], "k--", lw=0.8, label="operator command"
        )
        axes[0].set_ylabel("steering x_r")
        axes[1].set_ylabel("prediction error")
    else:
        for ax in axes[:2]:
            ax.axhline(first.case.target, color="k", ls=":", lw=0.8)
        axes[0].set_ylabel("vehicle speed y_r (m/s)")
        axes[1].set_ylabel("operator sees y_o (m/s)")
    axes[2].set_ylabel("channel energy E_c")
    axes[2].set_xlabel("t (s)")
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(path.stem)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_course(outcomes: Sequence[CaseOutcome], path: Path) -> None:
    """The driven path of each mode over the track (surface, borders, start), one delay: solid
    while the case drove, ending with a cross where it was lost or stopped short."""
    track = load_track(outcomes[0].case.track)
    right, left = track.borders()
    fig, ax = plt.subplots(figsize=(9, 8))
    ring = np.concatenate([left, left[:1], right[:1][::-1], right[::-1]])
    ax.fill(ring[:, 0], ring[:, 1], color="0.9", lw=0)
    for edge in (left, right):
        closed = np.concatenate([edge, edge[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="0.3", lw=0.8)
    ax.plot(track.xy[:, 0], track.xy[:, 1], color="0.6", lw=0.5, ls=":")
    ax.plot(*track.xy[0], "k>", ms=8)
    for o in outcomes:
        assert o.course is not None
        p, m = o.course.path, o.course.metrics
        drove = p.active | np.concatenate([[True], p.active[:-1]])
        xy = p.pose[drove]
        lap = f"{m['lap_time_s']:.1f} s" if m["completed"] else "not completed"
        (line,) = ax.plot(xy[:, 0], xy[:, 1], lw=1.1, label=f"{o.case.mode}: {lap}")
        if not m["completed"]:
            ax.plot(xy[-1, 0], xy[-1, 1], "x", color=line.get_color(), ms=9, mew=2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(path.stem)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def groups(outcomes: Sequence[CaseOutcome]) -> dict[str, list[CaseOutcome]]:
    out: dict[str, list[CaseOutcome]] = {}
    for o in outcomes:
        out.setdefault(group_key(o.case), []).append(o)
    return out
