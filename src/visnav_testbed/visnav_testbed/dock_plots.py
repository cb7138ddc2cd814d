"""Docking plots from a closed-loop bag (live recording or the offline loop's bag).

Public API::

    read_dock_bag(bag, namespace="/visnav") -> DockTrace
    plot_dock(trace, out_dir, port_position, port_axis, corridor) -> list[Path]

The figures: the trajectory in top (x–y) and side (x–z) views with the docking corridor,
the estimation errors of position and velocity with their 3σ bounds, the commands, and
the controller's states over time.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_testbed.errors import VisnavTestbedError
from visnav_testbed.navmsg import odometry_from_cdr

FloatArray = npt.NDArray[np.float64]

__all__ = ["DockTrace", "plot_dock", "read_dock_bag"]


class DockTrace(NamedTuple):
    """The time series of a docking run (run time in s from the first truth message).

    Attributes:
        t_truth, p_truth, v_truth: (K,), (K, 3) true position (target frame, m) and
            velocity (sensor frame, m/s) from ``truth/odom``.
        t_est, p_est, v_est: the same of the estimator's ``odom``.
        std_p, std_v: (M, 3) 1-sigma of position (target frame) and velocity.
        t_cmd, cmd_linear, cmd_angular: the commands (cmd_accel or cmd_vel).
        t_state, states: the controller's state after each of its status messages.
        t0_ns: the stamp of run time 0, ns.
    """

    t_truth: FloatArray
    p_truth: FloatArray
    v_truth: FloatArray
    t_est: FloatArray
    p_est: FloatArray
    v_est: FloatArray
    std_p: FloatArray
    std_v: FloatArray
    t_cmd: FloatArray
    cmd_linear: FloatArray
    cmd_angular: FloatArray
    t_state: FloatArray
    states: list[str]
    t0_ns: int


def read_dock_bag(bag: str | Path, namespace: str = "/visnav") -> DockTrace:
    """Read the series of :class:`DockTrace` from a closed-loop bag.

    Raises:
        VisnavTestbedError: the bag has no ``truth/odom``.
    """
    from visnav_msgs_py.bag import BagReader
    from visnav_msgs_py.cdr import deserialize

    ns = "/" + namespace.strip("/")
    ns = ns.rstrip("/")
    truth: list[tuple[int, FloatArray, FloatArray]] = []
    est: list[tuple[int, FloatArray, FloatArray, FloatArray, FloatArray]] = []
    cmds: list[tuple[int, FloatArray, FloatArray]] = []
    states: list[tuple[int, str]] = []
    with BagReader(Path(bag)) as reader:
        for m in reader.messages():
            if m.topic in (f"{ns}/truth/odom", f"{ns}/odom"):
                o = odometry_from_cdr(m.data)
                if m.topic.endswith("truth/odom"):
                    truth.append((o.stamp_ns, o.position, o.velocity))
                else:
                    est.append((o.stamp_ns, o.position, o.velocity,
                                np.sqrt(np.diag(o.pose_covariance)[:3]),
                                np.sqrt(np.diag(o.twist_covariance)[:3])))
            elif m.topic == f"{ns}/cmd_accel":
                msg = deserialize(m.data, "geometry_msgs/msg/AccelStamped")
                a = msg.accel
                cmds.append((m.t_ns, np.array([a.linear.x, a.linear.y, a.linear.z]),
                             np.array([a.angular.x, a.angular.y, a.angular.z])))
            elif m.topic == f"{ns}/cmd_vel":
                tw = deserialize(m.data, "geometry_msgs/msg/Twist")
                cmds.append((m.t_ns, np.array([tw.linear.x, tw.linear.y, tw.linear.z]),
                             np.array([tw.angular.x, tw.angular.y, tw.angular.z])))
            elif m.topic == "/diagnostics":
                arr = deserialize(m.data, "diagnostic_msgs/msg/DiagnosticArray")
                for st in arr.status:
                    if st.name.rsplit("/", 1)[-1] == "docking_controller":
                        values = {kv.key: kv.value for kv in st.values}
                        if "state" in values:
                            states.append((m.t_ns, values["state"]))
    if not truth:
        raise VisnavTestbedError(f"{str(bag)!r} has no {ns}/truth/odom")
    t0 = truth[0][0]

    def col(rows: list[tuple[int, ...]], i: int, width: int) -> FloatArray:
        if not rows:
            return np.zeros((0, width)) if width else np.zeros(0)
        return np.array([r[i] for r in rows], dtype=np.float64)

    def times(rows: list[tuple[int, ...]]) -> FloatArray:
        return np.array([(r[0] - t0) * 1e-9 for r in rows], dtype=np.float64)

    return DockTrace(
        times(truth), col(truth, 1, 3), col(truth, 2, 3),  # type: ignore[arg-type]
        times(est), col(est, 1, 3), col(est, 2, 3), col(est, 3, 3), col(est, 4, 3),  # type: ignore[arg-type]
        times(cmds), col(cmds, 1, 3), col(cmds, 2, 3),  # type: ignore[arg-type]
        times(states), [s for _, s in states], t0,  # type: ignore[arg-type]
    )


def _interp(t: FloatArray, tq: FloatArray, y: FloatArray) -> FloatArray:
    return np.column_stack([np.interp(tq, t, y[:, i]) for i in range(y.shape[1])])


def plot_dock(
    trace: DockTrace, out_dir: str | Path, port_position: FloatArray, port_axis: FloatArray,
    corridor: Callable[[float], float], staging_distance: float = 5.0,
) -> list[Path]:
    """Write the docking figures (PNG) into ``out_dir``; returns their paths.

    Args:
        trace: the run's series.
        out_dir: output directory (created).
        port_position: (3,) port point, target frame, m.
        port_axis: (3,) unit axis out of the port.
        corridor: radius (m) of the docking corridor at an axial distance (m).
        staging_distance: length of the corridor drawn, m.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    P = np.asarray(port_position, dtype=np.float64)
    n = np.asarray(port_axis, dtype=np.float64)
    paths: list[Path] = []

    # trajectory, top and side views, with the corridor (drawn in the plane of each view)
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    d = np.linspace(0.0, staging_distance, 50)
    for row, (i, j, name) in enumerate(((0, 1, "top view (x-y)"), (0, 2, "side view (x-z)"))):
        for col_, zoom in enumerate((False, True)):
            ax = axes[row, col_]
            ax.plot(trace.p_truth[:, i], trace.p_truth[:, j], "k-", lw=1.2, label="truth")
            if trace.p_est.size:
                ax.plot(trace.p_est[:, i], trace.p_est[:, j], "C0--", lw=0.8, label="estimate")
            perp = np.zeros(3)
            perp[j] = 1.0
            perp -= (perp @ n) * n
            if np.linalg.norm(perp) > 1e-9:
                perp /= np.linalg.norm(perp)
                r = np.array([corridor(float(x)) for x in d])
                for sign in (1.0, -1.0):
                    edge = P + np.outer(d, n) + sign * np.outer(r, perp)
                    ax.plot(edge[:, i], edge[:, j], "C3-", lw=0.8,
                            label="corridor" if sign > 0 else None)
            ax.plot(P[i], P[j], "C3o", label="port")
            if zoom:
                box = staging_distance * 1.2
                ax.set_xlim(P[i] + min(n[i] * box, 0) - 0.5, P[i] + max(n[i] * box, 0) + 0.5)
                ax.set_ylim(P[j] - box / 3, P[j] + box / 3)
                ax.set_title(f"{name}, last {staging_distance:g} m")
            else:
                ax.set_title(name)
                ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("xyz"[i] + " (m)")
            ax.set_ylabel("xyz"[j] + " (m)")
            ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    paths.append(out / "dock_trajectory.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    # estimation errors with 3-sigma bounds
    if trace.t_est.size and trace.t_truth.size > 1:
        fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
        p_true = _interp(trace.t_truth, trace.t_est, trace.p_truth)
        v_true = _interp(trace.t_truth, trace.t_est, trace.v_truth)
        for k in range(3):
            for row, (err, std, unit, what) in enumerate((
                (trace.p_est[:, k] - p_true[:, k], trace.std_p[:, k], "m", "position"),
                (trace.v_est[:, k] - v_true[:, k], trace.std_v[:, k], "m/s", "velocity"),
            )):
                ax = axes[row, k]
                ax.plot(trace.t_est, err, "C0-", lw=0.7, label="error")
                ax.plot(trace.t_est, 3 * std, "C3-", lw=0.7, label="±3σ")
                ax.plot(trace.t_est, -3 * std, "C3-", lw=0.7)
                lim = float(np.nanpercentile(np.abs(3 * std), 95)) * 1.5 or 1.0
                ax.set_ylim(-lim, lim)
                ax.set_title(f"{what} {'xyz'[k]} ({unit})")
                ax.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        for ax in axes[1]:
            ax.set_xlabel("run time (s)")
        fig.tight_layout()
        paths.append(out / "dock_errors.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    # commands and controller states
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    if trace.t_cmd.size:
        for k in range(3):
            axes[0].plot(trace.t_cmd, trace.cmd_linear[:, k], lw=0.8, label="xyz"[k])
            axes[1].plot(trace.t_cmd, trace.cmd_angular[:, k], lw=0.8, label="xyz"[k])
    axes[0].set_ylabel("linear command (body)")
    axes[1].set_ylabel("angular command (body)")
    for ax in axes[:2]:
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(True, alpha=0.3)
    if trace.states:
        names = list(dict.fromkeys(trace.states))
        axes[2].step(trace.t_state, [names.index(s) for s in trace.states], where="post")
        axes[2].set_yticks(range(len(names)), names)
    axes[2].set_ylabel("controller state")
    axes[2].set_xlabel("run time (s)")
    axes[2].grid(True, alpha=0.3)
    fig.tight_layout()
    paths.append(out / "dock_commands_states.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
