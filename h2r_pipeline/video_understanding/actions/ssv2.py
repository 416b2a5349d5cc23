"""Something-Something V2 as the paper's "modified SSv2" (Sec. 4.1): the loader and label mapping.

A local SSv2 copy is read into :class:`.clip_records.ClipRecord` s whose templates are mapped to
the ten action classes of :mod:`h2r_pipeline.vocabulary`; the other templates are dropped.
Nothing is downloaded: the user points :func:`load_ssv2` at their copy.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path
from typing import Any, Literal

from h2r_pipeline.video_understanding.actions.clip_records import ClipRecord, action_index

#: Our action classes from SSv2 templates ("modified SSv2", Sec. 4.1). Keys are the templates as
#: written in the SSv2 train/validation JSON; matching ignores the square brackets, so the bare
#: names of ``something-something-v2-labels.json`` match too. The other templates are dropped.
#: Choices: reach = touching without displacing; pick = lifting clear of the table and holding;
#: move = bringing an object beside another; put_into / put_onto = placing or dropping in / on a
#: target; push_left / push_right = sliding motion by direction (pushing or pulling); lift_put_back
#: = lifting and letting it come back down; pretend_pick = SSv2's own pretending class; take_out =
#: removing an object from a container.
SSV2_TEMPLATE_MAP: dict[str, str] = {
    "Touching (without moving) [part] of [something]": "reach",
    "Poking [something] so lightly that it doesn't or almost doesn't move": "reach",
    "Picking [something] up": "pick",
    "Lifting [something] up completely without letting it drop down": "pick",
    "Moving [something] up": "pick",
    "Moving [something] closer to [something]": "move",
    "Putting [something] next to [something]": "move",
    "Putting [something] into [something]": "put_into",
    "Dropping [something] into [something]": "put_into",
    "Stuffing [something] into [something]": "put_into",
    "Putting [something] onto [something]": "put_onto",
    "Dropping [something] onto [something]": "put_onto",
    "Pushing [something] from right to left": "push_left",
    "Pulling [something] from right to left": "push_left",
    "Pushing [something] from left to right": "push_right",
    "Pulling [something] from left to right": "push_right",
    "Lifting [something] up completely, then letting it drop down": "lift_put_back",
    "Lifting up one end of [something], then letting it drop down": "lift_put_back",
    "Pretending to pick [something] up": "pretend_pick",
    "Taking [something] out of [something]": "take_out",
    "Pulling [something] out of [something]": "take_out",
}


#: What each of our action classes (from SSv2, :data:`SSV2_TEMPLATE_MAP`) becomes as a robot
#: command verb on the physical path (``physical_interaction``, #27 item 4): the robot's four
#: verbs or ``none``. It agrees with ``vocabulary.ACTIONS[...].primitive`` except where a class
#: is one of those verbs done another way:
#: - reach, pick, move, put_into, put_onto: themselves (put_into / put_onto are the verb ``put``);
#: - push_left / push_right: ``none`` - a push slides the object with no target to put it by;
#:   the physical rules read a push that ends beside another object as ``move``;
#: - lift_put_back: ``none`` - the object ends where it began (the track rule: lifted and
#:   put back where it was);
#: - pretend_pick: ``none`` - nothing moved; in 2D it cannot be told from a touch, so the
#:   physical rules read it as ``reach`` (a known confusion, counted as an error);
#: - take_out: ``pick`` - the object leaves its container in the hand, which is a pick.
PHYSICAL_VERB: dict[str, str] = {
    "reach": "reach", "pick": "pick", "move": "move", "put_into": "put_into",
    "put_onto": "put_onto", "push_left": "none", "push_right": "none",
    "lift_put_back": "none", "pretend_pick": "none", "take_out": "pick",
}


def ssv2_template_key(template: str) -> str:
    """A template without its square brackets and extra spaces, as in the SSv2 labels file."""
    return " ".join(template.replace("[", "").replace("]", "").split())


def _natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"SSv2: {path} not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"SSv2: {path} is not valid JSON ({e})") from e


def load_ssv2(
    root: str | Path,
    split: Literal["train", "validation"],
    label_map: dict[str, str] | None = None,
    missing: Literal["raise", "skip"] = "skip",
) -> list[ClipRecord]:
    """Clip records of a local Something-Something V2 copy, relabelled to our action classes.

    ``root`` holds ``something-something-v2-labels.json`` (template -> index string),
    ``something-something-v2-{train,validation}.json`` (lists of {id, label, template,
    placeholders}) and either ``videos/<id>.webm`` or ``frames/<id>/*.jpg``. Entries whose
    template is not in ``label_map`` (default :data:`SSV2_TEMPLATE_MAP`) are dropped; entries
    without video or frames are skipped with a warning (or raise with ``missing="raise"``).
    """
    root = Path(root)
    if split not in ("train", "validation"):
        raise ValueError(f"SSv2 split must be 'train' or 'validation', got {split!r}")
    wanted = _wanted_templates(SSV2_TEMPLATE_MAP if label_map is None else label_map)
    _warn_unknown_templates(root / "something-something-v2-labels.json", wanted)
    split_path = root / f"something-something-v2-{split}.json"
    entries = _read_json(split_path)
    if not isinstance(entries, list):
        raise ValueError(f"SSv2: {split_path} should be a list of entries")
    records, absent = [], []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or "id" not in entry or "template" not in entry:
            raise ValueError(f"SSv2: {split_path} entry {i} lacks 'id' or 'template'")
        key = ssv2_template_key(str(entry["template"]))
        if key not in wanted:
            continue
        vid = str(entry["id"])
        paths = _clip_paths(root, vid)
        if paths:
            records.append(ClipRecord(vid, paths, wanted[key], split))
        else:
            absent.append(vid)
    if absent:
        msg = (f"SSv2: {len(absent)} mapped {split} clips have neither {root / 'videos'}/<id>.webm "
               f"nor {root / 'frames'}/<id>/*.jpg (e.g. {absent[:3]})")
        if missing == "raise":
            raise FileNotFoundError(msg)
        warnings.warn(msg, stacklevel=2)
    return records


def _wanted_templates(label_map: dict[str, str]) -> dict[str, int]:
    """Template key -> action index of a label map; an unknown action raises naming it."""
    return {ssv2_template_key(template): action_index(action, f"SSv2 label map ({template!r})")
            for template, action in label_map.items()}


def _warn_unknown_templates(labels_path: Path, wanted: dict[str, int]) -> None:
    """Warn about mapped templates that the SSv2 labels file does not list (a typo in a map)."""
    labels = _read_json(labels_path)
    if not isinstance(labels, dict):
        raise ValueError(f"SSv2: {labels_path} should map template -> index, "
                         f"got {type(labels).__name__}")
    known = {ssv2_template_key(k) for k in labels}
    unknown = sorted(k for k in wanted if k not in known)
    if unknown:
        warnings.warn(f"SSv2: {len(unknown)} mapped templates are not in {labels_path}: "
                      f"{unknown[:3]}", stacklevel=3)


def _clip_paths(root: Path, vid: str) -> list[str]:
    """A clip's frames (``frames/<id>/*.jpg`` in natural order) or its ``videos/<id>.webm``;
    empty when it has neither."""
    frame_dir = root / "frames" / vid
    frames = sorted(frame_dir.glob("*.jpg"), key=_natural_key) if frame_dir.is_dir() else []
    if frames:
        return [str(p) for p in frames]
    if (root / "videos" / f"{vid}.webm").is_file():
        return [str(root / "videos" / f"{vid}.webm")]
    return []
