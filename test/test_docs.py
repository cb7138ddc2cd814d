"""The README's commands and the generated docs, against the code.

The README marks its shell blocks: ``<!-- runnable -->`` before a block that this test
runs as written (in a scratch directory that sees the repository's ``bags/`` and
``src/``, with the virtual environment's commands first on ``PATH``), ``<!-- checked -->``
before one that needs a robot or minutes (colcon, ``ros2 run``, ``make demo``) and is
checked instead: every ``make`` target exists, every executable is a console script of
its package, every option it is given appears in that executable's ``--help``, every
``-p NAME:=`` is a parameter the node lists, every file it names exists. Both kinds are
checked. docs/parameters.md must be what ``docs/gen_parameters.py`` writes today.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: Commands a checked block may use besides VisNav's executables, make and ros2.
SYSTEM_COMMANDS = frozenset({"mkdir", "cd", "git", "rosdep", "colcon", "source", "pip"})

#: Environment variables the README may export, with their accepted values (None: any).
EXPORTS: dict[str, frozenset[str] | None] = {
    "ROS_AUTOMATIC_DISCOVERY_RANGE": frozenset({"LOCALHOST", "SUBNET", "SYSTEM_DEFAULT",
                                                "OFF"}),
    "ROS_DOMAIN_ID": None,
    "ROS_STATIC_PEERS": None,
}


def _load_generator() -> ModuleType:
    spec = importlib.util.spec_from_file_location("gen_parameters",
                                                  ROOT / "docs" / "gen_parameters.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


GEN = _load_generator()


@pytest.fixture(scope="module")
def help_by_exe() -> dict[object, str]:
    """Every console script's ``--help`` text (run once for the module)."""
    return dict(GEN.help_texts())


@pytest.fixture(scope="module")
def helps(help_by_exe: dict[object, str]) -> dict[str, tuple[str, str]]:
    """Executable name -> (package, its --help text)."""
    return {exe.name: (exe.package, text) for exe, text in help_by_exe.items()}  # type: ignore[attr-defined]


def readme_blocks(text: str) -> list[tuple[str, str]]:
    """(marker, body) of each fenced ``bash`` block marked runnable or checked."""
    pattern = re.compile(r"<!-- (runnable|checked) -->\n```bash\n(.*?)```", re.S)
    return [(m.group(1), m.group(2)) for m in pattern.finditer(text)]


def commands(block: str) -> list[list[str]]:
    """The block's commands as argument lists: continuations joined, comments dropped,
    split at ``&&`` and ``;``."""
    joined = re.sub(r"\\\n\s*", " ", block)
    out = []
    for line in joined.splitlines():
        words = shlex.split(line, comments=True)
        current: list[str] = []
        for word in [*words, "&&"]:
            if word not in ("&&", ";"):
                current.append(word.rstrip(";"))
            if word in ("&&", ";") or word.endswith(";"):
                if current:
                    out.append(current)
                current = []
    return out


def make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text(encoding="utf-8")
    return set(re.findall(r"^([A-Za-z][A-Za-z0-9_-]*):", text, re.M))


def _options(help_text: str) -> set[str]:
    return set(re.findall(r"(?<![\w-])(--[A-Za-z][A-Za-z0-9-]*)", help_text))


def _node_params(help_text: str) -> set[str]:
    return {name for name, _d, _v in GEN.node_parameters(help_text)}


def check_command(argv: list[str], helps: dict[str, tuple[str, str]]) -> list[str]:
    """What is wrong with one README command (empty when nothing)."""
    name, args = argv[0], argv[1:]
    problems: list[str] = []
    if name == "make":
        targets = [a for a in args if "=" not in a]
        problems += [f"make target {t!r} does not exist" for t in targets
                     if t not in make_targets()]
    elif name == "export":
        for assignment in args:
            var, _, value = assignment.partition("=")
            if var not in EXPORTS:
                problems.append(f"export of {var!r}, not a variable the README documents")
            elif EXPORTS[var] is not None and value not in EXPORTS[var]:  # type: ignore[operator]
                problems.append(f"{var}={value!r} is not one of {sorted(EXPORTS[var] or ())}")
    elif name == "ros2" and args[:1] == ["run"]:
        pkg, exe, rest = args[1], args[2], args[3:]
        if exe not in helps or helps[exe][0] != pkg:
            return [f"ros2 run {pkg} {exe}: not a console script of {pkg}"]
        problems += _check_ros_args(exe, rest, helps)
    elif name == "ros2" and args[:1] == ["launch"]:
        pkg, launch = args[1], args[2]
        if not (ROOT / "src" / pkg / "launch" / launch).is_file():
            problems.append(f"ros2 launch {pkg} {launch}: no such launch file")
    elif name in helps:
        text = helps[name][1]
        if args and _subcommands(text) and args[0] in _subcommands(text):
            text = _subcommand_help(name, args[0])  # e.g. visnav-campaign run --help
            args = args[1:]
        known = _options(text)
        if name.endswith("_node"):
            problems += _check_ros_args(name, args, helps)
        else:
            problems += [f"{name} has no option {a!r}" for a in args
                         if a.startswith("--") and a.split("=")[0] not in known]
    elif name not in SYSTEM_COMMANDS:
        problems.append(f"command {name!r} is neither an executable of the packages nor known")
    return problems


def _subcommands(text: str) -> set[str]:
    """The subcommands an argparse usage line lists as ``{a,b,c}``."""
    match = re.search(r"\{([\w,-]+)\}", text)
    return set(match.group(1).split(",")) if match else set()


def _subcommand_help(exe: str, sub: str) -> str:
    """``exe sub --help`` of a console script installed beside this Python."""
    script = Path(sys.executable).with_name(exe)
    res = subprocess.run([str(script), sub, "--help"], capture_output=True, text=True,
                         timeout=60, check=False)
    assert res.returncode == 0, f"{exe} {sub} --help exited {res.returncode}: {res.stderr}"
    return res.stdout


def _check_ros_args(exe: str, args: list[str], helps: dict[str, tuple[str, str]]) -> list[str]:
    problems = []
    if args and args[0] != "--ros-args":
        problems.append(f"{exe}: arguments before --ros-args: {args!r}")
    params = _node_params(helps[exe][1])
    pkg = helps[exe][0]
    it = iter(args[1:])
    for flag in it:
        value = next(it, "")
        if flag == "-p":
            pname = value.split(":=")[0]
            if pname not in params:
                problems.append(f"{exe} has no parameter {pname!r}")
        elif flag == "--params-file":
            m = re.search(r"share/([A-Za-z_]+)/(config/[^/]+\.yaml)$", value)
            if m is None or m.group(1) != pkg or not (ROOT / "src" / pkg / m.group(2)).is_file():
                problems.append(f"{exe}: parameter file {value!r} is not one {pkg} installs")
        elif flag == "-r":
            if not value.startswith("__ns:=/"):
                problems.append(f"{exe}: unexpected remap {value!r}")
        else:
            problems.append(f"{exe}: unexpected ROS argument {flag!r}")
    return problems


# ------------------------------------------------------------------------------ tests
def test_first_screen_gives_the_two_commands() -> None:
    first = "\n".join(README.read_text(encoding="utf-8").splitlines()[:25])
    assert "make demo" in first and "make test" in first


def test_readme_is_short_and_has_no_performance_figure() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250
    figure = re.compile(r"\d[\d.,]*\s*(µs|us\b|ms\b|frames/s|points/s|× real time|x real time"
                        r"|[×x] SQPNP)")
    assert not figure.findall(text), "performance figures belong in docs/performance.md"


def test_every_marked_block_names_real_commands(helps: dict[str, tuple[str, str]]) -> None:
    blocks = readme_blocks(README.read_text(encoding="utf-8"))
    assert {kind for kind, _ in blocks} == {"runnable", "checked"}
    problems = [p for _kind, body in blocks for argv in commands(body)
                for p in check_command(argv, helps)]
    assert not problems, "\n".join(problems)


def test_the_checker_finds_wrong_commands(helps: dict[str, tuple[str, str]]) -> None:
    cases = {
        "make nosuch": "make target 'nosuch' does not exist",
        "ros2 run visnav_sim estimator_node": "not a console script of visnav_sim",
        "ros2 run visnav_estimator estimator_node --ros-args -p q_fast:=1":
            "has no parameter 'q_fast'",
        "ros2 run visnav_driver driver_node --ros-args --params-file "
        "install/visnav_driver/share/visnav_driver/config/nope.yaml": "is not one visnav_driver",
        "visnav-estimate --bag x --speed 2": "has no option '--speed'",
        "export ROS_AUTOMATIC_DISCOVERY_RANGE=WORLD": "is not one of",
        "frobnicate now": "neither an executable",
    }
    for line, expected in cases.items():
        (argv,) = commands(line + "\n")
        problems = check_command(argv, helps)
        assert any(expected in p for p in problems), (line, problems)
    assert commands("a b \\\n   c && d; e  # f\n") == [["a", "b", "c"], ["d"], ["e"]]


def test_runnable_blocks_run_as_written(tmp_path: Path) -> None:
    blocks = [body for kind, body in readme_blocks(README.read_text(encoding="utf-8"))
              if kind == "runnable"]
    for name in ("bags", "src"):
        (tmp_path / name).symlink_to(ROOT / name)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
               MPLBACKEND="Agg")
    for body in blocks:
        res = subprocess.run(["bash", "-e", "-c", body], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=240)
        assert res.returncode == 0, f"README block failed:\n{body}\n{res.stderr[-3000:]}"
    assert (tmp_path / "out" / "report" / "report.txt").read_text().startswith(
        "Navigation accuracy")
    assert (tmp_path / "out" / "report" / "table7.png").is_file()


def test_parameters_page_is_current(help_by_exe: dict[object, str]) -> None:
    page = GEN.render(help_by_exe)
    assert (ROOT / "docs" / "parameters.md").read_text(encoding="utf-8") == page, (
        "docs/parameters.md is stale: run python docs/gen_parameters.py")
