"""LQR on the reduced model (seed 000 Eq. 2): model, Riccati gains, poles, integral action, anti-windup."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_are, solve_discrete_are

from quadlink.control import Lqr, load_config, make_controller
from quadlink.control.reduced_model import (
    IP,
    IPSI,
    IR,
    IVZ,
    IZ,
    augment_actuator_lag,
    augment_integrators,
    augment_integrators_discrete,
    reduced_model,
    zoh,
)
from quadlink.samples import Setpoint, StateEstimate, Wrench
from sitl.airframe import load_airframe
from sitl.config import ConfigError

AF = load_airframe("quad_x_450")


def test_reduced_model_is_eq2_in_ned_with_full_inertia():
    """8 states (the seed prints 6), B = -1/m on ż (NED, thrust along -z_b), J⁻¹ with Θ13 on the rates."""
    m = reduced_model(AF)
    assert m.A.shape == (8, 8) and m.B.shape == (8, 4)
    np.testing.assert_array_equal(m.A[:4, 4:], np.eye(4))
    assert np.count_nonzero(m.A) == 4
    assert m.B[IVZ, 0] == pytest.approx(-1.0 / AF.mass_kg)
    Jinv = np.linalg.inv(AF.inertia_kg_m2)
    np.testing.assert_allclose(m.B[IP:IR + 1, 1:], Jinv)
    assert m.B[IP, 3] != 0.0 and m.B[IR, 1] != 0.0  # Θ13 couples roll and yaw
    # a positive thrust deviation accelerates up (pd decreases)
    assert (m.B @ np.array([1.0, 0, 0, 0]))[IVZ] < 0


def test_zoh_matches_matrix_exponential_series():
    m = reduced_model(AF)
    dt = 0.004
    Ad, Bd = zoh(m.A, m.B, dt)
    # A is nilpotent (A² = 0): Ad = I + A·dt, Bd = (I·dt + A·dt²/2)·B
    np.testing.assert_allclose(Ad, np.eye(8) + m.A * dt, atol=1e-15)
    np.testing.assert_allclose(Bd, (np.eye(8) * dt + m.A * dt**2 / 2) @ m.B, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Ad, expm(m.A * dt), atol=1e-14)


def _design_plant(lag: bool):
    m = reduced_model(AF)
    if not lag:
        return m.A, m.B
    tau = 0.5 * (AF.motor.time_constant_s + AF.motor.time_constant_down_effective_s)
    return augment_actuator_lag(m.A, m.B, tau)


@pytest.mark.parametrize("lag", [True, False])
def test_discrete_gains_equal_scipy_riccati(lag):
    ctrl = Lqr(AF, config={"lqr": {"actuator_lag": lag}}, rate_hz=250.0)
    Ad, Bd = zoh(*_design_plant(lag), 1 / 250.0)
    A, B = augment_integrators_discrete(Ad, Bd, 1 / 250.0)
    Q, R = ctrl.Q, ctrl.R
    assert Q.shape == A.shape
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(ctrl.K, K, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("lag", [True, False])
def test_continuous_gains_equal_scipy_riccati(lag):
    ctrl = Lqr(AF, config={"lqr": {"discrete": False, "actuator_lag": lag}}, rate_hz=500.0)
    A, B = augment_integrators(*_design_plant(lag))
    P = solve_continuous_are(A, B, ctrl.Q, ctrl.R)
    np.testing.assert_allclose(ctrl.K, np.linalg.solve(ctrl.R, B.T @ P), rtol=1e-6, atol=1e-9)
    g = ctrl.gains()
    assert g["discrete"] is False and g["max_real_pole_s"] < 0


def test_actuator_lag_model():
    m = reduced_model(AF)
    A, B = augment_actuator_lag(m.A, m.B, 0.02)
    assert A.shape == (12, 12) and B.shape == (12, 4)
    np.testing.assert_array_equal(A[:8, 8:], m.B)  # the plant sees the lagged input
    np.testing.assert_allclose(np.diag(A[8:, 8:]), -50.0)
    np.testing.assert_allclose(B[8:], np.eye(4) * 50.0)
    ctrl = Lqr(AF)
    assert ctrl.actuator_tau_s == pytest.approx(0.021)
    assert ctrl.state_names()[8:12] == ("act_thrust", "act_tau_x", "act_tau_y", "act_tau_z")
    # the lag state follows the commands exactly as the ZOH model: w[k+1] = a·w[k] + (1 - a)·u[k]
    est = StateEstimate(time_s=0.0, euler_rad=np.array([0.05, 0, 0]), rates_frd_rad_s=np.zeros(3), pd_m=-1.0,
                        vd_m_s=0.0)
    w = ctrl.update(est, Setpoint(0.0, pd_m=-1.0))
    a = math.exp(-ctrl.dt_s / ctrl.actuator_tau_s)
    assert ctrl.actuator_states[1] == pytest.approx((1 - a) * w.torque_frd_nm[0])
    assert Lqr(AF, config={"lqr": {"actuator_lag": False}}).actuator_states.size == 0


def test_bryson_weights_from_config_and_airframe():
    cfg = load_config()
    ctrl = Lqr(AF)
    Q, R = ctrl.weights()
    assert Q[IZ, IZ] == pytest.approx(1.0 / cfg.lqr.max_height_m**2)
    assert Q[1, 1] == pytest.approx(1.0 / math.radians(cfg.lqr.max_angle_deg) ** 2)
    u_max = ctrl.authority * np.array([cfg.lqr.thrust_fraction] + [cfg.lqr.torque_fraction] * 3)
    np.testing.assert_allclose(np.diag(R), 1.0 / u_max**2)
    # authority: the hover thrust margin down to idle and the roll torque of the X frame
    lo = float(AF.motor.static_thrust_n(AF.motor.spin_threshold_us))
    f_h = AF.hover_thrust_per_rotor_n
    assert ctrl.authority[0] == pytest.approx(4 * min(f_h - lo, AF.motor.max_thrust_n - f_h))
    assert ctrl.authority[1] == pytest.approx(4 * 0.159 * min(f_h - lo, AF.motor.max_thrust_n - f_h))


@pytest.mark.parametrize("name", ["lqr", "pd", "pid"])
@pytest.mark.parametrize("rate_hz", [250.0, 500.0])
def test_closed_loop_poles_stable(name, rate_hz):
    ctrl = make_controller(name, AF, rate_hz=rate_hz)
    ps, pz = ctrl.poles()
    assert np.all(ps.real < 0)
    assert np.all(np.abs(pz) < 1)
    g = ctrl.gains()
    assert g["max_abs_pole_z"] < 1 and g["max_real_pole_s"] < 0
    assert len(g["poles_z"]) == len(g["states"]) == np.asarray(g["K"]).shape[1]


def test_gains_use_nominal_mass_only():
    heavy = AF.with_mass(AF.mass_kg * 1.2)
    a, b = Lqr(AF), Lqr(heavy)
    assert a.hover_thrust_n == pytest.approx(AF.mass_kg * AF.gravity_m_s2)
    assert not np.allclose(a.K, b.K)


def test_unknown_config_key_is_an_error():
    with pytest.raises(ConfigError, match="controller.lqr.max_hight_m"):
        make_controller("lqr", AF, config={"lqr": {"max_hight_m": 0.1}})
    with pytest.raises(ConfigError, match="controller.foo"):
        make_controller("lqr", AF, config={"foo": {}})
    with pytest.raises(ConfigError, match="must be > 0"):
        make_controller("lqr", AF, config={"lqr": {"max_height_m": -1.0}})
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("mpc", AF)


# ------------------------------------------------------------------ closed loop on the reduced model
def _est(t, x):
    return StateEstimate(time_s=t, euler_rad=x[1:4].copy(), rates_frd_rad_s=x[5:8].copy(), pd_m=float(x[0]),
                         vd_m_s=float(x[4]))


def fly_reduced(ctrl, sp, duration_s, mass_kg, thrust_gain=1.0, torque_gain=1.0, yaw_dist_nm=0.0,
                x0=None, physics_hz=1000.0):
    """Nonlinear reduced model: z̈ = g - k_T·T·cosφ·cosθ/m, ω̇ = J⁻¹(k_τ·τ + d) (rates ≈ Euler rates near hover)."""
    g = AF.gravity_m_s2
    Jinv = np.linalg.inv(AF.inertia_kg_m2)
    x = np.zeros(8) if x0 is None else np.array(x0, dtype=float)
    n_sub = int(round(physics_hz / ctrl.rate_hz))
    dt = 1.0 / physics_hz
    out = []
    for k in range(int(round(duration_s * ctrl.rate_hz))):
        t = k / ctrl.rate_hz
        w = ctrl.update(_est(t, x), sp(t) if callable(sp) else sp)
        tau = torque_gain * np.asarray(w.torque_frd_nm) + np.array([0.0, 0.0, yaw_dist_nm])
        for _ in range(n_sub):
            acc = np.empty(8)
            acc[:4] = x[4:]
            acc[4] = g - thrust_gain * w.thrust_n * math.cos(x[1]) * math.cos(x[2]) / mass_kg
            acc[5:] = Jinv @ tau
            x = x + dt * acc
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize("name", ["lqr", "pid"])
@pytest.mark.parametrize("case", ["heavy", "light", "weak_motors", "strong_motors"])
def test_integral_action_removes_steady_state_error(name, case):
    """±20 % mass or thrust-model error, a yaw disturbance torque and a yaw torque error: no final error."""
    mass = AF.mass_kg * {"heavy": 1.2, "light": 0.8}.get(case, 1.0)
    k_t = {"weak_motors": 0.8, "strong_motors": 1.2}.get(case, 1.0)
    ctrl = make_controller(name, AF)
    sp = Setpoint(0.0, pd_m=-1.0, yaw_rad=0.3)
    # Beard's small k_i (zero a decade below ω_n) makes the PID integrator slow: give it longer
    duration = 12.0 if name == "lqr" else 40.0
    x = fly_reduced(ctrl, sp, duration, mass, thrust_gain=k_t, torque_gain=0.8, yaw_dist_nm=0.01,
                    x0=[-1.0, 0, 0, 0.3, 0, 0, 0, 0], physics_hz=500.0)
    assert abs(x[-1, IZ] + 1.0) < 1e-3
    assert abs(x[-1, IPSI] - 0.3) < 1e-3


def test_pd_has_the_steady_state_error_integral_action_removes():
    ctrl = make_controller("pd", AF)
    x = fly_reduced(ctrl, Setpoint(0.0, pd_m=-1.0), 8.0, AF.mass_kg * 1.2, x0=[-1.0, 0, 0, 0, 0, 0, 0, 0])
    expected = 0.2 * AF.mass_kg * AF.gravity_m_s2 / (AF.mass_kg * ctrl.channel_gains()["height"]["kp"])
    assert x[-1, IZ] + 1.0 == pytest.approx(expected, rel=0.05)


def test_attitude_step_on_reduced_model():
    ctrl = make_controller("lqr", AF)
    target = math.radians(10.0)
    x = fly_reduced(ctrl, Setpoint(0.0, pd_m=-1.0, roll_rad=target), 1.0, AF.mass_kg, x0=[-1.0] + [0.0] * 7)
    t = np.arange(len(x)) / ctrl.rate_hz
    roll = x[:, 1] / target
    assert roll.max() < 1.05
    outside = np.nonzero(np.abs(roll - 1.0) > 0.02)[0]
    assert t[outside[-1] + 1] < 0.5


def test_no_integration_on_the_ground_or_in_a_fast_transient():
    ctrl = make_controller("lqr", AF)
    on_ground = StateEstimate(time_s=0.0, euler_rad=np.zeros(3), rates_frd_rad_s=np.zeros(3), pd_m=0.0, vd_m_s=0.0)
    for _ in range(500):
        ctrl.update(on_ground, Setpoint(0.0, pd_m=-1.0, yaw_rad=0.5))
    np.testing.assert_array_equal(ctrl.integrators, 0.0)
    climbing = StateEstimate(time_s=0.0, euler_rad=np.zeros(3), rates_frd_rad_s=np.zeros(3), pd_m=-0.5, vd_m_s=-1.0)
    for _ in range(100):
        ctrl.update(climbing, Setpoint(0.0, pd_m=-1.0))
    assert ctrl.integrators[0] == 0.0


def test_integrators_are_clamped_and_reset():
    ctrl = make_controller("lqr", AF)
    hover_low = StateEstimate(time_s=0.0, euler_rad=np.zeros(3), rates_frd_rad_s=np.zeros(3), pd_m=-0.5, vd_m_s=0.0)
    for _ in range(20000):
        w = ctrl.update(hover_low, Setpoint(0.0, pd_m=-0.9))
    frac = load_config().common.integral_limit_fraction
    contribution = abs(ctrl.K[0, ctrl.state_names().index("int_pd")] * ctrl.integrators[0])
    assert contribution == pytest.approx(frac * ctrl.hover_thrust_n, rel=1e-9)
    assert w.thrust_n <= ctrl.thrust_max_n
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.integrators, 0.0)


def test_thrust_feedforward_tilt_compensation_and_clamps():
    ctrl = make_controller("lqr", AF)
    level = StateEstimate(time_s=0.0, euler_rad=np.zeros(3), rates_frd_rad_s=np.zeros(3), pd_m=-1.0, vd_m_s=0.0)
    w = ctrl.update(level, Setpoint(0.0, pd_m=-1.0))
    assert isinstance(w, Wrench)
    assert w.thrust_n == pytest.approx(AF.mass_kg * AF.gravity_m_s2)
    np.testing.assert_allclose(w.torque_frd_nm, 0.0, atol=1e-12)
    ctrl.reset()
    phi = math.radians(20.0)
    tilted = StateEstimate(time_s=0.0, euler_rad=np.array([phi, 0, 0]), rates_frd_rad_s=np.zeros(3), pd_m=-1.0,
                           vd_m_s=0.0)
    w = ctrl.update(tilted, Setpoint(0.0, pd_m=-1.0, roll_rad=phi))
    assert w.thrust_n == pytest.approx(AF.mass_kg * AF.gravity_m_s2 / math.cos(phi))
    ctrl.reset()
    upside = StateEstimate(time_s=0.0, euler_rad=np.array([1.5, 0, 0]), rates_frd_rad_s=np.zeros(3), pd_m=-1.0,
                           vd_m_s=0.0)
    w = ctrl.update(upside, Setpoint(0.0, pd_m=-1.0, roll_rad=1.5))  # setpoint clamped to max tilt too
    assert w.thrust_n <= AF.mass_kg * AF.gravity_m_s2 / math.cos(ctrl.max_tilt_rad) + 1e-9
    assert w.torque_frd_nm[0] < 0  # the clamped roll setpoint is below the actual roll: roll back
    ctrl.reset()
    far = StateEstimate(time_s=0.0, euler_rad=np.zeros(3), rates_frd_rad_s=np.zeros(3), pd_m=0.0, vd_m_s=0.0)
    w = ctrl.update(far, Setpoint(0.0, pd_m=-50.0))
    assert ctrl.thrust_min_n <= w.thrust_n <= ctrl.thrust_max_n


def test_non_finite_input_is_counted_and_the_last_wrench_held():
    ctrl = make_controller("lqr", AF)
    good = StateEstimate(time_s=0.0, euler_rad=np.array([0.01, 0, 0]), rates_frd_rad_s=np.zeros(3), pd_m=-1.0,
                         vd_m_s=0.0)
    w0 = ctrl.update(good, Setpoint(0.0, pd_m=-1.0))
    bad = StateEstimate(time_s=0.004, euler_rad=np.array([np.nan, 0, 0]), rates_frd_rad_s=np.zeros(3), pd_m=-1.0,
                        vd_m_s=0.0)
    w1 = ctrl.update(bad, Setpoint(0.004, pd_m=-1.0))
    w2 = ctrl.update(good, Setpoint(0.008, pd_m=float("inf")))
    assert ctrl.bad_inputs == 2
    assert w1.thrust_n == w0.thrust_n and w2.thrust_n == w0.thrust_n
    np.testing.assert_array_equal(w1.torque_frd_nm, w0.torque_frd_nm)
    assert w1.time_s == 0.004
    # malformed (wrong length, wrong type) is counted too, never raised
    short = StateEstimate(time_s=0.012, euler_rad=np.zeros(2), rates_frd_rad_s=np.zeros(3), pd_m=-1.0, vd_m_s=0.0)
    assert ctrl.update(short, Setpoint(0.012, pd_m=-1.0)).thrust_n == w0.thrust_n
    typed = StateEstimate(time_s=0.016, euler_rad=[0.0, 0.0, 0.0], rates_frd_rad_s=(0.0, 0.0, 0.0), pd_m="x",
                          vd_m_s=0.0)
    assert ctrl.update(typed, Setpoint(0.016, pd_m=-1.0)).thrust_n == w0.thrust_n
    assert ctrl.bad_inputs == 4
    # plain sequences are accepted
    seq = StateEstimate(time_s=0.02, euler_rad=[0.0, 0.0, 0.0], rates_frd_rad_s=(0.0, 0.0, 0.0), pd_m=-1.0, vd_m_s=0.0)
    assert ctrl.update(seq, Setpoint(0.02, pd_m=-1.0)).thrust_n == pytest.approx(ctrl.hover_thrust_n, rel=1e-3)


def test_config_from_a_file_or_a_metadata_dict(tmp_path):
    import dataclasses
    import json

    path = tmp_path / "ctrl.toml"
    path.write_text("[lqr]\nmax_height_m = 0.2\n[pd]\npole_yaw_rad_s = 3.0\n")
    cfg = load_config(path)
    assert cfg.lqr.max_height_m == 0.2 and cfg.pd.pole_yaw_rad_s == 3.0
    assert cfg.lqr.max_vz_m_s == load_config().lqr.max_vz_m_s  # the rest from the shipped defaults
    meta = json.loads(json.dumps(dataclasses.asdict(cfg)))  # as a log's metadata carries it
    assert make_controller("lqr", AF, config=meta).config == cfg
    bad = tmp_path / "bad.toml"
    bad.write_text("[lqr\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="true or false"):
        load_config({"lqr": {"discrete": 1}})


def test_ramped_height_setpoint_gets_climb_feedforward():
    """A take-off ramp is tracked without the lag a pure feedback loop would have (no overshoot after)."""
    ctrl = make_controller("lqr", AF)

    def ramp(t):
        s = min(max(t / 2.5, 0.0), 1.0)
        return Setpoint(t, pd_m=-1.0 * (3 * s * s - 2 * s**3))

    x = fly_reduced(ctrl, ramp, 4.0, AF.mass_kg, x0=[-0.05] + [0.0] * 7)
    t = np.arange(len(x)) / ctrl.rate_hz
    ref = np.array([ramp(ti).pd_m for ti in t])
    assert np.max(np.abs(x[t > 0.5, IZ] - ref[t > 0.5])) < 0.01


def test_gains_dict_is_json_ready():
    import json

    for name in ("lqr", "pd", "pid"):
        g = make_controller(name, AF).gains()
        json.dumps(g)
        assert {"K", "Q", "R", "poles_s", "poles_z", "states", "inputs"} <= set(g)
    g = make_controller("lqr", AF).gains()
    n = len(g["states"])
    assert np.asarray(g["Q"]).shape == (n, n) and np.asarray(g["R"]).shape == (4, 4)
    assert np.asarray(g["K"]).shape == (4, n)


def test_shipped_toml_lists_every_key_with_the_dataclass_defaults():
    import dataclasses

    from quadlink.control.config import _CLASSES, default_table

    table = default_table()
    assert set(table) == set(_CLASSES)
    for sec, cls in _CLASSES.items():
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        assert table[sec] == defaults, sec
