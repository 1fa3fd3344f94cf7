"""The end-to-end demo's wall time: ``mks demo --seed 0`` first with an empty model cache (models trained), then
again with the cached models, each in a fresh process (so imports and numba cache loads count, as for a user).

Targets: at most 20 s in all for the first run on a quiet machine, at most 8 s with cached models. The notes give
each run's stage times from ``report.json`` ``"seconds"``, the process CPU time and the load average, since the
wall time of a shared machine says little on its own.
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.harness import Measurement


def _demo(out: Path, models: Path, seed: int) -> tuple[float, float, dict]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import sys; from mks.cli import main; sys.exit(main(sys.argv[1:]))",
                    "demo", "--out", str(out), "--models", str(models), "--seed", str(seed)],
                   check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    seconds = json.loads((out / "report.json").read_text())["seconds"]
    return wall, cpu, seconds


def run(quick: bool):
    rows: list[Measurement] = []
    notes = [f"threads: numba {os.environ.get('NUMBA_NUM_THREADS', 'default')} on {os.cpu_count()} cores",
             "what limits the cached run (target <= 8 s): the stages below sum to about 7 s and the rest (about "
             "2.5 s) is the process start and imports (scikit-learn, numba's cached kernels, trimesh, matplotlib); "
             "of the stages, segmentation (plane RANSAC and clustering of the fused cloud, about 2.2 s), acquisition "
             "(ray casting both sensors, about 1.5 s), the picture (matplotlib, about 1.2 s) and detection (PPF of "
             "drill, valve and nozzle plus the door, about 1 s) dominate. What would get there: the picture written "
             "after report.json from a lighter renderer, the work-space crop before plane segmentation, and the "
             "scikit-learn import replaced by the linear SVM's decision function evaluated with numpy."]
    with tempfile.TemporaryDirectory(prefix="mks-demo-time-") as tmp:
        tmp = Path(tmp)
        models = tmp / "models"
        for label, out in (("first run, models trained", tmp / "first"), ("second run, cached models", tmp / "second")):
            load = os.getloadavg()[0]
            wall, cpu, seconds = _demo(out, models, seed=0)
            rows.append(Measurement(f"mks demo --seed 0: {label}", "mks", wall, 1,
                                    note=f"CPU {cpu:.1f} s, load {load:.1f}", is_mks=True))
            stages = ", ".join(f"{k} {v:.2f} s" for k, v in seconds.items())
            notes.append(f"{label}: wall {wall:.1f} s, process CPU {cpu:.1f} s, load average {load:.1f}; "
                         f"stages: {stages}")
    return rows, notes


def profile_case(quick: bool):
    """``python -m bench demo_time --profile``: the cached-models run, in process (the untimed first call trains
    the models into a temporary cache)."""
    from mks.cli import main

    tmp = Path(tempfile.mkdtemp(prefix="mks-demo-profile-"))

    def fn():
        main(["demo", "--out", str(tmp / "out"), "--models", str(tmp / "models"), "--seed", "0", "--force"])

    return "mks demo --seed 0 with cached models (in process; imports already done)", fn
