"""Whole `raiden` processes against their import floors, measured side by side.

Each case is paired with its floor (a `python -c "import ..."` of the libraries the command
cannot do without) and the two run alternately, so a busy machine slows both alike; the
figure is the ratio of the medians. Targets (issue 17): `raiden status` <= 1.2x the status
floor, `raiden --help` <= 1.3x the help floor, `raiden label` <= 1.2x the status floor.

    .venv/bin/python bench/cli_bench.py --runs 15      # prints a table and JSON

It makes a scratch data dir with one task, one teacher and one episode (SQLite) and points
RAIDEN_DATA_DIR at it; nothing outside it is touched.

Every process runs with bytecode, as an installed package does (pip compiles a wheel's modules
when it installs it): Python's bytecode cache goes to the scratch dir (PYTHONPYCACHEPREFIX),
filled by each case's warm-up pair. With PYTHONDONTWRITEBYTECODE=1 in the environment (as in
this project's development shells) an editable install would otherwise compile raiden's
modules from source in every process while the floor's libraries load their bytecode.
`--source` keeps the environment as it is, to measure that too.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

STATUS_FLOOR = "import sqlalchemy.orm, pydantic_settings, typer, rich"
HELP_FLOOR = "import typer, rich"


def _raiden(*args: str) -> list[str]:
    return [sys.executable, "-m", "raiden_platform.cli", *args]


def _floor(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def _seconds(command: list[str], env: dict[str, str]) -> float:
    began = time.perf_counter()
    subprocess.run(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   check=True)  # fmt: skip
    return time.perf_counter() - began


def _prepare(env: dict[str, str]) -> None:
    for args in (["db", "upgrade"], ["task", "add", "pick_cube", "-i", "pick the cube"],
                 ["teacher", "add", "ada"]):  # fmt: skip
        subprocess.run(_raiden(*args), env=env, check=True, stdout=subprocess.DEVNULL)
    code = (
        "from raiden_platform.db.engine import make_engine, make_session_factory, session_scope\n"
        "from raiden_platform.db import episodes\n"
        "from raiden_platform.db.states import RecordingState, Verdict\n"
        "import os\n"
        "engine = make_engine('sqlite:///' + os.environ['RAIDEN_DATA_DIR'] + '/raiden.db')\n"
        "with session_scope(make_session_factory(engine)) as s:\n"
        "    episodes.register_episode(s, episodes.NewEpisode(task='pick_cube', teacher='ada',\n"
        "        rig='sim', episode_index=0, raw_path='raw/pick_cube/0000',\n"
        "        recording_state=RecordingState.RECORDED, verdict=Verdict.PENDING))\n"
    )
    subprocess.run([sys.executable, "-c", code], env=env, check=True)


CASES = [
    ("raiden status", _raiden("status"), "status floor", _floor(STATUS_FLOOR), 1.2),
    ("raiden --help", _raiden("--help"), "help floor", _floor(HELP_FLOOR), 1.3),
    ("raiden label pick_cube/0 success", _raiden("label", "pick_cube/0", "success"),
     "status floor", _floor(STATUS_FLOOR), 1.2),
]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=11, help="pairs per case")
    parser.add_argument(
        "--source", action="store_true", help="no bytecode cache of ours: the environment's stands"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        env = {**os.environ, "RAIDEN_DATA_DIR": scratch, "COLUMNS": "120"}
        env.pop("RAIDEN_DATABASE_URL", None)
        if not args.source:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = os.path.join(scratch, "pycache")
        _prepare(env)
        load_before = os.getloadavg()[0]
        results = []
        for name, command, floor_name, floor, target in CASES:
            _seconds(command, env), _seconds(floor, env)  # warm the page cache
            times: list[float] = []
            floors: list[float] = []
            for _ in range(args.runs):
                times.append(_seconds(command, env))
                floors.append(_seconds(floor, env))
            ratio = statistics.median(times) / statistics.median(floors)
            results.append({
                "case": name, "median_s": round(statistics.median(times), 3),
                "floor": floor_name, "floor_median_s": round(statistics.median(floors), 3),
                "ratio": round(ratio, 2), "target": target, "met": ratio <= target,
            })  # fmt: skip
        load_after = os.getloadavg()[0]
    print(f"{'case':36} {'median':>8} {'floor':>14} {'floor med':>10} {'ratio':>6} target")
    for r in results:
        print(
            f"{r['case']:36} {r['median_s']:8.3f} {r['floor']:>14} {r['floor_median_s']:10.3f} "
            f"{r['ratio']:6.2f} <= {r['target']}{'' if r['met'] else '  NOT MET'}"
        )
    print(
        f"load average (1 min) {load_before:.1f} before, {load_after:.1f} after, "
        f"{os.cpu_count()} CPUs"
    )
    print(f"bytecode: {'as the environment has it' if args.source else 'cached, as installed'}")
    print(json.dumps({"runs": args.runs, "bytecode": not args.source,
                      "load": [load_before, load_after], "cases": results}))  # fmt: skip


if __name__ == "__main__":
    main()
