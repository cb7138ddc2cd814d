"""Case kinds: each a pure function of a :class:`~visnav_testbed.spec.CaseSpec` → one row.

A case kind is registered under its name with :func:`register_case_kind`; its function
takes the spec (and what the cases of one seed share, below) and returns the row's
kind-specific columns (a ``dict``; the columns of :func:`visnav_testbed.store.schema_for`
that kind). :func:`run_cases` is what a worker runs: it times each case, adds the spec's
identifying columns, and turns any exception into an error row (type, message, the last
lines of the traceback) so one failing case never stops a campaign.

A kind may name what its cases have in common (``prepare`` and ``share_key``): the open
loop's simulated world of a seed is the same for every mode and every estimator setting,
so the runner sends the cases of one seed to a worker together and the world is
simulated once for them (it is 3/4 of a 60 s approach case's time).

Kinds:

* ``open_loop`` — accuracy: simulate the seed's world, run it through the estimator in
  the case's mode, summarize against truth (:mod:`visnav_testbed.accuracy`).
* ``closed_loop`` — docking: world + estimator + controller in one loop
  (:func:`visnav_testbed.loop.run_closed_loop`), one row of contact conditions
  (:mod:`visnav_testbed.closed_loop_case`).

A worker process keeps what it built across cases: the estimator's compiled kernels
(loaded once, :func:`warm_up`) and the parsed parameter files.
"""

from __future__ import annotations

import os
import socket
import time
import traceback
from collections.abc import Callable, Hashable, Mapping, Sequence
from functools import lru_cache
from typing import Any, NamedTuple

from visnav_testbed.errors import CampaignError, CaseKindUnavailable
from visnav_testbed.spec import CaseSpec

__all__ = [
    "CaseFunction",
    "CaseKind",
    "case_kind",
    "case_kinds",
    "register_case_kind",
    "run_case",
    "run_cases",
    "share_key",
    "warm_up",
]

CaseFunction = Callable[[CaseSpec, Any], dict[str, Any]]


class CaseKind(NamedTuple):
    """A registered case kind.

    Attributes:
        run: ``run(spec, shared) -> row columns``; ``shared`` is ``prepare(spec)`` (None
            without ``prepare``). A pure function of the spec: ``prepare`` must be one of
            the spec's ``share_key`` fields only.
        prepare: builds what the cases of one ``share_key`` have in common (the simulated
            world of a seed), once per group of cases a worker runs.
        share_key: the fields of a spec that decide ``prepare``'s result.
        options: the names of the kind's own options (``CaseSpec.options``) with a
            one-line description each; any other name is refused.
        modes: the modes the kind runs (``None``: the estimator's filter modes).
        check_scenario: ``check_scenario(name)`` raises ``CampaignError`` for a scenario
            the kind cannot run (``None``: the open loop's scenarios).
        check_values: ``check_values(options)`` raises ``CampaignError`` for a bad option
            value (``None``: any value).
        path_options: options that are paths, taken relative to the campaign file.
    """

    run: CaseFunction
    prepare: Callable[[CaseSpec], Any] | None = None
    share_key: Callable[[CaseSpec], Hashable] | None = None
    options: Mapping[str, str] = {}
    modes: tuple[str, ...] | None = None
    check_scenario: Callable[[str], None] | None = None
    check_values: Callable[[Mapping[str, Any]], None] | None = None
    path_options: frozenset[str] = frozenset()

    def check_options(self, options: Mapping[str, Any]) -> None:
        """Refuse option names the kind does not take, and bad values.

        Raises:
            CampaignError: an unknown option or a bad value.
        """
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            raise CampaignError(
                f"unknown option(s) {unknown!r} for this case kind; it takes "
                f"{sorted(self.options)!r}"
            )
        if self.check_values is not None:
            self.check_values(options)


_KINDS: dict[str, CaseKind] = {}

#: Kinds the package documents but that this installation does not provide yet.
_PLANNED: Mapping[str, str] = {}

#: Lines of a failing case's traceback kept in its row.
TRACEBACK_LINES = 12


def register_case_kind(
    name: str,
    prepare: Callable[[CaseSpec], Any] | None = None,
    share_key: Callable[[CaseSpec], Hashable] | None = None,
    options: Mapping[str, str] | None = None,
    modes: Sequence[str] | None = None,
    check_scenario: Callable[[str], None] | None = None,
    check_values: Callable[[Mapping[str, Any]], None] | None = None,
    path_options: Sequence[str] = (),
) -> Callable[[CaseFunction], CaseFunction]:
    """Decorator: register ``fn(spec, shared) -> row`` as the case function of ``name``
    (:class:`CaseKind`).

    Raises:
        CampaignError: ``name`` is registered already, or only one of ``prepare`` and
            ``share_key`` is given.
    """
    if (prepare is None) != (share_key is None):
        raise CampaignError(f"case kind {name!r}: give both prepare and share_key, or neither")

    def deco(fn: CaseFunction) -> CaseFunction:
        if name in _KINDS and _KINDS[name].run is not fn:
            raise CampaignError(f"case kind {name!r} is registered already")
        _KINDS[name] = CaseKind(
            fn, prepare, share_key, dict(options or {}),
            tuple(modes) if modes is not None else None, check_scenario, check_values,
            frozenset(path_options),
        )
        return fn

    return deco


def case_kinds() -> tuple[str, ...]:
    """Names of the registered case kinds."""
    return tuple(sorted(_KINDS))


def case_kind(name: str) -> CaseKind:
    """The case kind ``name``.

    Raises:
        CaseKindUnavailable: a documented kind this installation does not provide.
        CampaignError: an unknown kind.
    """
    if name in _KINDS:
        return _KINDS[name]
    if name in _PLANNED:
        raise CaseKindUnavailable(f"case kind {name!r}: {_PLANNED[name]}")
    raise CampaignError(f"unknown case kind {name!r}; known: {case_kinds()!r}")


def share_key(spec: CaseSpec) -> Hashable:
    """The spec's kind and the key of what its cases share (the spec's own key when its
    kind shares nothing, or is unknown: that case then fails on its own)."""
    try:
        kind = case_kind(spec.kind)
    except CampaignError:
        return (spec.kind, spec.key)
    if kind.share_key is None:
        return (spec.kind, spec.key)
    return (spec.kind, kind.share_key(spec))


_WARM = False


def warm_up() -> None:
    """Load (or compile) the estimator's kernels once in this process."""
    global _WARM
    if not _WARM:
        from visnav_estimator.estimator import warm_up as estimator_warm_up

        estimator_warm_up()
        _WARM = True


@lru_cache(maxsize=16)
def _config(digest: str, frozen: tuple[tuple[str, Any], ...]) -> Any:
    from visnav_estimator.config import EstimatorConfig

    params = {k: list(v) if isinstance(v, tuple) else v for k, v in frozen}
    return EstimatorConfig.from_parameter_dict(params)


def _freeze(params: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in params.items()))


def case_config(spec: CaseSpec) -> Any:
    """The case's ``EstimatorConfig``: its parameter file with its setting applied."""
    base = _config(spec.params_digest, _freeze(spec.base_params))
    return base.with_updates(**dict(spec.setting))


def _seed_world(spec: CaseSpec) -> Any:
    from visnav_testbed.accuracy import prepare_seed

    return prepare_seed(spec.scenario, spec.seed, spec.duration)


def _world_key(spec: CaseSpec) -> Hashable:
    return (spec.scenario, spec.seed, spec.duration)


@register_case_kind("open_loop", prepare=_seed_world, share_key=_world_key)
def open_loop_case(spec: CaseSpec, prepared: Any) -> dict[str, Any]:
    """Accuracy of one mode over one seed (:func:`visnav_testbed.accuracy.summarize`);
    ``prepared``: the seed's simulated world (:func:`~visnav_testbed.accuracy.prepare_seed`),
    which the run leaves unchanged."""
    from visnav_testbed.accuracy import run_mode, summarize

    run = run_mode(prepared, case_config(spec), spec.mode)
    return summarize(run, prepared, spec.t_min, spec.bias_time)


def identity(spec: CaseSpec) -> dict[str, Any]:
    """The identifying columns of a case's row."""
    return {
        "case_key": spec.key,
        "kind": spec.kind,
        "scenario": spec.scenario,
        "mode": spec.mode,
        "setting": spec.label,
        "seed": spec.seed,
        "duration_s": spec.duration,
    }


def _error_columns(err: BaseException) -> dict[str, Any]:
    tb = traceback.format_exception(type(err), err, err.__traceback__)
    lines = "".join(tb).rstrip().splitlines()
    return {
        "ok": False,
        "error_type": f"{type(err).__module__}.{type(err).__qualname__}",
        "error_message": str(err),
        "error_traceback": "\n".join(lines[-TRACEBACK_LINES:]),
    }


def run_cases(specs: Sequence[CaseSpec]) -> list[dict[str, Any]]:
    """Run cases of one :func:`share_key` on this process: one row each, in order, or
    its error row. Never raises: an exception of a case becomes ``ok=False`` with
    ``error_type``, ``error_message`` and ``error_traceback`` (the last
    :data:`TRACEBACK_LINES` lines); an exception of the shared preparation, the same in
    every case's row.

    Each row's ``wall_s`` is its own run plus its share of the preparation, so the rows
    of a group add up to the group's time (``cpu_s`` the same in CPU time of the worker
    process); ``sim_s`` is the whole preparation and
    ``group_size`` the number of cases that shared it; ``task_started_ns`` (wall clock)
    when the group began, ``finished_ns`` when the case ended.
    """
    warm_up()
    if not specs:
        return []
    host = f"{socket.gethostname()}:{os.getpid()}"
    task_started = time.time_ns()
    shared: Any = None
    failure: BaseException | None = None
    prep_s = prep_cpu = 0.0
    try:
        kind: CaseKind | None = case_kind(specs[0].kind)
    except CampaignError as err:
        kind, failure = None, err
    if kind is not None and kind.prepare is not None:
        keys = {share_key(s) for s in specs}
        if len(keys) != 1:
            raise CampaignError(
                f"run_cases needs cases of one share key, got {sorted(map(repr, keys))!r}"
            )
        start = time.perf_counter()
        cpu = time.process_time()
        try:
            shared = kind.prepare(specs[0])
        except Exception as err:
            failure = err
        prep_s = time.perf_counter() - start
        prep_cpu = time.process_time() - cpu
    rows = []
    for spec in specs:
        row = identity(spec)
        start = time.perf_counter()
        cpu = time.process_time()
        if failure is not None or kind is None:
            assert failure is not None
            row.update(_error_columns(failure))
        else:
            try:
                row.update(kind.run(spec, shared))
                row["ok"] = True
            except Exception as err:
                row.update(_error_columns(err))
        row["wall_s"] = time.perf_counter() - start + prep_s / len(specs)
        row["cpu_s"] = time.process_time() - cpu + prep_cpu / len(specs)
        row["sim_s"] = prep_s
        row["group_size"] = len(specs)
        row["worker"] = host
        row["task_started_ns"] = task_started
        row["finished_ns"] = time.time_ns()
        rows.append(row)
    return rows


def run_case(spec: CaseSpec) -> dict[str, Any]:
    """:func:`run_cases` of one case."""
    return run_cases([spec])[0]


# The closed-loop kind registers itself on import (it imports register_case_kind).
from visnav_testbed import closed_loop_case as _closed_loop_case  # noqa: E402,F401
