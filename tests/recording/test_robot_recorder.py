from __future__ import annotations

from pathlib import Path

from raiden_platform.recording.joint_stream import JointStream
from raiden_platform.recording.robot_recorder import RobotRecorder


def test_a_clock_reading_that_steps_back_is_stamped_after_the_previous(tmp_path: Path) -> None:
    readings = iter([10, 20, 19, 20, 25, *[30] * 1000])
    stream = JointStream(tmp_path / "chunks")
    recorder = RobotRecorder({}, lambda: next(readings), stream, realtime=False)
    stamps = [recorder.sample()[0] for _ in range(5)]
    stream.close()
    assert stamps == [10, 20, 21, 22, 25]  # strictly increasing, as conversion needs
    assert recorder.clock_steps_back == 2 and recorder.largest_step_back_ns == 1
    recorder.start()  # no arms: the loop samples nothing but the (now exhausted) clock
    timing = recorder.stop()
    assert timing.clock_steps_back >= 2 and timing.largest_step_back_ms == 0.0
