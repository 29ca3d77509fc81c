"""`raiden process` and `raiden serve` on fixture episodes: one line and exit 2 for a mistake,
exit 1 when an episode fails, and `serve` processing an episode on its recorded event and the
rest on its sweep schedule."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from prefect.client.schemas.objects import State
from prefect.client.schemas.responses import DeploymentResponse
from prefect.deployments import run_deployment
from prefect.events import emit_event

from raiden_platform.db.states import ProcessingState
from raiden_platform.recording.after_commit import RECORDED_EVENT
from tests.fixtures.cli import one_line_error, run
from tests.flows.conftest import Processing

if TYPE_CHECKING:
    from raiden_platform.devices.camera import RecordingSummary

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the CLI's part
def test_process_given_episodes_then_nothing_left_pending(processing: Processing) -> None:
    first = processing.episode(processing.episodes[0])
    result = run("process", "pick_cube/0", str(processing.episodes[1])[:8])
    assert result.exit_code == 0, result.output
    assert "2 of 2 episodes uploaded" in result.stdout
    assert f"{str(first.id)[:8]}" in result.stdout and "uploaded" in result.stdout
    pending = run("process", "--pending")
    assert pending.exit_code == 0, pending.output
    assert "1 of 1 episode uploaded" in pending.stdout
    assert run("process", "--pending").stdout.strip().endswith("nothing to do: no episode is ready")
    for episode_id in processing.episodes:
        assert processing.episode(episode_id).processing_state is ProcessingState.UPLOADED


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the CLI's part
def test_process_exits_1_when_an_episode_fails(processing: Processing) -> None:
    raw = processing.data_dir / processing.episode(processing.episodes[2]).raw_path
    (raw / "cameras" / "scene.db3").unlink()
    result = run("process", "--pending")
    assert result.exit_code == 1, result.output
    assert "2 of 3 episodes uploaded" in result.stdout
    assert "scene.db3" in result.stdout  # the reason, under the table


def test_process_mistakes_are_one_line(processing: Processing) -> None:
    one_line_error(run("process"), "give episodes to process, or --pending")
    one_line_error(run("process", "pick_cube/0", "--pending"), "not both")
    one_line_error(run("process", "pick_cube/99"), "unknown episode 'pick_cube/99'")
    one_line_error(run("process", "--pending", "--reconvert"), "--reconvert needs episodes")


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the CLI's part
def test_process_reconvert_redoes_an_uploaded_episode(processing: Processing) -> None:
    assert run("process", "pick_cube/1").exit_code == 0
    again = run("process", "pick_cube/1")  # a no-op run, which says why
    assert again.exit_code == 0 and "left as it is: it is already uploaded" in again.stdout
    redo = run("process", "pick_cube/1", "--reconvert")
    assert redo.exit_code == 0, redo.output
    assert "1 of 1 episode uploaded" in redo.stdout


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # no database is reached
def test_serve_without_a_prefect_api_says_how_to_get_one(processing: Processing) -> None:
    env = {k: v for k, v in processing.subprocess_env("").items() if not k.startswith("PREFECT_")}
    done = subprocess.run([sys.executable, "-m", "raiden_platform.cli", "serve"], env=env,
                          cwd=REPO, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "prefect server start" in done.stderr and "Traceback" not in done.stderr


# On SQLite, the database a new user has; serving is Prefect's part and does not depend on the
# backend, whose flow paths the other tests run on both.
@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_serve_processes_on_the_recorded_event_and_sweeps_the_rest(
    processing: Processing, prefect_api: str
) -> None:
    processing.set(RAIDEN_SWEEP_INTERVAL_S="20")
    serve = subprocess.Popen(
        [sys.executable, "-m", "raiden_platform.cli", "serve"],
        env=processing.subprocess_env(prefect_api), cwd=REPO, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        target = processing.episodes[1]
        _wait_for_served(prefect_api, serve)
        emitted = time.monotonic()
        emit_event(
            event=RECORDED_EVENT,
            resource={"prefect.resource.id": f"raiden.episode.{target}"},
            payload={"episode_uuid": str(target)},
        )
        _wait(lambda: _uploaded(processing, target), serve, 90)
        latency = time.monotonic() - emitted
        # The sweep is scheduled every sweep_interval_s by the server's scheduler (which a
        # test harness does not run), so start one run of it by hand: served here, it takes
        # the other two.
        sweep_deployment = _deployment("sweep")
        assert [s.schedule.interval for s in sweep_deployment.schedules] == [  # type: ignore[union-attr]
            timedelta(seconds=20)
        ]
        run_deployment(name="sweep/sweep", timeout=0)
        for episode_id in processing.episodes:
            _wait(lambda e=episode_id: _uploaded(processing, e), serve, 120)
        reprocessed = _run_documented_reprocess(prefect_api, serve)
    finally:
        os.kill(serve.pid, signal.SIGTERM)
        output, _ = serve.communicate(timeout=60)
    assert latency < 30, output[-3000:]
    assert "serving process-episode" in output
    assert reprocessed.is_completed(), reprocessed.message
    assert "reprocessing 3 episodes of task pick_cube since 2026-12-01T00:00:00+00:00" in output


def _run_documented_reprocess(prefect_api: str, serve: subprocess.Popen[str]) -> State:
    """docs/processing.md's `prefect deployment run reprocess/reprocess -p task=pick_cube -p
    since=2026-12-01`, exactly as written (a date without a zone: UTC), and its run's end."""
    from prefect.client.orchestration import get_client

    text = (REPO / "docs" / "processing.md").read_text()
    (command,) = re.findall(r"`(prefect deployment run reprocess/reprocess [^`]*)`", text)
    argv = shlex.split(command)
    argv[0] = str(Path(sys.executable).with_name("prefect"))
    done = subprocess.run(argv, env={**os.environ, "PREFECT_API_URL": prefect_api},
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    (run_id,) = re.findall(r"UUID: ([0-9a-f-]{36})", done.stdout)
    final: list[State] = []

    def finished() -> bool:
        with get_client(sync_client=True) as client:
            state = client.read_flow_run(uuid.UUID(run_id)).state
        if state is not None and state.is_final():
            final.append(state)
        return bool(final)

    _wait(finished, serve, 180)
    return final[0]


def _uploaded(processing: Processing, episode_id: uuid.UUID) -> bool:
    return processing.episode(episode_id).processing_state is ProcessingState.UPLOADED


def _deployment(name: str) -> DeploymentResponse:
    from prefect.client.orchestration import get_client

    with get_client(sync_client=True) as client:
        (found,) = [d for d in client.read_deployments() if d.name == name]
        return found


def _wait_for_served(prefect_api: str, serve: subprocess.Popen[str]) -> None:
    from prefect.client.orchestration import get_client

    def deployed() -> bool:
        with get_client(sync_client=True) as client:
            names = {d.name for d in client.read_deployments()}
            automations = {a.name for a in client.read_automations()}
        return {"on-recorded", "sweep", "reprocess"} <= names and (
            "raiden-episode-recorded" in automations
        )

    _wait(deployed, serve, 120)


def _wait(condition: object, serve: subprocess.Popen[str], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():  # type: ignore[operator]
        if serve.poll() is not None:
            raise AssertionError(serve.communicate()[0][-3000:])
        if time.monotonic() > deadline:
            os.kill(serve.pid, signal.SIGTERM)
            raise AssertionError("timed out:\n" + serve.communicate(timeout=60)[0][-3000:])
        time.sleep(0.5)


class StallAtTheStop:
    """The first take's `camera` process stops (SIGSTOP) 0.65 s into the take and goes on
    (SIGCONT) just after the take has asked it to stop: its thread then owes the last
    ~0.4 s of frames, fewer than it skips as lost by itself, and the stop cuts them off.
    That is a niced camera process on a loaded machine (CI: a take that converted to one
    grid time, with no frame counted lost). If the timer wakes too late (after the take has
    asked the camera to stop), the process is stopped there instead and held for the same
    0.4 s, so a loaded machine cannot leave the retake unexercised."""

    stop_after_s = 0.65
    owed_s = 0.4

    def __init__(self, patch: pytest.MonkeyPatch, camera: str) -> None:
        from raiden_platform.devices.camera_process import CameraProcess

        self.camera, self.pid = camera, 0
        self.stopped = threading.Event()
        self.released = False
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        start, stop = CameraProcess.start_recording, CameraProcess.stop_recording

        def start_recording(camera: CameraProcess, path: Path) -> None:
            start(camera, path)
            if camera.name == self.camera and not self.pid and camera._child.pid:
                self.pid = camera._child.pid
                self._later(self.stop_after_s, self._stop)

        def stop_recording(camera: CameraProcess) -> RecordingSummary:
            with self._lock:
                if camera.name == self.camera and self.pid and not self._threads[1:]:
                    late = not self.stopped.is_set()
                    if late:  # the timer has not fired: stall the process here
                        os.kill(self.pid, signal.SIGSTOP)
                        self.stopped.set()
                    self._later(self.owed_s if late else 0.05, self.release)
            return stop(camera)

        patch.setattr(CameraProcess, "start_recording", start_recording)
        patch.setattr(CameraProcess, "stop_recording", stop_recording)

    def _later(self, delay_s: float, action: Callable[[], None]) -> None:
        def later() -> None:
            time.sleep(delay_s)
            action()

        self._threads.append(thread := threading.Thread(target=later))
        thread.start()

    def _stop(self) -> None:
        with self._lock:
            if not self._threads[1:]:  # not if the take has already stopped
                os.kill(self.pid, signal.SIGSTOP)
                self.stopped.set()

    def release(self) -> None:
        for thread in self._threads[:1]:
            thread.join()  # stopped by now, if it ever was
        with self._lock:
            if self.stopped.is_set() and not self.released:
                os.kill(self.pid, signal.SIGCONT)
                self.released = True

    def join(self) -> None:
        for thread in self._threads:
            thread.join()
        self.release()  # whatever happened, never leave it stopped


def test_demo_records_processes_and_says_where_everything_is(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every episode the demo keeps is uploaded. A take a stall of the machine spoiled (a gap
    in the joints over the converter's limit, frames lost, cameras and joints that overlap
    too briefly) is recorded again and discarded, so on a loaded machine the demo still
    uploads what it was asked for. The first run's first take has a camera's process stopped
    until the take ends (StallAtTheStop), so the retake is always exercised."""
    with monkeypatch.context() as patch:
        stall = StallAtTheStop(patch, "left_wrist")
        try:
            result = run("demo", "--episodes", "1", "--duration", "1")
        finally:
            stall.join()
    assert stall.stopped.is_set()
    assert result.exit_code == 0, result.output
    said = " ".join(result.stdout.split())  # as one line, however the console wrapped it
    assert re.search(
        r"demo_pick_place/0000: .*?left_wrist lost \d+ frames \(limit 3\).*?"
        r" \(the machine stalled while it recorded\); recording it again",
        said,
    ), said
    data = Path.cwd() / "data"
    assert f"object store:       {data / 'object-store'}/raiden/" in result.stdout
    again = run("demo", "--episodes", "1", "--duration", "1")  # a second run adds to the first
    assert again.exit_code == 0, again.output
    said += " " + " ".join(again.stdout.split())
    episodes = json.loads(run("status", "--all", "--json").stdout)["episodes"]
    kept = [e for e in episodes if e["recording_state"] == "recorded"]
    retaken = [e for e in episodes if e["recording_state"] == "discarded"]
    assert len(kept) == 2 and len(retaken) >= 1 and len(episodes) == 2 + len(retaken), episodes
    for episode in kept:
        assert episode["processing_state"] == "uploaded", episode
        assert episode["s3_uri"].startswith(f"file://{data / 'object-store'}/raiden/")
        processed = data / "processed" / "demo_pick_place" / f"{episode['episode_index']:04d}"
        assert (processed / "manifest.json").is_file()
    for episode in retaken:  # said on the console, kept on disk, never processed
        assert f"demo_pick_place/{episode['episode_index']:04d}: " in said
        assert episode["processing_state"] == "none", episode


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # Prefect's part
def test_serve_and_process_with_no_server_at_prefect_api_url_are_one_line(
    processing: Processing, monkeypatch: pytest.MonkeyPatch
) -> None:
    """PREFECT_API_URL set, nothing there (a server not started yet, a wrong port): one line
    naming the URL and what to do, not Prefect's 200-400-line traceback."""
    from tests.test_prefect_api import closed_port

    url = f"http://127.0.0.1:{closed_port()}/api"
    monkeypatch.setenv("PREFECT_API_URL", url)
    served = run("serve", "--wait", "0.5")
    one_line_error(served, f"the Prefect API at {url} does not answer after 0.5 s")
    assert "prefect server start" in served.stderr
    assert f"waiting up to 0.5 s for the Prefect API at {url}" in served.stdout
    processed = run("process", "pick_cube/0")
    one_line_error(processed, f"the Prefect API at {url} does not answer: connection refused")
    assert processing.episode(processing.episodes[0]).processing_state is ProcessingState.NONE


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # Prefect's part
def test_serve_to_a_missing_pool_says_how_to_create_it(
    processing: Processing, prefect_api: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PREFECT_API_URL", prefect_api)
    one_line_error(
        run("serve", "--pool", "nosuchpool"),
        "no work pool 'nosuchpool' at the Prefect API http://127.0.0.1:",  # the session's API
    )
    result = run("serve", "--pool", "nosuchpool")
    assert "`prefect work-pool create --type process nosuchpool`" in result.stderr
