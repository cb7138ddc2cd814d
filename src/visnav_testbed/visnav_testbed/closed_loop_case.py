"""The ``closed_loop`` case kind: one docking in the offline closed loop → one row.

A case is a pure function of its spec: the dock scenario (``spec.scenario``, a shipped
dock scenario name such as ``dock`` or a dock scenario YAML path), the navigation
(``spec.mode``: ``ekf`` or ``ekf_imu`` run the estimator in that mode, ``truth`` gives
the controller the true state: ideal navigation), the estimator's parameter file with
the case's setting applied (:func:`visnav_testbed.cases.case_config`), the seed, and the
kind's options (:data:`OPTIONS`), which name the controller and the loop's settings.

The controller is built fresh for every case by a factory:

* ``controller: reference`` (default): the reference controller
  ``visnav_docking_controller.state_machine.DockingController`` with the parameters of
  ``controller_params`` (a ROS parameter file with a ``docking_controller`` section;
  default: the example package's ``config/dock.yaml``);
* ``controller: "package.module:factory"``: ``factory(controller_params)`` (the path as
  a string, or ``None`` without the option) returns a controller callable, as
  :func:`visnav_testbed.loop.run_closed_loop` takes it.

The row (:func:`visnav_testbed.store.schema_for` ``closed_loop``): ``captured``
(= ``docked``), ``contact``, the true contact conditions (``closing_speed_m_s``,
``lateral_miss_m``, ``misalignment_deg``, ``time_s`` the contact time; null without
contact), the miss vector in the port plane (``miss_y_m``, ``miss_z_m``:
:func:`port_plane_axes`), ``worst_corridor_error_m``, the controller's ``retries``,
``abort_code`` and ``final_state``, the estimator's health (``health_worst_level``,
``health_changes``, ``health_final``, ``health_summary``), and ``outcome``
(``captured`` | ``missed``: contact outside the envelope | ``aborted``: no contact, the
controller reported an error | ``timeout``: no contact within ``max_time_s``).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from visnav_testbed.cases import case_config, register_case_kind
from visnav_testbed.errors import CampaignError, CaseError
from visnav_testbed.spec import CaseSpec

__all__ = [
    "MODES",
    "OPTIONS",
    "REFERENCE",
    "closed_loop_case",
    "loop_config",
    "make_controller",
    "port_plane_axes",
    "reference_controller_params",
    "resolve_factory",
]

FloatArray = npt.NDArray[np.float64]

#: The navigation a case runs with: the estimator's two filter modes, or the truth.
MODES = ("ekf", "ekf_imu", "truth")

#: The name of the reference controller in the ``controller`` option.
REFERENCE = "reference"

OPTIONS: Mapping[str, str] = {
    "controller": "'reference' (default) or 'package.module:factory', factory(params) -> "
                  "controller",
    "controller_params": "the controller's ROS parameter file (default for the reference: "
                         "the example package's config/dock.yaml)",
    "latency_s": "LOS stamp -> command received by the world, s (default 0.002)",
    "max_time_s": "end a run without contact after this long, s (default: the campaign's "
                  "duration, else 180)",
    "control_every": "the controller acts on every n-th epoch (default 5: 20 Hz)",
    "corridor_length_m": "axial length of the corridor the worst lateral error is taken over, "
                         "m (default 5)",
    "fault": "inject a fault: blackout | estimator_reset | command_silence",
    "fault_at_distance_m": "the fault starts when the probe is first this close to the port, m",
    "fault_at_time_s": "or at this run time, s",
    "fault_duration_s": "how long a blackout or a silence lasts, s (default 0)",
}

_NUMBERS = ("latency_s", "max_time_s", "corridor_length_m", "fault_at_distance_m",
            "fault_at_time_s", "fault_duration_s")

#: Health changes listed in ``health_summary`` (the count is in ``health_changes``).
HEALTH_SUMMARY_CHANGES = 20


def reference_controller_params() -> Path:
    """The example controller package's ``config/dock.yaml`` (source tree or install).

    Raises:
        CaseError: the package is not installed or ships no such file.
    """
    try:
        import visnav_docking_controller
    except ImportError as err:
        raise CaseError(
            "the reference controller needs the visnav_docking_controller package "
            f"(examples/visnav_docking_controller): {err}"
        ) from err
    here = Path(visnav_docking_controller.__file__).resolve().parent
    candidates = [here.parent / "config" / "dock.yaml"]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(
            Path(get_package_share_directory("visnav_docking_controller")) / "config" / "dock.yaml"
        )
    except Exception:
        pass
    for c in candidates:
        if c.is_file():
            return c
    raise CaseError(
        f"the reference controller's dock.yaml is not in {[str(c) for c in candidates]!r}"
    )


def _reference_factory(params: str | None) -> Any:
    from visnav_docking_controller.params import load_config
    from visnav_docking_controller.state_machine import DockingController

    path = params if params is not None else reference_controller_params()
    return DockingController(load_config(path))


def resolve_factory(name: str) -> Callable[[str | None], Any]:
    """The controller factory a ``controller`` option names.

    Raises:
        CaseError: not ``reference`` nor ``module:factory``, a module that does not import,
            or a factory that is missing or not callable.
    """
    if name == REFERENCE:
        reference_controller_params()  # the package is there
        return _reference_factory
    module, sep, attr = name.partition(":")
    if not sep or not module or not attr or ":" in attr:
        raise CaseError(
            f"controller {name!r}: give {REFERENCE!r} or 'package.module:factory' "
            "(an importable module, a callable factory(params_path_or_None) -> controller)"
        )
    try:
        mod = importlib.import_module(module)
    except Exception as err:
        raise CaseError(f"controller {name!r}: module {module!r} does not import: "
                        f"{type(err).__name__}: {err}") from err
    obj: Any = mod
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError as err:
            raise CaseError(f"controller {name!r}: {module!r} has no {attr!r}") from err
    if not callable(obj):
        raise CaseError(f"controller {name!r}: {attr!r} is not callable")
    factory: Callable[[str | None], Any] = obj
    return factory


def make_controller(options: Mapping[str, Any]) -> Any:
    """A fresh controller of the case's ``controller`` / ``controller_params`` options.

    Raises:
        CaseError: a bad controller name, or a factory that fails or returns no callable.
    """
    name = str(options.get("controller", REFERENCE))
    factory = resolve_factory(name)
    params = options.get("controller_params")
    try:
        controller = factory(None if params is None else str(params))
    except Exception as err:
        raise CaseError(f"controller {name!r}: its factory failed with {params!r}: "
                        f"{type(err).__name__}: {err}") from err
    if not callable(controller):
        raise CaseError(f"controller {name!r}: the factory returned {controller!r}, "
                        "which is not callable")
    return controller


def _check_values(options: Mapping[str, Any]) -> None:
    """Refuse bad option values at campaign load (CampaignError naming the option)."""
    from visnav_testbed.loop import FAULT_KINDS

    for k in _NUMBERS:
        if k in options:
            v = options[k]
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise CampaignError(f"option {k} must be a finite number >= 0, got {v!r}")
    ce = options.get("control_every")
    if ce is not None and (isinstance(ce, bool) or not isinstance(ce, int) or ce < 1):
        raise CampaignError(f"option control_every must be an int >= 1, got {ce!r}")
    fault = options.get("fault")
    timing = [k for k in ("fault_at_distance_m", "fault_at_time_s") if k in options]
    if fault is None:
        extra = [k for k in ("fault_at_distance_m", "fault_at_time_s", "fault_duration_s")
                 if k in options]
        if extra:
            raise CampaignError(f"option(s) {extra!r} need the option fault")
    else:
        if fault not in FAULT_KINDS:
            raise CampaignError(f"option fault must be one of {FAULT_KINDS!r}, got {fault!r}")
        if len(timing) != 1:
            raise CampaignError(
                "option fault needs exactly one of fault_at_distance_m, fault_at_time_s"
            )
    params = options.get("controller_params")
    if params is not None and not Path(str(params)).is_file():
        raise CampaignError(f"option controller_params {str(params)!r} is not a file")
    try:
        make_controller(options)
    except CaseError as err:
        raise CampaignError(str(err)) from err


def _check_scenario(name: str) -> None:
    from visnav_sim.closed_loop import load_dock_scenario
    from visnav_sim.errors import SimError

    try:
        load_dock_scenario(name)
    except SimError as err:
        raise CampaignError(f"dock scenario {name!r}: {err}") from err


def loop_config(spec: CaseSpec) -> Any:
    """The case's :class:`visnav_testbed.loop.LoopConfig`."""
    from visnav_testbed.loop import DEFAULT_LATENCY_S, Fault, LoopConfig

    o = dict(spec.options)
    if spec.mode not in MODES:
        raise CaseError(f"closed_loop mode {spec.mode!r} is not one of {MODES!r}")
    truth = spec.mode == "truth"
    est = case_config(spec)
    if not truth:
        est = est.with_updates(mode=spec.mode)
    faults: tuple[Any, ...] = ()
    if o.get("fault") is not None:
        faults = (Fault(
            str(o["fault"]),
            at_distance_m=(float(o["fault_at_distance_m"])
                           if o.get("fault_at_distance_m") is not None else None),
            at_time_s=float(o["fault_at_time_s"]) if o.get("fault_at_time_s") is not None
            else None,
            duration_s=float(o.get("fault_duration_s", 0.0)),
        ),)
    max_time = o.get("max_time_s", spec.duration if spec.duration is not None else 180.0)
    return LoopConfig(
        scenario=spec.scenario,
        seed=int(spec.seed),
        estimator_params=est,
        truth_navigation=truth,
        latency_s=float(o.get("latency_s", DEFAULT_LATENCY_S)),
        max_time_s=float(max_time),
        faults=faults,
        corridor_length_m=float(o.get("corridor_length_m", 5.0)),
        control_every=int(o.get("control_every", 5)),
    )


def port_plane_axes(port_axis: FloatArray) -> FloatArray:
    """(2, 3) unit axes of the port plane, target frame: ``y`` is the target's y axis
    made perpendicular to ``port_axis`` (its z axis when y is along the port axis), ``z``
    completes ``(y, z, -port_axis)`` right-handed. For the ``dock`` scenario (port axis
    −x) they are the target's y and z."""
    n = np.asarray(port_axis, dtype=np.float64)
    n = n / np.linalg.norm(n)
    y = np.array([0.0, 1.0, 0.0]) - n * n[1]
    if np.linalg.norm(y) < 1e-6:
        y = np.array([0.0, 0.0, 1.0]) - n * n[2]
    y /= np.linalg.norm(y)
    z = np.cross(-n, y)
    return np.stack([y, z])


def _health(result: Any) -> dict[str, Any]:
    tl = list(result.health_timeline)
    return {
        "health_worst_level": max((h.level for h in tl), default=0),
        "health_changes": len(tl),
        "health_final": tl[-1].health if tl else "",
        "health_summary": ", ".join(f"{h.health}@{h.t_s:.1f}s"
                                    for h in tl[:HEALTH_SUMMARY_CHANGES])
                          + (" ..." if len(tl) > HEALTH_SUMMARY_CHANGES else ""),
    }


def _nan_none(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


@register_case_kind(
    "closed_loop", options=OPTIONS, modes=MODES, check_scenario=_check_scenario,
    check_values=_check_values, path_options=("controller_params",),
)
def closed_loop_case(spec: CaseSpec, prepared: Any = None) -> dict[str, Any]:
    """One docking (module docstring) → the row's closed-loop columns."""
    from visnav_testbed.loop import dock_geometry, run_closed_loop

    cfg = loop_config(spec)
    controller = make_controller(dict(spec.options))
    r = run_closed_loop(controller, cfg)
    c = r.contact
    row: dict[str, Any] = {
        "captured": bool(r.docked),
        "docked": bool(r.docked),
        "contact": c is not None,
        "closing_speed_m_s": None,
        "lateral_miss_m": None,
        "miss_y_m": None,
        "miss_z_m": None,
        "misalignment_deg": None,
        "time_s": None,
        "run_time_s": float(r.time_s),
        "worst_corridor_error_m": float(r.worst_lateral_error_m),
        "retries": int(r.retries),
        "abort_code": int(r.error_code),
        "final_state": str(r.final_state),
        "position_error_at_contact_m": _nan_none(float(r.position_error_at_contact_m)),
        "commands_sent": int(r.commands.sent),
        "command_timeouts": int(r.commands.timeouts),
        "faults": "; ".join(f"{f.kind}@{f.start_s:.1f}s({f.distance_m:.1f} m)"
                            for f in r.faults),
        "real_time_factor": float(r.real_time_factor),
    }
    row.update(_health(r))
    if c is not None:
        row.update(
            closing_speed_m_s=float(c.closing_speed_m_s),
            lateral_miss_m=float(c.lateral_miss_m),
            misalignment_deg=float(c.misalignment_deg),
            time_s=float(c.time_s),
        )
        if r.contact_offset_m is not None:
            axes = port_plane_axes(dock_geometry(spec.scenario).port_axis)
            miss = axes @ np.asarray(r.contact_offset_m, dtype=np.float64)
            row["miss_y_m"], row["miss_z_m"] = float(miss[0]), float(miss[1])
        row["outcome"] = "captured" if r.docked else "missed"
    else:
        row["outcome"] = "aborted" if r.error_code else "timeout"
    return row
