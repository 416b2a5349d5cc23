"""The hand-object detector and the namer a batch gets: the pretrained ones by default, the
others by name."""

from pathlib import Path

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


def test_default_namer_is_the_pretrained_one_and_others_stay_by_name():
    import pandas as pd

    from h2r_pipeline.defs.objects import NamerParams, make_namer
    from h2r_pipeline.video_understanding.object_naming import AttributeNamer
    from h2r_pipeline.video_understanding.pretrained_namer import PretrainedNamer

    assert NamerParams().namer == "pretrained"
    assert isinstance(make_namer(NamerParams(), pd.DataFrame()), PretrainedNamer)
    committed = Path(__file__).resolve().parents[2] / "data" / "models" / "namer_quick"
    card = pd.DataFrame([{"checkpoint": str(committed / "model.pt")}])
    assert isinstance(make_namer(NamerParams(namer="embedded"), card), AttributeNamer)
    with pytest.raises(dg.Failure, match="pretrained, embedded or llava"):
        make_namer(NamerParams(namer="gpt"), card)
