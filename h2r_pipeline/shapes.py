"""PyBullet bodies for the object catalogue of ``vocabulary``, shared by both stages.

The synthetic demonstrations and the robot world build the same objects from a category's
``shape`` and ``size`` so that what the captioner names is what the robot grasps.

Frame convention: a body's base frame (the position PyBullet reports and resets) is the
geometric centre of the category's (x, y, z) extent, with the inertial frame on it. Resting
upright, the bottom is at ``position.z - size_z / 2`` and the top at ``position.z + size_z / 2``,
so an object on a surface at height ``h`` rests at ``h + object_half_height(category)``.
Containers (bowl, cup, tray, plate) are compounds of thin boxes and discs around the same centre.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from h2r_pipeline.storage.atomic import atomic_write_text
from h2r_pipeline.vocabulary import Category

#: The shapes the builders know, as used in ``Category.shape``.
SHAPES: tuple[str, ...] = (
    "box", "sphere", "cylinder", "capsule", "ellipsoid", "bowl", "plate", "tray", "cup", "ring",
)

#: Wall thickness of containers (m).
WALL = 0.006
#: Fraction of a plate's height taken by its base disc (the rest is the rim).
PLATE_BASE_FRACTION = 0.5
#: PyBullet's compound visual shapes crash (segfault) beyond this many parts.
MAX_PARTS = 16
#: Bullet's collision margin around convex hulls (m).
HULL_MARGIN = 0.001
#: Density used for masses (kg/m^3 of the bounding box), clipped to a per-role range.
PICKABLE_DENSITY = 600.0
PICKABLE_MASS_RANGE = (0.05, 0.3)
PLACEABLE_DENSITY = 800.0
PLACEABLE_MASS_RANGE = (0.3, 1.5)


def object_half_height(category: Category) -> float:
    """Height of the body origin above its bottom when resting upright (size_z / 2)."""
    return category.size[2] / 2.0


def support_height(category: Category) -> float:
    """Height above a body's bottom at which something placed on or into it rests.

    The inner floor for containers (bowl, cup, tray: one wall thickness; plate: its base
    disc), the top for everything else.
    """
    if category.shape in ("bowl", "cup", "tray"):
        return WALL
    if category.shape == "plate":
        return category.size[2] * PLATE_BASE_FRACTION
    return category.size[2]


def object_mass(category: Category) -> float:
    """A plausible mass (kg) from the bounding-box volume, light for pickables, heavier placeables."""
    volume = float(np.prod(category.size))
    if category.role == "pickable":
        lo, hi = PICKABLE_MASS_RANGE
        return float(np.clip(PICKABLE_DENSITY * volume, lo, hi))
    lo, hi = PLACEABLE_MASS_RANGE
    return float(np.clip(PLACEABLE_DENSITY * volume, lo, hi))


@dataclass
class _Part:
    """One primitive of a compound body, posed in the body's centre frame."""

    geom: int
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orn: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    half_extents: tuple[float, float, float] | None = None
    radius: float | None = None
    length: float | None = None
    vertices: list[list[float]] | None = None
    indices: list[int] | None = None
    normals: list[list[float]] | None = None
    mesh_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


def _box(pos, half, orn=(0.0, 0.0, 0.0, 1.0)) -> _Part:
    return _Part(p.GEOM_BOX, tuple(pos), tuple(orn), half_extents=tuple(half))


def _cyl(pos, radius, length) -> _Part:
    return _Part(p.GEOM_CYLINDER, tuple(pos), radius=radius, length=length)


def _ring_of_boxes(n: int, radius: float, z: float, tangential: float, radial: float,
                   height: float, tilt: float = 0.0) -> list[_Part]:
    """``n`` boxes around the z axis at ``radius``; ``tilt`` leans them outward (rad)."""
    parts = []
    for k in range(n):
        yaw = 2.0 * math.pi * k / n
        orn = p.getQuaternionFromEuler((0.0, tilt, yaw))
        pos = (radius * math.cos(yaw), radius * math.sin(yaw), z)
        parts.append(_box(pos, (radial / 2, tangential / 2, height / 2), orn))
    return parts


def ellipsoid_mesh(size: Sequence[float], flat: float = 0.8, n_lat: int = 10,
                   n_lon: int = 16) -> tuple[list[list[float]], list[int], list[list[float]]]:
    """Vertices, triangle indices and normals of an ellipsoid with a small flat bottom.

    The ellipsoid is cut at ``-flat`` of its lower semi-axis so it rests upright (a round
    bottom would topple tall shapes such as an egg), then scaled to span exactly ``size``.
    """
    a, b, c = (s / 2.0 for s in size)
    rows = np.linspace(0.0, math.acos(-flat), n_lat + 1)  # polar angle from the top pole
    verts: list[list[float]] = []
    normals: list[list[float]] = []
    for th in rows:
        s, zr = math.sin(th), math.cos(th)  # zr in [-flat, 1], rescaled to [-c, c]
        z = -c + (zr + flat) / (1.0 + flat) * 2.0 * c
        for j in range(n_lon):
            ph = 2.0 * math.pi * j / n_lon
            verts.append([a * s * math.cos(ph), b * s * math.sin(ph), z])
            nrm = np.array([s * math.cos(ph) / a, s * math.sin(ph) / b, zr / c])
            normals.append((nrm / np.linalg.norm(nrm)).tolist())
    top = len(verts)
    verts.append([0.0, 0.0, c])
    normals.append([0.0, 0.0, 1.0])
    bottom = len(verts)
    verts.append([0.0, 0.0, -c])
    normals.append([0.0, 0.0, -1.0])
    idx: list[int] = []
    n_rows = len(rows)
    for i in range(n_rows - 1):
        for j in range(n_lon):
            j2 = (j + 1) % n_lon
            v00, v01 = i * n_lon + j, i * n_lon + j2
            v10, v11 = (i + 1) * n_lon + j, (i + 1) * n_lon + j2
            idx += [v00, v10, v11, v00, v11, v01]
    for j in range(n_lon):  # top cap (row 0 is the degenerate pole ring) and flat bottom
        j2 = (j + 1) % n_lon
        idx += [top, j, j2]
        last = (n_rows - 1) * n_lon
        idx += [bottom, last + j2, last + j]
    return verts, idx, normals


@functools.cache
def ellipsoid_obj_path() -> str:
    """An OBJ file of the unit flat-bottomed ellipsoid, written once per process.

    PyBullet's EGL renderer draws meshes only from files (not from ``vertices=``), so the
    visual shape loads this file with ``meshScale`` = size. Written atomically to a cache dir.
    """
    verts, idx, normals = ellipsoid_mesh((1.0, 1.0, 1.0))
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in normals]
    lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}"
              for a, b, c in zip(idx[0::3], idx[1::3], idx[2::3], strict=True)]
    text = "\n".join(lines) + "\n"
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    cache = Path(os.environ.get("XDG_CACHE_HOME", tempfile.gettempdir())) / "h2r_pipeline"
    path = cache / f"ellipsoid_{digest}.obj"
    if not path.exists():
        atomic_write_text(path, text)
    return str(path)


def _parts(category: Category) -> list[_Part]:
    """The primitives of a category, centred on its bounding box."""
    sx, sy, sz = category.size
    shape = category.shape
    if shape == "box":
        return [_box((0, 0, 0), (sx / 2, sy / 2, sz / 2))]
    if shape == "sphere":
        return [_Part(p.GEOM_SPHERE, radius=min(sx, sy, sz) / 2)]
    if shape == "cylinder":
        return [_cyl((0, 0, 0), min(sx, sy) / 2, sz)]
    if shape == "capsule":
        # lying along x: radius from the smaller cross-section, total length sx
        r = min(sy, sz) / 2
        orn = p.getQuaternionFromEuler((0.0, math.pi / 2, 0.0))
        return [_Part(p.GEOM_CAPSULE, orn=orn, radius=r, length=max(sx - 2 * r, 1e-3))]
    if shape == "ellipsoid":
        v, i, n = ellipsoid_mesh(category.size)
        return [_Part(p.GEOM_MESH, vertices=v, indices=i, normals=n,
                      mesh_scale=tuple(category.size))]
    return _vessel_parts(category)


def _vessel_parts(category: Category) -> list[_Part]:
    """The walls and base of the open shapes (bowl, cup, plate, tray, ring), centred."""
    sx, sy, sz = category.size
    hz = sz / 2.0
    shape = category.shape
    if shape == "bowl":
        # flat base disc and 14 walls leaning outward, top outer radius sx/2
        tilt = math.radians(30.0)
        base_t = WALL
        r_top = min(sx, sy) / 2 - WALL / 2
        wall_h = (sz - base_t) / math.cos(tilt)
        r_mid = r_top - (sz - base_t) / 2 * math.tan(tilt)
        r_base = r_top - (sz - base_t) * math.tan(tilt)
        n = 14
        tang = 2 * math.pi * r_top / n * 1.05
        parts = [_cyl((0, 0, -hz + base_t / 2), r_base + WALL, base_t)]
        parts += _ring_of_boxes(n, r_mid, -hz + base_t + (sz - base_t) / 2, tang, WALL,
                                wall_h, tilt=tilt)
        return parts
    if shape == "cup":
        base_t = WALL
        r = min(sx, sy) / 2 - WALL / 2
        n = 12
        tang = 2 * math.pi * r / n * 1.08
        parts = [_cyl((0, 0, -hz + base_t / 2), r + WALL / 2, base_t)]
        parts += _ring_of_boxes(n, r, base_t / 2, tang, WALL, sz - base_t)
        return parts
    if shape == "plate":
        base_t = sz * PLATE_BASE_FRACTION
        r = min(sx, sy) / 2
        n = 14
        tang = 2 * math.pi * r / n * 1.08
        parts = [_cyl((0, 0, -hz + base_t / 2), r - WALL / 2, base_t)]
        parts += _ring_of_boxes(n, r - WALL / 2, base_t / 2, tang, WALL, sz - base_t)
        return parts
    if shape == "tray":
        base_t = WALL
        wall_h = sz - base_t
        zc = -hz + base_t + wall_h / 2
        return [
            _box((0, 0, -hz + base_t / 2), (sx / 2, sy / 2, base_t / 2)),
            _box(((sx - WALL) / 2, 0, zc), (WALL / 2, sy / 2, wall_h / 2)),
            _box((-(sx - WALL) / 2, 0, zc), (WALL / 2, sy / 2, wall_h / 2)),
            _box((0, (sy - WALL) / 2, zc), (sx / 2 - WALL, WALL / 2, wall_h / 2)),
            _box((0, -(sy - WALL) / 2, zc), (sx / 2 - WALL, WALL / 2, wall_h / 2)),
        ]
    if shape == "ring":
        tube = min(sx, sy) * 0.22
        r = min(sx, sy) / 2 - tube / 2
        n = 10
        tang = 2 * math.pi * r / n * 1.1
        return _ring_of_boxes(n, r, 0.0, tang, tube, sz)
    raise ValueError(f"category {category.name!r}: unknown shape {shape!r}; "
                     f"expected one of {', '.join(SHAPES)}")


def _geom_kwargs(part: _Part, visual: bool) -> dict:
    kw: dict = {"shapeType": part.geom}
    if part.half_extents is not None:
        kw["halfExtents"] = list(part.half_extents)
    if part.radius is not None:
        kw["radius"] = part.radius
    if part.length is not None:
        kw["length" if visual else "height"] = part.length
    if part.vertices is not None:
        if visual:  # from a file: the EGL renderer ignores meshes given as vertices
            kw["fileName"] = ellipsoid_obj_path()
            kw["meshScale"] = list(part.mesh_scale)
        else:  # Bullet pads convex hulls by its collision margin: shrink by it to rest at size_z/2
            kw["vertices"] = (np.asarray(part.vertices)
                              - HULL_MARGIN * np.asarray(part.normals)).tolist()
    return kw


def create_object_body(client: int, category: Category, rgb: tuple[float, float, float],
                       position: Sequence[float],
                       orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
                       mass: float | None = None, fixed: bool = False) -> int:
    """Build a PyBullet multibody for ``category`` in ``client`` and return its body id.

    ``position`` is the geometric centre (bottom at ``z - size_z / 2`` when upright);
    ``mass`` defaults to :func:`object_mass`; ``fixed`` makes a static body (mass 0).
    """
    parts = _parts(category)
    rgba = [float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0]
    if len(parts) == 1:
        part = parts[0]
        col = p.createCollisionShape(
            **_geom_kwargs(part, visual=False), collisionFramePosition=list(part.pos),
            collisionFrameOrientation=list(part.orn), physicsClientId=client)
        vis = p.createVisualShape(
            **_geom_kwargs(part, visual=True), visualFramePosition=list(part.pos),
            visualFrameOrientation=list(part.orn), rgbaColor=rgba, physicsClientId=client)
    else:
        if len(parts) > MAX_PARTS:
            raise ValueError(f"category {category.name!r}: {len(parts)} parts, PyBullet "
                             f"takes at most {MAX_PARTS} in one compound")
        if any(pt.geom not in (p.GEOM_BOX, p.GEOM_CYLINDER) for pt in parts):
            raise ValueError(f"category {category.name!r}: compound parts must be boxes/cylinders")
        types = [pt.geom for pt in parts]
        half = [list(pt.half_extents or (0.0, 0.0, 0.0)) for pt in parts]
        radii = [pt.radius or 0.0 for pt in parts]
        lengths = [pt.length or 0.0 for pt in parts]
        poss = [list(pt.pos) for pt in parts]
        orns = [list(pt.orn) for pt in parts]
        col = p.createCollisionShapeArray(
            shapeTypes=types, halfExtents=half, radii=radii, lengths=lengths,
            collisionFramePositions=poss, collisionFrameOrientations=orns,
            physicsClientId=client)
        vis = p.createVisualShapeArray(
            shapeTypes=types, halfExtents=half, radii=radii, lengths=lengths,
            visualFramePositions=poss, visualFrameOrientations=orns,
            rgbaColors=[rgba] * len(parts), physicsClientId=client)
    if col < 0 or vis < 0:
        raise RuntimeError(f"category {category.name!r}: PyBullet failed to create its shapes")
    body_mass = 0.0 if fixed else (object_mass(category) if mass is None else float(mass))
    body = p.createMultiBody(
        baseMass=body_mass, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
        basePosition=list(position), baseOrientation=list(orientation),
        physicsClientId=client)
    round_shape = category.shape in ("sphere", "capsule", "ellipsoid", "cylinder")
    p.changeDynamics(body, -1, lateralFriction=0.9,
                     rollingFriction=0.002 if round_shape else 0.0,
                     spinningFriction=0.002, physicsClientId=client)
    return body
