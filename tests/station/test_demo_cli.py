"""``teleop-demo``'s command line: a bad wait exits 2 naming the option, before anything starts."""

from __future__ import annotations

import pytest

from station.demo import main


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "soon"])
def test_a_bad_timeout_exits_2_naming_it(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--timeout", value])
    assert done.value.code == 2
    assert "--timeout" in capsys.readouterr().err
