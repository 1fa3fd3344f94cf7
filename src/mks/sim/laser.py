"""A simulated 2-D laser scanner spun on a spindle (Hokuyo UTM-30LX-EW in a Carnegie Robotics MultiSense SL).

Geometry. The sensor frame is the spindle's body frame: x is the spindle axis (forward), y left, z up. The laser
sits on the spindle at ``T_spindle_laser`` (default: on the axis) and scans in its own x-y plane: a beam at scan
angle theta (0 = laser x, positive towards laser y) points along ``(cos theta, sin theta, 0)``. With the spindle at
angle phi (about x, right-handed), a beam's direction in the sensor frame is ``Rx(phi) R_spindle_laser (cos theta,
sin theta, 0)``. Every scan plane contains the spindle axis, so half a turn of the spindle sweeps the whole view
around it, densest straight ahead, as in the MultiSense SL.

Timing. Scans come at ``scan_rate_hz`` (40 Hz); within a scan the mirror turns once per period and the 270 degree
fan takes 3/4 of it, while the spindle keeps turning at ``spindle_speed_deg_s``: each beam gets its own spindle
angle. A frame holds the scan lines of ``sweep_deg`` of spindle rotation (half a turn by default), organized
``(lines, beams)``, with the fields ``range`` (metres, NaN = no return), ``spindle_angle`` (radians, the encoder
angle of that beam), ``time`` (seconds after the frame's stamp) and ground truth; ``meta["line_spindle_angle"]``
lists each line's angle at its first beam.

Noise: Gaussian range noise ``range_noise`` (1 cm; the UTM-30LX-EW is specified at +-3 cm to 10 m) quantised to
``range_resolution`` (1 mm); returns only within [``min_range``, ``max_range``] = [0.1, 30] m and at incidence
below ``max_incidence_deg``.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from mks.errors import ConfigError
from mks.frame import Frame
from mks.schema import FieldSchema, Schema
from mks.sim.scene import Scene
from mks.sim.sensor_base import GT_SCHEMAS, XYZ_SCHEMAS, SimSensor, as_rng, build_frame, cast_rays, check_params, rotate
from mks.transform import check_transform


@dataclasses.dataclass(frozen=True)
class SpinningLaser(SimSensor):
    """Settings of a simulated spinning 2-D laser; :meth:`capture` sweeps it once (see the module docstring).

    Angles in degrees (speeds in degrees per second), lengths in metres.
    """

    fov_deg: float = 270.0
    step_deg: float = 0.25
    min_range: float = 0.1
    max_range: float = 30.0
    scan_rate_hz: float = 40.0
    spindle_speed_deg_s: float = 30.0
    sweep_deg: float = 180.0
    start_angle_deg: float = 0.0
    range_noise: float = 0.01
    range_resolution: float = 0.001
    max_incidence_deg: float = 88.0
    T_spindle_laser: tuple | None = None

    kind = "laser"
    NOISE = ("range_noise", "range_resolution")

    def __post_init__(self):
        check_params(self, positive=("fov_deg", "step_deg", "min_range", "max_range", "scan_rate_hz",
                                     "spindle_speed_deg_s", "sweep_deg"),
                     nonneg=("range_noise", "range_resolution"))
        if self.fov_deg > 360:
            raise ConfigError(f"SpinningLaser: fov_deg must be at most 360, got {self.fov_deg}")
        if self.min_range >= self.max_range:
            raise ConfigError(f"SpinningLaser: min_range ({self.min_range}) must be below max_range "
                              f"({self.max_range})")
        if not 0 < self.max_incidence_deg <= 90:
            raise ConfigError(f"SpinningLaser: max_incidence_deg must be in (0, 90], got {self.max_incidence_deg}")
        if self.T_spindle_laser is not None:
            T = check_transform(self.T_spindle_laser, "SpinningLaser T_spindle_laser")
            object.__setattr__(self, "T_spindle_laser", tuple(map(tuple, T.tolist())))

    @property
    def n_beams(self) -> int:
        return int(round(self.fov_deg / self.step_deg)) + 1

    @property
    def n_lines(self) -> int:
        """Scan lines in one sweep: sweep time times the scan rate."""
        return max(1, int(round(self.sweep_deg / self.spindle_speed_deg_s * self.scan_rate_hz)))

    @property
    def scan_angles(self) -> np.ndarray:
        """Beam angles within a scan, radians, shape (n_beams,)."""
        half = math.radians(self.fov_deg) / 2
        return np.linspace(-half, half, self.n_beams)

    def output_schema(self) -> Schema:
        return Schema(XYZ_SCHEMAS + (
            FieldSchema("range", "float32", unit="m", valid_min=0.0, valid_max=self.max_range * 1.01,
                        resolution=self.range_resolution),
            FieldSchema("spindle_angle", "float32", unit="rad"),
            FieldSchema("time", "float32", unit="s"),
        ) + GT_SCHEMAS)

    def beam_geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per beam of a sweep, in the sensor frame: origins (L*B, 3), unit directions (L*B, 3), spindle angles
        (L*B,) radians and times (L*B,) seconds, lines major."""
        L, B = self.n_lines, self.n_beams
        theta = self.scan_angles
        period = 1.0 / self.scan_rate_hz
        # the mirror turns 360 degrees per period; the fan covers fov_deg of it
        t_beam = (theta - theta[0]) / (2 * math.pi) * period
        t = (np.arange(L)[:, None] * period + t_beam[None, :]).ravel()
        phi = math.radians(self.start_angle_deg) + math.radians(self.spindle_speed_deg_s) * t
        T = np.eye(4) if self.T_spindle_laser is None else np.asarray(self.T_spindle_laser, dtype=np.float64)
        beam_laser = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(B)])
        beam_spindle = np.tile(rotate(beam_laser, T[:3, :3]), (L, 1))
        c, s = np.cos(phi), np.sin(phi)
        # rotate about x by phi: (x, y, z) -> (x, c y - s z, s y + c z)
        dirs = np.column_stack([beam_spindle[:, 0], c * beam_spindle[:, 1] - s * beam_spindle[:, 2],
                                s * beam_spindle[:, 1] + c * beam_spindle[:, 2]])
        o = T[:3, 3]
        origins = np.column_stack([np.full(L * B, o[0]), c * o[1] - s * o[2], s * o[1] + c * o[2]])
        return origins, dirs, phi, t

    def capture(self, scene: Scene, T_world_sensor: np.ndarray, *, seed=0, stamp: float = 0.0,
                roi=None) -> Frame:
        """Sweep the spindle once and assemble the scan lines into a 3-D cloud, organized ``(n_lines, n_beams)``.

        ``T_world_sensor`` is the spindle frame's pose (x = spindle axis), held still during the sweep; ``stamp``
        is the time of the first beam; ``seed`` and ``roi`` are as for :meth:`~mks.sim.rgbd.RGBDCamera.capture`.
        See the module docstring for the fields.
        """
        rng = as_rng(seed)
        T = check_transform(T_world_sensor, "T_world_sensor")
        o_s, d_s, phi, t = self.beam_geometry()
        origins = rotate(o_s, T[:3, :3]) + T[:3, 3]
        dirs = rotate(d_s, T[:3, :3])
        hits, n_cast = cast_rays(scene, origins, dirs, roi)
        rng_true = hits.t
        valid = hits.hit & (rng_true >= self.min_range) & (rng_true <= self.max_range)
        valid &= hits.cos_incidence > math.cos(math.radians(self.max_incidence_deg))
        r = rng_true.copy()
        if self.range_noise > 0:
            r[valid] += rng.normal(0.0, self.range_noise, int(valid.sum()))
        if self.range_resolution > 0:
            r = np.round(r / self.range_resolution) * self.range_resolution
        valid &= (r >= self.min_range) & (r <= self.max_range)
        r = np.where(valid, r, np.nan)
        xyz = np.full((len(r), 3), np.nan)
        xyz[valid] = origins[valid] + dirs[valid] * r[valid, None]
        fields = {"x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32),
                  "z": xyz[:, 2].astype(np.float32), "range": r.astype(np.float32),
                  "spindle_angle": phi.astype(np.float32), "time": t.astype(np.float32),
                  "object": np.where(valid, hits.object, -1).astype(np.int32),
                  "class": np.where(valid, hits.cls, -1).astype(np.int32)}
        line_angles = phi.reshape(self.n_lines, self.n_beams)[:, 0]
        return build_frame(fields, self.output_schema().values(), shape=(self.n_lines, self.n_beams),
                           T_world_sensor=T, scene=scene, sensor=self, seed=seed, stamp=stamp, rays_cast=n_cast,
                           extra_meta={"line_spindle_angle": line_angles.tolist(),
                                       "scan_angles": self.scan_angles.tolist()})
