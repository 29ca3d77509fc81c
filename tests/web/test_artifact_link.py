"""The Prefect episode summary links to the console when RAIDEN_WEB_URL is set."""

from __future__ import annotations

import uuid

from flows.artifacts import EpisodeSummary

EPISODE = uuid.UUID("3f2a0000-0000-4000-8000-000000000001")


def test_the_summary_links_to_the_episode_page() -> None:
    summary = EpisodeSummary(EPISODE, "pick_cube/0003", "uploaded",
                             web_url="http://127.0.0.1:8765/")  # fmt: skip
    link = f"[review pick_cube/0003 in the console](http://127.0.0.1:8765/episodes/{EPISODE})"
    assert f"| review | {link} |" in summary.markdown()
    assert "review" not in EpisodeSummary(EPISODE, "pick_cube/0003", "uploaded").markdown()
