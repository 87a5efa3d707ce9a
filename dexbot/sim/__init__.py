"""MuJoCo simulation of a hand and its task: below both the mock bus and validation.

    scene          scene composition with `MjSpec`: the hand's URDF, a table, task objects
    task_scene     a task's object and base pose as scene pieces
    task_physics   a task as physics: friction, table, spring, external wrenches, monitoring
    servo_command  the servo model's inputs: the command in SI units, the motor constants
    servo_model    the Dynamixel servo model (profile, control loops, motor, protection)
    physics        MuJoCo stepping of the hand under its servos, lock-stepped or in real time
"""
