"""The process-memory settings of a node process: Fast DDS profile and glibc threshold."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from visnav_estimator.process_memory import (
    USER_SETTINGS,
    mmap_large_allocations,
    profile_xml,
    use_dynamic_reader_memory,
)

from visnav_estimator import process_memory

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def _profiles(text: str) -> dict[str, ET.Element]:
    root = ET.fromstring(text)
    return {p.tag.split("}")[1]: p for p in root.find("f:profiles", NS) or []}


def test_profile_keeps_rmw_defaults_but_the_readers() -> None:
    p = _profiles(profile_xml())
    assert p["data_reader"].findtext("f:historyMemoryPolicy", namespaces=NS) == "DYNAMIC"
    assert p["data_writer"].findtext("f:historyMemoryPolicy", namespaces=NS) == \
        "PREALLOCATED_WITH_REALLOC"
    for kind in ("data_reader", "data_writer"):
        assert p[kind].get("is_default_profile") == "true"
        assert p[kind].findtext("f:qos/f:data_sharing/f:kind", namespaces=NS) == "OFF"
    builtin = p["participant"].find("f:rtps/f:builtin", NS)
    assert builtin is not None
    for tag in ("readerHistoryMemoryPolicy", "writerHistoryMemoryPolicy"):
        assert builtin.findtext(f"f:{tag}", namespaces=NS) == "PREALLOCATED_WITH_REALLOC"


@pytest.mark.parametrize(("mode", "kind"), [
    (None, "SYNCHRONOUS"), ("", "SYNCHRONOUS"), ("bogus", "SYNCHRONOUS"),
    ("SYNCHRONOUS", "SYNCHRONOUS"), ("ASYNCHRONOUS", "ASYNCHRONOUS"), ("AUTO", None),
])
def test_profile_follows_the_publication_mode(mode: str | None, kind: str | None) -> None:
    writer = _profiles(profile_xml(mode))["data_writer"]
    assert writer.findtext("f:qos/f:publishMode/f:kind", namespaces=NS) == kind


def test_profile_written_and_pointed_at(tmp_path: Path) -> None:
    env = {"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"}
    path = use_dynamic_reader_memory(env, str(tmp_path))
    assert path is not None and path.parent == tmp_path
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(path)
    assert env["RMW_FASTRTPS_USE_QOS_FROM_XML"] == "1"
    assert path.read_text(encoding="utf-8") == profile_xml("ASYNCHRONOUS")
    env = {"RMW_IMPLEMENTATION": "rmw_fastrtps_dynamic_cpp"}
    assert use_dynamic_reader_memory(env, str(tmp_path)) is not None


@pytest.mark.parametrize("env", [
    {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"},
    *({name: "x"} for name in USER_SETTINGS),
    {"RMW_FASTRTPS_USE_QOS_FROM_XML": "0"},
])
def test_other_rmw_or_user_profile_left_alone(env: dict[str, str], tmp_path: Path) -> None:
    before = dict(env)
    assert use_dynamic_reader_memory(env, str(tmp_path)) is None
    assert env == before
    assert not list(tmp_path.iterdir())


def test_profile_in_the_working_directory_left_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / process_memory.CWD_PROFILE).write_text("<dds/>", encoding="utf-8")
    env: dict[str, str] = {}
    assert use_dynamic_reader_memory(env, str(tmp_path)) is None
    assert env == {}


def test_mmap_threshold_set_unless_the_user_sets_it() -> None:
    assert mmap_large_allocations({}) is True  # glibc
    assert mmap_large_allocations({"MALLOC_MMAP_THRESHOLD_": "65536"}) is False
