"""Opening a rig: the motor simulator (for `virtual` or `sim_link` buses), the arms and the
cameras, in that order, and closing them again in reverse, whatever failed in between."""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Collection, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field

from raiden_platform.devices.camera import Camera
from raiden_platform.devices.camera_process import CameraProcess
from raiden_platform.devices.config import ArmRole, CameraConfig, Side
from raiden_platform.devices.dm_bus import DmMotorBus
from raiden_platform.devices.factory import make_camera
from raiden_platform.devices.sim import motor_process as sim_motor_process
from raiden_platform.devices.sim.follower_states import FollowerStates
from raiden_platform.devices.sim.rig import MotorSimulator, RigSimulator
from raiden_platform.devices.yam_arm import YamArm
from raiden_platform.errors import RaidenError
from raiden_platform.recording.teleop import Teleop
from raiden_platform.rig import RigConfig

logger = logging.getLogger(__name__)

# Where in each 10 ms period each loop wakes, so the loops take turns for the GIL instead of
# all waking together: read the leaders, mirror, command the followers, then record.
PHASE_S = {
    (ArmRole.LEADER, Side.LEFT): 0.0, (ArmRole.LEADER, Side.RIGHT): 0.001,
    ("teleop", Side.LEFT): 0.0025, ("teleop", Side.RIGHT): 0.0035,
    (ArmRole.FOLLOWER, Side.LEFT): 0.005, (ArmRole.FOLLOWER, Side.RIGHT): 0.006,
}  # fmt: skip
RECORDER_PHASE_S = 0.008


@dataclass
class RigDevices:
    config: RigConfig
    simulator: MotorSimulator | None
    #: The simulated followers' states the sim cameras draw from (a simulated rig's arms).
    follower_states: FollowerStates | None = None
    arms: dict[str, YamArm] = field(default_factory=dict)
    cameras: dict[str, Camera] = field(default_factory=dict)

    def followers(self) -> list[YamArm]:
        return [self.arms[p.follower.name] for p in self.config.pairs()]

    def handle_buttons(self) -> tuple[bool, bool]:
        """(top, bottom): whether each teaching-handle button is held on any leader, as last
        reported over CAN (the recording controls' button reader)."""
        top = bottom = False
        for arm in self.arms.values():
            if arm.is_leader:
                handle = arm.get_observations().handle
                if handle is not None:
                    top, bottom = top or handle.top_button, bottom or handle.bottom_button
        return top, bottom

    def home_followers(self, skip: Collection[str] = ()) -> None:
        """Take every follower that still runs home, together, before its motors are
        switched off: a DM motor without torque lets its arm fall. Daemon threads: a second
        Ctrl-C meanwhile leaves them to the rig's close, which switches the motors off."""
        movers = [
            threading.Thread(target=self._home, args=(f,), name=f"home-{f.name}", daemon=True)
            for f in self.followers()
            if f.name not in skip and f.is_running
        ]
        for mover in movers:
            mover.start()
        for mover in movers:
            mover.join()

    def _home(self, follower: YamArm) -> None:
        try:
            follower.home(self.config.teleop.home_duration_s)
        except RaidenError as exc:
            logger.warning("could not take %s home: %s", follower.name, exc)

    def teleops(self) -> list[Teleop]:
        settings = self.config.teleop
        return [
            Teleop(
                self.arms[pair.leader.name],
                self.arms[pair.follower.name],
                rate_hz=settings.rate_hz,
                max_step_rad=settings.max_step_rad,
                soft_estop_hold_s=settings.soft_estop_hold_s,
                home_duration_s=settings.home_duration_s,
                phase_s=PHASE_S[("teleop", pair.side)],
            )
            for pair in self.config.pairs()
        ]


SIMULATED_INTERFACES = (sim_motor_process.INTERFACE, "virtual")


def start_motor_simulator(config: RigConfig, states: FollowerStates | None = None
                          ) -> MotorSimulator | None:  # fmt: skip
    """The simulated motors the config's buses ask for, answering; None on a real rig.
    `states`: where the simulated followers publish their joints for the sim cameras."""
    interfaces = {a.interface for a in config.arms}
    seed, latency_s = config.simulation.seed, config.simulation.motor_latency_ms / 1000
    name = states.name if states is not None else None
    if sim_motor_process.INTERFACE in interfaces:
        return sim_motor_process.MotorSimulatorProcess(
            config.arms, seed=seed, latency_s=latency_s, states=name
        ).start()
    if "virtual" in interfaces:
        return RigSimulator(config.arms, seed=seed, latency_s=latency_s, states=name).start()
    return None


def _follower_states(config: RigConfig) -> FollowerStates | None:
    """A block for the simulated followers' states, when the rig simulates a follower."""
    simulated = any(a.role is ArmRole.FOLLOWER and a.interface in SIMULATED_INTERFACES
                    for a in config.arms)  # fmt: skip
    return FollowerStates.create() if simulated else None


def _timed(what: str, began: float) -> str:
    return f"{what} ({time.monotonic() - began:.1f} s)"


@contextmanager
def open_rig(
    config: RigConfig,
    *,
    arms: bool = True,
    cameras: bool = True,
    on_ready: Callable[[str], None] = lambda message: None,
) -> Iterator[RigDevices]:
    """Everything the config names, started; closed on exit even after an error. Cameras in
    their own processes start in parallel, while the motors come up (their child processes
    spend most of a second importing); `on_ready` hears of each device as it answers."""
    began = time.monotonic()
    with ExitStack() as stack:
        devices = RigDevices(config=config, simulator=None)
        states = _follower_states(config) if arms else None
        if states is not None:  # closed last, after everything that reads or writes it
            stack.callback(states.close)
        devices.follower_states = states
        pending: dict[str, Future[Camera]] = {}
        if cameras and config.cameras_in_own_process:
            # As many at once as there are CPUs: more only slows each child's start-up.
            workers = max(1, min(len(config.cameras), os.cpu_count() or 1))
            pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="open-camera")
            stack.callback(_close_cameras, devices, pending, pool)
            states_name = states.name if states is not None else None
            for camera_config in config.cameras:
                pending[camera_config.name] = pool.submit(
                    _open_camera_process, camera_config, config.simulation.seed, states_name
                )
        simulator = start_motor_simulator(config, states)
        if simulator is not None:
            stack.callback(simulator.stop)
            on_ready(_timed("motor simulator up", began))
        devices.simulator = simulator
        if arms:
            for arm_config in sorted(config.arms, key=lambda a: a.role is not ArmRole.LEADER):
                bus = DmMotorBus(
                    arm_config.channel,
                    interface=arm_config.interface,
                    bitrate=arm_config.bitrate,
                    reply_timeout_s=arm_config.reply_timeout_ms / 1000,
                )
                stack.callback(bus.close)
                arm = YamArm(arm_config, bus, phase_s=PHASE_S[(arm_config.role, arm_config.side)])
                arm.start()
                stack.callback(arm.stop)
                devices.arms[arm.name] = arm
                on_ready(_timed(f"arm {arm.name} up", began))
        if pending:
            for name, future in pending.items():
                devices.cameras[name] = future.result()  # the first failure is raised
                on_ready(_timed(f"camera {name} up", began))
        elif cameras:
            pose_source = states.captured_at if states is not None else None
            for camera_config in config.cameras:
                camera = make_camera(camera_config, seed=config.simulation.seed,
                                     pose_source=pose_source)  # fmt: skip
                camera.open()
                stack.callback(camera.close)
                devices.cameras[camera.name] = camera
                on_ready(_timed(f"camera {camera.name} up", began))
        yield devices


def _open_camera_process(config: CameraConfig, seed: int, follower_states: str | None) -> Camera:
    camera = CameraProcess(config, seed=seed, follower_states=follower_states)
    camera.open()  # closes itself if it fails
    return camera


def _close_cameras(devices: RigDevices, pending: dict[str, Future[Camera]],
                   pool: ThreadPoolExecutor) -> None:  # fmt: skip
    """Close every camera that opened (also those a failure elsewhere left unclaimed), in
    parallel: each waits for its child process to finish its file."""
    opened = [f.result() for f in pending.values() if not f.exception()]
    list(pool.map(lambda camera: camera.close(), opened))
    pool.shutdown()
