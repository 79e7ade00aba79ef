"""hil: the nonlinear fin EHSS plant, offline simulation, scenarios, metrics and CAN node.

Knows nothing of the controller's internals: it drives a FinServo through ``tick()``
offline, or talks to the daemon over CAN.
"""
