"""Model analysis at hover (seed 000 §1.4 "Model Analysis", methodology steps 2-8).

- the linearization A, B computed numerically from the plant (``sitl.linearize``), compared with the
  seed's closed forms (corrected to NED/FRD, see ``sitl.linearize.seed_linear_model``);
- eigenvalues; controllability of the full 12-state model and of the reduced model of seed 000 Eq. 2
  (x_red = z, Φ, Θ, Ψ, ż, p, q, r — the seed lists six states for its 8-state matrices, a typo);
- observability with a chosen sensor set (the output matrices below, linearized at hover);
- the decoupled subsystems (connected components of A's coupling graph) and, per state, which states
  its prediction needs: seed 000 "Tilt, orientation and height dynamics (Φ, Θ, Ψ, z) are decoupled from
  remaining system. Only x and y direction are coupled to pitch and roll angles.";
- scaled variables (seed step 3): x_s = x / x_max, u_s = u / u_max.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sitl.airframe import Airframe
from sitl.linearize import numerical_jacobian, seed_linear_model
from sitl.rotations import euler_to_dcm
from sitl.samples import STATE_NAMES

REDUCED_STATES = ("pd", "phi", "theta", "psi", "w", "p", "q", "r")
SENSORS = ("imu", "rangefinder", "baro", "mag", "gps")

# Default scales (seed step 3): the largest deviation we accept or expect per state.
STATE_SCALE = {
    "pn": 1.0, "pe": 1.0, "pd": 0.1, "u": 1.0, "v": 1.0, "w": 0.5,
    "phi": np.radians(10), "theta": np.radians(10), "psi": np.radians(10),
    "p": 1.0, "q": 1.0, "r": 0.5,
}


def output_matrix(airframe: Airframe, sensors: tuple[str, ...], mag_field_ned: np.ndarray | None = None):
    """Rows C (and their names) of the sensors' outputs linearized at hover about the 12-state.

    imu: gyro measures p, q, r; the accelerometer's specific force at hover sees the linear rotor drag
    (-n·k_d/m · u, v; Beard §5.2 shows it sees nothing of the attitude without drag). rangefinder and
    baro: pd (range = -pd / (cos φ cos θ), whose tilt terms vanish at hover). mag: R^T·B_ned
    differentiated in φ, θ, ψ. gps: position NED and velocity NED (= R·v_body = v_body at hover).
    """
    rows, names = [], []

    def row(**entries):
        r = np.zeros(12)
        for k, v in entries.items():
            r[STATE_NAMES.index(k)] = v
        return r

    for s in sensors:
        if s not in SENSORS:
            raise ValueError(f"unknown sensor {s!r} (known: {', '.join(SENSORS)})")
        if s == "imu":
            for k in ("p", "q", "r"):
                rows.append(row(**{k: 1.0}))
                names.append(f"gyro_{k}")
            kd = airframe.rotor_drag_n_s_m * airframe.n_rotors / airframe.mass_kg
            rows += [row(u=-kd), row(v=-kd), np.zeros(12)]
            names += ["accel_x", "accel_y", "accel_z"]
        elif s in ("rangefinder", "baro"):
            rows.append(row(pd=-1.0))
            names.append(f"{s}_height")
        elif s == "mag":
            b = np.array([0.21, 0.01, 0.43]) if mag_field_ned is None else np.asarray(mag_field_ned, float)
            eps = 1e-6
            for axis in range(3):
                r = np.zeros(12)
                for j, k in enumerate(("phi", "theta", "psi")):
                    a = np.zeros(3)
                    a[j] = eps
                    hp = euler_to_dcm(*a).T @ b
                    hm = euler_to_dcm(*(-a)).T @ b
                    r[STATE_NAMES.index(k)] = (hp[axis] - hm[axis]) / (2 * eps)
                rows.append(r)
                names.append(f"mag_{'xyz'[axis]}")
        elif s == "gps":
            for k in ("pn", "pe", "pd", "u", "v", "w"):
                rows.append(row(**{k: 1.0}))
                names.append(f"gps_{k}")
    C = np.array(rows) if rows else np.zeros((0, 12))
    return C, names


def _ctrb_rank(A: np.ndarray, B: np.ndarray) -> int:
    n = A.shape[0]
    blocks = [B]
    for _ in range(n - 1):
        blocks.append(A @ blocks[-1])
    return int(np.linalg.matrix_rank(np.hstack(blocks), tol=1e-9 * max(1.0, np.abs(B).max())))


def _unobservable(A: np.ndarray, C: np.ndarray) -> tuple[int, list[list[tuple[str, float]]]]:
    n = A.shape[0]
    if C.shape[0] == 0:
        return 0, [[(STATE_NAMES[i], 1.0)] for i in range(n)]
    blocks = [C]
    for _ in range(n - 1):
        blocks.append(blocks[-1] @ A)
    O = np.vstack(blocks)
    _, s, vt = np.linalg.svd(O)
    tol = 1e-9 * max(1.0, s[0])
    rank = int(np.sum(s > tol))
    null = vt[rank:]
    dirs = []
    for v in null:
        idx = np.argsort(-np.abs(v))
        dirs.append([(STATE_NAMES[i], float(v[i])) for i in idx if abs(v[i]) > 1e-6])
    return rank, dirs


def _dependencies(A: np.ndarray) -> dict[str, list[str]]:
    """For each state, the states its prediction needs (transitive closure of A's sparsity)."""
    n = A.shape[0]
    adj = np.abs(A) > 1e-9
    closure = {}
    for i in range(n):
        seen = {i}
        stack = [i]
        while stack:
            j = stack.pop()
            for k in np.nonzero(adj[j])[0]:
                if k not in seen:
                    seen.add(int(k))
                    stack.append(int(k))
        closure[STATE_NAMES[i]] = [STATE_NAMES[k] for k in sorted(seen)]
    return closure


def _subsystems(A: np.ndarray) -> list[list[str]]:
    """Decoupled subsystems: connected components of the coupling graph of A (either direction)."""
    n = A.shape[0]
    adj = (np.abs(A) > 1e-9) | (np.abs(A.T) > 1e-9)
    seen: set[int] = set()
    comps = []
    for i in range(n):
        if i in seen:
            continue
        comp, stack = {i}, [i]
        while stack:
            j = stack.pop()
            for k in np.nonzero(adj[j])[0]:
                if int(k) not in comp:
                    comp.add(int(k))
                    stack.append(int(k))
        seen |= comp
        comps.append([STATE_NAMES[k] for k in sorted(comp)])
    return comps


def analyze_model(airframe: Airframe, sensors: tuple[str, ...] = ("imu", "rangefinder")) -> dict:
    """Everything ``quadlink analyze`` prints, as plain Python values."""
    A, B = numerical_jacobian(airframe)
    As, Bs = seed_linear_model(airframe)
    # the seed's closed forms have no aerodynamics: compare them with the drag-free plant, and list the
    # entries rotor/frame drag adds to the real plant's linearization separately
    nodrag = replace(airframe, rotor_drag_n_s_m=0.0, frame_drag_n_s2_m2=np.zeros(3))
    A0, B0 = numerical_jacobian(nodrag)
    drag_terms = [
        {"row": STATE_NAMES[i], "col": STATE_NAMES[j], "value": float(A[i, j] - A0[i, j])}
        for i, j in zip(*np.nonzero(np.abs(A - A0) > 1e-9), strict=True)
    ]
    idx = [STATE_NAMES.index(s) for s in REDUCED_STATES]
    A_red, B_red = A[np.ix_(idx, idx)], B[idx]
    C, cnames = output_matrix(airframe, sensors)
    obs_rank, unobs = _unobservable(A, C)
    closure = _dependencies(A)
    x_max = np.array([STATE_SCALE[s] for s in STATE_NAMES])
    u_max = airframe.motor.max_thrust_n * airframe.thrust_scale - airframe.hover_thrust_per_rotor_n
    Sx, Su = np.diag(x_max), np.diag(u_max)
    A_sc = np.linalg.solve(Sx, A @ Sx)
    B_sc = np.linalg.solve(Sx, B @ Su)
    sv = np.linalg.svd(B_sc[idx], compute_uv=False)
    eig = np.linalg.eigvals(A)
    return {
        "airframe": airframe.name,
        "state_names": list(STATE_NAMES),
        "A": A.tolist(),
        "B": B.tolist(),
        "seed_max_abs_diff": {"A": float(np.max(np.abs(A0 - As))), "B": float(np.max(np.abs(B0 - Bs)))},
        "drag_terms": drag_terms,
        "eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "controllability_rank_full": _ctrb_rank(A, B),
        "controllability_rank_reduced": _ctrb_rank(A_red, B_red),
        "reduced_states": list(REDUCED_STATES),
        "sensors": list(sensors),
        "output_names": cnames,
        "observability_rank": obs_rank,
        "unobservable_directions": [[{"state": s, "weight": w} for s, w in d] for d in unobs],
        "unobservable_states": sorted({d[0][0] for d in unobs}, key=STATE_NAMES.index),
        "dependencies": closure,
        "decoupled_subsystems": _subsystems(A),
        "scaling": {
            "x_max": dict(zip(STATE_NAMES, x_max.tolist(), strict=True)),
            "u_max_n": u_max.tolist(),
            "A_scaled": A_sc.tolist(),
            "B_scaled": B_sc.tolist(),
            "reduced_B_scaled_singular_values": sv.tolist(),
            "reduced_B_scaled_condition": float(sv[0] / sv[-1]) if sv[-1] > 0 else None,
        },
    }
