"""The closed_loop case kind: its row from real closed-loop runs, a campaign of it on a
2-process LocalCluster with its report, and bad controllers refused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from visnav_testbed.cases import case_kinds, run_case
from visnav_testbed.closed_loop_case import make_controller, port_plane_axes
from visnav_testbed.errors import CampaignError, CaseError
from visnav_testbed.spec import campaign_from_dict, load_campaign

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def short_dock(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped ``dock`` scenario starting 12 m from the target instead of 66 m."""
    from importlib import resources

    data = yaml.safe_load((resources.files("visnav_sim") / "data" / "dock.yaml").read_text())
    data["name"] = "dock_short"
    data["duration"] = 90.0
    data["initial"]["position"] = [-10.0, 4.0, 4.0]
    data["dropouts"] = []
    path = tmp_path_factory.mktemp("scenario") / "dock_short.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _campaign(scenario: Path, **changes: object):  # type: ignore[no-untyped-def]
    data = {"kind": "closed_loop", "scenarios": [str(scenario)], "modes": ["truth"],
            "seeds": [0], **changes}
    return campaign_from_dict(data)


def test_closed_loop_is_a_registered_kind() -> None:
    assert "closed_loop" in case_kinds()


def test_port_plane_axes_of_the_dock_port_are_the_target_y_and_z() -> None:
    axes = port_plane_axes(np.array([-1.0, 0.0, 0.0]))
    np.testing.assert_allclose(axes, [[0, 1, 0], [0, 0, 1]], atol=1e-15)
    tilted = port_plane_axes(np.array([0.0, 1.0, 0.0]))  # y along the axis: z first
    assert abs(tilted @ [0.0, 1.0, 0.0]).max() < 1e-15
    np.testing.assert_allclose(tilted @ tilted.T, np.eye(2), atol=1e-15)


@pytest.mark.parametrize("mode", ["truth", "ekf_imu"])
def test_the_row_of_a_real_run(short_dock: Path, mode: str) -> None:
    spec = next(_campaign(short_dock, modes=[mode]).cases())
    row = run_case(spec)
    assert row["ok"], row.get("error_traceback")
    assert row["kind"] == "closed_loop" and row["mode"] == mode and row["seed"] == 0
    assert row["contact"] is True
    assert row["docked"] == row["captured"] == (row["outcome"] == "captured")
    # the miss vector in the port plane has the lateral miss as its norm
    assert math.hypot(row["miss_y_m"], row["miss_z_m"]) == pytest.approx(
        row["lateral_miss_m"], rel=1e-9, abs=1e-12)
    assert 0.0 < row["closing_speed_m_s"] < 0.2
    assert 0.0 <= row["misalignment_deg"] < 10.0
    assert 0.0 < row["time_s"] == pytest.approx(row["run_time_s"], abs=0.02)
    assert row["worst_corridor_error_m"] >= 0.0
    assert row["retries"] >= 0 and row["abort_code"] == 0
    assert row["commands_sent"] > 0
    if mode == "truth":
        assert row["health_summary"] != "" or row["health_changes"] == 0
        assert row["position_error_at_contact_m"] is None  # ideal navigation
    else:
        assert row["health_changes"] >= 1 and row["health_final"]
        assert 0.0 <= row["position_error_at_contact_m"] < 0.5
    # a pure function of the spec: the same row again
    again = run_case(spec)
    for k in ("captured", "closing_speed_m_s", "miss_y_m", "miss_z_m", "time_s", "retries"):
        assert again[k] == row[k]


def test_a_fault_and_a_time_limit_reach_the_row(short_dock: Path) -> None:
    c = _campaign(short_dock, modes=["ekf_imu"],
                  options={"fault": "command_silence", "fault_at_time_s": 1.0,
                           "fault_duration_s": 2.0, "max_time_s": 6.0})
    row = run_case(next(c.cases()))
    assert row["ok"], row.get("error_traceback")
    assert row["faults"].startswith("command_silence@1.0s")
    assert row["contact"] is False and row["outcome"] == "timeout"
    assert row["closing_speed_m_s"] is None and row["miss_y_m"] is None
    assert row["run_time_s"] == pytest.approx(6.0, abs=0.02)


@pytest.mark.parametrize(
    ("controller", "match"),
    [
        ("no_colon", r"give 'reference' or 'package.module:factory'"),
        ("no_such_module_xyz:make", r"module 'no_such_module_xyz' does not import"),
        ("math:no_such_factory", r"'math' has no 'no_such_factory'"),
        ("math:pi", r"'pi' is not callable"),
        ("math:sqrt", r"its factory failed"),
        ("builtins:str", r"returned 'None', which is not callable"),
    ],
)
def test_a_bad_controller_is_refused_with_the_reason(
    short_dock: Path, controller: str, match: str
) -> None:
    with pytest.raises(CampaignError, match=match):
        _campaign(short_dock, options={"controller": controller})
    with pytest.raises(CaseError, match=match):
        make_controller({"controller": controller})


def test_bad_options_are_refused(short_dock: Path, tmp_path: Path) -> None:
    for options, match in (
        ({"fault": "meteor", "fault_at_time_s": 1.0}, r"option fault must be one of"),
        ({"fault": "blackout"}, r"exactly one of fault_at_distance_m, fault_at_time_s"),
        ({"fault_duration_s": 1.0}, r"need the option fault"),
        ({"latency_s": -1.0}, r"latency_s must be a finite number >= 0"),
        ({"control_every": 0}, r"control_every must be an int >= 1"),
        ({"controller_params": str(tmp_path / "none.yaml")}, r"is not a file"),
        ({"speed": 1}, r"unknown option\(s\) \['speed'\]"),
    ):
        with pytest.raises(CampaignError, match=match):
            _campaign(short_dock, options=options)


def test_a_user_factory_gets_the_controller_params(short_dock: Path, tmp_path: Path) -> None:
    params = ROOT / "examples" / "visnav_docking_controller" / "config" / "dock.yaml"
    module = tmp_path / "my_dock_ctrl.py"
    module.write_text(
        "from visnav_docking_controller.params import load_config\n"
        "from visnav_docking_controller.state_machine import DockingController\n"
        "SEEN = []\n"
        "def make(params):\n"
        "    SEEN.append(params)\n"
        "    return DockingController(load_config(params))\n"
    )
    import sys

    sys.path.insert(0, str(tmp_path))
    try:
        (tmp_path / "c.yaml").write_text(yaml.safe_dump({
            "kind": "closed_loop", "scenarios": [str(short_dock)], "modes": ["truth"],
            "seeds": [0],
            "options": {"controller": "my_dock_ctrl:make", "controller_params": "p.yaml"},
        }))
        (tmp_path / "p.yaml").write_bytes(params.read_bytes())
        c = load_campaign(tmp_path / "c.yaml")
        opts = dict(c.options)
        assert opts["controller_params"] == str((tmp_path / "p.yaml").resolve())  # resolved
        key = next(c.cases()).key
        (tmp_path / "p.yaml").write_bytes(params.read_bytes() + b"# edited\n")
        assert next(load_campaign(tmp_path / "c.yaml").cases()).key != key  # its bytes count
        controller = make_controller(opts)
        import my_dock_ctrl  # type: ignore[import-not-found]

        assert my_dock_ctrl.SEEN[-1] == str((tmp_path / "p.yaml").resolve())
        assert callable(controller)
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("my_dock_ctrl", None)


def test_a_campaign_on_a_local_cluster_and_its_report(short_dock: Path, tmp_path: Path) -> None:
    from visnav_testbed.campaign_report import write_report
    from visnav_testbed.runner import run_campaign
    from visnav_testbed.store import iter_rows

    c = _campaign(short_dock, modes=["truth", "ekf_imu"], name="dock-short")
    out = tmp_path / "camp"
    summary = run_campaign(c, out, workers=2)
    assert summary.failed == 0 and summary.ran == 2, summary
    rows = list(iter_rows(out))
    assert sorted(r["mode"] for r in rows) == ["ekf_imu", "truth"]
    assert all(r["ok"] and r["contact"] for r in rows)
    report, files = write_report(out)
    text = (out / "report" / "report.md").read_text()
    assert "success rate [95 % Wilson]" in text
    for g in report.groups:
        assert g.docking is not None and g.docking.runs == 1
        assert g.docking.miss_yz_m.shape == (1, 2)
        line = next(ln for ln in text.splitlines() if ln.startswith(f"| {g.scenario} |")
                    and f"| {g.mode} |" in ln)
        assert f"| 1 | {g.docking.captured} |" in line
        outcome = rows[[r["mode"] for r in rows].index(g.mode)]["outcome"]
        assert g.docking.outcomes == {outcome: 1}
        assert f"{g.mode}: outcomes {outcome} 1; contact time " in text
    pngs = [f for f in files if f.suffix == ".png"]
    assert len(pngs) == 2 and all(p.stat().st_size > 10_000 for p in pngs)


def test_the_shipped_dock_campaign_loads() -> None:
    c = load_campaign(ROOT / "src" / "visnav_testbed" / "campaigns" / "dock_mc.yaml")
    assert c.kind == "closed_loop" and set(c.modes) == {"ekf_imu", "truth"}
    assert len(c.seeds) == 20 and c.n_cases == 40
