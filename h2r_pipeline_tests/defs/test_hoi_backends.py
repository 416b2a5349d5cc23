"""The hand-object detector and the namer a batch gets: the pretrained ones by default, the
others by name."""

from pathlib import Path

import dagster as dg
import pytest

from h2r_pipeline.defs.object_backends import HOIParams, make_detector
from h2r_pipeline.video_understanding.hoi.classical import ClassicalHOIDetector
from h2r_pipeline.video_understanding.hoi.landmarks import LandmarkHOIDetector


def test_default_backend_is_the_pretrained_landmarks_detector_for_recorded_footage(tmp_path):
    assert HOIParams().backend == "auto"
    assert isinstance(make_detector(HOIParams()), LandmarkHOIDetector)
    (tmp_path / "IMG_0001.mp4").write_bytes(b"")  # a folder of recordings: no generator file
    assert isinstance(make_detector(HOIParams(), batch_dir=tmp_path), LandmarkHOIDetector)


def test_auto_backend_gives_a_rendered_batch_the_detector_made_for_its_renders(tmp_path):
    from h2r_pipeline.defs.object_backends import RENDERED_BATCH_MARKER, resolve_backend
    from h2r_pipeline.synthetic import SynthConfig, generate_batch

    generate_batch(tmp_path / "synth", SynthConfig(n_videos=1, seed=3, size=(64, 48), fps=5))
    assert (tmp_path / "synth" / RENDERED_BATCH_MARKER).is_file()
    assert resolve_backend("auto", tmp_path / "synth") == "classical"
    assert isinstance(make_detector(HOIParams(), batch_dir=tmp_path / "synth"),
                      ClassicalHOIDetector)
    # a backend named in the config is used as named, rendered batch or not
    assert resolve_backend("landmarks", tmp_path / "synth") == "landmarks"


def test_classical_detector_stays_available_by_name():
    assert isinstance(make_detector(HOIParams(backend="classical")), ClassicalHOIDetector)


def test_unknown_backend_is_refused_with_the_choices():
    with pytest.raises(dg.Failure, match="auto, landmarks, classical or torchvision"):
        make_detector(HOIParams(backend="yolo"))


def test_default_namer_is_the_pretrained_one_and_others_stay_by_name():
    import pandas as pd

    from h2r_pipeline.defs.object_backends import NamerParams, make_namer
    from h2r_pipeline.video_understanding.objects.object_naming import AttributeNamer
    from h2r_pipeline.video_understanding.objects.pretrained_namer import PretrainedNamer

    assert NamerParams().namer == "pretrained"
    assert isinstance(make_namer(NamerParams(), pd.DataFrame()), PretrainedNamer)
    committed = Path(__file__).resolve().parents[2] / "data" / "models" / "namer_quick"
    card = pd.DataFrame([{"checkpoint": str(committed / "model.pt")}])
    assert isinstance(make_namer(NamerParams(namer="embedded"), card), AttributeNamer)
    with pytest.raises(dg.Failure, match="pretrained, embedded or llava"):
        make_namer(NamerParams(namer="gpt"), card)
