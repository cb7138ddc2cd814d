"""Run a campaign on Dask: submit the missing cases, store each row once as it finishes.

By default the runner starts a ``distributed.LocalCluster`` on this machine: one worker
process per core (``n_workers`` = cores, one thread each, so the compiled kernels of one
case never share a core with another's), on 127.0.0.1 only, without dashboards. Given a
scheduler address (``tcp://host:8786``) it uses that cluster instead; its workers need
the VisNav packages installed (the cases are pickled by reference to
:func:`visnav_testbed.cases.run_case`).

* Each worker loads the estimator's compiled kernels once when it starts (a worker
  plugin, :class:`WarmUp`), and keeps them for every case it runs.
* The cases of one seed go to a worker together (at most ``max_group`` a task), so its
  world is simulated once for all of them (:func:`visnav_testbed.cases.run_cases`).
* At most ``max_in_flight`` tasks are submitted at a time (default: 2 per worker + 2);
  finished ones are gathered ``as_completed``, their rows handed to the
  :class:`~visnav_testbed.store.ResultStore` (one small Parquet file per batch) and
  released, so memory stays flat whatever the campaign's size.
* Resumable: the cases whose keys the directory holds are not submitted again.
* A case that raises comes back as its error row; a case whose workers die (Dask reruns
  it elsewhere, up to ``distributed.scheduler.allowed-failures`` times) is stored once
  when it finally finishes, or as a ``KilledWorker`` error row.
* Ctrl-C: the rows gathered so far are written, the cluster is closed, and
  :class:`RunSummary` says ``interrupted``; running the campaign again finishes only the
  missing cases.
* One runner per directory at a time (an advisory lock, ``DIR/.lock``).
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, NamedTuple

from distributed.diagnostics.plugin import WorkerPlugin

from visnav_testbed.cases import identity, run_cases, share_key
from visnav_testbed.errors import CampaignError
from visnav_testbed.spec import Campaign, CaseSpec
from visnav_testbed.store import ResultStore

__all__ = ["Progress", "RunSummary", "WarmUp", "local_cluster", "run_campaign"]


class RunSummary(NamedTuple):
    """What one run of a campaign did.

    Attributes:
        total: cases in the campaign; stored_before: of them already stored.
        ran: rows stored by this run; failed: of them error rows.
        duplicates: finished cases dropped because their key was stored already.
        workers: workers of the cluster; wall_s: from the first submission to the last
            row, s; busy_s: the cases' own time on the workers (sum of ``wall_s``), s.
        interrupted: the run stopped on Ctrl-C before every case was stored.
    """

    total: int
    stored_before: int
    ran: int
    failed: int
    duplicates: int
    workers: int
    wall_s: float
    busy_s: float
    interrupted: bool

    @property
    def overhead(self) -> float:
        """Fraction of the workers' time not spent inside cases (scheduling,
        serialization, result writing, idle), ``1 − busy / (wall · workers)``."""
        if self.wall_s <= 0.0 or self.workers < 1:
            return 0.0
        return 1.0 - self.busy_s / (self.wall_s * self.workers)


class WarmUp(WorkerPlugin):
    """Worker plugin: load the estimator's compiled kernels when a worker starts (and
    when a killed worker's replacement starts), not inside the first case."""

    name = "visnav-warm-up"

    def setup(self, worker: Any) -> None:
        from visnav_testbed.cases import warm_up

        warm_up()


def local_cluster(workers: int | None = None) -> Any:
    """A ``LocalCluster`` of ``workers`` processes (default: the cores), one thread each,
    on 127.0.0.1, no dashboard.

    Raises:
        CampaignError: ``workers`` < 1.
    """
    from distributed import LocalCluster

    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise CampaignError(f"--workers {n!r} must be >= 1")
    return LocalCluster(  # type: ignore[no-untyped-call]
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )


class Progress:
    """A plain-text progress bar on ``stream`` (redrawn in place on a terminal, a line
    every few seconds otherwise)."""

    def __init__(self, stream: IO[str] | None, name: str, total: int, done: int) -> None:
        self.stream = stream
        self.name = name
        self.total = total
        self.done = done
        self.start_done = done
        self.failed = 0
        self.start = time.monotonic()
        self._last = 0.0
        self.tty = bool(stream is not None and stream.isatty())

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        now = time.monotonic()
        if now - self._last >= (0.2 if self.tty else 5.0) or self.done == self.total:
            self._last = now
            self.draw()

    def draw(self) -> None:
        if self.stream is None:
            return
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(30 * frac)
        rate = (self.done - self.start_done) / max(time.monotonic() - self.start, 1e-9)
        left = self.total - self.done
        eta = f"{left / rate:.0f} s" if rate > 0 else "?"
        text = (
            f"{self.name}: [{bar:<30}] {self.done}/{self.total} cases, {self.failed} failed, "
            f"{rate:.2f} cases/s, ETA {eta}"
        )
        if self.tty:
            self.stream.write("\r" + text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.stream is not None and self.tty:
            self.stream.write("\n")
            self.stream.flush()


@contextlib.contextmanager
def _directory_lock(directory: Path) -> Iterator[None]:
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / ".lock", "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            raise CampaignError(
                f"campaign directory {str(directory)!r} is in use by another runner"
            ) from err
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _write_cases(directory: Path, campaign: Campaign, specs: list[CaseSpec]) -> None:
    """``DIR/cases.parquet``: the campaign's case list (the report's set of cases)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table(
        {
            "case_key": [s.key for s in specs],
            "scenario": [s.scenario for s in specs],
            "setting": [s.label for s in specs],
            "mode": [s.mode for s in specs],
            "seed": pa.array([s.seed for s in specs], type=pa.int64()),
        }
    ).replace_schema_metadata({"name": campaign.name, "kind": campaign.kind})
    tmp = directory / ".tmp-cases.parquet"
    pq.write_table(table, tmp)
    os.replace(tmp, directory / "cases.parquet")


def groups(specs: list[CaseSpec], max_group: int) -> Iterator[list[CaseSpec]]:
    """The cases in tasks: those of one :func:`~visnav_testbed.cases.share_key` (one
    seed's world) together, at most ``max_group`` a task, in the order of their first
    case."""
    by_key: dict[Any, list[CaseSpec]] = {}
    for spec in specs:
        by_key.setdefault(share_key(spec), []).append(spec)
    for group in by_key.values():
        for i in range(0, len(group), max_group):
            yield group[i : i + max_group]


def task_key(group: list[CaseSpec]) -> str:
    """Dask key of a task: ``cases-`` and a digest of its case keys."""
    import hashlib

    digest = hashlib.sha256(",".join(s.key for s in group).encode()).hexdigest()[:24]
    return f"cases-{digest}"


def _error_row(spec: CaseSpec, err: BaseException) -> dict[str, Any]:
    row = identity(spec)
    row.update(
        ok=False,
        error_type=f"{type(err).__module__}.{type(err).__qualname__}",
        error_message=str(err),
        error_traceback=None,
        finished_ns=time.time_ns(),
    )
    return row


def run_campaign(
    campaign: Campaign,
    directory: str | Path,
    *,
    client: Any = None,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: IO[str] | None = sys.stderr,
    max_in_flight: int | None = None,
    max_group: int = 12,
    batch_rows: int = 64,
    batch_seconds: float = 10.0,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> RunSummary:
    """Run the campaign's missing cases into ``directory`` (module docstring).

    Args:
        campaign: the parsed campaign.
        directory: campaign directory (created; ``campaign.yaml`` and ``results/``).
        client: a ``distributed.Client`` to use (neither started nor closed here).
        scheduler: address of an existing scheduler (``tcp://host:8786``).
        workers: local cluster size (default: the cores); with ``scheduler``, wait for
            this many workers before starting.
        progress: stream of the progress bar (None: silent).
        max_in_flight: tasks submitted at a time (default: 2 per worker + 2).
        max_group: most cases of one seed in one task (they share its simulated world).
        batch_rows, batch_seconds: part-file batching (:class:`ResultStore`).
        on_row: called with each stored row (after it is queued for writing).

    Raises:
        CampaignError: the directory is in use, or a bad option.
    """
    from distributed import Client, as_completed

    if client is not None and scheduler is not None:
        raise CampaignError("give a client or a scheduler address, not both")
    if max_group < 1:
        raise CampaignError(f"max_group {max_group!r} must be >= 1")
    out = Path(directory)
    with _directory_lock(out):
        (out / "campaign.yaml").write_text(campaign.source, encoding="utf-8")
        store = ResultStore(out, campaign.kind, batch_rows=batch_rows, batch_seconds=batch_seconds)
        total = campaign.n_cases
        specs_all = list(campaign.cases())
        _write_cases(out, campaign, specs_all)
        todo = [spec for spec in specs_all if spec.key not in store]
        del specs_all
        stored_before = total - len(todo)
        bar = Progress(progress, campaign.name, total, stored_before)
        if not todo:
            return RunSummary(total, stored_before, 0, 0, 0, 0, 0.0, 0.0, False)
        cluster = None
        own_client = client is None
        ran = failed = 0
        busy = 0.0
        interrupted = False
        start = time.perf_counter()
        n_workers = 0
        try:
            if client is None:
                if scheduler is not None:
                    client = Client(scheduler)  # type: ignore[no-untyped-call]
                    if workers is not None:
                        client.wait_for_workers(workers)
                else:
                    cluster = local_cluster(workers)
                    client = Client(cluster)  # type: ignore[no-untyped-call]
            client.register_plugin(WarmUp())
            n_workers = len(client.scheduler_info()["workers"])
            if n_workers < 1:
                client.wait_for_workers(1)
                n_workers = len(client.scheduler_info()["workers"])
            window = max_in_flight if max_in_flight is not None else 2 * n_workers + 2
            if window < 1:
                raise CampaignError(f"max_in_flight {window!r} must be >= 1")
            pending = iter(groups(todo, max_group))
            specs: dict[Any, list[CaseSpec]] = {}
            ac = as_completed()  # type: ignore[no-untyped-call]

            def submit_next() -> None:
                group = next(pending, None)
                if group is not None:
                    fut = client.submit(run_cases, group, key=task_key(group), pure=False)
                    specs[fut.key] = group
                    ac.add(fut)  # type: ignore[no-untyped-call]

            start = time.perf_counter()
            for _ in range(window):
                submit_next()
            for fut in ac:
                group = specs.pop(fut.key)
                try:
                    rows = fut.result()
                except Exception as err:  # KilledWorker & co: recorded as the cases' rows
                    rows = [_error_row(spec, err) for spec in group]
                fut.release()
                submit_next()
                for row in rows:
                    if store.add(row):
                        ran += 1
                        failed += 0 if row.get("ok") else 1
                        busy += float(row.get("wall_s") or 0.0)
                        bar.update(bool(row.get("ok")))
                        if on_row is not None:
                            on_row(row)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            wall = time.perf_counter() - start
            store.flush()
            bar.close()
            if own_client and client is not None:
                with contextlib.suppress(Exception, KeyboardInterrupt):
                    client.close(timeout=10)
            if cluster is not None:
                with contextlib.suppress(Exception, KeyboardInterrupt):
                    cluster.close(timeout=10)
        return RunSummary(
            total,
            stored_before,
            ran,
            failed,
            store.duplicates,
            n_workers,
            wall,
            busy,
            interrupted or stored_before + ran < total,
        )
