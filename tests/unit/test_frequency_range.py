"""One frequency range for the API, the CLI and the model (rig.model.table): 0.5–200 Hz at the
rig's 1 ms PLC cycle. The API refused 500 Hz ("outside 0.1–200 Hz") where the CLI simulated 250 Hz
at 4 samples a period, and 0.1–0.5 Hz passed the API's range check only to fail on the table."""

from __future__ import annotations

import contextlib
import io

import pytest
from pydantic import ValidationError

from rig.cli import main
from rig.errors import TableError
from rig.model.table import command_table, frequency_range_text, max_frequency_hz, min_frequency_hz
from rig.protocol.request import SweepRequest


def test_the_range_follows_the_plc_cycle():
    assert (min_frequency_hz(), max_frequency_hz()) == (0.5, 200.0)
    assert max_frequency_hz(2e-3) == 100.0
    command_table(200.0, 50.0)
    command_table(0.5, 50.0)


@pytest.mark.parametrize("f", [0.3, 200.5, 250.0, 500.0])
def test_the_api_the_model_and_the_cli_refuse_the_same_frequencies_with_the_same_words(f):
    words = f"outside the rig's {frequency_range_text()}"
    with pytest.raises(TableError, match="outside the rig's"):
        command_table(f, 50.0)
    with pytest.raises(ValidationError) as err:
        SweepRequest(frequencies_hz=[f], commands_pct=[50.0])
    assert words in str(err.value)
    out = io.StringIO()
    with contextlib.redirect_stderr(out):
        code = main(["simulate", "--frequency", str(f), "--command", "50", "--valves", "dual"])
    assert code == 2 and words in out.getvalue(), out.getvalue()
