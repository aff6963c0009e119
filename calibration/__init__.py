"""calibration: thrust-stand logs in, motor models out (issue #5).

Identifies the ESC + motor Hammerstein model of seed 000 §1.3 (``sitl.motors.MotorModel``: cubic static
curve, first-order lag a0 = 1, b0 = 1 - a1, torque M = γ·F) from logged ESC command and load-cell data.

- ``readers``: Tyto/RCbenchmark CSV, plain CSV, quadlink's own MCAP -> ``ThrustRecord`` (SI units)
- ``units``: every unit conversion of this package (gf/kgf/lbf, DShot/percent -> µs)
- ``fit``: plateaus, step analysis, output-error least squares -> ``Identification``
- ``validate``: NRMSE/R² on fit and held-out parts, per-plateau steady-state errors
- ``export``: JSON report, ``motor.toml``, PX4/ArduPilot parameters, hover command
- ``excitation``: test plans; ``simulate``: the model and the simulated stand; ``align``: clock alignment
  of an external stand log to a command log (real runs over MAVLink: ``quadlink thrust-stand run --connect``)
- ``plot``: the ``identify --plot`` figure

Depends on ``sitl`` only (never on ``quadlink``).
"""
