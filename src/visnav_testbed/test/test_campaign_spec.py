"""Campaign files: parsing, the case product, case keys, and every refusal."""

from __future__ import annotations

from pathlib import Path

import pytest
from visnav_testbed.errors import CampaignError, CaseKindUnavailable
from visnav_testbed.spec import (
    campaign_from_dict,
    case_key,
    load_campaign,
    shipped_params_file,
)

BASE = {"scenarios": ["flyaround"], "modes": ["ekf"], "seeds": [0]}


def _c(**changes: object):
    return campaign_from_dict({**BASE, **changes})


def test_the_product_of_scenarios_settings_seeds_and_modes() -> None:
    c = _c(
        scenarios=["approach", "flyaround"],
        modes=["glsdc", "ekf", "ekf_imu"],
        seeds={"first": 3, "count": 2},
        grid={"q_velocity": [1e-3, 3e-3], "q_rate": [1e-5]},
        settings=[{}, {"q_rate": 1e-5, "q_velocity": 1e-3}],  # the second repeats the grid's
        duration=4.0,
    )
    assert c.seeds == (3, 4)
    assert c.settings == (
        (("q_rate", 1e-5), ("q_velocity", 1e-3)),
        (("q_rate", 1e-5), ("q_velocity", 3e-3)),
        (),
    )
    cases = list(c.cases())
    assert len(cases) == c.n_cases == 2 * 3 * 2 * 3
    assert len({s.key for s in cases}) == len(cases)
    assert cases[0].label == "q_rate=1e-05 q_velocity=0.001"
    assert cases[0].duration == 4.0 and cases[0].kind == "open_loop"
    # each scenario runs with its own shipped parameter file; one without takes approach.yaml
    assert Path(c.params_files["flyaround"]).name == "flyaround.yaml"
    assert shipped_params_file("my_site_scenario.yaml").name == "approach.yaml"
    assert cases[0].base_params["q_velocity"] > 0


def test_case_keys_follow_what_decides_the_result(tmp_path: Path) -> None:
    one = next(_c().cases())
    assert one.key == case_key(one) and len(one.key) == 24
    assert next(_c().cases()).key == one.key  # deterministic across parses
    assert next(_c(seeds=[1]).cases()).key != one.key
    assert next(_c(duration=3.0).cases()).key != one.key
    assert next(_c(settings=[{"q_rate": 1e-5}]).cases()).key != one.key
    assert next(_c(statistics={"t_min": 2.0}).cases()).key != one.key
    unchecked = campaign_from_dict({**BASE, "options": {"controller": "a:b"}}, check=False)
    assert next(unchecked.cases()).options == (("controller", "a:b"),)
    assert next(unchecked.cases()).key != one.key  # a kind's options decide its rows too
    # the parameter file's bytes are part of the key
    src = Path(one.params_file).read_text()
    own = tmp_path / "p.yaml"
    own.write_text(src)
    same = next(campaign_from_dict({**BASE, "params_file": str(own)}).cases())
    assert same.key == one.key
    own.write_text(src + "\n# edited\n")
    assert next(campaign_from_dict({**BASE, "params_file": str(own)}).cases()).key != one.key


def test_load_campaign_resolves_paths_and_with_seeds(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("name: t\nscenarios: [hold]\nmodes: [ekf_imu]\nseeds: {count: 3}\n")
    c = load_campaign(f)
    assert c.name == "t" and c.seeds == (0, 1, 2) and "name: t" in c.source
    assert Path(c.params_files["hold"]).name == "hold.yaml"
    assert c.with_seeds(range(5, 7)).seeds == (5, 6)
    with pytest.raises(CampaignError, match="twice"):
        c.with_seeds([1, 1])


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"bogus": 1}, "unknown campaign key"),
        ({"modes": ["kalman"]}, "mode 'kalman' is not one of"),
        ({"modes": []}, "non-empty list"),
        ({"scenarios": ["nowhere"]}, "scenario 'nowhere'"),
        ({"seeds": [-1]}, "non-negative"),
        ({"seeds": {"count": 0}}, "count >= 1"),
        ({"seeds": [1, 1]}, "twice"),
        ({"grid": {"q_velocity": []}}, "non-empty list"),
        ({"grid": {"q_velocity": ["a"]}}, "must be a number"),
        ({"settings": [{"no_such_parameter": 1.0}]}, "does not apply"),
        ({"settings": [{"q_velocity": -1.0}]}, "does not apply"),
        ({"duration": 0}, "duration must be > 0"),
        ({"duration": 1000.0}, "<= the scenario's"),
        ({"kind": "bogus"}, "unknown case kind 'bogus'"),
        ({"statistics": {"t_max": 1}}, "statistics takes"),
        ({"params_file": "/nonexistent.yaml"}, "params_file"),
        ({"options": {"controller": "pkg.mod:make"}}, r"unknown option\(s\) \['controller'\]"),
        ({"options": {"a": [1, 2]}}, "mapping of name: scalar"),
    ],
)
def test_bad_campaigns_are_refused_with_the_reason(changes: dict, match: str) -> None:
    with pytest.raises(CampaignError, match=match):
        _c(**changes)


def test_closed_loop_takes_dock_scenarios_and_its_own_modes() -> None:
    with pytest.raises(CampaignError, match=r"dock scenario 'flyaround'"):
        _c(kind="closed_loop")
    modes = r"\('ekf', 'ekf_imu', 'truth'\)"
    with pytest.raises(CampaignError, match=rf"mode 'glsdc' is not one of {modes}"):
        _c(kind="closed_loop", scenarios=["dock"], modes=["glsdc"])
    c = _c(kind="closed_loop", scenarios=["dock"], modes=["truth", "ekf_imu"])
    assert [s.mode for s in c.cases()] == ["truth", "ekf_imu"]


def test_a_planned_kind_is_refused_as_unavailable(monkeypatch: pytest.MonkeyPatch) -> None:
    from visnav_testbed import cases

    monkeypatch.setattr(cases, "_PLANNED", {"rendezvous": "not in this installation"})
    with pytest.raises(CaseKindUnavailable, match=r"'rendezvous': not in this installation"):
        _c(kind="rendezvous")


def test_unreadable_or_bad_yaml_files(tmp_path: Path) -> None:
    with pytest.raises(CampaignError, match="cannot read campaign file"):
        load_campaign(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenarios: [\n")
    with pytest.raises(CampaignError, match="not valid YAML"):
        load_campaign(bad)
    bad.write_text("- 1\n")
    with pytest.raises(CampaignError, match="must be a YAML mapping"):
        load_campaign(bad)
    bad.write_text("modes: [ekf]\nseeds: [0]\n")
    with pytest.raises(CampaignError, match="needs 'scenarios'"):
        load_campaign(bad)
