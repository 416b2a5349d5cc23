"""Choosing between namers: top-k candidates from any ObjectNamer, and the model-folder digest
that keys re-use of LLaVA names."""

import os

import numpy as np
import pytest

from h2r_pipeline.video_understanding.objects.object_naming import (
    UNNAMED,
    folder_fingerprint,
    name_candidates,
)


class OneAnswer:
    """A namer with only ``name`` (like LLaVA): one phrase per crop, or UNNAMED."""

    def __init__(self, answers):
        self.answers = answers
        self.roles = None

    def name(self, crops, roles=None):
        self.roles = roles
        return self.answers[:len(crops)]


class TopK(OneAnswer):
    def candidates(self, crops, k=3, roles=None):
        return [[("red block", 0.6), ("blue block", 0.3), ("red ball", 0.1)][:k] for _ in crops]


def test_single_answer_namers_give_one_candidate_or_none():
    crops = [np.zeros((8, 8, 3), np.uint8)] * 2
    namer = OneAnswer([("red block", 0.7), (UNNAMED, 0.0)])
    assert name_candidates(namer, crops, k=3, roles=["pickable", "placeable"]) == [
        [("red block", 0.7)], []]
    assert namer.roles == ["pickable", "placeable"]


def test_namers_with_candidates_give_their_top_k():
    out = name_candidates(TopK([]), [np.zeros((8, 8, 3), np.uint8)], k=2)
    assert out == [[("red block", 0.6), ("blue block", 0.3)]]


def test_folder_fingerprint_follows_file_changes_and_names_a_missing_folder(tmp_path):
    (tmp_path / "config.json").write_text("{}")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "w.bin").write_bytes(b"1234")
    first = folder_fingerprint(tmp_path)
    assert folder_fingerprint(tmp_path) == first
    (tmp_path / "sub" / "w.bin").write_bytes(b"12345")
    assert folder_fingerprint(tmp_path) != first
    second = folder_fingerprint(tmp_path)
    st = (tmp_path / "config.json").stat()
    os.utime(tmp_path / "config.json", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert folder_fingerprint(tmp_path) != second
    with pytest.raises(FileNotFoundError, match="nope"):
        folder_fingerprint(tmp_path / "nope")
