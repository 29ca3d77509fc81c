"""One camera's extraction in a child process, for readers whose SDK must not be reused.

The ZED SDK is known to crash after many files in one process, so each ZED recording is
decoded by a fresh interpreter: `python -m raiden_platform.conversion.extract_process`
reads one JSON request on stdin and writes JSON lines on stdout: `{"progress": n}` as frames
are done, then `{"result": ExtractedCamera}` or `{"error": message, "path": file}`.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from raiden_platform.conversion.extract import ExtractedCamera, extract_camera
from raiden_platform.conversion.readers import open_reader
from raiden_platform.errors import EpisodeDataError


def extract_in_child(
    path: Path,
    camera: str,
    scratch_dir: Path,
    *,
    compression: int,
    rotate_180: bool,
    keep_source_png: bool,
    zed_depth_mode: str,
    threads: int,
    progress: Callable[[int], None] | None = None,
) -> ExtractedCamera:
    """`extract_camera` done by a child process; its errors come back as EpisodeDataError."""
    request = {
        "path": str(path),
        "camera": camera,
        "scratch_dir": str(scratch_dir),
        "compression": compression,
        "rotate_180": rotate_180,
        "keep_source_png": keep_source_png,
        "zed_depth_mode": zed_depth_mode,
        "threads": threads,
    }
    child = subprocess.Popen(
        [sys.executable, "-m", "raiden_platform.conversion.extract_process"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert child.stdin is not None and child.stdout is not None
    child.stdin.write(json.dumps(request))
    child.stdin.close()
    answer: dict[str, Any] = {}
    with child.stdout:
        for line in child.stdout:
            message = json.loads(line)
            if "progress" in message and progress is not None:
                progress(int(message["progress"]))
            answer = message if "progress" not in message else answer
    code = child.wait()
    if "result" in answer:
        return ExtractedCamera.from_json(answer["result"])
    if "error" in answer:
        raise EpisodeDataError(str(answer["error"]), path=str(answer.get("path") or path))
    how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
    raise EpisodeDataError(
        f"{path}: the reader process died ({how}) while decoding it", path=str(path)
    )


def _serve(request: dict[str, Any]) -> dict[str, Any]:
    path = Path(request["path"])

    def report(done: int) -> None:
        print(json.dumps({"progress": done}), flush=True)

    with ThreadPoolExecutor(int(request["threads"]), thread_name_prefix="png") as pool:
        try:
            extracted = extract_camera(
                request["camera"],
                open_reader(path, zed_depth_mode=request["zed_depth_mode"]),
                Path(request["scratch_dir"]),
                pool,
                compression=int(request["compression"]),
                rotate_180=bool(request["rotate_180"]),
                keep_source_png=bool(request["keep_source_png"]),
                progress=report,
            )
        except EpisodeDataError as exc:
            return {"error": str(exc) if exc.path else f"{path}: {exc}", "path": exc.path}
    return {"result": extracted.to_json()}


if __name__ == "__main__":  # the child's side; stdout is the protocol channel
    print(json.dumps(_serve(json.loads(sys.stdin.read()))), flush=True)
