"""Tests of the node command-line conventions."""

from __future__ import annotations

from visnav_msgs_py.node_cli import ParamDoc, own_arguments, usage_text, wants_help


def test_arguments_after_ros_args_belong_to_rclpy() -> None:
    argv = ["estimator_node", "--x", "--ros-args", "-p", "mode:=ekf", "--help"]
    assert own_arguments(argv) == ["--x"]
    assert not wants_help(argv)


def test_help_before_ros_args() -> None:
    assert wants_help(["n", "--help"])
    assert wants_help(["n", "-h", "--ros-args", "-p", "a:=1"])
    assert not wants_help(["n"])


def test_usage_lists_parameters_with_defaults() -> None:
    text = usage_text("estimator_node", "Estimates pose.", {
        "mode": ParamDoc("ekf_imu", "glsdc | ekf | ekf_imu"),
        "default_sigma": ParamDoc(2e-3, "rad"),
    })
    assert text.startswith("usage: estimator_node [--help] [--ros-args")
    assert "  mode           glsdc | ekf | ekf_imu (default: 'ekf_imu')" in text
    assert "default_sigma  rad (default: 0.002)" in text
