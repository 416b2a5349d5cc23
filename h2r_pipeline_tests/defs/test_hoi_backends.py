"""The hand-object detector a batch gets: the pretrained landmarks backend by default, the
others by name."""

import dagster as dg
import pytest

from h2r_pipeline.defs.objects import HOIParams, make_detector
from h2r_pipeline.video_understanding.hoi import ClassicalHOIDetector
from h2r_pipeline.video_understanding.landmark_hoi import LandmarkHOIDetector


def test_default_backend_is_the_pretrained_landmarks_detector():
    assert HOIParams().backend == "landmarks"
    assert isinstance(make_detector(HOIParams()), LandmarkHOIDetector)


def test_classical_detector_stays_available_by_name():
    assert isinstance(make_detector(HOIParams(backend="classical")), ClassicalHOIDetector)


def test_unknown_backend_is_refused_with_the_choices():
    with pytest.raises(dg.Failure, match="landmarks, classical or torchvision"):
        make_detector(HOIParams(backend="yolo"))
