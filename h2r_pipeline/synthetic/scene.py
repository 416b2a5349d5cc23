"""Scene of a synthetic demonstration: camera, light, table and a non-overlapping object layout.

All random choices draw from one ``numpy.random.Generator`` so a video is a function of its
seed. The table top is the plane z = 0, its centre the world origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from h2r_pipeline.vocabulary import COLOURS, Category

#: Table half extents (m); its top is z = 0.
TABLE_HALF = (0.8, 0.6, 0.025)
#: Region of the table centre where objects are laid out (half extents, m).
LAYOUT_HALF = (0.2, 0.14)
#: Camera elevation range (deg above the table plane) and distance range (m).
ELEVATION_DEG = (35.0, 65.0)
YAW_DEG = (-40.0, 40.0)
DISTANCE_M = (0.45, 0.65)
FOV_DEG = (50.0, 60.0)

#: Table and floor tones: wood, greys, off-white, muted blue/green.
TABLE_TONES = ((0.62, 0.47, 0.33), (0.45, 0.33, 0.22), (0.55, 0.55, 0.55), (0.35, 0.35, 0.38),
               (0.82, 0.80, 0.74), (0.40, 0.48, 0.55), (0.42, 0.52, 0.42), (0.72, 0.62, 0.50))


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking at ``target``; matrices in PyBullet's column-major lists."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov: float
    width: int
    height: int
    near: float = 0.02
    far: float = 4.0

    @property
    def view(self) -> list[float]:
        return list(p.computeViewMatrix(self.eye, self.target, (0.0, 0.0, 1.0)))

    @property
    def projection(self) -> list[float]:
        return list(p.computeProjectionMatrixFOV(self.fov, self.width / self.height,
                                                 self.near, self.far))

    def _vp(self) -> np.ndarray:
        v = np.asarray(self.view).reshape(4, 4).T
        pr = np.asarray(self.projection).reshape(4, 4).T
        return pr @ v

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) to pixel coordinates (N, 2), x right, y down."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        clip = self._vp() @ np.c_[pts, np.ones(len(pts))].T
        ndc = clip[:3] / clip[3]
        u = (ndc[0] + 1.0) / 2.0 * self.width
        v = (1.0 - ndc[1]) / 2.0 * self.height
        return np.stack([u, v], axis=1)

    def ray_to_plane(self, u: float, v: float, z: float) -> np.ndarray:
        """The point at height ``z`` seen at pixel ``(u, v)`` (may lie outside the image)."""
        inv = np.linalg.inv(self._vp())
        ndc_x, ndc_y = 2.0 * u / self.width - 1.0, 1.0 - 2.0 * v / self.height
        a = inv @ np.array([ndc_x, ndc_y, -1.0, 1.0])
        b = inv @ np.array([ndc_x, ndc_y, 1.0, 1.0])
        a, b = a[:3] / a[3], b[:3] / b[3]
        t = (z - a[2]) / (b[2] - a[2])
        return a + t * (b - a)

    def image_right(self) -> np.ndarray:
        """Unit vector on the table plane that points image-right."""
        fwd = np.asarray(self.target) - np.asarray(self.eye)
        right = np.cross(fwd, (0.0, 0.0, 1.0))
        right[2] = 0.0
        return right / np.linalg.norm(right)

    def forward_on_table(self) -> np.ndarray:
        """Unit vector on the table plane pointing away from the camera."""
        fwd = np.asarray(self.target, dtype=float) - np.asarray(self.eye)
        fwd[2] = 0.0
        return fwd / np.linalg.norm(fwd)

    def in_view(self, points: np.ndarray, margin: float = 0.06) -> bool:
        """Whether all points project inside the image, ``margin`` of its size from the edges."""
        uv = self.project(points)
        mx, my = margin * self.width, margin * self.height
        return bool(np.all((uv[:, 0] > mx) & (uv[:, 0] < self.width - mx)
                           & (uv[:, 1] > my) & (uv[:, 1] < self.height - my)))


def sample_camera(rng: np.random.Generator, target: np.ndarray, size: tuple[int, int],
                  distance_boost: float = 0.0) -> Camera:
    """A camera looking down at ``target`` from 35-65 degrees elevation, some yaw."""
    el = math.radians(rng.uniform(*ELEVATION_DEG))
    yaw = math.radians(-90.0 + rng.uniform(*YAW_DEG))  # camera on the -y side of the table
    dist = rng.uniform(*DISTANCE_M) + distance_boost
    eye = (target[0] + dist * math.cos(el) * math.cos(yaw),
           target[1] + dist * math.cos(el) * math.sin(yaw),
           target[2] + dist * math.sin(el))
    return Camera(tuple(float(x) for x in eye), tuple(float(x) for x in target),
                  float(rng.uniform(*FOV_DEG)), int(size[0]), int(size[1]))


@dataclass(frozen=True)
class Light:
    """Directional light and shading coefficients passed to ``getCameraImage``."""

    direction: tuple[float, float, float]
    colour: tuple[float, float, float]
    ambient: float
    diffuse: float
    specular: float
    shadow: bool

    def kwargs(self) -> dict:
        return {"lightDirection": list(self.direction), "lightColor": list(self.colour),
                "lightAmbientCoeff": self.ambient, "lightDiffuseCoeff": self.diffuse,
                "lightSpecularCoeff": self.specular, "shadow": int(self.shadow)}


def sample_light(rng: np.random.Generator) -> Light:
    """A light from a random direction above the table, slightly tinted."""
    az, el = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(35, 80))
    direction = (math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el))
    tint = np.clip(1.0 - rng.uniform(0, 0.12, 3), 0, 1)
    return Light(tuple(float(x) for x in direction), tuple(float(x) for x in tint),
                 float(rng.uniform(0.45, 0.7)), float(rng.uniform(0.35, 0.6)),
                 float(rng.uniform(0.0, 0.25)), bool(rng.random() < 0.5))


def jitter_colour(rng: np.random.Generator, rgb, amount: float = 0.05) -> tuple[float, ...]:
    """``rgb`` with a small random offset per channel, clipped to [0, 1]."""
    return tuple(float(x) for x in np.clip(np.asarray(rgb) + rng.uniform(-amount, amount, 3),
                                           0.0, 1.0))


def object_colour(rng: np.random.Generator, colour: str) -> tuple[float, ...]:
    """The RGB of a colour word with a little variation, so colours are not one exact value."""
    return jitter_colour(rng, COLOURS[colour], 0.04)


def footprint_radius(category: Category) -> float:
    """Radius (m) of the circle that covers a category's footprint at any yaw."""
    return 0.5 * math.hypot(category.size[0], category.size[1])


class Layout:
    """Rejection sampling of non-overlapping footprints in the layout region."""

    def __init__(self, rng: np.random.Generator, half: tuple[float, float] = LAYOUT_HALF):
        self.rng = rng
        self.half = half
        self.circles: list[tuple[np.ndarray, float]] = []

    def free(self, xy: np.ndarray, radius: float, clearance: float = 0.015) -> bool:
        if abs(xy[0]) > self.half[0] + 0.05 or abs(xy[1]) > self.half[1] + 0.05:
            return False
        return all(np.linalg.norm(xy - c) >= radius + r + clearance for c, r in self.circles)

    def reserve(self, xy: np.ndarray, radius: float) -> None:
        self.circles.append((np.asarray(xy, dtype=float), float(radius)))

    def sample(self, radius: float, tries: int = 200) -> np.ndarray | None:
        """A free centre for a footprint of ``radius``, reserved; None when the table is full."""
        hx, hy = self.half
        for _ in range(tries):
            xy = np.array([self.rng.uniform(-hx + radius, hx - radius),
                           self.rng.uniform(-hy + radius, hy - radius)])
            if self.free(xy, radius):
                self.reserve(xy, radius)
                return xy
        return None


def build_table(client: int) -> tuple[int, int]:
    """The table box (top at z = 0) and a floor plane below it; returns their body ids."""
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(TABLE_HALF), physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(TABLE_HALF), physicsClientId=client)
    table = p.createMultiBody(0.0, col, vis, [0, 0, -TABLE_HALF[2]], physicsClientId=client)
    half = [4.0, 4.0, 0.01]
    fcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    fvis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    floor = p.createMultiBody(0.0, fcol, fvis, [0, 0, -0.75], physicsClientId=client)
    return table, floor
