"""command_bleu's ablations run with the backends each batch's "ours" was run with, or fail."""

from types import SimpleNamespace

import dagster as dg
import pandas as pd

from h2r_pipeline.defs import object_backends
from h2r_pipeline.defs.common import video_batches


@dg.asset(partitions_def=video_batches, name="hand_object_crops")
def fake_crops(context) -> dg.Output[pd.DataFrame]:
    """Stands in for a batch's crops made with the learned detector."""
    return dg.Output(pd.DataFrame({"video_id": ["v"]}), metadata={"backend": "torchvision"})


def test_recorded_backend_that_differs_from_the_ablations_config_is_named():
    with dg.instance_for_test() as instance:
        instance.add_dynamic_partitions(video_batches.name, ["b"])
        assert dg.materialize([fake_crops], partition_key="b", instance=instance,
                              resources={"io_manager": dg.mem_io_manager}).success
        recorded = object_backends.recorded_backends(SimpleNamespace(instance=instance), ["b"])
    assert recorded == [("b", "hand_object_crops", "backend", "torchvision")]
    why = object_backends.backend_mismatch(recorded, object_backends.BLEUParams())
    assert why == ("command_bleu: batch 'b' ran hand_object_crops with backend 'torchvision', "
                   "but the ablations are configured with 'landmarks'; set command_bleu's config "
                   "hoi.backend to 'torchvision' so that ours and its ablations use the same "
                   "backends")
    same = object_backends.BLEUParams(hoi=object_backends.HOIParams(backend="torchvision"))
    assert object_backends.backend_mismatch(recorded, same) is None
