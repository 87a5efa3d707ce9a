"""Validation: execute a plan in MuJoCo through the driver and measure how well the object follows.

How the plan is driven. Exactly as `dexbot play` drives the real hand: the driver's own `Player`
(the trajectory check, resampling at the stream rate, the torque model of the servo map's
operating mode, the command limiter, the minimum-jerk ramp-in, the read-back checks, the end
action and torque off) streams the plan to a simulated hand whose servos are the mock bus's servo
model, in a scene with the task's object as a free body (hand–object friction μ of the task, the
table with the task's environment friction, the deformable object's spring, the task's external
wrenches; `dexbot.sim.task_physics`). Two buses carry the stream (`ValidationOptions.bus`):
    "mockbus" (default): dynamixel-sdk through `SdkBus` to the lock-step `MockBus` on a
        pseudo-terminal: real Protocol 2.0 packets into the emulated control tables, the very
        path of `dexbot play --sim`;
    "inprocess": `ServoModelBus`, the same servo model and physics without packets (faster;
        `tests/test_sim_validate.py` checks that both give the same motion).
Either way the simulation is lock-stepped: each control cycle advances the physics by one stream
period before the read, so the result does not depend on the machine's load.

The object is held at its initial pose (pinned) until playback's ramp-in has established the
plan's first torques, and released when the first frame of the plan is written; plan time τ then
runs with simulated time. The measured window is the plan (τ from t₀ to t_end) and the end hold
after it (the last frame held for `hold_s`; the object should stay at the last planned pose).

What is measured at each cycle, against the task's object trajectory and the plan at the same
τ: the object's pose, the read-back joint angles and currents, the goal currents sent, the hand's
contacts on the object and their normal forces, the contact links' poses (for slip) and a
deformable object's length; on a moving wrist (a plan with `wrist_pos`/`wrist_quat` that move)
the hand base is driven along the plan's base poses (`dexbot.sim.task_physics.BaseDriver`) and
its largest pose error is reported. The summary numbers and the definitions of `dropped` and
`slipped` are in `dexbot.validation.result`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dexbot.bus.base import Bus, Command, Feedback, TorqueMode
from dexbot.bus.servo_model_bus import ServoModelBus
from dexbot.bus.stepped_bus import SteppedBus
from dexbot.driver.playback import PlaybackConfig, PlaybackResult, Player
from dexbot.driver.safety import TrajectoryRefusedError, align_to_hand, validate_trajectory
from dexbot.driver.torque import TorqueModel
from dexbot.errors import (
    BusError,
    BusTimeoutError,
    ConfigError,
    DexbotError,
    TrajectoryError,
)
from dexbot.robot import Hand
from dexbot.sim.task_physics import BaseDriver, ObjectMonitor, TaskPhysics
from dexbot.task.loader import task_from_plan_header
from dexbot.trajectory import Trajectory
from dexbot.validation.plan_reference import PlanReference
from dexbot.validation.result import (
    BUSES,
    CAP_SATURATION,
    DEFAULT_RATE_HZ,
    DROP_NO_CONTACT_S,
    DROP_POS_ERR_M,
    SLIP_M,
    TARGET_POS_ERR_M,
    TARGET_ROT_ERR_RAD,
    ValidationOptions,
    ValidationResult,
)

__all__ = [
    "BUSES",
    "CAP_SATURATION",
    "DEFAULT_RATE_HZ",
    "DROP_NO_CONTACT_S",
    "DROP_POS_ERR_M",
    "SLIP_M",
    "TARGET_POS_ERR_M",
    "TARGET_ROT_ERR_RAD",
    "PlanReference",
    "ValidationError",
    "ValidationOptions",
    "ValidationResult",
    "clip_torques",
    "load_for_validation",
    "validate",
]

FloatArray = NDArray[np.float64]

class ValidationError(DexbotError, RuntimeError):
    """Validation could not measure the plan (playback ended before the plan began)."""


CONNECT_ATTEMPTS = 2
"""Runs on the mock bus that fail before the plan begins (a register write at connect that got
no status packet: on a loaded machine the SDK's busy-polling read can starve the emulator's
thread in the same process) are repeated from the start this many times in all; the lock-step
run is deterministic, so a repeat measures the same thing (its note says so)."""
MOCKBUS_READ_TIMEOUT_S = 0.5
"""Read and register-access timeout on the lock-step mock bus [s]: nothing there has a deadline
(simulated time waits for the driver), and the emulator answers from a thread of the same
process, which beside busy processes on two cores can take far longer than a real servo's
~34 ms (measured: 155 ms worst); a lost reply (the connect-retry test) costs this much."""


# ---------------------------------------------------------------------------------------------
# Recording
# ---------------------------------------------------------------------------------------------
@dataclass
class _Recorder:
    """Per-cycle samples of the measured window (plan time, object, joints, currents)."""

    monitor: ObjectMonitor
    ref: PlanReference
    links: list[str]
    tau: list[float] = field(default_factory=list)
    pos: list[FloatArray] = field(default_factory=list)
    quat: list[FloatArray] = field(default_factory=list)
    q: list[FloatArray] = field(default_factory=list)
    current: list[FloatArray] = field(default_factory=list)
    cap: list[FloatArray] = field(default_factory=list)
    contacts: list[int] = field(default_factory=list)
    link_force: list[FloatArray] = field(default_factory=list)
    link_pos: list[FloatArray] = field(default_factory=list)
    link_rot: list[FloatArray] = field(default_factory=list)
    spring_length: list[float] = field(default_factory=list)
    plan_contacts: list[bool] = field(default_factory=list)
    last_cap: FloatArray | None = None
    base: BaseDriver | None = None

    def sample(self, fb: Feedback) -> None:
        m = self.monitor
        self.tau.append(m.plan_time())
        pos, quat = m.pose()
        self.pos.append(pos)
        self.quat.append(quat)
        self.q.append(fb.position_rad.copy())
        self.current.append(fb.current_A.copy())
        self.cap.append(
            self.last_cap.copy()
            if self.last_cap is not None
            else np.full_like(fb.current_A, np.nan)
        )
        hc = m.hand_contacts()
        self.contacts.append(hc.count)
        self.link_force.append(np.array([hc.normal_force_N.get(k, 0.0) for k in self.links]))
        poses = [m.link_pose(k) for k in self.links]
        self.link_pos.append(np.array([p for p, _ in poses]).reshape(len(self.links), 3))
        self.link_rot.append(np.array([R for _, R in poses]).reshape(len(self.links), 3, 3))
        length = m.spring_length_m()
        self.spring_length.append(math.nan if length is None else length)
        self.plan_contacts.append(self.ref.has_contacts(self.tau[-1]))


# ---------------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------------
@dataclass
class _Execution:
    """A running simulated hand: the bus to drive, its simulation and how to advance it.

    `expect(cmd)` is told each command before it is written; `advance(dt)` first makes sure the
    servos have taken it in, then advances the physics by dt [s]."""

    bus: Bus
    sim: Any
    advance: Callable[[float], None]
    lock: Any
    expect: Callable[[Command], None]


WRITE_WAIT_S = 2.0
"""How long to wait for the mock bus to take in a sync write before giving up [s]."""


class _MockBusClock:
    """Lock-step time for the mock bus, in step with the packets.

    SYNC WRITE has no status packet: the SDK returns once the bytes are sent, and the mock bus
    applies them from its serving thread a moment later. Advancing the physics before that would
    let a cycle's goals arrive part-way through the next period (at a time the machine's load
    decides). So before each advance this waits until the servos' goal registers hold what was
    written last (the serving thread applies a packet under the bus lock, so a match seen under
    the lock is a finished write)."""

    def __init__(self, mock: Any, hand: Hand, mode: TorqueMode) -> None:
        from dexbot.bus.codec import RawCodec

        self.mock = mock
        self.codec = RawCodec(hand, mode)
        self.mode = mode
        specs = [s.spec for s in hand.servos]
        self.unit = np.array(
            [s.current_unit_A if s.has_current_sensing else 1e-3 for s in specs], dtype=float
        )
        self._ticks: FloatArray | None = None
        self._current: FloatArray | None = None

    def expect(self, cmd: Command) -> None:
        if self.mode.writes_position:
            self._ticks = self.codec.goal_ticks(cmd.position_rad).astype(float)
        if self.mode.writes_current:
            self._current = self.codec.goal_current_raw(cmd.current_A) * self.unit

    def _applied(self) -> bool:
        c = self.mock.bank.command
        if self._ticks is not None and not np.array_equal(c.goal_position, self._ticks):
            return False
        return self._current is None or bool(
            np.allclose(np.abs(c.goal_current), self._current, rtol=0.0, atol=1e-12)
        )

    def advance(self, seconds: float) -> None:
        deadline = time.perf_counter() + WRITE_WAIT_S
        while True:
            with self.mock.lock:
                if self._applied():
                    break
            self.mock.check()
            if time.perf_counter() > deadline:
                raise BusTimeoutError(
                    f"the mock bus did not take in the last sync write within {WRITE_WAIT_S} s "
                    "(its goal registers differ from what was written)"
                )
            time.sleep(50e-6)
        self.mock.advance(seconds)


@contextlib.contextmanager
def _execution(physics: TaskPhysics, options: ValidationOptions) -> Iterator[_Execution]:
    hand = physics.hand
    mode = options.mode if options.mode is not None else _servo_mode(hand)
    if options.bus == "mockbus":
        from dexbot.bus.sdk_bus import SdkBus, SdkBusConfig
        from dexbot.mockbus.testing import running_mock_bus

        with running_mock_bus(
            hand,
            objects=physics.objects,
            initial_q=physics.initial_q,
            scene_options=physics.scene_options,
        ) as mock:
            config = SdkBusConfig(
                port=mock.port,
                mode=mode,
                read_timeout_s=MOCKBUS_READ_TIMEOUT_S,
                packet_timeout_s=MOCKBUS_READ_TIMEOUT_S,
            )
            bus = SdkBus(hand, config)
            clock = _MockBusClock(mock, hand, mode)
            yield _Execution(
                bus=bus, sim=mock.sim, advance=clock.advance, lock=mock.lock, expect=clock.expect
            )
        return
    import threading

    from dexbot.sim.physics import PhysicsRunner, Simulation
    from dexbot.sim.scene import build_scene
    from dexbot.sim.servo_model import MotorParams, ServoBank

    model = build_scene(hand, physics.objects, **physics.scene_options).compile()
    bank = ServoBank(MotorParams.from_specs([s.spec for s in hand.servos]))
    sim = Simulation(hand, model, bank, physics.initial_q)
    lock = threading.RLock()
    runner = PhysicsRunner(sim, lock)
    yield _Execution(
        bus=ServoModelBus(hand, sim, mode),
        sim=sim,
        advance=runner.advance,
        lock=lock,
        expect=lambda cmd: None,
    )


def load_for_validation(path: Path) -> tuple[Trajectory, Hand, Any]:
    """The plan, its hand and its task (a plan without a task cannot be validated)."""
    traj = Trajectory.load(path)
    hand = Hand.load(traj.header.get("hand_folder") or traj.header.get("hand", "leap_hand"))
    task = task_from_plan_header(traj.header, path)
    if task is None:
        raise TrajectoryError(
            f"{path}: the plan names no task (header['task']); validation needs the task's "
            "object, friction and environment"
        )
    return traj, hand, task


def validate(
    traj: Trajectory,
    hand: Hand,
    task: Any,
    options: ValidationOptions | None = None,
    source: str = "trajectory",
) -> ValidationResult:
    """Execute `traj` in simulation through the driver and measure it (module docstring)."""
    options = options or ValidationOptions()
    clipped_Nm = 0.0
    if options.clip_to_caps:
        traj, clipped_Nm = clip_torques(traj, hand)
    report = validate_trajectory(traj, hand, source=source)
    if not report.ok:
        raise TrajectoryRefusedError(report)
    physics = TaskPhysics.for_task(task, hand, moving_base=traj.moving_base)
    ref = PlanReference(traj, hand, task)
    wrist = ((traj.t, traj.wrist_pos, traj.wrist_quat)
             if traj.moving_base and traj.wrist_pos is not None and traj.wrist_quat is not None
             else None)
    t, q, qd, u = align_to_hand(traj, hand)
    if not options.torque:
        u = np.zeros_like(u)
    if not np.allclose(q[0], physics.initial_q, atol=1e-3):
        worst = int(np.argmax(np.abs(q[0] - physics.initial_q)))
        raise TrajectoryError(
            f"{source}: frame 0 is not the task's grasp (joint {hand.joint_names[worst]!r}: "
            f"{q[0][worst]:.4f} rad in the plan, {physics.initial_q[worst]:.4f} rad in the task); "
            "expected a plan of this task"
        )
    t_wall = time.perf_counter()
    notes: list[str] = []
    for attempt in range(1, CONNECT_ATTEMPTS + 1):
        playback, recorder = _run(physics, options, ref, hand, t, q, qd, u, wrist)
        failed_at_connect = (
            not recorder.tau
            and playback.reason == "fault"
            and isinstance(playback.error, BusError)
            and options.bus == "mockbus"
        )
        if not failed_at_connect or attempt == CONNECT_ATTEMPTS:
            break
        notes.append(
            f"attempt {attempt} failed before the plan began ({playback.status_line()}); "
            "the lock-step run was repeated from the start"
        )
    wall = time.perf_counter() - t_wall
    if not recorder.tau:
        if playback.error is not None and not isinstance(playback.error, DexbotError):
            raise playback.error
        raise ValidationError(
            f"{source}: playback ended before the plan began ({playback.status_line()}); "
            "nothing was measured" + "".join(f"; {n}" for n in notes)
        ) from playback.error
    result = _result(source, task, options, hand, playback, recorder, ref, physics, t, wall)
    if recorder.base is not None:
        result.base_pos_err_m = recorder.base.max_pos_err_m
        result.base_rot_err_rad = recorder.base.max_rot_err_rad
    result.clipped_Nm = clipped_Nm
    result.notes = notes
    return result



def _run(
    physics: TaskPhysics,
    options: ValidationOptions,
    ref: PlanReference,
    hand: Hand,
    t: FloatArray,
    q: FloatArray,
    qd: FloatArray,
    u: FloatArray,
    wrist: tuple[FloatArray, FloatArray, FloatArray] | None = None,
) -> tuple[PlaybackResult, _Recorder]:
    """One playback of (t, q, qd, u) on a fresh simulated hand, recorded; `wrist`: the plan's
    frame times and base poses (t, wrist_pos, wrist_quat) to drive a moving base along."""
    links = list(dict.fromkeys(ref.contact_links[c] for c in ref.contact_ids))
    mode = options.mode
    with _execution(physics, options) as ex:
        monitor = ObjectMonitor(physics, ex.sim)
        recorder = _Recorder(monitor=monitor, ref=ref, links=links)
        if wrist is not None:
            recorder.base = BaseDriver(physics, ex.sim, monitor, *wrist)
        model = TorqueModel.for_hand(hand, mode if mode is not None else _servo_mode(hand))
        config = PlaybackConfig(
            rate_hz=options.rate_hz,
            progress=False,
            realtime=False,
            end="hold",
            on_fault="hold",
            hold_s=options.hold_s,
            ramp_min_s=options.ramp_min_s,
        )
        player_box: list[Player] = []

        def before_write(cmd: Command) -> None:
            player = player_box[0]
            if not monitor.released and player.phase == "play":
                with ex.lock:
                    monitor.release(float(t[0]))
            recorder.last_cap = cmd.current_A
            ex.expect(cmd)

        def after_read(fb: Feedback) -> None:
            if monitor.released and player_box[0].phase in ("play", "hold"):
                with ex.lock:
                    recorder.sample(fb)

        bus = SteppedBus(
            ex.bus,
            ex.advance,
            1.0 / options.rate_hz,
            before_write=before_write,
            after_read=after_read,
        )
        player = Player(bus, hand, model, config)
        player_box.append(player)
        playback = player.play(t, q, qd, u)
    return playback, recorder


def clip_torques(traj: Trajectory, hand: Hand) -> tuple[Trajectory, float]:
    """`traj` with u clipped to ± the hand's torque caps (the current limit through K_t, if
    lower), and the largest amount clipped [N·m]."""
    cap = np.minimum(
        np.asarray(hand.limits.torque_Nm, dtype=float),
        np.asarray(hand.limits.current_limit_A) * np.asarray(hand.units.torque_constant_Nm_per_A),
    )
    names = list(traj.joint_names)
    cap = cap[[hand.joint_names.index(n) for n in names]]
    u = np.clip(traj.u, -cap, cap)
    return dataclasses.replace(traj, u=u), float(np.max(np.abs(traj.u - u), initial=0.0))


def _servo_mode(hand: Hand) -> TorqueMode:
    modes = {s.operating_mode for s in hand.servos}
    if len(modes) != 1:
        raise ConfigError(f"hand {hand.name!r} mixes operating modes {sorted(modes)}; pass a mode")
    return TorqueMode.from_operating_mode(modes.pop())


def _result(
    source: str,
    task: Any,
    options: ValidationOptions,
    hand: Hand,
    playback: PlaybackResult,
    rec: _Recorder,
    ref: PlanReference,
    physics: TaskPhysics,
    t: FloatArray,
    wall: float,
) -> ValidationResult:
    n = hand.n_joints
    S = len(rec.tau)
    tau = np.asarray(rec.tau, dtype=float)
    pos = np.asarray(rec.pos, dtype=float).reshape(S, 3)
    quat = np.asarray(rec.quat, dtype=float).reshape(S, 4)
    if S:
        planned = ref.object_pos(tau)
        pos_err = np.linalg.norm(pos - planned, axis=1)
        R_plan = ref.object_rot(tau)
        R_sim = Rotation.from_quat(quat[:, [1, 2, 3, 0]])
        rot_err = (R_plan.inv() * R_sim).magnitude()
        q_plan = ref.joints(tau)
    else:
        planned = np.zeros((0, 3))
        pos_err = rot_err = np.zeros(0)
        q_plan = np.zeros((0, n))
        R_plan = R_sim = None
    slip: dict[int, FloatArray] = {}
    link_index = {k: i for i, k in enumerate(rec.links)}
    if S and R_plan is not None and R_sim is not None:
        Rs = R_sim.as_matrix()
        Rp = R_plan.as_matrix()
        for cid in ref.contact_ids:
            li = link_index[ref.contact_links[cid]]
            drift = np.full(S, np.nan)
            for s in range(S):
                c = ref.contact(cid, float(tau[s]))
                if c is None:
                    continue
                h, p, normal = c
                x = rec.link_pos[s][li] + rec.link_rot[s][li] @ h
                p_sim = Rs[s].T @ (x - pos[s])
                n_obj = Rp[s].T @ normal
                norm = float(np.linalg.norm(n_obj))
                d = p_sim - p
                if norm > 0:
                    n_obj = n_obj / norm
                    d = d - float(d @ n_obj) * n_obj
                drift[s] = float(np.linalg.norm(d))
            slip[cid] = drift
    spring_plan = np.array(
        [physics.spring_length_m(float(x)) or math.nan for x in tau], dtype=float
    )
    result = ValidationResult(
        source=source,
        task_name=str(task.name),
        options=options,
        hand=hand,
        playback=playback,
        t=tau,
        object_pos=pos,
        object_quat=quat,
        planned_pos=planned,
        pos_err_m=pos_err,
        rot_err_rad=np.asarray(rot_err, dtype=float),
        q=np.asarray(rec.q, dtype=float).reshape(S, n),
        q_plan=q_plan,
        current_A=np.asarray(rec.current, dtype=float).reshape(S, n),
        cap_A=np.asarray(rec.cap, dtype=float).reshape(S, n),
        hand_contacts=np.asarray(rec.contacts, dtype=float),
        plan_has_contacts=np.asarray(rec.plan_contacts, dtype=bool),
        contact_links=list(rec.links),
        link_normal_force_N=np.asarray(rec.link_force, dtype=float).reshape(S, len(rec.links)),
        slip_m=slip,
        spring_length_m=np.asarray(rec.spring_length, dtype=float),
        spring_length_plan_m=spring_plan,
        contact_link_by_id=dict(ref.contact_links),
        plan_start_s=float(t[0]),
        plan_end_s=float(t[-1]),
        wall_s=wall,
    )
    if playback.error is not None and not isinstance(playback.error, DexbotError):
        raise playback.error
    return result
