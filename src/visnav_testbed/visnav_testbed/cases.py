"""Case kinds: each a pure function of a :class:`~visnav_testbed.spec.CaseSpec` → one row.

A case kind is registered under its name with :func:`register_case_kind`; its function
takes the spec and returns the row's kind-specific columns (a ``dict``; the columns of
:func:`visnav_testbed.store.schema_for` that kind). :func:`run_case` is what a worker runs:
it times the call, adds the spec's identifying columns, and turns any exception into an
error row (type, message, the last lines of the traceback) so one failing case never
stops a campaign.

Kinds:

* ``open_loop`` — accuracy: simulate the seed's world, run it through the estimator in
  the case's mode, summarize against truth (:mod:`visnav_testbed.accuracy`).
* ``closed_loop`` — docking: world + estimator + controller in one loop, one row of
  contact conditions. Registered by the closed-loop module once the package provides
  it; until then a campaign of this kind is refused with :class:`CaseKindUnavailable`.

A worker process keeps what it built across cases: the estimator's compiled kernels
(loaded once, :func:`warm_up`) and the parsed parameter files.
"""

from __future__ import annotations

import os
import socket
import time
import traceback
from collections.abc import Callable, Mapping
from functools import lru_cache
from typing import Any

from visnav_testbed.errors import CampaignError, CaseKindUnavailable
from visnav_testbed.spec import CaseSpec

__all__ = [
    "CaseFunction",
    "case_kind",
    "case_kinds",
    "register_case_kind",
    "run_case",
    "warm_up",
]

CaseFunction = Callable[[CaseSpec], dict[str, Any]]

_KINDS: dict[str, CaseFunction] = {}

#: Kinds the package documents but that this installation does not provide yet.
_PLANNED: Mapping[str, str] = {
    "closed_loop": (
        "closed_loop (docking) campaigns need the testbed's offline closed loop "
        "(world + estimator + controller), which this installation does not provide yet"
    ),
}

#: Lines of a failing case's traceback kept in its row.
TRACEBACK_LINES = 12


def register_case_kind(name: str) -> Callable[[CaseFunction], CaseFunction]:
    """Decorator: register ``fn`` as the case function of kind ``name``.

    Raises:
        CampaignError: ``name`` is registered already.
    """

    def deco(fn: CaseFunction) -> CaseFunction:
        if name in _KINDS and _KINDS[name] is not fn:
            raise CampaignError(f"case kind {name!r} is registered already")
        _KINDS[name] = fn
        return fn

    return deco


def case_kinds() -> tuple[str, ...]:
    """Names of the registered case kinds."""
    return tuple(sorted(_KINDS))


def case_kind(name: str) -> CaseFunction:
    """The case function of kind ``name``.

    Raises:
        CaseKindUnavailable: a documented kind this installation does not provide.
        CampaignError: an unknown kind.
    """
    if name in _KINDS:
        return _KINDS[name]
    if name in _PLANNED:
        raise CaseKindUnavailable(f"case kind {name!r}: {_PLANNED[name]}")
    raise CampaignError(f"unknown case kind {name!r}; known: {case_kinds()!r}")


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


@register_case_kind("open_loop")
def open_loop_case(spec: CaseSpec) -> dict[str, Any]:
    """Accuracy of one mode over one seed (:func:`visnav_testbed.accuracy.summarize`)."""
    from visnav_testbed.accuracy import prepare_seed, run_mode, summarize

    config = case_config(spec)
    start = time.perf_counter()
    prepared = prepare_seed(spec.scenario, spec.seed, spec.duration)
    sim_s = time.perf_counter() - start
    run = run_mode(prepared, config, spec.mode)
    row = summarize(run, prepared, spec.t_min, spec.bias_time)
    row["sim_s"] = sim_s
    return row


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


def run_case(spec: CaseSpec) -> dict[str, Any]:
    """Run one case on this process: its row, or its error row. Never raises (an
    exception of the case becomes ``ok=False`` with ``error_type``, ``error_message`` and
    ``error_traceback``, the last :data:`TRACEBACK_LINES` lines)."""
    warm_up()
    row = identity(spec)
    start = time.perf_counter()
    try:
        row.update(case_kind(spec.kind)(spec))
        row["ok"] = True
    except Exception as err:
        tb = traceback.format_exception(type(err), err, err.__traceback__)
        lines = "".join(tb).rstrip().splitlines()
        row.update(
            ok=False,
            error_type=f"{type(err).__module__}.{type(err).__qualname__}",
            error_message=str(err),
            error_traceback="\n".join(lines[-TRACEBACK_LINES:]),
        )
    row["wall_s"] = time.perf_counter() - start
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["finished_ns"] = time.time_ns()
    return row
