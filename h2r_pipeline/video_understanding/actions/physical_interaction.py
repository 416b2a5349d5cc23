"""What the hand and the object physically did in a clip, and the robot action that follows.

The render-trained action model does not carry over to recorded footage, so on recorded footage
the action is decided from cues that look the same on renders and on real video
(``DESIGN.md``, "Stage 1 on recorded footage"):

1. Hands in every frame of F~, tracked between detections (``HandLandmarker.track`` with a
   ``TrackingSchedule``: the landmark model follows each hand, palms are looked for when a
   hand is lost or none is followed, the models run on every other frame and the hands are
   interpolated between).
2. Camera motion between consecutive frames: a similarity transform fitted (RANSAC) to
   Lucas-Kanade tracks of corners away from the hand, so a hand-held phone's motion is not
   taken for the object's; ``to_first`` maps every frame into the first one's pixels.
3. Contact: a hand stops where it touches. The middle frame of the hand's stillest stretch is
   the contact frame; the object there is the class-free proposal (``objectness``) most
   covered by discs around the fingertips.
4. What moves with the hand: dense optical flow (Farneback) less the camera's motion, in a
   ring around the hand (outside its landmark mask, ahead of the wrist). Each frame where the
   hand moves gets the share of the ring that moves with it, and the box of those pixels.
   The mean share on the way in (before contact) and on the way out (after it) say whether
   the hand brought something and whether it took something away. Flow smoothing gives even
   an empty hand a little co-motion, so the two are compared with each other as well as with
   a floor.
5. The place: the contact box before the hand came (camera motion undone) against the same
   place after the hand left. A changed place means something was taken, left or displaced.
6. The placeable: for a put or a move, the proposal at the release place on the first frame
   after the hand left, other than the object; ``in`` when the object's centre lies inside a
   placeable at least twice its size, else ``on``.

7. The object's track (``object_track``, #27 item 3; :mod:`..objects.object_track`): the
   contact is the hand's *first* stop (``contact="first"``); the object is segmented at the
   touched place on the frame where it is seen whole - the region that changed between the
   clip's first and last frames clear of the hand, else GrabCut seeded at the fingertips with
   the hands' masks removed - and followed through the clip (patch matching beside a "stays
   put" and a "goes with the hand" prediction). InteractionFacts gets its start and end boxes,
   displacement, whether it left the surface and ends in the hand, and where it came to rest
   (``relation`` in / on / beside, or ``surface``). Its box is the crop that is named; its
   pixels give the colour word.

The action (:func:`decide_action`), with the robot's verbs only (``decide_from_track``:
:func:`_decide_from_track` reads the track instead - pick when lifted or moved and held at the
end, put / move by the rest relation, reach when left where it was, ``none`` when lifted and
put back; off by default, see ``PhysicalConfig``); ``actions.ssv2.PHYSICAL_VERB`` maps every
SSv2-derived class to these verbs:

* no hand in any frame, or nothing the hand reached: ``none``; with ``contact_needs_stop``
  (off by default) a hand that never stops (no still stretch of ``contact_run`` frames)
  touched nothing either;
* the object's place (where it stood before the hand came) is empty in the last frame and the
  hand is still in view: ``pick`` (lifted and held at the end; ``pick_when_vacated``, read
  from the place's pixels clear of the hands and arms, before the co-motion rules below);
* the hand held the object from the first frame (never seen resting) and carried it out of
  view, in and out alike: ``move`` (``held_away_is_move``);
* the hand came and went with something (in and out alike, the place unchanged): ``none``
  (SSv2's "pretending to put", holding, showing);
* it left with something it did not bring: ``pick`` (SSv2's "taking out" reads as ``pick``);
* it brought something, but the touched place looks as before and the object's own start
  place is empty at the end: ``pick`` (``put_needs_change``: nothing was left there, the
  object was taken from there);
* it brought something, the place looks as before and is not emptied, and the hand is still
  on the object's place at the end: ``none`` (``handled_in_place_is_none``: moved with the
  hand and set back where it stood, SSv2's "lifting up and putting back");
* it brought something and left without it: ``put_into`` / ``put_onto`` by the relation;
* it brought and took nothing, but the place changed: ``move`` (the object was displaced
  along the surface: SSv2's "pushing" and "moving" map here), or ``put_into`` /
  ``put_onto`` when the hand rose half its size or more between the touch and its last stop
  (lifted and set down elsewhere, not slid; ``put_when_lifted``);
* it brought and took nothing, the place is as before around the visit, but the object's
  place is empty at the end: ``pick`` (``vacated_is_taken``: displaced, and not seen released);
* it brought and took nothing, and the place is as before: ``reach`` (contact cannot be told
  from a hover that stops in 2D, so SSv2's "pretending to pick" reads as reach; "lifting up
  and putting back" with nothing seen moving with the hand reads as reach too: the scene ends
  as it began).

Coordinates are frame pixels, x right, y down ("up" is a decreasing y).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import pandas as pd

from h2r_pipeline.video_understanding.hoi.arm_region import hand_and_arm_mask
from h2r_pipeline.video_understanding.hoi.hands import Hand, TrackingSchedule
from h2r_pipeline.video_understanding.hoi.landmarks import forearm_mask
from h2r_pipeline.video_understanding.objects.object_track import (
    TrackConfig,
    mask_colour,
    rest_relation,
    segment_object,
    track_facts,
    track_object,
)
from h2r_pipeline.video_understanding.objects.objectness import ObjectnessConfig, ObjectProposer
from h2r_pipeline.vocabulary import ACTION_NAMES, NONE_COMMAND

Box = tuple[float, float, float, float]
#: the action classes a physical decision can give (the robot's verbs)
PHYSICAL_ACTIONS = ("reach", "pick", "move", "put_into", "put_onto")
#: per-frame states of the hand-object pair
CARRY, FREE, STILL, NO_HAND = "carry", "free", "still", "no_hand"


@dataclass(frozen=True)
class PhysicalConfig:
    """Settings of :func:`analyse_interaction` (sizes at the working resolution unless said)."""

    #: a hand seen in fewer frames than this is taken for a false detection (one-frame palms
    #: on clutter: real-dev's clip without a hand had one)
    min_hand_frames: int = 3
    #: longest side of the image the flow and camera motion are computed at
    work_size: int = 160
    #: the ring around the hand where the held object is looked for, in hand-box diagonals
    ring: float = 0.45
    #: the hand moves when its landmarks move this share of the frame diagonal a frame
    #: (after the camera's motion is taken off)
    min_hand_speed: float = 0.008
    #: a ring pixel moves with the hand when its flow differs from the hand's by less than
    #: this share of the hand's speed
    co_move_tolerance: float = 0.45
    #: a frame is a carry frame when this share of the ring moves with the hand
    min_carry_share: float = 0.1
    #: working pixels next to the hand left out of the ring (the flow's smoothing carries
    #: the hand's motion into them)
    flow_margin: int = 2
    #: the way in / out carries something when its mean share exceeds the floor
    #: ``min_carry_share`` and the other way's mean by ``carry_margin``
    carry_margin: float = 0.08
    #: a way (in or out) with fewer frames where the hand moves than this says nothing about
    #: what was carried (one or two frames of flow are noise, not a carry)
    min_way_frames: int = 3
    #: take the mean share of the region behind the wrist (beside the forearm: the table, or
    #: the body of a person seen whole) that moves with the hand off each way's mean share:
    #: what moves with the body as much as with the hand is the body walking, not a held
    #: object. Off by default: on real-dev it took action type on the positives from 0.278
    #: to 0.222 and on the look-alikes from 0.70 to 0.60 (the sleeve and arm beside the
    #: forearm band move with the hand too, so real carries lost their share as well)
    body_control: bool = False
    #: how often the hand models run (``None``: palms and tiles in every frame, the
    #: exhaustive way, about 4-8 times the model runs for the same hands on real-dev's
    #: table-top clips; see ``benchmarks/physical_speed.py``)
    tracking: TrackingSchedule | None = field(default_factory=TrackingSchedule)
    #: the place changed when the mean Lab distance (lightness counted half) between before
    #: and after exceeds this
    place_change: float = 12.0
    #: a placeable at least this many times the object's box area that holds the object's end
    #: centre receives it "in"; otherwise "on"
    into_area: float = 2.0
    #: which still stretch of the hand is the contact: ``first`` (the first stretch of at
    #: least ``contact_run`` frames: a hand stops where it first touches, later stops are
    #: holds and releases) or ``longest`` (the longest stretch, the way before #27 item 3)
    contact: str = "first"
    contact_run: int = 2
    #: split the hand's visit into the way in and the way out at its longest stop (the hold)
    #: rather than at the first touch: on real-dev, splitting at the first touch took action
    #: type on the positives from 0.333 to 0.278
    split_at_hold: bool = True
    #: decide the action from the object's track (:func:`_decide_from_track`) when it has
    #: one. Off by default: on real-dev's positives the track's rules gave action type 0.167
    #: to 0.222 over the variants tried (with ``split_at_hold=False``), the co-motion rules
    #: 0.333 (tuning figures; the object's patch is lost under the hand and on side-on
    #: whole-body views, so "held" and "lifted" are unreliable there)
    decide_from_track: bool = False
    #: segment the object where it was touched and follow it through the clip
    #: (:mod:`..objects.object_track`): its box is the crop that is named and its pixels give
    #: the colour; ``decide_from_track`` reads its track. ``None``: the contact proposal and
    #: the co-motion facts alone, the way before #27 item 3
    object_track: TrackConfig | None = field(default_factory=TrackConfig)
    #: the named crops run this share of their box past it on each side (context for the
    #: ImageNet head)
    name_pad: float = 0.15
    #: colour words in the command: ``distinguish`` (the default for recorded footage) keeps
    #: an object's colour word only where it tells the command's objects apart
    #: (``captioning.referring_command``: ``move pen to pink pen``, ``pick box up``), the way
    #: people write commands about real scenes; ``always`` keeps ``<colour> <noun>`` for every
    #: object, the paper's form for its catalogue scenes (rendered batches). The ``pickable``
    #: and ``placeable`` phrases keep their colour either way. On real-dev's positives,
    #: rescoring the same commands: sentence BLEU-4 0.033 (always) -> 0.049 (distinguish)
    colour_words: str = "distinguish"
    #: ``pick`` when the object's place is empty at the end and the hand is still in view
    #: (lifted off the surface and held at the end, #27's rule), read from the scene itself:
    #: the object's start box before the hand came against the last frame, the hands and
    #: arms of both left out (``vacated``). It goes before the co-motion rules, which on a
    #: lift read the hand's way up as "brought" whenever the split at the hold falls after
    #: it. On by default: on real-dev it took action type on the positives from 0.333 to
    #: 0.389 and left the look-alikes at 0.700 (tuning figures; a push with the hand still
    #: on the object in the last frame would read as a pick too)
    pick_when_vacated: bool = True
    #: the place is empty when this share of its visible pixels changed (Lab distance over
    #: ``place_change``) ...
    vacated_share: float = 0.5
    #: ... and at least this share of it is visible (clear of the hands and arms) in both
    vacated_visible: float = 0.3
    #: the hand is "still in view" when it is seen in one of the clip's last this many frames
    end_frames: int = 2
    #: ``put`` rather than ``move`` when nothing was seen carried but the touched place changed
    #: and the hand, between the touch and its last stop (the release), rose at least
    #: ``hand_lift`` of its own box diagonals (camera motion taken off): the object was lifted
    #: off the surface and set down elsewhere, not slid (#27's rules; the hand's own motion
    #: where the object's track is lost under it). On by default: on real-dev it took action
    #: type on the positives from 0.389 to 0.444 and left the look-alikes at 0.700 (tuning
    #: figures)
    put_when_lifted: bool = True
    #: ``pick`` rather than ``reach`` when the co-motion rules find nothing carried and the
    #: touched place unchanged around the visit, but the object's place is empty at the end
    #: (``vacated``) though the hand is no longer in view: contact with displacement is no
    #: reach, and an object not seen released went with the hand. On by default: on real-dev
    #: it took action type on the positives from 0.444 to 0.500 and left the look-alikes at
    #: 0.700 (tuning figures; a person still standing over the place in the last frame would
    #: read as a change too: only the hands and arms are left out)
    vacated_is_taken: bool = True
    hand_lift: float = 0.5
    #: ``pick`` rather than a put when the co-motion rules read the object as brought but the
    #: touched place looks as before around the visit while the object's own start place is
    #: empty at the end (``vacated``): a hand that brings an object and leaves it changes the
    #: place it leaves it at; an unchanged place and an emptied start say the object was taken
    #: from there and the co-motion read as "brought" was its carry after the touch (the way
    #: in runs to the hold, ``split_at_hold``). On by default: on real-dev, with the other
    #: two rules of #27 item 4 on, action type on the positives 0.667 with it, 0.611
    #: without (whirl_lid, where the touched proposal is a large box that hides the lid's
    #: going; the lid was in fact set down beside the pot, out of the touched place), the
    #: look-alikes 0.700 either way (tuning figures)
    put_needs_change: bool = True
    #: ``move`` rather than ``none`` when the hand came and went with the object (in and out
    #: alike) but held it from the clip's first frame (no frame before the touch shows the
    #: touched place clear of the hand: the object is never seen resting) and took it out of
    #: view (no hand in the last ``end_frames`` frames): an object held all along and carried
    #: away was moved; "came and went with it" (pretending to put, showing) is a hand that
    #: enters and leaves with it, or keeps it in view. On by default: on real-dev action type
    #: on the positives 0.667 with it, 0.611 without (ssv2_22983, "moving something up"), the
    #: look-alikes 0.700 either way (tuning figures)
    held_away_is_move: bool = True
    #: ``none`` rather than a put when the co-motion rules read the object as brought but the
    #: touched place looks as before, the object's start place is not empty at the end, and
    #: the hand is still on the object's start place (``hand_on_place_at_end``) in the last
    #: ``end_frames`` frames: the object
    #: moved with the hand and ends where it stood, under the hand - handled in place (SSv2's
    #: "lifting up and putting back", tilting), which has no robot primitive, as
    #: ``_decide_from_track`` says of a lift put back. On by default: on real-dev action type
    #: on the positives 0.667 with it, 0.611 without (ssv2_44862, a glass tilted and set
    #: back), the look-alikes 0.700 either way (tuning figures)
    handled_in_place_is_none: bool = True
    #: no contact (``none``) when the hand never stops: a hand stops where it touches, so a
    #: hand seen only moving (no still stretch of ``contact_run`` frames) passed over or
    #: gestured at things without touching them (SSv2's "pretending to sprinkle"); without
    #: it the middle of the hand's frames is taken for the contact. Off by default: on
    #: real-dev with the scheduled tracking it took action type on the look-alikes from 0.700
    #: to 0.800 (ssv2_13201, a hand waved over a seat) and left the positives at 0.667, but
    #: with the exhaustive tracking (landmarks from every frame: more jitter, more gaps) it
    #: took the positives from 0.333 to 0.278 (a pen pushed along without a stop, a box
    #: lifted by a hand lost between frames: a push touches without stopping) for the
    #: look-alikes' 0.700 to 0.800 (tuning figures)
    contact_needs_stop: bool = False


@dataclass
class InteractionFacts:
    """What one clip shows physically (see module doc); boxes are pixels of the frame they
    name (``*_frame``: positions in F~)."""

    frames: int = 0
    hand_frames: int = 0
    #: contact: the frame and the box of what the fingertips reached there
    contact_frame: int | None = None
    contact_box: Box | None = None
    #: the hand's longest stop, where the way in ends and the way out begins
    hold_frame: int | None = None
    #: mean share of the ring moving with the hand on the way in and out, and their frames
    share_in: float = 0.0
    share_out: float = 0.0
    moving_in: int = 0
    moving_out: int = 0
    #: mean share of the region behind the wrist moving with the hand, in and out (the body;
    #: taken off ``share_in`` / ``share_out`` with ``body_control``)
    body_in: float = 0.0
    body_out: float = 0.0
    brought: bool = False
    took: bool = False
    #: the contact place before the hand came and after it left, and how much it changed
    before_frame: int | None = None
    after_frame: int | None = None
    place_change: float = 0.0
    changed: bool = False
    #: the box of what the hand carried (frame ``carried_frame``), if anything
    carried_frame: int | None = None
    carried_box: Box | None = None
    #: where the object is seen whole (the crop it is named from)
    clear_frame: int | None = None
    clear_box: Box | None = None
    placeable_frame: int | None = None
    placeable_box: Box | None = None
    relation: str = ""
    states: list[str] = field(default_factory=list)
    #: the first and last frames with the hand clear of the touched place (the scene's
    #: change is read between them)
    first_clear: int | None = None
    last_clear: int | None = None
    #: the object's track (``object_track``): segmented on ``object_frame`` (box, and its mask
    #: over the box), followed through the clip; start / end boxes in frame-0 pixels
    object_frame: int | None = None
    object_box: Box | None = None
    object_mask: np.ndarray | None = field(default=None, repr=False)
    segmented: bool = False
    start_box: Box | None = None
    end_box: Box | None = None
    end_frame: int | None = None
    displacement: float = 0.0
    displaced: bool = False
    lifted: bool = False
    ends_in_hand: bool = False
    held_frames: int = 0
    vanished: bool = False
    tracked: bool = False
    #: the track itself: the object's box per frame and whether it went with the hand there
    object_boxes: list = field(default_factory=list, repr=False)
    object_held: list = field(default_factory=list, repr=False)
    #: the object's start place (frame-0 pixels) before the hand came against the last frame:
    #: the share of its pixels visible in both (hands and arms left out), the share of those
    #: that changed, and whether it is empty at the end (``pick_when_vacated``)
    vacated_visible: float = 0.0
    vacated_share: float = 0.0
    vacated: bool = False
    #: the hand is seen in one of the clip's last ``end_frames`` frames
    hand_at_end: bool = False
    #: how far the hand rose above where it touched, up to its last stop, in its own box
    #: diagonals (frame-0 pixels), and whether that is a lift (``hand_lift``)
    hand_rise: float = 0.0
    hand_lifted: bool = False
    #: the hand has a still stretch of ``contact_run`` frames (a hand stops where it touches)
    stopped: bool = False
    #: the hand is on the touched place from the clip's first frame (no frame before the
    #: touch shows the place clear of it): the object is never seen without the hand
    held_from_start: bool = False
    #: the hand is on the object's start place (its track's start box, else the touched
    #: place; not clear of it) in one of the last ``end_frames`` frames
    hand_on_place_at_end: bool = False

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("object_mask", "object_boxes", "object_held"):
            d.pop(k, None)
        d["states"] = "".join(s[0] for s in self.states)  # c f s n per frame
        return d


@dataclass
class PhysicalDecision:
    """The action class a clip's facts give (``None``: no robot action), and why."""

    action: str | None
    reason: str
    facts: InteractionFacts

    def probabilities(self, confidence: float = 0.9) -> np.ndarray:
        """An action distribution over ``ACTION_NAMES``: ``confidence`` on the decided action,
        the rest over the other robot verbs (all zero for ``none``), for fusing the decision
        with another cue (the TSM); the command itself uses the decision alone."""
        p = np.zeros(len(ACTION_NAMES))
        if self.action is None:
            return p
        others = [a for a in PHYSICAL_ACTIONS if a != self.action]
        for a in others:
            p[ACTION_NAMES.index(a)] = (1.0 - confidence) / len(others)
        p[ACTION_NAMES.index(self.action)] = confidence
        return p


def _one_hot(action: str) -> np.ndarray:
    p = np.zeros(len(ACTION_NAMES))
    p[ACTION_NAMES.index(action)] = 1.0
    return p


# --------------------------------------------------------------------------------------------
# motion


def _small(frame: np.ndarray, size: int) -> tuple[np.ndarray, float]:
    h, w = frame.shape[:2]
    s = min(1.0, size / max(h, w))
    if s < 1.0:
        frame = cv2.resize(frame, (max(1, round(w * s)), max(1, round(h * s))),
                           interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), s


def camera_motion(grey_a: np.ndarray, grey_b: np.ndarray,
                  exclude: np.ndarray | None = None) -> np.ndarray:
    """2x3 similarity transform taking points of ``grey_a`` to ``grey_b`` (the camera's
    motion), fitted to Lucas-Kanade tracks of corners outside ``exclude``; identity when too
    few corners track."""
    mask = None if exclude is None else (~exclude).astype(np.uint8) * 255
    pts = cv2.goodFeaturesToTrack(grey_a, maxCorners=200, qualityLevel=0.005, minDistance=4,
                                  mask=mask)
    eye = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    if pts is None or len(pts) < 8:
        return eye
    nxt, ok, _ = cv2.calcOpticalFlowPyrLK(grey_a, grey_b, pts, None, winSize=(15, 15),
                                          maxLevel=2)
    ok = ok.reshape(-1).astype(bool)
    if ok.sum() < 8:
        return eye
    m, inliers = cv2.estimateAffinePartial2D(pts[ok], nxt[ok], method=cv2.RANSAC,
                                             ransacReprojThreshold=1.5)
    if m is None or inliers is None or inliers.sum() < 6:
        return eye
    return m


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The 2x3 transform applying ``a`` then ``b``."""
    a3 = np.vstack([a, [0, 0, 1]])
    b3 = np.vstack([b, [0, 0, 1]])
    return (b3 @ a3)[:2]


def _apply(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    pts = np.asarray(pts, float).reshape(-1, 2)
    return pts @ m[:, :2].T + m[:, 2]


def _map_box(m: np.ndarray, box: Box) -> Box:
    x1, y1, x2, y2 = box
    p = _apply(m, [(x1, y1), (x2, y1), (x1, y2), (x2, y2)])
    return (float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()),
            float(p[:, 1].max()))


def _main_hand(hands: Sequence[Hand], previous: Hand | None) -> Hand | None:
    """The hand to follow: nearest the previous one, else the most confident."""
    if not hands:
        return None
    if previous is None:
        return max(hands, key=lambda h: h.score)
    c = previous.landmarks[:, :2].mean(axis=0)
    return min(hands, key=lambda h: float(np.linalg.norm(h.landmarks[:, :2].mean(axis=0) - c)))


def _diag(box: Box) -> float:
    return float(np.hypot(box[2] - box[0], box[3] - box[1]))


def _centre(box: Box) -> np.ndarray:
    return np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])


# --------------------------------------------------------------------------------------------
# facts


def analyse_interaction(frames: Sequence[np.ndarray], hands: Sequence[Sequence[Hand]],
                        config: PhysicalConfig | None = None) -> InteractionFacts:
    """The facts of one clip from its frames (F~, BGR) and the hands found in each."""
    cfg = config or PhysicalConfig()
    if len(frames) != len(hands):
        raise ValueError(f"{len(frames)} frames but hands for {len(hands)}")
    facts = InteractionFacts(frames=len(frames))
    if not frames:
        return facts
    fh, fw = frames[0].shape[:2]
    diag = float(np.hypot(fh, fw))
    greys, scale = [], 1.0
    for f in frames:
        g, scale = _small(f, cfg.work_size)
        greys.append(g)
    sh, sw = greys[0].shape
    main: list[Hand | None] = []
    prev = None
    for hs in hands:
        prev = _main_hand(hs, prev) or prev if hs else None
        main.append(prev)
    facts.hand_frames = sum(h is not None for h in main)
    # to_first[t] maps frame-t pixels to frame-0 pixels (full resolution)
    to_first = [np.array([[1.0, 0, 0], [0, 1.0, 0]])]
    states = [NO_HAND if main[0] is None else STILL]
    shares: list[float | None] = [None]
    boxes: list[Box | None] = [None]
    masks_small = [_hand_mask_small(hs, (fh, fw), (sh, sw)) for hs in hands]
    body: list[float | None] = [None] * len(frames)
    for t in range(len(frames) - 1):
        a, b = greys[t], greys[t + 1]
        # the camera's motion from what is away from the hand and anything it holds
        keep_out = masks_small[t] | masks_small[t + 1]
        for hnd in (main[t], main[t + 1]):
            if hnd is not None:
                x1, y1, x2, y2 = (v * scale for v in hnd.box(0.0))
                r = int(cfg.ring * np.hypot(x2 - x1, y2 - y1)) + 4
                keep_out[max(0, int(y1) - r):int(y2) + r + 1,
                         max(0, int(x1) - r):int(x2) + r + 1] = True
        m_small = camera_motion(a, b, keep_out)  # frame t -> t+1, working pixels
        m_full = m_small.copy()
        m_full[:, 2] /= scale
        to_first.append(_compose(cv2.invertAffineTransform(m_full), to_first[-1]))
        state, share, box = NO_HAND, None, None
        ha, hb = main[t], main[t + 1]
        if ha is not None and hb is not None:
            got: list[float] = []
            state, share, box = _carry_state(a, b, ha, hb, m_small, scale, diag, cfg, got)
            body[t + 1] = got[0] if got else None
        elif hb is not None:
            state = STILL
        states.append(state)
        shares.append(share)
        boxes.append(box)
    facts.states = states
    if facts.hand_frames < cfg.min_hand_frames:
        return facts
    _touched(frames, hands, main, states, to_first, facts, cfg)
    if facts.contact_frame is None:
        return facts
    tc = facts.contact_frame
    # the way in and the way out are split at the hand's longest stop (the hold), which may
    # come after the first touch (``contact="first"``)
    ts = _still_frame(main, states, "longest") if cfg.split_at_hold else tc
    facts.hold_frame = ts
    s_in = [v for v in shares[:ts + 1] if v is not None]
    s_out = [v for v in shares[ts + 1:] if v is not None]
    if len(s_in) < cfg.min_way_frames:
        s_in = []
    if len(s_out) < cfg.min_way_frames:
        s_out = []
    if cfg.body_control:
        # the share that moved with the hand less the share that moved with the body
        b_in = [v for v in body[:ts + 1] if v is not None]
        b_out = [v for v in body[ts + 1:] if v is not None]
        facts.body_in = float(np.mean(b_in)) if b_in else 0.0
        facts.body_out = float(np.mean(b_out)) if b_out else 0.0
    facts.moving_in, facts.moving_out = len(s_in), len(s_out)
    facts.share_in = max(0.0, float(np.mean(s_in)) - facts.body_in) if s_in else 0.0
    facts.share_out = max(0.0, float(np.mean(s_out)) - facts.body_out) if s_out else 0.0
    facts.brought = bool(s_in) and facts.share_in >= cfg.min_carry_share \
        and facts.share_in >= facts.share_out + (cfg.carry_margin if s_out else 0.0)
    facts.took = bool(s_out) and facts.share_out >= cfg.min_carry_share \
        and facts.share_out >= facts.share_in + (cfg.carry_margin if s_in else 0.0)
    if s_in and s_out and min(facts.share_in, facts.share_out) >= cfg.min_carry_share \
            and abs(facts.share_in - facts.share_out) < cfg.carry_margin:
        facts.brought = facts.took = True  # in and out alike: held throughout
    # the carried object's box: the co-moving pixels on the carrying way, at its best frame
    way = range(ts + 1) if facts.brought and not facts.took else range(ts + 1, len(frames))
    cands = [t for t in way if boxes[t] is not None]
    if cands:
        t = max(cands, key=lambda k: shares[k])
        facts.carried_frame, facts.carried_box = t, boxes[t]
    # the place before the hand came and after it left
    box0 = _map_box(to_first[tc], facts.contact_box)
    before = [k for k in range(tc) if main[k] is None or _far(main[k], box0, to_first[k])]
    after = [k for k in range(tc + 1, len(frames))
             if main[k] is None or _far(main[k], box0, to_first[k])]
    facts.before_frame = before[-1] if before else None
    facts.held_from_start = not before and main[0] is not None
    facts.after_frame = after[0] if after else None
    # the scene's change is read between the clip's farthest frames from the visit that the
    # hand is clear of the place (a carried object is still near it just after the hand left)
    facts.first_clear = before[0] if before else None
    facts.last_clear = after[-1] if after else None
    if facts.before_frame is not None and facts.after_frame is not None:
        facts.place_change = _place_change(frames, to_first, box0, facts.before_frame,
                                           facts.after_frame)
        facts.changed = facts.place_change >= cfg.place_change
    # the crop the object is named from: whole and unoccluded
    if facts.brought and not facts.took and facts.after_frame is not None:
        k = facts.after_frame  # left at the contact place
    elif facts.before_frame is not None:
        k = facts.before_frame  # there before the hand came
    else:
        k = None
    if k is not None:
        facts.clear_frame = k
        facts.clear_box = _clip(_map_box(cv2.invertAffineTransform(to_first[k]), box0), fw, fh)
    if facts.clear_box is None:
        facts.clear_frame, facts.clear_box = tc, facts.contact_box
    if facts.brought or facts.changed:
        k = facts.after_frame if facts.after_frame is not None else len(frames) - 1
        obj0 = box0
        if facts.brought and facts.carried_box is not None:
            # the carried object where the hand let go of it: its box moved as the hand did
            # from the carrying frame to the contact frame (frame-0 pixels)
            tcar = facts.carried_frame
            shift = (_apply(to_first[tc], main[tc].landmarks[:, :2]).mean(axis=0)
                     - _apply(to_first[tcar], main[tcar].landmarks[:, :2]).mean(axis=0))
            b = _map_box(to_first[tcar], facts.carried_box)
            obj0 = (b[0] + shift[0], b[1] + shift[1], b[2] + shift[0], b[3] + shift[1])
            facts.clear_box = _clip(_map_box(cv2.invertAffineTransform(to_first[k]), obj0),
                                    fw, fh) or facts.clear_box
        end = _map_box(cv2.invertAffineTransform(to_first[k]), obj0)
        _placeable(frames, hands, k, end, facts, cfg)
    if cfg.object_track is not None:
        _follow_object(frames, hands, main, to_first, facts, cfg)
    facts.hand_rise = _hand_rise(main, states, to_first, tc)
    facts.hand_lifted = facts.hand_rise >= cfg.hand_lift
    last = range(max(0, len(frames) - cfg.end_frames), len(frames))
    facts.hand_at_end = any(main[t] is not None for t in last)
    # where the object stood (its track's start, else what the fingertips reached)
    place = facts.start_box if facts.start_box is not None else box0
    facts.hand_on_place_at_end = any(main[t] is not None and not _far(main[t], place, to_first[t])
                                     for t in last)
    if facts.first_clear is not None:
        facts.vacated_visible, facts.vacated_share = _visible_change(
            frames, hands, to_first, place, facts.first_clear, len(frames) - 1,
            cfg.place_change)
        facts.vacated = facts.vacated_visible >= cfg.vacated_visible \
            and facts.vacated_share >= cfg.vacated_share
    return facts


def _hand_rise(main: Sequence[Hand | None], states: Sequence[str],
               to_first: Sequence[np.ndarray], tc: int) -> float:
    """How far the hand's landmark centre rose (frame-0 pixels, y up) above where it was at
    the contact frame ``tc``, over the frames up to its last still frame after the contact
    (where it let go), in the hand's box diagonals at the contact."""
    stops = [t for t in range(tc + 1, len(main)) if main[t] is not None and states[t] == STILL]
    if not stops:
        return 0.0
    size = max(1.0, _diag(main[tc].box(0.0)))
    y0 = float(_apply(to_first[tc], main[tc].landmarks[:, :2]).mean(axis=0)[1])
    ys = [float(_apply(to_first[t], main[t].landmarks[:, :2]).mean(axis=0)[1])
          for t in range(tc + 1, stops[-1] + 1) if main[t] is not None]
    return max(0.0, (y0 - min(ys)) / size)


def _visible_change(frames: Sequence[np.ndarray], hands: Sequence[Sequence[Hand]],
                    to_first: Sequence[np.ndarray], box0: Box, k0: int, k1: int,
                    threshold: float) -> tuple[float, float]:
    """A frame-0 box between frames ``k0`` and ``k1`` (each warped into frame-0 pixels): the
    share of its pixels clear of the hands and arms in both (``_not_object_mask``), and the
    share of those whose Lab distance (lightness counted half) exceeds ``threshold``. A hand
    still holding the lifted object over its old place hides only part of it."""
    h, w = frames[0].shape[:2]
    x1, y1, x2, y2 = (int(round(v)) for v in box0)
    x1, y1, x2, y2 = max(0, x1), max(0, y1), min(w, x2), min(h, y2)
    if x2 - x1 < 2 or y2 - y1 < 2:
        return 0.0, 0.0
    hidden = np.zeros((y2 - y1, x2 - x1), bool)
    labs = []
    for k in (k0, k1):
        m = to_first[k]
        cover = _not_object_mask(frames[k], hands[k]).astype(np.uint8)
        hidden |= cv2.warpAffine(cover, m, (w, h), flags=cv2.INTER_NEAREST)[y1:y2, x1:x2] > 0
        warped = cv2.warpAffine(frames[k], m, (w, h), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
        patch = cv2.GaussianBlur(warped, (5, 5), 0)[y1:y2, x1:x2]
        labs.append(cv2.cvtColor(patch.astype(np.float32) / 255.0, cv2.COLOR_BGR2Lab))
    d = labs[0] - labs[1]
    d[..., 0] *= 0.5
    changed = np.sqrt((d * d).sum(axis=2)) > threshold
    seen = ~hidden
    if not seen.any():
        return 0.0, 0.0
    return float(seen.mean()), float((changed & seen).sum() / seen.sum())


# --------------------------------------------------------------------------------------------
# the object's track (#27 item 3)


def _follow_object(frames: Sequence[np.ndarray], hands: Sequence[Sequence[Hand]],
                   main: Sequence[Hand | None], to_first: Sequence[np.ndarray],
                   facts: InteractionFacts, cfg: PhysicalConfig) -> None:
    """The touched object segmented where it is seen whole and followed through the clip
    (:mod:`..objects.object_track`), its track's facts, and where it came to rest: the
    object's box there against the region it rests on, in or beside (the placeable)."""
    tcfg = cfg.object_track
    tc = facts.contact_frame
    k = facts.clear_frame if facts.clear_frame is not None else tc
    h, w = frames[0].shape[:2]
    hand = main[tc]
    # the fingertips where they touched, in frame k's pixels
    to_k = _compose(to_first[tc], cv2.invertAffineTransform(to_first[k]))
    seeds = _apply(to_k, hand.fingertips)
    exclude = np.zeros((h, w), bool)
    for hd in hands[k]:
        exclude |= hd.mask((h, w))
    exclude |= forearm_mask(hands[k], (h, w), 1.2)
    exclude |= hand_and_arm_mask(frames[k], hands[k], hull=False)  # a sleeve off the band
    changed = None
    if facts.first_clear is not None and facts.last_clear is not None:
        changed = _change_mask(frames, hands, to_first, facts.first_clear, facts.last_clear,
                               k, cfg.place_change)
    seg = segment_object(frames[k], seeds, _diag(hand.box(0.0)), exclude, tcfg, changed)
    if seg is not None:
        box, mask = seg
        facts.segmented = True
    else:
        box = facts.clear_box
        mask = np.ones((max(1, round(box[3] - box[1])), max(1, round(box[2] - box[0]))), bool)
    facts.object_frame, facts.object_box, facts.object_mask = k, box, mask
    facts.clear_frame, facts.clear_box = k, box
    hand_boxes = [hd.box(0.0) if hd is not None else None for hd in main]
    centres = [hd.landmarks[:, :2].mean(axis=0) if hd is not None else None for hd in main]
    track = track_object(frames, hand_boxes, centres, k, box, mask, to_first, tcfg)
    tf = track_facts(track, to_first, hand_boxes, tcfg)
    facts.object_boxes, facts.object_held = list(track.boxes), list(track.held)
    facts.tracked = tf.start_box is not None
    facts.start_box, facts.end_box = tf.start_box, tf.end_box
    facts.displacement, facts.displaced = tf.displacement, tf.displaced
    facts.lifted, facts.ends_in_hand, facts.held_frames = tf.lifted, tf.ends_in_hand, \
        tf.held_frames
    facts.vanished = tf.vanished
    if (facts.brought and k > tc) or tf.ends_in_hand or not tf.displaced:
        return
    # released somewhere else: it rests at its last box; the region there is the placeable,
    # read on the first frame after the hand let it go
    seen = [t for t, b in enumerate(track.boxes) if b is not None]
    last_held = max([t for t in seen if track.held[t]], default=tc)
    free = [t for t in seen if not track.held[t] and t > max(tc, last_held)
            and (hand_boxes[t] is None
                 or not _touches(_grow_box(hand_boxes[t], tcfg.touch), track.boxes[t]))]
    end_k = free[0] if free else seen[-1]
    facts.end_frame = end_k
    end = track.boxes[end_k]
    found = _placeable(frames, hands, end_k, end, facts, cfg)
    if facts.placeable_box is not None:
        facts.relation = (rest_relation(end, facts.placeable_box, cfg.into_area) if found
                          else "surface")


def _change_mask(frames: Sequence[np.ndarray], hands: Sequence[Sequence[Hand]],
                 to_first: Sequence[np.ndarray], k0: int, k1: int, k: int, threshold: float
                 ) -> np.ndarray:
    """Pixels of frame ``k`` whose Lab colour (lightness counted half) differs by more than
    ``threshold`` between frame ``k0`` (before the hand came) and ``k1`` (after it left),
    both warped into frame ``k``'s pixels; the hands and forearms seen in either are left
    out (a hand still in view is not a change of the scene)."""
    h, w = frames[k].shape[:2]
    labs = []
    hand_px = np.zeros((h, w), bool)
    for j in (k0, k1):
        m = _compose(to_first[j], cv2.invertAffineTransform(to_first[k]))
        hm = np.zeros(frames[j].shape[:2], bool)
        for hd in hands[j]:
            hm |= hd.mask(frames[j].shape[:2])
        hm |= forearm_mask(hands[j], frames[j].shape[:2], 1.2)
        if hm.any():
            hm = cv2.dilate(hm.astype(np.uint8), np.ones((5, 5), np.uint8))
            hand_px |= cv2.warpAffine(hm, m, (w, h), flags=cv2.INTER_NEAREST).astype(bool)
        warped = cv2.warpAffine(frames[j], m, (w, h), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
        warped = cv2.GaussianBlur(warped, (5, 5), 0)
        labs.append(cv2.cvtColor(warped.astype(np.float32) / 255.0, cv2.COLOR_BGR2Lab))
    d = labs[0] - labs[1]
    d[..., 0] *= 0.5
    return (np.sqrt((d * d).sum(axis=2)) > threshold) & ~hand_px


def _grow_box(box: Box, m: float) -> Box:
    d = m * _diag(box)
    return (box[0] - d, box[1] - d, box[2] + d, box[3] + d)


def _touches(hand_box: Box, box: Box) -> bool:
    return _inter(hand_box, box) > 0


def _place_change(frames: Sequence[np.ndarray], to_first: Sequence[np.ndarray], box0: Box,
                  k0: int, k1: int) -> float:
    """Mean Lab distance (lightness counted half) of a frame-0 box between frames ``k0`` and
    ``k1``, each warped into frame-0 pixels."""
    h, w = frames[0].shape[:2]
    x1, y1, x2, y2 = (int(round(v)) for v in box0)
    x1, y1, x2, y2 = max(0, x1), max(0, y1), min(w, x2), min(h, y2)
    if x2 - x1 < 2 or y2 - y1 < 2:
        return 0.0
    labs = []
    for k in (k0, k1):
        warped = cv2.warpAffine(frames[k], to_first[k], (w, h), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
        patch = cv2.GaussianBlur(warped[y1:y2, x1:x2], (5, 5), 0)
        labs.append(cv2.cvtColor(patch.astype(np.float32) / 255.0, cv2.COLOR_BGR2Lab))
    d = labs[0] - labs[1]
    d[..., 0] *= 0.5
    return float(np.sqrt((d * d).sum(axis=2)).mean())


def _still_frame(main: Sequence[Hand | None], states: Sequence[str], rule: str,
                 run_length: int = 2) -> int:
    """The middle frame of the hand's ``first`` still stretch of ``run_length`` frames, or of
    its ``longest`` one (the middle of its frames when it never stops), moved to the nearest
    frame of the stretch where the landmark model saw the hand (the fingertips of a hand
    filled in between model runs are a blend, not where they touched)."""
    if rule not in ("first", "longest"):
        raise ValueError(f"PhysicalConfig.contact {rule!r}: expected first or longest")
    seen = [t for t, h in enumerate(main) if h is not None]
    runs = _still_runs(main, states)
    long_enough = [r for r in runs if len(r) >= run_length]
    if rule == "first" and long_enough:
        span = long_enough[0]
    else:
        span = max(runs, key=len) if runs else seen
    t = span[len(span) // 2]
    looked = [k for k in span if not main[k].interpolated]
    if looked:
        t = min(looked, key=lambda k: abs(k - t))
    return t


def _still_runs(main: Sequence[Hand | None], states: Sequence[str]) -> list[list[int]]:
    """The hand's still stretches: runs of consecutive frames where it is seen and still."""
    runs: list[list[int]] = []
    run: list[int] = []
    for t in (t for t, h in enumerate(main) if h is not None):
        if states[t] == STILL and (not run or run[-1] == t - 1):
            run.append(t)
        else:
            if run:
                runs.append(run)
            run = [t] if states[t] == STILL else []
    if run:
        runs.append(run)
    return runs


def _touched(frames: Sequence[np.ndarray], hands: Sequence[Sequence[Hand]],
             main: Sequence[Hand | None], states: Sequence[str], to_first: Sequence[np.ndarray],
             facts: InteractionFacts, cfg: PhysicalConfig | None = None) -> None:
    """The contact frame and what the fingertips reached there: the middle frame of the
    hand's first still stretch of ``contact_run`` frames (a hand stops where it first touches;
    later stops are holds and releases; ``contact="longest"``: its longest stretch; the middle
    of its frames when it never stops), and the object proposal most covered by discs around
    the fingertips, else a square at the fingertips one hand-diagonal wide."""
    cfg = cfg or PhysicalConfig()
    facts.stopped = any(len(r) >= cfg.contact_run for r in _still_runs(main, states))
    if cfg.contact_needs_stop and not facts.stopped:
        return  # never still: nothing was touched
    t = _still_frame(main, states, cfg.contact, cfg.contact_run)
    hand = main[t]
    frame = frames[t]
    h, w = frame.shape[:2]
    hb = hand.box(0.0)
    r = max(2, round(0.25 * _diag(hb)))
    discs = np.zeros((h, w), np.uint8)
    for tip in hand.fingertips:
        cv2.circle(discs, (round(float(tip[0])), round(float(tip[1]))), r, 1, -1)
    not_obj = _not_object_mask(frame, hands[t])
    proposer = ObjectProposer(ObjectnessConfig(max_objects=10))
    proposer.fit_background(frames)
    best, best_n = None, 0
    for box, _score, mask in proposer.propose(frame, not_obj):
        n = int((mask & discs.astype(bool)).sum())
        if n > best_n and (box[2] - box[0]) * (box[3] - box[1]) < 0.25 * h * w:
            best, best_n = box, n
    if best is None:
        c = hand.fingertips.mean(axis=0)
        half = 0.5 * _diag(hb)
        best = _clip((c[0] - half, c[1] - half, c[0] + half, c[1] + half), w, h)
        if best is None:
            return
    facts.contact_frame, facts.contact_box = t, tuple(float(v) for v in best)


def _not_object_mask(frame: np.ndarray, hands: Sequence[Hand]) -> np.ndarray:
    """What is hand or arm in ``frame`` and so never the object: the landmark skeleton, the
    forearm band, the dilated landmark hull and the region joined to the wrist in the arm's
    colours (a sleeve, a bare forearm; ``hoi/arm_region.py``)."""
    h, w = frame.shape[:2]
    m = hand_and_arm_mask(frame, hands)
    for hd in hands:
        m |= hd.mask((h, w))
    return m | forearm_mask(hands, (h, w), 1.2)


def _clip(box: Box, w: int, h: int) -> Box | None:
    x1, y1, x2, y2 = max(0.0, box[0]), max(0.0, box[1]), min(float(w), box[2]), min(float(h), box[3])
    return (x1, y1, x2, y2) if x2 - x1 >= 2 and y2 - y1 >= 2 else None


def _far(hand: Hand, box0: Box, to_first_t: np.ndarray) -> bool:
    """True when the hand (frame t) is clear of a frame-0 box, with a margin of a tenth of
    its size (the landmarks lie inside the fingers' outline; a box fitted tightly to the
    object, with the hand's hull kept out of it, is otherwise "clear" while fingers cover it)."""
    hb = _map_box(to_first_t, hand.box(0.1))
    return hb[2] < box0[0] or hb[0] > box0[2] or hb[3] < box0[1] or hb[1] > box0[3]


def _hand_mask_small(hands: Sequence[Hand], full: tuple[int, int],
                     small: tuple[int, int]) -> np.ndarray:
    """The hands' and forearms' mask at the working size, drawn there from the landmarks
    scaled down (drawing at full size and shrinking costs ten times as much)."""
    sy, sx = small[0] / full[0], small[1] / full[1]
    scaled = [Hand(h.landmarks * np.array([sx, sy, 1.0]), h.score, h.handedness, h.palm)
              for h in hands]
    m = np.zeros(small, bool)
    for h in scaled:
        m |= h.mask(small)
    return m | forearm_mask(scaled, small, 1.2)


def _carry_state(a: np.ndarray, b: np.ndarray, ha: Hand, hb: Hand, cam: np.ndarray,
                 scale: float, diag: float, cfg: PhysicalConfig, bodies: list[float]
                 ) -> tuple[str, float | None, Box | None]:
    """Between working frames ``a`` and ``b``, for the hand ``ha`` -> ``hb``: ``still`` (no
    share) or carry / free, the share of the ring around the hand that moved with it, and
    the full-resolution box (frame b) of the co-moving pixels joined to the hand. The share
    of the ring behind the wrist that moved with the hand is appended to ``bodies`` (when
    the hand moved)."""
    sh, sw = a.shape
    pa = ha.landmarks[:, :2] * scale
    pb = hb.landmarks[:, :2] * scale
    v_hand = (pb - _apply(cam, pa)).mean(axis=0)  # the hand's own motion, camera taken off
    speed = float(np.linalg.norm(v_hand))
    if speed < cfg.min_hand_speed * diag * scale:
        return STILL, None, None
    flow = cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 9, 3, 5, 1.1, 0)
    ys, xs = np.mgrid[0:sh, 0:sw].astype(np.float32)
    cam_flow = np.stack([cam[0, 0] * xs + cam[0, 1] * ys + cam[0, 2] - xs,
                         cam[1, 0] * xs + cam[1, 1] * ys + cam[1, 2] - ys], axis=2)
    own = flow - cam_flow
    full = (round(sh / scale), round(sw / scale))
    hand_a = _hand_mask_small([ha], full, (sh, sw))
    hbox = np.array(ha.box(0.0)) * scale
    r = max(2, round(cfg.ring * float(np.hypot(hbox[2] - hbox[0], hbox[3] - hbox[1]))))
    # the pixels next to the hand take its motion from the flow's smoothing window: skipped
    near = cv2.dilate(hand_a.astype(np.uint8), np.ones((2 * cfg.flow_margin + 1,) * 2,
                                                       np.uint8)).astype(bool)
    # a pixel the hand moves over has no true match in frame b: the flow drags it along with
    # the hand, onto the hand. Pixels whose flow ends on the hand in frame b are skipped
    near_b = cv2.dilate(_hand_mask_small([hb], full, (sh, sw)).astype(np.uint8),
                        np.ones((2 * cfg.flow_margin + 1,) * 2, np.uint8)).astype(bool)
    tx = np.clip(np.round(xs + flow[..., 0]), 0, sw - 1).astype(int)
    ty = np.clip(np.round(ys + flow[..., 1]), 0, sh - 1).astype(int)
    ring = cv2.dilate(hand_a.astype(np.uint8), cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))).astype(bool) & ~near & ~near_b[ty, tx]
    # a held object is at the fingers and palm, not behind the wrist (the forearm, a sleeve)
    wrist, base = pa[0], pa[9]
    ahead = (xs - wrist[0]) * (base[0] - wrist[0]) + (ys - wrist[1]) * (base[1] - wrist[1])
    behind = ring & (ahead < 0)
    ring &= ahead >= 0
    if ring.sum() < 4:
        bodies.append(0.0)
        return FREE, 0.0, None
    err = np.linalg.norm(own - v_hand[None, None, :], axis=2)
    moving = err < cfg.co_move_tolerance * speed
    co = ring & moving
    share = float(co.sum() / ring.sum())
    # what moves with the hand behind the wrist (beside the forearm) moves with the arm and
    # the body (a person walking), not in the hand
    body = float((behind & moving).sum() / behind.sum()) if behind.sum() >= 4 else 0.0
    bodies.append(body)
    if share < cfg.min_carry_share:
        return FREE, share, None
    # the co-moving pixels joined to the hand: the largest component touching it
    touch = cv2.dilate(near.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    n, lbl = cv2.connectedComponents(co.astype(np.uint8), connectivity=8)
    best, best_n = 0, 0
    for k in range(1, n):
        comp = lbl == k
        if (comp & touch).any() and comp.sum() > best_n:
            best, best_n = k, int(comp.sum())
    if best == 0:
        return FREE, share, None
    yy, xx = np.nonzero(lbl == best)
    dx, dy = float(v_hand[0]), float(v_hand[1])  # moved with the hand into frame b
    box = ((xx.min() + dx) / scale, (yy.min() + dy) / scale, (xx.max() + 1 + dx) / scale,
           (yy.max() + 1 + dy) / scale)
    return CARRY, share, box


def _placeable(frames: Sequence[np.ndarray], hands: Sequence[Sequence[Hand]], k: int,
               end: Box, facts: InteractionFacts, cfg: PhysicalConfig) -> bool:
    """The region the object came to rest on or in, on frame ``k`` (``end``: the object's box
    there): the object proposal overlapping the grown end box most, other than the object
    itself; the surface under the object when nothing stands out there (then False)."""
    frame = frames[k]
    h, w = frame.shape[:2]
    last = k
    proposer = ObjectProposer(ObjectnessConfig(max_objects=10))
    proposer.fit_background(frames)
    not_obj = _not_object_mask(frame, hands[last])
    if cfg.object_track is not None:
        # the forearm is no placeable either (it reads as one beside a released object)
        not_obj |= forearm_mask(hands[last], (h, w), 1.2)
    ex, ey = (end[2] - end[0]), (end[3] - end[1])
    grown = (end[0] - ex, end[1] - 0.5 * ey, end[2] + ex, end[3] + 1.5 * ey)
    best, best_score = None, 0.0
    end_area = max(1.0, ex * ey)
    for box, _score, _mask in proposer.propose(frame, not_obj):
        area = (box[2] - box[0]) * (box[3] - box[1])
        inter = _inter(box, grown)
        if inter <= 0:
            continue
        # the object itself, loosely boxed (a proposal's box runs a few pixels past the
        # object's edge on every side: a third of its size each way is 3x its area)
        same = _inter(box, end) / max(1.0, min(area, end_area)) > 0.7 and area < 3.0 * end_area
        if same:
            continue
        s = inter / max(1.0, area) + inter / max(1.0, (grown[2] - grown[0]) * (grown[3] - grown[1]))
        if s > best_score:
            best, best_score = box, s
    if best is None:
        # nothing stands out there: the surface under the object
        best = _clip((end[0] - ex, end[1] + 0.5 * ey, end[2] + ex, end[3] + ey), w, h)
        if best is None:
            return False
        found = False
    else:
        found = True
    facts.placeable_frame, facts.placeable_box = last, tuple(float(v) for v in best)
    c = _centre(end)
    inside = best[0] <= c[0] <= best[2] and best[1] <= c[1] <= best[3]
    big = (best[2] - best[0]) * (best[3] - best[1]) >= cfg.into_area * end_area
    facts.relation = "in" if inside and big else "on"
    return found


def _inter(a: Box, b: Box) -> float:
    return max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))


# --------------------------------------------------------------------------------------------
# decision


def decide_action(facts: InteractionFacts, config: PhysicalConfig | None = None
                  ) -> PhysicalDecision:
    """The robot action class of a clip's facts (the module doc lists the rules)."""
    cfg = config or PhysicalConfig()
    if facts.hand_frames < cfg.min_hand_frames:
        return PhysicalDecision(None, f"a hand in {facts.hand_frames} of {facts.frames} "
                                      f"frames (fewer than {cfg.min_hand_frames})", facts)
    if facts.contact_box is None:
        if cfg.contact_needs_stop and not facts.stopped:
            return PhysicalDecision(None, "a hand, but it never stopped: nothing was touched",
                                    facts)
        return PhysicalDecision(None, "a hand, but nothing it reached", facts)
    if cfg.pick_when_vacated and facts.vacated and facts.hand_at_end:
        return PhysicalDecision("pick", f"the object's place is empty at the end "
                                        f"({facts.vacated_share:.0%} of it changed) and the "
                                        "hand is still in view: lifted and held", facts)
    if cfg.held_away_is_move and facts.brought and facts.took and facts.held_from_start \
            and not facts.hand_at_end:
        return PhysicalDecision("move", "the hand held the object from the first frame (never "
                                        "seen resting) and carried it out of view: moved",
                                facts)
    if facts.brought and facts.took:
        return PhysicalDecision(None, "the hand came and went with the object: nothing was "
                                      "taken or left", facts)
    if cfg.decide_from_track and facts.tracked and (
            not facts.brought or facts.object_frame < facts.contact_frame):
        # an object segmented where it stood before the hand came was not brought by it
        return _decide_from_track(facts)
    if facts.took:
        return PhysicalDecision("pick", "the hand left with what it reached", facts)
    if cfg.put_needs_change and facts.brought and not facts.changed and facts.vacated:
        return PhysicalDecision("pick", "read as brought, but the touched place looks as "
                                        f"before ({facts.place_change:.0f}) and the object's "
                                        f"place is empty at the end ({facts.vacated_share:.0%} "
                                        "of it changed): taken from there", facts)
    if cfg.handled_in_place_is_none and facts.brought and not facts.changed \
            and not facts.vacated and facts.hand_on_place_at_end:
        return PhysicalDecision(None, "the object moved with the hand but its place looks as "
                                      f"before ({facts.place_change:.0f}) and the hand is still "
                                      "on it at the end: handled where it stood (lifted or "
                                      "tilted and put back), no robot primitive", facts)
    if facts.brought:
        verb = "put_into" if facts.relation == "in" else "put_onto"
        return PhysicalDecision(verb, f"the hand brought the object and left it "
                                      f"{facts.relation or 'on'} another region", facts)
    if facts.changed and cfg.put_when_lifted and facts.hand_lifted:
        verb = "put_into" if facts.relation == "in" else "put_onto"
        return PhysicalDecision(verb, f"the touched place changed and the hand rose "
                                      f"{facts.hand_rise:.1f} hand diagonals before it let go: "
                                      f"lifted and set {facts.relation or 'on'} another region",
                                facts)
    if facts.changed:
        return PhysicalDecision("move", "nothing was carried in or out, but the touched place "
                                        f"changed ({facts.place_change:.0f}): displaced", facts)
    if cfg.vacated_is_taken and facts.vacated:
        return PhysicalDecision("pick", "nothing was seen carried and the touched place looks as "
                                        "before, but the object's place is empty at the end "
                                        f"({facts.vacated_share:.0%} of it changed): taken",
                                facts)
    return PhysicalDecision("reach", "the hand reached the object and left it as it was",
                            facts)


def _decide_from_track(facts: InteractionFacts) -> PhysicalDecision:
    """The action from the touched object's track (#27 item 4), for an object that was there
    before the hand came:

    * in the hand at the end (or carried out of view), moved or lifted: ``pick`` (the track,
      not the co-motion of the way out, says whether it was taken: a pushed object moves with
      the hand too);
    * released elsewhere: ``put_into`` / ``put_onto`` when it rests in / on another region
      (``on`` only when it left the surface: an object slid against another looks "on" it in
      2D), else ``move`` (beside another region, or on the bare surface);
    * where it was: ``none`` when it was lifted on the way (SSv2's "lifting up and putting
      back" has no robot primitive), else ``reach`` (contact without displacement).
    """
    d = f"{facts.displacement:.1f} object diagonals"
    if facts.ends_in_hand:
        if facts.lifted or facts.displaced or facts.vanished:
            how = "lifted" if facts.lifted else "taken out of sight" if facts.vanished \
                else "moved"
            return PhysicalDecision("pick", f"the object went with the hand ({how}, {d}) and "
                                            "is held at the end", facts)
        return PhysicalDecision("reach", f"the hand holds the object where it was ({d})", facts)
    if facts.displaced:
        if facts.relation == "in":
            return PhysicalDecision("put_into", f"released inside another region ({d})", facts)
        if facts.relation == "on" and facts.lifted:
            return PhysicalDecision("put_onto", f"lifted and released on another region ({d})",
                                    facts)
        where = "beside another region" if facts.relation in ("on", "beside") else \
            "on the surface"
        return PhysicalDecision("move", f"displaced and released {where} ({d})", facts)
    if facts.lifted:
        return PhysicalDecision(None, f"lifted and put back where it was ({d}): no robot "
                                      "primitive", facts)
    return PhysicalDecision("reach", f"the hand reached the object and left it where it was "
                                     f"({d})", facts)


# --------------------------------------------------------------------------------------------
# the command


@dataclass
class PhysicalCommand:
    """A clip's command from its physical facts, with the decision and the named crops."""

    command: str
    score: float
    reason: str
    decision: PhysicalDecision
    names: dict[str, list[tuple[str, float]]]
    #: the crops that were named, per role (frame position in F~, box)
    crops: dict[str, tuple[int, Box]]
    hands: list[list[Hand]]


def physical_command(frames: Sequence[np.ndarray], landmarker, namer,
                     config: PhysicalConfig | None = None, k: int = 3) -> PhysicalCommand:
    """Stage 1 on recorded footage: hands tracked over F~ (``landmarker.track``), the facts
    and the action (:func:`analyse_interaction`, :func:`decide_action`), the object named on
    the crop where it is seen whole and the placeable on the last frame (``namer``:
    ``candidates(crops, k, roles)``), fused by Eq. (3) over the decided action."""
    from h2r_pipeline.video_understanding.hoi.detection import crop as cut
    from h2r_pipeline.video_understanding.language.captioning import (
        CommandResult,
        fuse_command,
        referring_result,
    )
    from h2r_pipeline.video_understanding.objects.object_naming import name_candidates

    cfg = config or PhysicalConfig()
    if cfg.colour_words not in ("always", "distinguish"):
        raise ValueError(f"PhysicalConfig.colour_words {cfg.colour_words!r}: expected "
                         "'always' or 'distinguish'")
    hands = landmarker.track(frames, cfg.tracking)
    facts = analyse_interaction(frames, hands, cfg)
    decision = decide_action(facts, cfg)
    crops: dict[str, tuple[int, Box]] = {}
    if facts.clear_box is not None:
        crops["pickable"] = (int(facts.clear_frame), facts.clear_box)
    if facts.placeable_box is not None:
        crops["placeable"] = (int(facts.placeable_frame), facts.placeable_box)
    names: dict[str, list[tuple[str, float]]] = {}
    if decision.action is not None and crops:
        roles = list(crops)
        images = [cut(frames[crops[r][0]], crops[r][1], pad=cfg.name_pad) for r in roles]
        for r, c in zip(roles, name_candidates(namer, images, k=k, roles=roles), strict=True):
            names[r] = [(p, s) for p, s in c if p]
        _colour_from_segment(names, facts, frames)
    if decision.action is None:
        res = CommandResult.none(decision.reason)
    else:
        res = fuse_command(decision.probabilities(1.0), names)
        if res.command == NONE_COMMAND and decision.action in ("move", "put_into", "put_onto") \
                and names.get("pickable"):
            # no phrase for where it went: the object was still taken - say so with the verb
            # that needs no target
            res = fuse_command(_one_hot("pick"), names)
        if cfg.colour_words == "distinguish":
            res = referring_result(res)
    return PhysicalCommand(res.command, res.score, res.reason or decision.reason, decision,
                           names, crops, hands)


def _colour_from_segment(names: dict[str, list[tuple[str, float]]], facts: InteractionFacts,
                         frames: Sequence[np.ndarray]) -> None:
    """The object's colour word from its segment's own pixels (#27 item 5), in place of the
    one the namer read off the crop (whose background can outvote a small object)."""
    if not facts.segmented or not names.get("pickable") or facts.object_frame is None:
        return
    colours = mask_colour(frames[facts.object_frame], facts.object_box, facts.object_mask)
    if not colours:
        return
    word = colours[0][0]
    names["pickable"] = [(f"{word} {p.split(' ', 1)[1]}" if " " in p else p, s)
                         for p, s in names["pickable"]]


#: the columns of :func:`physical_table`
PHYSICAL_COLUMNS = ["video_id", "action", "command", "score", "reason", "pickable", "placeable",
                    "hand_frames", "frames", "facts"]


def physical_table(video_ids: Sequence[str], load_clip, landmarker, namer,
                   config: PhysicalConfig | None = None, log=None) -> pd.DataFrame:
    """One row per video of a batch of recorded footage: the action decided from its physical
    facts (``None``: no robot action), the command, why, the named phrases and the facts as
    JSON. ``load_clip(video_id)`` gives the clip's F~ frames; a clip that cannot be read or
    analysed gets ``none`` with the error as its reason, and the rest of the batch goes on."""
    import json

    rows = []
    for vid in video_ids:
        try:
            frames = load_clip(vid)
            r = physical_command(frames, landmarker, namer, config)
        except (ValueError, OSError, cv2.error) as e:
            rows.append({"video_id": vid, "action": None, "command": NONE_COMMAND, "score": 0.0,
                         "reason": f"physical analysis failed: {e}", "pickable": None,
                         "placeable": None, "hand_frames": 0, "frames": 0, "facts": "{}"})
            continue
        facts = r.decision.facts
        phrase = {role: (c[0][0] if c else None) for role, c in r.names.items()}
        rows.append({"video_id": vid, "action": r.decision.action, "command": r.command,
                     "score": float(r.score), "reason": r.reason,
                     "pickable": phrase.get("pickable"), "placeable": phrase.get("placeable"),
                     "hand_frames": facts.hand_frames, "frames": facts.frames,
                     "facts": json.dumps(facts.to_dict(), default=float)})
        if log is not None:
            log(f"{vid}: {r.command} ({r.reason})")
    return pd.DataFrame(rows, columns=PHYSICAL_COLUMNS)
