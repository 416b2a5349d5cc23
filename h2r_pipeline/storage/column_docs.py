"""What each column of the stored tables means: the descriptions ``dagster/column_schema``
shows beside every column on an asset page (``column_schema.table_schema``).

A column name means one thing in every table, so most descriptions are per name; the few
names whose meaning depends on the table have an entry in ``ASSET_COLUMN_DOCS``.
"""

from __future__ import annotations

COLUMN_DOCS: dict[str, str] = {
    # videos, clips, frames
    "video_id": "Identifier of the demonstration video (its file name without extension).",
    "partition": "The video batch (a folder of data/raw/) the row belongs to.",
    "file": "The video's file name inside its batch folder.",
    "path": "Path of the file the row describes.",
    "sha256": "SHA-256 of the file's content.",
    "bytes": "Size of the file in bytes.",
    "fps": "Frame rate of the video file (frames per second).",
    "frames": "Number of frames.",
    "duration_s": "Length of the video in seconds.",
    "width": "Frame width in pixels.",
    "height": "Frame height in pixels.",
    "codec": "Video codec as OpenCV reports it.",
    "reason": "Why the row has its outcome (rejection reason, selection or termination cause).",
    "problem": "What is wrong with the rejected file.",
    "frame_index": "Index of the frame in the reduced-rate clip F~.",
    "timestamp": "Time of the frame in the original video, in seconds.",
    "position": "Order of the keyframe within its video (0 = first).",
    "score": "Score of the row's choice (keyframe change, detection or selection score, or "
             "confidence).",
    "clip_frame_path": "Path of the clip frame the keyframe was taken from.",
    "source_fps": "Frame rate of the source video.",
    "target_fps": "Frame rate of the reduced clip F~.",
    # ground truth
    "action": "Action class (one of the ten of the Action Understanding Module) or robot "
              "primitive.",
    "object": "Labelled object phrase of the demonstration.",
    "target": "Labelled target (placeable) phrase; empty when the action has none.",
    "command": "The grammar-free command (e.g. `put green block into yellow bowl`).",
    "split": "Which split of the ground truth the video is in (train, test, novel).",
    "seed": "Random seed (of the generator, training run or scene).",
    # detections and objects
    "kind": "What was detected: `hand` or `object`.",
    "x1": "Left edge of the box, in pixels of the keyframe.",
    "y1": "Top edge of the box, in pixels of the keyframe.",
    "x2": "Right edge of the box, in pixels of the keyframe.",
    "y2": "Bottom edge of the box, in pixels of the keyframe.",
    "contact": "Whether the object box touches a hand box (hand-object interaction).",
    "crop_path": "Path of the cropped image of the box.",
    "role": "The object's role in the command: `pickable` or `placeable`.",
    "track_id": "Identifier of the object track across keyframes.",
    "blur": "Laplacian sharpness of the crop (higher is sharper; Eq. 8).",
    "overlap": "Overlap of the object's box with the hand's (Eq. 8).",
    "phrase": "The name the object namer gave the selected object.",
    "candidates": "The namer's alternatives with their scores.",
    "ap50": "Average precision at IoU 0.5 against the renders' boxes.",
    "keyframes": "Number of keyframes.",
    "pickable": "Name of the selected pickable object.",
    "placeable": "Name of the selected placeable object (empty when there is none).",
    # actions
    "primitive": "The robot primitive the action maps to (reach, pick, move, put; `none` for "
                 "look-alikes the robot does not imitate).",
    "confidence": "Softmax probability of the predicted action.",
    "top_actions": "The five most probable actions, best first.",
    "top_probs": "Their probabilities.",
    "true_action": "The labelled action (for scoring only; empty when unlabelled).",
    "backbone": "Network backbone of the TSM.",
    "test_set": "Table 3's test set (standard or novel objects).",
    "description": "What the row's test set holds.",
    "top1": "Top-1 accuracy in percent.",
    "top5": "Top-5 accuracy in percent.",
    "clips": "Number of clips scored.",
    # commands and BLEU
    "alternatives": "Other commands the fusion considered, with their scores.",
    "method": "The captioning method: ours (Algorithm 1), an ablation, or Video2Command.",
    "style": "How the command is written for scoring (as generated, or normalised).",
    "bleu1": "Corpus BLEU-1 against the labelled commands (0-1).",
    "bleu2": "Corpus BLEU-2 (0-1).",
    "bleu3": "Corpus BLEU-3 (0-1).",
    "bleu4": "Corpus BLEU-4 (0-1; Tables 5-6).",
    "videos": "Number of videos scored.",
    # models
    "model": "Which model the card describes.",
    "source": "Where the model or policy came from: committed, trained here, or reused.",
    "checkpoint": "Path of the model's weights.",
    "checkpoint_sha256": "SHA-256 of the weights file.",
    "n_segments": "Segments (frames) the TSM samples per clip.",
    "size": "Input frame size in pixels.",
    "epochs": "Training epochs.",
    "steps": "Training steps (or, for an episode, environment steps).",
    "val_top1": "Top-1 accuracy on the validation clips (0-1).",
    "train_clips": "Clips trained on.",
    "val_clips": "Clips validated on.",
    "train_seconds": "Wall-clock seconds of training.",
    "profile": "Run profile (smoke, quick, paper).",
    # policies and evaluation
    "algorithm": "The policy's algorithm as its policy.json names it (what ran, e.g. "
                 "`bc+dagger`, `td3 (from bc+dagger)`, `sac`).",
    "learner": "The slot of the policy in Table 7 (td3, sac, ddpg, ppo, asym_ppo), whatever "
               "trained it; `algorithm` says what ran.",
    "label_note": "Why some label of the row could not be used as given (empty when all could).",
    "hand_frames": "Frames of the reduced clip in which the tracked hand was found.",
    "facts": "The physical facts of the clip as JSON: contact frame, what moved with the hand, "
             "what changed where it touched, the resting region.",
    "configuration": "Training configuration name (fast, paper, authors).",
    "policy_path": "Folder of the policy (policy.json and weights).",
    "policy_sha256": "SHA-256 of the policy's weights.",
    "episodes": "Number of episodes.",
    "curve_path": "Path of the training curve CSV.",
    "threshold_cm": "Success threshold in centimetres (1-4, Table 7).",
    "success_rate": "Fraction of episodes that met the success condition (held for the hold "
                    "steps within the threshold).",
    "wilson_low": "Lower bound of the 95% Wilson interval of the success rate.",
    "wilson_high": "Upper bound of the 95% Wilson interval of the success rate.",
    "single_step_success_rate": "Fraction of episodes within the threshold at least once.",
    "avg_discounted_return": "Mean discounted return per episode (gamma 0.99).",
    "mean_episode_length": "Mean steps per episode.",
    "trained_with": "The training phases that ran (BC, DAgger, TD3 updates, ...).",
    "prior": "Prior of the comparison run: none (from scratch) or demonstrations.",
    "env_variant": "Training env of the comparison run (env.ENV_VARIANTS): paper, or a "
                   "learnable variant such as learnable_cartesian (tier 1).",
    "steps_to_90": "Training steps until 90% training success (empty if never).",
    "seconds_to_90": "Wall-clock seconds until 90% training success (empty if never).",
    "final_return_median": "Median held-out discounted return of the final policy.",
    "cell_dir": "Folder of the comparison run's artifacts.",
    "seeds": "Number of training seeds pooled.",
    "success_rate_mean": "Mean over seeds of the per-seed success rate.",
    "success_rate_std": "Standard deviation over seeds of the success rate.",
    "train_seconds_mean": "Mean wall-clock seconds of training per seed.",
    "episode": "Training episode number.",
    "return": "Undiscounted return of the episode.",
    "is_success": "Whether the episode ended in success.",
    "length": "Steps of the episode.",
    # execution and pages
    "outcome": "What happened to the command: executed_success, executed_failure, or why it "
               "was not run.",
    "grounded_command": "The command with its phrases mapped onto the scene's objects.",
    "grounding": "How each phrase was mapped onto a catalogue object.",
    "used": "What ran the command: the primitive's policy, or the scripted planner; empty "
            "when it was not run.",
    "success": "Whether the simulator met the primitive's success condition (not whether the "
               "command was right: see matches_ground_truth).",
    "final_error": "Distance to the goal at the end of the episode, in metres.",
    "rollout_video": "Path of the recorded rollout video.",
    "ground_truth": "The labelled command of the video (empty where unlabelled).",
    "matches_ground_truth": "Whether the command is the labelled one (empty: unverified).",
    "action_matches_ground_truth": "Whether the command's action is the labelled one "
                                   "(empty: unverified).",
    "object_matches_ground_truth": "Whether the command's object is the labelled one "
                                   "(empty: unverified).",
    "verdict": "The outcome against the ground truth, then what the simulator did; "
               "`unverified` where the video has no label.",
    "executed": "Whether the robot ran the command in simulation.",
    "contact_sheet": "Path of the keyframe contact sheet (boxes drawn).",
    "crops": "Path of the picture of the selected objects' crops.",
    "rollout": "Path of the rollout filmstrip.",
    "frame_count": "Number of frames in the video file.",
    "size_bytes": "Size of the video file in bytes.",
    "detail": "What exactly is wrong with the file (the reader's message).",
    "train_crops": "Crops the namer's head was fitted on.",
    "seeds_reaching_90": "Seeds whose training reached 90% success.",
    "steps_to_90_median": "Median over seeds of the steps to 90% training success.",
    "success_seed_mean": "Mean over seeds of the per-seed held-out success rate.",
    "success_seed_std": "Standard deviation over seeds of the held-out success rate.",
    "discounted_return": "Discounted return of the episode (gamma 0.99).",
    "seconds": "Wall-clock seconds since the training run started.",
}


def _action_probability_docs() -> dict[str, str]:
    """``p_<action>``: the TSM's probability of each action class (action_labels)."""
    from h2r_pipeline.vocabulary import ACTION_NAMES

    return {f"p_{a}": f"Softmax probability the TSM gave the action `{a}`." for a in ACTION_NAMES}


COLUMN_DOCS.update(_action_probability_docs())

#: (asset, column) -> description, where a column's meaning depends on its table
ASSET_COLUMN_DOCS: dict[tuple[str, str], str] = {
    ("keyframes", "score"): "Change score of the keyframe (Eq. 1).",
    ("hand_object_crops", "score"): "Detector confidence of the box.",
    ("selected_objects", "score"): "Selection score of the object (Eq. 8).",
    ("object_names", "score"): "The namer's score of the phrase.",
    ("commands", "score"): "Score of the fused command.",
    ("action_labels", "action"): "Predicted action class.",
    ("commands", "action"): "Predicted action class the command was built from.",
    ("drl_learning_curves", "steps"): "Environment steps when the episode ended.",
}


def column_description(column: str, asset: str | None = None) -> str | None:
    """The description of ``column`` (in ``asset``'s table when given), None when unknown."""
    if asset is not None and (asset, column) in ASSET_COLUMN_DOCS:
        return ASSET_COLUMN_DOCS[(asset, column)]
    return COLUMN_DOCS.get(column)
