"""A Protocol 2.0 Dynamixel chain on a pseudo-terminal, backed by MuJoCo physics.

    bus          `MockBus`: the entry point (a chain, its physics and its pty server)
    protocol     packets, CRC and byte stuffing
    registers    the control-table layout as data (`registers.yaml`, addresses from the SDK)
    table        one servo's control table: its bytes, decoded values and READ
    access       access plans: which bytes a READ returns, which items a WRITE stores
    rules        which WRITEs the firmware refuses, with which status error
    present      present values of a bank of servos, as register values
    command      a servo's registers as the servo model's command
    servo        one servo's firmware: WRITE, REBOOT, FACTORY RESET, CLEAR, protection, watchdog
    chain        the servos on one bus, answering instructions
    faults       fault injection (drop, corrupt, delay, silence, hardware error, close)
    pty_server   the pseudo-terminal and its thread
    process      `dexbot mockbus` as a child process (`dexbot play --sim`)
    testing      an in-process, lock-stepped mock bus for tests

The servo model and the physics it drives are in `dexbot.sim` (`servo_model`, `physics`).
Import from the modules; this package imports nothing.
"""
