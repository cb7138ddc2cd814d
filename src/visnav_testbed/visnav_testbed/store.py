"""The results of a campaign on disk: a Parquet dataset, one row per case, written once.

Layout of a campaign directory::

    DIR/campaign.yaml            the campaign file last run into DIR
    DIR/results/part-*.parquet   the rows, a batch of finished cases per file

A part file is written whole under a temporary name and renamed into place, so an
interrupted campaign leaves only complete files. :class:`ResultStore` knows every stored
case key (read back from the ``case_key`` column when it opens), refuses to store a key
twice, and holds at most one batch of rows in memory. Readers (:func:`iter_rows`) also
keep only the first row of a key, so a directory two runners wrote into at once still
reads as one row per case.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from visnav_testbed.accuracy import BAND_NAMES
from visnav_testbed.errors import CampaignError

__all__ = ["COMMON_FIELDS", "ResultStore", "iter_rows", "schema_for", "stored_keys"]

#: Columns every row has: the spec's identity, the outcome, where and how long.
COMMON_FIELDS: list[pa.Field] = [
    pa.field("case_key", pa.string(), nullable=False),
    pa.field("kind", pa.string()),
    pa.field("scenario", pa.string()),
    pa.field("mode", pa.string()),
    pa.field("setting", pa.string()),
    pa.field("seed", pa.int64()),
    pa.field("duration_s", pa.float64()),
    pa.field("ok", pa.bool_()),
    pa.field("error_type", pa.string()),
    pa.field("error_message", pa.string()),
    pa.field("error_traceback", pa.string()),
    pa.field("wall_s", pa.float64()),
    pa.field("cpu_s", pa.float64()),
    pa.field("sim_s", pa.float64()),
    pa.field("group_size", pa.int64()),
    pa.field("estimator_s", pa.float64()),
    pa.field("worker", pa.string()),
    pa.field("task_started_ns", pa.int64()),
    pa.field("finished_ns", pa.int64()),
]


def _open_loop_fields() -> list[pa.Field]:
    out = [
        pa.field("epochs", pa.int64()),
        pa.field("estimates", pa.int64()),
        pa.field("settled", pa.int64()),
        pa.field("pos_rms", pa.float64()),
        pa.field("att_rms_deg", pa.float64()),
    ]
    for b in BAND_NAMES:
        out.append(pa.field(f"b{b}_n", pa.int64()))
        for col in ("pos_rms", "att_rms_deg", "pos_sigma", "att_sigma_deg"):
            out.append(pa.field(f"b{b}_{col}", pa.float64()))
    out += [
        pa.field("within3_n", pa.int64()),
        pa.field("within3_total", pa.int64()),
        pa.field("dropout_within3_n", pa.int64()),
        pa.field("dropout_within3_total", pa.int64()),
        pa.field("nees_mean", pa.float64()),
        pa.field("nees_epoch", pa.list_(pa.int32())),
        pa.field("nees", pa.list_(pa.float32())),
        pa.field("bias_err_at", pa.list_(pa.float64())),
        pa.field("glsdc_solves", pa.int64()),
        pa.field("glsdc_le10", pa.int64()),
    ]
    return out


def _closed_loop_fields() -> list[pa.Field]:
    return [
        pa.field("captured", pa.bool_()),
        pa.field("contact", pa.bool_()),
        pa.field("closing_speed_m_s", pa.float64()),
        pa.field("lateral_miss_m", pa.float64()),
        pa.field("miss_y_m", pa.float64()),
        pa.field("miss_z_m", pa.float64()),
        pa.field("misalignment_deg", pa.float64()),
        pa.field("time_s", pa.float64()),
        pa.field("outcome", pa.string()),
        pa.field("docked", pa.bool_()),
        pa.field("run_time_s", pa.float64()),
        pa.field("worst_corridor_error_m", pa.float64()),
        pa.field("retries", pa.int64()),
        pa.field("abort_code", pa.int64()),
        pa.field("final_state", pa.string()),
        pa.field("position_error_at_contact_m", pa.float64()),
        pa.field("commands_sent", pa.int64()),
        pa.field("command_timeouts", pa.int64()),
        pa.field("faults", pa.string()),
        pa.field("real_time_factor", pa.float64()),
        pa.field("health_worst_level", pa.int64()),
        pa.field("health_changes", pa.int64()),
        pa.field("health_final", pa.string()),
        pa.field("health_summary", pa.string()),
    ]


def schema_for(kind: str) -> pa.Schema:
    """The row schema of case kind ``kind``.

    Raises:
        CampaignError: unknown kind.
    """
    if kind == "open_loop":
        return pa.schema(COMMON_FIELDS + _open_loop_fields())
    if kind == "closed_loop":
        return pa.schema(COMMON_FIELDS + _closed_loop_fields())
    raise CampaignError(f"no result schema for case kind {kind!r}")


def _parts(results: Path) -> list[Path]:
    return sorted(results.glob("part-*.parquet")) if results.is_dir() else []


def stored_keys(directory: Path) -> set[str]:
    """Case keys stored in ``directory``'s results (reads only that column)."""
    keys: set[str] = set()
    for part in _parts(directory / "results"):
        keys.update(pq.read_table(part, columns=["case_key"]).column(0).to_pylist())
    return keys


def iter_rows(directory: Path, columns: Sequence[str] | None = None) -> Iterator[dict[str, Any]]:
    """Every stored row (first row of each key), a part file at a time.

    Args:
        directory: campaign directory.
        columns: columns to read (``case_key`` is always read); default all.
    """
    cols = None if columns is None else sorted({"case_key", *columns})
    seen: set[str] = set()
    for part in _parts(directory / "results"):
        table = pq.read_table(part, columns=cols)
        for row in table.to_pylist():
            key = row["case_key"]
            if key in seen:
                continue
            seen.add(key)
            yield row


class ResultStore:
    """Appends rows to a campaign directory's Parquet dataset, each case key once.

    Args:
        directory: campaign directory (created).
        kind: case kind (its schema, :func:`schema_for`).
        batch_rows: rows per part file.
        batch_seconds: a part file is written at least this often while rows arrive.
    """

    def __init__(
        self, directory: Path, kind: str, batch_rows: int = 64, batch_seconds: float = 10.0
    ) -> None:
        if batch_rows < 1 or not batch_seconds > 0:
            raise CampaignError(
                f"batch_rows {batch_rows!r} must be >= 1 and batch_seconds {batch_seconds!r} > 0"
            )
        self.directory = Path(directory)
        self.results = self.directory / "results"
        self.results.mkdir(parents=True, exist_ok=True)
        for tmp in self.results.glob(".tmp-*"):
            tmp.unlink()  # a part an earlier run did not finish writing
        self.schema = schema_for(kind)
        self.batch_rows = batch_rows
        self.batch_seconds = batch_seconds
        self.keys = stored_keys(self.directory)
        self._pending: list[dict[str, Any]] = []
        self._pending_keys: set[str] = set()
        self._last_flush = time.monotonic()
        self.written = 0
        self.duplicates = 0

    def __contains__(self, key: object) -> bool:
        return key in self.keys or key in self._pending_keys

    def add(self, row: dict[str, Any]) -> bool:
        """Queue ``row`` for writing; False (and dropped) when its key is stored already.
        Writes a part file when the batch is full or old enough."""
        key = row["case_key"]
        if key in self:
            self.duplicates += 1
            return False
        self._pending.append(row)
        self._pending_keys.add(key)
        if (
            len(self._pending) >= self.batch_rows
            or time.monotonic() - self._last_flush >= self.batch_seconds
        ):
            self.flush()
        return True

    def flush(self) -> None:
        """Write the queued rows as one part file (nothing when none are queued)."""
        self._last_flush = time.monotonic()
        if not self._pending:
            return
        try:
            table = pa.Table.from_pylist(self._pending, schema=self.schema)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as err:
            raise CampaignError(f"a result row does not fit the schema: {err}") from err
        name = f"part-{time.time_ns():020d}-{os.getpid()}.parquet"
        tmp = self.results / f".tmp-{name}"
        pq.write_table(table, tmp, compression="zstd")
        os.replace(tmp, self.results / name)
        self.keys |= self._pending_keys
        self.written += len(self._pending)
        self._pending = []
        self._pending_keys = set()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.flush()
