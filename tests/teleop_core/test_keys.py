import pytest

from teleop_core.keys import ALL_VEHICLES_ALIVE, validate_vehicle_id, vehicle_keys


def test_keys_live_under_the_vehicle_root() -> None:
    k = vehicle_keys("car0")
    assert k.root == "teleop/car0"
    for key in (k.command, k.feedback, k.config, k.time, k.status, k.alive):
        assert key.startswith("teleop/car0/")
    assert len({k.command, k.feedback, k.config, k.time, k.status, k.alive}) == 6
    assert ALL_VEHICLES_ALIVE == "teleop/*/alive"


@pytest.mark.parametrize("bad", ["", "a/b", "car*", "car$", "x" * 33, "ünï", "a b", "car?", "**"])
def test_bad_vehicle_ids_are_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="vehicle id"):
        vehicle_keys(bad)


@pytest.mark.parametrize("good", ["car0", "F1-tenth_07", "x" * 32])
def test_good_vehicle_ids(good: str) -> None:
    assert validate_vehicle_id(good) == good
