from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from raiden_platform.devices import dm_protocol as dm
from raiden_platform.devices.config import ArmRole
from raiden_platform.devices.yam_arm import YamArm
from raiden_platform.recording.teleop import Teleop, TeleopMode
from tests.fixtures.sim_rig import arm_config, simulated_arms


def test_follower_mirrors_the_leader() -> None:
    leader_cfg, follower_cfg = arm_config(ArmRole.LEADER), arm_config(ArmRole.FOLLOWER)
    with simulated_arms(leader_cfg, follower_cfg) as (_, (leader, follower)):
        teleop = Teleop(leader, follower, rate_hz=100, max_step_rad=0.05, realtime=False)
        teleop.start()
        time.sleep(1.0)  # catch up from home to the person's pose
        before = teleop.tracking().samples
        time.sleep(2.0)
        teleop.stop()
        assert teleop.error is None
        stats = teleop.loop_stats()
        assert stats.ticks >= 280 and stats.p50_ms == pytest.approx(10.0, abs=0.3)
        tracking = teleop.tracking()
        assert tracking.samples > before
        # After the catch-up, the follower stays within a few centiradians of the leader.
        lead, follow = leader.get_observations(), follower.get_observations()
        assert np.max(np.abs(lead.joint_pos - follow.joint_pos)) < 0.15
        assert tracking.p95_rad < 0.5
        # Trigger pulled = gripper closed; the command follows 1 - trigger.
        assert lead.handle is not None
        assert follower.commanded()[6] == pytest.approx(1 - lead.handle.trigger, abs=0.1)


def test_step_limit_prevents_a_jump() -> None:
    leader_cfg, follower_cfg = arm_config(ArmRole.LEADER), arm_config(ArmRole.FOLLOWER)
    with simulated_arms(leader_cfg, follower_cfg) as (_, (leader, follower)):
        start = follower.commanded()[:6].copy()
        teleop = Teleop(leader, follower, rate_hz=100, max_step_rad=0.01, realtime=False)
        teleop.start()
        time.sleep(0.2)
        teleop.stop()
        moved = np.abs(follower.commanded()[:6] - start)
        assert np.all(moved <= 0.01 * (teleop.loop_stats().ticks + 1) + 1e-9)


@contextmanager
def _mirroring_with_short_estop(seconds: float) -> Iterator[tuple[Teleop, YamArm]]:
    """A pair mirroring for `seconds`, with a 0.3 s e-stop hold and 0.3 s homing."""
    leader_cfg, follower_cfg = arm_config(ArmRole.LEADER), arm_config(ArmRole.FOLLOWER)
    with simulated_arms(leader_cfg, follower_cfg) as (_, (leader, follower)):
        teleop = Teleop(leader, follower, soft_estop_hold_s=0.3, home_duration_s=0.3,
                        realtime=False)  # fmt: skip
        teleop.start()
        time.sleep(seconds)
        yield teleop, follower


def test_soft_estop_holds_then_homes() -> None:
    with _mirroring_with_short_estop(0.5) as (teleop, follower):
        teleop.soft_estop()
        time.sleep(0.15)
        assert teleop.mode is TeleopMode.HOLDING
        held = follower.commanded().copy()
        time.sleep(0.1)
        assert np.allclose(follower.commanded(), held)
        time.sleep(0.8)
        assert teleop.mode is TeleopMode.STOPPED
        assert np.allclose(follower.commanded(), [0, 0, 0, 0, 0, 0, 1.0])
        teleop.stop()


def test_stop_lets_a_soft_estop_hold_and_go_home_first() -> None:
    with _mirroring_with_short_estop(0.3) as (teleop, follower):
        teleop.soft_estop()
        began = time.monotonic()
        teleop.stop()  # the end of a session, right after the e-stop
        assert time.monotonic() - began >= 0.55  # held 0.3 s and homed for 0.3 s
        assert teleop.went_home and not teleop.is_alive
        assert np.allclose(follower.commanded(), [0, 0, 0, 0, 0, 0, 1.0])


def test_hard_estop_switches_the_follower_off() -> None:
    leader_cfg, follower_cfg = arm_config(ArmRole.LEADER), arm_config(ArmRole.FOLLOWER)
    with simulated_arms(leader_cfg, follower_cfg) as (sim, (leader, follower)):
        teleop = Teleop(leader, follower, soft_estop_hold_s=0.1, home_duration_s=1.0,
                        realtime=False)  # fmt: skip
        teleop.start()
        time.sleep(0.2)
        teleop.soft_estop()
        time.sleep(0.4)  # held, and now on its way home
        teleop.hard_estop()  # cuts the homing short
        motors = sim.buses[follower.name].motors
        assert not any(m.enabled for m in motors.values())
        teleop.stop()
        assert not teleop.went_home
        assert not np.allclose(follower.commanded(), [0, 0, 0, 0, 0, 0, 1.0])


def test_a_dying_leader_stops_teleop_and_holds_the_follower() -> None:
    leader_cfg, follower_cfg = arm_config(ArmRole.LEADER), arm_config(ArmRole.FOLLOWER)
    failures: list[BaseException] = []
    with simulated_arms(leader_cfg, follower_cfg) as (sim, (leader, follower)):
        teleop = Teleop(leader, follower, realtime=False, on_failure=failures.append)
        teleop.start()
        time.sleep(0.3)
        sim.buses[leader.name].motors[2].faults.status = dm.MotorStatus.OVER_CURRENT
        deadline = time.monotonic() + 3
        while teleop.is_alive and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not teleop.is_alive and failures and teleop.error is failures[0]
        assert teleop.mode is TeleopMode.HOLDING
        # The follower holds where it was instead of chasing a stale command.
        observed = follower.get_observations().joint_pos
        assert np.allclose(follower.commanded()[:6], observed, atol=0.05)
