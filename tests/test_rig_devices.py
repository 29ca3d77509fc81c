"""RigDevices.home_followers: every follower that still runs goes home, together; one whose
control thread has stopped is left where it is (nothing would reach its motors)."""

from __future__ import annotations

import numpy as np

from raiden_platform.devices.config import Side
from raiden_platform.rig_devices import open_rig
from tests.fixtures.sim_rig_config import small_sim_rig

HOME = [0, 0, 0, 0, 0, 0, 1.0]


def test_followers_that_run_go_home_and_a_stopped_one_is_left() -> None:
    with open_rig(small_sim_rig(sides=(Side.LEFT, Side.RIGHT)), cameras=False) as devices:
        left, right = devices.followers()
        away = np.array([0.3, -0.2, 0.4, 0.1, -0.1, 0.2, 0.5])
        for follower in (left, right):
            follower.command_joint_pos(away)
        right.stop(disable=False)  # its control thread is gone, as after a bus failure
        where_right_was = right.commanded()
        devices.home_followers()
        assert np.allclose(left.commanded(), HOME)
        assert np.allclose(right.commanded(), where_right_was)
