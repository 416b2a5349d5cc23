"""Algorithm 1 of the paper, Stage 1: one video -> one grammar-free command.

    keyframes F^ -> hand-object crops -> object selection -> object names   (IOUM, Sec. 3.4.1)
    TSM action distribution A                                               (AUM, Sec. 3.4.2)
    S = A + I, the fused command                                            (Eq. 3, Sec. 3.4.3)

The per-batch assets materialise each step (``keyframes``, ``hand_object_crops``,
``selected_objects``, ``object_names``, ``action_labels``) and ``commands`` applies the last
one, :func:`fuse_steps`, to their outputs (:func:`command_table`). :class:`Algorithm1` composes
the same steps in memory for one clip, with the detector and namer the batch was run with; the
BLEU ablations ("w/o key frame", "w/o object sel.") run it with another ``IOUMConfig``. Both
end in :func:`fuse_steps`, so "ours" and its ablations differ only in the switch being ablated.
The action distribution enters as the TSM's output (``action_labels``): it does not depend on
the IOUM switches, so it is computed once per video.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from h2r_pipeline.video_understanding.hoi.detection import HandObjectDetector
from h2r_pipeline.video_understanding.language.captioning import CommandResult, fuse_command
from h2r_pipeline.video_understanding.objects.interacted_objects import (
    Candidates,
    IOUMConfig,
    VideoObjects,
    by_role,
    detect_interactions,
    name_selected,
)
from h2r_pipeline.video_understanding.objects.object_naming import ObjectNamer
from h2r_pipeline.video_understanding.objects.object_selection import select_objects
from h2r_pipeline.vocabulary import ACTION_NAMES

NO_HAND = "no hand detected in the keyframes"


def fuse_steps(action_probs: Sequence[float] | np.ndarray, names: Candidates,
               hand_found: bool) -> CommandResult:
    """The last step of Algorithm 1: ``none`` (with the reason) when no hand touched anything,
    else Eq. (3) over the action distribution and the named objects' candidates."""
    if not hand_found:
        return CommandResult.none(NO_HAND)
    return fuse_command(np.asarray(action_probs, dtype=float), names)


@dataclass
class Algorithm1:
    """Stage 1 with a given hand-object detector and object namer (the configured backends)."""

    detector: HandObjectDetector
    namer: ObjectNamer
    config: IOUMConfig = field(default_factory=IOUMConfig)

    def ablated(self, **changes) -> Algorithm1:
        """The same backends with some ``IOUMConfig`` switches changed (an ablation)."""
        return Algorithm1(self.detector, self.namer, dataclasses.replace(self.config, **changes))

    def objects(self, clip_frames: Sequence[np.ndarray], clip_indices: Sequence[int],
                keyframe_positions: Sequence[int]) -> VideoObjects:
        """Keyframes -> crops -> selection -> names of one clip (every frame of the clip
        without keyframes)."""
        cfg = self.config
        positions = list(keyframe_positions) if cfg.use_keyframes else list(range(len(clip_frames)))
        detections = detect_interactions(self.detector, clip_frames, clip_indices, positions)
        selected = select_objects([clip_frames[p] for p in positions], detections, cfg.selection)
        return VideoObjects(detections, selected,
                            name_selected(self.namer, selected, cfg.name_candidates))

    def command(self, clip_frames: Sequence[np.ndarray], clip_indices: Sequence[int],
                keyframe_positions: Sequence[int],
                action_probs: Sequence[float] | np.ndarray) -> CommandResult:
        """The fused command of one clip given its TSM action distribution."""
        objs = self.objects(clip_frames, clip_indices, keyframe_positions)
        return fuse_steps(action_probs, objs.names, any(d.hands for d in objs.detections))


#: the columns of :func:`command_table`
COMMAND_COLUMNS = ["video_id", "command", "score", "alternatives", "reason", "action",
                   "pickable", "placeable"]


def command_table(video_ids: Sequence[str], action_labels: pd.DataFrame,
                  object_names: pd.DataFrame, detections: pd.DataFrame,
                  physical: pd.DataFrame | None = None) -> pd.DataFrame:
    """The last step of Algorithm 1 over a batch's materialised steps: one row per video.

    ``action_labels`` has ``video_id``, ``action`` and ``p_<action>`` per action (the TSM);
    ``object_names`` ``video_id``, ``role``, ``phrase`` and JSON ``candidates``; ``detections``
    the hand-object boxes (``video_id``, ``kind``). A video without an action label (its clip
    is missing) gets ``none`` with that reason. A video with a row in ``physical``
    (``physical_interaction.physical_table``: recorded footage) takes its command from what
    physically happened instead, with ``action`` that decision (``none`` for no action).
    """
    import json

    probs_by_video = action_labels.set_index("video_id")
    columns = [f"p_{a}" for a in ACTION_NAMES]
    phys = (physical.set_index("video_id") if physical is not None and len(physical)
            else None)
    rows = []
    for vid in sorted(video_ids):
        if phys is not None and vid in phys.index:
            r = phys.loc[vid]
            rows.append({"video_id": vid, "command": r["command"], "score": float(r["score"]),
                         "alternatives": json.dumps([[r["command"], float(r["score"])]]),
                         "reason": r["reason"],
                         "action": r["action"] if isinstance(r["action"], str) else "none",
                         "pickable": r["pickable"], "placeable": r["placeable"]})
            continue
        names = object_names[object_names["video_id"] == vid]
        if vid not in probs_by_video.index:
            res, action = CommandResult.none("no action label (clip missing)"), None
        else:
            action = str(probs_by_video.loc[vid, "action"])
            cands = by_role(list(names["role"]), [json.loads(c) for c in names["candidates"]])
            hand = ((detections["video_id"] == vid) & (detections["kind"] == "hand")).any()
            res = fuse_steps(probs_by_video.loc[vid, columns].to_numpy(dtype=float), cands,
                             bool(hand))
        phrase = {r: names.loc[names["role"] == r, "phrase"] for r in ("pickable", "placeable")}
        rows.append({"video_id": vid, "command": res.command, "score": res.score,
                     "alternatives": json.dumps(res.alternatives), "reason": res.reason,
                     "action": action,
                     **{r: p.iloc[0] if len(p) else None for r, p in phrase.items()}})
    return pd.DataFrame(rows, columns=COMMAND_COLUMNS)
