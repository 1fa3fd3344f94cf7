"""The ORC demo's acquisition: the kernel runs its spec on the simulated scene, stage by stage, and hands back the
frames, the poses between them, and the scene it simulated (the ground truth)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mks.errors import ConfigError
from mks.frame import Frame

__all__ = ["Acquired", "acquire", "configure_kernel", "sensor_viewpoint"]


@dataclasses.dataclass(frozen=True)
class Acquired:
    """What the kernel delivered.

    Attributes
    ----------
    filtered, objects, classified : Frame
        The outputs of the spec's filter, segmentation and classification sensors.
    T_world_base : ndarray, shape (4, 4)
        The robot's pose in the world.
    T_world_frame : ndarray, shape (4, 4)
        Pose of the classified frame's coordinate frame in the world.
    T_frame_filtered : ndarray, shape (4, 4)
        Pose of the filtered frame's coordinates in the classified frame.
    T_world_filtered : ndarray, shape (4, 4)
        Pose of the filtered frame's coordinates in the world.
    viewpoint : ndarray, shape (3,), or None
        Position of the first viewpoint sensor in the classified frame.
    truth : mks.sim.scene.Scene
        The scene the kernel simulated (the kernel's own, not a reloaded copy).
    acquired_points : int
        Rows the kernel's physical sensors delivered.
    events : list of str
        The kernel's event log.
    """

    filtered: Frame
    objects: Frame
    classified: Frame
    T_world_base: np.ndarray
    T_world_frame: np.ndarray
    T_frame_filtered: np.ndarray
    T_world_filtered: np.ndarray
    viewpoint: np.ndarray | None
    truth: object
    acquired_points: int
    events: list


def sim_sensors(kernel) -> list[str]:
    """The kernel's physical sensors driven by the simulator (``driver = "sim"``), in spec order."""
    return [name for name, s in kernel.sensors.items() if getattr(s, "driver_name", "") == "sim"]


def configure_kernel(kernel, settings, classifier_path: Path, spec_path: Path) -> None:
    """Point the simulated sensors at the demo's scene and seed, and the classifier sensor at its model.

    Raises
    ------
    ConfigError
        The spec lacks a sensor the settings name, or has no simulated sensor.
    """
    names = settings.sensors
    for role, name in (("fused", names.fused), ("filtered", names.filtered), ("objects", names.objects),
                       ("classified", names.classified)):
        if name not in kernel.sensors:
            raise ConfigError(f"{spec_path}: the demo needs a logical sensor named {name!r} (its {role} cloud)")
    sims = sim_sensors(kernel)
    if not sims:
        raise ConfigError(f"{spec_path}: the demo needs a physical sensor with driver 'sim'")
    for name in sims:
        kernel.set_params(name, {"scene": settings.scene, "scene_seed": settings.seed})
    kernel.set_params(names.classified, {"model": str(Path(classifier_path).resolve())})


def sensor_viewpoint(kernel, frame_id: str, candidates) -> np.ndarray | None:
    """Position, in ``frame_id``, of the first of ``candidates`` that is a sensor with a pose on the robot."""
    for name in candidates:
        if name in kernel.sensors and hasattr(kernel.sensors[name], "T_base_sensor"):
            T_frame_base = np.linalg.inv(np.asarray(kernel.pose(frame_id), dtype=np.float64))
            return (T_frame_base @ np.asarray(kernel.sensors[name].T_base_sensor))[:3, 3]
    return None


def acquire(kernel, settings, timer) -> Acquired:
    """Run the kernel's sensors stage by stage (``acquire``, ``filter``, ``segment``, ``classify``).

    Parameters
    ----------
    kernel : mks.sensors.Kernel
        Configured by :func:`configure_kernel`.
    settings : DemoSettings
    timer : mks.progress.StageTimer
        Times each stage.

    Returns
    -------
    Acquired
    """
    names = settings.sensors
    with timer.stage("acquire"):
        kernel.acquire(names.fused)
    with timer.stage("filter"):
        filtered = kernel.acquire(names.filtered)
    with timer.stage("segment"):
        objects = kernel.acquire(names.objects)
    with timer.stage("classify"):
        classified = kernel.acquire(names.classified)
    T_world_base = np.asarray(kernel.T_world_base, dtype=np.float64)
    T_base_frame = np.asarray(kernel.pose(classified.frame_id), dtype=np.float64)
    T_base_filtered = np.asarray(kernel.pose(filtered.frame_id), dtype=np.float64)
    T_frame_filtered = np.linalg.inv(T_base_frame) @ T_base_filtered
    # The scene the simulated sensors saw, from the kernel's cache (loaded there by the acquisition).
    truth = kernel.sensors[sim_sensors(kernel)[0]].driver.scene(kernel.cache)
    return Acquired(filtered, objects, classified, T_world_base, T_world_base @ T_base_frame, T_frame_filtered,
                    T_world_base @ T_base_filtered, sensor_viewpoint(kernel, classified.frame_id, names.viewpoint), truth,
                    int(sum(kernel.acquired.values())), [str(e) for e in kernel.events])
