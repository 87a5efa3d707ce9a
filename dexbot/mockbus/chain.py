"""A daisy chain of emulated servos answering Protocol 2.0 instruction packets as servos do.

Who answers what (e-manual, Protocol 2.0):
- Unicast instructions (ID 0..252) are executed by the servo with that ID or Secondary ID; only
  the primary ID answers. Broadcast (0xFE) instructions are executed by every servo and answered
  only for PING (every servo, in ID order), SYNC READ and BULK READ (in the order of the request)
  and FAST SYNC/BULK READ (one packet, built servo after servo).
- Status Return Level 0 answers PING only, 1 PING and reads, 2 everything.
- A servo hears only packets at its own baud rate (Baud Rate register versus the host's port).
- A packet with a bad CRC addressed to one servo gets a CRC error status from it.
- In (fast) sync and bulk reads each servo waits for the previous one's reply, so a servo that
  stays silent silences the rest of the list: the host sees a timeout (or, for the fast reads,
  a packet cut short after the last servo that answered).
- Any instruction a servo hears feeds its Bus Watchdog.
- After REBOOT a servo hears nothing for BOOT_TIME_S of its own time (`servo.BOOT_TIME_S`).
- Servos that share an ID answer at the same time: the replies collide on the line
  (`protocol.collide`, a garbled packet) and, in a sync or bulk read, the servos after them
  never hear the reply they wait for and stay silent.
The chain only decides what is said; timing and injected faults belong to the port server.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from dexbot.errors import ConfigError
from dexbot.mockbus import protocol as p
from dexbot.mockbus.faults import FaultInjector
from dexbot.mockbus.servo import EmulatedServo

_READS = frozenset({
    p.INST_PING, p.INST_READ, p.INST_SYNC_READ, p.INST_FAST_SYNC_READ, p.INST_BULK_READ,
    p.INST_FAST_BULK_READ,
})
"""Instructions that only read: they leave no ID or baud rate change to take on."""


class Reply(NamedTuple):
    """Bytes one servo puts on the wire, after waiting `delay_s` behind the previous reply.

    A Fast Sync/Bulk Read reply is one packet: one Reply from its first servo, or, while a
    fault is armed (faults hit one servo's reply), one per servo's block, the blocks after the
    first marked `continues`."""

    servo_id: int
    data: bytes
    delay_s: float  # Return Delay Time before this reply starts [s]
    baud_bps: int  # the baud rate it is sent at [bps]
    continues: bool = False  # the next block of the packet the reply before began


class ServoChain:
    """The servos of one bus, answering instruction packets.

    Args:
        servos: the emulated servos.
        faults: the fault injector (silenced servos neither execute nor answer).
        clock: simulated time [s], for the Bus Watchdog.
    """

    def __init__(
        self, servos: list[EmulatedServo], faults: FaultInjector, clock: Callable[[], float]
    ) -> None:
        self.servos = list(servos)
        self.faults = faults
        self.clock = clock
        self.instructions_handled = 0
        self._booting = False  # whether a servo may still be starting after a REBOOT

    def by_id(self, servo_id: int) -> EmulatedServo:
        """The servo whose primary ID is `servo_id` (ConfigError naming the IDs that exist)."""
        for servo in self.servos:
            if servo.servo_id == servo_id:
                return servo
        raise ConfigError(
            f"No emulated servo has ID {servo_id}; IDs: {sorted(s.servo_id for s in self.servos)}"
        )

    def _listening(self, host_baud: int | None, now: float) -> list[EmulatedServo]:
        silenced = self.faults.silenced
        if not silenced and host_baud is not None and not self._booting:
            return [s for s in self.servos if s.baud_bps == host_baud]
        if self._booting:
            self._booting = any(s.booting(now) for s in self.servos)
        return [
            s
            for s in self.servos
            if s.servo_id not in silenced
            and (host_baud is None or s.baud_bps == host_baud)
            and not s.booting(now)
        ]

    def handle(
        self, packet: p.Instruction | p.CorruptPacket, host_baud: int | None
    ) -> list[Reply]:
        """Execute one packet; returns the replies in the order they go on the wire."""
        self.instructions_handled += 1
        now = self.clock()
        listening = self._listening(host_baud, now)
        if isinstance(packet, p.CorruptPacket):
            target = [s for s in listening if s.servo_id == packet.servo_id]
            return self._collided(
                [self._status(s, p.ERR_CRC) for s in target if s.status_return_level >= 2]
            )
        for servo in listening:
            servo.last_instruction_time = now
        try:
            if packet.servo_id == p.BROADCAST_ID:
                return self._broadcast(packet, listening)
            targets = [
                s for s in listening if packet.servo_id in (s.servo_id, s.shadow_id)
            ]
            replies = []
            for servo in targets:
                primary = servo.servo_id == packet.servo_id  # before a reset changes the ID
                reply = self._unicast(servo, packet)
                if reply is not None and primary:
                    replies.append(reply)
            return self._collided(replies)
        finally:
            if packet.instruction not in _READS:  # reads change no ID or baud rate
                for servo in listening:
                    if servo.pending_id is not None or servo.pending_baud is not None:
                        servo.apply_deferred()
            if packet.instruction == p.INST_REBOOT:  # (the only one that starts a boot)
                self._booting = self._booting or any(s.booting_until > now for s in listening)

    @staticmethod
    def _collided(replies: list[Reply]) -> list[Reply]:
        """Replies that go out at the same moment (servos sharing an ID) as the one garbled
        reply the line carries."""
        if len(replies) < 2:
            return replies
        first = replies[0]
        data = p.collide([r.data for r in replies])
        return [Reply(first.servo_id, data, min(r.delay_s for r in replies), first.baud_bps)]

    # -- helpers ---------------------------------------------------------------------------
    @staticmethod
    def _status(servo: EmulatedServo, error: int, params: bytes = b"") -> Reply:
        return Reply(
            servo.servo_id,
            p.status_packet(servo.servo_id, servo.status_error(error), params),
            servo.return_delay_s,
            servo.baud_bps,
        )

    def _unicast(self, servo: EmulatedServo, pkt: p.Instruction) -> Reply | None:
        inst, params = pkt.instruction, pkt.params
        level = servo.status_return_level
        if inst == p.INST_PING:
            return self._status(servo, p.ERR_NONE, servo.ping_params())
        if inst == p.INST_READ:
            if len(params) != 4:
                return self._status(servo, p.ERR_INSTRUCTION) if level >= 1 else None
            addr = int.from_bytes(params[0:2], "little")
            length = int.from_bytes(params[2:4], "little")
            error, data = servo.read(addr, length)
            return self._status(servo, error, data) if level >= 1 else None
        reply: Reply | None
        if inst in (p.INST_WRITE, p.INST_REG_WRITE):
            if len(params) < 3:
                error = p.ERR_INSTRUCTION
            else:
                addr = int.from_bytes(params[0:2], "little")
                op = servo.write if inst == p.INST_WRITE else servo.reg_write
                error = op(addr, params[2:])
            return self._status(servo, error) if level >= 2 else None
        if inst == p.INST_ACTION:
            error = servo.action()
            return self._status(servo, error) if level >= 2 else None
        if inst == p.INST_REBOOT:
            reply = self._status(servo, p.ERR_NONE) if level >= 2 else None
            servo.reboot()
            return reply
        if inst == p.INST_FACTORY_RESET:
            # The status goes out before the reset takes effect: old ID, delay and baud rate.
            old_id, delay, baud = servo.servo_id, servo.return_delay_s, servo.baud_bps
            option = params[0] if len(params) == 1 else -1
            error = servo.factory_reset(option) if option >= 0 else p.ERR_INSTRUCTION
            status = p.status_packet(old_id, servo.status_error(error))
            return Reply(old_id, status, delay, baud) if level >= 2 else None
        if inst == p.INST_CLEAR:
            if params[:1] == b"\x01" and params[1:] == b"\x44\x58\x4c\x22":
                error = servo.clear_multi_turn()
            else:
                error = p.ERR_DATA_RANGE
            return self._status(servo, error) if level >= 2 else None
        # Unknown instruction, or a broadcast-only one sent to one ID.
        return self._status(servo, p.ERR_INSTRUCTION) if level >= 2 else None

    def _broadcast(self, pkt: p.Instruction, listening: list[EmulatedServo]) -> list[Reply]:
        inst, params = pkt.instruction, pkt.params
        if inst == p.INST_PING:
            by_id: dict[int, list[Reply]] = {}
            for s in sorted(listening, key=lambda s: s.servo_id):
                by_id.setdefault(s.servo_id, []).append(
                    self._status(s, p.ERR_NONE, s.ping_params())
                )
            return [reply for same in by_id.values() for reply in self._collided(same)]
        if inst in (p.INST_SYNC_READ, p.INST_FAST_SYNC_READ):
            if len(params) < 5:
                return []
            addr = int.from_bytes(params[0:2], "little")
            length = int.from_bytes(params[2:4], "little")
            requests = [(sid, addr, length) for sid in params[4:]]
            return self._group_read(requests, listening, fast=inst == p.INST_FAST_SYNC_READ)
        if inst in (p.INST_BULK_READ, p.INST_FAST_BULK_READ):
            if len(params) < 5 or len(params) % 5:
                return []
            requests = [
                (
                    params[k],
                    int.from_bytes(params[k + 1 : k + 3], "little"),
                    int.from_bytes(params[k + 3 : k + 5], "little"),
                )
                for k in range(0, len(params), 5)
            ]
            return self._group_read(requests, listening, fast=inst == p.INST_FAST_BULK_READ)
        if inst == p.INST_SYNC_WRITE:
            if len(params) < 4:
                return []
            addr = int.from_bytes(params[0:2], "little")
            length = int.from_bytes(params[2:4], "little")
            block = 1 + length
            body = params[4:]
            if length < 1 or len(body) % block:
                return []
            targets = self._targets(listening)
            for k in range(0, len(body), block):
                for servo in targets.get(body[k], ()):
                    servo.write(addr, body[k + 1 : k + block])
            return []
        if inst == p.INST_BULK_WRITE:
            targets = self._targets(listening)
            k = 0
            while k + 5 <= len(params):
                sid = params[k]
                addr = int.from_bytes(params[k + 1 : k + 3], "little")
                length = int.from_bytes(params[k + 3 : k + 5], "little")
                for servo in targets.get(sid, ()):
                    servo.write(addr, params[k + 5 : k + 5 + length])
                k += 5 + length
            return []
        for servo in listening:
            if inst == p.INST_WRITE and len(params) >= 3:
                servo.write(int.from_bytes(params[0:2], "little"), params[2:])
            elif inst == p.INST_REG_WRITE and len(params) >= 3:
                servo.reg_write(int.from_bytes(params[0:2], "little"), params[2:])
            elif inst == p.INST_ACTION:
                servo.action()
            elif inst == p.INST_REBOOT:
                servo.reboot()
            elif inst == p.INST_FACTORY_RESET and params[:1] in (b"\x01", b"\x02"):
                # Broadcast "reset all" (0xFF) is ignored by firmware >= 42 (e-manual).
                servo.factory_reset(params[0])
            elif inst == p.INST_CLEAR and params == b"\x01\x44\x58\x4c\x22":
                servo.clear_multi_turn()
        return []

    @staticmethod
    def _targets(listening: list[EmulatedServo]) -> dict[int, list[EmulatedServo]]:
        """Servos by the IDs they execute (primary and Secondary ID)."""
        out: dict[int, list[EmulatedServo]] = {}
        for servo in listening:
            out.setdefault(servo.servo_id, []).append(servo)
            if servo.shadow_id <= p.MAX_ID and servo.shadow_id != servo.servo_id:
                out.setdefault(servo.shadow_id, []).append(servo)
        return out

    def _group_read(
        self,
        requests: list[tuple[int, int, int]],
        listening: list[EmulatedServo],
        fast: bool,
    ) -> list[Reply]:
        by_id: dict[int, list[EmulatedServo]] = {}
        for s in listening:
            by_id.setdefault(s.servo_id, []).append(s)
        answered: list[tuple[EmulatedServo, int, bytes]] = []
        others: list[tuple[EmulatedServo, int, bytes]] = []  # those sharing the last one's ID
        for sid, addr, length in requests:
            servos = by_id.get(sid)
            if servos is None or servos[0].status_return_level < 1:
                break  # the rest of the list waits for this servo's reply forever
            for k, servo in enumerate(servos):
                error, data = servo.read(addr, length)
                if fast and error:
                    data = bytes(length)
                (answered if k == 0 else others).append((servo, error, data))
            if others:
                break  # a collision: the next servo never hears the reply it waits for
        if not answered:
            return []
        if not fast:
            replies = [self._status(s, error, data) for s, error, data in answered]
            if others:
                last = replies.pop()
                replies += self._collided([last] + [self._status(*o) for o in others])
            return replies
        declared = 1 + sum(length + 4 for _, _, length in requests)
        blocks = [(s.status_error(error), s.servo_id, data) for s, error, data in answered]
        first = answered[0][0]
        baud = first.baud_bps
        if others:  # the last block as the line carries it from every servo with that ID
            parts = p.fast_status_parts(blocks, declared_length=declared)
            variants = [parts[-1]] + [
                p.fast_status_parts(
                    [*blocks[:-1], (s.status_error(error), s.servo_id, data)],
                    declared_length=declared,
                )[-1]
                for s, error, data in others
            ]
            parts[-1] = p.collide(variants)
            return [
                Reply(s.servo_id, part, first.return_delay_s if k == 0 else 0.0, s.baud_bps,
                      k > 0)
                for k, ((s, _, _), part) in enumerate(zip(answered, parts, strict=True))
            ]
        if not self.faults.armed and all(s.baud_bps == baud for s, _, _ in answered):
            # No fault to apply to one servo's block: the packet as one reply, the same bytes
            # at the same time as its blocks back to back.
            packet = p.fast_status_packet(blocks, declared_length=declared)
            return [Reply(first.servo_id, packet, first.return_delay_s, baud)]
        parts = p.fast_status_parts(blocks, declared_length=declared)
        return [
            Reply(s.servo_id, part, first.return_delay_s if k == 0 else 0.0, s.baud_bps, k > 0)
            for k, ((s, _, _), part) in enumerate(zip(answered, parts, strict=True))
        ]
