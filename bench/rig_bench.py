"""The full simulated rig under load: teleop and robot recording timing while three cameras
record, with CPU split by part (motor simulator, drivers, teleop, recorder, cameras, SDK).

Runs one recording episode of --duration seconds on config/rig.sim.toml (two leaders, two
followers, three simulated cameras at 640x480@30 recorded by pyrealsense2's recorder) into a
temporary data dir, without a database, and prints:
- teleop per side: period p50/p99, jitter p99 (target <= 2 ms), missed deadlines (target 0);
- the robot recorder: rate (target 100 Hz +- 0.5 %), jitter p99, missed deadlines;
- each arm's CAN cycle (all motors' round trips plus the handle) per tick;
- camera frames recorded vs expected, and frames lost;
- CPU per part, from each thread's /proc counters, and the motor simulator's own process;
- with --probe, which late teleop periods span a moment when a CPU itself stalled, as seen
  by bench/stall_probe.c (a C thread per CPU, pinned, on SCHED_FIFO, in its own process);
- the camera processes' CPU (each camera runs in its own process), and, before the episode,
  the render cost per frame of the geometric and the planar scene for every sim camera,
  side by side in this process (`--scene` picks which one the episode records).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from raiden_platform.devices.config import SimCameraConfig
from raiden_platform.devices.sim.camera import HORIZONTAL_FOV_DEG
from raiden_platform.optics import Intrinsics
from raiden_platform.pacing import host_steal_s, prepare_for_control_loops
from raiden_platform.recording.controls import ScriptedControls
from raiden_platform.recording.session import RecordingSession
from raiden_platform.rig import RigConfig, load_rig
from raiden_platform.rig_devices import open_rig

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
PARTS = {
    "sim-bus-": "motor simulator",
    "arm-": "arm drivers",
    "teleop-": "teleop",
    "robot-recorder": "robot recorder",
    "joint-stream": "robot recorder",
    "sim-camera-": "sim cameras (render + push)",
    "camera-": "camera grab loops",
}


def proc_cpu_s(stat: Path) -> float:
    """User + system CPU seconds from a /proc `stat` file (a process's or a thread's); 0 if
    it has gone."""
    try:
        fields = stat.read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def thread_cpu_s(native_id: int) -> float:
    return proc_cpu_s(Path(f"/proc/self/task/{native_id}/stat"))


class CpuByPart:
    """Samples every Python thread's CPU counter while it lives, grouped by name prefix."""

    def __init__(self) -> None:
        self.last: dict[int, tuple[str, float]] = {}
        self.steal: list[tuple[int, float]] = []  # (monotonic ns, host_steal_s()) per sample
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-cpu", daemon=True)

    def _run(self) -> None:
        self.steal.append((time.monotonic_ns(), host_steal_s() or 0.0))
        while not self._stop.wait(0.5):  # seldom: the sampler itself takes the GIL
            self.steal.append((time.monotonic_ns(), host_steal_s() or 0.0))
            for thread in threading.enumerate():
                if thread.native_id is not None:
                    self.last[thread.native_id] = (thread.name, thread_cpu_s(thread.native_id))

    def __enter__(self) -> CpuByPart:
        self._start = time.process_time()
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()
        self.total = time.process_time() - self._start

    def by_part(self) -> dict[str, float]:
        parts: dict[str, float] = {}
        for name, cpu in self.last.values():
            part = next((p for prefix, p in PARTS.items() if name.startswith(prefix)), None)
            if part is not None:
                parts[part] = parts.get(part, 0.0) + cpu
        parts["SDK native threads + main"] = self.total - sum(parts.values())
        return parts


class StallProbe:
    """bench/stall_probe.c, built with gcc and run on SCHED_FIFO (when allowed) beside the rig:
    the moments when the machine itself stalled."""

    def __init__(self, seconds: float, workdir: Path) -> None:
        binary = workdir / "stall_probe"
        source = Path(__file__).with_name("stall_probe.c")
        subprocess.run(["gcc", "-O2", "-pthread", "-o", str(binary), str(source)], check=True)
        command = [str(binary), str(seconds), "3"]
        if shutil.which("chrt") and subprocess.run(["chrt", "-f", "70", "true"]).returncode == 0:
            command = ["chrt", "-f", "70", *command]
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)

    def stalls(self) -> list[tuple[int, int, float]]:
        """(cpu, monotonic ns at the late wake-up, ms late) for each wake-up over 3 ms late."""
        self.process.terminate()
        out, _ = self.process.communicate(timeout=10)
        rows = (line.split() for line in out.splitlines())
        return [(int(cpu), int(t), float(ms)) for cpu, t, ms in rows]


def coinciding(late: list[tuple[int, float]], stalls: list[tuple[int, int, float]]) -> int:
    """How many late periods contain a stall of some CPU (the period's span, +- 2 ms)."""
    slack = 2_000_000
    return sum(
        any(end - round(ms * 1e6) - slack <= t <= end + slack for _, t, _ in stalls)
        for end, ms in late
    )


def in_steal(late: list[tuple[int, float]], steal: list[tuple[int, float]]) -> int:
    """How many late periods end in a sampling interval (0.5 s) in which the hypervisor took
    CPU time; coarse, a cross-check on the probe that needs no real-time priority."""
    times = np.array([t for t, _ in steal])
    stolen = np.diff(np.array([s for _, s in steal]))
    found = 0
    for end, _ in late:
        i = int(np.searchsorted(times, end)) - 1
        found += int(0 <= i < len(stolen) and stolen[i] > 0)
    return found


def render_cost(config: RigConfig, frames: int = 90) -> dict[str, dict[str, float]]:
    """CPU ms per frame of each sim camera's renderer, geometric and planar alternating, with
    the followers moving as in a demonstration."""
    from raiden_platform.devices.sim.rig_scene import make_geometric_scene
    from raiden_platform.devices.sim.scene import ArmScene, default_pose

    out: dict[str, dict[str, float]] = {}
    for camera in config.cameras:
        if not isinstance(camera, SimCameraConfig):
            continue
        focal = camera.width / (2 * math.tan(math.radians(HORIZONTAL_FOV_DEG) / 2))
        intrinsics = Intrinsics(camera.width, camera.height, focal, focal, camera.width / 2,
                                camera.height / 2)  # fmt: skip
        renderers = {
            "geometric": make_geometric_scene(intrinsics, name=camera.name,
                                              role=camera.role.value,
                                              upside_down=camera.upside_down,
                                              world_seed=config.simulation.seed,
                                              sensor_noise=camera.sensor_noise),
            "planar": ArmScene(camera.width, camera.height, 0, camera.sensor_noise),
        }  # fmt: skip
        spent = dict.fromkeys(renderers, 0.0)
        working = np.tile(np.array([0.0, 1.2, 1.0, 0.0, 0.0, 0.0, 0.0]), 2)
        for i in range(frames):
            joints = working + 0.3 * default_pose(i / 30)
            for name, renderer in renderers.items():
                start = time.thread_time()
                renderer.render(joints)
                spent[name] += time.thread_time() - start
        out[camera.name] = {name: 1000 * s / frames for name, s in spent.items()}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--rig", type=Path, default=Path("config/rig.sim.toml"))
    parser.add_argument("--out", type=Path, default=Path("bench/results/rig_bench.json"))
    parser.add_argument(
        "--probe", action="store_true", help="run bench/stall_probe.c beside it (needs gcc)"
    )
    parser.add_argument(
        "--scene",
        choices=["geometric", "planar"],
        default=None,
        help="the sim cameras' scene for the episode (default: the rig's)",
    )
    args = parser.parse_args()
    config = load_rig(args.rig)
    if args.scene is not None:
        cameras = tuple(
            c.model_copy(update={"scene": args.scene}) if isinstance(c, SimCameraConfig) else c
            for c in config.cameras
        )
        config = config.model_copy(update={"cameras": cameras})
    renders = render_cost(config)
    with tempfile.TemporaryDirectory() as data_dir, CpuByPart() as cpu:
        probe = StallProbe(args.duration + 60, Path(data_dir)) if args.probe else None
        began = time.monotonic()
        with open_rig(config) as devices:
            prepare_for_control_loops()
            session = RecordingSession(devices, Path(data_dir), None, task="bench",
                                       instruction="", teacher="bench")  # fmt: skip
            (outcome,) = session.run(ScriptedControls(1, args.duration))
            teleops = [(t.follower.name, t.loop_stats(), t.tracking()) for t in session.teleops]
            late = {t.follower.name: t.late_periods() for t in session.teleops}
            cycles = {name: arm.cycle_times_ms() for name, arm in devices.arms.items()}
            simulator = devices.simulator
            own_process_sim_s = (
                simulator.cpu_s() if simulator and not simulator.in_this_process else None
            )
            metadata = json.loads((outcome.directory / "metadata.json").read_text())
            camera_cpu_s = {}
            for name, camera in devices.cameras.items():
                pid = getattr(getattr(camera, "_child", None), "pid", None)
                if pid is not None:  # a CameraProcess: its child's CPU, read before it closes
                    camera_cpu_s[name] = proc_cpu_s(Path(f"/proc/{pid}/stat"))
        wall = time.monotonic() - began
    loop = metadata["robot_loop"]
    stamps_rate = outcome.robot_samples / metadata["duration_s"]
    result: dict[str, Any] = {
        "duration_s": metadata["duration_s"], "wall_s": wall,
        "teleop": {name: {**stats.to_json(), "tracking_mean_rad": tracking.mean_rad}
                   for name, stats, tracking in teleops},
        "robot_recorder": {**loop, "rate_hz_measured": stamps_rate},
        "can_cycle_ms": {name: {"p50": float(np.percentile(c, 50)),
                                "p99": float(np.percentile(c, 99))} for name, c in cycles.items()},
        "camera_frames": metadata["camera_frames"], "grab_errors": metadata["grab_errors"],
        "cpu_s": cpu.by_part(), "cpu_total_s": cpu.total,
        "simulator_process_cpu_s": own_process_sim_s,
        "camera_process_cpu_s": camera_cpu_s, "render_ms_per_frame": renders,
        "scene": args.scene or "as configured",
        "teleop_late_periods": late,
        "steal_s": cpu.steal[-1][1] - cpu.steal[0][1],
        "late_periods_in_steal": {name: in_steal(p, cpu.steal) for name, p in late.items()},
    }  # fmt: skip
    if probe is not None:
        stalls = probe.stalls()
        result["machine_stalls"] = stalls
        result["late_periods_in_machine_stalls"] = {
            name: coinciding(periods, stalls) for name, periods in late.items()
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(
        f"\n{metadata['duration_s']:.1f} s episode on {config.name}: "
        f"{len(config.arms)} arms, {len(config.cameras)} cameras\n"
    )
    print("| loop | period p50 ms | p99 ms | jitter p99 ms | missed | target |")
    print("|---|---|---|---|---|---|")
    for name, stats, _ in teleops:
        print(
            f"| teleop {name} | {stats.p50_ms:.2f} | {stats.p99_ms:.2f} | "
            f"{stats.jitter_p99_ms:.2f} | {stats.missed_deadlines} | jitter <= 2 ms, 0 missed |"
        )
    print(
        f"| robot recorder | {loop['period_p50_ms']:.2f} | {loop['period_p99_ms']:.2f} | "
        f"{loop['period_p99_ms'] - 10:.2f} | {loop['missed_deadlines']} | 100 Hz +- 0.5 % "
        f"(measured {stamps_rate:.2f} Hz) |"
    )
    print("\n| arm | CAN cycle p50 ms | p99 ms |\n|---|---|---|")
    for name, c in result["can_cycle_ms"].items():
        print(f"| {name} | {c['p50']:.2f} | {c['p99']:.2f} |")
    expected = metadata["duration_s"] * 30
    print(
        f"\ncamera frames (about {expected:.0f} expected each): {metadata['camera_frames']}, "
        f"grab errors {metadata['grab_errors']}"
    )
    print("\n| part | CPU s | share of one core |\n|---|---|---|")
    for part, seconds in sorted(result["cpu_s"].items(), key=lambda kv: -kv[1]):
        print(f"| {part} | {seconds:.1f} | {seconds / wall:.0%} |")
    print(f"| all of the recording process | {cpu.total:.1f} | {cpu.total / wall:.0%} |")
    if own_process_sim_s is not None:
        print(f"| motor simulator, own process | {own_process_sim_s:.1f} | "
              f"{own_process_sim_s / wall:.0%} |")  # fmt: skip
    for name, seconds in camera_cpu_s.items():
        print(f"| camera {name}, own process | {seconds:.1f} | {seconds / wall:.0%} |")
    print("\n| camera | geometric render ms/frame | planar ms/frame | ratio |\n|---|---|---|---|")
    for name, cost in renders.items():
        print(f"| {name} | {cost['geometric']:.2f} | {cost['planar']:.2f} | "
              f"{cost['geometric'] / cost['planar']:.1f}x |")  # fmt: skip
    print(f"\nteleop periods over 15 ms (monotonic ns, ms): {late}")
    print(
        f"CPU time taken by the hypervisor (steal): {result['steal_s']:.2f} s; late teleop "
        f"periods in a 0.5 s interval with steal: {result['late_periods_in_steal']}"
    )
    if probe is not None:
        worst = max((ms for _, _, ms in result["machine_stalls"]), default=0.0)
        print(
            f"CPU stalls (a C SCHED_FIFO thread per CPU woken over 3 ms late): "
            f"{len(result['machine_stalls'])}, worst {worst:.1f} ms; late teleop periods "
            f"spanning one: {result['late_periods_in_machine_stalls']}"
        )


if __name__ == "__main__":
    main()
