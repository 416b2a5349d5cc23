"""Algorithm 1 of the paper, Stage 1: one video -> one grammar-free command.

    keyframes F^ -> hand-object crops -> object selection -> object names   (IOUM, Sec. 3.4.1)
    TSM action distribution A                                               (AUM, Sec. 3.4.2)
    S = A + I, the fused command                                            (Eq. 3, Sec. 3.4.3)

The per-batch assets materialise each step (``keyframes``, ``hand_object_crops``,
``selected_objects``, ``object_names``, ``action_labels``) and ``commands`` applies the last
one, :func:`fuse_steps`, to their outputs. :class:`Algorithm1` composes the same steps in
memory for one clip, with the detector and namer the batch was run with; the BLEU ablations
("w/o key frame", "w/o object sel.") run it with another ``IOUMConfig``. Both end in
:func:`fuse_steps`, so "ours" and its ablations differ only in the switch being ablated.
The action distribution enters as the TSM's output (``action_labels``): it does not depend on
the IOUM switches, so it is computed once per video.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from h2r_pipeline.video_understanding.captioning import CommandResult, fuse_command
from h2r_pipeline.video_understanding.hoi import HandObjectDetector
from h2r_pipeline.video_understanding.interacted_objects import (
    Candidates,
    IOUMConfig,
    VideoObjects,
    understand_objects,
)
from h2r_pipeline.video_understanding.object_naming import ObjectNamer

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
        """Keyframes -> crops -> selection -> names of one clip."""
        return understand_objects(clip_frames, clip_indices, keyframe_positions, self.detector,
                                  self.namer, self.config)

    def command(self, clip_frames: Sequence[np.ndarray], clip_indices: Sequence[int],
                keyframe_positions: Sequence[int],
                action_probs: Sequence[float] | np.ndarray) -> CommandResult:
        """The fused command of one clip given its TSM action distribution."""
        objs = self.objects(clip_frames, clip_indices, keyframe_positions)
        return fuse_steps(action_probs, objs.names, any(d.hands for d in objs.detections))
