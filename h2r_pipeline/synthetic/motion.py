"""Motion scripts of the hand proxy: one per action class of ``vocabulary.ACTIONS``.

A script is a chain of segments between hand poses; each segment follows a cubic Bezier
curve with smoothstep easing (ease-in/ease-out), and the finger closure is interpolated along
it. Attach/detach events make the manipulated object move rigidly with the palm while held
(or pushed). Everything is kinematic: the scripts place the hand from the object's geometry,
and a ``probe`` (distance from hand to a body at a pose) makes touching exact.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pybullet as p

from h2r_pipeline.shapes import object_half_height
from h2r_pipeline.synthetic.hand import (
    FINGER_RADIUS,
    PALM_HALF,
    closure_for_drop,
    fingertip_drop,
    fingertip_reach,
)
from h2r_pipeline.vocabulary import Category

#: Nominal phase durations (s) before the whole script is stretched to the video's length.
PHASE_S = {"approach": 0.9, "descend": 0.35, "close": 0.25, "lift": 0.45, "hold": 0.35,
           "carry": 0.8, "lower": 0.4, "open": 0.2, "rise": 0.25, "withdraw": 0.7,
           "touch": 0.35, "push": 0.8}
#: A hand part closer than this to an object (m) counts as contact.
CONTACT_M = 0.005


@dataclass(frozen=True)
class HandPose:
    """Palm centre, yaw/pitch/roll (rad, roll about the hand's x axis) and finger closure."""

    pos: np.ndarray
    yaw: float
    pitch: float = 0.0
    roll: float = 0.0
    closure: float = 0.0

    def orientation(self) -> tuple[float, float, float, float]:
        return tuple(p.getQuaternionFromEuler((self.roll, self.pitch, self.yaw)))

    def moved(self, delta=(0.0, 0.0, 0.0), **changes) -> HandPose:
        return replace(self, pos=np.asarray(self.pos, float) + np.asarray(delta, float), **changes)


@dataclass(frozen=True)
class Segment:
    t0: float
    t1: float
    a: HandPose
    b: HandPose
    ctrl: tuple[np.ndarray, np.ndarray]


def smoothstep(u: float) -> float:
    """Ease-in/ease-out of a segment's progress: zero velocity at both ends."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass
class Script:
    """A hand trajectory and the times at which the manipulated object is attached/detached."""

    start: HandPose
    segments: list[Segment] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return self.segments[-1].t1 if self.segments else 0.0

    @property
    def pose(self) -> HandPose:
        return self.segments[-1].b if self.segments else self.start

    def go(self, pose: HandPose, dur: float, bulge=(0.0, 0.0, 0.0)) -> Script:
        """Move to ``pose`` in ``dur`` seconds along a Bezier curve bowed by ``bulge``."""
        a, t0 = self.pose, self.duration
        pa, pb, bu = np.asarray(a.pos, float), np.asarray(pose.pos, float), np.asarray(bulge)
        ctrl = (pa + (pb - pa) / 3.0 + bu, pa + 2.0 * (pb - pa) / 3.0 + bu)
        self.segments.append(Segment(t0, t0 + dur, a, pose, ctrl))
        return self

    def wait(self, dur: float) -> Script:
        return self.go(self.pose, dur)

    def attach(self) -> Script:
        self.events.append((self.duration, "attach"))
        return self

    def detach(self) -> Script:
        self.events.append((self.duration, "detach"))
        return self

    def stretched(self, scale: float, offset: float) -> Script:
        """The same script with times ``t * scale + offset``."""
        segs = [replace(s, t0=s.t0 * scale + offset, t1=s.t1 * scale + offset)
                for s in self.segments]
        return Script(self.start, segs, [(t * scale + offset, e) for t, e in self.events])

    def sample(self, t: float) -> HandPose:
        """The hand pose at time ``t`` (held at the ends)."""
        if not self.segments or t <= self.segments[0].t0:
            return self.segments[0].a if self.segments else self.start
        for s in self.segments:
            if t <= s.t1:
                u = smoothstep((t - s.t0) / max(s.t1 - s.t0, 1e-9))
                pa, pb = np.asarray(s.a.pos, float), np.asarray(s.b.pos, float)
                c1, c2 = s.ctrl
                pos = ((1 - u) ** 3 * pa + 3 * (1 - u) ** 2 * u * c1 + 3 * (1 - u) * u ** 2 * c2
                       + u ** 3 * pb)

                def lerp(x: float, y: float, u: float = u) -> float:
                    return x + u * (y - x)

                return HandPose(pos, lerp(s.a.yaw, s.b.yaw), lerp(s.a.pitch, s.b.pitch),
                                lerp(s.a.roll, s.b.roll), lerp(s.a.closure, s.b.closure))
        return self.segments[-1].b


def object_track(script: Script, times: np.ndarray, pos0, orn0) -> list[tuple[tuple, tuple]]:
    """The manipulated object's pose at each time: still, or rigid with the palm while attached."""
    pos, orn = tuple(pos0), tuple(orn0)
    rel = None
    events = sorted(script.events)
    k = 0
    out = []
    for t in times:
        while k < len(events) and events[k][0] <= t:
            te, kind = events[k]
            h = script.sample(te)
            if kind == "attach":
                inv = p.invertTransform(tuple(h.pos), h.orientation())
                rel = p.multiplyTransforms(inv[0], inv[1], pos, orn)
            elif rel is not None:
                pos, orn = p.multiplyTransforms(tuple(h.pos), h.orientation(), *rel)
                rel = None
            k += 1
        if rel is not None:
            h = script.sample(t)
            pos, orn = p.multiplyTransforms(tuple(h.pos), h.orientation(), *rel)
        out.append((tuple(pos), tuple(orn)))
    return out


@dataclass
class SceneObject:
    """A body in the scene with its category, phrase, role and start pose."""

    body: int
    category: Category
    colour: str
    role: str
    pos: np.ndarray
    orn: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    @property
    def phrase(self) -> str:
        return f"{self.colour} {self.category.name}"

    @property
    def top(self) -> float:
        return float(self.pos[2]) + object_half_height(self.category)

    def extent_along(self, direction: np.ndarray) -> float:
        """Half extent of the footprint along a horizontal unit ``direction``."""
        sx, sy = self.category.size[0] / 2, self.category.size[1] / 2
        if self.category.shape in ("sphere", "cylinder", "bowl", "plate", "cup", "ring"):
            return max(sx, sy)
        yaw = p.getEulerFromQuaternion(self.orn)[2]
        ex = np.array([math.cos(yaw), math.sin(yaw)])
        ey = np.array([-math.sin(yaw), math.cos(yaw)])
        d = np.asarray(direction[:2], float)
        return float(abs(d @ ex) * sx + abs(d @ ey) * sy)


#: distance (m) from the hand to a body if the hand were at a pose; None when beyond the range
Probe = Callable[[HandPose, int], float | None]


@dataclass
class Task:
    """What a motion script needs: the objects, where things go, and where the hand comes from."""

    action: str
    obj: SceneObject
    target: SceneObject | None
    dest: np.ndarray | None  # object centre after the action (move/put/take_out)
    start: np.ndarray  # hand start, outside the image
    end: np.ndarray  # hand end, outside the image
    clearance_z: float  # object bottoms must pass above this height while carried
    push_dir: np.ndarray | None = None
    push_len: float = 0.0
    lift: float = 0.15


def _yaw_towards(a: np.ndarray, b: np.ndarray) -> float:
    d = np.asarray(b, float) - np.asarray(a, float)
    return math.atan2(d[1], d[0])


def _unit(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw), math.sin(yaw), 0.0])


def grasp_pose(obj: SceneObject, yaw: float, pitch: float) -> HandPose:
    """Palm just above the object's top, fingertips curled down to its middle on the far side."""
    gap = 0.003 + PALM_HALF[0] * math.sin(max(pitch, 0.0))
    hand_z = obj.top + PALM_HALF[2] + gap
    closure = closure_for_drop(hand_z - float(obj.pos[2]))  # tips at the object's middle
    fwd = _unit(yaw)
    ext = obj.extent_along(fwd)
    xy = np.asarray(obj.pos, float) + fwd * (ext + FINGER_RADIUS + 0.002 - fingertip_reach(closure))
    return HandPose(np.array([xy[0], xy[1], hand_z]), yaw, pitch, 0.0, closure)


def _clear_to(probe: Probe, pose: HandPose, body: int, direction, want: float,
              limit: float = 0.2) -> HandPose:
    """Slide ``pose`` along ``direction`` until the hand is ``want`` metres from ``body``."""
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    for _ in range(6):
        gap = probe(pose, body)
        if gap is None:
            gap = limit
        step = gap - want
        if abs(step) < 5e-4:
            break
        pose = pose.moved(d * step)
    return pose


@dataclass
class _Draws:
    """The random phase durations and path bulges of one hand script, all from one generator."""

    rng: np.random.Generator

    def dur(self, name: str) -> float:
        return PHASE_S[name] * float(self.rng.uniform(0.75, 1.3))

    def bulge(self, scale: float = 0.04) -> np.ndarray:
        return self.rng.normal(0.0, scale, 3) * np.array([1.0, 1.0, 0.5]) + np.array([0, 0, scale])


def plan(task: Task, rng: np.random.Generator, probe: Probe) -> Script:
    """The hand script of ``task.action`` (nominal times; stretch it to the video length)."""
    draws = _Draws(rng)
    yaw = _yaw_towards(task.start, task.obj.pos) + float(rng.uniform(-0.15, 0.15))
    pitch = float(rng.uniform(0.0, 0.12))
    start = HandPose(np.asarray(task.start, float), yaw, pitch, 0.0, 0.0)
    end = HandPose(np.asarray(task.end, float), yaw, pitch, 0.0, 0.0)
    if task.action in ("push_left", "push_right"):
        return _plan_push(task, draws, probe, start, end)
    if task.action == "reach":
        return _plan_reach(task, draws, probe, Script(start), end, yaw, pitch)
    grasp = grasp_pose(task.obj, yaw, pitch)
    if task.action == "pretend_pick":
        return _plan_pretend_pick(task, draws, probe, Script(start), end, grasp, yaw)
    return _plan_grasped(task, draws, Script(start), end, grasp)


def _plan_push(task: Task, draws: _Draws, probe: Probe, start: HandPose,
               end: HandPose) -> Script:
    """Push left/right: the palm faces the push direction, touches the object and slides it."""
    obj, dur, bulge = task.obj, draws.dur, draws.bulge
    d = np.asarray(task.push_dir, float)
    roll = math.pi / 2 if task.action == "push_left" else -math.pi / 2
    # palm normal is the hand's +y (push_left, roll +90) or -y (push_right, roll -90)
    y_axis = d if task.action == "push_left" else -d
    push_yaw = math.atan2(-y_axis[0], y_axis[1])  # forward = y_axis rotated by -90 deg
    ext = obj.extent_along(d)
    pre = HandPose(np.r_[np.asarray(obj.pos[:2]) - d[:2] * (ext + 0.04), 0.05],
                   push_yaw, 0.0, roll, 0.15)
    contact = _clear_to(probe, pre, obj.body, d, 0.001)
    s = Script(replace(start, yaw=push_yaw, roll=roll))
    s.go(pre.moved((0, 0, 0.06)), dur("approach"), bulge())
    s.go(pre, dur("descend"))
    s.go(contact, dur("touch")).attach()
    s.go(contact.moved(d * task.push_len), dur("push"))
    s.detach()
    s.go(s.pose.moved(-d * 0.03 + np.array([0, 0, 0.04]), closure=0.1), dur("rise"))
    s.go(replace(end, yaw=push_yaw, roll=roll), dur("withdraw"), bulge())
    return s


def _plan_reach(task: Task, draws: _Draws, probe: Probe, s: Script, end: HandPose,
                yaw: float, pitch: float) -> Script:
    """Reach: the fingertips come down onto the object's top, rest there and withdraw."""
    obj, dur, bulge = task.obj, draws.dur, draws.bulge
    c = 0.25
    pose = HandPose(np.r_[np.asarray(obj.pos[:2]) - _unit(yaw)[:2] * fingertip_reach(c),
                          obj.top + fingertip_drop(c) + 0.02], yaw, pitch, 0.0, c)
    touch = _clear_to(probe, pose, obj.body, (0, 0, -1), 0.001)
    s.go(touch.moved((0, 0, 0.05), closure=0.1), dur("approach"), bulge())
    s.go(touch, dur("touch"))
    s.wait(dur("hold"))
    s.go(touch.moved((0, 0, 0.04), closure=0.1), dur("rise"))
    s.go(end, dur("withdraw"), bulge())
    return s


def _plan_pretend_pick(task: Task, draws: _Draws, probe: Probe, s: Script, end: HandPose,
                       grasp: HandPose, yaw: float) -> Script:
    """Pretend pick: the grasp and lift are made beside the object, never touching it."""
    obj, dur, bulge, rng = task.obj, draws.dur, draws.bulge, draws.rng
    fwd = _unit(yaw)
    side = np.array([-fwd[1], fwd[0], 0.0]) * (1.0 if rng.random() < 0.5 else -1.0)
    near = grasp.moved(side * (obj.extent_along(side) + 0.055), closure=0.0)
    # step sideways until neither the open nor the closing hand comes near the object
    for _ in range(12):
        gaps = [probe(replace(near, closure=c), obj.body) for c in (0.0, 0.1, 0.5, 0.9)]
        if all(g is None or g > 0.012 for g in gaps):
            break
        near = near.moved(side * 0.01)
    near = replace(near, closure=0.9)
    s.go(near.moved((0, 0, 0.06), closure=0.0), dur("approach"), bulge())
    s.go(replace(near, closure=0.1), dur("descend"))
    s.go(near, dur("close"))
    s.go(near.moved((0, 0, task.lift)), dur("lift"))
    s.wait(dur("hold"))
    if rng.random() < 0.5:
        s.go(end, dur("withdraw"), bulge())
    return s


def _plan_grasped(task: Task, draws: _Draws, s: Script, end: HandPose,
                  grasp: HandPose) -> Script:
    """Every other action grasps the object first, then lifts, puts back or carries it."""
    obj, dur, bulge, action = task.obj, draws.dur, draws.bulge, task.action
    above = grasp.moved((0, 0, 0.06), closure=0.0)
    s.go(above, dur("approach"), bulge())
    s.go(replace(grasp, closure=grasp.closure * 0.4), dur("descend"))
    s.go(grasp, dur("close")).attach()
    lift_to = max(task.clearance_z - (float(obj.pos[2]) - object_half_height(obj.category)),
                  0.05)
    if action == "pick":
        s.go(grasp.moved((0, 0, task.lift)), dur("lift"))
        s.wait(dur("hold") * 2)
        return s
    if action == "lift_put_back":
        s.go(grasp.moved((0, 0, task.lift)), dur("lift"))
        s.wait(dur("hold"))
        s.go(grasp, dur("lower"))
    else:  # move, put_into, put_onto, take_out: carry to the destination and put down
        offset = np.asarray(task.dest, float) - np.asarray(obj.pos, float)
        up = grasp.moved((0, 0, lift_to))
        put = grasp.moved(offset)
        s.go(up, dur("lift"))
        s.go(put.moved((0, 0, max(lift_to - offset[2], 0.03))), dur("carry"), bulge(0.02))
        s.go(put, dur("lower"))
    s.go(replace(s.pose, closure=0.0), dur("open")).detach()
    s.go(s.pose.moved((0, 0, 0.05)), dur("rise"))
    s.go(end, dur("withdraw"), bulge())
    return s
