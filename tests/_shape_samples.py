"""Analytic surface samples for the classification tests: boxes, cylinders and spheres with known class.

Each function returns points (n, 3) in metres, uniformly distributed over the surface by area, with Gaussian
noise; the class of a sample is the function that drew it, which is the tests' ground truth.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def box(rng: np.random.Generator, size=(0.2, 0.15, 0.1), n: int = 1500, noise: float = 0.001) -> np.ndarray:
    sx, sy, sz = size
    faces = [(sy * sz, 0), (sx * sz, 1), (sx * sy, 2)]
    area = np.array([a for a, _ in faces] * 2)
    which = rng.choice(6, n, p=area / area.sum())
    p = (rng.random((n, 3)) - 0.5) * np.array(size)
    axis = which % 3
    sign = np.where(which < 3, 0.5, -0.5)
    p[np.arange(n), axis] = sign * np.array(size)[axis]
    return p + rng.normal(0, noise, p.shape)


def cylinder(rng: np.random.Generator, radius: float = 0.05, height: float = 0.2, n: int = 1500,
             noise: float = 0.001) -> np.ndarray:
    t = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-height / 2, height / 2, n)
    p = np.column_stack([radius * np.cos(t), radius * np.sin(t), z])
    return p + rng.normal(0, noise, p.shape)


def sphere(rng: np.random.Generator, radius: float = 0.08, n: int = 1500, noise: float = 0.001) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    p = radius * v / np.linalg.norm(v, axis=1, keepdims=True)
    return p + rng.normal(0, noise, p.shape)


def random_pose(rng: np.random.Generator, p: np.ndarray, *, offset=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``p`` turned by a random rotation and moved to ``offset`` plus a little jitter."""
    R = Rotation.random(random_state=rng).as_matrix()
    return p @ R.T + np.asarray(offset) + rng.normal(0, 0.05, 3)


def dataset(rng: np.random.Generator, per_class: int = 6, n: int = 800) -> tuple[list[np.ndarray], np.ndarray]:
    """``per_class`` randomly sized and posed samples of each of box, cylinder and sphere, with their labels."""
    clouds, labels = [], []
    for _ in range(per_class):
        clouds.append(random_pose(rng, box(rng, rng.uniform(0.08, 0.25, 3), n)))
        labels.append("box")
        clouds.append(random_pose(rng, cylinder(rng, rng.uniform(0.03, 0.07), rng.uniform(0.1, 0.25), n)))
        labels.append("cylinder")
        clouds.append(random_pose(rng, sphere(rng, rng.uniform(0.04, 0.1), n)))
        labels.append("sphere")
    return clouds, np.asarray(labels)
