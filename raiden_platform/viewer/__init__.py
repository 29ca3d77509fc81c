"""`raiden view`: a processed episode in Rerun (the optional `viewer` extra, rerun-sdk).

Pure like conversion: it reads a processed episode directory and writes a Rerun recording;
the CLI finds the directory through the database."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from raiden_platform.errors import ConfigError

APPLICATION_ID = "raiden-platform"


def load_rerun() -> Any:
    try:
        import rerun
    except ImportError:
        raise ConfigError(
            "raiden view needs Rerun: pip install 'raiden-platform[viewer]' (./dev installs it)"
        ) from None
    return rerun


def record_episode(
    processed: Path,
    recording_id: str,
    *,
    save: Path | None = None,
    web: bool = False,
    web_port: int = 9090,
) -> Counter[str]:
    """Log the episode in `processed` to a `.rrd` file (`save`), a web viewer (`web`, served
    until interrupted) or, with neither, a native Rerun viewer it spawns. The rows logged per
    entity path."""
    from raiden_platform.viewer.rerun_episode import log_episode

    rr = load_rerun()
    recording = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    if save is not None:
        recording.save(str(save))  # before any log call, so nothing is buffered elsewhere
    elif web:
        uri = recording.serve_grpc()
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
    else:
        recording.spawn()
    try:
        return log_episode(rr, recording, processed)
    finally:
        recording.flush()
        if save is not None:
            recording.disconnect()
