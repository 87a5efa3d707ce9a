"""The mock bus: a hand's servos emulated on a pseudo-terminal, backed by MuJoCo physics.

    with MockBus("leap_hand") as bus:            # lock-step: time moves on bus.advance()
        port = PortHandler(bus.port)             # dynamixel-sdk, unmodified
        ...
        bus.advance(0.5)                         # 0.5 s of simulated time
        bus.joint_positions()                    # [rad], the hand's joint order

    MockBus("leap_hand", realtime=True)          # simulated time follows the wall clock

The servos keep their own time for the Bus Watchdog and the boot after REBOOT (`clock`): in
lock-step the simulated time (the host's instructions and the physics advance together), in
real time the wall clock × `speed`, which simulated time follows while the physics keeps up: a
physics step that runs late and then catches up does not make a host that kept talking look
silent, and a host that did go silent is caught even while the physics lags.

The servos start as the hand's servo map configures them in EEPROM (ID, baud rate, Return Delay
Time); everything else has the model's initial values, as after power-on. The hand starts at
`initial_q` (default: all joints at 0 rad), at rest.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import mujoco
import numpy as np
from numpy.typing import NDArray

from dexbot.errors import ConfigError, PortError
from dexbot.mockbus.chain import Reply, ServoChain
from dexbot.mockbus.faults import FaultInjector, ScheduledFault, parse_fault
from dexbot.mockbus.present import PresentTable
from dexbot.mockbus.protocol import CorruptPacket, Instruction, PacketParser
from dexbot.mockbus.pty_server import PtyServer
from dexbot.mockbus.registers import register_map
from dexbot.mockbus.servo import EmulatedServo
from dexbot.robot.hand import DEFAULT_HAND, Hand
from dexbot.sim.physics import PhysicsRunner, SceneSimulation, Simulation
from dexbot.sim.scene import SceneObject, SceneOptions, build_scene
from dexbot.sim.servo_command import MotorParams
from dexbot.sim.servo_model import ServoBank

FloatArray = NDArray[np.float64]


class RoleView:
    """One hand of a `SceneSimulation` as the `Simulation` its mock bus chain needs: its horns
    and joints (`HandServos` of its role), the scene's time, steps, data and step hooks."""

    def __init__(self, scene: SceneSimulation, role: str) -> None:
        self.scene = scene
        self.servos = scene.hands[role]
        self.data = scene.data
        self.after_step = scene.after_step
        self.joint_positions = self.servos.joint_positions
        self.joint_velocities = self.servos.joint_velocities
        self.joint_torques = self.servos.joint_torques

    @property
    def horn_ticks(self) -> FloatArray:
        return self.servos.horn_ticks

    @property
    def horn_velocity(self) -> FloatArray:
        return self.servos.horn_velocity

    @property
    def steps(self) -> int:
        return self.scene.steps

    @property
    def time(self) -> float:
        return self.scene.time

    @property
    def timestep(self) -> float:
        return self.scene.timestep

    def step(self, n: int = 1) -> None:
        self.scene.step(n)


@dataclass(frozen=True)
class ScenePart:
    """What a `MockBus` of one hand of a scene of several shares with the others: the compiled
    scene, its lock and physics runner; its own servo bank and view (`RoleView`).
    steps_physics: this chain's port server steps the real-time physics (one of them does)."""

    model: mujoco.MjModel
    bank: ServoBank
    view: RoleView
    lock: threading.RLock
    runner: PhysicsRunner
    steps_physics: bool


class MockBus:
    """A hand's Dynamixel chain on a pseudo-terminal, with physics.

    Args:
        hand: a `Hand`, or a hand name/folder for `Hand.load`.
        objects: scene objects (e.g. the task's object as a free body).
        baud: the servos' baud rate [bps] (default: the servo map's).
        wire_timing: emulate byte times at the baud rate and each servo's Return Delay Time.
        realtime: step the physics in a thread against the wall clock (else lock-step).
        speed: simulated seconds per wall second when `realtime`.
        initial_q: initial joint positions [rad] in the hand's joint order.
        link: optional symlink path to the pty (e.g. "/tmp/ttyDXL").
        scene_options: extra keyword arguments of `dexbot.sim.scene.build_scene`.
        clock: the servos' own time [s] (Bus Watchdog, boot after REBOOT); default: simulated
            time in lock-step, `time.perf_counter() * speed` in real time (module docstring).
        faults: fault specifications to schedule (`FaultInjector.schedule`, `parse_fault`).
        firmware: the Firmware Version(6) every servo reports, with that firmware's control
            table (X330: 46, or 52 with Indirect Data at 208; `registers.yaml`); None: each
            family's default (46).
    """

    def __init__(
        self,
        hand: Hand | str | os.PathLike[str] = DEFAULT_HAND,
        objects: Sequence[SceneObject] = (),
        baud: int | None = None,
        wire_timing: bool = False,
        realtime: bool = False,
        speed: float = 1.0,
        initial_q: Sequence[float] | None = None,
        link: str | os.PathLike[str] | None = None,
        scene_options: SceneOptions | None = None,
        clock: Callable[[], float] | None = None,
        faults: Sequence[ScheduledFault | str] = (),
        firmware: int | None = None,
        part: ScenePart | None = None,
    ) -> None:
        self.hand = hand if isinstance(hand, Hand) else Hand.load(
            hand if isinstance(hand, str) else Path(hand)
        )
        self.objects = tuple(objects)
        self.realtime = realtime
        self.speed = speed
        servos = self.hand.servos
        self.part = part
        self.sim: Simulation | RoleView
        if part is None:
            spec = build_scene(self.hand, self.objects, **(scene_options or {}))
            self.model = spec.compile()
            self.bank = ServoBank(MotorParams.from_specs([s.spec for s in servos]))
            q0 = None if initial_q is None else np.asarray(initial_q, dtype=float)
            own = Simulation(self.hand, self.model, self.bank, q0)
            self.sim = own
            self.lock = threading.RLock()
        else:  # one hand of a scene of several (`dexbot.mockbus.scene.MockScene`)
            self.model, self.bank, self.sim, self.lock = part.model, part.bank, part.view, part.lock
        if clock is None:
            clock = (lambda: time.perf_counter() * speed) if realtime else (lambda: self.sim.time)
        self.clock: Callable[[], float] = clock
        self.faults = FaultInjector()
        baud_bps = int(baud if baud is not None else self.hand.servo_map.baud_rate_bps)
        self.servos: list[EmulatedServo] = []
        present = PresentTable(
            self.bank,
            self.sim,
            [s.spec.current_unit_A if s.spec.has_current_sensing else 1e-3 for s in servos],
            [s.servo_id for s in servos],
        )
        for i, js in enumerate(servos):
            regmap = register_map(js.spec.model_number, firmware)
            eeprom = {
                "ID": js.servo_id,
                "Baud Rate": regmap.baud_value(baud_bps),
                "Return Delay Time": min(254, js.return_delay_time_us // 2),
            }
            self.servos.append(
                EmulatedServo(regmap, js.spec, self.bank, i, self.sim, eeprom, present, clock)
            )
        self.chain = ServoChain(self.servos, self.faults, clock)
        self.faults.attach(self._hardware_error)
        for fault in faults:
            self.schedule_fault(fault)
        self.sim.after_step.append(self._after_step)
        self._next_watchdog = np.inf
        self.runner = part.runner if part is not None else PhysicsRunner(own, self.lock, speed)
        steps_physics = realtime and (part is None or part.steps_physics)
        self.server = PtyServer(
            self._handle, self.lock, self.faults, wire_timing, link,
            physics=self.runner if steps_physics else None,
        )
        self._started = False
        self._answer_parser = PacketParser()  # `answer`'s framing (a packet may span calls)

    # -- life cycle ------------------------------------------------------------------------
    def start(self) -> MockBus:
        """Open the pty (and start real-time physics); returns self."""
        if not self._started:
            self.server.start()
            self._started = True
        return self

    def stop(self) -> None:
        """Stop serving and close the pty."""
        self.server.stop()
        self._started = False

    def check(self) -> None:
        """Raise the error that stopped the serving thread, if one did (a `PortError`)."""
        error = self.server.error
        if error is not None:
            raise PortError(f"the mock bus's serving thread failed: {error!r}") from error

    def __enter__(self) -> MockBus:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    @property
    def port(self) -> str:
        """The serial port path to open with dynamixel-sdk / pyserial."""
        if not self._started:
            raise ConfigError("the mock bus is not started; call start() or use `with`")
        return self.server.link_path

    # -- time ------------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        """Advance simulated time by `seconds` [s] (lock-step mode)."""
        if self.realtime:
            raise ConfigError(
                "advance() is for a lock-step mock bus; this one runs in real time "
                "(MockBus(realtime=False) to step it yourself)"
            )
        self.runner.advance(seconds)

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self.sim.time

    @property
    def real_time_factor(self) -> float:
        """Simulated / wall time over the last second of real-time running."""
        return self.runner.real_time_factor

    # -- state -----------------------------------------------------------------------------
    def joint_positions(self) -> FloatArray:
        """Simulated joint positions [rad] in the hand's joint order."""
        with self.lock:
            return self.sim.joint_positions()

    def joint_velocities(self) -> FloatArray:
        """Simulated joint velocities [rad/s]."""
        with self.lock:
            return self.sim.joint_velocities()

    def joint_torques(self) -> FloatArray:
        """The servos' torques on the joints in the last step [N·m]."""
        with self.lock:
            return self.sim.joint_torques()

    def servo(self, servo_id: int) -> EmulatedServo:
        """The emulated servo with this ID (its registers: `.get(name)`)."""
        return self.chain.by_id(servo_id)

    def register(self, servo_id: int, name: str) -> int:
        """The value of control-table item `name` of servo `servo_id` (present values fresh)."""
        with self.lock:
            servo = self.chain.by_id(servo_id)
            item = servo.map[name]
            servo.read(item.address, item.size)
            return servo.get(name)

    def set_input_voltage(self, volts: float, servo_id: int | None = None) -> None:
        """Change the supply voltage [V] of one servo (None: all)."""
        with self.lock:
            for servo in self.servos:
                if servo_id is None or servo.servo_id == servo_id:
                    servo.set_input_voltage(volts)

    def object_pose(self, name: str) -> tuple[FloatArray, FloatArray]:
        """Position [m] and quaternion (w, x, y, z) of a scene object."""
        with self.lock:
            body = self.sim.data.body(name)
            return body.xpos.copy(), body.xquat.copy()

    def schedule_fault(self, fault: ScheduledFault | str) -> ScheduledFault:
        """Arm a fault at a simulated time or instruction count (`faults.parse_fault` for the
        text form); a ConfigError if it names a servo the chain does not have."""
        if isinstance(fault, str):
            fault = parse_fault(fault)
        for sid in fault.servo_ids:
            self.chain.by_id(sid)  # raises naming the IDs that exist
        with self.lock:
            return self.faults.schedule(fault)

    def answer(self, raw: bytes, host_baud: int | None = None) -> bytes:
        """The chain's replies to the instruction bytes `raw`, in the caller's thread and at
        once: no pty, no wire timing and no injected faults (those are the port server's).
        For tests that keep time in their own hands (a clock of their own, an unstarted
        real-time bus), through `testing.InProcessPort`. `host_baud`: the host's baud rate
        [bps] (servos hear only packets at their own; None: all hear it)."""
        out: list[bytes] = []
        for packet in self._answer_parser.feed(raw):
            with self.lock:
                out += [reply.data for reply in self._handle(packet, host_baud)]
        return b"".join(out)

    # -- internals -------------------------------------------------------------------------
    def _hardware_error(self, servo_id: int, bits: int) -> None:
        with self.lock:
            self.chain.by_id(servo_id).raise_hardware_error(bits)

    def _handle(self, packet: Instruction | CorruptPacket, host_baud: int | None) -> list[Reply]:
        if self.faults.waiting:
            self.faults.poll(self.sim.time, self.chain.instructions_handled + 1)
        replies = self.chain.handle(packet, host_baud)
        self._next_watchdog = min(map(EmulatedServo.watchdog_deadline, self.servos))
        return replies

    PROTECTION_PERIOD_STEPS = 10
    """Servo protection (overload, temperature, voltage) is checked every this many steps."""

    def _after_step(self) -> None:
        sim = self.sim
        if sim.steps % self.PROTECTION_PERIOD_STEPS == 0:
            bank = self.bank
            for servo, overload, temperature in zip(
                self.servos, bank.overload.tolist(), bank.temperature.tolist(), strict=True
            ):
                servo.check_protection(overload, temperature)
        if self.faults.waiting:
            self.faults.poll(sim.time, self.chain.instructions_handled + 1)
        now = self.clock()
        if now > self._next_watchdog:
            for servo in self.servos:
                if now > servo.watchdog_deadline():
                    servo.expire_watchdog()
            self._next_watchdog = min(map(EmulatedServo.watchdog_deadline, self.servos))
