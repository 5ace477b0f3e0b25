"""The live adapters reconfigured at random while the car drives: the station's operator
controller and the car's controller tick against each other in process (``teleop-bench
tick``'s pair: real encoders, decoders and link emulators, the scripted maneuver operator, the
sim backend), and between runs of ticks the station's configuration is patched as REST would
patch it (mode, encoder, ``b``, delays, jitter, loss, passivity layer, predictors), the car
getting its link configuration as the runtime sends it.

Whatever the sequence, no tick raises, neither end's law ever computes a non-finite value (its
fault latch would count it), every command and feedback on the wire is finite, and the car's
setpoints stay within its limits."""

from __future__ import annotations

from typing import Any

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from station.config import ConfigError
from station.operator import link_config
from teleop_bench.tick import Pair
from teleop_core.modes import Encoder, Mode, Predictor
from teleop_core.wire import decode_command, decode_feedback

PERIOD_S = 0.005

PATCH = st.fixed_dictionaries(
    {},
    optional={
        "mode": st.sampled_from([m.value for m in Mode]),
        "encoder": st.sampled_from([e.value for e in Encoder]),
        "b": st.fixed_dictionaries(
            {}, optional={"speed": st.floats(0.5, 40.0), "steering": st.floats(0.5, 40.0)}
        ),
        "delay_s": st.sampled_from([0.0, 0.05, 0.3, 1.0]),
        "delay_back_s": st.sampled_from([None, 0.0, 0.2]),
        "jitter_s": st.sampled_from([0.0, 0.01]),
        "loss": st.sampled_from([0.0, 0.1]),
        "energy_guard": st.booleans(),
        "predictor": st.sampled_from([p.value for p in Predictor]),
        "steering_predictor": st.sampled_from([p.value for p in Predictor]),
    },
)


@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
    # each example ticks hundreds of times: a failure is reported as drawn, not shrunk (a
    # shrink would run examples for minutes, past the suite's per-test timeout)
    phases=[Phase.explicit, Phase.generate],
)
@given(st.lists(st.tuples(st.integers(20, 300), PATCH), min_size=2, max_size=5))
def test_random_reconfiguration_while_driving_stays_finite_and_within_limits(
    steps: list[tuple[int, dict[str, Any]]],
) -> None:
    pair = Pair(PERIOD_S, sum(n for n, _ in steps) + 400)
    take = pair.op.submit_feedback
    feedback = []

    def checked(data: bytes) -> None:
        feedback.append(decode_feedback(data, "car0").seq)  # refuses a non-finite field
        take(data)

    pair.op.submit_feedback = checked  # type: ignore[method-assign]
    for _ in range(200):  # the car armed and driving the maneuver
        pair.step()
    limits = pair.car.cfg.limits
    version, ran = 1, 0
    for ticks, patch in steps:
        try:
            cfg = pair.op.config.patch(patch)
        except ConfigError:
            continue
        ran += ticks
        version += 1
        pair.car.submit_config(link_config(cfg, "car0", version, pair.op.model.v_max).to_json())
        for _ in range(ticks):
            pair.step()
            for data in pair.commands:  # this tick's command, delivered on the next
                decode_command(data, "car0")  # refuses a non-finite field
            speed, steer = pair.car.applied
            assert abs(speed) <= limits.max_speed_mps + 1e-9, (speed, patch)
            assert limits.steer_min_rad - 1e-9 <= steer <= limits.steer_max_rad + 1e-9
    assert len(feedback) >= ran  # every tick's feedback was checked
    assert pair.op.law_faults == 0, pair.op.law_fault
    assert pair.car.law_faults == 0, pair.car.law_fault
    assert pair.car.safety.armed  # the reconfigurations never disarmed or latched the car
