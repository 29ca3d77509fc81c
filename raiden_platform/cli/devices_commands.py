"""`raiden devices` and `raiden teleop`: what the rig config names, and a teleoperation run."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from raiden_platform.cli.output import info, stdout, table
from raiden_platform.devices.config import PedalConfig
from raiden_platform.devices.probe import probe_arm, probe_camera, probe_pedal
from raiden_platform.pacing import host_steal_s, prepare_for_control_loops, steal_since
from raiden_platform.rig import DEFAULT_RIG_FILE, load_rig, resolve_rig_file
from raiden_platform.rig_devices import open_rig, start_motor_simulator

RigOption = Annotated[
    Path, typer.Option("--rig", "-r", help="Rig config (TOML).", show_default=True)
]


def _pedal_row(pedal: PedalConfig | None) -> tuple[str, str, str, str, str]:
    """The foot pedal's line: what the rig says it is and, if enabled, whether it opens."""
    if pedal is None:
        return ("none", "-", "-", "-", "no [pedal] table in the rig config: start, stop "
                "and verdicts come from the handle buttons and keys")  # fmt: skip
    keys = f"{pedal.left_code}/{pedal.middle_code}/{pedal.right_code}"
    required = "yes" if pedal.required else "no"
    kind = f"input device named like {pedal.name!r}"
    if not pedal.enabled:
        return (kind, keys, required, "-", "disabled in the rig config (enabled = false)")
    probe = probe_pedal(pedal)
    detail = probe.detail if probe.reachable or pedal.required else (
        f"{probe.detail} (optional: recording goes on without it)")  # fmt: skip
    return (kind, keys, required, "yes" if probe.reachable else "NO", detail)


def devices_command(ctx: typer.Context, rig: RigOption = DEFAULT_RIG_FILE) -> None:
    """List the arms, cameras and foot pedal the rig config names, and whether each answers.
    Exits 1 if an arm, a camera or a required pedal does not."""
    config = load_rig(resolve_rig_file(rig))
    simulator = start_motor_simulator(config)
    try:
        arm_rows = []
        for arm in config.arms:
            probe = probe_arm(arm)
            counts = Counter(m.value for m in arm.joint_motors)
            motors = " ".join(f"{n}x{model}" for model, n in counts.items())
            if arm.gripper_motor:
                motors += f", gripper {arm.gripper_motor.value}"
            arm_rows.append((arm.name, arm.role.value, arm.side.value,
                             f"{arm.interface}:{arm.channel}", motors,
                             "yes" if probe.reachable else "NO", probe.detail))  # fmt: skip
    finally:
        if simulator is not None:
            simulator.stop()
    stdout.print(table(f"Arms of rig {config.name!r} ({rig})",
                       ["arm", "role", "side", "bus", "motors", "reachable", "message"],
                       arm_rows))  # fmt: skip
    camera_rows = []
    for camera in config.cameras:
        probe = probe_camera(camera)
        reference = " (reference clock)" if camera.name == config.reference_camera else ""
        camera_rows.append((camera.name + reference, camera.type, camera.role.value,
                            camera.serial, f"{camera.width}x{camera.height}@{camera.fps}",
                            "yes" if camera.upside_down else "no",
                            "yes" if probe.reachable else "NO", probe.detail))  # fmt: skip
    stdout.print(table("Cameras", ["camera", "type", "role", "serial", "mode", "upside down",
                                   "reachable", "message"], camera_rows))  # fmt: skip
    pedal_row = _pedal_row(config.pedal)
    stdout.print(table("Foot pedal", ["pedal", "keys left/middle/right", "required",
                                      "reachable", "message"], [pedal_row]))  # fmt: skip
    # An optional pedal that is missing is what `raiden record` tolerates with a warning, so
    # it does not fail the check either; a required one does.
    unreachable = (sum(row[5] == "NO" for row in arm_rows)
                   + sum(row[6] == "NO" for row in camera_rows)
                   + (config.pedal is not None and config.pedal.required
                      and pedal_row[3] == "NO"))  # fmt: skip
    if unreachable:
        raise typer.Exit(1)


def teleop_command(
    ctx: typer.Context,
    rig: RigOption = DEFAULT_RIG_FILE,
    duration: Annotated[
        float, typer.Option("--duration", "-d", min=0.5, help="Seconds of teleoperation.")
    ] = 10.0,
) -> None:
    """Mirror each leader onto its follower for a while, then report timing and tracking."""
    config = load_rig(resolve_rig_file(rig))
    cpu_start, wall_start = time.process_time(), time.monotonic()
    steal_start = host_steal_s()
    with open_rig(config, cameras=False) as devices:
        prepare_for_control_loops()
        teleops = devices.teleops()
        for teleop in teleops:
            teleop.start()
        try:
            with Progress(TextColumn("teleop"), BarColumn(), TimeRemainingColumn(),
                          console=stdout, transient=True) as progress:  # fmt: skip
                task = progress.add_task("teleop", total=duration)
                began = time.monotonic()
                while (elapsed := time.monotonic() - began) < duration:
                    if any(t.error for t in teleops):
                        break
                    progress.update(task, completed=elapsed)
                    time.sleep(0.1)
        except KeyboardInterrupt:
            info("interrupted: stopping")
        finally:
            for teleop in teleops:
                teleop.stop()
        cpu_s, wall_s = time.process_time() - cpu_start, time.monotonic() - wall_start
        stolen_s = steal_since(steal_start)
        simulator = devices.simulator
        sim_cpu_s = simulator.cpu_s() if simulator else 0.0
        devices.home_followers()  # after the measurement; their motors go off next
        # A simulator in this process is part of this process's CPU time; one in its own
        # process is not.
        in_here = simulator is not None and simulator.in_this_process
        drivers_cpu_s = cpu_s - sim_cpu_s if in_here else cpu_s
        total_cpu_s = cpu_s if in_here else cpu_s + sim_cpu_s
        rows = []
        for teleop in teleops:
            loop, tracking = teleop.loop_stats(), teleop.tracking()
            rows.append((teleop.follower.name, loop.ticks, f"{loop.p50_ms:.2f}",
                         f"{loop.p99_ms:.2f}", f"{loop.jitter_p99_ms:.2f}", loop.missed_deadlines,
                         f"{tracking.mean_rad:.3f}", f"{tracking.p95_rad:.3f}",
                         teleop.scheduling, str(teleop.error or "-")))  # fmt: skip
        arm_rows = []
        for arm in devices.arms.values():
            cycles = arm.cycle_times_ms()
            arm_rows.append((arm.name, f"{arm.config.control_rate_hz:.0f}",
                             f"{np.percentile(cycles, 50):.2f}", f"{np.percentile(cycles, 99):.2f}",
                             arm.bus.timeouts, arm.bus.unstamped_replies))  # fmt: skip
    stdout.print(table("Teleoperation", ["follower", "ticks", "period p50 ms", "p99 ms",
                                         "jitter p99 ms", "missed", "tracking mean rad",
                                         "p95 rad", "scheduling", "error"], rows))  # fmt: skip
    stdout.print(table("CAN buses", ["arm", "rate Hz", "cycle p50 ms", "cycle p99 ms",
                                     "timeouts", "unstamped replies"], arm_rows))  # fmt: skip
    info(
        f"CPU: {total_cpu_s / wall_s:.0%} of one core in all; the motor simulator "
        f"{sim_cpu_s / wall_s:.0%}, drivers and teleop {drivers_cpu_s / wall_s:.0%}"
    )
    if stolen_s and any(t.loop_stats().missed_deadlines for t in teleops):
        info(f"the hypervisor took {stolen_s:.2f} s of CPU from this machine meanwhile (steal "
             "time): a loop on a CPU the host held could not keep its deadline")  # fmt: skip
    if any(t.error for t in teleops):
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("devices")(devices_command)
    app.command("teleop")(teleop_command)
