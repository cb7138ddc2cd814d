"""Campaign files: scenarios × filter modes × parameter settings × seeds → case specs.

A campaign file is YAML::

    name: approach-mc            # any label (reported)
    kind: open_loop              # a case kind of visnav_testbed.cases (open_loop, closed_loop)
    scenarios: [approach]        # shipped scenario names or scenario YAML paths
    modes: [glsdc, ekf, ekf_imu] # estimator filter modes
    seeds: {first: 0, count: 20} # or an explicit list: [0, 1, 7]
    duration: 60.0               # optional, s: cut every run to this length
    params_file: null            # optional ROS parameter YAML (default: per scenario, below)
    grid:                        # optional: the product of these lists of estimator parameters
      q_velocity: [1.0e-3, 3.0e-3]
      q_rate: [1.0e-5, 3.0e-5]
    settings:                    # optional: explicit parameter sets, added to the grid's
      - {}                       # ({} is the parameter file as it is)
      - {q_velocity: 1.0e-4, q_rate: 1.0e-6}
    statistics: {t_min: 5.0, bias_time: 40.0}
    options: {}                  # the case kind's own settings (scalars), checked by the kind

A ``closed_loop`` campaign names dock scenarios (``dock`` or a dock scenario YAML) and
the modes ``ekf``, ``ekf_imu``, ``truth``; its options are those of
:mod:`visnav_testbed.closed_loop_case` (``controller``, ``controller_params`` — a path
relative to the campaign file —, loop settings and one fault).

With neither ``grid`` nor ``settings`` the one setting is the parameter file as it is.
Without ``params_file`` each scenario runs with the estimator's shipped parameter file of
its name (``visnav_estimator/config/<scenario>.yaml``) when there is one, else
``approach.yaml``; a path in the file is relative to the campaign file.

Each case is a :class:`CaseSpec`; its :func:`case_key` is a digest of everything that
decides its result (the parameter file's content included, so editing that file makes
new cases), so a campaign directory knows which cases it already holds.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from visnav_testbed.errors import CampaignError

__all__ = [
    "Campaign",
    "CaseSpec",
    "campaign_from_dict",
    "case_key",
    "load_campaign",
    "setting_label",
    "shipped_params_file",
]

_KEYS = {
    "name",
    "kind",
    "scenarios",
    "modes",
    "seeds",
    "duration",
    "params_file",
    "grid",
    "settings",
    "statistics",
    "options",
}

Setting = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class CaseSpec:
    """Everything one case's result depends on.

    Attributes:
        kind: case kind (``open_loop`` | ``closed_loop``).
        scenario: shipped scenario name or scenario YAML path.
        mode: estimator filter mode.
        setting: estimator parameter changes, sorted by name.
        seed: simulator seed.
        duration: run length, s (None: the scenario's own).
        params_file: ROS parameter YAML the setting changes.
        params_digest: SHA-256 of that file's bytes (part of the case key).
        t_min: start of the statistics window, s.
        bias_time: time of the bias check, s.
        base_params: the file's parameters (``EstimatorConfig.to_parameter_dict``), so a
            worker needs no access to the file.
        options: the kind's own settings (``name``, scalar), sorted by name (a closed-loop
            kind's controller, say); the open loop takes none.
    """

    kind: str
    scenario: str
    mode: str
    setting: Setting
    seed: int
    duration: float | None
    params_file: str
    params_digest: str
    t_min: float = 5.0
    bias_time: float = 40.0
    base_params: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)
    options: tuple[tuple[str, Any], ...] = ()

    @property
    def key(self) -> str:
        """The case key (:func:`case_key`)."""
        return case_key(self)

    @property
    def label(self) -> str:
        """The setting as ``name=value`` pairs (empty for the parameter file as it is)."""
        return setting_label(self.setting)


def setting_label(setting: Setting) -> str:
    """``q_rate=1e-05 q_velocity=0.001`` (sorted by name; empty for no changes)."""
    return " ".join(f"{k}={v:g}" for k, v in setting)


def case_key(spec: CaseSpec) -> str:
    """Hex digest (24 digits) of the spec's result-deciding fields, canonical JSON."""
    doc: dict[str, Any] = {
        "kind": spec.kind,
        "scenario": spec.scenario,
        "mode": spec.mode,
        "setting": [[k, repr(float(v))] for k, v in spec.setting],
        "seed": spec.seed,
        "duration": None if spec.duration is None else repr(float(spec.duration)),
        "params": spec.params_digest,
        "t_min": repr(float(spec.t_min)),
        "bias_time": repr(float(spec.bias_time)),
    }
    if spec.options:  # (absent otherwise: the keys of kinds without options stay as they were)
        doc["options"] = [[k, repr(v)] for k, v in spec.options]
        files = _path_option_digests(spec)
        if files:  # the content of the files a kind's path options name (a controller's)
            doc["option_files"] = files
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]


def _path_option_digests(spec: CaseSpec) -> list[list[str]]:
    """``[name, SHA-256 of the file's bytes]`` of the spec's path options that name a file."""
    from visnav_testbed.cases import case_kind

    try:
        paths = case_kind(spec.kind).path_options
    except CampaignError:
        return []
    return [[k, _file_digest(str(v))] for k, v in spec.options
            if k in paths and isinstance(v, str) and Path(v).is_file()]


def _file_digest(path: str) -> str:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as err:
        raise CampaignError(f"cannot read {path!r}: {err}") from err


def shipped_params_file(scenario: str) -> Path:
    """The estimator's shipped parameter file for ``scenario``: ``<name>.yaml`` when
    shipped, else ``approach.yaml`` (the source tree's ``config/`` or the installed
    ``share/visnav_estimator/config``).

    Raises:
        CampaignError: no shipped parameter files are found.
    """
    import sys

    import visnav_estimator

    stem = Path(scenario).stem
    here = Path(visnav_estimator.__file__).resolve().parents[1] / "config"
    dirs = [here, Path(sys.prefix) / "share" / "visnav_estimator" / "config"]
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory("visnav_estimator")) / "config")
    except Exception:
        pass
    for d in dirs:
        for name in (f"{stem}.yaml", "approach.yaml"):
            if (d / name).is_file():
                return d / name
    raise CampaignError(f"no shipped estimator parameter file found in {[str(d) for d in dirs]!r}")


@dataclass(frozen=True)
class Campaign:
    """A parsed campaign file (module docstring).

    Attributes:
        name: label; kind: case kind; scenarios, modes: names.
        seeds: simulator seeds, in order.
        settings: parameter settings (each sorted by name), in order, without repeats.
        duration: run length, s, or None.
        params_files: scenario -> parameter file; t_min, bias_time: s.
        source: the file's text (kept in the campaign directory).
    """

    name: str
    kind: str
    scenarios: tuple[str, ...]
    modes: tuple[str, ...]
    seeds: tuple[int, ...]
    settings: tuple[Setting, ...]
    duration: float | None
    params_files: Mapping[str, str]
    t_min: float
    bias_time: float
    source: str = ""
    options: tuple[tuple[str, Any], ...] = ()
    _digests: dict[str, str] = field(default_factory=dict, compare=False, repr=False)
    _bases: dict[str, dict[str, Any]] = field(default_factory=dict, compare=False, repr=False)

    @property
    def n_cases(self) -> int:
        """Number of cases: scenarios × settings × modes × seeds."""
        return len(self.scenarios) * len(self.settings) * len(self.modes) * len(self.seeds)

    def with_seeds(self, seeds: Sequence[int]) -> Campaign:
        """The same campaign over ``seeds`` (non-negative, no repeats).

        Raises:
            CampaignError: bad seeds.
        """
        return replace(self, seeds=_seeds(list(seeds)))

    def cases(self) -> Iterator[CaseSpec]:
        """Every case, seed-major inside each (scenario, setting) (the seeds of one mode
        finish together, so a partial campaign reports complete seeds)."""
        for sc in self.scenarios:
            pf = self.params_files[sc]
            digest = self._digest(pf)
            base = self._base(pf)
            for setting in self.settings:
                for seed in self.seeds:
                    for mode in self.modes:
                        yield CaseSpec(
                            kind=self.kind,
                            scenario=sc,
                            mode=mode,
                            setting=setting,
                            seed=seed,
                            duration=self.duration,
                            params_file=pf,
                            params_digest=digest,
                            t_min=self.t_min,
                            bias_time=self.bias_time,
                            base_params=base,
                            options=self.options,
                        )

    def _digest(self, path: str) -> str:
        if path not in self._digests:
            try:
                self._digests[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
            except OSError as err:
                raise CampaignError(f"cannot read params_file {path!r}: {err}") from err
        return self._digests[path]

    def _base(self, path: str) -> dict[str, Any]:
        if path not in self._bases:
            from visnav_estimator.errors import EstimatorError

            from visnav_estimator.config import EstimatorConfig

            try:
                self._bases[path] = EstimatorConfig.from_ros_yaml(path).to_parameter_dict()
            except (EstimatorError, OSError) as err:
                raise CampaignError(f"params_file {path!r}: {err}") from err
        return self._bases[path]


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CampaignError(f"{where} must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise CampaignError(f"{where} must be finite, got {value!r}")
    return out


def _names(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise CampaignError(f"{where} must be a non-empty list of names, got {value!r}")
    for v in value:
        if not isinstance(v, str) or not v:
            raise CampaignError(f"{where} entries must be non-empty strings, got {v!r}")
    if len(set(value)) != len(value):
        raise CampaignError(f"{where} names a value twice: {value!r}")
    return tuple(value)


def _seeds(value: Any) -> tuple[int, ...]:
    if isinstance(value, Mapping):
        extra = set(value) - {"first", "count"}
        if extra or "count" not in value:
            raise CampaignError(f"seeds must be {{first, count}} or a list, got {value!r}")
        first, count = value.get("first", 0), value["count"]
        for v, what in ((first, "first"), (count, "count")):
            if isinstance(v, bool) or not isinstance(v, int):
                raise CampaignError(f"seeds.{what} must be an integer, got {v!r}")
        if first < 0 or count < 1:
            raise CampaignError(f"seeds needs first >= 0 and count >= 1, got {value!r}")
        return tuple(range(first, first + count))
    if isinstance(value, list) and value:
        for v in value:
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise CampaignError(f"seeds must be non-negative integers, got {v!r}")
        if len(set(value)) != len(value):
            raise CampaignError(f"seeds names a seed twice: {value!r}")
        return tuple(value)
    raise CampaignError(f"seeds must be {{first, count}} or a non-empty list, got {value!r}")


def _setting(value: Any, where: str) -> Setting:
    if not isinstance(value, Mapping):
        raise CampaignError(f"{where} must be a mapping of parameter: value, got {value!r}")
    return tuple(sorted((str(k), _number(v, f"{where}.{k}")) for k, v in value.items()))


def _settings(grid: Any, explicit: Any) -> tuple[Setting, ...]:
    out: list[Setting] = []
    if grid is not None:
        if not isinstance(grid, Mapping) or not grid:
            raise CampaignError(f"grid must be a mapping of parameter: [values], got {grid!r}")
        names = sorted(str(k) for k in grid)
        lists = []
        for k in names:
            vals = grid[k]
            if not isinstance(vals, list) or not vals:
                raise CampaignError(f"grid.{k} must be a non-empty list, got {vals!r}")
            lists.append([_number(v, f"grid.{k}") for v in vals])
        out += [tuple(zip(names, combo, strict=True)) for combo in itertools.product(*lists)]
    if explicit is not None:
        if not isinstance(explicit, list) or not explicit:
            raise CampaignError(f"settings must be a non-empty list of mappings, got {explicit!r}")
        out += [_setting(v, f"settings[{i}]") for i, v in enumerate(explicit)]
    if not out:
        out = [()]
    unique: list[Setting] = []
    for s in out:
        if s not in unique:
            unique.append(s)
    return tuple(unique)


def _check_parameters(settings: tuple[Setting, ...], params_files: Mapping[str, str]) -> None:
    """Every setting applies to every parameter file (names and values validated)."""
    from visnav_estimator.errors import EstimatorError

    from visnav_estimator.config import EstimatorConfig

    for pf in sorted(set(params_files.values())):
        try:
            base = EstimatorConfig.from_ros_yaml(pf)
        except (EstimatorError, OSError) as err:
            raise CampaignError(f"params_file {pf!r}: {err}") from err
        for s in settings:
            try:
                base.with_updates(**dict(s))
            except (EstimatorError, TypeError, ValueError) as err:
                raise CampaignError(
                    f"setting {setting_label(s)!r} does not apply to {pf!r}: {err}"
                ) from err


def campaign_from_dict(
    data: Any, base_dir: Path | None = None, source: str = "", check: bool = True
) -> Campaign:
    """Parse a campaign mapping (module docstring).

    Args:
        data: the parsed YAML.
        base_dir: directory relative paths are taken from (default: the working directory).
        source: the file's text, kept with the campaign.
        check: validate modes, kinds, scenarios and parameters against the installed
            packages (off only for tests of the parser itself).

    Raises:
        CampaignError: unknown key, bad value, unknown scenario, mode, kind or parameter.
    """
    if not isinstance(data, Mapping):
        raise CampaignError(f"a campaign file must be a YAML mapping, got {data!r}")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise CampaignError(f"unknown campaign key(s) {unknown!r}; known: {sorted(_KEYS)!r}")
    for k in ("scenarios", "modes", "seeds"):
        if k not in data:
            raise CampaignError(f"campaign file needs {k!r}")
    base = base_dir if base_dir is not None else Path.cwd()
    name = str(data.get("name", "campaign"))
    kind = data.get("kind", "open_loop")
    if not isinstance(kind, str):
        raise CampaignError(f"kind must be a string, got {kind!r}")
    scenarios = _names(data["scenarios"], "scenarios")
    scenarios = tuple(
        str((base / s).resolve()) if s.endswith((".yaml", ".yml")) else s for s in scenarios
    )
    modes = _names(data["modes"], "modes")
    seeds = _seeds(data["seeds"])
    duration = data.get("duration")
    if duration is not None:
        duration = _number(duration, "duration")
        if duration <= 0.0:
            raise CampaignError(f"duration must be > 0 s, got {duration!r}")
    stats = data.get("statistics") or {}
    if not isinstance(stats, Mapping) or set(stats) - {"t_min", "bias_time"}:
        raise CampaignError(f"statistics takes t_min and bias_time, got {stats!r}")
    t_min = _number(stats.get("t_min", 5.0), "statistics.t_min")
    bias_time = _number(stats.get("bias_time", 40.0), "statistics.bias_time")
    settings = _settings(data.get("grid"), data.get("settings"))
    opts = data.get("options") or {}
    if not isinstance(opts, Mapping) or not all(
        isinstance(v, str | int | float | bool) for v in opts.values()
    ):
        raise CampaignError(f"options must be a mapping of name: scalar, got {opts!r}")
    options = tuple(sorted((str(k), v) for k, v in opts.items()))
    if check:
        from visnav_testbed.cases import case_kind

        paths = case_kind(kind).path_options  # raises CaseKindUnavailable / CampaignError
        options = tuple(
            (k, str((base / v).resolve()) if k in paths and isinstance(v, str) else v)
            for k, v in options
        )
    pf = data.get("params_file")
    params_files: dict[str, str] = {}
    for sc in scenarios:
        if pf is not None:
            if not isinstance(pf, str):
                raise CampaignError(f"params_file must be a path, got {pf!r}")
            params_files[sc] = str((base / pf).resolve())
        else:
            params_files[sc] = str(shipped_params_file(sc))
    campaign = Campaign(
        name=name,
        kind=kind,
        scenarios=scenarios,
        modes=modes,
        seeds=seeds,
        settings=settings,
        duration=duration,
        params_files=params_files,
        t_min=t_min,
        bias_time=bias_time,
        source=source,
        options=options,
    )
    if check:
        _validate(campaign)
    return campaign


def _validate(campaign: Campaign) -> None:
    """Kinds, modes, scenarios and parameters against the installed packages."""
    from visnav_sim.errors import SimError

    from visnav_estimator.config import MODES
    from visnav_testbed.accuracy import load_case_scenario
    from visnav_testbed.cases import case_kind
    from visnav_testbed.errors import CaseError

    kind = case_kind(campaign.kind)  # raises CaseKindUnavailable / CampaignError
    kind.check_options(dict(campaign.options))
    modes = tuple(MODES) if kind.modes is None else kind.modes
    for m in campaign.modes:
        if m not in modes:
            raise CampaignError(f"mode {m!r} is not one of {modes!r} (kind {campaign.kind!r})")
    for sc in campaign.scenarios:
        if kind.check_scenario is not None:
            kind.check_scenario(sc)
            continue
        try:
            load_case_scenario(sc, campaign.duration)
        except (SimError, CaseError) as err:
            raise CampaignError(f"scenario {sc!r}: {err}") from err
    _check_parameters(campaign.settings, campaign.params_files)
    for pf in campaign.params_files.values():
        campaign._digest(pf)


def load_campaign(path: str | Path, check: bool = True) -> Campaign:
    """Read and parse a campaign file (paths in it relative to its directory).

    Raises:
        CampaignError: unreadable file, bad YAML or bad content.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise CampaignError(f"cannot read campaign file {str(p)!r}: {err}") from err
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise CampaignError(f"campaign file {str(p)!r} is not valid YAML: {err}") from err
    return campaign_from_dict(data, base_dir=p.resolve().parent, source=text, check=check)
