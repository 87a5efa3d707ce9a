"""The safety-checked driver: stream planned or live targets to a hand's servos over a `Bus`.

One concept per module:
    trajectory_check  the plan against the hand: validation report, hand check, reading a plan
    limiter     the command limiter (every cycle) and the check of a stream known in advance
    monitor     the read-back checks
    comm_budget the communication error budget
    safety      the four above gathered under one name
    torque      torque realisation per operating mode, and stiffness calibration
    source      where targets come from: `TargetSource`, `TrajectorySource` (the seam)
    resample    resampling a plan at the stream rate, minimum-jerk ramps
    clock       wall and simulated clocks, fixed-rate deadlines, the deadline-miss budget
    settings    `PlaybackConfig` and the end actions (Enums)
    result      `PlaybackResult`: the outcome behind the summary, the log's end and the exit status
    playback    `Player`: the cycle, the rate probe, ramps, signals and the safe end
    log         the cycle log (written as it goes), `RunStats` and its summary
    interrupts  SIGINT, SIGTERM and SIGHUP: raised before any port, deferred during playback
    session     a plan file played on a port or `--sim` (what `dexbot play` does, as an API)

The buses themselves are in `dexbot.bus`. Import from the modules; this package imports nothing.
"""
