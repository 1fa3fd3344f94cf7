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
             "what limits the cached run (target <= 8 s; a profile at an earlier revision, python -m bench "
             "demo_time --profile, in process with imports done: 6.4 s; this run's stage times are below): the "
             "kernel's acquisition 3.2 s (ray casting both simulated sensors 1.25 s; "
             "the tabletop segmentation 1.6 s: normals 0.5 s, RANSAC planes 0.3 s since samples are screened by "
             "their normals, clustering and joining 0.55 s), PPF detection of drill, valve and nozzle 1.5 s, the "
             "picture 1.3 s (matplotlib drawing and PNG encoding), the door 0.3 s; outside run_demo, the imports "
             "take about 2.9 s (scikit-learn with skops 1.4 s for the classifier, mks's numba modules 1.0 s, "
             "matplotlib 0.4 s). What would get there: the picture drawn without matplotlib (about 1.7 s with its "
             "import) and the linear SVM's decision function evaluated with numpy from arrays cached beside the "
             "skops file (about 1.4 s of imports)."]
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
