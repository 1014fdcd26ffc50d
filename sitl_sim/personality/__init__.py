"""Autopilot personalities of the emulator: ``quad-sitl run --autopilot generic|ardupilot|px4``.

``generic`` is the emulator's own protocol (:mod:`sitl_sim.vehicle`,
:mod:`sitl_sim.mavlink`, unchanged). ``ardupilot`` and ``px4`` put an
autopilot's mode logic (:mod:`sitl_sim.personality.ardupilot`,
:mod:`sitl_sim.personality.px4`, on the shared :mod:`sitl_sim.personality.autopilot`)
around the same simulated vehicle and speak that stack's MAVLink: heartbeat,
mode numbers (:mod:`rotorlink.stacks`), takeoff, setpoints, ESC
telemetry (:mod:`sitl_sim.personality.esc`), outputs in PWM. All sans-I/O.
"""
