"""The physical facts of a clip and the action they give, on small drawn clips: a textured
table, a textured block and a hand whose 21 landmarks the test knows (MediaPipe does not find
a drawn hand, so the hands are given as the tracker would give them)."""

import cv2
import numpy as np
import pytest

from h2r_pipeline.video_understanding.actions import physical_interaction as pi
from h2r_pipeline.video_understanding.hoi.hands import Hand, landmark_region
from h2r_pipeline_tests.video_understanding.drawn_hands import upright_hand as drawn_upright_hand

W, H = 240, 180
SKIN = (140, 170, 215)


def upright_hand(cx: float, tip_y: float, size: float = 44.0) -> Hand:
    """The drawn upright hand at this test's size."""
    return drawn_upright_hand(cx, tip_y, size)


def textured(shape, base, spread, rng) -> np.ndarray:
    noise = rng.integers(-spread, spread + 1, size=(shape[0] // 4 + 1, shape[1] // 4 + 1, 1))
    noise = cv2.resize(noise.astype(np.float32), (shape[1], shape[0]),
                       interpolation=cv2.INTER_NEAREST)[..., None]
    return np.clip(np.array(base, np.float32) + noise, 0, 255).astype(np.uint8)


def clip(kind: str, seed: int = 0):
    """(frames, hands): the hand comes up from the bottom edge to a block at (120, 60), stops,
    and goes back down. ``pick``: the block goes with it; ``reach``: it stays; ``put``: the
    hand brings the block and leaves it on a tray; ``none``: no hand at all."""
    rng = np.random.default_rng(seed)
    table = textured((H, W), (150, 150, 150), 25, rng)
    block = textured((22, 22), (40, 60, 200), 60, rng)
    frames, hands = [], []
    path = ([None] * 3 + [170 - 14 * k for k in range(7)] + [72] * 4
            + [72 + 14 * k for k in range(1, 8)] + [None] * 3)
    for t, tip in enumerate(path):
        img = table.copy()
        if kind == "put":
            cv2.rectangle(img, (92, 36), (150, 92), (60, 170, 60), -1)
        if kind == "none":
            tip = None
        # where the block is: on the table, or at the fingertips while carried
        at_rest = (120, 60)
        carried = tip is not None and ((kind == "pick" and t >= 14) or (kind == "put" and t < 10))
        gone = (kind == "pick" and t >= 14 and tip is None) or (kind == "put" and t < 3)
        if kind == "pick" and t > 20:
            gone = True
        if not gone:
            cx, cy = (120, tip - 12) if carried else at_rest
            y0, x0 = int(cy - 11), int(cx - 11)
            if 0 <= y0 and y0 + 22 <= H:
                img[y0:y0 + 22, x0:x0 + 22] = block
        found = []
        if tip is not None:
            hand = upright_hand(120, tip)
            mask = hand.mask((H, W), thickness=0.3)
            img[mask] = SKIN
            wrist = hand.landmarks[0, :2].astype(int)
            cv2.rectangle(img, (int(wrist[0]) - 9, int(wrist[1])), (int(wrist[0]) + 9, H - 1),
                          SKIN, -1)
            found = [hand]
        frames.append(img)
        hands.append(found)
    return frames, hands


def test_no_hand_gives_none():
    frames, hands = clip("none")
    d = pi.decide_action(pi.analyse_interaction(frames, hands))
    assert d.action is None and "a hand in 0 of" in d.reason
    assert not d.probabilities().any()


def test_a_block_taken_away_is_a_pick():
    frames, hands = clip("pick")
    facts = pi.analyse_interaction(frames, hands)
    assert facts.took and not facts.brought, facts.to_dict()
    assert pi.decide_action(facts).action == "pick"
    # the block is named from where it stood before the hand came
    x1, y1, x2, y2 = facts.clear_box
    assert x1 <= 120 <= x2 and y1 <= 60 <= y2
    assert facts.clear_frame < facts.contact_frame


def test_a_block_touched_and_left_is_a_reach():
    frames, hands = clip("reach")
    facts = pi.analyse_interaction(frames, hands)
    assert not facts.took and not facts.brought and not facts.changed, facts.to_dict()
    assert pi.decide_action(facts).action == "reach"


def test_a_block_brought_and_left_on_a_tray_is_a_put():
    frames, hands = clip("put")
    facts = pi.analyse_interaction(frames, hands)
    assert facts.brought and not facts.took, facts.to_dict()
    d = pi.decide_action(facts)
    assert d.action in ("put_onto", "put_into")
    # the placeable is (mostly) the tray the block was left on
    x1, y1, x2, y2 = facts.placeable_box
    inter = max(0, min(x2, 151) - max(x1, 92)) * max(0, min(y2, 93) - max(y1, 36))
    assert inter >= 0.5 * (x2 - x1) * (y2 - y1), facts.placeable_box
    p = d.probabilities(0.9)
    assert p.sum() == pytest.approx(1.0) and p.max() == pytest.approx(0.9)


def test_camera_motion_recovers_a_shift():
    rng = np.random.default_rng(1)
    img = cv2.cvtColor(textured((120, 160), (120, 120, 120), 60, rng), cv2.COLOR_BGR2GRAY)
    img = cv2.GaussianBlur(img, (3, 3), 0)
    shifted = cv2.warpAffine(img, np.array([[1.0, 0, 3.0], [0, 1.0, -2.0]]), (160, 120),
                             borderMode=cv2.BORDER_REFLECT)
    m = pi.camera_motion(img, shifted)
    np.testing.assert_allclose(m[:, 2], [3.0, -2.0], atol=0.5)
    np.testing.assert_allclose(m[:, :2], np.eye(2), atol=0.05)


def test_landmark_region_is_upright_and_covers_the_hand():
    hand = upright_hand(100, 50)
    centre, side, angle = landmark_region(hand)
    assert abs(angle) < 0.2
    xy = hand.landmarks[:, :2]
    assert np.all(np.abs(xy - centre) <= side / 2 + 1)
    # turned a quarter: the region turns with it
    turned = Hand(np.column_stack([100 + (xy[:, 1] - 94), 94 - (xy[:, 0] - 100),
                                   np.zeros(21)]), 0.9, 0.9, hand.palm)
    _, side2, angle2 = landmark_region(turned)
    assert abs(abs(angle2) - np.pi / 2) < 0.2 and side2 == pytest.approx(side, rel=0.05)


def test_physical_command_names_the_object_with_the_decided_verb():
    frames, hands = clip("pick")

    class Tracker:
        def track(self, fr, schedule=None):
            assert len(fr) == len(frames)
            return hands

    class Namer:
        def candidates(self, crops, k=3, roles=None):
            return [[("blue block", 0.8)] if r == "pickable" else [("grey table", 0.5)]
                    for r in roles]

    r = pi.physical_command(frames, Tracker(), Namer(), pi.PhysicalConfig(colour_words="always"))
    # the noun is the namer's; the colour is read off the block's own segmented pixels
    # (drawn BGR (40, 60, 200): red), not the namer's word
    assert r.command == "pick red block up"
    assert r.decision.action == "pick" and "pickable" in r.crops
    assert r.decision.facts.segmented
    # recorded footage's default says the colour only where it tells objects apart; the
    # phrase keeps it
    plain = pi.physical_command(frames, Tracker(), Namer())
    assert plain.command == "pick block up"
    assert plain.names["pickable"][0][0] == "red block"
    with pytest.raises(ValueError, match="colour_words"):
        pi.physical_command(frames, Tracker(), Namer(), pi.PhysicalConfig(colour_words="some"))


def test_a_hand_in_one_frame_is_taken_for_a_false_detection():
    frames, hands = clip("reach")
    seen = [i for i, h in enumerate(hands) if h]
    lone = [h if i == seen[5] else [] for i, h in enumerate(hands)]
    d = pi.decide_action(pi.analyse_interaction(frames, lone))
    assert d.action is None and "a hand in 1 of" in d.reason


class _Tracker:
    def __init__(self, hands):
        self.hands = hands

    def track(self, frames, schedule=None):
        return self.hands


class _Namer:
    def candidates(self, crops, k=3, roles=None):
        return [[("blue block", 0.8)] if r == "pickable" else [("green tray", 0.6)]
                for r in roles]


def test_physical_table_keeps_the_batch_when_one_clip_fails():
    import json

    frames, hands = clip("put")

    def load(vid):
        if vid == "broken":
            raise ValueError("broken.mp4: no frames could be decoded")
        return frames

    df = pi.physical_table(["a", "broken"], load, _Tracker(hands), _Namer(),
                           pi.PhysicalConfig(colour_words="always"))
    assert list(df.columns) == pi.PHYSICAL_COLUMNS
    a, broken = df.iloc[0], df.iloc[1]
    # the colour is the block's own (drawn red), the noun the namer's
    assert a["command"] in ("put red block onto green tray", "put red block into green tray")
    assert a["pickable"] == "red block" and a["placeable"] == "green tray"
    assert json.loads(a["facts"])["brought"] is True
    assert broken["command"] == "none" and "broken.mp4" in broken["reason"]


def test_command_table_takes_recorded_videos_from_the_physical_table():
    import pandas as pd

    from h2r_pipeline.video_understanding.language.algorithm1 import command_table
    from h2r_pipeline.vocabulary import ACTION_NAMES

    frames, hands = clip("pick")
    phys = pi.physical_table(["rec"], lambda v: frames, _Tracker(hands), _Namer())
    labels = pd.DataFrame([{"video_id": v, "action": "pretend_pick",
                            **{f"p_{a}": float(a == "pretend_pick") for a in ACTION_NAMES}}
                           for v in ("rec", "tsm")])
    names = pd.DataFrame([{"video_id": "tsm", "role": "pickable", "phrase": "red ball",
                           "candidates": '[["red ball", 0.9]]'}])
    dets = pd.DataFrame([{"video_id": v, "kind": "hand"} for v in ("rec", "tsm")])
    out = command_table(["rec", "tsm"], labels, names, dets, phys).set_index("video_id")
    assert out.loc["rec", "command"] == "pick block up"  # recorded: no colour word needed
    assert out.loc["rec", "pickable"] == "red block"
    assert out.loc["rec", "action"] == "pick"
    assert out.loc["tsm", "command"] == "pretend to pick red ball up"


def body_clip(seed: int = 0):
    """(frames, hands): a person seen whole reaches a block and walks off without it: the
    hand, and the textured body behind and around it, come up together to the block, stop,
    and go back down together; the block stays where it was."""
    rng = np.random.default_rng(seed)
    table = textured((H, W), (150, 150, 150), 25, rng)
    body = cv2.resize(textured((H // 3, 50), (90, 60, 120), 70, rng), (150, H),
                      interpolation=cv2.INTER_NEAREST)  # coarse cloth: 12-pixel patches
    block = textured((22, 22), (40, 60, 200), 60, rng)
    frames, hands = [], []
    path = ([130 - 12 * k for k in range(8)] + [46] * 4 + [46 + 12 * k for k in range(1, 8)])
    for tip in path:
        img = table.copy()
        top = min(H, tip - 10)  # the body, behind the hand, from just above its fingertips
        img[top:, 45:195] = body[:H - top]
        img[23:45, 109:131] = block  # on the table, in front of the body
        hand = upright_hand(120, tip)
        img[hand.mask((H, W), thickness=0.3)] = SKIN
        frames.append(img)
        hands.append([hand])
    return frames, hands


def test_what_moves_with_the_body_as_with_the_hand_is_not_carried():
    frames, hands = body_clip()
    facts = pi.analyse_interaction(frames, hands, pi.PhysicalConfig(body_control=True))
    assert not facts.brought and not facts.took, facts.to_dict()
    assert pi.decide_action(facts, pi.PhysicalConfig(body_control=True)).action == "reach"
    # without the control behind the wrist (the default), the walking body reads as
    # something held
    loose = pi.analyse_interaction(frames, hands, pi.PhysicalConfig(body_control=False))
    assert loose.brought or loose.took, loose.to_dict()


def test_a_way_of_one_or_two_moving_frames_carries_nothing():
    frames, hands = clip("pick")
    # the hand is seen leaving in two frames only: too few to tell a carry from noise
    seen = [i for i, h in enumerate(hands) if h]
    tc = pi.analyse_interaction(frames, hands).contact_frame
    short = [h if i <= tc + 2 else [] for i, h in enumerate(hands)]
    facts = pi.analyse_interaction(frames, short)
    assert facts.moving_out == 0 and not facts.took, facts.to_dict()
    assert len(seen) > tc + 2


def test_contact_is_taken_where_the_landmark_model_saw_the_hand():
    """A hand filled in between two runs of the hand models has blended fingertips: contact
    goes to the nearest frame of the still stretch where the model saw the hand."""
    import dataclasses

    frames, hands = clip("reach")
    tc = pi.analyse_interaction(frames, hands).contact_frame
    seen_at = tc - 1
    filled = [[dataclasses.replace(h, interpolated=(i != seen_at)) for h in hs]
              for i, hs in enumerate(hands)]
    facts = pi.analyse_interaction(frames, filled)
    assert facts.contact_frame == seen_at, (tc, facts.contact_frame)


def draw_hand_and_arm(img: np.ndarray, tip: tuple[int, int]) -> Hand:
    """Paint an upright skin hand with its fingertip at ``tip`` and its forearm down to the
    frame's bottom edge into ``img``; returns the hand the detector would report."""
    hand = upright_hand(tip[0], tip[1])
    img[hand.mask((H, W), thickness=0.3)] = SKIN
    wrist = hand.landmarks[0, :2].astype(int)
    cv2.rectangle(img, (int(wrist[0]) - 9, int(wrist[1])), (int(wrist[0]) + 9, H - 1), SKIN, -1)
    return hand


def handled_clip(kind: str, seed: int = 0):
    """(frames, hands): the hand comes up to the block at (120, 60) and stops on it; then
    ``lift``: it lifts the block 40 pixels and holds it there to the end (``lift_aside``: 40
    up and 40 right, so its place is seen empty); ``slide``: it pushes
    the block 48 pixels right along the table and goes back down out of view; ``away``: it
    carries the block off to the left, and neither is seen after."""
    rng = np.random.default_rng(seed)
    table = textured((H, W), (150, 150, 150), 25, rng)
    block = textured((22, 22), (40, 60, 200), 60, rng)
    tips = [None] * 3 + [(120, 170 - 14 * k) for k in range(7)] + [(120, 72)] * 4
    if kind == "lift":
        tips += [(120, 72 - 8 * k) for k in range(1, 6)] + [(120, 32)] * 5
    elif kind == "lift_aside":
        # lifted up and to the right, clear of its place, and held there to the end
        tips += [(120 + 8 * k, 72 - 8 * k) for k in range(1, 6)] + [(160, 32)] * 5
    elif kind == "away":
        # lifted fast up and to the left, out of view: the hand is not seen after it goes
        tips += [(120 - 12 * k, 72 - 4 * k) for k in range(1, 5)] + [None] * 6
    else:
        tips += [(120 + 8 * k, 72) for k in range(1, 7)] + [(168, 72)] * 2
        tips += [(168, 72 + 16 * k) for k in range(1, 7)] + [None] * 3
    frames, hands = [], []
    centre = (120, 60)
    for t, tip in enumerate(tips):
        img = table.copy()
        if tip is not None and t >= 14 and tips[t - 1] is not None and tip[1] <= 72:
            # the block goes with the hand while the hand moves it
            centre = (tip[0], tip[1] - 12)
        x0, y0 = centre[0] - 11, centre[1] - 11
        if not (kind == "away" and tip is None and t > 10):  # gone with the hand
            img[y0:y0 + 22, x0:x0 + 22] = block
        found = [] if tip is None else [draw_hand_and_arm(img, tip)]
        frames.append(img)
        hands.append(found)
    return frames, hands


#: the action from the object's track, the visit split at the first touch
TRACKED = pi.PhysicalConfig(decide_from_track=True, split_at_hold=False)


def test_the_object_is_segmented_where_it_stood_and_its_track_follows_a_lift():
    frames, hands = handled_clip("lift")
    facts = pi.analyse_interaction(frames, hands, TRACKED)
    assert facts.segmented and facts.tracked, facts.to_dict()
    # the segment is the block (109..131, 49..71) seen before the hand came
    x1, y1, x2, y2 = facts.object_box
    assert abs(x1 - 109) <= 3 and abs(y1 - 49) <= 3 and abs(x2 - 131) <= 3 and abs(y2 - 71) <= 3
    assert facts.object_frame < facts.contact_frame
    # it ends 40 pixels up, in the hand: lifted off the surface and held
    assert facts.end_box[1] == pytest.approx(9, abs=4), facts.end_box
    assert facts.lifted and facts.ends_in_hand and facts.displaced
    d = pi.decide_action(facts, TRACKED)
    assert d.action == "pick" and "lifted" in d.reason


def test_a_block_pushed_along_the_table_and_left_is_a_move():
    frames, hands = handled_clip("slide")
    facts = pi.analyse_interaction(frames, hands, TRACKED)
    assert facts.tracked and facts.displaced and not facts.lifted, facts.to_dict()
    assert not facts.ends_in_hand
    # it rests 48 pixels right of where it stood
    assert (facts.end_box[0] + facts.end_box[2]) / 2 == pytest.approx(168, abs=4)
    assert pi.decide_action(facts, TRACKED).action == "move"


def test_a_block_touched_and_left_is_a_reach_by_its_track():
    frames, hands = clip("reach")
    facts = pi.analyse_interaction(frames, hands, TRACKED)
    assert facts.tracked and not facts.displaced and not facts.lifted, facts.to_dict()
    d = pi.decide_action(facts, TRACKED)
    assert d.action == "reach" and "where it was" in d.reason


def test_contact_is_the_first_stop_and_the_ways_split_at_the_hold():
    frames, hands = handled_clip("lift")
    facts = pi.analyse_interaction(frames, hands)
    # the hand stops on the block (frames 10..13), lifts it and holds it (19..23): the touch
    # is the first stop, the way in ends at the longest
    assert 10 <= facts.contact_frame <= 13, facts.states
    assert facts.hold_frame >= 19
    longest = pi.analyse_interaction(frames, hands, pi.PhysicalConfig(contact="longest"))
    assert longest.contact_frame >= 19


def test_a_block_gone_from_its_place_after_the_touch_and_never_seen_at_rest_went_with_the_hand():
    frames, hands = handled_clip("away")
    facts = pi.analyse_interaction(frames, hands, TRACKED)
    assert facts.tracked and facts.ends_in_hand, facts.to_dict()
    d = pi.decide_action(facts, TRACKED)
    assert d.action == "pick", d.reason


def test_a_block_lifted_clear_of_its_place_and_held_to_the_end_is_a_pick():
    frames, hands = handled_clip("lift_aside")
    facts = pi.analyse_interaction(frames, hands)
    # the place the block stood on is seen bare in the last frame, the hand still holds it
    assert facts.hand_at_end and facts.vacated_visible > 0.9, facts.to_dict()
    assert facts.vacated and facts.vacated_share > 0.8
    d = pi.decide_action(facts)
    assert d.action == "pick" and "empty at the end" in d.reason
    # without the rule the lift reads as brought; the emptied start with no change seen at
    # the touched place still says taken (``put_needs_change``), ...
    off = pi.PhysicalConfig(pick_when_vacated=False)
    d_off = pi.decide_action(pi.analyse_interaction(frames, hands, off), off)
    assert d_off.action == "pick" and "taken from there" in d_off.reason
    # ... and without that too the co-motion of the way in decides
    off = pi.PhysicalConfig(pick_when_vacated=False, put_needs_change=False)
    d_off = pi.decide_action(pi.analyse_interaction(frames, hands, off), off)
    assert d_off.action != "pick" and "empty at the end" not in d_off.reason


def test_a_place_left_as_it_was_or_hidden_by_the_arm_is_not_vacated():
    frames, hands = clip("reach")
    facts = pi.analyse_interaction(frames, hands)
    assert facts.vacated_visible > 0.9 and facts.vacated_share < 0.1 and not facts.vacated
    # lifted straight up: the forearm covers the place in the last frame, so it says nothing
    frames, hands = handled_clip("lift")
    facts = pi.analyse_interaction(frames, hands)
    assert facts.hand_at_end and facts.vacated_visible < 0.3 and not facts.vacated


def test_the_hand_rise_is_measured_to_its_last_stop_in_its_own_size():
    frames, hands = handled_clip("lift")
    facts = pi.analyse_interaction(frames, hands)
    size = pi._diag(hands[facts.contact_frame][0].box(0.0))
    # it lifts the block 40 pixels from where it touched and holds it there
    assert facts.hand_rise * size == pytest.approx(40, abs=4), facts.hand_rise
    assert facts.hand_lifted
    # pushed along the table: it never rises
    frames, hands = handled_clip("slide")
    facts = pi.analyse_interaction(frames, hands)
    assert facts.hand_rise < 0.05 and not facts.hand_lifted


def test_a_changed_place_is_a_put_when_the_hand_rose_before_it_let_go_else_a_move():
    facts = pi.InteractionFacts(frames=20, hand_frames=12, contact_frame=8,
                                contact_box=(10.0, 10.0, 30.0, 30.0), changed=True,
                                place_change=20.0, relation="on", hand_rise=1.2,
                                hand_lifted=True)
    d = pi.decide_action(facts)
    assert d.action == "put_onto" and "rose 1.2 hand diagonals" in d.reason
    facts.relation = "in"
    assert pi.decide_action(facts).action == "put_into"
    assert pi.decide_action(facts, pi.PhysicalConfig(put_when_lifted=False)).action == "move"
    facts.hand_lifted = False
    assert pi.decide_action(facts).action == "move"


def test_an_emptied_place_is_no_reach_even_with_the_hand_gone():
    facts = pi.InteractionFacts(frames=20, hand_frames=12, contact_frame=8,
                                contact_box=(10.0, 10.0, 30.0, 30.0), vacated=True,
                                vacated_visible=1.0, vacated_share=0.7, hand_at_end=False)
    d = pi.decide_action(facts)
    assert d.action == "pick" and "empty at the end (70%" in d.reason
    assert pi.decide_action(facts, pi.PhysicalConfig(vacated_is_taken=False)).action == "reach"
    facts.vacated = False
    assert pi.decide_action(facts).action == "reach"


def lingering_put_clip(seed: int = 0):
    """(frames, hands): the hand brings the block up from the bottom edge, leaves it on a
    tray at (120, 60), draws back to the right and stays in view there to the end."""
    rng = np.random.default_rng(seed)
    table = textured((H, W), (150, 150, 150), 25, rng)
    block = textured((22, 22), (40, 60, 200), 60, rng)
    path = [None] * 3 + [(120, 170 - 14 * k) for k in range(7)] + [(120, 72)] * 4
    path += [(120 + 14 * k, 72 + 8 * k) for k in range(1, 6)] + [(190, 112)] * 5
    frames, hands = [], []
    for t, tip in enumerate(path):
        img = table.copy()
        cv2.rectangle(img, (92, 36), (150, 92), (60, 170, 60), -1)
        if tip is not None:
            cx, cy = (120, tip[1] - 12) if t < 10 else (120, 60)
            if cy - 11 >= 0 and cy + 11 <= H:
                img[cy - 11:cy + 11, cx - 11:cx + 11] = block
            hand = upright_hand(tip[0], tip[1])
            img[hand.mask((H, W), thickness=0.3)] = SKIN
            wrist = hand.landmarks[0, :2].astype(int)
            cv2.rectangle(img, (int(wrist[0]) - 9, int(wrist[1])), (int(wrist[0]) + 9, H - 1),
                          SKIN, -1)
            hands.append([hand])
        else:
            hands.append([])
        frames.append(img)
    return frames, hands


def test_a_block_brought_and_left_with_the_hand_still_in_view_is_not_taken_for_a_pick():
    frames, hands = lingering_put_clip()
    facts = pi.analyse_interaction(frames, hands)
    # where the block was first seen (in the hand, on the way in) is bare table before and
    # after, in view at the end: nothing there was emptied
    assert facts.hand_at_end and facts.vacated_visible > 0.9, facts.to_dict()
    assert facts.vacated_share < 0.1 and not facts.vacated
    assert pi.decide_action(facts).action != "pick"


def test_a_reach_filmed_by_a_drifting_camera_leaves_its_place_as_it_was():
    frames, hands = clip("reach", seed=3)
    moved_frames, moved_hands = [], []
    for t, (frame, found) in enumerate(zip(frames, hands, strict=True)):
        # a hand-held camera: the view drifts 1.5 pixels right and 1 down a frame
        dx, dy = 1.5 * t, 1.0 * t
        m = np.float32([[1, 0, dx], [0, 1, dy]])
        moved_frames.append(cv2.warpAffine(frame, m, (W, H), borderMode=cv2.BORDER_REFLECT))
        moved_hands.append([Hand(h.landmarks + np.array([dx, dy, 0.0]), h.score, h.handedness,
                                 h.palm) for h in found])
    facts = pi.analyse_interaction(moved_frames, moved_hands)
    # the camera's motion is taken off before the place is compared: nothing emptied
    assert facts.vacated_visible > 0.9 and facts.vacated_share < 0.2, facts.to_dict()
    assert pi.decide_action(facts).action == "reach"


def path_clip(tips, blocks, seed: int = 0):
    """(frames, hands): the textured table, the block centred at ``blocks[t]`` (``None``:
    out of view) and the drawn hand with its fingertips at ``tips[t]`` (``None``: no hand),
    its forearm running to the bottom edge."""
    rng = np.random.default_rng(seed)
    table = textured((H, W), (150, 150, 150), 25, rng)
    block = textured((22, 22), (40, 60, 200), 60, rng)
    frames, hands = [], []
    for tip, c in zip(tips, blocks, strict=True):
        img = table.copy()
        if c is not None:
            x0, y0 = int(c[0]) - 11, int(c[1]) - 11
            if 0 <= y0 and y0 + 22 <= H and 0 <= x0 and x0 + 22 <= W:
                img[y0:y0 + 22, x0:x0 + 22] = block
        found = [] if tip is None else [draw_hand_and_arm(img, tip)]
        frames.append(img)
        hands.append(found)
    return frames, hands


def test_a_hand_that_never_stops_touched_nothing():
    # the hand sweeps across the table past the block at 12 pixels a frame, never still
    tips = [None] * 2 + [(20 + 12 * k, 72) for k in range(17)] + [None] * 2
    frames, hands = path_clip(tips, [(120, 60)] * len(tips))
    on = pi.PhysicalConfig(contact_needs_stop=True)
    facts = pi.analyse_interaction(frames, hands, on)
    assert not facts.stopped and facts.contact_frame is None, facts.to_dict()
    d = pi.decide_action(facts, on)
    assert d.action is None and "never stopped" in d.reason
    # without the rule (the default) the middle of the hand's frames is taken for the contact
    loose = pi.analyse_interaction(frames, hands)
    assert loose.contact_frame is not None and pi.decide_action(loose).action is not None
    # a hand that stops on the block still touches it
    facts = pi.analyse_interaction(*clip("reach"), on)
    assert facts.stopped and pi.decide_action(facts, on).action == "reach"


def held_clip(leaves: bool, seed: int = 0):
    """(frames, hands): the block is in the hand from the first frame; the hand moves it a
    little, stops, then lifts it up; ``leaves``: out of the top of the view, and neither is
    seen after; else it stops part way up and shows it there to the end."""
    tips = [(150 - 6 * k, 110) for k in range(5)] + [(126, 110)] * 4
    if leaves:
        tips += [(126, 110 - 7 * k) for k in range(1, 14)] + [None] * 4
    else:
        tips += [(126, 110 - 7 * k) for k in range(1, 6)] + [(126, 75)] * 8
    blocks = [(t[0], t[1] - 12) if t is not None else None for t in tips]
    return path_clip(tips, blocks, seed)


def test_an_object_held_from_the_first_frame_and_carried_out_of_view_is_moved():
    frames, hands = held_clip(leaves=True)
    facts = pi.analyse_interaction(frames, hands)
    # held in and out alike, never seen resting, gone with the hand at the end
    assert facts.brought and facts.took and facts.held_from_start, facts.to_dict()
    assert not facts.hand_at_end
    d = pi.decide_action(facts)
    assert d.action == "move" and "out of view" in d.reason
    off = pi.PhysicalConfig(held_away_is_move=False)
    assert pi.decide_action(facts, off).action is None
    # held and shown, still in view at the end: nothing was done to it
    frames, hands = held_clip(leaves=False)
    facts = pi.analyse_interaction(frames, hands)
    assert facts.held_from_start and facts.hand_at_end, facts.to_dict()
    assert pi.decide_action(facts).action != "move"


def test_an_object_brought_from_the_edge_and_taken_back_is_still_none():
    # held throughout, but the hand comes into view with it: not held from the first frame
    facts = pi.InteractionFacts(frames=20, hand_frames=12, contact_frame=8,
                                contact_box=(10.0, 10.0, 30.0, 30.0), brought=True, took=True,
                                held_from_start=False, hand_at_end=False, stopped=True)
    assert pi.decide_action(facts).action is None
    facts.held_from_start = True
    assert pi.decide_action(facts).action == "move"


def test_an_object_moved_with_the_hand_and_back_under_it_is_handled_in_place():
    # the hand stops on the block, lifts it 21 pixels, sets it back where it stood and rests
    # on it to the end
    tips = [None] * 3 + [(120, 170 - 14 * k) for k in range(7)] + [(120, 72)] * 3
    tips += [(120, 72 - 7 * k) for k in range(1, 4)] + [(120, 51 + 7 * k) for k in range(1, 4)]
    tips += [(120, 72)] * 8
    blocks = [(120, tip[1] - 12) if tip is not None and t >= 13 else (120, 60)
              for t, tip in enumerate(tips)]
    frames, hands = path_clip(tips, blocks)
    facts = pi.analyse_interaction(frames, hands)
    assert facts.brought and not facts.took and not facts.changed, facts.to_dict()
    assert not facts.vacated and facts.hand_on_place_at_end
    d = pi.decide_action(facts)
    assert d.action is None and "handled where it stood" in d.reason
    # without the rule the lift reads as a put
    off = pi.PhysicalConfig(handled_in_place_is_none=False)
    assert pi.decide_action(facts, off).action in ("put_onto", "put_into")
    # a hand that brings the block onto a tray and stays in view off it is no such case
    frames, hands = lingering_put_clip()
    facts = pi.analyse_interaction(frames, hands)
    assert not facts.hand_on_place_at_end, facts.to_dict()


def test_a_brought_read_with_the_touched_place_unchanged_and_the_start_emptied_is_a_take():
    facts = pi.InteractionFacts(frames=20, hand_frames=12, contact_frame=8,
                                contact_box=(10.0, 10.0, 30.0, 30.0), brought=True,
                                changed=False, place_change=8.0, vacated=True,
                                vacated_visible=1.0, vacated_share=0.6, hand_at_end=False,
                                relation="on", stopped=True)
    d = pi.decide_action(facts)
    assert d.action == "pick" and "taken from there" in d.reason
    assert pi.decide_action(facts, pi.PhysicalConfig(put_needs_change=False)).action == \
        "put_onto"
    # the place where it was left changed: a put
    facts.changed = True
    assert pi.decide_action(facts).action == "put_onto"
