"""Airframe TOML validation: bad files give clear errors naming the key."""

from pathlib import Path

import numpy as np
import pytest

from sitl.airframe import AirframeError, load_airframe, resolve_airframe_path

BASE = Path(resolve_airframe_path("quad_x_450")).read_text(encoding="utf-8")


def _write(tmp_path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_default_airframes_load():
    af = load_airframe()
    assert af.n_rotors == 4 and af.mass_kg == 1.2
    assert af.inertia_kg_m2[0, 2] == -0.0002  # Θ13 ≠ 0 (seed 000 Eq. 1)
    plus = load_airframe("quad_plus")
    np.testing.assert_allclose(plus.rotor_positions_frd_m[:, :2], [[0.225, 0], [0, -0.225], [-0.225, 0], [0, 0.225]])


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("mass_kg = 1.2", "mass_kg = 1.2\ncolour = 'red'", "body.colour"),
        ("[ground]", "[ground]\nbounciness = 0.3", "ground.bounciness"),
        ("name = \"quad_x_450\"", "", "name"),
        ("mass_kg = 1.2", "", "body.mass_kg"),
        ("mass_kg = 1.2", "mass_kg = -1.2", "body.mass_kg"),
        ("[[0.0110, 0.0, -0.0002], [0.0, 0.0115, 0.0], [-0.0002, 0.0, 0.0210]]",
         "[[0.0110, 0.001, -0.0002], [0.0, 0.0115, 0.0], [-0.0002, 0.0, 0.0210]]", "body.inertia_kg_m2"),
        ("[[0.0110, 0.0, -0.0002], [0.0, 0.0115, 0.0], [-0.0002, 0.0, 0.0210]]",
         "[[0.0110, 0.0, 0.02], [0.0, 0.0115, 0.0], [0.02, 0.0, 0.0210]]", "body.inertia_kg_m2"),
        ("poly = [-5.925684312531409e-09, 3.279749710310608e-05, -0.042490155521848795, 15.26851614276612]",
         "poly = [0.0, -1e-5, 0.03, -30.0]", "motor.poly"),
        ("mass_kg = 1.2", "mass_kg = 4.0", "body.mass_kg"),
    ],
)
def test_bad_airframe_names_the_key(tmp_path, old, new, key):
    assert old in BASE
    path = _write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(AirframeError) as exc:
        load_airframe(path)
    msg = str(exc.value)
    assert f"'{key}'" in msg, msg
    assert str(path) in msg


def test_reasons_are_specific(tmp_path):
    cases = {
        "mass_kg = -1.2": "> 0",
        "mass_kg = 4.0": "hover needs",
    }
    for new, reason in cases.items():
        with pytest.raises(AirframeError, match=reason):
            load_airframe(_write(tmp_path, BASE.replace("mass_kg = 1.2", new, 1)))
    not_pd = BASE.replace("[[0.0110, 0.0, -0.0002], [0.0, 0.0115, 0.0], [-0.0002, 0.0, 0.0210]]",
                          "[[0.0110, 0.0, 0.02], [0.0, 0.0115, 0.0], [0.02, 0.0, 0.0210]]")
    with pytest.raises(AirframeError, match="positive definite"):
        load_airframe(_write(tmp_path, not_pd))
    asym = BASE.replace("[[0.0110, 0.0, -0.0002]", "[[0.0110, 0.001, -0.0002]")
    with pytest.raises(AirframeError, match="symmetric"):
        load_airframe(_write(tmp_path, asym))
    bad_poly = BASE.replace(
        "poly = [-5.925684312531409e-09, 3.279749710310608e-05, -0.042490155521848795, 15.26851614276612]",
        "poly = [0.0, -1e-5, 0.03, -30.0]")
    with pytest.raises(AirframeError, match="not monotonic"):
        load_airframe(_write(tmp_path, bad_poly))
    with pytest.raises(AirframeError, match="not valid TOML"):
        load_airframe(_write(tmp_path, BASE + "\n[[[broken"))
