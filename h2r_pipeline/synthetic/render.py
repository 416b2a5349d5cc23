"""Rendering of synthetic frames and their per-frame ground truth from the segmentation mask.

PyBullet's EGL plugin (Mesa llvmpipe here) is faster at large sizes, TinyRenderer at small
ones; ``choose_renderer`` picks by image size and falls back to TinyRenderer when the plugin
does not load. The two give different pixels, so the choice is part of a batch's record.
"""

from __future__ import annotations

import pkgutil
from collections.abc import Sequence

import numpy as np
import pybullet as p

from h2r_pipeline.synthetic.scene import Camera, Light

#: Images of at most this many pixels use TinyRenderer under "auto" (faster there).
TINY_MAX_PIXELS = 320 * 240
RENDERERS = ("auto", "egl", "tiny")


def load_egl(client: int) -> int | None:
    """Load the EGL renderer plugin into ``client``; its id, or None when it does not load."""
    loader = pkgutil.get_loader("eglRenderer")
    if loader is None:
        return None
    plugin = p.loadPlugin(loader.get_filename(), "_eglRendererPlugin", physicsClientId=client)
    return plugin if plugin >= 0 else None


def choose_renderer(kind: str, size: tuple[int, int]) -> str:
    """Resolve ``auto`` to ``egl`` or ``tiny`` by image size (before trying to load EGL)."""
    if kind not in RENDERERS:
        raise ValueError(f"renderer {kind!r}: expected one of {', '.join(RENDERERS)}")
    if kind != "auto":
        return kind
    return "tiny" if size[0] * size[1] <= TINY_MAX_PIXELS else "egl"


def render(client: int, camera: Camera, light: Light, egl: bool) -> tuple[np.ndarray, np.ndarray]:
    """RGB (H, W, 3) uint8 and the segmentation mask (H, W) of body ids (-1 = background)."""
    w, h = camera.width, camera.height
    _, _, rgba, _, seg = p.getCameraImage(
        w, h, camera.view, camera.projection,
        renderer=p.ER_BULLET_HARDWARE_OPENGL if egl else p.ER_TINY_RENDERER,
        physicsClientId=client, **light.kwargs())
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3]
    return rgb, np.asarray(seg, dtype=np.int32).reshape(h, w)


def boxes_from_mask(seg: np.ndarray, bodies: Sequence[int]) -> dict[int, tuple[int, int, int, int] | None]:
    """Tight pixel boxes (x1, y1, x2, y2; x2/y2 exclusive) of each body's visible pixels."""
    out: dict[int, tuple[int, int, int, int] | None] = {}
    for b in bodies:
        m = seg == b
        cols = np.flatnonzero(m.any(axis=0))
        if cols.size == 0:
            out[b] = None
            continue
        rows = np.flatnonzero(m.any(axis=1))
        out[b] = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
    return out
