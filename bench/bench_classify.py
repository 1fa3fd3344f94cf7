"""Shape classification: accuracy of each descriptor x SVM kernel, and descriptor timings.

Accuracy (in the notes of the RESULTS.md section):

1. real Kinect segments, mOSD learn set, box vs cylinder (``classify/mosd_learn_segments_box_vs_cylinder.npz``):
   leave-one-scene-out cross-validation (a scene's segments are never both in training and test) and 5-fold
   stratified group cross-validation;
2. simulated views of procedural objects (drill, valve wheel, hose nozzle, cinder block, boxes and cylinders of
   random size) rendered by the simulated Kinect (:class:`mks.sim.rgbd.RGBDCamera`, its depth noise and dropouts):
   trained on one set of viewpoints, tested on another (interleaved azimuths, then the opposite half circle);
   once near and whole, once far (more depth noise) with up to half of each object cut away.

Timings: one descriptor of a typical real segment, per descriptor. No other library implements CSH or this ESF
variant, so there is no peer; the table has mks rows only.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.harness import Measurement, measure
from mks.models.classifier import ShapeClassifier
from mks.models.descriptors import describe, describe_many
from mks.models.shape_data import load_segments

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "classify"
DESCRIPTORS = ("csh", "ppf", "esf", "csh+esf", "csh+ppf")
KERNELS = ("linear", "rbf")


# --------------------------------------------------------------------------------------------- mOSD
def mosd_accuracy(F: np.ndarray, labels: np.ndarray, groups: np.ndarray, kernel: str) -> tuple[float, float, float]:
    """(leave-one-scene-out accuracy over all segments, mean and std of 5-fold stratified group CV)."""
    from sklearn.model_selection import LeaveOneGroupOut, StratifiedGroupKFold, cross_val_predict, cross_val_score

    model = ShapeClassifier(descriptor="precomputed", kernel=kernel)
    pred = cross_val_predict(model, F, labels, groups=groups, cv=LeaveOneGroupOut())
    folds = []
    for rep in range(3):
        folds += list(cross_val_score(model, F, labels, groups=groups,
                                      cv=StratifiedGroupKFold(5, shuffle=True, random_state=rep)))
    return float(np.mean(pred == labels)), float(np.mean(folds)), float(np.std(folds))


# ---------------------------------------------------------------------------------------- simulation
SIM_OBJECTS = ("drill", "valve_wheel", "hose_nozzle", "debris_block", "box", "cylinder")


def _object_mesh(name: str, rng: np.random.Generator):
    from mks.sim.objects import library_class, library_mesh
    from mks.sim.primitives import primitive_mesh

    if name == "box":
        return primitive_mesh("box", size=rng.uniform(0.08, 0.3, 3)), "box"
    if name == "cylinder":
        return primitive_mesh("cylinder", radius=rng.uniform(0.03, 0.08), height=rng.uniform(0.1, 0.3)), "cylinder"
    return library_mesh(name), library_class(name)


def simulated_views(azimuths_deg, elevations_deg, *, seed: int = 0, distance=(0.7, 1.3), occlusion: float = 0.0):
    """Noisy RGB-D views of each object alone: (segments as Frames, labels, azimuth of each view).

    Each view draws a new random size for boxes and cylinders, a camera distance in ``distance`` (metres) and a
    noise seed. With ``occlusion`` > 0, a random share in [0, occlusion] of the segment is cut away beyond a
    random vertical plane, as an occluder in front of the object would.
    """
    from mks.sim.poses import look_at
    from mks.sim.rgbd import RGBDCamera
    from mks.sim.scene import Scene

    rng = np.random.default_rng(seed)
    camera = RGBDCamera()
    clouds, labels, azimuths = [], [], []
    for name in SIM_OBJECTS:
        for az in azimuths_deg:
            for el in elevations_deg:
                mesh, cls = _object_mesh(name, rng)
                lo, hi = mesh.bounds
                centre = (lo + hi) / 2
                a, e = np.radians(az + rng.uniform(-5, 5)), np.radians(el)
                eye = centre + rng.uniform(*distance) * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e),
                                                                  np.sin(e)])
                frame = camera.capture(Scene.single(mesh, cls_name=cls), look_at(eye, centre),
                                       seed=int(rng.integers(2**31)), roi=(lo - 0.05, hi + 0.05))
                seg = frame.select((frame["object"] == 0) & frame.finite_mask())
                if occlusion > 0 and seg.n:
                    t = rng.uniform(0, 2 * np.pi)
                    side = seg.xyz[:, :2] @ np.array([np.cos(t), np.sin(t)])
                    seg = seg.select(side <= np.quantile(side, 1.0 - rng.uniform(0, occlusion)))
                if seg.n >= 50:
                    clouds.append(seg)
                    labels.append(cls)
                    azimuths.append(az)
    return clouds, np.asarray(labels), np.asarray(azimuths)


def sim_accuracy(F_train, y_train, F_test, y_test, kernel: str) -> float:
    model = ShapeClassifier(descriptor="precomputed", kernel=kernel).fit(F_train, y_train)
    return float(np.mean(model.predict(F_test) == y_test))


# ----------------------------------------------------------------------------------------------- run
def run(quick: bool):
    rows: list[Measurement] = []
    notes: list[str] = []
    data = load_segments(DATA / "mosd_learn_segments_box_vs_cylinder.npz")
    if quick:
        keep = np.r_[0:8, 40:48]
        data = type(data)([data.clouds[i] for i in keep], data.labels[keep], data.groups[keep])
    typical = data.clouds[int(np.argsort([len(c) for c in data.clouds])[len(data) // 2])]
    for desc in DESCRIPTORS:
        rows.append(measure(f"describe one mOSD segment ({len(typical)} points)", f"mks {desc}",
                            lambda d=desc: describe(typical, d), repeat=3 if quick else 7, is_mks=True))

    notes.append(f"mOSD box vs cylinder ({len(data)} real segments, {len(set(data.groups))} scenes; default C "
                 "and descriptor settings): leave-one-scene-out accuracy | 5-fold stratified group CV "
                 "mean ± std over 3 shuffles")
    features = {d: describe_many(data.clouds, d) for d in DESCRIPTORS}
    for desc in DESCRIPTORS:
        for kernel in KERNELS:
            if quick:
                from sklearn.model_selection import GroupKFold, cross_val_score

                acc = cross_val_score(ShapeClassifier(descriptor="precomputed", kernel=kernel), features[desc],
                                      data.labels, groups=data.groups, cv=GroupKFold(2)).mean()
                notes.append(f"  {desc} / {kernel}: 2-fold group CV {acc:.3f} (quick)")
                continue
            logo, mean, std = mosd_accuracy(features[desc], data.labels, data.groups, kernel)
            notes.append(f"  {desc} / {kernel}: {logo:.3f} | {mean:.3f} ± {std:.3f}")

    az = np.arange(0, 360, 60 if quick else 30)
    els = (30,) if quick else (15, 35, 55)
    step = int(az[1] - az[0])
    conditions = [("near (0.7-1.3 m), whole objects", dict(seed=1)),
                  ("far (1.5-3 m, depth noise 3-14 mm), up to half of each object cut away",
                   dict(seed=2, distance=(1.5, 3.0), occlusion=0.5))]
    for title, kw in conditions:
        clouds, labels, azimuths = simulated_views(az, els, **kw)
        interleaved = (azimuths // step) % 2 == 0
        half = azimuths < 180
        notes.append(f"simulated Kinect views, {title}: {len(set(labels.tolist()))} classes "
                     f"({', '.join(sorted(set(labels)))}), {len(clouds)} views (azimuths every {step}°, "
                     f"elevations {list(els)}°, median {int(np.median([c.n for c in clouds]))} points): accuracy "
                     "trained on even azimuth steps / tested on the odd ones | trained on azimuths < 180° / tested "
                     "on the other half")
        for desc in DESCRIPTORS:
            F = describe_many(clouds, desc)
            for kernel in KERNELS:
                a1 = sim_accuracy(F[interleaved], labels[interleaved], F[~interleaved], labels[~interleaved],
                                  kernel)
                a2 = sim_accuracy(F[half], labels[half], F[~half], labels[~half], kernel)
                notes.append(f"  {desc} / {kernel}: {a1:.3f} | {a2:.3f}")
    defaults = ShapeClassifier()
    notes.append(f"defaults of ShapeClassifier and 'mks classify train': descriptor={defaults.descriptor}, "
                 f"kernel={defaults.kernel}, C={defaults.C:g}")
    return rows, notes


# --------------------------------------------------------------------------------------- settings sweep
SWEEP = [("csh", {}), ("csh", {"flat_tolerance": 0.001}), ("csh", {"flat_tolerance": 0.004}),
         ("csh", {"oriented": True}), ("csh", {"n_distance_bins": 6, "n_angle_bins": 9}),
         ("csh", {"distance": "absolute"}), ("csh", {"max_pairs": 50000}),
         ("ppf", {}), ("ppf", {"oriented": True}), ("ppf", {"n_distance_bins": 4, "n_angle_bins": 6}),
         ("ppf", {"n_distance_bins": 6, "n_angle_bins": 4}), ("esf", {"n_bins": 16}), ("esf", {"n_bins": 64})]


def sweep() -> list[str]:
    """Linear-SVM accuracy of descriptor settings on the far, partial simulated views (the harder set)."""
    clouds, labels, azimuths = simulated_views(np.arange(0, 360, 30), (15, 35, 55), seed=2, distance=(1.5, 3.0),
                                               occlusion=0.5)
    interleaved, half = (azimuths // 30) % 2 == 0, azimuths < 180
    lines = []
    for desc, params in SWEEP:
        F = describe_many(clouds, desc, params)
        a1 = sim_accuracy(F[interleaved], labels[interleaved], F[~interleaved], labels[~interleaved], "linear")
        a2 = sim_accuracy(F[half], labels[half], F[~half], labels[~half], "linear")
        lines.append(f"{desc} {params or '(defaults)'}: {a1:.3f} | {a2:.3f}")
        print(lines[-1], flush=True)
    return lines


if __name__ == "__main__":
    import sys

    if "--sweep" not in sys.argv:
        sys.exit("usage: python -m bench.bench_classify --sweep   (the benchmark itself: python -m bench classify)")
    sweep()
