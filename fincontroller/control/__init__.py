"""The pure control core: the paper's equations, no I/O, no clock, no globals.

Everything here works in SI units (rad, rad/s, s, A). The harnesses (offline simulation,
real-time HIL, the daemon) all drive the same objects through :class:`FinServo`.
"""
