"""scan_batch: every good video is accepted, every bad one rejected with its named reason."""

from __future__ import annotations

import csv
import hashlib
from pathlib import Path

import numpy as np
import pytest

from h2r_pipeline.ingest import (
    ACCEPTED_COLUMNS,
    ANNOTATION_COLUMNS,
    REJECTED_COLUMNS,
    REJECTION_REASONS,
    check_filename,
    scan_batch,
)
from h2r_pipeline.video_understanding.video.video_io import write_video

COLUMNS = ("video_id", "file", "action", "object", "target", "command", "split")


def video(path: Path, n: int = 8, w: int = 64, h: int = 48, fps: float = 30) -> Path:
    frames = []
    for i in range(n):
        f = np.full((h, w, 3), 40, np.uint8)
        f[10:20, 2 + 3 * i: 12 + 3 * i] = 230
        frames.append(f)
    write_video(path, frames, fps)
    return path


def row(video_id: str, file: str, action: str = "pick", obj: str = "red block",
        target: str = "", command: str | None = None, split: str = "train", **extra) -> dict:
    if command is None:
        command = {"pick": f"pick {obj} up", "put_into": f"put {obj} into {target}",
                   "reach": f"reach {obj}"}.get(action, "pick red block up")
    return {"video_id": video_id, "file": file, "action": action, "object": obj,
            "target": target, "command": command, "split": split, **extra}


def write_annotations(batch: Path, rows: list[dict], columns=COLUMNS) -> None:
    with open(batch / "annotations.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


@pytest.fixture(scope="module")
def mixed_batch(tmp_path_factory) -> Path:
    """A batch folder with two good videos among one of each kind of problem."""
    b = tmp_path_factory.mktemp("batch")
    video(b / "good_b.mp4")
    video(b / "good_a.mp4", n=12, fps=25)
    for name in ("dance.mp4", "dup.mp4", "shared.mp4", "badcmd.mp4", "mismatch.mp4",
                 "stray.mp4", "clip.mp4", "stray2.mov"):
        video(b / name)
    (b / "stray2.mov").rename(b / ".hidden.mov")
    (b / "clip.mp4").rename(b / "clip.exe")
    (b / "empty.mp4").touch()
    (b / "noise.mp4").write_bytes(np.random.default_rng(0).bytes(3000))
    video(b / "still.mp4", n=1)
    video(b / "tiny.mp4", w=16, h=16)
    cut = video(b / "cut.mp4", n=20).read_bytes()
    (b / "cut.mp4").write_bytes(cut[: len(cut) // 2])
    (b / "README.md").write_text("notes about this batch")
    (b / "manifest.json").write_text("{}")
    (b / "subdir").mkdir()
    write_annotations(b, [
        row("v02", "good_b.mp4", "put_into", "blue ball", "yellow bowl"),
        row("v01", "good_a.mp4", "reach", "green cup"),
        row("v03", "dance.mp4", "dance"),
        row("v01", "dup.mp4"),
        row("v04", "shared.mp4"),
        row("v05", "shared.mp4"),
        row("v06", "badcmd.mp4", command="juggle red block"),
        row("v07", "mismatch.mp4", "pick", command="reach red block"),
        row("", "good_b.mp4"),
        row("v08", "ghost.mp4"),
        row("v09", "../escape.mp4"),
        row("v10", "sub/clip.mp4"),
        row("v11", "empty.mp4"),
        row("v12", "noise.mp4"),
        row("v13", "still.mp4"),
        row("v14", "tiny.mp4"),
        row("v15", "cut.mp4"),
    ])
    return b


@pytest.fixture(scope="module")
def scanned(mixed_batch):
    return scan_batch(mixed_batch)


def reasons(rejected) -> dict[str, str]:
    """file -> reason (files are unique in the mixed batch except the duplicate rows)."""
    return {f"{r.video_id}|{r.file}": r.reason for r in rejected.itertuples()}


def test_good_videos_are_accepted_in_video_id_order(scanned, mixed_batch):
    accepted, _, labels = scanned
    assert list(accepted.columns) == list(ACCEPTED_COLUMNS)
    # stray.mp4 has no row: accepted unlabelled, its stem as id, split test
    # v03, v06 and v07 have labels that cannot all be used: accepted all the same (issue 29)
    assert accepted["video_id"].tolist() == ["stray", "v01", "v02", "v03", "v04", "v06", "v07"]
    assert accepted.set_index("video_id").loc["stray", "split"] == "test"
    accepted = accepted[accepted.video_id != "stray"]
    a = accepted.iloc[0]
    assert (a.file, a.frame_count, a.fps, a.width, a.height) == ("good_a.mp4", 12, 25.0, 64, 48)
    assert a.duration_s == pytest.approx(12 / 25)
    assert a.path == str((mixed_batch / "good_a.mp4").resolve())
    data = (mixed_batch / "good_a.mp4").read_bytes()
    assert a.sha256 == hashlib.sha256(data).hexdigest() and a.size_bytes == len(data)
    # the labels are not in raw_videos: they are their own table
    assert list(labels.columns) == list(ANNOTATION_COLUMNS)
    assert labels["video_id"].tolist() == ["v01", "v02", "v03", "v04", "v06", "v07"]
    b = labels.set_index("video_id").loc["v02"]
    assert (b.action, b.object, b.target, b.command) == (
        "put_into", "blue ball", "yellow bowl", "put blue ball into yellow bowl")


@pytest.mark.parametrize(("key", "reason"), [
    ("v01|dup.mp4", "duplicate_video_id"),
    ("v05|shared.mp4", "duplicate_file"),
    ("good_b|good_b.mp4", "duplicate_file"),
    ("v08|ghost.mp4", "missing_file"),
    ("v09|../escape.mp4", "bad_filename"),
    ("v10|sub/clip.mp4", "bad_filename"),
    ("v11|empty.mp4", "empty_file"),
    ("v12|noise.mp4", "not_a_video"),
    ("v13|still.mp4", "too_few_frames"),
    ("v14|tiny.mp4", "bad_resolution"),
    ("v15|cut.mp4", "truncated"),
    ("|clip.exe", "bad_filename"),
    ("|.hidden.mov", "bad_filename"),
])
def test_each_problem_is_rejected_with_its_reason(scanned, key, reason):
    assert reasons(scanned[1])[key] == reason


def test_rejections_are_complete_documented_and_ordered(scanned):
    accepted, rejected, _ = scanned
    assert list(rejected.columns) == list(REJECTED_COLUMNS)
    assert len(rejected) == 13  # nothing else (sidecars, folders, v04's first claim) reported
    assert set(rejected["reason"]) <= set(REJECTION_REASONS)
    assert rejected["detail"].str.len().min() > 0
    keys = list(zip(rejected["video_id"], rejected["file"], strict=True))
    assert keys == sorted(keys)


@pytest.mark.parametrize(("video_id", "labels", "note"), [
    # the unknown action column is dropped, the command gives the action
    ("v03", ("pick", "red block", "", "pick red block up"), "unknown_action: action 'dance'"),
    # the command is kept as free text, beside the valid action and object columns
    ("v06", ("pick", "red block", "", "juggle red block"), "unknown_action_word"),
    ("v07", ("", "red block", "", "reach red block"), "bad_annotation: command 'reach red "
     "block' is a 'reach' command, the action column says 'pick'"),
])
def test_labels_that_cannot_all_be_used_keep_their_video_and_say_why(scanned, video_id, labels,
                                                                      note):
    _, rejected, table = scanned
    assert video_id not in set(rejected["video_id"])
    got = table.set_index("video_id").loc[video_id]
    assert (got.action, got.object, got.target, got.command) == labels
    assert note in got.label_note and got.label_note.startswith("line ")


def test_first_claim_on_a_shared_file_is_judged_on_its_own(scanned):
    accepted, rejected, _ = scanned
    # v04 names a good video first, so it is accepted; v05 naming the same file is not
    assert accepted.loc[accepted.video_id == "v04", "file"].tolist() == ["shared.mp4"]
    assert "v04" not in set(rejected["video_id"])


def test_scanning_twice_gives_identical_tables(mixed_batch, scanned):
    again = scan_batch(mixed_batch)
    assert all(a.equals(b) for a, b in zip(again, scanned, strict=True))


def test_folder_without_annotations_accepts_every_video_unlabelled(tmp_path):
    video(tmp_path / "a.mp4")
    video(tmp_path / "Phone clip 2.avi")
    accepted, rejected, labels = scan_batch(tmp_path)
    assert rejected.empty and labels.empty and list(labels.columns) == list(ANNOTATION_COLUMNS)
    assert accepted["video_id"].tolist() == ["Phone_clip_2", "a"]
    assert set(accepted["split"]) == {"test"}


def test_annotations_without_a_file_column_name_it_and_reject_every_video(tmp_path):
    video(tmp_path / "a.mp4")
    write_annotations(tmp_path, [row("v1", "a.mp4")], columns=("video_id", "command"))
    accepted, rejected, _ = scan_batch(tmp_path)
    assert accepted.empty
    assert rejected["reason"].tolist() == ["annotation_missing_columns"]
    assert "file" in rejected["detail"][0]


def test_only_a_file_column_is_required_and_labels_may_be_empty(tmp_path):
    for name in ("a.mp4", "b.mp4", "c.mp4", "d.mp4"):
        video(tmp_path / name)
    write_annotations(tmp_path, [
        {"file": "a.mp4"},
        {"file": "b.mp4", "action": "pick"},                       # an action label alone
        {"file": "c.mp4", "action": "reach", "object": "frog"},    # command rendered from it
        {"file": "d.mp4", "command": "put can onto black tray", "split": "novel"},
    ], columns=("file", "action", "object", "command", "split"))
    accepted, rejected, labels = scan_batch(tmp_path)
    assert rejected.empty and accepted["video_id"].tolist() == ["a", "b", "c", "d"]
    assert accepted["split"].tolist() == ["test", "test", "test", "novel"]
    got = labels.set_index("video_id")
    assert list(got.index) == ["b", "c", "d"]  # a has no label at all
    assert tuple(got.loc["b", ["action", "command"]]) == ("pick", "")
    assert tuple(got.loc["c", ["action", "object", "command"]]) == ("reach", "frog", "reach frog")
    assert tuple(got.loc["d", ["action", "object", "target"]]) == ("put_onto", "can", "black tray")


@pytest.mark.parametrize("command", [
    "put can onto tray", "reach frog", "pick bottle up", "put wooden block onto wooden block",
    "move marker to black tray", "take small red ball out of basket",
])
def test_free_noun_phrase_ground_truth_is_accepted_verbatim(tmp_path, command):
    video(tmp_path / "a.mp4")
    write_annotations(tmp_path, [{"file": "a.mp4", "command": command}], columns=("file", "command"))
    accepted, rejected, labels = scan_batch(tmp_path)
    assert rejected.empty and labels["command"].tolist() == [command]


@pytest.mark.parametrize(("command", "reason", "message", "action"), [
    ("grab can", "unknown_action_word", "unknown action word 'grab'", ""),
    ("put can tray", "bad_command", "expected put X into Y | put X onto Y", ""),
    ("pick up can", "bad_command", "expected pick X up", "pick"),
    ("move big red wooden block to tray", "bad_command", "has 4 words; at most 3", "move"),
])
def test_grammar_errors_and_unknown_action_words_have_distinct_notes(tmp_path, command,
                                                                     reason, message, action):
    video(tmp_path / "a.mp4")
    write_annotations(tmp_path, [{"file": "a.mp4", "command": command}], columns=("file", "command"))
    accepted, rejected, labels = scan_batch(tmp_path)
    assert rejected.empty and accepted["video_id"].tolist() == ["a"]
    note = labels["label_note"][0]
    assert note.startswith(f"line 2: {reason}: ") and message in note
    assert labels["command"][0] == command and labels["action"][0] == action


def test_unknown_split_is_rejected_with_the_known_ones(tmp_path):
    video(tmp_path / "a.mp4")
    video(tmp_path / "b.mp4")
    write_annotations(tmp_path, [{"file": "a.mp4", "split": "real"}, {"file": "b.mp4"}],
                      columns=("file", "split"))
    accepted, rejected, _ = scan_batch(tmp_path)
    assert accepted["video_id"].tolist() == ["b"]
    assert rejected["reason"].tolist() == ["unknown_split"]
    assert "'real' is not one of train, test, novel" in rejected["detail"][0]


def test_seed_column_is_carried_as_integers(tmp_path):
    video(tmp_path / "a.mp4")
    video(tmp_path / "b.mp4")
    write_annotations(tmp_path, [row("v1", "a.mp4", seed="7"), row("v2", "b.mp4", seed="")],
                      columns=(*COLUMNS, "seed"))
    accepted, rejected, labels = scan_batch(tmp_path)
    assert rejected.empty and list(rejected.columns) == list(REJECTED_COLUMNS)
    assert labels["seed"].tolist()[0] == 7 and labels["seed"].isna().tolist() == [False, True]


def test_category_only_object_column_agrees_with_the_command(tmp_path):
    video(tmp_path / "a.mp4")
    write_annotations(tmp_path, [row("v1", "a.mp4", "put_into", "block", "bowl",
                                     command="put red block into yellow bowl")])
    accepted, rejected, _ = scan_batch(tmp_path)
    assert accepted["video_id"].tolist() == ["v1"] and rejected.empty


def test_symlink_to_a_video_outside_the_batch_is_refused(tmp_path):
    batch = tmp_path / "batch"
    batch.mkdir()
    outside = video(tmp_path / "elsewhere.mp4")
    (batch / "linked.mp4").symlink_to(outside)
    video(batch / "real.mp4")
    (batch / "inside.mp4").symlink_to(batch / "real.mp4")
    accepted, rejected, _ = scan_batch(batch)
    assert accepted["video_id"].tolist() == ["inside", "real"]
    assert rejected["reason"].tolist() == ["link_outside_batch"]
    assert str(outside) in rejected["detail"][0]


def test_nul_byte_and_over_long_field_refuse_their_row_only(tmp_path):
    for name in ("a.mp4", "b.mp4", "c.mp4"):
        video(tmp_path / name)
    write_annotations(tmp_path, [
        {"file": "a.mp4", "command": "reach c\x00an"},
        {"file": "b.mp4", "command": "reach " + "x" * 200_000},
        {"file": "c.mp4", "command": "reach can"},
    ], columns=("file", "command"))
    accepted, rejected, labels = scan_batch(tmp_path)
    assert accepted["video_id"].tolist() == ["c"] and labels["command"].tolist() == ["reach can"]
    assert rejected["reason"].tolist() == ["bad_annotation", "bad_annotation"]
    assert "NUL byte" in rejected["detail"][0] and "200006 characters" in rejected["detail"][1]
    for frame in (accepted, rejected, labels):  # a NUL is never stored
        assert not frame.astype(str).apply(lambda c: c.str.contains("\x00")).any().any()


def test_duplicated_column_name_refuses_the_file(tmp_path):
    video(tmp_path / "a.mp4")
    (tmp_path / "annotations.csv").write_text("file,command,command\na.mp4,reach can,reach cup\n")
    accepted, rejected, _ = scan_batch(tmp_path)
    assert accepted.empty and rejected["reason"].tolist() == ["duplicate_annotation_columns"]
    assert "'command'" in rejected["detail"][0]


def test_missing_batch_folder_raises_naming_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope"):
        scan_batch(tmp_path / "nope")


@pytest.mark.parametrize(("name", "ok"), [
    ("demo_01.mp4", True), ("Demo 1.MOV", True), ("a.b-c.webm", True), ("x.mkv", True),
    ("x.avi", True), (".x.mp4", False), ("a..b.mp4", False), ("a/b.mp4", False),
    ("a\\b.mp4", False), ("a\nb.mp4", False), ("clip.gif", False), ("clip", False),
    ("vidéo.mp4", False), (" lead.mp4", False), ("trail.mp4 ", False), (".mp4", False),
])
def test_filename_rule(name, ok):
    assert (check_filename(name) is None) == ok


def test_unreadable_annotations_file_rejects_every_video(tmp_path):
    video(tmp_path / "a.mp4")
    (tmp_path / "annotations.csv").write_bytes(b"video_id,file\n\xff\xfe\x00bad,\x81\n")
    accepted, rejected, _ = scan_batch(tmp_path)
    assert accepted.empty and rejected["reason"].tolist() == ["unreadable_annotations_file"]


@pytest.mark.parametrize("bad", [
    dict(video_id="a/b"),                       # unsafe id: it becomes part of artifact paths
    dict(video_id=".v1"),
])
def test_row_with_an_unsafe_id_is_bad_annotation(tmp_path, bad):
    video(tmp_path / "a.mp4")
    video(tmp_path / "b.mp4")
    args = {"video_id": "v1", "command": "pick red block up", **bad}
    write_annotations(tmp_path, [row(file="a.mp4", **args), row("v2", "b.mp4")])
    accepted, rejected, _ = scan_batch(tmp_path)
    assert accepted["video_id"].tolist() == ["v2"]
    assert rejected["reason"].tolist() == ["bad_annotation"]


@pytest.mark.parametrize(("bad", "note", "labels"), [
    (dict(target="green bowl"), "target 'green bowl' disagrees",   # pick takes no target
     ("pick", "red block", "", "pick red block up")),
    (dict(obj="blue block"), "object 'blue block' disagrees",      # not "pick red block up"
     ("pick", "red block", "", "pick red block up")),
    (dict(obj="red block into"), "bad_phrase: object column",     # a template word in it
     ("pick", "red block", "", "pick red block up")),
    (dict(action="put_into", target="yellow bowl", command="put red block onto yellow bowl"),
     "the action column says 'put_into'", ("", "red block", "yellow bowl",
                                           "put red block onto yellow bowl")),
])
def test_labels_that_disagree_keep_the_video_and_the_command(tmp_path, bad, note, labels):
    video(tmp_path / "a.mp4")
    video(tmp_path / "b.mp4")
    args = {"video_id": "v1", "command": "pick red block up", **bad}
    write_annotations(tmp_path, [row(file="a.mp4", **args), row("v2", "b.mp4")])
    accepted, rejected, table = scan_batch(tmp_path)
    assert accepted["video_id"].tolist() == ["v1", "v2"] and rejected.empty
    got = table.set_index("video_id").loc["v1"]
    assert note in got.label_note
    assert (got.action, got.object, got.target, got.command) == labels
