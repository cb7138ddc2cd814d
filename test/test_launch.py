"""The robot launch file against the packages it starts (no ``launch`` package needed).

``src/visnav_estimator/launch/visnav.launch.py`` is read with :mod:`ast`: every
``Node(package=..., executable=..., name=...)`` must name a console script of that
package's ``setup.py``; the default parameter file must exist in ``config/`` and be
installed by a ``data_files`` glob; the file must have a section for every node, keyed so
that rcl applies it to the node under its launch namespace, holding only parameters the
node declares.
"""

from __future__ import annotations

import ast
import fnmatch
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from visnav_estimator.config import EstimatorConfig

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "src" / "visnav_estimator" / "launch" / "visnav.launch.py"

#: Parameters rcl/rclpy declare on every node.
ROS_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def _literal(node: ast.AST) -> Any:
    return ast.literal_eval(node)


def _call_name(call: ast.Call) -> str:
    func = call.func
    return func.id if isinstance(func, ast.Name) else getattr(func, "attr", "")


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and _call_name(n) == name]


def _keywords(call: ast.Call) -> dict[str, ast.expr]:
    return {k.arg: k.value for k in call.keywords if k.arg is not None}


def _launch_nodes() -> list[dict[str, Any]]:
    """``package``, ``executable``, ``name``, ``namespace`` of every Node(...) call."""
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    nodes = []
    for call in _calls(tree, "Node"):
        kw = _keywords(call)
        nodes.append({k: _literal(kw[k]) for k in ("package", "executable", "name", "namespace")})
    return nodes


def _setup_call(package: str) -> dict[str, ast.expr]:
    tree = ast.parse((ROOT / "src" / package / "setup.py").read_text(encoding="utf-8"))
    (call,) = _calls(tree, "setup")
    return _keywords(call)


def _console_scripts(package: str) -> dict[str, str]:
    """``name -> module:function`` of a package's console scripts."""
    entry_points = _literal(_setup_call(package)["entry_points"])
    scripts = {}
    for line in entry_points["console_scripts"]:
        name, _, target = line.partition("=")
        scripts[name.strip()] = target.strip()
    return scripts


def _installed_data(package: str) -> list[tuple[str, str]]:
    """``(destination, source pattern)`` of a package's data_files (globs kept as patterns)."""
    out = []
    for entry in _setup_call(package)["data_files"].elts:  # type: ignore[attr-defined]
        dest_node, src_node = entry.elts
        # Destinations are literals or f-strings over the module's PACKAGE constant.
        dest = eval(  # an f-string of setup.py, evaluated with PACKAGE only
            compile(ast.Expression(dest_node), "setup.py", "eval"), {"PACKAGE": package}
        )
        if isinstance(src_node, ast.Call) and _call_name(src_node) == "glob":
            out.append((dest, _literal(src_node.args[0])))
        else:
            for item in src_node.elts:  # type: ignore[attr-defined]
                if isinstance(item, ast.Constant):
                    out.append((dest, item.value))
    return out


def _default_params_file() -> tuple[str, Path]:
    """Package and path (inside ``src/<package>``) of the launch file's default params."""
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    for call in _calls(tree, "join"):
        first = call.args[0] if call.args else None
        if isinstance(first, ast.Call) and _call_name(first) == "get_package_share_directory":
            package = _literal(first.args[0])
            parts = [_literal(a) for a in call.args[1:]]
            return package, Path(*parts)
    raise AssertionError("no os.path.join(get_package_share_directory(...), ...) in launch")


def _rcl_key_matches(key: str, fqn: str) -> bool:
    """rcl's parameter-file node-name matching: ``*`` one token, ``/**`` any tokens."""
    if not key.startswith("/"):
        key = "/" + key
    pattern = re.escape(key).replace(r"/\*\*", "(?:/[^/]+)*").replace(r"\*", "[^/]+")
    return re.fullmatch(pattern, fqn) is not None


def _help_parameters(module: str) -> set[str]:
    """Parameter names a node lists in its ``--help`` output."""
    proc = subprocess.run(
        [sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("parameters"))
    return {line.split()[0] for line in lines[start + 1:] if line.startswith("  ")}


def _params_yaml() -> dict[str, Any]:
    package, rel = _default_params_file()
    doc = yaml.safe_load((ROOT / "src" / package / rel).read_text(encoding="utf-8"))
    assert isinstance(doc, dict)
    return doc


def _section_for(doc: dict[str, Any], fqn: str) -> dict[str, Any]:
    keys = [k for k in doc if _rcl_key_matches(k, fqn)]
    assert keys, f"no section of the parameter file applies to {fqn!r} (keys {list(doc)!r})"
    merged: dict[str, Any] = {}
    for key in keys:
        merged.update(doc[key]["ros__parameters"])
    return merged


def test_rcl_key_matching_follows_rcl() -> None:
    assert _rcl_key_matches("/**/estimator_node", "/visnav/estimator_node")
    assert _rcl_key_matches("/**", "/visnav/estimator_node")
    assert _rcl_key_matches("/**/estimator_node", "/estimator_node")
    assert _rcl_key_matches("/*/estimator_node", "/visnav/estimator_node")
    # What the real rcl parser does: a plain name matches only the node at the root.
    assert not _rcl_key_matches("estimator_node", "/visnav/estimator_node")
    assert _rcl_key_matches("estimator_node", "/estimator_node")


def test_launch_starts_the_three_nodes_under_visnav() -> None:
    nodes = _launch_nodes()
    assert [(n["package"], n["name"]) for n in nodes] == [
        ("visnav_sim", "sim_node"),
        ("visnav_estimator", "estimator_node"),
        ("visnav_msgs_py", "recorder_node"),
    ]
    assert {n["namespace"] for n in nodes} == {"visnav"}


@pytest.mark.parametrize("node", _launch_nodes(), ids=lambda n: n["name"])
def test_executable_is_a_console_script_of_its_package(node: dict[str, Any]) -> None:
    scripts = _console_scripts(node["package"])
    assert node["executable"] in scripts, (
        f"{node['executable']!r} is not a console_scripts entry of {node['package']!r} "
        f"(entries {sorted(scripts)!r})"
    )
    module, _, function = scripts[node["executable"]].partition(":")
    source = ROOT / "src" / node["package"] / Path(*module.split("."))
    tree = ast.parse(source.with_suffix(".py").read_text(encoding="utf-8"))
    assert function in {f.name for f in tree.body if isinstance(f, ast.FunctionDef)}


def test_launch_arguments_are_declared() -> None:
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    declared = {_literal(c.args[0]) for c in _calls(tree, "DeclareLaunchArgument")}
    used = {_literal(c.args[0]) for c in _calls(tree, "LaunchConfiguration")}
    assert used == declared == {"params_file", "record"}


def test_default_params_file_exists_and_is_installed() -> None:
    package, rel = _default_params_file()
    assert package == "visnav_estimator"
    assert (ROOT / "src" / package / rel).is_file()
    installed = [
        dest for dest, pattern in _installed_data(package) if fnmatch.fnmatch(str(rel), pattern)
    ]
    assert installed == [f"share/{package}/{rel.parent}"]


def test_every_node_has_a_section_of_declared_parameters() -> None:
    doc = _params_yaml()
    declared = {
        "estimator_node": set(EstimatorConfig().to_parameter_dict()),
        "sim_node": _help_parameters("visnav_sim.sim_node"),
        "recorder_node": _help_parameters("visnav_msgs_py.recorder_node"),
    }
    for node in _launch_nodes():
        fqn = f"/{node['namespace']}/{node['name']}"
        params = _section_for(doc, fqn)
        unknown = set(params) - declared[node["name"]] - ROS_PARAMETERS
        assert not unknown, f"{fqn}: parameters {sorted(unknown)!r} are not declared by the node"
        assert params, fqn
    # The estimator section is complete (every SPEC §4 parameter, nothing left implicit).
    assert set(_section_for(doc, "/visnav/estimator_node")) == declared["estimator_node"]


def test_estimator_section_is_valid_for_the_offline_tool() -> None:
    package, rel = _default_params_file()
    config = EstimatorConfig.from_ros_yaml(ROOT / "src" / package / rel)
    assert config.mode == "ekf_imu"
    assert config.record_path == ""
    assert config.beacons.shape == (8, 3)


def test_recorder_section_records_the_spec_topics() -> None:
    params = _section_for(_params_yaml(), "/visnav/recorder_node")
    topics = set(params["topics"])
    spec = {"los", "imu", "pose", "twist", "odom", "pose_cov", "glsdc/pose", "truth/odom"}
    assert {f"/visnav/{t}" for t in spec} <= topics
    assert all(t.startswith("/") for t in topics)
    assert params["output"] == "/tmp/visnav_record"
