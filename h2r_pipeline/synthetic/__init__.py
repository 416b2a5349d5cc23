"""The embedded default data: labelled demonstration videos rendered in PyBullet."""

from h2r_pipeline.synthetic.generate import SynthConfig, generate_batch

__all__ = ["SynthConfig", "generate_batch"]
