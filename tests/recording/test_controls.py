"""OperatorControls: the foot pedal, where a press is the matching button or key (the real
reader on a fake input device, tests/fakes/input_device.py), and the leader handle's buttons,
pressed by the simulated person on the simulated rig (scripted or on demand) and read over
CAN by the real driver."""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from raiden_platform.db.states import Verdict
from raiden_platform.devices.camera import RecordingSummary
from raiden_platform.devices.config import ArmRole
from raiden_platform.devices.foot_pedal import Pedal
from raiden_platform.devices.sim.demonstration import ButtonPress
from raiden_platform.devices.yam_arm import YamArm
from raiden_platform.recording import session as session_module
from raiden_platform.recording.controls import OperatorControls, attach_pedal
from raiden_platform.recording.session import RecordingSession
from raiden_platform.rig_devices import open_rig
from tests.fakes.input_device import KEY_A, KEY_B, KEY_C, FakeInputDevices
from tests.fixtures.sim_rig import arm_config, simulated_arms
from tests.fixtures.sim_rig_config import small_sim_rig


@pytest.fixture
def devices(tmp_path: Path) -> Iterator[FakeInputDevices]:
    fake = FakeInputDevices(tmp_path / "input")
    yield fake
    fake.unplug()


class Keys:
    """A terminal whose keys the test types: `KeyReader` semantics (one key within the
    timeout, or None)."""

    def __init__(self) -> None:
        self.typed: queue.Queue[str] = queue.Queue()

    def __call__(self, timeout_s: float) -> str | None:
        try:
            return self.typed.get(timeout=timeout_s)
        except queue.Empty:
            return None


class Operator:
    """Acts on each prompt, as a person at the rig would: `script` maps a prompt's first word
    to what to do, one entry per occurrence."""

    def __init__(self, script: dict[str, list[object]]) -> None:
        self.script = script
        self.prompts: list[str] = []

    def __call__(self, message: str) -> None:
        self.prompts.append(message)
        actions = self.script.get(message.split(":")[0], [])
        if actions:
            action = actions.pop(0)
            assert callable(action)
            # Later, from another thread: the controls start waiting after the prompt.
            threading.Timer(0.2, action).start()


def _watchdog(action: object, after_s: float = 20.0) -> threading.Timer:
    """Ends a wait that a regression would make endless, so the test fails instead of hanging."""
    assert callable(action)
    timer = threading.Timer(after_s, action)
    timer.daemon = True
    timer.start()
    return timer


def _in_thread(target: object) -> tuple[threading.Thread, list[object]]:
    result: list[object] = []
    assert callable(target)
    thread = threading.Thread(target=lambda: result.append(target()), daemon=True)
    thread.start()
    return thread, result


def test_left_then_middle_pedal_records_one_successful_episode(
    devices: FakeInputDevices, tmp_path: Path
) -> None:
    """Through the real pedal reader and a recording session on the simulated rig: left
    starts, middle stops the episode and gives it `success` without asking."""
    keys = Keys()
    operator = Operator({
        "ready": [lambda: devices.press(KEY_A), lambda: keys.typed.put("q")],
        "recording": [lambda: devices.press(KEY_B)],
    })  # fmt: skip
    controls = OperatorControls(None, keys, on_prompt=operator)
    with open_rig(small_sim_rig()) as rig, attach_pedal(controls, devices.config()) as pedal:
        assert pedal is not None
        session = RecordingSession(rig, tmp_path / "data", None, task="pick_cube",
                                   instruction="pick it", teacher="ada")  # fmt: skip
        watchdog = _watchdog(lambda: session._fail(TimeoutError("the pedal did not drive it")))
        outcomes = session.run(controls)
        watchdog.cancel()
    assert session.failure is None
    assert [(o.index, o.complete, o.verdict) for o in outcomes] == [(0, True, Verdict.SUCCESS)]
    assert outcomes[0].robot_samples > 5  # it really recorded between the two presses
    metadata = json.loads((outcomes[0].directory / "metadata.json").read_text())
    assert metadata["verdict"] == "success"
    assert controls.quit_requested
    first_words = [p.split(":")[0] for p in operator.prompts]
    assert first_words == ["foot pedal ready", "ready", "recording", "verdict", "ready"]
    assert "left pedal" in operator.prompts[1] and "middle pedal" in operator.prompts[2]
    assert "given by the middle pedal" in operator.prompts[3]
    assert controls.pedal is None  # detached on exit


def test_left_stops_and_the_verdict_comes_from_the_pedal(devices: FakeInputDevices) -> None:
    operator = Operator({
        "ready": [lambda: devices.press(KEY_A)],
        "recording": [lambda: devices.press(KEY_A)],
        "verdict": [lambda: devices.press(KEY_C)],
    })  # fmt: skip
    controls = OperatorControls(None, None, on_prompt=operator)
    abort = threading.Event()
    _watchdog(abort.set)
    with attach_pedal(controls, devices.config()):
        assert controls.wait_start(abort)
        controls.wait_stop(abort)
        assert controls.verdict() is Verdict.FAILURE
    assert "right pedal" in operator.prompts[-1]


def test_right_pedal_while_recording_stops_as_failure(devices: FakeInputDevices) -> None:
    controls = OperatorControls(None, Keys(), on_prompt=Operator({
        "recording": [lambda: devices.press(KEY_C)]}))  # fmt: skip
    abort = threading.Event()
    _watchdog(abort.set)
    with attach_pedal(controls, devices.config()):
        controls.wait_stop(abort)
        assert not abort.is_set()
        assert controls.verdict() is Verdict.FAILURE


def test_presses_made_before_ready_do_not_start_an_episode() -> None:
    controls = OperatorControls(None, None, poll_s=0.01)
    controls.press_pedal(Pedal.LEFT)  # e.g. while the last episode was being saved
    abort = threading.Event()
    threading.Timer(0.3, abort.set).start()
    assert controls.wait_start(abort) is False and not controls.quit_requested


def test_middle_and_right_do_not_start(devices: FakeInputDevices) -> None:
    controls = OperatorControls(None, None, poll_s=0.01)
    abort = threading.Event()
    _watchdog(abort.set)
    with attach_pedal(controls, devices.config()):
        thread, result = _in_thread(lambda: controls.wait_start(abort))
        time.sleep(0.2)
        devices.press(KEY_B)
        devices.press(KEY_C)
        time.sleep(0.3)
        assert thread.is_alive()
        devices.press(KEY_A)
        thread.join(timeout=5)
    assert result == [True]


def test_buttons_and_keys_still_work_beside_the_pedal(devices: FakeInputDevices) -> None:
    held = [(False, False)]
    keys = Keys()
    controls = OperatorControls(lambda: held[0], keys, poll_s=0.01)
    abort = threading.Event()
    _watchdog(abort.set)
    with attach_pedal(controls, devices.config()):
        held[0] = (True, False)  # top button pressed
        assert controls.wait_start(abort)
        keys.typed.put("\n")
        controls.wait_stop(abort)
        keys.typed.put("s")
        assert controls.verdict() is Verdict.SUCCESS


def test_without_a_terminal_a_press_answers_at_once(devices: FakeInputDevices) -> None:
    """No keys: the controls wait on the pedal's queue rather than sleeping in slices."""
    controls = OperatorControls(None, None, poll_s=2.0)
    abort = threading.Event()
    _watchdog(abort.set)
    with attach_pedal(controls, devices.config()):
        thread, result = _in_thread(lambda: controls.wait_start(abort))
        time.sleep(0.1)
        pressed = time.monotonic()
        devices.press(KEY_A)
        thread.join(timeout=5)
        assert result == [True] and time.monotonic() - pressed < 1.0


def test_an_unplugged_pedal_leaves_the_prompts(devices: FakeInputDevices) -> None:
    operator = Operator({})
    controls = OperatorControls(None, None, poll_s=0.01, on_prompt=operator)
    abort = threading.Event()
    abort.set()
    with attach_pedal(controls, devices.config()) as pedal:
        assert pedal is not None
        controls.wait_start(abort)
        assert "left pedal" in operator.prompts[-1]
        devices.unplug()
        deadline = time.monotonic() + 5
        while pedal.is_running and time.monotonic() < deadline:
            time.sleep(0.01)
        controls.wait_start(abort)
        assert "pedal" not in operator.prompts[-1]
        assert operator.prompts[-1].startswith("ready: start an episode with the top button")


def test_no_pedal_table_means_no_pedal() -> None:
    operator = Operator({})
    controls = OperatorControls(None, None, on_prompt=operator)
    with attach_pedal(controls, None) as pedal:
        assert pedal is None and controls.pedal is None
    assert operator.prompts == []


def test_bottom_button_while_recording_stops_the_episode_as_failure(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On the simulated rig, the simulated person presses the handle's top button to start
    and the bottom one to stop: the episode ends complete, robot data and cameras stop before
    the verdict, and the verdict is `failure` at once, with no verdict wait."""
    keys = Keys()
    order: list[str] = []
    real_stop = session_module.RobotRecorder.stop

    def recorder_stop(self: session_module.RobotRecorder) -> object:
        order.append("robot data stopped")
        return real_stop(self)

    monkeypatch.setattr(session_module.RobotRecorder, "stop", recorder_stop)
    with open_rig(small_sim_rig()) as rig:
        simulator = rig.simulator
        assert simulator is not None
        camera = rig.cameras["scene"]
        camera_stop = camera.stop_recording

        def stop_camera() -> RecordingSummary:
            summary = camera_stop()
            order.append("camera stopped")
            return summary

        monkeypatch.setattr(camera, "stop_recording", stop_camera)

        def prompt(message: str) -> None:
            order.append(message.split(":")[0])
            operator(message)

        operator = Operator({
            "ready": [lambda: simulator.press("top", 0.2), lambda: keys.typed.put("q")],
            "recording": [lambda: simulator.press("bottom", 0.2)],
        })  # fmt: skip
        # A verdict wait would outlast the watchdog: only a verdict given at stop passes.
        controls = OperatorControls(rig.handle_buttons, keys, verdict_timeout_s=60.0,
                                    on_prompt=prompt)  # fmt: skip
        session = RecordingSession(rig, tmp_path / "data", None, task="pick_cube",
                                   instruction="pick it", teacher="ada")  # fmt: skip
        watchdog = _watchdog(lambda: session._fail(TimeoutError("the buttons did not drive it")))
        began = time.monotonic()
        outcomes = session.run(controls)
        watchdog.cancel()
    assert session.failure is None
    assert [(o.complete, o.verdict) for o in outcomes] == [(True, Verdict.FAILURE)]
    assert outcomes[0].stop_reason == "stopped by the operator"
    assert outcomes[0].robot_samples > 5  # it really recorded between the two presses
    assert time.monotonic() - began < 15.0
    metadata = json.loads((outcomes[0].directory / "metadata.json").read_text())
    assert metadata["verdict"] == "failure" and metadata["complete"] is True
    assert order == ["ready", "recording", "robot data stopped", "camera stopped", "verdict",
                     "ready"]  # fmt: skip
    assert "bottom button: stop as failure" in operator.prompts[1]
    assert "given by the bottom button" in operator.prompts[2]
    assert controls.quit_requested


def _handle_reader(arm: YamArm) -> Callable[[], tuple[bool, bool]]:
    def read() -> tuple[bool, bool]:
        handle = arm.get_observations().handle
        assert handle is not None
        return handle.top_button, handle.bottom_button

    return read


def test_scripted_presses_bottom_is_ignored_when_ready_and_stops_as_failure_when_recording(
) -> None:  # fmt: skip
    """The simulated person's script, on the simulator's clock: bottom while READY (ignored),
    top (start), bottom (stop, failure). Through the real handle report over CAN."""
    script = (ButtonPress("bottom", 0.3, 0.2), ButtonPress("top", 1.0, 0.2),
              ButtonPress("bottom", 2.0, 0.2))  # fmt: skip
    with simulated_arms(arm_config(ArmRole.LEADER), buttons=script) as (simulator, (arm,)):
        (bus,) = simulator.buses.values()
        controls = OperatorControls(_handle_reader(arm), None, verdict_timeout_s=60.0,
                                    poll_s=0.01)  # fmt: skip
        abort = threading.Event()
        _watchdog(abort.set)
        assert controls.wait_start(abort)
        assert 1.0 <= bus.elapsed_s() < 1.5  # the first bottom press did not start it
        controls.wait_stop(abort)
        assert not abort.is_set() and 2.0 <= bus.elapsed_s() < 2.5
        asked = time.monotonic()
        assert controls.verdict() is Verdict.FAILURE
        assert time.monotonic() - asked < 0.1  # given at stop, not waited for
        # The next episode asks again: the forced verdict does not carry over.
        controls.verdict_timeout_s = 0.1
        assert controls.verdict() is Verdict.PENDING


def test_top_button_while_recording_is_a_plain_stop() -> None:
    held = [(False, False)]
    controls = OperatorControls(lambda: held[0], None, verdict_timeout_s=0.2, poll_s=0.01)
    abort = threading.Event()
    _watchdog(abort.set)
    held[0] = (True, False)
    controls.wait_stop(abort)
    held[0] = (False, False)
    assert controls.verdict() is Verdict.PENDING  # asked for, and nobody answered
