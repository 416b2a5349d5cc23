"""Behaviour of the shared PyBullet object builders: every category rests upright at its size."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pybullet_data
import pytest

from h2r_pipeline import shapes
from h2r_pipeline.vocabulary import CATEGORIES, COLOURS, Category


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    p.loadURDF("plane.urdf", physicsClientId=cid)
    yield cid
    p.disconnect(cid)


def _settle(cid: int, steps: int = 360) -> None:
    for _ in range(steps):
        p.stepSimulation(physicsClientId=cid)


@pytest.mark.parametrize("name", list(CATEGORIES))
def test_each_category_falls_and_rests_upright_at_half_height(client, name):
    cat = CATEGORIES[name]
    body = shapes.create_object_body(client, cat, COLOURS["red"],
                                     (0.0, 0.0, shapes.object_half_height(cat) + 0.03))
    _settle(client)
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
    lin, _ = p.getBaseVelocity(body, physicsClientId=client)
    up = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
    assert pos[2] == pytest.approx(shapes.object_half_height(cat), abs=0.002)
    assert up[2] > 0.99
    assert np.linalg.norm(lin) < 0.01
    lo, hi = p.getAABB(body, physicsClientId=client)
    assert hi[2] - lo[2] == pytest.approx(cat.size[2], abs=0.004)


def test_masses_are_light_for_pickables_and_heavier_for_placeables(client):
    for cat in CATEGORIES.values():
        body = shapes.create_object_body(client, cat, (0.5, 0.5, 0.5), (0, 0, 1))
        mass = p.getDynamicsInfo(body, -1, physicsClientId=client)[0]
        if cat.role == "pickable":
            assert 0.05 <= mass <= 0.3, cat.name
        else:
            assert mass >= 0.3, cat.name


def test_fixed_body_does_not_fall(client):
    body = shapes.create_object_body(client, CATEGORIES["tray"], (0.1, 0.2, 0.3), (0, 0, 0.5),
                                     fixed=True)
    _settle(client, 60)
    assert p.getBasePositionAndOrientation(body, physicsClientId=client)[0][2] == pytest.approx(0.5)


@pytest.mark.parametrize("container", ["bowl", "cup", "tray", "pot", "basket", "plate"])
def test_block_dropped_into_container_stays_inside_at_its_support_height(client, container):
    box = CATEGORIES[container]
    block = CATEGORIES["grape"] if container == "cup" else CATEGORIES["block"]
    c_body = shapes.create_object_body(client, box, COLOURS["yellow"],
                                       (0.1, 0.0, shapes.object_half_height(box)))
    b_body = shapes.create_object_body(client, block, COLOURS["red"], (0.1, 0.0, 0.15))
    _settle(client, 480)
    (bx, by, bz), _ = p.getBasePositionAndOrientation(b_body, physicsClientId=client)
    (cx, cy, _), _ = p.getBasePositionAndOrientation(c_body, physicsClientId=client)
    assert np.hypot(bx - cx, by - cy) < min(box.size[:2]) / 2
    assert bz == pytest.approx(shapes.support_height(box) + shapes.object_half_height(block),
                               abs=0.003)
    assert p.getContactPoints(b_body, c_body, physicsClientId=client)


def test_unknown_shape_is_rejected_with_its_name(client):
    bad = Category("blob", "pickable", "standard", "blob", (0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="blob"):
        shapes.create_object_body(client, bad, (1, 0, 0), (0, 0, 0.1))


def test_ellipsoid_mesh_spans_its_size():
    verts, idx, normals = shapes.ellipsoid_mesh((0.03, 0.04, 0.05))
    v = np.asarray(verts)
    assert np.allclose(v.max(0) - v.min(0), (0.03, 0.04, 0.05), atol=1e-3)
    assert len(idx) % 3 == 0 and max(idx) < len(v) and len(normals) == len(v)
