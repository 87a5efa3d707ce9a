"""Is a plan physically plausible? It is executed by the driver against the simulated hand.

    validate         `validate(...)`: the plan through the driver's `Player` to the simulated hand
    execution        the simulated hand it drives: the lock-step mock bus, or the servo model
                     in-process
    recording        what is sampled each cycle, and the result made of the samples
    result           `ValidationResult`: the object's errors, slip, tracking, currents
    plan_reference   what the plan says the hand and object should do, for comparison
"""
