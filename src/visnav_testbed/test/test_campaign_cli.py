"""visnav-campaign: its subcommands' refusals (one line, exit 2) and the kinds it lists."""

from __future__ import annotations

from pathlib import Path

import pytest

from visnav_testbed import campaign_cli


def test_kinds_lists_closed_and_open_loop(capsys) -> None:
    assert campaign_cli.main(["kinds"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[:2] == ["closed_loop", "open_loop"]


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["run", "/nonexistent.yaml", "--out", "OUT"], "cannot read campaign file"),
        (["report", "/nonexistent-dir"], "is not a campaign directory"),
        (["run", "CAMPAIGN", "--out", "OUT", "--workers", "0"], "--workers 0 must be >= 1"),
        (["run", "CAMPAIGN", "--out", "OUT", "--seeds", "0"], "--seeds 0 must be >= 1"),
        (["run", "CLOSED", "--out", "OUT"], "dock scenario 'approach'"),
    ],
)
def test_bad_input_exits_2_with_the_reason(argv, match, tmp_path: Path, capsys) -> None:
    c = tmp_path / "c.yaml"
    c.write_text("scenarios: [approach]\nmodes: [ekf]\nseeds: [0]\nduration: 1.0\n")
    closed = tmp_path / "closed.yaml"
    closed.write_text("kind: closed_loop\nscenarios: [approach]\nmodes: [ekf]\nseeds: [0]\n")
    subst = {"CAMPAIGN": str(c), "CLOSED": str(closed), "OUT": str(tmp_path / "out")}
    assert campaign_cli.main([subst.get(a, a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("visnav-campaign: error: ") and len(err.strip().splitlines()) == 1
    import re

    assert re.search(match, err)
    assert not (tmp_path / "out").exists()  # nothing was started
