"""Campaigns on a 2-process local Dask cluster: completion, failing cases, a killed
worker, Ctrl-C and restart; and the report of what they stored."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from visnav_testbed.campaign_report import accuracy_view, summarize_campaign, write_report
from visnav_testbed.errors import CampaignError
from visnav_testbed.runner import groups, local_cluster, run_campaign, task_key
from visnav_testbed.spec import campaign_from_dict
from visnav_testbed.store import iter_rows, stored_keys

# 3 s of the approach per case: about half a second of work each.
SMALL = {
    "name": "small",
    "scenarios": ["approach"],
    "modes": ["glsdc", "ekf", "ekf_imu"],
    "duration": 3.0,
    "statistics": {"t_min": 1.0},
}


def _campaign(seeds: int, **changes: object):
    return campaign_from_dict({**SMALL, "seeds": {"count": seeds}, **changes})


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    cluster = local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def _rows_on_disk(directory: Path) -> list[str]:
    keys: list[str] = []
    for part in sorted((directory / "results").glob("part-*.parquet")):
        keys += pq.read_table(part, columns=["case_key"]).column(0).to_pylist()
    return keys


def test_a_small_campaign_completes_resumes_and_reports(client, tmp_path: Path) -> None:
    c = _campaign(2)
    out = tmp_path / "c"
    s = run_campaign(c, out, client=client, progress=None, batch_rows=2)
    assert (s.total, s.stored_before, s.ran, s.failed, s.interrupted) == (6, 0, 6, 0, False)
    assert s.workers == 2 and s.busy_s > 0
    keys = {spec.key for spec in c.cases()}
    assert sorted(_rows_on_disk(out)) == sorted(keys)
    rows = list(iter_rows(out, ["ok", "wall_s", "worker", "seed", "mode", "group_size"]))
    assert all(r["ok"] and r["wall_s"] > 0 for r in rows)
    assert len({r["worker"] for r in rows}) == 2  # both worker processes ran cases
    # the three modes of a seed shared its world, on one worker
    assert {r["group_size"] for r in rows} == {3}
    assert all(len({r["worker"] for r in rows if r["seed"] == k}) == 1 for k in (0, 1))
    again = run_campaign(c, out, client=client, progress=None)
    assert (again.stored_before, again.ran) == (6, 0)
    # more seeds into the same directory: only the new cases run
    more = run_campaign(_campaign(3), out, client=client, progress=None)
    assert (more.stored_before, more.ran) == (6, 3)
    summary, files = write_report(out)
    assert (summary.expected, summary.stored, summary.ignored) == (9, 9, 0)
    view = accuracy_view(summary, "approach")
    assert view.runs == 3 and set(view.nees) == {"ekf", "ekf_imu"}
    for r in view.nees.values():
        # the epochs after t_min = 1 s of 3 s at 100 Hz: 1.01 .. 3.00 s (integer-ns stamps
        # put the epoch at 1.00 s exactly on t_min, which ``t > t_min`` leaves out)
        assert r.runs == 3 and r.epochs == 200 and r.interval[0] < r.value < r.interval[1]
    assert "dock" in view.band_ci["ekf"]
    text = files[0].read_text()
    assert "### approach" in text and "95 % interval" in text and "Worst seeds" in text
    assert {f.suffix for f in files} == {".md", ".png"}


def test_a_failing_case_is_recorded_and_the_campaign_goes_on(client, tmp_path: Path) -> None:
    c = campaign_from_dict({**SMALL, "seeds": [0, 1], "modes": ["ekf", "kalman"]}, check=False)
    s = run_campaign(c, tmp_path / "f", client=client, progress=None)
    assert (s.ran, s.failed) == (4, 2)
    bad = [r for r in iter_rows(tmp_path / "f") if not r["ok"]]
    assert {r["mode"] for r in bad} == {"kalman"}
    for r in bad:
        assert r["error_type"] == "visnav_estimator.errors.ConfigError"
        assert "kalman" in r["error_message"] and "Traceback" not in r["error_message"]
        assert "raise ConfigError" in r["error_traceback"]
    summary = summarize_campaign(tmp_path / "f")
    failed = {g.mode: g.failed for g in summary.groups}
    assert failed == {"ekf": 0, "kalman": 2}
    # a seed's world that cannot be built fails each case that shares it
    c = campaign_from_dict({**SMALL, "seeds": [0], "duration": 100.0}, check=False)
    s = run_campaign(c, tmp_path / "g", client=client, progress=None)
    assert (s.ran, s.failed) == (3, 3)
    for r in iter_rows(tmp_path / "g"):
        assert r["error_type"] == "visnav_testbed.errors.CaseError"
        assert "<= the scenario's" in r["error_message"] and r["group_size"] == 3


def test_a_worker_killed_mid_campaign_its_cases_rerun_each_stored_once(
    client, tmp_path: Path
) -> None:
    by_address = client.run(os.getpid)
    killed: list[int] = []
    lost: list[str] = []

    def kill_one(row: dict) -> None:
        if not killed:
            address, victim = min(by_address.items(), key=lambda kv: kv[1])
            lost.extend(str(k) for k in client.processing()[address])  # its tasks in flight
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    c = _campaign(4)
    out = tmp_path / "k"
    s = run_campaign(c, out, client=client, progress=None, batch_rows=1, on_row=kill_one)
    assert killed
    assert (s.ran, s.failed, s.interrupted) == (12, 0, False)
    on_disk = _rows_on_disk(out)
    assert len(on_disk) == len(set(on_disk)) == 12
    assert set(on_disk) == {spec.key for spec in c.cases()}
    # the cases the killed worker held ran again elsewhere, each stored once
    assert lost
    tasks = {task_key(g): g for g in groups(list(c.cases()), 12)}
    rows = {r["case_key"]: r for r in iter_rows(out, ["worker"])}
    for key in lost:
        for spec in tasks[key]:
            assert rows[spec.key]["worker"].rsplit(":", 1)[1] != str(killed[0])
    client.wait_for_workers(2)


def test_ctrl_c_keeps_the_stored_rows_and_a_restart_runs_only_the_missing(
    client, tmp_path: Path
) -> None:
    f = tmp_path / "c.yaml"
    f.write_text(
        "name: interrupted\nscenarios: [approach]\nmodes: [glsdc, ekf, ekf_imu]\n"
        "duration: 3.0\nseeds: {count: 8}\nstatistics: {t_min: 1.0}\n"
    )
    out = tmp_path / "i"
    exe = Path(sys.executable).parent / "visnav-campaign"
    cmd = [str(exe), "run", str(f), "--out", str(out), "--workers", "1", "--batch-rows", "1"]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    deadline = time.monotonic() + 120
    while len(stored_keys(out)) < 3:  # wait for the third stored row
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no rows stored in time"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    stored = stored_keys(out)
    assert 3 <= len(stored) < 24
    assert not list((out / "results").glob(".tmp-*"))
    from visnav_testbed.spec import load_campaign

    s = run_campaign(load_campaign(f), out, client=client, progress=None)
    assert (s.stored_before, s.ran, s.duplicates) == (len(stored), 24 - len(stored), 0)
    on_disk = _rows_on_disk(out)
    assert len(on_disk) == len(set(on_disk)) == 24


def test_an_existing_cluster_by_its_scheduler_address(client, tmp_path: Path) -> None:
    address = client.scheduler.address
    assert address.startswith("tcp://127.0.0.1:")
    s = run_campaign(_campaign(1), tmp_path / "s", scheduler=address, workers=2, progress=None)
    assert (s.ran, s.failed, s.workers) == (3, 0, 2)
    assert len(client.scheduler_info()["workers"]) == 2  # the cluster outlives the run


def test_one_runner_per_directory_and_bad_options(client, tmp_path: Path) -> None:
    import fcntl

    out = tmp_path / "l"
    out.mkdir()
    with open(out / ".lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(CampaignError, match="in use by another runner"):
            run_campaign(_campaign(1), out, client=client, progress=None)
    with pytest.raises(CampaignError, match="not both"):
        run_campaign(_campaign(1), out, client=client, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(CampaignError, match="must be >= 1"):
        local_cluster(0)
    with pytest.raises(CampaignError, match="not a campaign directory"):
        summarize_campaign(tmp_path / "none")
