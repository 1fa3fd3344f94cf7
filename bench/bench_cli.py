"""Start-up time of the ``mks`` command line: ``--help``, ``--version`` and ``info FILE`` in fresh processes.

Each case runs ``python -m mks ...`` as a subprocess, so the time includes the interpreter's own start-up (also
measured, as ``python -c pass``, for reference). The target is 0.4 s or less on a quiet machine.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from bench.harness import Measurement, measure

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "tests" / "data" / "pcl" / "milk.pcd"


def _runner(argv: list[str]):
    def run() -> None:
        subprocess.run([sys.executable, *argv], check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    return run


def run(quick: bool) -> list[Measurement]:
    repeat = 3 if quick else 9
    cases = [("python -c pass", ["-c", "pass"], False),
             ("mks --help", ["-m", "mks", "--help"], True),
             ("mks --version", ["-m", "mks", "--version"], True),
             ("import mks.io", ["-c", "import mks.io"], True)]
    if SAMPLE.is_file():
        cases.append((f"mks info {SAMPLE.name}", ["-m", "mks", "info", str(SAMPLE)], True))
    return [measure(case, "mks" if is_mks else "python", _runner(argv), repeat=repeat, warmup=1, is_mks=is_mks)
            for case, argv, is_mks in cases]
