"""Whole `raiden` processes against their import floors, measured side by side.

Each case is paired with its floor (a `python -c "import ..."` of the libraries the command
cannot do without) and the two run alternately, so a busy machine slows both alike; the
figure is the ratio of the medians of wall time (the `cpu` column: of CPU time, user plus
system, which load changes less, as it adds waiting rather than work). Targets (issue 17):
`raiden status` <= 1.2x the status floor, `raiden --help` <= 1.3x the help floor, `raiden
label` <= 1.2x the status floor.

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


def _seconds(command: list[str], env: dict[str, str]) -> tuple[float, float]:
    """The process's wall time and its CPU time (user + system, children included)."""
    began = time.perf_counter()
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)  # fmt: skip
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode:
        raise subprocess.CalledProcessError(process.returncode, command)
    return time.perf_counter() - began, usage.ru_utime + usage.ru_stime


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
            _seconds(command, env), _seconds(floor, env)  # warm the page and bytecode caches
            pairs = [(_seconds(command, env), _seconds(floor, env)) for _ in range(args.runs)]
            times, floors = ([p[i][0] for p in pairs] for i in (0, 1))
            cpus, floor_cpus = ([p[i][1] for p in pairs] for i in (0, 1))
            ratio = statistics.median(times) / statistics.median(floors)
            results.append({
                "case": name, "median_s": round(statistics.median(times), 3),
                "floor": floor_name, "floor_median_s": round(statistics.median(floors), 3),
                "ratio": round(ratio, 2), "target": target, "met": ratio <= target,
                # CPU time: what a loaded machine changes least (it adds waiting, not work)
                "cpu_ratio": round(statistics.median(cpus) / statistics.median(floor_cpus), 2),
            })  # fmt: skip
        load_after = os.getloadavg()[0]
    header = f"{'case':34} {'median':>7} {'floor':>13} {'floor med':>9} {'ratio':>5} {'cpu':>5}"
    print(f"{header} target")
    for r in results:
        print(
            f"{r['case']:34} {r['median_s']:7.3f} {r['floor']:>13} {r['floor_median_s']:9.3f} "
            f"{r['ratio']:5.2f} {r['cpu_ratio']:5.2f} <= {r['target']}"
            f"{'' if r['met'] else '  NOT MET'}"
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
