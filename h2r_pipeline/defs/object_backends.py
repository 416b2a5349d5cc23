"""Which hand-object detector and object namer the object assets run (their Dagster config).

``hand_object_crops`` and ``object_names`` record the backend that ran; ``command_bleu`` runs
the Algorithm 1 ablations with the same backends and refuses a batch whose recorded backends
differ from its own (:func:`backend_mismatch`).
"""

import json
from pathlib import Path

import dagster as dg
import pandas as pd

from h2r_pipeline.defs.common import H2RPaths
from h2r_pipeline.video_understanding.hoi.classical import ClassicalHOIDetector
from h2r_pipeline.video_understanding.hoi.detection import HandObjectDetector
from h2r_pipeline.video_understanding.hoi.landmarks import LandmarkHOIDetector
from h2r_pipeline.video_understanding.hoi.learned import TorchvisionHOIDetector
from h2r_pipeline.video_understanding.language.algorithm1 import Algorithm1
from h2r_pipeline.video_understanding.language.command_evaluation import ablations_of
from h2r_pipeline.video_understanding.objects import object_naming
from h2r_pipeline.video_understanding.objects.llava_namer import LlavaNamer
from h2r_pipeline.video_understanding.objects.pretrained_namer import PretrainedNamer

#: the file ``h2r synth`` writes into every batch it renders (synthetic/generate.py)
RENDERED_BATCH_MARKER = "batch.json"
#: where ``hoi_detector_model`` records the checkpoint it trained or registered
HOI_DETECTOR_POINTER = "hoi_detector.json"


class HOIParams(dg.Config):
    """The hand-object detector: ``auto`` (the default: ``landmarks`` for recorded footage,
    ``classical`` for a batch rendered by ``h2r synth``), ``landmarks`` (MediaPipe's
    pretrained palm and hand-landmark models, class-free object proposals, fingertip contact),
    ``classical`` (the weight-free detector tuned to the synthetic renders' colours) or
    ``torchvision`` (a Faster R-CNN checkpoint: ``checkpoint``, or when empty the one the
    ``hoi_detector_model`` asset trained or registered)."""

    backend: str = "auto"
    checkpoint: str = ""


class NamerParams(dg.Config):
    """Which namer: ``pretrained`` (EfficientNet-Lite0 ImageNet features: the committed
    catalogue head fine-tuned on synthetic crops, plus open-vocabulary nouns from the ImageNet
    head, colour from the pixels), ``embedded`` (the ``object_namer_model`` CNN) or ``llava``
    (a local ``transformers`` LLaVA folder in ``llava_path``: model and processor, nothing
    downloaded). The default is ``pretrained``: on 192 held-out synthetic crops it named the
    category of 84% against the embedded CNN's 43%, and it can name objects outside the
    catalogue."""

    namer: str = "pretrained"
    llava_path: str = ""


class ActionSourceParams(dg.Config):
    """Where a batch's actions come from: ``auto`` (the default: ``physical`` for recorded
    footage, ``tsm`` for a batch rendered by ``h2r synth``), ``physical`` (what the tracked
    hand and the object did: ``video_understanding/actions/physical_interaction.py``) or ``tsm`` (the
    paper's action model fused with the keyframe objects, Eq. 3). The render-trained TSM
    answers "pretending to pick" on most real clips; the physical cues look the same on
    renders and on real video, but MediaPipe finds the renderer's flat hand in only about a
    fifth of its frames, so rendered batches keep the TSM until the renderer draws a hand it
    finds. ``detector`` is the hand-object detector the batch runs with (``HOIParams``):
    ``auto`` is physical only where that resolves to the pretrained landmark models, whose
    hands the physical path follows."""

    source: str = "auto"
    detector: str = "auto"


def resolve_action_source(source: str, batch_dir: Path | None = None,
                          detector: str = "auto") -> str:
    """``physical`` or ``tsm`` for the batch in ``batch_dir`` (see ActionSourceParams)."""
    if source not in ("auto", "physical", "tsm"):
        raise dg.Failure(f"unknown action source {source!r}: expected auto, physical or tsm")
    if source != "auto":
        return source
    return "physical" if resolve_backend(detector, batch_dir) == "landmarks" else "tsm"


class BLEUParams(dg.Config):
    """The backends of the ablations' Algorithm 1: set them as ``hand_object_crops`` and
    ``object_names`` were run (the asset fails when a batch's recorded backend differs)."""

    hoi: HOIParams = HOIParams()
    namer: NamerParams = NamerParams()


def resolve_backend(backend: str, batch_dir: Path | None = None) -> str:
    """The detector ``backend`` names for the batch in ``batch_dir``.

    ``auto`` is ``landmarks`` (pretrained on real hands) unless the batch was rendered by this
    project's generator: MediaPipe's palm model finds the renderer's flat cartoon hand in about
    a fifth of its frames, so rendered batches (the benchmark with ground truth) use the
    detector made for them, and every table records which one ran.
    """
    if backend != "auto":
        return backend
    rendered = batch_dir is not None and (batch_dir / RENDERED_BATCH_MARKER).is_file()
    return "classical" if rendered else "landmarks"


def hoi_detector_pointer(paths: H2RPaths) -> Path:
    return paths.data.artifact_dir("hoi_detector_model") / HOI_DETECTOR_POINTER


def hoi_checkpoint(params: HOIParams, paths: H2RPaths) -> str:
    """The torchvision checkpoint ``params`` select ("" for the classical backend).

    Read from the ``hoi_detector_model`` artifact rather than taken as a Dagster input, so the
    default (classical) chain neither needs nor trains the learned detector.
    """
    if params.backend != "torchvision" or params.checkpoint:
        return params.checkpoint if params.backend == "torchvision" else ""
    pointer = hoi_detector_pointer(paths)
    if not pointer.is_file():
        raise dg.Failure(f"HOI backend 'torchvision' without a checkpoint uses the "
                         f"hoi_detector_model artifact, but {pointer} does not exist: run "
                         f"hoi_detector_job first or set hand_object_crops.config.checkpoint")
    return str(json.loads(pointer.read_text())["checkpoint"])


def make_detector(params: HOIParams, checkpoint: str = "",
                  batch_dir: Path | None = None) -> HandObjectDetector:
    """The detector ``params`` select for the batch in ``batch_dir`` (see resolve_backend)."""
    backend = resolve_backend(params.backend, batch_dir)
    if backend == "landmarks":
        return LandmarkHOIDetector()
    if backend == "classical":
        return ClassicalHOIDetector()
    if backend == "torchvision":
        checkpoint = checkpoint or params.checkpoint
        if not checkpoint:
            raise dg.Failure("HOI backend 'torchvision' needs a checkpoint path")
        return TorchvisionHOIDetector.load(checkpoint)
    raise dg.Failure(f"unknown HOI backend {params.backend!r}: expected auto, landmarks, "
                     "classical or torchvision")


def make_namer(params: NamerParams, namer_card: pd.DataFrame) -> object_naming.ObjectNamer:
    if params.namer == "pretrained":
        return PretrainedNamer.load_default()
    if params.namer == "embedded":
        return object_naming.AttributeNamer.load(namer_card.iloc[0]["checkpoint"])
    if params.namer == "llava":
        if not params.llava_path:
            raise dg.Failure("namer 'llava' needs llava_path: a local folder with the model "
                             "and processor (save_pretrained)")
        return LlavaNamer.load(params.llava_path)
    raise dg.Failure(f"unknown namer {params.namer!r}: expected pretrained, embedded or llava")


def recorded_backends(context: dg.AssetExecutionContext, partitions: list[str]
                      ) -> list[tuple[str, str, str, str]]:
    """(batch, asset, metadata key, value) of the backends the batches' latest
    hand_object_crops and object_names materialisations recorded."""
    found = []
    for asset, key in (("hand_object_crops", "backend"), ("object_names", "namer")):
        for part in partitions:
            records = context.instance.fetch_materializations(
                dg.AssetRecordsFilter(asset_key=dg.AssetKey(asset), asset_partitions=[part]),
                limit=1).records
            meta = records[0].asset_materialization.metadata if records else {}
            if key in meta:
                found.append((part, asset, key, str(getattr(meta[key], "value", meta[key]))))
    return found


def backend_mismatch(recorded: list[tuple[str, str, str, str]], config: BLEUParams,
                     batch_dirs: dict[str, Path] | None = None) -> str | None:
    """Why the ablations' backends differ from those a batch's "ours" ran with, or None."""
    batch_dirs = batch_dirs or {}
    for part, asset, key, value in recorded:
        field_name, want = (
            ("hoi.backend", resolve_backend(config.hoi.backend, batch_dirs.get(part)))
            if asset == "hand_object_crops" else ("namer.namer", config.namer.namer))
        if value != want:
            return (f"command_bleu: batch {part!r} ran {asset} with {key} {value!r}, but the "
                    f"ablations are configured with {want!r}; set command_bleu's config "
                    f"{field_name} to {value!r} so that ours and its ablations use the same "
                    "backends")
    return None


def ablations_by_backend(config: BLEUParams, paths: H2RPaths, namer_card: pd.DataFrame,
                         batch_dirs: dict[str, Path]) -> dict[str, dict[str, Algorithm1]]:
    """{detector backend: {ablation: Algorithm 1}} for the backends the batches resolve to."""
    namer, checkpoint = make_namer(config.namer, namer_card), hoi_checkpoint(config.hoi, paths)
    out: dict[str, dict[str, Algorithm1]] = {}
    for folder in batch_dirs.values():
        name = resolve_backend(config.hoi.backend, folder)
        if name not in out:
            out[name] = ablations_of(Algorithm1(make_detector(config.hoi, checkpoint, folder),
                                                namer))
    return out
