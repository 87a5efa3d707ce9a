"""MuJoCo scenes composed with `mujoco.MjSpec`: a hand's URDF, the scene assets, task objects.

The scene assets are MJCF files in the top-level `sim/` folder (packed into the wheel as
`dexbot/_data/sim/`), attached to the hand's spec: `table.xml` (the table, a box whose top face
is the plane z = 0, with its material) and `stage.xml` (lights, the cameras "front", "side" and
"top", the headlight). Nothing in `stage.xml` collides or has mass.

The hand keeps its URDF joint and link names (fixed links stay bodies, so fingertip frames
exist) and is placed at `hand_pos`/`hand_quat`. Each joint gets the damping, friction loss and
armature (reflected rotor inertia) of its servo map entry (`damping_Nm_s_per_rad`,
`frictionloss_Nm`, `armature_kg_m2`; defaults per servo model with their sources in
`dexbot/servo/specs.yaml`: for the LEAP Hand's XC330-M288 MuJoCo Menagerie's LEAP values, damping
0.03 N·m·s/rad, frictionloss 0.001 N·m, no armature). The rest follows Menagerie's LEAP Hand
model (leap_hand/right_hand.xml): geom friction 0.2 and 0.5 on the fingertip links, the
implicitfast integrator, elliptic friction cones and impratio 100. Self-collisions are
filtered like Menagerie's (which excludes the palm against each finger's first three links and
the finger bases against each other), written as a rule on the kinematic tree so it holds for
any hand: a body never collides with a descendant at most three joints away, nor a finger's
first link with another's.

Objects are `SceneObject`s (sizes in MuJoCo geom semantics, half-sizes where MuJoCo uses them)
as free bodies, or fixed ones with `free=False`. Friction of a contact is MuJoCo's: the larger
of the two geoms' unless one has a higher `priority`, whose friction then applies; so an object
with priority 1 meets the hand with exactly its own friction, and a table given its own friction
(`table_friction`, priority 2) meets everything with that. A box with a `SceneSpring` is
deformable (Liu 2009 §6 "Press", `dexbot.task.environment.Spring`): two half boxes split by the
plane through its centre orthogonal to the spring axis, the positive half on a slide joint along
the axis whose stiffness pushes them apart with k·(L0 − L) (L the box's extent along the axis).
Servos drive the hand through `MjData.qfrc_applied` (see `dexbot.sim.physics`);
`motors=True` adds a motor actuator per joint (named after the joint) for callers that want to
use `ctrl` instead.
Several hands (`build_multi_scene`, issue 15): each `SceneHand` is the single-hand scene's hand
(its servos' joint dynamics, friction and self-collision filter) attached under the prefix
`<role>/` (joints, bodies, geoms, motors: `right/3`, `left/fingertip`), its root at its own base
pose (optionally on a free joint `<role>/hand_base_free`); the hands collide with each other and
with every object. A `SceneJoint` makes its child object a body of its parent on a hinge whose
friction loss is the joint's friction torque (with a stiff friction constraint, so that it holds
as Coulomb friction: see `HINGE_FRICTION_IMPEDANCE`). `MultiScene.indices(model)` gives per role
the qpos and dof addresses, joint and actuator ids in the hand's joint order, for one servo chain
per hand over the one physics (`dexbot.sim.physics.SceneSimulation`). `build_scene` is unchanged
(its MJCF is identical to before).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

import mujoco
import numpy as np
from numpy.typing import NDArray

from dexbot.errors import ConfigError
from dexbot.paths import data_dir
from dexbot.robot.hand import Hand

MENAGERIE_GEOM_FRICTION = 0.2
"""Sliding friction of Menagerie's LEAP Hand geoms (its tips: 0.5)."""
MENAGERIE_TIP_FRICTION = 0.5
DEFAULT_TIMESTEP_S = 0.001
"""Physics step [s]: the servo model's assumed control period (dexbot.sim.servo_model)."""
DEFAULT_HAND_POS = (0.0, 0.0, 0.10)
"""Hand root position above the table top [m]: at q = 0 every hand geom clears the table."""
TABLE_ASSET = "table.xml"
"""The table (`sim/table.xml`): a box whose top face is the plane z = 0, geom name "table"."""
STAGE_ASSET = "stage.xml"
"""Lights, cameras and the headlight (`sim/stage.xml`)."""
SELF_COLLISION_EXCLUDE_DEPTH = 3

_SHAPES = {
    "box": (mujoco.mjtGeom.mjGEOM_BOX, 3, "half-extents x, y, z"),
    "sphere": (mujoco.mjtGeom.mjGEOM_SPHERE, 1, "radius"),
    "cylinder": (mujoco.mjtGeom.mjGEOM_CYLINDER, 2, "radius, half-length"),
    "capsule": (mujoco.mjtGeom.mjGEOM_CAPSULE, 2, "radius, half-length"),
    "ellipsoid": (mujoco.mjtGeom.mjGEOM_ELLIPSOID, 3, "semi-axes x, y, z"),
}


@dataclass(frozen=True)
class SceneSpring:
    """A box's internal linear spring (`SceneObject.spring`).

    Attributes:
        stiffness_N_per_m: k [N/m].
        rest_length_m: L0 [m], the length at which it pushes with no force.
        axis: the split axis in the object frame; one of the box's own axes (±x, ±y, ±z).
    """

    stiffness_N_per_m: float
    rest_length_m: float
    axis: tuple[float, float, float]

    def axis_index(self) -> int:
        """0, 1 or 2: the box axis the spring lies along."""
        a = np.abs(np.asarray(self.axis, dtype=float))
        i = int(np.argmax(a))
        if not (abs(a[i] - 1.0) < 1e-9 and np.sum(a) - a[i] < 1e-9):
            raise ConfigError(
                f"SceneSpring axis: expected one of the box's axes (±x, ±y, ±z), found {self.axis}"
            )
        return i


SPRING_DAMPING_N_S_PER_M = 0.5
"""Damping of a deformable object's slide joint [N·s/m] (a sponge is lossy; 0.5 N·s/m with
k = 100 N/m and 15 g per half damps its internal mode at ζ ≈ 0.2)."""


@dataclass(frozen=True)
class SceneObject:
    """An object of a scene.

    Attributes:
        name: body (and geom) name; must not clash with the hand's links.
        shape: "box", "sphere", "cylinder", "capsule" or "ellipsoid".
        size: MuJoCo geom size [m]: box half-extents (3), sphere radius (1), cylinder and
            capsule radius and half-length (2), ellipsoid semi-axes (3).
        mass_kg: mass [kg] (inertia from a uniform density).
        friction: sliding friction coefficient, or (sliding, torsional [m], rolling [m]).
        pos: position of its centre in the world [m].
        quat_wxyz: orientation quaternion (w, x, y, z).
        free: a free body (True) or fixed in the world (False).
        rgba: colour.
        priority: MuJoCo geom priority: the higher one's friction governs a contact.
        spring: a box only: deformable, two halves joined by this spring (module docstring);
            its positive half is the body `<name>_half` with slide joint `<name>_spring`.
    """

    name: str
    shape: str
    size: tuple[float, ...]
    mass_kg: float
    friction: float | tuple[float, float, float] = 1.0
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    free: bool = True
    rgba: tuple[float, float, float, float] = (0.8, 0.5, 0.2, 1.0)
    priority: int = 0
    spring: SceneSpring | None = None

    def __post_init__(self) -> None:
        where = f"SceneObject {self.name!r}"
        if self.shape not in _SHAPES:
            raise ConfigError(f"{where}: shape {self.shape!r}; expected one of {sorted(_SHAPES)}")
        _, n, meaning = _SHAPES[self.shape]
        size = tuple(float(v) for v in self.size)
        if len(size) != n or not all(math.isfinite(v) and v > 0 for v in size):
            raise ConfigError(
                f"{where}: a {self.shape} takes {n} positive size value(s) [m] ({meaning}); "
                f"found {self.size}"
            )
        object.__setattr__(self, "size", size)
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ConfigError(f"{where}: mass_kg expected > 0, found {self.mass_kg}")
        fr = self.friction_triple
        if not all(math.isfinite(v) and v >= 0 for v in fr):
            raise ConfigError(f"{where}: friction expected >= 0, found {self.friction}")
        if len(self.pos) != 3 or not all(math.isfinite(v) for v in self.pos):
            raise ConfigError(f"{where}: pos expected 3 finite values [m], found {self.pos}")
        q = np.asarray(self.quat_wxyz, dtype=float)
        if q.shape != (4,) or not abs(np.linalg.norm(q) - 1.0) < 1e-6:
            raise ConfigError(
                f"{where}: quat_wxyz expected a unit quaternion (w, x, y, z), found "
                f"{self.quat_wxyz}"
            )
        if self.spring is not None:
            if self.shape != "box":
                raise ConfigError(f"{where}: a spring needs a box, found a {self.shape}")
            self.spring.axis_index()
            k, L0 = self.spring.stiffness_N_per_m, self.spring.rest_length_m
            if not (math.isfinite(k) and k > 0 and math.isfinite(L0) and L0 > 0):
                raise ConfigError(
                    f"{where}: spring stiffness [N/m] and rest length [m] expected > 0, found "
                    f"{k}, {L0}"
                )

    @property
    def friction_triple(self) -> tuple[float, float, float]:
        """(sliding, torsional, rolling) friction, MuJoCo's defaults for the latter two."""
        if isinstance(self.friction, (int, float)):
            return (float(self.friction), 0.005, 0.0001)
        fr = tuple(float(v) for v in self.friction)
        if len(fr) != 3:
            raise ConfigError(
                f"SceneObject {self.name!r}: friction expected a number or 3 values, found "
                f"{self.friction}"
            )
        return (fr[0], fr[1], fr[2])


@dataclass(frozen=True)
class SceneJoint:
    """A revolute joint between two scene objects (a lid on its bottle).

    The child becomes a body of the parent on a hinge (no free joint of its own), placed at its
    `SceneObject.pos`/`quat_wxyz` relative to the parent's; the hinge's `frictionloss` is the
    friction torque, so the child turns on the parent only under a torque about the axis above
    it. Contacts between the two are off (MuJoCo filters a parent and its child body).

    Attributes:
        name: the hinge's name in the model.
        parent, child: object names.
        axis: the hinge axis in the parent's frame (normalised here).
        point_m: a point of the axis in the parent's frame [m].
        friction_torque_Nm: the Coulomb friction torque about the axis [N·m] (≥ 0).
    """

    name: str
    parent: str
    child: str
    axis: tuple[float, float, float]
    point_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    friction_torque_Nm: float = 0.0

    def __post_init__(self) -> None:
        where = f"SceneJoint {self.name!r}"
        axis = np.asarray(self.axis, dtype=float)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
            raise ConfigError(f"{where}: axis expected 3 finite values, not all 0; found "
                              f"{self.axis}")
        object.__setattr__(self, "axis", tuple(float(v) for v in axis / np.linalg.norm(axis)))
        point = np.asarray(self.point_m, dtype=float)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ConfigError(f"{where}: point_m expected 3 finite values [m], found "
                              f"{self.point_m}")
        f = self.friction_torque_Nm
        if not (math.isfinite(f) and f >= 0):
            raise ConfigError(f"{where}: friction_torque_Nm expected >= 0, found {f}")
        if self.parent == self.child:
            raise ConfigError(f"{where}: parent and child are both {self.parent!r}")


@dataclass(frozen=True)
class SceneHand:
    """A hand of a scene of several (`build_multi_scene`).

    Attributes:
        role: its prefix in the model: joints, bodies, geoms and actuators are `<role>/<name>`.
        hand: the hand.
        pos, quat_wxyz: its root link's pose in the world [m], (w, x, y, z).
        base_free: its root on a free joint `<role>/BASE_JOINT` (a moving wrist).
    """

    role: str
    hand: Hand
    pos: tuple[float, float, float] = DEFAULT_HAND_POS
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    base_free: bool = False

    @property
    def prefix(self) -> str:
        return f"{self.role}/"


class SceneOptions(TypedDict, total=False):
    """Keyword arguments of `build_scene` besides the hand and the objects (its Args)."""

    table: bool
    hand_pos: Sequence[float]
    hand_quat: Sequence[float]
    timestep: float
    motors: bool
    table_friction: float | None
    base_free: bool


class HandPlacement(TypedDict):
    """`build_scene`'s pose of the hand's root link (`hand_pos` [m], `hand_quat` (w, x, y, z))."""

    hand_pos: Sequence[float]
    hand_quat: Sequence[float]


def _joint_depths(spec: mujoco.MjSpec) -> dict[str, tuple[int, list[str]]]:
    """For each body: (number of joints from the root, names of its ancestors)."""
    out: dict[str, tuple[int, list[str]]] = {}

    def walk(body: mujoco.MjsBody, depth: int, ancestors: list[str]) -> None:
        depth += len(body.joints)
        out[body.name] = (depth, ancestors)
        for child in body.bodies:
            walk(child, depth, [*ancestors, body.name])

    for root in spec.worldbody.bodies:
        walk(root, 0, [])
    return out


def _add_self_collision_filter(spec: mujoco.MjSpec) -> None:
    depths = _joint_depths(spec)
    with_geoms = {g.parent.name for g in spec.geoms if g.contype or g.conaffinity}
    pairs: set[tuple[str, str]] = set()
    for body, (depth, ancestors) in depths.items():
        if body not in with_geoms:
            continue
        for anc in ancestors:
            if anc in with_geoms and 0 < depth - depths[anc][0] <= SELF_COLLISION_EXCLUDE_DEPTH:
                pairs.add((anc, body))
    first_links = sorted(b for b, (d, _) in depths.items() if d == 1 and b in with_geoms)
    for i, a in enumerate(first_links):
        for b in first_links[i + 1 :]:
            pairs.add((a, b))
    for a, b in sorted(pairs):
        spec.add_exclude(bodyname1=a, bodyname2=b)


def _check_timestep(timestep: float) -> None:
    if not (math.isfinite(timestep) and 0 < timestep <= 0.01):
        raise ConfigError(f"timestep: expected 0 < timestep <= 0.01 s, found {timestep}")


def _set_options(spec: mujoco.MjSpec, timestep: float) -> None:
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 100.0


def _add_stage_and_table(spec: mujoco.MjSpec, table: bool, table_friction: float | None) -> None:
    _attach_asset(spec, STAGE_ASSET)
    if table:
        _attach_asset(spec, TABLE_ASSET)
        if table_friction is not None:
            if not (math.isfinite(table_friction) and table_friction >= 0):
                raise ConfigError(f"table_friction: expected >= 0, found {table_friction}")
            geom = spec.geom("table")
            geom.friction = np.array([table_friction, 0.005, 0.0001])
            geom.priority = TABLE_PRIORITY


def _hand_spec(
    hand: Hand,
    hand_pos: Sequence[float],
    hand_quat: Sequence[float],
    timestep: float,
    base_free: bool,
) -> mujoco.MjSpec:
    """The hand's spec with its root placed, its servos' joint dynamics, Menagerie's friction
    and the self-collision filter (see the module docstring)."""
    _check_timestep(timestep)
    spec = hand.mj_spec()  # the URDF with the hand description's repairs (dexbot.robot.urdf)
    spec.compiler.fusestatic = False
    spec.modelname = f"{hand.name}_scene"
    _set_options(spec, timestep)
    # Materials are kept (a URDF's visuals are not imported: MuJoCo's URDF parser skips them).
    spec.compiler.discardvisual = False
    _drop_visual_geoms(spec)

    roots = list(spec.worldbody.bodies)
    if len(roots) != 1:
        raise ConfigError(
            f"{hand.urdf.path}: expected one root body, found {[b.name for b in roots]}"
        )
    root = roots[0]
    root.pos = np.asarray(hand_pos, dtype=float)
    quat = np.asarray(hand_quat, dtype=float)
    if quat.shape != (4,) or not abs(np.linalg.norm(quat) - 1.0) < 1e-6:
        raise ConfigError(f"hand_quat: expected a unit quaternion (w, x, y, z), found {hand_quat}")
    root.quat = quat
    if base_free:
        root.add_freejoint(name=BASE_JOINT).armature = BASE_ARMATURE

    for servo in hand.servos:  # the URDF's <dynamics> give way to the servo map's values
        joint = spec.joint(servo.joint)
        damping = np.zeros(3)  # MuJoCo 4: [linear, (higher-order terms)]
        damping[0] = servo.damping_Nm_s_per_rad
        joint.damping = damping
        joint.frictionloss = servo.frictionloss_Nm
        joint.armature = servo.armature_kg_m2
    tip_links = {hand.link_parent.get(tip, tip) for tip in hand.servo_map.fingertips}
    for geom in spec.geoms:
        sliding = MENAGERIE_TIP_FRICTION if geom.parent.name in tip_links else (
            MENAGERIE_GEOM_FRICTION
        )
        geom.friction = np.array([sliding, 0.005, 0.0001])
    _add_self_collision_filter(spec)

    return spec


def build_scene(
    hand: Hand,
    objects: Sequence[SceneObject] = (),
    table: bool = True,
    hand_pos: Sequence[float] = DEFAULT_HAND_POS,
    hand_quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    timestep: float = DEFAULT_TIMESTEP_S,
    motors: bool = False,
    table_friction: float | None = None,
    base_free: bool = False,
) -> mujoco.MjSpec:
    """The scene as an `MjSpec` (call `.compile()` for the `MjModel`).

    Args:
        hand: the hand (its URDF is compiled with fixed links kept as bodies).
        objects: objects to add.
        table: add a table whose top face is the plane z = 0.
        hand_pos, hand_quat: pose of the hand's root link in the world [m], (w, x, y, z).
        timestep: physics step [s].
        motors: add a motor actuator (gear 1, unlimited) per hand joint.
        table_friction: the table's sliding friction with everything (priority 2); None:
            MuJoCo's default geom friction 1, combined by the larger value.
        base_free: the hand's root on a free joint `BASE_JOINT` with armature
            `BASE_ARMATURE` on its six dofs (a moving wrist: the caller drives it through
            `qfrc_applied`, `dexbot.sim.task_physics.BaseDriver`).
    """
    spec = _hand_spec(hand, hand_pos, hand_quat, timestep, base_free)

    _add_stage_and_table(spec, table, table_friction)
    _add_objects(spec, objects)
    if motors:
        for name in hand.joint_names:
            spec.add_actuator(
                name=name,
                target=name,
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                gear=np.array([1.0, 0, 0, 0, 0, 0]),
            )
    return spec


def _add_objects(
    spec: mujoco.MjSpec, objects: Sequence[SceneObject], joints: Sequence[SceneJoint] = ()
) -> None:
    """Add the objects to the world; the child of a `SceneJoint` under its parent's body on a
    hinge instead of a free joint."""
    by_child = {j.child: j for j in joints}
    placed: dict[str, mujoco.MjsBody] = {}
    pending = list(objects)
    names = {b.name for b in spec.bodies}
    for obj in pending:
        if obj.name in names:
            raise ConfigError(
                f"SceneObject name {obj.name!r} is already a body of the scene; "
                f"bodies: {sorted(n for n in names if n)}"
            )
        names.add(obj.name)
    known = {o.name: o for o in objects}
    for joint in joints:
        for end in (joint.parent, joint.child):
            if end not in known:
                raise ConfigError(
                    f"SceneJoint {joint.name!r}: object {end!r} is not among the scene's "
                    f"objects {sorted(known)}"
                )
    while pending:  # parents before their children
        progressed = False
        for obj in list(pending):
            hinge = by_child.get(obj.name)
            if hinge is not None and hinge.parent not in placed:
                continue
            pending.remove(obj)
            progressed = True
            if hinge is None:
                body = spec.worldbody.add_body(
                    name=obj.name, pos=np.asarray(obj.pos, float),
                    quat=np.asarray(obj.quat_wxyz, float)
                )
                if obj.free:
                    body.add_freejoint(name=f"{obj.name}_free")
            else:
                body = _add_jointed_body(placed[hinge.parent], known[hinge.parent], obj,
                                         hinge)
            placed[obj.name] = body
            if obj.spring is not None:
                _add_deformable_box(body, obj, obj.spring)
                continue
            gtype, _, _ = _SHAPES[obj.shape]
            size = np.zeros(3)
            size[: len(obj.size)] = obj.size
            body.add_geom(
                name=obj.name,
                type=gtype,
                size=size,
                mass=obj.mass_kg,
                friction=np.array(obj.friction_triple),
                rgba=np.asarray(obj.rgba, float),
                priority=obj.priority,
            )
        if not progressed:
            raise ConfigError(
                f"SceneJoints form a cycle among {sorted(o.name for o in pending)}; expected a "
                "tree of objects"
            )


def _add_jointed_body(
    parent_body: mujoco.MjsBody, parent: SceneObject, obj: SceneObject, joint: SceneJoint
) -> mujoco.MjsBody:
    """`obj` as a child body of `parent` at their relative world pose, on `joint`'s hinge."""
    Rp = _quat_mat(parent.quat_wxyz)
    Rc = _quat_mat(obj.quat_wxyz)
    rel_pos = Rp.T @ (np.asarray(obj.pos, float) - np.asarray(parent.pos, float))
    rel_R = Rp.T @ Rc
    rel_quat = np.zeros(4)
    mujoco.mju_mat2Quat(rel_quat, rel_R.ravel())
    body = parent_body.add_body(name=obj.name, pos=rel_pos, quat=rel_quat)
    # the hinge in the child's frame (given in the parent's)
    axis = rel_R.T @ np.asarray(joint.axis, float)
    point = rel_R.T @ (np.asarray(joint.point_m, float) - rel_pos)
    hinge = body.add_joint(name=joint.name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis,
                           pos=point)
    hinge.frictionloss = float(joint.friction_torque_Nm)
    # MuJoCo's friction loss is a soft constraint: below the friction torque the joint creeps
    # at ω ≈ (1 − d)/d · τ / (I b), b = 2/(d·timeconst). Its defaults (d = 0.9–0.95, 20 ms) let a
    # 30 g lid creep ~1 rad/s under 0.8× its friction torque; d = 0.999 and a 2 ms time
    # constant make it Coulomb friction to within ~3 mrad/s (tests/test_sim_multi.py).
    hinge.solref_friction = np.array([HINGE_FRICTION_TIMECONST_S, 1.0])
    hinge.solimp_friction = np.array([HINGE_FRICTION_IMPEDANCE, HINGE_FRICTION_IMPEDANCE,
                                      0.001, 0.5, 2.0])
    return body


HINGE_FRICTION_TIMECONST_S = 0.002
"""Time constant of an object hinge's friction-loss constraint [s] (two default steps)."""
HINGE_FRICTION_IMPEDANCE = 0.999
"""Impedance d of an object hinge's friction-loss constraint (MuJoCo's default 0.9–0.95)."""


def _quat_mat(quat: Sequence[float]) -> NDArray[np.float64]:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=float))
    return out.reshape(3, 3)


@dataclass(frozen=True)
class RoleIndices:
    """One hand's place in a compiled scene, each in the hand's joint (= servo) order.

    Attributes:
        qpos, dof: its joints' qpos and dof (qvel) addresses.
        actuator: its motor actuators' ids (empty without `motors=True`).
        joint: its joints' ids.
    """

    qpos: NDArray[np.int64]
    dof: NDArray[np.int64]
    actuator: NDArray[np.int64]
    joint: NDArray[np.int64]


@dataclass(frozen=True)
class MultiScene:
    """A scene of several hands (`build_multi_scene`): the spec and each role's hand."""

    spec: mujoco.MjSpec
    hands: tuple[SceneHand, ...]

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(h.role for h in self.hands)

    def compile(self) -> mujoco.MjModel:
        return self.spec.compile()

    def hand(self, role: str) -> SceneHand:
        for h in self.hands:
            if h.role == role:
                return h
        raise ConfigError(f"the scene has no hand of role {role!r}; its roles are "
                          f"{', '.join(self.roles)}")

    def indices(self, model: mujoco.MjModel) -> dict[str, RoleIndices]:
        """Per role, its joints' addresses and actuators in `model` (this scene compiled)."""
        return {h.role: role_indices(model, h.hand, h.prefix) for h in self.hands}


def build_multi_scene(
    hands: Sequence[SceneHand],
    objects: Sequence[SceneObject] = (),
    joints: Sequence[SceneJoint] = (),
    table: bool = True,
    timestep: float = DEFAULT_TIMESTEP_S,
    motors: bool = False,
    table_friction: float | None = None,
) -> MultiScene:
    """A scene of several hands, objects and joints between objects.

    Each hand is its `build_scene` self (servo joint dynamics, Menagerie's friction, its own
    self-collision filter; hands collide with each other) under the prefix `<role>/`, its root
    at its pose; objects as in `build_scene`, the child of each `SceneJoint` on its hinge under
    its parent. `motors`: a motor actuator `<role>/<joint>` per hand joint. The single-hand
    `build_scene` is unchanged.
    """
    if not hands:
        raise ConfigError("build_multi_scene: expected at least one hand, found none")
    roles = [h.role for h in hands]
    bad = [r for r in roles if not (isinstance(r, str) and _ROLE.fullmatch(r))]
    if bad or len(set(roles)) != len(roles):
        raise ConfigError(f"scene hand roles: expected distinct names of lower-case letters, "
                          f"digits and '_', found {roles}")
    _check_timestep(timestep)
    spec = mujoco.MjSpec()
    spec.modelname = "_".join(roles) + "_scene"
    spec.compiler.discardvisual = False
    _set_options(spec, timestep)
    for sh in hands:
        child = _hand_spec(sh.hand, sh.pos, sh.quat_wxyz, timestep, sh.base_free)
        spec.attach(child, prefix=sh.prefix, frame=spec.worldbody.add_frame())
    _add_stage_and_table(spec, table, table_friction)
    names = [j.name for j in joints]
    if len(set(names)) != len(names) or len({j.child for j in joints}) != len(joints):
        raise ConfigError(f"SceneJoints: expected distinct names and one joint per child "
                          f"object, found {[(j.name, j.parent, j.child) for j in joints]}")
    _add_objects(spec, objects, joints)
    if motors:
        for sh in hands:
            for name in sh.hand.joint_names:
                spec.add_actuator(
                    name=sh.prefix + name,
                    target=sh.prefix + name,
                    trntype=mujoco.mjtTrn.mjTRN_JOINT,
                    gear=np.array([1.0, 0, 0, 0, 0, 0]),
                )
    return MultiScene(spec=spec, hands=tuple(hands))


_ROLE = re.compile(r"[a-z0-9_]+")


def role_indices(model: mujoco.MjModel, hand: Hand, prefix: str = "") -> RoleIndices:
    """`hand`'s joints (named `prefix + joint`) in `model`: addresses and actuators, in the
    hand's joint order; actuators are those named like the joints (motors), if any."""
    qpos, dof = hand_indices(model, hand, prefix)
    joint = np.array([model.joint(prefix + n).id for n in hand.joint_names], dtype=np.int64)
    actuators = []
    for name in hand.joint_names:
        a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, prefix + name)
        if a >= 0:
            actuators.append(a)
    if actuators and len(actuators) != hand.n_joints:
        raise ConfigError(f"the model has actuators for {len(actuators)} of the "
                          f"{hand.n_joints} joints of {prefix or hand.name}")
    return RoleIndices(qpos=qpos, dof=dof, actuator=np.array(actuators, dtype=np.int64),
                       joint=joint)


BASE_JOINT = "hand_base_free"
"""The free joint of a moving hand base (`build_scene(base_free=True)`)."""
BASE_ARMATURE = 100.0
"""Armature of each dof of a moving base [kg, kg·m²]: the arm's inertia, so that the hand's own
forces barely move the base the driver accelerates."""

TABLE_PRIORITY = 2
"""Geom priority of a table given its own friction (above an object's priority 1)."""


def scene_asset(name: str) -> Path:
    """The path of a scene asset of this installation (`sim/NAME` of a checkout, or the wheel's
    copy)."""
    path = data_dir("sim") / name
    if not path.is_file():
        raise ConfigError(f"scene asset {path} is missing; expected dexbot's MJCF file {name}")
    return path


def _attach_asset(spec: mujoco.MjSpec, name: str) -> None:
    """Attach the worldbody of the MJCF asset `name` to `spec`'s world (and take its
    headlight). Its geoms, lights and cameras keep their names; materials and textures are
    named `<file stem>/<name>` (MuJoCo attaches with a prefix; an empty one it warns about)."""
    path = scene_asset(name)
    try:
        child = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with its parser's message
        raise ConfigError(f"scene asset {path}: MuJoCo cannot read it: {exc}") from None
    prefix = f"{path.stem}/"
    spec.attach(child, prefix=prefix, frame=spec.worldbody.add_frame())
    for element in (*spec.geoms, *spec.lights, *spec.cameras):
        if element.name.startswith(prefix):
            element.name = element.name[len(prefix):]
    if child.lights or child.cameras:  # the stage: its headlight too
        light, own = spec.visual.headlight, child.visual.headlight
        light.ambient, light.diffuse, light.specular = own.ambient, own.diffuse, own.specular


def _drop_visual_geoms(spec: mujoco.MjSpec) -> None:
    """Delete geoms that neither collide nor carry mass (contype = conaffinity = 0), as the
    compiler's `discardvisual` does (which would also delete the scene's materials), and the
    meshes only they used."""
    visual = [g for g in spec.geoms if g.contype == 0 and g.conaffinity == 0]
    if not visual:
        return
    for geom in visual:
        spec.delete(geom)
    used = {g.meshname for g in spec.geoms}
    for mesh in list(spec.meshes):
        if mesh.name not in used:
            spec.delete(mesh)


def _add_deformable_box(body: mujoco.MjsBody, obj: SceneObject, spring: SceneSpring) -> None:
    """The two halves of box `obj` joined by `spring` (see the module docstring) under `body`."""
    i = spring.axis_index()
    extent = 2.0 * obj.size[i]
    half = np.array(obj.size, dtype=float)
    half[i] = obj.size[i] / 2.0
    e = np.zeros(3)
    e[i] = 1.0
    common = {
        "type": mujoco.mjtGeom.mjGEOM_BOX,
        "size": half,
        "mass": obj.mass_kg / 2.0,
        "friction": np.array(obj.friction_triple),
        "priority": obj.priority,
    }
    body.add_geom(name=obj.name, pos=-half[i] * e, rgba=np.asarray(obj.rgba, float), **common)
    child = body.add_body(name=f"{obj.name}_half")
    joint = child.add_joint(name=f"{obj.name}_spring", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=e)
    stiffness = np.zeros(3)
    stiffness[0] = spring.stiffness_N_per_m
    joint.stiffness = stiffness
    damping = np.zeros(3)
    damping[0] = SPRING_DAMPING_N_S_PER_M
    joint.damping = damping
    # joint force -k (s - s_ref) with L = extent + s: k (L0 - L) when s_ref = L0 - extent
    joint.springref = spring.rest_length_m - extent
    rgba = np.asarray(obj.rgba, float) * np.array([0.85, 0.85, 0.85, 1.0])
    child.add_geom(name=f"{obj.name}_b", pos=half[i] * e, rgba=rgba, **common)


def hand_indices(
    model: mujoco.MjModel, hand: Hand, prefix: str = ""
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """For each joint in the hand's (servo) order: its qpos and its dof index in `model` (the
    joints named `prefix + name`: `<role>/` in a scene of several hands)."""
    try:
        ids = [model.joint(prefix + name).id for name in hand.joint_names]
    except KeyError as exc:
        raise ConfigError(
            f"The model lacks a joint of hand {hand.name}: {exc}; hand joints: "
            f"{[prefix + n for n in hand.joint_names]}"
        ) from None
    return (
        np.array([model.jnt_qposadr[i] for i in ids], dtype=np.int64),
        np.array([model.jnt_dofadr[i] for i in ids], dtype=np.int64),
    )
