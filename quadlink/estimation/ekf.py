"""Offboard error-state EKF: continuous-discrete form of Beard Table 4 / Algorithm 2.

* Prediction at the IMU rate, driven by the gyro and the accelerometer (``_ekf_kernels.predict``):
  attitude quaternion (body FRD -> NED) with a 3-vector body-frame error state (multiplicative EKF — no
  Euler singularity; Euler angles only in the output), gyro bias, NED position and velocity, accel z bias
  and baro offset (14 error states, ``ERR_NAMES``). Substeps of at most ``dt_max_s`` (Algorithm 2's N).
* Corrections at their own rates, each χ²-gated on its NIS, Joseph form, P symmetrized and floored:
  accelerometer (every ``accel_every`` IMU samples, on their mean): ``accel_model = "drag"`` uses the
  multirotor model of Beard §5.2 with linear rotor drag, f_xy = -c·v_b,xy (the accelerometer of a
  multirotor sees thrust + rotor drag, not gravity); ``"gravity"`` the gravity-direction model with R
  inflated when | |f| - g | is large. Rangefinder: tilt-compensated height h = r·cosφ·cosθ (valid
  samples only). Barometer: pressure altitude = -p_d + b_baro. Magnetometer: tilt-compensated heading.
  GPS: NED position (flat earth around the first fix) and velocity. External position (``PositionSample``:
  motion capture, MAVLink VISION_POSITION_ESTIMATE / ODOMETRY): NED position in the estimator's own frame,
  σ from the sample. The drag model acts on the
  air-relative velocity v - w with a horizontal wind state w (observable with GPS or external position;
  without them the velocity is in effect air-relative).
* Initialization from the mean specific force over the first ``init_time_s`` with seed 000's tilt
  formulas (``tilt.tilt_from_accel``); the gyro bias is seeded from the mean gyro when at rest.
* Bad input never reaches the state: NaN samples are dropped and counted, IMU spikes (magnitude jumps)
  held and counted, gated measurements counted in ``StateEstimate.rejected``.
* IMU blocks: ``predict_batch(t, gyro, accel)`` runs a block of IMU rows in one compiled call
  (``_ekf_kernels.imu_batch``), bit-identical to ``predict`` per row. ``estimate_row()`` is the estimate as one
  flat float64 row (``ROW_*`` layout, ``ROW_NAMES``; one compiled call, ``_ekf_kernels.row_into``) and
  ``state_estimate_from_row`` turns it back into it.
* Compiled corrections: ``process``/``correct`` run the plain range/baro/mag/GPS fusion as one compiled call
  (``_ekf_kernels.*_fuse``: the same arithmetic and bookkeeping as the ``correct_*`` methods, bit for bit);
  NaN/invalid samples, initializations, resets and fields of other types take the Python methods. Counters,
  consecutive rejections, flags and the last NIS/innovations are kept in the packed buffers for that.
"""

from __future__ import annotations

import math

import numpy as np
from numba.core.errors import NumbaError
from scipy.stats import chi2

from quadlink.estimation import _ekf_kernels as K
from quadlink.estimation.blocks import imu_block
from quadlink.estimation.config import EkfConfig
from quadlink.estimation.estimate_row import (  # noqa: F401 (ROW_* and state_estimate_from_row re-exported)
    ROW_COUNT,
    ROW_COUNTERS,
    ROW_EST,
    ROW_HEALTHY,
    ROW_NAMES,
    ROW_NIS,
    ROW_RATES,
    ROW_SENSORS,
    ROW_SIZE,
    ROW_TIME,
    state_estimate_from_row,
)
from quadlink.estimation.lpf import LowPassFilter
from quadlink.estimation.tilt import SampleRouting, heading_from_mag, range_is_usable, tilt_from_accel
from quadlink.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample, StateEstimate
from sitl.mocap import PositionSample
from sitl.rotations import euler_to_quat

ERR_NAMES = K.ERR_NAMES
_imu_step = K.imu_step_packed
EARTH_RADIUS_M = 6378137.0
_F64 = np.dtype(np.float64)
_NDARRAY = np.ndarray
POSITION_TIMEOUT_S = 0.5  # pos_ned_m is reported within this time after an external-position fusion
POSITION_SIGMA_MIN_M = 1.0e-4  # floor of a PositionSample's claimed σ (a 0 or tiny σ would make P singular)
_SE_FIELDS = ("time_s", "euler_rad", "rates_frd_rad_s", "pd_m", "vd_m_s", "quat_wxyz", "pos_ned_m", "vel_ned_m_s",
              "gyro_bias_frd_rad_s", "accel_bias_z_m_s2", "cov_diag", "state_names", "innovations", "nis", "rejected",
              "healthy")


def _slot_setters(cls: type) -> tuple | None:
    """Slot setters of a frozen slots dataclass in ``_SE_FIELDS`` order, or None (then the constructor is used).

    The frozen dataclass' ``__init__`` sets each field with ``object.__setattr__``; setting the slots directly
    gives the same object at a fraction of the cost (``estimate()`` runs at the control rate).
    """
    if getattr(cls, "__slots__", None) != _SE_FIELDS or getattr(cls, "__post_init__", None) is not None:
        return None
    return tuple(getattr(cls, n).__set__ for n in _SE_FIELDS)


_SE_SET = _slot_setters(StateEstimate)
if (K.XQ, K.XBG, K.XP, K.XV, K.XBAZ, K.EO_EUL, K.EO_RATES, K.EO_COV, K.NEO) != (0, 4, 7, 10, 13, 17, 20, 23, 39):
    _SE_SET = None  # the literal indices in ``estimate`` assume this layout
_NP_BOOL = (np.False_, np.True_)
_estimate_into = K.estimate_into
_imu_batch = K.imu_batch
_imu_batch_rows = K.imu_batch_rows
if K.BT != 0:
    raise ImportError("predict_batch's literal indices assume this batch-region layout")
_row_into = K.row_into
_BNIS, _BINNOV = K.BNIS, K.BINNOV
if K.BF_ACC != 2:
    raise ImportError("predict_batch's literal flag assumes K.BF_ACC == 2")
_range_fuse, _baro_fuse, _mag_fuse, _gps_fuse = K.range_fuse, K.baro_fuse, K.mag_fuse, K.gps_fuse
_CI = {k: i for i, k in enumerate(ROW_COUNTERS)}  # counter -> index in ``Ekf._pc``
_SI = {k: i for i, k in enumerate(ROW_SENSORS)}  # sensor -> index (NIS, innovation, gated counter, consec)
if any(_CI[k] != i for k, i in _SI.items() if k != "accel"):
    raise ImportError("a sensor's gated-measurement counter must have the sensor's index")
_REJ_KEYS = ("range", "baro", "mag", "gps", "position")
_DROP_KEYS = ("imu_time", "imu_gap", "range_invalid", "baro_nan", "mag_nan", "gps_nan", "numerical", "resets",
              "malformed", "position_nan")
_KERNEL_COUNTERS = ((K.CAREJ, _CI["accel"]), (K.CNAN, _CI["imu_nan"]), (K.CGSPIKE, _CI["gyro_spike"]),
                    (K.CASPIKE, _CI["accel_spike"]), (K.CANAN, _CI["numerical"]))
if _KERNEL_COUNTERS[1:] != ((K.CNAN, K.C_IMU_NAN), (K.CGSPIKE, K.C_GYRO_SPIKE), (K.CASPIKE, K.C_ACCEL_SPIKE),
                            (K.CANAN, K.C_NUMERICAL)):
    raise ImportError("K.C_* disagree with ROW_COUNTERS")



def default_drag_coefficient(airframe=None) -> float:
    """c0 = n·k_d/m [1/s] of the linear rotor-drag model at hover (``aero.rotor_drag_n_s_m`` per rotor)."""
    if airframe is None:
        from sitl.airframe import load_airframe

        airframe = load_airframe()
    return float(airframe.n_rotors * airframe.rotor_drag_n_s_m / airframe.mass_kg)


class Ekf(SampleRouting):
    """Error-state EKF; see the module docstring. ``predict(imu)``, ``correct(sample)``, ``estimate()``."""

    name = "ekf"
    state_names = ERR_NAMES

    def __init__(self, config: EkfConfig | None = None, airframe=None) -> None:
        self.config = c = config or EkfConfig()
        g = float(getattr(airframe, "gravity_m_s2", 9.80665)) if airframe is not None else 9.80665
        self.gravity_m_s2 = g
        drag = c.rotor_drag_coeff_1_s if c.rotor_drag_coeff_1_s > 0 else default_drag_coefficient(airframe)
        prm = np.zeros(K.NPRM)
        prm[K.PG] = g
        prm[K.PDRAG] = drag
        prm[K.PMODE] = 1.0 if c.accel_model == "drag" else 0.0
        prm[K.PGYN] = c.gyro_noise_density_rad_s_rthz
        prm[K.PGBRW] = c.gyro_bias_rw_rad_s2_rthz
        prm[K.PACCN] = c.accel_noise_density_m_s2_rthz
        prm[K.PDRAGN] = c.drag_model_noise_m_s2_rthz
        prm[K.PABRW] = c.accel_bias_rw_m_s3_rthz
        prm[K.PBBRW] = c.baro_bias_rw_m_s_rthz
        prm[K.PDTMAX] = c.dt_max_s
        prm[K.PGJUMP] = c.gyro_spike_jump_rad_s
        prm[K.PAJUMP] = c.accel_spike_jump_m_s2
        prm[K.PSPIKEN] = c.spike_max_consecutive
        prm[K.PCEILP] = c.horizontal_pos_var_ceiling_m2
        prm[K.PCEILV] = c.vel_var_ceiling_m2_s2
        prm[K.PFLOOR] = c.cov_floor
        prm[K.PRESTW] = c.rest_gyro_max_rad_s
        prm[K.PRESTA] = c.rest_accel_std_m_s2
        prm[K.PRESTV] = c.rest_speed_max_m_s
        prm[K.PRESTTOL] = c.rest_accel_tol_m_s2
        prm[K.PRESTTAU] = c.rest_window_s if c.rest_detection else 1.0
        prm[K.PRESTH] = c.rest_max_height_m
        prm[K.PWRW] = 0.0  # the wind walks only while GPS is fused (without GPS it is not observable)
        if not c.rest_detection:
            prm[K.PRESTV] = -1.0  # never at rest
        # parameters, memory and scratch of the IMU kernel live in two packed buffers (K.FB_*, K.IB_*); the
        # attributes below are views of them (update them in place, never rebind)
        self._fbuf = fb = np.zeros(K.NFB)
        self._ibuf = ib = np.zeros(K.NIB, dtype=np.int64)
        self._prm = fb[K.FB_PRM:K.FB_PRM + K.NPRM]
        self._prm[:] = prm
        aprm = np.zeros(K.NAPRM)
        aprm[K.AEVERY] = c.accel_every
        aprm[K.ASNOISE] = c.accel_noise_sigma_m_s2
        aprm[K.ASDRAG] = c.accel_drag_model_sigma_m_s2
        aprm[K.ASGRAV] = c.accel_gravity_model_sigma_m_s2
        aprm[K.AKNORM] = c.accel_norm_inflation
        aprm[K.AGATE2] = chi2.ppf(c.accel_gate_probability, 2)
        aprm[K.AGATE3] = chi2.ppf(c.accel_gate_probability, 3)
        aprm[K.ARESET] = c.accel_gate_reset_count
        aprm[K.AZUPT] = c.rest_velocity_sigma_m_s
        aprm[K.ASREST] = c.rest_accel_model_sigma_m_s2
        self._aprm = fb[K.FB_APRM:K.FB_APRM + K.NAPRM]
        self._aprm[:] = aprm
        self._mem = fb[K.FB_MEM:K.FB_MEM + K.NMEM]
        self._cnt = ib[K.IB_CNT:K.IB_CNT + K.NCNT]
        self._gate = {m: float(chi2.ppf(c.gate_probability, m)) for m in range(1, 7)}
        self._gate1 = self._gate[1]
        # work buffers (no allocation per sample)
        n = K.NE
        self._W1 = np.zeros((n, n))
        self._W2 = np.zeros((n, n))
        self._H = fb[K.FB_H:K.FB_RM].reshape(6, n)
        self._Rm = fb[K.FB_RM:K.FB_RM + 36].reshape(6, 6)
        self._dx = np.zeros(n)
        self._out = fb[K.FB_OUT:K.FB_OUT + K.NOUT]
        self._work = fb[K.FB_WORK:K.FB_H].reshape(4, n, n)
        self._drag_mode = c.accel_model == "drag"
        self._gyro_buf = np.zeros(3)
        self._acc_buf = np.zeros(3)
        self._rate_lpf = LowPassFilter(c.rate_lpf_cutoff_hz, 3) if c.rate_lpf_cutoff_hz > 0 else None
        self._batch = b = fb[K.FB_BATCH:K.FB_BATCH + K.NBATCH]  # ``predict_batch``'s region (K.B*)
        b[K.BGPSTO] = c.gps_timeout_s
        b[K.BMAXGAP] = c.max_gap_s
        b[K.BLPF] = 1.0 if self._rate_lpf is not None else 0.0
        # Python-side state mirrored for the compiled output row and corrections (K.PY_*), counters (K.IB_PC,
        # ``ROW_COUNTERS`` order, -1: key absent) and consecutive rejections (K.IB_CONSEC, ``ROW_SENSORS`` order)
        self._py = py = fb[K.FB_PY:K.FB_PY + K.NPY]
        py[K.PY_DRAG] = 1.0 if self._drag_mode else 0.0
        py[K.PY_ATTV] = c.health_att_sigma_max_rad ** 2
        py[K.PY_GPSTO] = c.gps_timeout_s
        py[K.PY_POSTO] = POSITION_TIMEOUT_S
        py[K.PY_GATE1], py[K.PY_GATE3], py[K.PY_GATE6] = self._gate[1], self._gate[3], self._gate[6]
        py[K.PY_FLOOR] = c.cov_floor
        py[K.PY_RSIG] = c.range_sigma_m
        py[K.PY_RCOSMAX] = math.cos(c.range_max_tilt_rad)
        py[K.PY_BSIG] = c.baro_sigma_m
        py[K.PY_MSIG] = c.mag_heading_sigma_rad
        py[K.PY_MDECL] = c.mag_declination_rad
        py[K.PY_RESETN] = c.gate_reset_count
        py[K.PY_GPSMIN] = c.gps_pos_sigma_min_m
        py[K.PY_GPSV2] = c.gps_vel_sigma_m_s ** 2
        py[K.PY_TWO] = 2.0
        self._rnis = py[K.PY_NIS:K.PY_NIS + K.NSENS]
        self._rinnov = py[K.PY_INNOV:K.PY_INNOV + K.NSENS]
        self._pc = ib[K.IB_PC:K.IB_PC + K.NPC]
        self._consec = ib[K.IB_CONSEC:K.IB_CONSEC + K.NSENS]
        self._counters = ib[K.IB_CNT:K.IB_CONSEC]  # kernel + Python-side counters: the ``rejected`` cache key
        self._gps_innov = {m: fb[K.FB_OUT + 2:K.FB_OUT + 2 + m] for m in (3, 6)}
        self._fast = {RangeSample: self._fast_range, BaroSample: self._fast_baro, MagSample: self._fast_mag,
                      GpsSample: self._fast_gps}
        self.reset()

    # ------------------------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything: the next IMU samples initialize the filter again."""
        self.xs = np.zeros(K.NX)
        self.xs[K.XQ] = 1.0
        self.P = np.eye(K.NE) * 1e-3
        self._mem[:] = 0.0
        self._cnt[:] = 0
        self._t = math.nan
        self._prm[K.PWRW] = 0.0  # the wind walk is off until GPS / external position is fused again
        self._initialized = False
        self._py[K.PY_INIT] = 0.0
        self._init_t0 = math.nan
        self._init_g: list[np.ndarray] = []
        self._init_a: list[np.ndarray] = []
        self._yaw_from_mag = False
        self._baro_init = False
        self._height_init = False
        self._gps_origin: tuple[float, float, float, float] | None = None
        self._t_gps = -math.inf
        self._t_pos = -math.inf  # last external-position (PositionSample) fusion
        self._pos_init = False
        self._wind_on = False
        self._sync_fix()
        self._consec[:] = 0
        self._bufs: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._pc[:] = 0
        self._pc[_CI["position"]] = self._pc[_CI["position_nan"]] = -1  # keys appear with the first PositionSample
        self._nis: dict[str, float] = {}
        self._innovations: dict[str, float] = {}
        self._rnis[:] = math.nan
        self._rinnov[:] = math.nan
        self._diverged = False
        # estimate() hands out copies of these dicts and reuses them until something changes (never mutated
        # after being handed out): ``_ni_dirty`` is set wherever nis/innovations change; ``rejected`` is
        # rebuilt when the counters differ from the snapshot it was built from.
        self._ni_dirty = True
        self._nis_out: dict[str, float] = {}
        self._innov_out: dict[str, float] = {}
        self._rej_key: bytes | None = None
        self._rej_out: dict[str, int] = {}

    @property
    def initialized(self) -> bool:
        return self._initialized

    # flags the compiled corrections read (kept in the packed buffer)
    @property
    def _height_init(self) -> bool:
        return bool(self._py[K.PY_HINIT] > 0.5)

    @_height_init.setter
    def _height_init(self, v: bool) -> None:
        self._py[K.PY_HINIT] = 1.0 if v else 0.0

    @property
    def _baro_init(self) -> bool:
        return bool(self._py[K.PY_BINIT] > 0.5)

    @_baro_init.setter
    def _baro_init(self, v: bool) -> None:
        self._py[K.PY_BINIT] = 1.0 if v else 0.0

    @property
    def _yaw_from_mag(self) -> bool:
        return bool(self._py[K.PY_YAWINIT] > 0.5)

    @_yaw_from_mag.setter
    def _yaw_from_mag(self, v: bool) -> None:
        self._py[K.PY_YAWINIT] = 1.0 if v else 0.0

    @property
    def _rejected(self) -> dict[str, int]:
        """Gated measurements of range/baro/mag/gps(/position) (a fresh dict)."""
        return {k: int(self._pc[_CI[k]]) for k in _REJ_KEYS if self._pc[_CI[k]] >= 0}

    @property
    def _dropped(self) -> dict[str, int]:
        """Python-side dropped/reset counts by reason (a fresh dict)."""
        return {k: int(self._pc[_CI[k]]) for k in _DROP_KEYS if self._pc[_CI[k]] >= 0}

    @property
    def at_rest(self) -> bool:
        """The rest detector's verdict at the last IMU sample (zero-velocity + gravity corrections)."""
        return bool(self._mem[K.MREST] > 0.5)

    @property
    def wind_ned_m_s(self) -> np.ndarray:
        """Estimated horizontal wind (N, E, 0) [m/s]."""
        return np.array([self.xs[K.XW], self.xs[K.XW + 1], 0.0])

    @property
    def rest_corrections(self) -> int:
        return int(self._cnt[K.CREST])

    def initialize(self, time_s: float, quat_wxyz: np.ndarray, gyro_bias_frd_rad_s: np.ndarray | None = None,
                   pd_m: float | None = None, vd_m_s: float = 0.0, *, at_rest: bool = False,
                   last_imu: ImuSample | None = None) -> None:
        """Set the state and the initial covariance (``init_*`` settings) explicitly.

        ``pd_m`` None: the first usable rangefinder sample sets the height.
        """
        c = self.config
        self.xs[:] = 0.0
        q = np.asarray(quat_wxyz, dtype=float)
        self.xs[K.XQ:K.XQ + 4] = q / np.linalg.norm(q)
        if gyro_bias_frd_rad_s is not None:
            self.xs[K.XBG:K.XBG + 3] = gyro_bias_frd_rad_s
        self.xs[K.XP + 2] = 0.0 if pd_m is None else pd_m
        self._height_init = pd_m is not None
        self.xs[K.XV + 2] = vd_m_s
        sb = c.init_gyro_bias_rest_sigma_rad_s if at_rest else c.init_gyro_bias_sigma_rad_s
        d = np.zeros(K.NE)
        d[K.ETH:K.ETH + 2] = c.init_att_sigma_rad ** 2
        d[K.ETH + 2] = c.init_yaw_sigma_rad ** 2
        d[K.EBG:K.EBG + 3] = sb ** 2
        d[K.EP:K.EP + 2] = c.horizontal_pos_var_ceiling_m2 if self._gps_origin is None else 1.0
        d[K.EP + 2] = c.init_height_sigma_m ** 2
        d[K.EV:K.EV + 3] = c.init_vel_sigma_m_s ** 2
        d[K.EBAZ] = c.init_accel_bias_sigma_m_s2 ** 2
        d[K.EBB] = 100.0
        d[K.EW:K.EW + 2] = 0.0  # wind known (zero) until GPS arrives
        self.P = np.diag(d)
        self._t = float(time_s)
        self._mem[:] = 0.0
        if last_imu is not None:
            self._mem[K.MGPREV:K.MGPREV + 3] = last_imu.gyro_frd_rad_s
            self._mem[K.MAPREV:K.MAPREV + 3] = last_imu.accel_frd_m_s2
        self._mem[K.MOMEGA:K.MOMEGA + 3] = self._mem[K.MGPREV:K.MGPREV + 3] - self.xs[K.XBG:K.XBG + 3]
        self._mem[K.MEA:K.MEA + 3] = self._mem[K.MAPREV:K.MAPREV + 3]
        self._initialized = True
        self._py[K.PY_INIT] = 1.0

    def _initialize_from_window(self, imu: ImuSample) -> None:
        """Seed 000 tilt from the mean specific force of the init window (see ``tilt.tilt_from_accel``)."""
        c = self.config
        f = np.mean(self._init_a, axis=0)
        w = np.mean(self._init_g, axis=0)
        phi, theta = tilt_from_accel(f)
        at_rest = (abs(np.linalg.norm(f) - self.gravity_m_s2) < c.rest_accel_tol_m_s2
                   and float(np.max(np.abs(w))) < c.rest_gyro_max_rad_s)
        self.initialize(imu.time_s, euler_to_quat(phi, theta, 0.0), w if at_rest else None,
                        at_rest=at_rest, last_imu=imu)
        if at_rest:  # the seeded bias is only as good as the mean of the window
            sem = np.std(self._init_g, axis=0) / math.sqrt(len(self._init_g))
            for k in range(3):
                self.P[K.EBG + k, K.EBG + k] = max(self.P[K.EBG + k, K.EBG + k], float(sem[k]) ** 2)
        self._init_g.clear()
        self._init_a.clear()

    # ------------------------------------------------------------------------------------ IMU
    def predict(self, imu: ImuSample) -> None:
        """Propagate to ``imu.time_s`` (Beard Algorithm 2, prediction) and run the accel correction due."""
        t = imu.time_s
        if not self._initialized:
            try:
                g = np.asarray(imu.gyro_frd_rad_s, dtype=float).reshape(3)
                a = np.asarray(imu.accel_frd_m_s2, dtype=float).reshape(3)
                t = float(t)
            except (TypeError, ValueError):
                self._pc[_CI["malformed"]] += 1
                return
            if not (np.all(np.isfinite(g)) and np.all(np.isfinite(a)) and math.isfinite(t)):
                self._cnt[K.CNAN] += 1
                return
            if not self._init_a:
                self._init_t0 = t
            self._init_g.append(g.copy())
            self._init_a.append(a.copy())
            if t - self._init_t0 >= self.config.init_time_s - 1e-9 and len(self._init_a) >= 3:
                self._initialize_from_window(imu)
            return
        dt = t - self._t
        if not dt > 0.0:  # NaN time, duplicate or out of order
            self._pc[_CI["imu_time"]] += 1
            return
        if dt > self.config.max_gap_s:
            self._pc[_CI["imu_gap"]] += 1
        gyro = imu.gyro_frd_rad_s
        acc = imu.accel_frd_m_s2
        try:
            if type(gyro) is not np.ndarray or gyro.dtype is not _F64 or gyro.shape != (3,):
                gyro = self._gyro_buf
                gyro[:] = imu.gyro_frd_rad_s
            if type(acc) is not np.ndarray or acc.dtype is not _F64 or acc.shape != (3,):
                acc = self._acc_buf
                acc[:] = imu.accel_frd_m_s2
        except (TypeError, ValueError):  # not three numbers
            self._pc[_CI["malformed"]] += 1
            return
        st = _imu_step(self.xs, self.P, gyro, acc, dt, self._fbuf, self._ibuf)
        if st == 1:
            return
        self._t = t
        if self._wind_on and t - max(self._t_gps, self._t_pos) > self.config.gps_timeout_s:
            self._wind_on = False
            self._prm[K.PWRW] = 0.0
            self._sync_fix()
        if st == 2:
            out = self._out
            self._nis["accel"] = out.item(0)
            self._innovations["accel"] = out.item(1)
            self._ni_dirty = True
        if self._rate_lpf is not None:
            self._rate_lpf.update(self._mem[K.MOMEGA:K.MOMEGA + 3], t)

    def predict_batch(self, t_s: np.ndarray, gyro_frd_rad_s: np.ndarray | None = None,
                      accel_frd_m_s2: np.ndarray | None = None) -> None:
        """``predict(ImuSample(t, g, a))`` for each row of an IMU block, in order, with bit-identical effects
        (state, P, memory, counters, last accelerometer NIS, wind timeout, rate LPF) in one compiled call.

        Layouts: see ``imu_block``; float64 ``(t (n,), gyro (n, 3), accel (n, 3))`` and ``(rows (n, 7),)``
        ``[t, gyro, accel]`` go to the kernel without a copy (rows: the fewest arguments, the cheapest call);
        also ``(t, imu (n, 6))`` and anything ``np.asarray`` turns into these. Rows before the filter
        initializes go through ``predict`` one by one; the rest through ``_ekf_kernels.imu_batch``. A row
        that raises in the kernel leaves the state as ``predict`` would have (rows before it applied).
        """
        t, g, a = t_s, gyro_frd_rad_s, accel_frd_m_s2
        rows = None
        if type(a) is not _NDARRAY or type(g) is not _NDARRAY or type(t) is not _NDARRAY:
            if g is None and type(t) is _NDARRAY and self._initialized:
                rows = t  # (n, 7) rows: one array for the kernel
            else:
                t, g, a = imu_block(t, g, a)  # other layouts
        # dtypes, dimensions and shapes are checked by the kernel call: another dtype is compiled for (the same
        # values: the kernel converts to float64 as ``predict`` does), wrong dimensions fail to type (below)
        i0 = 0
        if not self._initialized:
            t, g, a = imu_block(t, g, a)  # checks the shapes before the rows are used one by one
            n = t.shape[0]
            while i0 < n and not self._initialized:
                self.predict(ImuSample(float(t[i0]), g[i0].copy(), a[i0].copy()))
                i0 += 1
            if i0 >= n:
                return
        b = self._batch
        b[0] = self._t  # K.BT (BTFIX/BWIND are kept by ``_sync_fix``)
        lpf = self._rate_lpf
        if lpf is not None:
            b[K.BLPFA] = lpf.a_rad_s
            b[K.BLPFHAS] = 0.0 if lpf.t_s is None else 1.0
            b[K.BLPFT] = 0.0 if lpf.t_s is None else lpf.t_s
            b[K.BLPFY:K.BLPFY + 3] = lpf.y
        try:
            if rows is None:
                flags = _imu_batch(self.xs, self.P, t, g, a, i0, self._fbuf, self._ibuf)
            else:
                flags = _imu_batch_rows(self.xs, self.P, rows, i0, self._fbuf, self._ibuf)
        except (TypeError, NumbaError):  # the kernel did not start: arrays it cannot take
            t2, g2, a2 = imu_block(t, g, a)  # ValueError on wrong shapes
            if t2 is t and g2 is g and a2 is a:
                raise
            self.predict_batch(t2[i0:], g2[i0:], a2[i0:])  # float64 views/copies the kernel takes
            return
        except Exception:  # a row raised in the kernel: keep what the rows before it did, as ``predict`` would
            self._t = b.item(0)
            self._batch_events(int(b[K.BFLAGS]))
            b[K.BFLAGS] = 0.0
            raise
        if flags < 0:
            raise ValueError("IMU block shapes do not match: want t (n,), gyro (n, 3), accel (n, 3) or rows (n, 7)")
        self._t = b.item(0)  # K.BT
        if flags == 2:  # K.BF_ACC alone (the common case): as ``_batch_events``
            self._nis["accel"] = b.item(_BNIS)
            self._innovations["accel"] = b.item(_BINNOV)
            self._ni_dirty = True
        elif flags:
            self._batch_events(flags)

    def _fix_fused(self) -> None:
        """A GPS or external position was just fused: the wind states come alive (if estimated)."""
        if self.config.estimate_wind and not self._wind_on:
            self._wind_on = True
            self._prm[K.PWRW] = self.config.wind_rw_m_s_rthz
        self._sync_fix()

    def _sync_fix(self) -> None:
        """Mirror t_gps, t_pos and the wind flag into the packed buffer; call wherever one of them changes."""
        b = self._batch
        b[K.BTFIX] = max(self._t_gps, self._t_pos)
        b[K.BWIND] = 1.0 if self._wind_on else 0.0
        self._py[K.PY_TGPS] = self._t_gps
        self._py[K.PY_TPOS] = self._t_pos

    def _batch_events(self, flags: int) -> None:
        """Fold what ``imu_batch`` reported (``K.BF_*`` flags) into the Python-side state."""
        b = self._batch
        if flags & K.BF_DROP:
            nt, ng = int(b[K.BNTIME]), int(b[K.BNGAP])
            b[K.BNTIME] = b[K.BNGAP] = 0.0
            if nt:
                self._pc[_CI["imu_time"]] += nt
            if ng:
                self._pc[_CI["imu_gap"]] += ng
        if flags & K.BF_ACC:
            self._nis["accel"] = b.item(K.BNIS)
            self._innovations["accel"] = b.item(K.BINNOV)
            self._ni_dirty = True
        if flags & K.BF_WIND:
            self._wind_on = False
        if flags & K.BF_LPF:
            lpf = self._rate_lpf
            lpf.y[:] = b[K.BLPFY:K.BLPFY + 3]
            lpf.t_s = b.item(K.BLPFT) if b[K.BLPFHAS] > 0.5 else None
            nd = int(b[K.BLPFDROP])
            if nd:
                b[K.BLPFDROP] = 0.0
                lpf.dropped += nd

    # ------------------------------------------------------------------------------------ corrections
    def _fuse(self, sensor: str, innov: np.ndarray, H: np.ndarray, Rm: np.ndarray) -> bool:
        """Gated Joseph update; returns True when the measurement was used."""
        m = innov.shape[0]
        gate = self._gate[m]
        nis = K.joseph_update(self.xs, self.P, innov, H, Rm, gate, False, self.config.cov_floor, self._dx,
                              self._W1, self._W2)
        si = _SI[sensor]
        self._innovations[sensor] = self._rinnov[si] = (abs(float(innov[0])) if m == 1
                                                        else float(math.sqrt(innov @ innov)))
        self._ni_dirty = True
        if not nis == nis:
            self._pc[_CI["numerical"]] += 1
            return False
        self._nis[sensor] = self._rnis[si] = nis
        if nis > gate:
            self._pc[si] += 1  # (the gated count of sensor ``si`` is counter ``si``)
            self._consec[si] += 1
            return False
        self._consec[si] = 0
        return True

    def _reset_due(self, sensor: str) -> bool:
        """After ``gate_reset_count`` consecutive rejections the sensor is believed again: its states are reset
        to the measurement (a persistent step — new ground level, magnetic disturbance gone — not an outlier)."""
        si = _SI[sensor]
        if self._consec[si] < self.config.gate_reset_count:
            return False
        self._consec[si] = 0
        self._pc[_CI["resets"]] += 1
        return True

    def _reset_states(self, idx: list[int], values: list[float], variances: list[float]) -> None:
        for i, var in zip(idx, variances, strict=True):
            self.P[i, :] = 0.0
            self.P[:, i] = 0.0
            self.P[i, i] = var
        for i, v in zip(idx, values, strict=True):
            if i == K.EP + 2:
                self.xs[K.XBB] += v - self.xs[K.XP + 2]  # the baro offset b = alt + p_d moves with p_d
            self.xs[{K.EP: K.XP, K.EP + 1: K.XP + 1, K.EP + 2: K.XP + 2, K.EV: K.XV, K.EV + 1: K.XV + 1,
                     K.EV + 2: K.XV + 2, K.EBB: K.XBB}[i]] = v

    def _buffers(self, sensor: str, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Preallocated (innovation, H, R) of one sensor; H of range/baro/GPS is constant and set once."""
        buf = self._bufs.get(sensor)
        if buf is None:
            buf = self._bufs[sensor] = (np.zeros(m), np.zeros((m, K.NE)), np.zeros((m, m)))
        return buf

    def _r22(self) -> float:
        w, x, y, z = self.xs[K.XQ:K.XQ + 4]
        return 1.0 - 2.0 * (x * x + y * y)  # R[2,2] = cosφ·cosθ

    def correct_range(self, r: RangeSample) -> bool:
        """Rangefinder: tilt-compensated height h = r·cosφ·cosθ = -p_d (flat ground at p_d = 0)."""
        c22 = self._r22()
        if not range_is_usable(r, c22, self.config.range_max_tilt_rad):
            self._pc[_CI["range_invalid"]] += 1
            return False
        if not self._height_init or self._reset_due("range"):
            # first usable range (or a persistent step): p_d = -h
            self._reset_states([K.EP + 2], [-r.range_m * c22], [(self.config.range_sigma_m * c22) ** 2])
            self._height_init = True
            return True
        innov, H, Rm = self._buffers("range", 1)
        innov[0] = r.range_m * c22 + self.xs[K.XP + 2]
        H[0, K.EP + 2] = -1.0
        Rm[0, 0] = (self.config.range_sigma_m * c22) ** 2
        return self._fuse("range", innov, H, Rm)

    def correct_baro(self, b: BaroSample) -> bool:
        """Barometer: pressure altitude = -p_d + b_baro; the offset is set by the first sample."""
        alt = b.pressure_altitude_m
        if not math.isfinite(alt):
            self._pc[_CI["baro_nan"]] += 1
            return False
        sb = self.config.baro_sigma_m
        if not self._baro_init or self._reset_due("baro"):
            # b = alt + p_d: its error is e_pd - noise, so row/col copy p_d's and add σ².
            self.xs[K.XBB] = alt + self.xs[K.XP + 2]
            i, j = K.EBB, K.EP + 2
            self.P[i, :] = self.P[j, :]
            self.P[:, i] = self.P[:, j]
            self.P[i, i] = self.P[j, j] + sb * sb
            self._baro_init = True
            return True
        innov, H, Rm = self._buffers("baro", 1)
        innov[0] = alt - (-self.xs[K.XP + 2] + self.xs[K.XBB])
        H[0, K.EP + 2] = -1.0
        H[0, K.EBB] = 1.0
        Rm[0, 0] = sb * sb
        return self._fuse("baro", innov, H, Rm)

    def _euler(self) -> np.ndarray:
        e = np.empty(3)
        K.euler_from_quat(self.xs[K.XQ:K.XQ + 4], e)
        return e

    def correct_mag(self, m: MagSample) -> bool:
        """Magnetometer: tilt-compensated heading (``tilt.heading_from_mag``); the first one sets the yaw."""
        mag = m.mag_frd_gauss
        phi, theta, psi = self._euler()
        psi_m = heading_from_mag(mag, phi, theta, self.config.mag_declination_rad)
        if not math.isfinite(psi_m):
            self._pc[_CI["mag_nan"]] += 1
            return False
        if not self._yaw_from_mag or self._reset_due("mag"):
            self.xs[K.XQ:K.XQ + 4] = euler_to_quat(phi, theta, psi_m)
            self._yaw_from_mag = True
            return True
        innov, H, Rm = self._buffers("mag", 1)
        K.heading_model(self.xs, psi_m, self.config.mag_heading_sigma_rad, innov, H, Rm)
        return self._fuse("mag", innov, H, Rm)

    def correct_gps(self, s: GpsSample) -> bool:
        """GPS: NED position (flat earth around the first fix) and NED velocity."""
        vel = np.asarray(s.vel_ned_m_s, dtype=float)
        if s.fix_type < 3 or not all(math.isfinite(v) for v in (s.lat_deg, s.lon_deg, s.alt_m)):
            self._pc[_CI["gps_nan"]] += 1
            return False
        if self._gps_origin is None:
            # origin: the current horizontal estimate is (0, 0); the current p_d maps to this altitude
            self._gps_origin = (s.lat_deg, s.lon_deg, s.alt_m, float(self.xs[K.XP + 2]))
            if self.config.estimate_wind:
                for k in (K.EW, K.EW + 1):
                    self.P[k, k] = max(self.P[k, k], self.config.init_wind_sigma_m_s ** 2)
            self.xs[K.XP:K.XP + 2] = 0.0
            for k in (K.EP, K.EP + 1):
                self.P[k, :] = 0.0
                self.P[:, k] = 0.0
                self.P[k, k] = max(s.eph_m, self.config.gps_pos_sigma_min_m) ** 2
        lat0, lon0, alt0, pd0 = self._gps_origin
        reset = self._reset_due("gps")
        pn = math.radians(s.lat_deg - lat0) * EARTH_RADIUS_M
        pe = math.radians(s.lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        pd = pd0 - (s.alt_m - alt0)
        use_vel = bool(np.all(np.isfinite(vel)))
        m = 6 if use_vel else 3
        innov, H, Rm = self._buffers("gps6" if use_vel else "gps3", m)
        y = (pn, pe, pd)
        for k in range(3):
            innov[k] = y[k] - self.xs[K.XP + k]
            H[k, K.EP + k] = 1.0
        sh = max(s.eph_m, self.config.gps_pos_sigma_min_m)
        sv = max(s.epv_m, self.config.gps_pos_sigma_min_m)
        Rm[0, 0] = Rm[1, 1] = sh * sh
        Rm[2, 2] = sv * sv
        if use_vel:
            for k in range(3):
                innov[3 + k] = vel[k] - self.xs[K.XV + k]
                H[3 + k, K.EV + k] = 1.0
                Rm[3 + k, 3 + k] = self.config.gps_vel_sigma_m_s ** 2
        if reset:
            idx = [K.EP, K.EP + 1, K.EP + 2] + ([K.EV, K.EV + 1, K.EV + 2] if use_vel else [])
            self._reset_states(idx, [float(innov[k] + self.xs[K.XP + k]) for k in range(3)]
                               + ([float(v) for v in vel] if use_vel else []), [float(Rm[k, k]) for k in range(m)])
            self._t_gps = self._t
            self._sync_fix()
            return True
        ok = self._fuse("gps", innov, H, Rm)
        if ok:
            self._t_gps = self._t
            self._fix_fused()
        return ok

    def correct_position(self, s: PositionSample) -> bool:
        """External NED position (mocap / vision): y = p + n, n ~ N(0, σ²·I), σ = ``s.sigma_m`` (floored).

        The first sample sets the horizontal position (unobserved until then) and opens the wind states,
        as the first GPS fix does; persistent rejections reset the position (``gate_reset_count``).
        Positions are in the estimator's NED frame (the mocap origin); do not mix with GPS (own origin).
        """
        if self._pc[_CI["position"]] < 0:
            self._pc[_CI["position"]] = 0
            self._pc[_CI["position_nan"]] = 0
            self._consec[_SI["position"]] = 0
        pos = np.asarray(s.pos_ned_m, dtype=float).reshape(3)
        sig = float(s.sigma_m)
        if not (np.all(np.isfinite(pos)) and math.isfinite(sig) and sig >= 0.0 and math.isfinite(float(s.time_s))):
            self._pc[_CI["position_nan"]] += 1
            return False
        sig = max(sig, POSITION_SIGMA_MIN_M)
        if not self._pos_init:
            self._pos_init = True
            if self.config.estimate_wind:
                for k in (K.EW, K.EW + 1):
                    self.P[k, k] = max(self.P[k, k], self.config.init_wind_sigma_m_s ** 2)
            if self._gps_origin is None:  # horizontal position never observed: take the first fix
                self._reset_states([K.EP, K.EP + 1], [float(pos[0]), float(pos[1])], [sig * sig] * 2)
        innov, H, Rm = self._buffers("position", 3)
        for k in range(3):
            innov[k] = pos[k] - self.xs[K.XP + k]
            H[k, K.EP + k] = 1.0
            Rm[k, k] = sig * sig
        if self._reset_due("position"):
            self._reset_states([K.EP, K.EP + 1, K.EP + 2], [float(v) for v in pos], [sig * sig] * 3)
            self._t_pos = self._t
            self._sync_fix()
            return True
        ok = self._fuse("position", innov, H, Rm)
        if ok:
            self._t_pos = self._t
            self._fix_fused()
        return ok

    def correct(self, sample) -> StateEstimate:
        """Fuse one Range/Baro/Mag/Gps/Position sample (an ImuSample is predicted); returns the estimate after it."""
        self.process(sample)
        return self.estimate()

    # compiled corrections (``K.*_fuse``): the common case of ``correct_*`` (a plain fusion) in one call, the same
    # arithmetic and bookkeeping; None when the sample takes the Python path (fields of other types, NaN,
    # initialization, reset due: the kernel changed nothing)
    def _fast_range(self, r: RangeSample) -> bool | None:
        rm, valid, mn, mx = r.range_m, r.valid, r.min_range_m, r.max_range_m
        if type(rm) is not float or type(valid) is not bool or type(mn) is not float or type(mx) is not float:
            return None
        nis = _range_fuse(self.xs, self.P, self._fbuf, self._ibuf, rm, valid, mn, mx)
        if nis < 0.0:  # K.NOT_HANDLED
            return None
        self._innovations["range"] = self._rinnov.item(1)  # K.SRANGE
        self._ni_dirty = True
        if nis != nis:
            return False
        self._nis["range"] = nis
        return nis <= self._gate1

    def _fast_baro(self, b: BaroSample) -> bool | None:
        alt = b.pressure_altitude_m
        if type(alt) is not float:
            return None
        nis = _baro_fuse(self.xs, self.P, self._fbuf, self._ibuf, alt)
        if nis < 0.0:
            return None
        self._innovations["baro"] = self._rinnov.item(2)  # K.SBARO
        self._ni_dirty = True
        if nis != nis:
            return False
        self._nis["baro"] = nis
        return nis <= self._gate1

    def _fast_mag(self, m: MagSample) -> bool | None:
        mag = m.mag_frd_gauss
        if type(mag) is not _NDARRAY or (mag.dtype is not _F64 and mag.dtype != _F64) or mag.shape != (3,):
            return None
        nis = _mag_fuse(self.xs, self.P, self._fbuf, self._ibuf, mag)
        if nis < 0.0:
            return None
        self._innovations["mag"] = self._rinnov.item(3)  # K.SMAG
        self._ni_dirty = True
        if nis != nis:
            return False
        self._nis["mag"] = nis
        return nis <= self._gate1

    def _fast_gps(self, s: GpsSample) -> bool | None:
        origin = self._gps_origin
        if origin is None:
            return None
        vel, fix = s.vel_ned_m_s, s.fix_type
        lat, lon, alt, eph, epv = s.lat_deg, s.lon_deg, s.alt_m, s.eph_m, s.epv_m
        if (type(vel) is not _NDARRAY or (vel.dtype is not _F64 and vel.dtype != _F64) or vel.shape != (3,)
                or type(fix) is not int
                or type(lat) is not float or type(lon) is not float or type(alt) is not float
                or type(eph) is not float or type(epv) is not float or fix < 3
                or not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt))):
            return None
        lat0, lon0, alt0, pd0 = origin  # as ``correct_gps``
        try:
            pn = math.radians(lat - lat0) * EARTH_RADIUS_M
            pe = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
            pd = pd0 - (alt - alt0)
        except Exception:  # (an origin of other types): the Python method does and counts exactly what it does
            return None
        try:
            nis = _gps_fuse(self.xs, self.P, self._fbuf, self._ibuf, pn, pe, pd, vel, eph, epv)
        except (TypeError, ValueError, IndexError):  # (a singular innovation covariance: as ``_correct``)
            self._pc[_CI["malformed"]] += 1
            return False
        if nis < 0.0:
            return None
        m = 6 if self._py[K.PY_M] > 4.5 else 3  # the kernel's choice: velocity rows when vel is finite
        innov = self._gps_innov[m]
        self._innovations["gps"] = self._rinnov[K.SGPS] = float(math.sqrt(innov @ innov))  # numpy's dot, as _fuse
        self._ni_dirty = True
        if nis != nis:
            return False
        self._nis["gps"] = nis
        if nis > self._gate[m]:
            return False
        self._t_gps = self._t
        self._fix_fused()
        return True

    def _correct(self, sample) -> bool:
        if isinstance(sample, ImuSample):
            self.predict(sample)
            return True
        if not isinstance(sample, (RangeSample, BaroSample, MagSample, GpsSample, PositionSample)):
            raise TypeError(f"Ekf cannot use a {type(sample).__name__}")
        if not self._initialized:
            return False
        try:
            if isinstance(sample, RangeSample):
                return self.correct_range(sample)
            if isinstance(sample, BaroSample):
                return self.correct_baro(sample)
            if isinstance(sample, MagSample):
                return self.correct_mag(sample)
            if isinstance(sample, PositionSample):
                return self.correct_position(sample)
            return self.correct_gps(sample)
        except (TypeError, ValueError, IndexError):  # malformed fields (wrong shape, not numbers)
            self._pc[_CI["malformed"]] += 1
            return False

    def process(self, sample) -> bool:
        """Route any sample like ``update`` without building a StateEstimate (the hot-loop path); True if
        the sample was used (predicted, fused, or used to initialize/reset a state)."""
        tp = type(sample)
        if tp is ImuSample:
            self.predict(sample)
            return True
        if self._initialized:
            fast = self._fast.get(tp)
            if fast is not None:
                r = fast(sample)
                if r is not None:
                    return r
        return self._correct(sample)

    # ------------------------------------------------------------------------------------ output
    @property
    def rejected(self) -> dict[str, int]:
        """Gated measurements per sensor, and dropped/held samples by reason (a fresh dict)."""
        return dict(self._rejected_cached())

    def _build_rejected(self) -> dict[str, int]:
        """``ROW_COUNTERS`` in order (absent keys left out): the Python-side counters plus the kernel's."""
        pc = self._pc.tolist()
        cnt = self._cnt.tolist()
        for kc, i in _KERNEL_COUNTERS:
            pc[i] += cnt[kc]
        return {k: v for k, v in zip(ROW_COUNTERS, pc, strict=True) if v >= 0}

    def _rejected_cached(self) -> dict[str, int]:
        """The ``rejected`` dict, rebuilt only when a counter changed (callers must not mutate it)."""
        cb = self._counters.tobytes()
        if cb != self._rej_key:
            self._rej_out = self._build_rejected()
            self._rej_key = cb
        return self._rej_out

    def _nan_mask(self, t: float) -> int:
        """``estimate_into``'s mask at ``t``: 0 with a recent GPS/external position (all of p and v reported),
        else N/E velocity kept in drag mode (air-relative, 1) or dropped too (3); N/E position always dropped."""
        c = self.config
        if (t - self._t_gps) <= c.gps_timeout_s or (t - self._t_pos) <= POSITION_TIMEOUT_S:
            return 0
        return 1 if self._drag_mode else 3

    def estimate(self) -> StateEstimate:
        """The current estimate.

        ``euler_rad`` from the quaternion; ``rates_frd_rad_s`` the bias-corrected gyro (Beard eq. 45 LPF if
        ``rate_lpf_cutoff_hz`` > 0); ``pos_ned_m`` N/E are NaN unless GPS was fused within ``gps_timeout_s``
        or an external position within ``POSITION_TIMEOUT_S`` (D is p_d); ``vel_ned_m_s`` N/E are reported in
        drag mode (air-relative without GPS) or with GPS/external position;
        ``cov_diag`` in ``ERR_NAMES`` order (attitude entries: body-frame error angles [rad²]);
        ``nis``/``innovations`` the last value per sensor; ``rejected`` gated counts per sensor plus
        dropped samples by reason; ``healthy`` False before initialization, on non-finite values, or
        when the roll/pitch σ exceeds ``health_att_sigma_max_rad``.

        The three dicts are shared between consecutive estimates while unchanged; do not mutate them.
        """
        c = self.config
        t = self._t
        O = np.empty(K.NEO)  # one private array; the fields below are disjoint views of it
        code = _estimate_into(self.xs, self.P, self._mem, O, self._nan_mask(t),
                              c.health_att_sigma_max_rad ** 2)
        # as ``initialized and finite and max(var_roll, var_pitch) < limit`` (a numpy bool when it gets there)
        healthy = _NP_BOOL[code - 1] if (self._initialized and code) else False
        if self._ni_dirty:
            self._ni_dirty = False
            self._innov_out = dict(self._innovations)
            self._nis_out = dict(self._nis)
        rejected = self._rejected_cached()
        rates = self._rate_lpf.y.copy() if self._rate_lpf is not None else O[20:23]  # K.EO_RATES
        if _SE_SET is None:
            return StateEstimate(
                time_s=t if t == t else 0.0, euler_rad=O[K.EO_EUL:K.EO_EUL + 3], rates_frd_rad_s=rates,
                pd_m=O.item(K.XP + 2), vd_m_s=O.item(K.XV + 2), quat_wxyz=O[K.XQ:K.XQ + 4],
                pos_ned_m=O[K.XP:K.XP + 3], vel_ned_m_s=O[K.XV:K.XV + 3], gyro_bias_frd_rad_s=O[K.XBG:K.XBG + 3],
                accel_bias_z_m_s2=O.item(K.XBAZ), cov_diag=O[K.EO_COV:K.NEO], state_names=ERR_NAMES,
                innovations=self._innov_out, nis=self._nis_out, rejected=rejected, healthy=healthy)
        s_t, s_eu, s_r, s_pd, s_vd, s_q, s_p, s_v, s_bg, s_ba, s_cov, s_nm, s_in, s_nis, s_rej, s_h = _SE_SET
        e = object.__new__(StateEstimate)
        s_t(e, t if t == t else 0.0)
        s_eu(e, O[17:20])  # K.EO_EUL (literal indices: cheaper than attribute lookups)
        s_r(e, rates)
        s_pd(e, O.item(9))  # K.XP + 2
        s_vd(e, O.item(12))  # K.XV + 2
        s_q(e, O[0:4])  # K.XQ
        s_p(e, O[7:10])  # K.XP
        s_v(e, O[10:13])  # K.XV
        s_bg(e, O[4:7])  # K.XBG
        s_ba(e, O.item(13))  # K.XBAZ
        s_cov(e, O[23:39])  # K.EO_COV : K.NEO
        s_nm(e, ERR_NAMES)
        s_in(e, self._innov_out)
        s_nis(e, self._nis_out)
        s_rej(e, rejected)
        s_h(e, healthy)
        return e

    def estimate_row(self, out: np.ndarray | None = None) -> np.ndarray:
        """The estimate as one flat float64 row (``ROW_*`` layout, ``ROW_NAMES``; ``ROW_SIZE`` values), written
        into ``out`` when given. ``state_estimate_from_row`` turns it back into the ``estimate()`` value.
        One compiled call (``K.row_into``) from the mirrored state (``_py``, ``_pc``)."""
        if out is None:
            out = np.empty(ROW_SIZE)
        if _row_into(self.xs, self.P, self._fbuf, self._ibuf, out, self._t):
            raise ValueError(f"an estimate row has {ROW_SIZE} values, got an array of shape {np.shape(out)}")
        if self._rate_lpf is not None:
            out[ROW_RATES:ROW_RATES + 3] = self._rate_lpf.y
        return out
