"""Set-up of `SdkBus`: open, ping and check every servo's model, configure (EEPROM only where
it differs), map the indirect addresses, arm the Bus Watchdog, read every configured register
back, and a first read through the cycle's read path. The top layer of `SdkBus` below the bus."""

from __future__ import annotations

import time

import numpy as np
from dynamixel_sdk import COMM_SUCCESS

from dexbot.bus.base import BusInfo
from dexbot.bus.sdk_cycle import SdkCycle
from dexbot.bus.sdk_layout import INDIRECT_READ_DTYPE, READ_ITEMS
from dexbot.bus.sdk_registers import EEPROM_ITEMS
from dexbot.errors import BusError, BusTimeoutError, ConfigError, PortError, ServoRefusedError
from dexbot.servo import servo_spec
from dexbot.servo.facts import describe_hardware_error


class SdkSetUp(SdkCycle):
    """The set-up layer of `SdkBus`."""

    def open_port(self) -> None:
        """Lock and open the port, nothing sent yet (`connect` does it if not done): so that
        several hands' ports are all known to open before any hand is configured
        (`dexbot.bus.multi_bus.MultiBus.connect`)."""
        if self.port is None:
            self._open()

    def connect(self) -> BusInfo:
        self.open_port()
        self.checkpoint("connect")
        self._set_latency()
        self._ping_all()
        self._configure()
        self._check_read_path()
        self._info = self._make_info()
        self._notes_given = len(self._notes)
        return self._info

    def _ping_all(self) -> None:
        """Ping every servo, check its model number, read its Firmware Version(6); then take
        each servo's control table for its (model, firmware) (`_use_firmware`)."""
        problems = []
        firmware: list[int] = []
        for servo in self.hand.servos:
            self.checkpoint("connect")
            sid = servo.servo_id
            last = ""
            model = None
            for _ in range(self.config.ping_attempts):
                number, result, _error = self._call(f"ping ID {sid}", self.ph.ping, self.port, sid)
                if result == COMM_SUCCESS:
                    model = int(number)
                    break
                last = self.ph.getTxRxResult(result)
            if model is None:
                problems.append(
                    f"servo ID {sid} (joint {servo.joint!r}) did not answer "
                    f"{self.config.ping_attempts} pings ({last})"
                )
                continue
            if model != servo.spec.model_number:
                try:
                    found = servo_spec(model).name
                except ConfigError:
                    found = "unknown to dexbot"
                problems.append(
                    f"servo ID {sid} (joint {servo.joint!r}) is model {model} ({found}); the "
                    f"servo map expects {servo.spec.name} ({servo.spec.model_number})"
                )
                continue
            firmware.append(self._read_reg(sid, "Firmware Version"))
        if problems:
            err_cls = BusTimeoutError if all("did not answer" in p for p in problems) else BusError
            raise err_cls(f"{self.config.port} at {self.baud} bps: " + "; ".join(problems))
        self._use_firmware(firmware)

    def _use_firmware(self, firmware: list[int]) -> None:
        """The layout of the control tables of the servos' firmware (e.g. X330 firmware 52 and
        later: Indirect Data at 208, not 224), where they differ from the defaults assumed
        before connect; said in the notes."""
        self.firmware = firmware
        table = self._common_table(firmware)
        if table.file_name == self.table.file_name and not self._indirect_apart:
            return
        self.table = table
        self.layout = "indirect" if self.config.indirect else "direct"
        self._setup_layout()
        self._notes.append(
            f"Firmware Version {sorted(set(firmware))}: control table {table.file_name}, "
            f"{self.layout} layout (write at {self.write_address}, read at {self.read_address})"
        )

    def _configure(self) -> None:
        """Write `settings` (EEPROM only where it differs), map the indirect addresses, arm the
        Bus Watchdog; then read every configured register back (`_verify_settings`)."""
        cfg = self.config
        eeprom_changes: dict[str, list[int]] = {}
        for servo, wanted in zip(self.hand.servos, self.settings, strict=True):
            self.checkpoint("configure")
            sid = servo.servo_id
            self._status_return_level(sid)
            self._write_reg(sid, "Torque Enable", 0)
            self._write_reg(sid, "Bus Watchdog", 0)
            changed = []
            for name, value, signed in wanted:
                if name == "Bus Watchdog":
                    continue  # armed last, after the indirect addresses
                if name in EEPROM_ITEMS:
                    if self._ensure(sid, name, value, signed):
                        changed.append(f"{name}={value}")
                else:
                    self._write_reg(sid, name, value)
            if changed:
                eeprom_changes.setdefault(", ".join(changed), []).append(sid)
            hw = self._read_reg(sid, "Hardware Error Status")
            if hw:
                raise BusError(
                    f"servo ID {sid} (joint {servo.joint!r}) reports hardware error 0x{hw:02x} "
                    f"({describe_hardware_error(hw)}) before any motion; find the cause, then "
                    "reboot it (power cycle)"
                )
        if eeprom_changes:
            sids = sorted({sid for ids in eeprom_changes.values() for sid in ids})
            names = sorted({c.split("=")[0] for ch in eeprom_changes for c in ch.split(", ")})
            self._notes.append(
                f"EEPROM written on servo ID(s) {sids} (it differed from the servo map): "
                + ", ".join(names)
            )
        if self.layout == "indirect":
            self._map_indirect()
        if cfg.watchdog_ms:
            units = self._watchdog_units()
            for sid in self.ids:
                self.checkpoint("configure")
                self._write_reg(sid, "Bus Watchdog", units)
        else:
            self._notes.append(
                "Bus Watchdog disabled (--watchdog-ms 0): servos keep their last "
                "goal if the host dies"
            )
        self._verify_settings()

    def _verify_settings(self) -> None:
        """Read back every configured register of every servo; BusError listing each one that
        does not hold what was written (so the torque model's gains are the servos' gains)."""
        wrong = []
        for servo, wanted in zip(self.hand.servos, self.settings, strict=True):
            self.checkpoint("configure")
            for name, value, signed in wanted:
                found = self._read_reg(servo.servo_id, name, signed)
                if found != value:
                    wrong.append(f"servo ID {servo.servo_id}: {name} reads {found}, wrote {value}")
        if wrong:
            raise BusError(
                "configuration not kept (read back after configuring): " + "; ".join(wrong)
            )

    def _status_return_level(self, sid: int) -> None:
        """Status Return Level 2 (a status for every instruction), verified.

        Written without waiting (a servo at level 0 or 1 does not answer writes); a servo that
        does answer puts its status on the wire a little later, so the input is drained before
        the read-back, else that status would be taken for the next reply.
        """
        srl = self.table["Status Return Level"]
        port = self._port()
        self._call("status return level", self.ph.write1ByteTxOnly, port, sid, srl.address, 2)
        time.sleep(0.005 + 2 * self.wire_time())
        self._call("drain", port.clearPort)  # a late status left is skipped by _read_bytes
        found = self._read_reg(sid, "Status Return Level")
        if found != 2:
            raise BusError(f"servo ID {sid}: Status Return Level reads {found}; expected 2")

    def _map_indirect(self) -> None:
        """Point the indirect addresses at the goal and present registers; verify."""
        t = self.table
        write_addrs = []
        for name, size in self.write_items:
            write_addrs += [t[name].address + k for k in range(size)]
        read_addrs = []
        for name, size in READ_ITEMS:
            read_addrs += [t[name].address + k for k in range(size)]
        plan = [
            (t["Indirect Address Write"].address, write_addrs),
            (t["Indirect Address Read"].address, read_addrs),
        ]
        for sid in self.ids:
            self.checkpoint("configure")
            try:
                for base, addrs in plan:
                    data = b"".join(int(a).to_bytes(2, "little") for a in addrs)
                    what = f"servo ID {sid}: indirect addresses at {base}"
                    found = self._read_bytes(sid, base, len(data), what)
                    if found != data:
                        self._write_bytes(sid, base, data, what)
                        found = self._read_bytes(sid, base, len(data), what)
                        if found != data:
                            raise ServoRefusedError(
                                f"{what}: read back {found.hex()} after writing {data.hex()}"
                            )
                # The data path: the indirect position mirrors Present Position.
                direct = self._read_reg(sid, "Present Position", signed=True)
                what = f"servo ID {sid}: indirect read block"
                raw = self._read_bytes(sid, self.read_address, self.read_length, what)
                block = np.frombuffer(raw, dtype=INDIRECT_READ_DTYPE)[0]
                if abs(int(block["pos"]) - direct) > 8:
                    raise ServoRefusedError(
                        f"{what}: position {int(block['pos'])} does not mirror Present Position "
                        f"{direct}"
                    )
            except ServoRefusedError as exc:  # not a lost or garbled reply: those propagate
                self._notes.append(f"indirect addressing refused ({exc}); using the direct layout")
                self.layout = "direct"
                self._setup_layout()
                return

    def _check_read_path(self) -> None:
        """A first read; if fast sync read fails `fast_fallback_after` times in a row, the same
        fallback as during a run (`_fast_failed`): sync read, or an error naming both."""
        if not self.fast:
            self.read()
            return
        for _ in range(max(1, self.config.fast_fallback_after)):
            try:
                self._read_fields()
                return
            except PortError:
                raise
            except BusError:
                if not self.fast:  # switched to sync read and that failed too
                    raise
                continue
