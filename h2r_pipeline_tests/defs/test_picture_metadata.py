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
    url = f"/logs/{PICTURES_DIR}/{seen['run']}/drawn_boxes/png"
    assert seen["md"] == f"[![boxes]({url})]({url})"


def test_a_picture_wider_than_the_cell_is_shown_shrunk_and_linked_at_full_size(tmp_path):
    from h2r_pipeline.visualization import CELL_WIDTH

    png = tmp_path / "wide.png"
    cv2.imwrite(str(png), np.full((100, 3 * CELL_WIDTH, 3), 90, np.uint8))
    seen = {}

    @dg.asset
    def drawn(context: dg.AssetExecutionContext):
        seen["md"] = picture_metadata(context, png, "wide").value
        seen["run"] = context.run.run_id
        return 1

    (tmp_path / "home").mkdir()
    with dg.instance_for_test(temp_dir=str(tmp_path / "home")) as instance:
        assert dg.materialize([drawn], instance=instance).success
        path = instance.compute_log_manager.get_captured_local_path
        inline = cv2.imread(path([PICTURES_DIR, seen["run"], "drawn_wide"], "png"))
        full = Path(path([PICTURES_DIR, seen["run"], "drawn_wide_full"], "png"))
        assert inline.shape[1] == CELL_WIDTH and full.read_bytes() == png.read_bytes()
    base = f"/logs/{PICTURES_DIR}/{seen['run']}"
    assert seen["md"] == f"[![wide]({base}/drawn_wide/png)]({base}/drawn_wide_full/png)"
