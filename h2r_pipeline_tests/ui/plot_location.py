"""A test-only code location for the UI tests: one asset whose metadata carries a plot.

It plots the keyframe change scores of every materialised batch and attaches the PNG with
``image_metadata``, the way the pipeline's training-curve and confusion-matrix assets do, so the
browser test can check that an inline plot reaches the asset page. It is cheap (no training).
"""

from pathlib import Path

import dagster as dg
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from h2r_pipeline.defs.common import H2RPaths, image_metadata  # noqa: E402
from h2r_pipeline.storage.atomic import atomic_path  # noqa: E402

PLOT_ASSET = "keyframe_score_plot"
PLOT_METADATA_KEY = "score_plot"


@dg.asset(name=PLOT_ASSET, group_name="ui_test_plots")
def keyframe_score_plot(paths: H2RPaths) -> dg.MaterializeResult:
    """A line plot of the keyframe change scores of every materialised batch (UI test only)."""
    fig, ax = plt.subplots(figsize=(4, 2.5))
    for part in sorted((paths.data.warehouse / "keyframes").glob("*.parquet")):
        df = pq.read_table(part).to_pandas()
        ax.plot(range(len(df)), df["score"], marker="o", label=part.stem)
    ax.set_xlabel("keyframe")
    ax.set_ylabel("change score")
    ax.legend()
    out = paths.data.artifact_dir(PLOT_ASSET) / "scores.png"
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
    return dg.MaterializeResult(
        metadata={"path": dg.MetadataValue.path(str(out)), PLOT_METADATA_KEY: image_metadata(Path(out))}
    )


defs = dg.Definitions(assets=[keyframe_score_plot], resources={"paths": H2RPaths()})
