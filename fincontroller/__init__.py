"""fincontroller: ESO-based MPC controller service for a fin stabilizer EHSS."""

__version__ = "0.1.0"
