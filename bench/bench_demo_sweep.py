"""The demo's answers over many seeds: for each DRC object, how often ``run_demo`` reports it found, found within
5 degrees and 1 cm of the simulator's truth, and found but wrong (more than 10 degrees or 2 cm off).

Seeds 0-49 (``--quick``: 0-1) with every ``DemoSettings`` default, in one process, the models trained once into a
temporary cache. Errors are those of ``report.json``: the nozzle's ``rotation_deg`` is the angle of its directed
symmetry axis; every other object's is the full rotation. Also the per-segment class accuracy over the seeds and the
time per cached demo run (in process: imports done once).
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.harness import Measurement

TARGET_DEG, TARGET_M = 5.0, 0.01
WRONG_DEG, WRONG_M = 10.0, 0.02


def tally(reports: list[tuple[int, dict]]) -> dict[str, dict]:
    """Per object: ``cases``, ``found``, ``within`` (target), ``wrong`` and the wrong ones' ``(seed, deg, m)``."""
    out: dict[str, dict] = {}
    for seed, rep in reports:
        for d in rep["detections"]:
            name = d.get("object") or d.get("name")
            st = out.setdefault(name, {"cases": 0, "found": 0, "within": 0, "wrong": 0, "bad": [], "worst": [],
                                       "missed": []})
            st["cases"] += 1
            if not d.get("found", True) or "T_world_object" not in d:
                st["missed"].append(seed)
                continue
            st["found"] += 1
            e = d.get("error")
            if e is None:
                continue
            rot, tr = float(e["rotation_deg"]), float(e["translation_m"])
            st["worst"].append((rot, tr, seed))
            if rot <= TARGET_DEG and tr <= TARGET_M:
                st["within"] += 1
            if rot > WRONG_DEG or tr > WRONG_M:
                st["wrong"] += 1
                st["bad"].append((seed, round(rot, 1), round(tr, 3)))
    return out


def run(quick: bool = False):
    from mks.apps.orc import DemoSettings, run_demo

    seeds = range(2) if quick else range(50)
    load0 = os.getloadavg()[0]
    reports, times, right, judged = [], [], 0, 0
    with tempfile.TemporaryDirectory(prefix="mks-demo-sweep-") as tmp:
        tmp = Path(tmp)
        run_demo(tmp / "train", DemoSettings(seed=0), models_dir=tmp / "models")  # trains and caches the models
        for seed in seeds:
            t0 = time.perf_counter()
            res = run_demo(tmp / f"s{seed}", DemoSettings(seed=seed), models_dir=tmp / "models")
            times.append(time.perf_counter() - t0)
            reports.append((seed, res.report))
            c = res.report.get("classification", {})
            if c.get("accuracy") is not None:
                right += round(c["accuracy"] * c["segments"])
                judged += c["segments"]
    notes = [f"seeds {seeds.start}-{seeds.stop - 1}, DemoSettings() defaults, models cached; load average "
             f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end ({os.cpu_count()} CPUs)"]
    for name, st in tally(reports).items():
        worst = max(st["worst"], default=None)
        notes.append(f"{name}: {st['cases']} cases, found {st['found']}, within {TARGET_DEG:g} deg and "
                     f"{TARGET_M * 100:g} cm {st['within']}, wrong {st['wrong']} {st['bad'] or ''}"
                     + (f"; not found on seeds {st['missed']}" if st["missed"] else "")
                     + (f"; largest rotation error {worst[0]:.2f} deg (seed {worst[2]}), largest translation "
                        f"{100 * max(w[1] for w in st['worst']):.2f} cm" if worst else ""))
    if judged:
        notes.append(f"per-segment class accuracy over the seeds: {right}/{judged} = {100 * right / judged:.1f} %")
    rows = [Measurement("one cached demo run, in process", "mks run_demo (median over the seeds)",
                        float(np.median(times)), len(times), is_mks=True)]
    return rows, notes
