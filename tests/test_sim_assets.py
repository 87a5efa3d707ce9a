"""The MuJoCo scene assets in sim/ (table, lights, cameras, materials) and the scenes made of them.

As MuJoCo Menagerie tests its models: every asset loads on its own, and every bundled hand's
scene built from them steps without a MuJoCo warning.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexbot.paths import data_dir
from dexbot.robot import Hand
from dexbot.sim.physics import Simulation
from dexbot.sim.scene import (
    STAGE_ASSET,
    TABLE_ASSET,
    SceneObject,
    build_scene,
    scene_asset,
)
from dexbot.sim.servo_command import MotorParams
from dexbot.sim.servo_model import ServoBank
from dexbot.sim.task_physics import TaskPhysics
from dexbot.task import load_task

HANDS = {"leap_hand": "drag_box_light", "dclaw": "dclaw_lift_can"}


def test_every_asset_in_sim_is_one_the_scene_loads():
    found = sorted(p.name for p in data_dir("sim").iterdir())
    assert found == sorted([TABLE_ASSET, STAGE_ASSET])


@pytest.mark.parametrize("name", [TABLE_ASSET, STAGE_ASSET])
def test_each_asset_loads_and_compiles_alone(name):
    model = mujoco.MjSpec.from_file(str(scene_asset(name))).compile()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data)
    assert model.nbody == 1  # world only: an asset adds no body


def test_the_table_top_is_the_plane_z0_and_the_stage_has_no_physics(leap_hand):
    model = build_scene(leap_hand).compile()
    table = model.geom("table")
    assert table.bodyid[0] == 0 and table.id == 0  # a world geom, the first
    top = table.pos[2] + table.size[2]
    assert top == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(table.size, [0.30, 0.30, 0.02])
    assert model.geom_matid[table.id] >= 0 and model.material(model.geom_matid[table.id]).name
    assert {model.camera(i).name for i in range(model.ncam)} == {"front", "side", "top"}
    assert {model.light(i).name for i in range(model.nlight)} == {"key", "fill"}
    bare = build_scene(leap_hand, table=False).compile()
    assert bare.ngeom == model.ngeom - 1 and bare.ncam == 3  # the stage stays, no geom of it
    assert np.array_equal(bare.vis.headlight.ambient, model.vis.headlight.ambient)


def test_a_task_friction_on_the_table_overrides_the_asset(leap_hand):
    model = build_scene(leap_hand, table_friction=0.3).compile()
    assert model.geom("table").friction[0] == pytest.approx(0.3)
    assert model.geom("table").priority[0] == 2


@pytest.mark.parametrize("hand_name", sorted(HANDS))
def test_every_bundled_hand_scene_steps_without_warnings(hand_name):
    """The hand holding its task's grasp under its servos, the object free on the table, 1 s."""
    hand = Hand.load(hand_name)
    physics = TaskPhysics.for_task(load_task(HANDS[hand_name]), hand)
    extra = SceneObject("ball", "sphere", (0.015,), 0.02, 0.8, (0.2, 0.2, 0.015))
    model = build_scene(hand, (*physics.objects, extra), **physics.scene_options).compile()
    bank = ServoBank(MotorParams.from_specs([s.spec for s in hand.servos]))
    sim = Simulation(hand, model, bank, physics.initial_q)
    sim.configure_servos()
    sim.step(1000)
    warned = [mujoco.mjtWarning(i).name for i, w in enumerate(sim.data.warning) if w.number]
    assert warned == [], f"MuJoCo warned: {warned}"
    assert np.all(np.isfinite(sim.data.qpos))
    assert sim.data.body("ball").xpos[2] == pytest.approx(0.015, abs=1e-3)  # rests on the table
