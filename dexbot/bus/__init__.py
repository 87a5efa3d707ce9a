"""The narrow `Bus` interface to a hand's servos and its implementations, side by side.

    base              `Bus`, and its SI data classes `Command`, `Feedback`, `BusInfo`, `TorqueMode`
    guard             `CommandGuard`: the last, stateless limit check of every implementation
    codec             SI ↔ register values at the bus edge (rounding inwards at the limits)
    sdk_bus           `SdkBus`: dynamixel-sdk on a serial port (the real hand, or a mock bus),
                      built in layers: sdk_port (settings, exclusive open, latency, SDK calls) →
                      sdk_layout (what one cycle's packets cover, line time) → sdk_registers
                      (configured values and their ranges, checked register access) →
                      sdk_cycle (write, fast read, the fallback, decoding; the packets prepared
                      once in sdk_packets) → sdk_setup (ping, configure, read back)
    fake_bus          `FakeBus`: a logic fake for tests
    servo_model_bus   `ServoModelBus`: the simulated servo model in-process (no packets)
    stepped_bus       `SteppedBus`: a lock-step clock around any bus

Import from the modules; this package imports nothing, so `dexbot.bus.base` stays light.
"""
