"""Operator models, metrics, Smith predictor and the closed loop (MATH.md, BENCH.md)."""

from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest

from teleop_core.metrics import response_metrics
from teleop_core.modes import Encoder, Mode
from teleop_core.operators import ManeuverParams, PITracker, maneuver_command
from teleop_core.sim import ClosedLoop, SimCase, simulate
from teleop_core.vehicle import VehicleParams

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_first_order_metrics() -> None:
    dt, tau = 0.001, 0.5
    t = np.arange(round(10 / dt)) * dt
    y = 2.0 * (1 - np.exp(-t / tau))
    m = response_metrics(y, dt, 2.0)
    assert m.settled
    assert m.settling_time_s == pytest.approx(tau * np.log(50), abs=2 * dt)
    assert m.overshoot_pct == pytest.approx(0.0, abs=1e-6)
    assert m.steady_state_error_pct < 0.01
    assert m.iae == pytest.approx(2.0 * tau, rel=1e-2)


def test_a_reverse_step_overshoots_only_past_its_target() -> None:
    """A negative target mirrors the positive one: a first-order response to -2 does not
    overshoot (the literal ``max y - final`` would call its start at 0 an overshoot of 100%),
    and one that passes -2 overshoots as its mirror image passing +2 does."""
    dt, tau = 0.001, 0.5
    t = np.arange(round(10 / dt)) * dt
    y = 2.0 * (1 - np.exp(-t / tau))
    up, down = response_metrics(y, dt, 2.0), response_metrics(-y, dt, -2.0)
    assert down.overshoot_pct == pytest.approx(up.overshoot_pct, abs=1e-9)
    assert down.overshoot_pct == pytest.approx(0.0, abs=1e-6)
    past = -y - 0.2 * np.exp(-(((t - 3.0) / 0.3) ** 2))  # passes -2 by about 0.195
    over = response_metrics(past, dt, -2.0).overshoot_pct
    assert over == pytest.approx(response_metrics(-past, dt, 2.0).overshoot_pct, abs=1e-9)
    assert over == pytest.approx((-past.min() - 2.0) / 2.0 * 100.0, rel=1e-6)


def test_oscillation_is_not_settled() -> None:
    dt = 0.001
    t = np.arange(round(10 / dt)) * dt
    m = response_metrics(1 + 0.2 * np.sin(2 * np.pi * t), dt, 1.0)
    assert not m.settled and m.settling_time_s is None


def test_pi_conditional_integration() -> None:
    pi = PITracker(0.15, 0.25, 3.75, 1)
    for _ in range(1000):
        x = pi.command(np.array([-100.0]), 0.01)  # saturated, error pushing further
    assert x[0] == 1.0 and pi.integral[0] == 0.0
    x = pi.command(np.array([3.75]), 0.01)
    assert x[0] == 0.0


def test_maneuver_is_bounded_sampled_and_reproducible() -> None:
    p = ManeuverParams(sample_s=0.01)
    a = maneuver_command(30.0, 0.001, p, np.random.default_rng(3))
    b = maneuver_command(30.0, 0.001, p, np.random.default_rng(3))
    assert np.array_equal(a, b)
    assert np.abs(a).max() <= p.max_amplitude + 1e-12
    assert np.all(a[: round(p.min_rest_s / 0.001)] == 0.0)
    changes = np.flatnonzero(np.diff(a)) + 1
    assert np.all(changes % 10 == 0)  # held between input-device samples


def _trace(case: SimCase) -> tuple[np.ndarray, np.ndarray]:
    loop = ClosedLoop([case])
    y_o, y_r = [], []
    for _ in range(round(case.duration_s / case.dt_s)):
        loop.tick()
        y_o.append(loop.y_o[0, 0])
        y_r.append(loop.y_r[0, 0])
    return np.array(y_o), np.array(y_r)


def test_smith_with_perfect_model_restores_the_delay_free_response() -> None:
    base = SimCase("s0", scenario="tracking", mode=Mode.WAVE_SMITH, duration_s=6.0, dt_s=0.002)
    y_o0, y_r0 = _trace(base)
    delayed = SimCase(
        "s1", scenario="tracking", mode=Mode.WAVE_SMITH, delay_s=0.4, duration_s=6.0, dt_s=0.002
    )
    y_o1, y_r1 = _trace(delayed)
    assert np.allclose(y_o1, y_o0, atol=1e-9)
    assert np.allclose(y_r1[200:], y_r0[:-200], atol=1e-9)  # the vehicle lags by exactly tau_f


def test_smith_mismatch_changes_the_operator_view() -> None:
    kw = dict(scenario="tracking", mode=Mode.WAVE_SMITH, delay_s=0.4, duration_s=6.0, dt_s=0.002)
    y_perfect, _ = _trace(SimCase("p", **kw))  # type: ignore[arg-type]
    y_wrong, _ = _trace(SimCase("m", model=VehicleParams(time_constant_s=0.35), **kw))  # type: ignore[arg-type]
    assert np.abs(y_perfect - y_wrong).max() > 0.05


def test_wave_is_transparent_at_dc_and_b_no_longer_sets_the_pedal_gain() -> None:
    """``x_o = p v_max / b``: half pedal is half of ``v_max`` whatever ``b`` is; with the
    paper's coupling (``x_o = p``) the matched port's DC gain ``y = b x_o`` makes ``b`` the
    speed at full pedal, so ``b = 8`` and half input give 4 m/s (the paper reports 3.5)."""
    out = simulate(
        [
            SimCase("a", duration_s=20.0, dt_s=0.002),
            SimCase("b", b=8.0, duration_s=20.0, dt_s=0.002),
            SimCase("paper", b=8.0, pedal_coupled=True, duration_s=20.0, dt_s=0.002),
        ]
    )
    assert out[0].vehicle.final == pytest.approx(3.75, rel=1e-3)
    assert out[0].operator.final == pytest.approx(3.75, rel=1e-3)
    assert out[1].vehicle.final == pytest.approx(3.75, rel=1e-3)
    assert out[2].vehicle.final == pytest.approx(4.0, rel=1e-3)


@pytest.mark.parametrize("mode", [Mode.WAVE_MJ, Mode.WAVE_PREDICTORS])
@pytest.mark.parametrize("scenario", ["step", "tracking"])
def test_the_car_side_predictors_range_is_the_full_pedal_at_any_b(
    mode: Mode, scenario: str
) -> None:
    """The vehicle-side predictors clamp their prediction to the full command in wave units.
    With ``b`` decoupled from the pedal that is ``sqrt(b/2) v_max / b`` on the speed channel;
    one command unit (``sqrt(b/2)``) would cap the car at ``b`` m/s wherever ``b < v_max`` (1
    and 2 m/s here, against 3.75)."""
    cases = [
        SimCase(
            f"b{b}", scenario=scenario, mode=mode, b=b, delay_s=0.25, duration_s=15.0, dt_s=0.002
        )
        for b in (1.0, 2.0, 10.0)
    ]
    for c, o in zip(cases, simulate(cases), strict=True):
        assert o.vehicle.final == pytest.approx(3.75, rel=1e-3), c.name
        assert o.vehicle.settled, c.name


def test_the_energy_tank_holds_the_wave_of_half_pedal_at_any_b() -> None:
    """The tank's capacity is the wave power of half pedal over the round trip, the pedal's
    scale into the port included: ``b (p v_max / (2 b))²/4``. Sized for half a command unit
    it would be 56 times too small at ``b = 1``: with 20 ms of jitter the guarded loop drains
    it and the car stalls (at rest with ``b = 1``, at 3.6 m/s with ``b = 2``)."""
    kw = dict(scenario="tracking", delay_s=0.25, jitter_s=0.02, duration_s=20.0, dt_s=0.002)
    cases = [
        SimCase(f"{m.value}-b{b}", mode=m, b=b, energy_guard=True, **kw)  # type: ignore[arg-type]
        for m in (Mode.WAVE, Mode.WAVE_PREDICTORS)
        for b in (1.0, 2.0)
    ]
    for c, o in zip(cases, simulate(cases), strict=True):
        half = 0.5 * c.model.v_max / c.b
        rtt = 2 * c.delay_s
        assert c.tank_capacity()[0] == pytest.approx(c.b * half**2 / 4 * (rtt + 0.1))
        assert o.vehicle.settled, c.name
        assert o.vehicle.final == pytest.approx(3.75, rel=2e-3), c.name
        assert o.terminal_energy_min >= -o.initial_energy


def test_case_alone_equals_case_in_a_batch() -> None:
    c = SimCase(
        "j",
        scenario="tracking",
        mode=Mode.WAVE_PREDICTORS,
        delay_s=0.3,
        jitter_s=0.01,
        loss=0.05,
        duration_s=8.0,
        dt_s=0.002,
        seed=4,
    )
    others = [
        SimCase(
            f"o{i}",
            scenario="maneuver",
            mode=Mode.WAVE_MJ,
            delay_s=1.0,
            duration_s=10.0,
            dt_s=0.002,
            seed=i,
        )
        for i in range(3)
    ]
    alone = simulate([c])[0]
    batched = simulate([*others, c])[-1]
    assert alone.vehicle == batched.vehicle and alone.operator == batched.operator
    assert alone.channel_energy_min == batched.channel_energy_min


def test_a_shorter_case_reports_only_its_own_time() -> None:
    """A case batched with longer ones is observed up to its own end: raw tracking at 0.5 s
    diverges, so minima taken past its end would differ from the case run alone."""
    c = SimCase("raw", scenario="tracking", mode=Mode.RAW, delay_s=0.5, duration_s=6.0, dt_s=0.002)
    longer = SimCase(
        "long", scenario="tracking", mode=Mode.RAW, delay_s=0.5, duration_s=12.0, dt_s=0.002
    )
    alone = simulate([c])[0]
    batched = simulate([longer, c])[1]
    fields = ("channel_energy_min", "terminal_energy_min", "port_dissipation_min",
              "vehicle_energy_min", "operator_energy_min", "prediction_rms")  # fmt: skip
    for f in fields:
        assert getattr(alone, f) == getattr(batched, f), f
    assert alone.vehicle == batched.vehicle
    assert simulate([longer])[0].channel_energy_min < alone.channel_energy_min  # it goes on


def test_smith_refused_with_the_reflecting_encoder() -> None:
    with pytest.raises(ValueError, match="matched"):
        SimCase("r", mode=Mode.WAVE_SMITH, encoder=Encoder.REFLECTING)


def test_closed_loop_operators_refused_with_the_reflecting_encoder() -> None:
    """The tracker and the course driver close their loop on ``y_o``; through the reflecting
    port that loop diverges (live, a scripted tracker drives the car backwards), so those
    scenarios require the matched encoder in the wave modes. Open-loop scenarios and the raw
    mode (which has no port) are allowed."""
    for scenario in ("tracking", "course"):
        with pytest.raises(ValueError, match=f"scenario '{scenario}'"):
            SimCase("r", scenario=scenario, mode=Mode.WAVE_FILTER, encoder=Encoder.REFLECTING)
    for scenario in ("step", "maneuver"):
        SimCase("ok", scenario=scenario, mode=Mode.WAVE, encoder=Encoder.REFLECTING)
    SimCase("raw", scenario="tracking", mode=Mode.RAW, encoder=Encoder.REFLECTING)


def test_raw_link_is_not_passive_but_wave_is() -> None:
    out = simulate(
        [
            SimCase(
                "raw", scenario="tracking", mode=Mode.RAW, delay_s=0.5, duration_s=10.0, dt_s=0.002
            ),
            SimCase(
                "wave",
                scenario="tracking",
                mode=Mode.WAVE,
                delay_s=0.5,
                duration_s=10.0,
                dt_s=0.002,
            ),
        ]
    )
    assert out[0].channel_energy_min < -1.0
    assert out[1].channel_energy_min >= -1e-9
    assert out[0].port_dissipation_min is None and out[1].port_dissipation_min >= -1e-9  # type: ignore[operator]


def _imports(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_dependencies_point_one_way() -> None:
    import sys

    stdlib = set(sys.stdlib_module_names)
    for f in (ROOT / "teleop_core").rglob("*.py"):
        extra = _imports(f) - stdlib - {"numpy", "numba", "teleop_core"}
        assert not extra, f"{f.name} imports {extra}"
    forbidden = {
        "station": {"vehicle_agent", "teleop_bench"},
        "vehicle_agent": {"station", "teleop_bench"},
        "teleop_runtime": {"station", "vehicle_agent", "teleop_bench"},
    }
    for pkg, others in forbidden.items():
        for f in (ROOT / pkg).rglob("*.py"):
            assert not _imports(f) & others, f"{f} imports {_imports(f) & others}"


def test_rest_validation_imports_no_simulator() -> None:
    """The station's configuration (the REST validation) must not pull in the bench's simulator."""
    for name in ("config.py", "api/routes.py"):
        tree = ast.parse((ROOT / "station" / name).read_text(encoding="utf-8"))
        modules = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert "teleop_core.sim" not in modules, name


def test_an_ended_case_is_no_longer_stepped() -> None:
    """The batch sorted longest first: once the short case has ended, its car stands where its
    own run left it, though the longer case goes on."""
    short = SimCase(
        "s", scenario="tracking", mode=Mode.WAVE, delay_s=0.2, duration_s=3.0, dt_s=0.002
    )
    longer = SimCase(
        "l", scenario="tracking", mode=Mode.WAVE, delay_s=0.2, duration_s=6.0, dt_s=0.002
    )
    alone = ClosedLoop([short])
    alone.run()
    both = ClosedLoop([longer, short])
    both.run()
    assert both.n == 3000 and alone.n == 1500
    assert both.speed[1] == alone.speed[0] and both.steer[1] == alone.steer[0]
    assert both.veh.setpoint[1, 0] == alone.veh.setpoint[0, 0]
