"""The tabletop scene: table, a pool of catalogue objects, randomised layouts.

Frames (all in metres, the robot base frame = world frame, z up): the table top is the plane
``z = table_height``; the square table of side ``table_size`` is centred at ``table_centre``
(x, y) in front of the robot (-y). Object bodies come from ``h2r_pipeline.shapes`` with their
origin at the centre of their extent, so an upright object rests at
``table_height + size_z / 2``.

Speed: a ``Scene`` builds its object pool once (a few bodies per category) and each layout only
recolours, re-poses and puts to sleep the bodies it uses; unused bodies are parked, asleep, on a
grid far from the table. The authors' env reloads the whole world every episode instead.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from h2r_pipeline import shapes, vocabulary
from h2r_pipeline.settings import N_OBJECTS
from h2r_pipeline.vocabulary import Category

#: Where unused pool bodies wait (x offset of the parking grid, m).
PARK_X = 20.0


@dataclass(frozen=True)
class SceneConfig:
    """Table geometry and how layouts are drawn.

    The paper's table is 60 x 60 cm; the authors' code uses 50 x 50 (``table_size=0.5``).
    """

    #: side of the square table (m)
    table_size: float = 0.6
    #: table centre (x, y) in the base frame (m): in front of the arm, which faces -y
    table_centre: tuple[float, float] = (0.0, -0.5)
    #: table-top height in the base frame (m)
    table_height: float = 0.0
    #: objects in a scene (the paper: 19 sampled from the training set)
    n_objects: int = N_OBJECTS
    #: how many of them are placeables; None: a fifth of the scene, at least 1
    n_placeable: int | None = None
    #: which catalogue set objects come from ("standard" for training, "novel" for zero-shot)
    object_set: str = "standard"
    #: free gap between object footprints (m)
    min_gap: float = 0.01
    #: task objects (target and place) lie this far (m) from the base axis, where a top-down
    #: suction grasp is comfortably reachable
    task_radius: tuple[float, float] = (0.3, 0.72)
    #: ... within this range of bearings around the base (degrees from +x; the table lies
    #: between about -146 and -34) ...
    task_bearing: tuple[float, float] = (-130.0, -50.0)
    #: ... and the place at most this many degrees of base rotation from the target, so a
    #: carry fits the 100-step episode at the 0.03 rad/step joint speed
    max_carry_bearing: float = 60.0
    #: copies of each category in the body pool (bounds how often one category appears)
    copies_per_category: int = 3
    #: rejection-sampling tries per object before it is left out of the scene
    max_tries: int = 300

    @property
    def placeables(self) -> int:
        if self.n_placeable is not None:
            return self.n_placeable
        return max(1, round(self.n_objects / 5))

    def validate(self) -> None:
        if self.n_objects < 1:
            raise ValueError(f"n_objects must be >= 1, got {self.n_objects}")
        if not 0 <= self.placeables <= self.n_objects:
            raise ValueError(f"n_placeable={self.placeables} must lie in [0, n_objects]")
        if self.object_set not in ("standard", "novel"):
            raise ValueError(f"object_set must be 'standard' or 'novel', got {self.object_set!r}")
        if self.table_size <= 0:
            raise ValueError(f"table_size must be positive, got {self.table_size}")


@dataclass
class SceneObject:
    """One body in the scene: catalogue category, colour word, body id, footprint radius."""

    category: Category
    colour: str
    body: int
    radius: float

    @property
    def phrase(self) -> str:
        return vocabulary.object_phrase(self.colour, self.category.name)

    @property
    def half_height(self) -> float:
        return shapes.object_half_height(self.category)


@dataclass
class Layout:
    """The objects of one episode; ``target`` and ``place`` are indices into ``objects``."""

    objects: list[SceneObject] = field(default_factory=list)
    target: int | None = None
    place: int | None = None

    def by_phrase(self, phrase: str) -> SceneObject:
        for o in self.objects:
            if o.phrase == phrase:
                return o
        raise KeyError(f"no {phrase!r} in the scene")


def footprint_radius(category: Category) -> float:
    """Radius of the disc an object covers at any yaw (half the diagonal for boxy shapes)."""
    sx, sy, _ = category.size
    if category.shape in ("box", "tray"):
        return 0.5 * math.hypot(sx, sy)
    return 0.5 * max(sx, sy)


def grasp_offset(category: Category) -> np.ndarray:
    """Top point a suction cup should touch, in the object's centre frame.

    The top centre for solid shapes; the rim for open shapes (cup, ring) whose centre is empty.
    """
    sx, sy, sz = category.size
    if category.shape == "cup":
        return np.array([min(sx, sy) / 2 - shapes.WALL / 2, 0.0, sz / 2])
    if category.shape == "ring":
        tube = min(sx, sy) * 0.22
        return np.array([min(sx, sy) / 2 - tube / 2, 0.0, sz / 2])
    if category.shape == "capsule":
        return np.array([0.0, 0.0, min(sy, sz) / 2])
    if category.shape == "sphere":
        return np.array([0.0, 0.0, min(sx, sy, sz) / 2])
    return np.array([0.0, 0.0, sz / 2])


class Scene:
    """A table and a reusable pool of catalogue bodies in one PyBullet client."""

    def __init__(self, client: int, config: SceneConfig = SceneConfig()) -> None:
        config.validate()
        self.client = client
        self.config = config
        cats = vocabulary.categories(config.object_set)  # type: ignore[arg-type]
        # the pool holds every category so that commands may name any object; random
        # extras come from the configured set only
        self.pickable = [c for c in cats if c.role == "pickable"]
        self.placeable = [c for c in cats if c.role == "placeable"]
        if not self.pickable:
            raise ValueError(f"object set {config.object_set!r} has no pickable category")
        self.plane = self._make_table()
        self.pool: dict[str, list[int]] = {}
        self._park: dict[int, tuple[float, float, float]] = {}
        slot = 0
        for cat in vocabulary.categories():
            copies = config.copies_per_category
            bodies = []
            for _ in range(copies):
                pos = self._park_position(slot, cat)
                body = shapes.create_object_body(client, cat, vocabulary.COLOURS[cat.colours[0]],
                                                 pos)
                self._park[body] = pos
                bodies.append(body)
                slot += 1
            self.pool[cat.name] = bodies
        self.body_category: dict[int, Category] = {
            b: vocabulary.CATEGORIES[name] for name, bs in self.pool.items() for b in bs}
        self.layout = Layout()
        self.park_all()

    # -- construction ----------------------------------------------------------------------
    def _make_table(self) -> int:
        """A static plane at the table height (the 'ground' of collision checks) and a
        visual-only square showing the table area."""
        c, cfg = self.client, self.config
        col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        floor = p.createVisualShape(p.GEOM_BOX, halfExtents=[3.0, 3.0, 0.0005],
                                    rgbaColor=[0.75, 0.75, 0.72, 1], physicsClientId=c)
        plane = p.createMultiBody(0, col, floor, [0, 0, cfg.table_height], physicsClientId=c)
        half = cfg.table_size / 2
        top = p.createVisualShape(p.GEOM_BOX, halfExtents=[half, half, 0.0005],
                                  rgbaColor=[0.55, 0.42, 0.30, 1], physicsClientId=c)
        cx, cy = cfg.table_centre
        p.createMultiBody(0, -1, top, [cx, cy, cfg.table_height + 0.001], physicsClientId=c)
        p.changeDynamics(plane, -1, lateralFriction=0.9, physicsClientId=c)
        return plane

    def _park_position(self, slot: int, cat: Category) -> tuple[float, float, float]:
        row, col = divmod(slot, 10)
        return (PARK_X + 0.3 * col, 0.3 * row, self.config.table_height
                + shapes.object_half_height(cat))

    # -- bounds ----------------------------------------------------------------------------
    @property
    def table_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) x-y corners of the table."""
        cx, cy = self.config.table_centre
        h = self.config.table_size / 2
        return np.array([cx - h, cy - h]), np.array([cx + h, cy + h])

    def rest_position(self, category: Category, xy: Sequence[float]) -> np.ndarray:
        """Centre of an upright object resting on the table at (x, y)."""
        return np.array([xy[0], xy[1], self.config.table_height
                         + shapes.object_half_height(category)])

    # -- layouts ---------------------------------------------------------------------------
    def park_all(self) -> None:
        """Move every pool body off the table with its collisions off (it then costs the
        solver nothing; it may drift under gravity until the next layout re-parks it)."""
        for body, pos in self._park.items():
            p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=self.client)
            self._pose(body, pos, (0.0, 0.0, 0.0, 1.0))

    def _pose(self, body: int, pos: Sequence[float], orn: Sequence[float]) -> None:
        """Teleport a body at rest and let it sleep until something touches it."""
        c = self.client
        p.resetBasePositionAndOrientation(body, list(pos), list(orn), physicsClientId=c)
        p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING,
                         physicsClientId=c)
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=c)

    def sample_layout(self, rng: np.random.Generator, task: str,
                      target: tuple[str, str] | None = None,
                      place: tuple[str, str] | None = None, draw_place: bool | None = None
                      ) -> Layout:
        """Draw and pose the objects of one episode.

        ``target`` and ``place`` are (colour, category) pairs the scene must contain; missing
        ones are drawn at random (a place only for move and put, unless ``draw_place`` says
        otherwise). Other objects never repeat
        a task object's colour and category, so phrases stay unambiguous. Objects that find
        no free spot in ``max_tries`` draws are left out.
        """
        chosen, extras, place = self._choose_kinds(rng, task, target, place, draw_place)
        self.park_all()
        layout = self._place_objects(rng, chosen, extras)
        layout.target = 0
        layout.place = 1 if place else None
        self.layout = layout
        return layout

    def _choose_kinds(self, rng: np.random.Generator, task: str,
                      target: tuple[str, str] | None, place: tuple[str, str] | None,
                      draw_place: bool | None
                      ) -> tuple[list[tuple[str, str]], list[tuple[str, str]],
                                 tuple[str, str] | None]:
        """(task objects, other objects, place) as (colour, category) pairs: the task
        objects first (target, then the place if any), the others filling the scene up to
        ``n_objects`` without repeating a task object's kind."""
        cfg = self.config
        needs_place = task in ("move", "put") if draw_place is None else draw_place
        n_place = cfg.placeables
        if needs_place and n_place < 1:
            raise ValueError(f"task {task!r} needs a placeable but n_placeable=0")
        target = target or self._draw_kind(rng, self.pickable)
        if needs_place:
            place = place or self._draw_kind(rng, self.placeable or self.pickable)
        chosen: list[tuple[str, str]] = [target] + ([place] if place else [])
        n_task_place = 1 if place else 0
        used = {cat: 0 for cat in self.pool}
        for _, cat in chosen:
            if cat not in self.pool:
                raise ValueError(f"category {cat!r} is not in the object catalogue")
            used[cat] += 1
        wanted_place = max(0, n_place - n_task_place)
        wanted_pick = max(0, cfg.n_objects - len(chosen) - wanted_place)
        extras: list[tuple[str, str]] = []
        for pool_cats, n in ((self.placeable, wanted_place), (self.pickable, wanted_pick)):
            for _ in range(n):
                for _attempt in range(50):
                    kind = self._draw_kind(rng, pool_cats)
                    if kind not in chosen and kind not in extras and used[kind[1]] < len(
                            self.pool[kind[1]]):
                        extras.append(kind)
                        used[kind[1]] += 1
                        break
        return chosen, extras, place

    def _place_objects(self, rng: np.random.Generator, chosen: list[tuple[str, str]],
                       extras: list[tuple[str, str]]) -> Layout:
        """Pose each object at a free spot with a random yaw and its colour; an object other
        than a task object that finds no spot is left out."""
        layout = Layout()
        taken: dict[str, int] = {cat: 0 for cat in self.pool}
        placed: list[tuple[np.ndarray, float]] = []
        lo, hi = self.table_bounds
        for i, (colour, cat_name) in enumerate(chosen + extras):
            cat = vocabulary.CATEGORIES[cat_name]
            radius = footprint_radius(cat)
            task_obj = i < len(chosen)
            anchor = None
            if task_obj and i > 0 and placed:
                anchor = math.degrees(math.atan2(placed[0][0][1], placed[0][0][0]))
            xy = self._free_spot(rng, lo + radius, hi - radius, radius, placed, task_obj,
                                 anchor)
            if xy is None:
                if task_obj:
                    raise RuntimeError(f"no free spot for task object {colour} {cat_name}")
                continue
            body = self.pool[cat_name][taken[cat_name]]
            taken[cat_name] += 1
            yaw = float(rng.uniform(-math.pi, math.pi))
            orn = p.getQuaternionFromEuler((0.0, 0.0, yaw))
            p.setCollisionFilterGroupMask(body, -1, 1, -1, physicsClientId=self.client)
            self._pose(body, self.rest_position(cat, xy), orn)
            p.changeVisualShape(body, -1, rgbaColor=[*vocabulary.COLOURS[colour], 1.0],
                                physicsClientId=self.client)
            placed.append((xy, radius))
            layout.objects.append(SceneObject(cat, colour, body, radius))
        return layout

    def settle(self, steps: int = 1) -> None:
        """Step the world (at least once) and put every object to sleep.

        Fresh contacts and recolouring wake bodies, and a woken multibody only falls asleep
        again after seconds of rest, so the bodies are sent to sleep once their contacts with
        the table exist; anything that touches them wakes them again.
        """
        for _ in range(max(1, steps)):
            p.stepSimulation(physicsClientId=self.client)
        for body in self._park:
            p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP,
                             physicsClientId=self.client)

    def _draw_kind(self, rng: np.random.Generator, cats: list[Category]) -> tuple[str, str]:
        cat = cats[int(rng.integers(len(cats)))]
        colour = cat.colours[int(rng.integers(len(cat.colours)))]
        return colour, cat.name

    def _free_spot(self, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, radius: float,
                   placed: list[tuple[np.ndarray, float]], task_obj: bool,
                   anchor_bearing: float | None = None) -> np.ndarray | None:
        cfg = self.config
        r_min, r_max = cfg.task_radius
        b_min, b_max = cfg.task_bearing
        tries = cfg.max_tries * (10 if task_obj else 1)
        for _ in range(tries):
            xy = rng.uniform(lo, hi)
            if task_obj:
                bearing = math.degrees(math.atan2(xy[1], xy[0]))
                if not (r_min <= float(np.hypot(*xy)) <= r_max and b_min <= bearing <= b_max):
                    continue
                if anchor_bearing is not None and abs(bearing - anchor_bearing) > \
                        cfg.max_carry_bearing:
                    continue
            if all(np.linalg.norm(xy - q) >= radius + r + self.config.min_gap for q, r in placed):
                return xy
        return None

    def movable_bodies(self) -> list[int]:
        """Bodies of the current layout (what suction may grab)."""
        return [o.body for o in self.layout.objects]
