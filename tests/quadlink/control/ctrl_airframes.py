"""Airframes the control tests share: the X quad, the "+" quad and an asymmetric hexarotor."""

from __future__ import annotations

import math

from sitl.airframe import Airframe, airframe_from_dict, load_airframe

AF_X = load_airframe("quad_x_450")
AF_PLUS = load_airframe("quad_plus")


def hexa() -> Airframe:
    """A hexarotor with the X quad's motor, one rotor 10 % weaker (non-uniform thrust scales)."""
    rotors = []
    for i in range(6):
        a = math.radians(30 + 60 * i)
        rotors.append({"position_frd_m": [0.25 * math.cos(a), 0.25 * math.sin(a), 0.0],
                       "spin": "ccw" if i % 2 == 0 else "cw", "thrust_scale": 1.0 if i != 2 else 0.9})
    return airframe_from_dict({"name": "hexa", "body": {"mass_kg": 1.5, "inertia_kg_m2": [0.02, 0.02, 0.035]},
                               "motor": dict(AF_X.motor.to_dict()), "rotor": rotors})


AF_HEXA = hexa()
