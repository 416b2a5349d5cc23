"""Pictures on asset pages: the PNG lands where the webserver's /logs/ route serves it."""

from pathlib import Path

import cv2
import dagster as dg
import numpy as np

from h2r_pipeline.defs.common import PICTURES_DIR, picture_metadata


def test_a_picture_is_copied_under_the_compute_log_folder_and_linked_by_url(tmp_path):
    png = tmp_path / "boxes.png"
    cv2.imwrite(str(png), np.full((8, 8, 3), 200, np.uint8))
    seen = {}

    @dg.asset
    def drawn(context: dg.AssetExecutionContext):
        seen["md"] = picture_metadata(context, png, "boxes").value
        seen["run"] = context.run.run_id
        return 1

    (tmp_path / "home").mkdir()
    with dg.instance_for_test(temp_dir=str(tmp_path / "home")) as instance:
        assert dg.materialize([drawn], instance=instance).success
        served = Path(instance.compute_log_manager.get_captured_local_path(
            [PICTURES_DIR, seen["run"], "drawn_boxes"], "png"))
    assert served.read_bytes() == png.read_bytes()
    assert seen["md"] == f"![boxes](/logs/{PICTURES_DIR}/{seen['run']}/drawn_boxes/png)"
