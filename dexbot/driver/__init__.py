"""The safety-checked driver: stream a planned trajectory to a hand's servos over a `Bus`.

One concept per module:
    safety      trajectory validation report, hand check, command limiter, read-back checks,
                error budget
    torque      torque realisation per operating mode, and stiffness calibration
    playback    `Player`: resampling, ramps, the fixed-rate loop, signals and the safe end
    log         the cycle log (written as it goes), `RunStats` and its summary
    interrupts  SIGINT, SIGTERM and SIGHUP: raised before any port, deferred during playback
    session     a plan file played on a port or `--sim` (what `dexbot play` does, as an API)

The buses themselves are in `dexbot.bus`. Import from the modules; this package imports nothing.
"""
