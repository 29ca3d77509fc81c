"""A worker process for the tests: runs one flow against the database, object store and
Prefect API named by its environment, then prints `RESULT <json>`.

    python -m tests.flows.worker_process sweep
    python -m tests.flows.worker_process episode UUID... [--stall-align SECONDS]

`episode` runs one `process-episode` per UUID, one after another (as event runs would), and
prints the count of each outcome.

`--stall-align` makes the align stage wait first, so a test can kill the worker mid-episode.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from raiden_platform.conversion.pipeline import ConversionJob


def _stall_align(seconds: float) -> None:
    finish = ConversionJob.finish

    def stalled(self: ConversionJob, extracted: Any) -> Any:
        time.sleep(seconds)
        return finish(self, extracted)

    ConversionJob.finish = stalled  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("flow", choices=["sweep", "episode"])
    parser.add_argument("episodes", nargs="*")
    parser.add_argument("--stall-align", type=float, default=0.0)
    args = parser.parse_args()
    if args.stall_align:
        _stall_align(args.stall_align)
    if args.flow == "sweep":
        from flows.sweep import sweep

        result: Any = sweep()
    else:
        from flows.process_episode import process_episode

        outcomes = [process_episode(episode)["outcome"] for episode in args.episodes]
        result = {outcome: outcomes.count(outcome) for outcome in set(outcomes)}
    print("RESULT " + json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
