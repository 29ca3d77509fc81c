from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from raiden_platform.devices import dm_protocol as dm
from raiden_platform.devices.config import ArmRole
from raiden_platform.devices.sim.demonstration import ButtonPress
from raiden_platform.devices.yam_arm import history_length
from raiden_platform.errors import DeviceError
from tests.fixtures.sim_rig import arm_config, simulated_arms


def _settle(predicate, timeout_s: float = 3.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


@pytest.mark.parametrize("pipelined", [True, False])
def test_follower_tracks_a_command(pipelined: bool) -> None:
    with simulated_arms(arm_config(ArmRole.FOLLOWER, pipelined=pipelined)) as (_sim, (arm,)):
        observation = arm.get_observations()
        assert observation.joint_pos.shape == (6,) and observation.gripper_pos is not None
        assert observation.gripper_pos.shape == (1,) and observation.handle is None
        goal = np.array([0.3, 0.4, 0.5, -0.2, 0.1, 0.6, 0.5])
        arm.command_joint_pos(goal)
        assert _settle(lambda: np.allclose(arm.get_observations().joint_pos, goal[:6], atol=0.02))
        assert arm.get_observations().gripper_pos == pytest.approx([0.5], abs=0.03)
        assert arm.loop_stats().ticks > 10
        assert len(arm.cycle_times_ms()) > 10


def test_commands_are_clipped_to_limits_with_margin() -> None:
    config = arm_config(ArmRole.FOLLOWER)
    with simulated_arms(config) as (_, (arm,)):
        commanded = arm.command_joint_pos(np.array([9.0, -9.0, 0.0, 0.0, 0.0, 0.0, 7.0]))
        assert commanded[0] == pytest.approx(config.joint_upper_rad[0] - config.limit_margin_rad)
        assert commanded[1] == pytest.approx(config.joint_lower_rad[1] + config.limit_margin_rad)
        assert commanded[6] == 1.0


def test_smooth_move_and_home() -> None:
    with simulated_arms(arm_config(ArmRole.FOLLOWER)) as (_, (arm,)):
        goal = np.array([0.5, 0.5, 0.5, 0.3, 0.3, 0.3])
        started = time.monotonic()
        arm.move_to(goal, duration_s=0.5)
        assert 0.45 < time.monotonic() - started < 1.5
        assert np.allclose(arm.commanded()[:6], goal)
        arm.home(duration_s=0.3)
        assert np.allclose(arm.commanded(), [0, 0, 0, 0, 0, 0, 1.0])


def test_leader_reports_the_handle_and_follows_the_person() -> None:
    presses = (ButtonPress("bottom", 0.0, 30.0),)
    with simulated_arms(arm_config(ArmRole.LEADER), buttons=presses) as (_, (arm,)):
        first = arm.get_observations()
        assert first.handle is not None and first.gripper_pos is None
        assert first.handle.bottom_button and not first.handle.top_button
        time.sleep(0.3)
        assert not np.allclose(arm.get_observations().joint_pos, first.joint_pos)
        assert set(first.arrays()) == {"joint_pos", "joint_vel", "joint_eff"}


def test_a_fault_stops_the_arm_with_a_clear_error() -> None:
    with simulated_arms(arm_config(ArmRole.FOLLOWER)) as (sim, (arm,)):
        bus = next(iter(sim.buses.values()))
        bus.motors[3].faults.status = dm.MotorStatus.OVERLOAD
        assert _settle(lambda: arm.error is not None)
        with pytest.raises(DeviceError, match=r"motor 3 on bus .* \(overload\)"):
            arm.get_observations()


def test_a_silent_motor_stops_the_arm() -> None:
    with simulated_arms(arm_config(ArmRole.FOLLOWER)) as (sim, (arm,)):
        next(iter(sim.buses.values())).motors[5].faults.no_reply = True
        assert _settle(lambda: arm.error is not None)
        with pytest.raises(DeviceError, match="did not answer"):
            arm.get_observations()


def test_emergency_stop_disables_every_motor() -> None:
    with simulated_arms(arm_config(ArmRole.FOLLOWER)) as (sim, (arm,)):
        arm.emergency_stop()
        motors = next(iter(sim.buses.values())).motors
        assert not any(m.enabled for m in motors.values())


def test_an_observation_is_dated_by_its_replies_and_found_between_two() -> None:
    with simulated_arms(arm_config(ArmRole.FOLLOWER)) as (_sim, (arm,)):
        arm.command_joint_pos(np.array([0.6, 0.6, 0.6, 0.6, 0.6, 0.6, 0.5]))
        time.sleep(0.1)  # moving: consecutive observations differ
        # Stop cycling (motors left on) so the history cannot move on while it is read.
        arm.stop(disable=False)
        history = list(arm._history)
        latest = arm.get_observations()
        assert history[-1] is latest
        # HISTORY_S of observations at the control rate (9 at this arm's 100 Hz).
        rate_hz = arm.config.control_rate_hz
        assert len(history) == history_length(rate_hz) and (len(history) - 1) / rate_hz >= 0.06
        # On the monotonic clock: dated by its replies, a moment ago.
        assert time.monotonic_ns() - 10**9 < latest.t_ns <= time.monotonic_ns()
        # One a cycle, dated by its replies.
        assert all(b.t_ns < a.t_ns for b, a in itertools.pairwise(history))
        before, after = history[-3], history[-2]
        middle = arm.observation_at((before.t_ns + after.t_ns) // 2)
        assert middle.joint_pos == pytest.approx((before.joint_pos + after.joint_pos) / 2)
        assert arm.observation_at(latest.t_ns + 10**9).t_ns >= latest.t_ns  # never beyond
        oldest = arm.observation_at(0)  # before everything kept: the oldest, as it was
        assert history[0].t_ns <= oldest.t_ns < latest.t_ns
