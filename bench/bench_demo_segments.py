"""The ORC demo's segments over many scene seeds: over- and under-segmentation per object class, and the
per-segment class accuracy against the simulator's labels (the ``classification`` of ``report.json``).

Each seed runs the demo's kernel spec (``mks/apps/data/orc.toml``) up to its ``classified`` sensor, with the
demo's classifier (trained once, cached in a temporary folder). Quick mode: seeds 0-3; full: seeds 0-23.
The rows time one seed's acquisition, segmentation and classification.
"""
from __future__ import annotations

import tempfile
import time
from collections import defaultdict
from pathlib import Path

from bench.harness import Measurement


def _seed(seed: int, shapes: Path, classes):
    import mks.paths
    from mks.apps.orc import DemoSettings, bundled_spec
    from mks.apps.orc_acquire import acquire, configure_kernel
    from mks.apps.orc_evaluate import classification_accuracy, describe_segments
    from mks.apps.orc_segments import segmentation_errors
    from mks.progress import StageTimer
    from mks.sensors import Kernel

    s = DemoSettings(seed=seed)
    with mks.paths.allowed_paths([shapes.parent]), Kernel.load(bundled_spec()) as kernel:
        configure_kernel(kernel, s, shapes, bundled_spec())
        acquired = acquire(kernel, s, StageTimer(None))
    segments = describe_segments(acquired, classes)
    truth = acquired.truth.objects
    errors = segmentation_errors(acquired.objects["segment"], acquired.objects["object"], [o.name for o in truth],
                                 [o.cls for o in truth])
    return segments, errors, classification_accuracy(segments, acquired), {o.name: o.cls for o in truth}


def run(quick: bool):
    from mks.apps.orc import DemoSettings
    from mks.apps.orc_models import prepare_models
    from mks.models.classifier import load_model

    seeds = range(4) if quick else range(24)
    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        shapes, _ = prepare_models(Path(tmp) / "models", DemoSettings())
        rows.append(Measurement("train classifier + drill model (first run)", "mks", time.perf_counter() - t0, 1,
                                is_mks=True))
        classes = [str(c) for c in load_model(shapes).classes_]
        per = defaultdict(lambda: {"objects": 0, "over": 0, "under": 0, "right": 0, "segments": 0})
        right = judged = 0
        times = []
        for seed in seeds:
            t = time.perf_counter()
            segments, errors, acc, cls_of = _seed(seed, shapes, classes)
            times.append(time.perf_counter() - t)
            for e in errors:
                p = per[e["class"]]
                p["objects"] += 1
                p["over"] += e["segments"] > 1
                p["under"] += e["merged"] > 0
            for g in segments:
                c = cls_of.get(g["true_object"])
                if c is not None:
                    per[c]["segments"] += 1
                    per[c]["right"] += g["class"] == c
            right += round(acc["accuracy"] * acc["segments"]) if acc["segments"] else 0
            judged += acc["segments"]
        times.sort()
        rows.append(Measurement(f"one seed: acquire + segment + classify (median of {len(times)})", "mks",
                                times[len(times) // 2], len(times), is_mks=True))
    notes.append(f"seeds {seeds.start}-{seeds.stop - 1}: per-segment class accuracy {right}/{judged} = "
                 f"{right / max(judged, 1):.3f}")
    for c in sorted(per):
        p = per[c]
        notes.append(f"  {c}: {p['objects']} objects, over-segmented {p['over']}, under-segmented {p['under']}; "
                     f"segments classified right {p['right']}/{p['segments']}")
    return rows, notes
