"""The live bridge: targets streamed by another program through the driver's safety layer.

One concept per module:
    messages   the versioned messages (Target in; State and End out), strict decoding
    transport  the ZeroMQ sockets: a latest-target mailbox, a publisher that never blocks
    follow     live targets → one reference per cycle (checks, ramps, interpolation, staleness)
    client     `BridgeClient`, for programs that stream targets (and the demo client)
"""
