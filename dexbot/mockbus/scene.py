"""Several hands' servo chains over one physics scene, each on a pseudo-terminal of its own.

    scene = build_multi_scene(...)                       # dexbot.sim.scene
    with MockScene(scene.compile(), {"right": (right, q_r), "left": (left, q_l)}) as mock:
        mock.ports                                       # {"right": "/dev/pts/3", ...}
        mock.chains["left"]                              # that hand's `MockBus`

A bimanual rig has one serial adapter per hand: here each role's chain (its emulated servos,
its fault injector, its port server) is a `MockBus` of its own, all of them stepping one
`SceneSimulation` (`dexbot.sim.physics`) under one lock: the hands touch the same objects, in
one time. In real time the first role's port server steps the physics (the others only take
the lock to answer); in lock-step `advance` moves the whole scene.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Mapping, Sequence
from types import TracebackType

import mujoco
import numpy as np

from dexbot.errors import ConfigError
from dexbot.mockbus.bus import MockBus, RoleView, ScenePart
from dexbot.mockbus.faults import ScheduledFault
from dexbot.robot.hand import Hand
from dexbot.sim.physics import PhysicsRunner, SceneSimulation
from dexbot.sim.servo_command import MotorParams
from dexbot.sim.servo_model import ServoBank


class MockScene:
    """One `MockBus` per role over one compiled scene of several hands.

    Args:
        model: the compiled scene (`dexbot.sim.scene.build_multi_scene(...).compile()`; each
            hand's joints `<role>/<joint>`).
        hands: role → (hand, its initial joint positions [rad] or None).
        faults: role → fault specifications for that hand's chain.
        links: role → a symlink path to its pty.
        baud, wire_timing, realtime, speed, firmware: as `MockBus`'s, for every chain.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        hands: Mapping[str, tuple[Hand, Sequence[float] | None]],
        baud: int | None = None,
        wire_timing: bool = False,
        realtime: bool = False,
        speed: float = 1.0,
        faults: Mapping[str, Sequence[ScheduledFault | str]] | None = None,
        firmware: int | None = None,
        links: Mapping[str, str | os.PathLike[str]] | None = None,
    ) -> None:
        if not hands:
            raise ConfigError("MockScene: expected at least one hand, found none")
        unknown = sorted(set(faults or {}) - set(hands)) + sorted(set(links or {}) - set(hands))
        if unknown:
            raise ConfigError(
                f"MockScene: no hand of role {unknown[0]!r}; the roles are {', '.join(hands)}"
            )
        self.model = model
        banks = {
            role: ServoBank(MotorParams.from_specs([s.spec for s in hand.servos]))
            for role, (hand, _) in hands.items()
        }
        self.sim = SceneSimulation(
            model,
            {
                role: (hand, banks[role], None if q0 is None else np.asarray(q0, dtype=float))
                for role, (hand, q0) in hands.items()
            },
        )
        self.lock = threading.RLock()
        self.runner = PhysicsRunner(self.sim, self.lock, speed)  # type: ignore[arg-type]
        # The servos' own time: one for every chain (the wall clock × speed, or the scene's).
        clock = (lambda: time.perf_counter() * speed) if realtime else (lambda: self.sim.time)
        self.realtime = realtime
        self.chains: dict[str, MockBus] = {}
        for k, (role, (hand, _)) in enumerate(hands.items()):
            part = ScenePart(model, banks[role], RoleView(self.sim, role), self.lock,
                             self.runner, steps_physics=k == 0)
            self.chains[role] = MockBus(
                hand,
                baud=baud,
                wire_timing=wire_timing,
                realtime=realtime,
                speed=speed,
                link=(links or {}).get(role),
                clock=clock,
                faults=(faults or {}).get(role, ()),
                firmware=firmware,
                part=part,
            )

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(self.chains)

    @property
    def ports(self) -> dict[str, str]:
        """role → the serial port path of its chain."""
        return {role: bus.port for role, bus in self.chains.items()}

    def start(self) -> MockScene:
        """Open every chain's pty (the first one's server steps the real-time physics)."""
        started = []
        try:
            for bus in self.chains.values():
                bus.start()
                started.append(bus)
        except BaseException:
            for bus in started:
                bus.stop()
            raise
        return self

    def stop(self) -> None:
        for bus in self.chains.values():
            bus.stop()

    def check(self) -> None:
        """Raise the error that stopped a serving thread, if one did (a `PortError`)."""
        for bus in self.chains.values():
            bus.check()

    def advance(self, seconds: float) -> None:
        """Advance the whole scene by `seconds` [s] (lock-step)."""
        if self.realtime:
            raise ConfigError("advance() is for a lock-step mock scene; this one runs in real time")
        self.runner.advance(seconds)

    @property
    def time(self) -> float:
        return self.sim.time

    def __enter__(self) -> MockScene:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
