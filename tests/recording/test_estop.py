"""The operator's soft e-stop (the e key) at each prompt of a session on the simulated rig: the
followers hold where they are, then go home; the session ends; nothing recorded is lost."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from raiden_platform.db.states import Verdict
from raiden_platform.errors import EmergencyStop
from raiden_platform.recording.controls import OperatorControls
from raiden_platform.recording.session import EpisodeOutcome, RecordingSession
from raiden_platform.rig_devices import open_rig
from tests.fixtures.sim_rig_config import small_sim_rig
from tests.recording.test_controls import Keys

HOME = [0, 0, 0, 0, 0, 0, 1.0]


def _session_typing(tmp_path: Path, *keys: tuple[float, str]) -> list[EpisodeOutcome]:
    """Run a session while the operator types each key at its moment (s after the start)."""
    typed = Keys()
    # Should the e key be ignored, q ends the session (after a short verdict wait) and the
    # test fails on its assertions instead of waiting for ever.
    keys = (*keys, (keys[-1][0] + 3.0, "q"))

    def operator() -> None:
        began = time.monotonic()
        for at_s, key in keys:
            time.sleep(max(0.0, at_s - (time.monotonic() - began)))
            typed.typed.put(key)

    config = small_sim_rig()
    with open_rig(config) as devices:
        session = RecordingSession(devices, tmp_path / "data", None, task="pick_cube",
                                   instruction="", teacher="ada")  # fmt: skip
        threading.Thread(target=operator, daemon=True).start()
        outcomes = session.run(OperatorControls(None, typed, verdict_timeout_s=2, poll_s=0.01))
        (follower,) = devices.followers()
        assert follower.error is None
        assert np.allclose(follower.commanded(), HOME)  # went home before its motors went off
        (teleop,) = session.teleops
        assert teleop.went_home  # by the e-stop itself: held first, then homed
    assert isinstance(session.failure, EmergencyStop)
    return outcomes


def test_e_while_recording_stops_the_episode_as_incomplete_and_ends_the_session(
    tmp_path: Path,
) -> None:
    outcomes = _session_typing(tmp_path, (0.0, "\n"), (1.0, "e"), (1.2, "\n"))
    (outcome,) = outcomes  # the Enter typed after the e-stop started nothing
    assert not outcome.complete and outcome.verdict is Verdict.PENDING
    assert outcome.stop_reason == "e-stop: soft e-stop by the operator (the e key)"
    assert outcome.robot_samples > 50  # what was recorded up to the e-stop is kept
    assert outcome.directory.parent.parent.name == "quarantine"


def test_e_at_the_verdict_keeps_the_whole_take_with_its_verdict_pending(tmp_path: Path) -> None:
    outcomes = _session_typing(tmp_path, (0.0, "\n"), (0.8, "\n"), (1.6, "e"))
    (outcome,) = outcomes
    assert outcome.complete and outcome.verdict is Verdict.PENDING
    assert outcome.directory.parent.parent.name == "raw"


def test_e_while_ready_ends_the_session_with_nothing_recorded(tmp_path: Path) -> None:
    outcomes = _session_typing(tmp_path, (0.3, "e"))
    assert outcomes == [] and not (tmp_path / "data" / "raw").exists()
