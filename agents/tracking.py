"""Moving obstacles from the LiDAR: a multi-target tracker of scan clusters.

Per new scan:

1. **Detections.** The scan's clusters (:meth:`agents.avoidance.ScanClusterer.segments`, the
   person's own returns excluded) narrower than ``max_width_m`` (walls and long boxes are
   structure, not targets) become detections: the centre of a disc seen from the sensor is
   the cluster's nearest point pushed back along its ray by the radius, estimated as half the
   cluster's chord (clamped to ``[min_radius_m, max_radius_m]``). With ``pair_legs`` two narrow
   detections closer than ``leg_pair_m`` are one person between them (a shin-height LiDAR sees
   legs).
2. **Prediction.** Each track is a constant-velocity Kalman filter on (x, y, vx, vy) in the
   frame of the robot pose given (odometry or world), with white acceleration noise
   ``accel_std_mps2``; it is predicted to the scan's time. With ``manoeuvre_accel_std_mps2``
   a second, agile model runs beside it in an IMM filter (see ``imm_predict``), so a target
   that turns round is followed within a few scans.
3. **Association.** Track-detection pairs whose Mahalanobis distance under the innovation
   covariance is inside the ``gate_chi2`` gate (2 degrees of freedom) are assigned greedily,
   nearest first (deterministic; with gated, sparse targets it matches the optimal assignment
   nearly always, and costs no solver).
4. **Management.** An unassigned detection starts a tentative track; it is confirmed after
   ``confirm_hits`` updates; a track not updated for ``delete_after_s`` (a tentative one: one
   scan) is deleted. Ids are never reused within an episode.

The tracks' positions, velocities and covariances are what a controller needs to predict
moving obstacles (``Track.predict(dt)``, with a position uncertainty that grows with time).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from accompany_gym.compiled import fma, hypot, py_clamp, py_max
from accompany_gym.config_base import ConfigBase, ConfigError, _at_most, _positive
from accompany_gym.geometry import body_to_world, world_to_body
from accompany_gym.observation import ScanPoints
from agents.avoidance import ScanClusterer, _groups_kernel


@dataclass(frozen=True)
class TrackerConfig(ConfigBase):
    """The tracker's settings (SI units)."""

    cluster_gap_m: float = 0.3
    person_exclusion_m: float = 0.45
    max_width_m: float = 1.0
    min_radius_m: float = 0.05
    max_radius_m: float = 0.4
    pair_legs: bool = False
    leg_pair_m: float = 0.45
    # Tuned on SideBySideCrowd-v0 / SideBySideCrossing-v0 (python -m eval.tracking): coasting
    # longer than 0.3 s made most false tracks; a walker's centre jitters by ~0.1 m scan to scan.
    measurement_std_m: float = 0.1
    accel_std_mps2: float = 0.7
    initial_speed_std_mps: float = 2.0
    gate_chi2: float = 13.8  # 99.9 % for 2 degrees of freedom
    confirm_hits: int = 3
    delete_after_s: float = 0.3
    #: Returns this many missing beams apart (and within ``cluster_gap_m``) stay one cluster:
    #: the simulated LiDAR drops 1 % of its beams, so an object 50 beams wide is cut in two
    #: in 40 % of the scans without it (two tracks, neither with its velocity). 0: none.
    bridge_missing_beams: int = 0
    #: A second constant-velocity model with this white acceleration [m/s^2], mixed with the
    #: first by an interacting-multiple-model (IMM) filter: a target that turns round (a
    #: shuttling disc, a walker stepping back) is followed within a few scans, where the one
    #: model (``accel_std_mps2``) needs over a second. 0: one model (the default).
    manoeuvre_accel_std_mps2: float = 0.0
    #: The IMM's switching rates between the models [1/s]: into the manoeuvre, and out of it.
    manoeuvre_enter_hz: float = 0.5
    manoeuvre_leave_hz: float = 2.0

    def __post_init__(self) -> None:
        _positive(
            self,
            "cluster_gap_m",
            "max_width_m",
            "min_radius_m",
            "max_radius_m",
            "leg_pair_m",
            "measurement_std_m",
            "accel_std_mps2",
            "initial_speed_std_mps",
            "gate_chi2",
            "delete_after_s",
        )
        _at_most(self, 5.0, "delete_after_s")
        if self.confirm_hits < 1:
            raise ConfigError(f"TrackerConfig.confirm_hits must be >= 1, got {self.confirm_hits}")
        _positive(self, "manoeuvre_enter_hz", "manoeuvre_leave_hz")
        m = self.manoeuvre_accel_std_mps2
        if not (m == 0.0 or (math.isfinite(m) and m > self.accel_std_mps2)):
            raise ConfigError(
                "TrackerConfig.manoeuvre_accel_std_mps2 must be 0 (one model) or a finite "
                f"acceleration above accel_std_mps2 ({self.accel_std_mps2}), got {m!r}"
            )
        b = self.bridge_missing_beams
        if isinstance(b, bool) or not isinstance(b, numbers.Integral) or not 0 <= b <= 10:
            raise ConfigError(
                "TrackerConfig.bridge_missing_beams must be an integer in 0..10, got "
                f"{self.bridge_missing_beams!r}"
            )


@dataclass
class Track:
    """One tracked target: state (x, y, vx, vy) [m, m/s], its covariance, and bookkeeping."""

    id: int
    x: np.ndarray  # (4,)
    P: np.ndarray  # (4, 4)
    t_s: float  # time of the state
    radius_m: float
    hits: int = 1
    confirmed: bool = False
    last_update_s: float = 0.0
    #: With the IMM (``TrackerConfig.manoeuvre_accel_std_mps2 > 0``): each model's state
    #: (2, 4), covariance (2, 4, 4) and probability (2,), the manoeuvre model second;
    #: ``x`` and ``P`` are then their mixture's mean and covariance.
    xm: np.ndarray | None = None
    Pm: np.ndarray | None = None
    mu: np.ndarray | None = None

    @property
    def manoeuvre_probability(self) -> float:
        """The IMM's probability that the target is manoeuvring now (0 with one model)."""
        return 0.0 if self.mu is None else float(self.mu[1])

    @property
    def position(self) -> tuple[float, float]:
        return float(self.x[0]), float(self.x[1])

    @property
    def velocity(self) -> tuple[float, float]:
        return float(self.x[2]), float(self.x[3])

    def predict(self, dt: float, accel_std_mps2: float) -> tuple[np.ndarray, np.ndarray]:
        """The state and covariance ``dt`` ahead under the constant-velocity model."""
        return _cv_predict(self.x, self.P, float(dt), float(accel_std_mps2))

    @property
    def velocity_std_mps(self) -> float:
        """The larger standard deviation of the velocity now [m/s]."""
        return _max_std(self.P, 2)

    def position_std_m(self, dt: float = 0.0, accel_std_mps2: float = 2.0) -> float:
        """The larger standard deviation of the position ``dt`` ahead [m]."""
        _, P = self.predict(dt, accel_std_mps2)
        return _max_std(P, 0)


def _max_std(P: np.ndarray, k: int) -> float:
    """The square root of the larger eigenvalue of the symmetric 2x2 block ``P[k:k+2, k:k+2]``
    (closed form; ``tests/test_tracking.py`` checks it against ``numpy.linalg.eigvalsh``)."""
    a, b, c = float(P[k, k]), float(P[k, k + 1]), float(P[k + 1, k + 1])
    half = 0.5 * (a - c)
    return math.sqrt(max(0.5 * (a + c) + math.hypot(half, b), 0.0))


def _cv(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant-velocity transition and white-acceleration process noise over ``dt``."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    g = np.array([[0.5 * dt * dt, 0.0], [0.0, 0.5 * dt * dt], [dt, 0.0], [0.0, dt]])
    return F, (q * q) * (g @ g.T)


_H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
_I4 = np.eye(4)


# ----------------------------------------------------------------------------- compiled filter
#
# The filter's algebra compiled, rounding as numpy's ``@`` does on this machine (OpenBLAS's
# Haswell kernels, :func:`accompany_gym.compiled.blas_like_haswell`): a matrix product's entry
# is an ``fma`` chain over the inner index in order, from +0 (dgemm); a 4-vector product's is
# the two pairs (0, 2) and (1, 3) summed plainly, then added to +0 (dgemv); a 2-vector product's
# ``fma(a0, x0, a1 x1)`` added to +0. tests/test_tracking.py checks them against the numpy
# expressions below (``_cv``, ``_correct_numpy``) bit for bit, signed zeros included; a
# Python call of numpy's small products costs ~1 us each, and a step ran ~25 of them per track.


@njit(cache=True)
def _gemm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n, k = a.shape
    m = b.shape[1]
    c = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for l in range(k):
                s = fma(a[i, l], b[l, j], s)
            c[i, j] = s
    return c


@njit(cache=True)
def _gemv4(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    c = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        c[i] = ((a[i, 0] * x[0] + a[i, 2] * x[2]) + (a[i, 1] * x[1] + a[i, 3] * x[3])) + 0.0
    return c


@njit(cache=True)
def _gemv2(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    c = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        c[i] = fma(a[i, 0], x[0], a[i, 1] * x[1]) + 0.0
    return c


@njit(cache=True)
def _cv_predict(x: np.ndarray, P: np.ndarray, dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """``F @ x, F @ P @ F.T + Q`` with ``F, Q = _cv(dt, q)``."""
    F = np.eye(4)
    F[0, 2] = dt
    F[1, 3] = dt
    g = np.zeros((4, 2))
    g[0, 0] = g[1, 1] = 0.5 * dt * dt
    g[2, 0] = g[3, 1] = dt
    Q = (q * q) * _gemm(g, g.T.copy())
    return _gemv4(F, x), _gemm(_gemm(F, P), F.T.copy()) + Q


@njit(cache=True)
def _kalman_correct(
    x: np.ndarray, P: np.ndarray, zx: float, zy: float, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The position measurement (zx, zy) with covariance R, Joseph form (``_correct_numpy``)."""
    S = P[:2, :2] + R
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    S_inv = np.empty((2, 2))
    S_inv[0, 0] = S[1, 1] / det
    S_inv[0, 1] = -S[0, 1] / det
    S_inv[1, 0] = -S[1, 0] / det
    S_inv[1, 1] = S[0, 0] / det
    K = _gemm(P[:, :2], S_inv)
    nu = np.empty(2)
    nu[0] = zx - x[0]
    nu[1] = zy - x[1]
    H = np.zeros((2, 4))
    H[0, 0] = H[1, 1] = 1.0
    IKH = np.eye(4) - _gemm(K, H)
    KR = _gemm(K, R)
    return x + _gemv2(K, nu), _gemm(_gemm(IKH, P), IKH.T.copy()) + _gemm(KR, K.T.copy())


def _correct_numpy(
    x: np.ndarray, P: np.ndarray, zx: float, zy: float, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The reference of :func:`_kalman_correct`, in numpy."""
    S = P[:2, :2] + R
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    S_inv = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / det
    K = P[:, :2] @ S_inv  # P H^T S^-1
    nu = np.array([zx - x[0], zy - x[1]])
    IKH = _I4 - K @ _H
    return x + K @ nu, IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric positive


@njit(cache=True)
def _inv2(S: np.ndarray) -> np.ndarray:
    """``np.linalg.inv`` of a 2x2 matrix, rounding as it does here (LAPACK's ``dgesv`` on the
    identity, as OpenBLAS runs it: partial pivoting, the pivots' reciprocals multiplied, no
    ``fma``); tests/test_tracking.py checks it bit for bit on random matrices."""
    a00, a01, a10, a11 = S[0, 0], S[0, 1], S[1, 0], S[1, 1]
    swap = abs(a10) > abs(a00)
    if swap:
        a00, a01, a10, a11 = a10, a11, a00, a01
    r00 = 1.0 / a00
    low = a10 * r00
    r11 = 1.0 / (a11 - low * a01)
    out = np.empty((2, 2))
    for j in range(2):
        b0 = 1.0 if j == 0 else 0.0
        b1 = 1.0 - b0
        if swap:
            b0, b1 = b1, b0
        x1 = (b1 - low * b0) * r11
        out[0, j] = (b0 - a01 * x1) * r00
        out[1, j] = x1
    return out


@njit(cache=True)
def _person_correct(
    x: np.ndarray, P: np.ndarray, zx: float, zy: float, s2: float
) -> tuple[np.ndarray, np.ndarray]:
    """The person filter's position measurement (variance ``s2`` per axis), Joseph form
    (``_person_correct_numpy``, bit for bit)."""
    S = np.empty((2, 2))
    S[0, 0] = P[0, 0] + s2
    S[0, 1] = P[0, 1] + 0.0
    S[1, 0] = P[1, 0] + 0.0
    S[1, 1] = P[1, 1] + s2
    K = _gemm(P[:, :2].copy(), _inv2(S))
    nu = np.empty(2)
    nu[0] = zx - x[0]
    nu[1] = zy - x[1]
    H = np.zeros((2, 4))
    H[0, 0] = H[1, 1] = 1.0
    IKH = np.eye(4) - _gemm(K, H)
    KK = _gemm(K, K.T.copy())
    return x + _gemv2(K, nu), _gemm(_gemm(IKH, P), IKH.T.copy()) + s2 * KK


def _person_correct_numpy(
    x: np.ndarray, P: np.ndarray, zx: float, zy: float, s2: float
) -> tuple[np.ndarray, np.ndarray]:
    """The reference of :func:`_person_correct`, in numpy."""
    S = P[:2, :2] + s2 * np.eye(2)
    K = P[:, :2] @ np.linalg.inv(S)
    x = x + K @ (np.array([zx, zy]) - x[:2])
    IKH = _I4 - K @ _H
    return x, IKH @ P @ IKH.T + s2 * (K @ K.T)  # Joseph form


# ----------------------------------------------------------------------------- IMM
#
# Two constant-velocity models (white acceleration q0 < q1) mixed as in Blom & Bar-Shalom's
# interacting multiple model filter: per scan, (1) mixing: model j starts from the mixture of
# the models' estimates weighted by mu_i p_ij / c_j, c_j = sum_i mu_i p_ij; (2) each model
# predicts with its own noise; (3) a measurement corrects each model, and the probabilities
# become c_j L_j / sum_k c_k L_k with L_j the model's innovation likelihood; without one they
# are c_j. The output is the moment-matched mixture. tests/test_tracking.py checks it against
# the exact Bayesian posterior of one step (dense conditioning of each model's joint Gaussian)
# and, with equal noises, against the one-model filter.


def imm_transition(dt: float, enter_hz: float, leave_hz: float) -> np.ndarray:
    """The Markov matrix p_ij (row: from model i) over ``dt``: ``expm(G dt)`` of the two-state
    chain with rates ``enter_hz`` (0 -> 1) and ``leave_hz`` (1 -> 0), in closed form."""
    total = enter_hz + leave_hz
    f = -math.expm1(-total * dt) / total
    pe, pl = enter_hz * f, leave_hz * f
    return np.array([[1.0 - pe, pe], [pl, 1.0 - pl]])


def imm_mixture(xm: np.ndarray, Pm: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean and covariance of the Gaussian mixture with weights ``w`` (summing to 1)."""
    x = w @ xm
    P = np.zeros_like(Pm[0])
    for i in range(len(w)):
        d = xm[i] - x
        P += w[i] * (Pm[i] + np.outer(d, d))
    return x, 0.5 * (P + P.T)


def imm_predict(
    xm: np.ndarray, Pm: np.ndarray, mu: np.ndarray, dt: float, qs: tuple[float, float],
    trans: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mixing and each model's prediction ``dt`` ahead: (states, covariances, c_j)."""
    c = trans.T @ mu
    xp = np.empty_like(xm)
    Pp = np.empty_like(Pm)
    for j in range(len(mu)):
        w = trans[:, j] * mu / c[j] if c[j] > 0 else mu
        x0, P0 = imm_mixture(xm, Pm, w)
        xp[j], Pp[j] = _cv_predict(x0, P0, float(dt), float(qs[j]))
    return xp, Pp, c


def imm_correct(
    xm: np.ndarray, Pm: np.ndarray, c: np.ndarray, zx: float, zy: float, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each model corrected by the position (zx, zy); the models' new probabilities."""
    xc = np.empty_like(xm)
    Pc = np.empty_like(Pm)
    log_l = np.empty(len(c))
    for j in range(len(c)):
        S = Pm[j][:2, :2] + R
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        n0, n1 = zx - xm[j][0], zy - xm[j][1]
        m2 = (S[1, 1] * n0 * n0 - 2.0 * S[0, 1] * n0 * n1 + S[0, 0] * n1 * n1) / det
        log_l[j] = -0.5 * m2 - 0.5 * math.log(det) - math.log(2.0 * math.pi)
        xc[j], Pc[j] = _kalman_correct(xm[j], Pm[j], zx, zy, R)
    w = c * np.exp(log_l - log_l.max())
    return xc, Pc, w / w.sum()


@dataclass
class Detection:
    """A target's centre (x, y) in the tracking frame and its radius estimate [m]."""

    x: float
    y: float
    radius_m: float


@dataclass
class MultiTargetTracker:
    """Tracks scan clusters (see the module docstring).

    Args:
        angles: beam angles of the scan in the sensor frame [rad].
        max_range_m: the scan's "no return" value.
        cfg: the settings.
        mount_pose: the LiDAR's pose in the robot frame.
    """

    angles: np.ndarray
    max_range_m: float
    cfg: TrackerConfig = field(default_factory=TrackerConfig)
    mount_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        c = self.cfg
        self._clusterer = ScanClusterer(
            self.angles, self.max_range_m, c.person_exclusion_m, c.cluster_gap_m, self.mount_pose
        )
        self.reset()

    def reset(self) -> None:
        self.tracks: list[Track] = []
        self._next_id = 0
        self._last_scan: bytes | None = None

    @property
    def confirmed(self) -> list[Track]:
        return [t for t in self.tracks if t.confirmed]

    # ------------------------------------------------------------------ detections

    def detect(
        self,
        ranges: np.ndarray,
        robot_pose: tuple[float, float, float],
        person_xy_robot: tuple[float, float] | None = None,
    ) -> list[Detection]:
        """The scan's compact clusters as target centres in the frame of ``robot_pose``."""
        c = self.cfg
        rx, ry, ryaw = robot_pose
        cy, sy = math.cos(ryaw), math.sin(ryaw)
        cl = self._clusterer
        xs, ys, valid = cl._points(np.asarray(ranges, dtype=np.float64), person_xy_robot)
        found = _detections_kernel(
            xs, ys, valid, cl.gap, cl.full_circle, float(self.mount_pose[0]),
            float(self.mount_pose[1]), c.max_width_m, c.min_radius_m, c.max_radius_m,
            c.bridge_missing_beams,
        )  # fmt: skip
        out: list[tuple[float, float, float]] = [(a, b, rad) for a, b, rad in found.tolist()]
        if c.pair_legs:
            out = _pair_legs(out, c.leg_pair_m)
        return [Detection(rx + cy * x - sy * y, ry + sy * x + cy * y, r) for x, y, r in out]

    # ------------------------------------------------------------------ tracking

    def update(
        self,
        t_s: float,
        ranges: np.ndarray,
        robot_pose: tuple[float, float, float],
        person_xy_robot: tuple[float, float] | None = None,
    ) -> list[Track]:
        """One scan taken at ``t_s`` with the robot at ``robot_pose``; returns the confirmed
        tracks. A scan already seen (the same ranges) only predicts nothing and returns."""
        key = np.asarray(ranges).tobytes()
        if key == self._last_scan:
            return self.confirmed
        self._last_scan = key
        c = self.cfg
        dets = self.detect(ranges, robot_pose, person_xy_robot)
        R = (c.measurement_std_m**2) * np.eye(2)
        # Predict every track to the scan's time.
        for tr in self.tracks:
            dt = t_s - tr.t_s
            if dt > 0:
                if tr.mu is not None:
                    self._imm_predict(tr, dt)
                else:
                    tr.x, tr.P = tr.predict(dt, c.accel_std_mps2)
                tr.t_s = t_s
        # Gated pairs, nearest (Mahalanobis) first.
        pairs = []
        r2 = c.measurement_std_m**2
        for i, tr in enumerate(self.tracks):
            # The innovation covariance S = H P H^T + R = P[:2, :2] + R, inverted in closed form.
            s00, s01, s11 = float(tr.P[0, 0]) + r2, float(tr.P[0, 1]), float(tr.P[1, 1]) + r2
            det = s00 * s11 - s01 * s01
            x0, x1 = float(tr.x[0]), float(tr.x[1])
            for j, d in enumerate(dets):
                n0, n1 = d.x - x0, d.y - x1
                m2 = (s11 * n0 * n0 - 2.0 * s01 * n0 * n1 + s00 * n1 * n1) / det
                if m2 <= c.gate_chi2:
                    pairs.append((m2, i, j))
        pairs.sort()
        used_t: set[int] = set()
        used_d: set[int] = set()
        for _, i, j in pairs:
            if i in used_t or j in used_d:
                continue
            used_t.add(i)
            used_d.add(j)
            self._correct(self.tracks[i], dets[j], R, t_s)
        # Births and deaths.
        for j, d in enumerate(dets):
            if j not in used_d:
                self._birth(d, t_s)
        self.tracks = [
            tr
            for tr in self.tracks
            if (t_s - tr.last_update_s) <= (c.delete_after_s if tr.confirmed else 1e-9)
        ]
        return self.confirmed

    def _imm_predict(self, tr: Track, dt: float) -> None:
        c = self.cfg
        assert tr.xm is not None and tr.Pm is not None and tr.mu is not None
        trans = imm_transition(dt, c.manoeuvre_enter_hz, c.manoeuvre_leave_hz)
        qs = (c.accel_std_mps2, c.manoeuvre_accel_std_mps2)
        tr.xm, tr.Pm, tr.mu = imm_predict(tr.xm, tr.Pm, tr.mu, dt, qs, trans)
        tr.x, tr.P = imm_mixture(tr.xm, tr.Pm, tr.mu)  # until a detection corrects it

    def _correct(self, tr: Track, d: Detection, R: np.ndarray, t_s: float) -> None:
        if tr.mu is not None:
            assert tr.xm is not None and tr.Pm is not None
            tr.xm, tr.Pm, tr.mu = imm_correct(tr.xm, tr.Pm, tr.mu, float(d.x), float(d.y), R)
            tr.x, tr.P = imm_mixture(tr.xm, tr.Pm, tr.mu)
        else:
            tr.x, tr.P = _kalman_correct(tr.x, tr.P, float(d.x), float(d.y), R)
        tr.radius_m = 0.8 * tr.radius_m + 0.2 * d.radius_m
        tr.hits += 1
        tr.last_update_s = t_s
        if tr.hits >= self.cfg.confirm_hits:
            tr.confirmed = True

    def _birth(self, d: Detection, t_s: float) -> None:
        c = self.cfg
        s2 = c.measurement_std_m**2
        v2 = c.initial_speed_std_mps**2
        tr = Track(
            id=self._next_id,
            x=np.array([d.x, d.y, 0.0, 0.0]),
            P=np.diag([s2, s2, v2, v2]),
            t_s=t_s,
            radius_m=d.radius_m,
            confirmed=c.confirm_hits <= 1,
            last_update_s=t_s,
        )
        if c.manoeuvre_accel_std_mps2 > 0:
            # Born with the models' stationary probabilities.
            p1 = c.manoeuvre_enter_hz / (c.manoeuvre_enter_hz + c.manoeuvre_leave_hz)
            tr.xm = np.stack([tr.x, tr.x])
            tr.Pm = np.stack([tr.P, tr.P])
            tr.mu = np.array([1.0 - p1, p1])
        self._next_id += 1
        self.tracks.append(tr)


@njit(cache=True, inline="always")
def _nearest_return(gx: np.ndarray, gy: np.ndarray, mx: float, my: float) -> tuple[int, float]:
    """The index of the return nearest the sensor at ``(mx, my)`` (the first of equals) and
    its distance (the C library's ``hypot``, as ``np.hypot`` and ``np.argmin``)."""
    k = 0
    best = math.hypot(gx[0] - mx, gy[0] - my)
    for j in range(1, len(gx)):
        d = math.hypot(gx[j] - mx, gy[j] - my)
        if d < best:
            best = d
            k = j
    return k, best


@njit(cache=True)
def _detections_kernel(
    x: np.ndarray,
    y: np.ndarray,
    valid: np.ndarray,
    gap: float,
    full_circle: bool,
    mx: float,
    my: float,
    max_width: float,
    min_radius: float,
    max_radius: float,
    bridge: int = 0,
) -> np.ndarray:
    """The detections of one scan, (N, 3) rows (x, y, radius) in the robot frame, in the
    order of the clusters (:func:`agents.avoidance._groups_kernel`, the split every
    ``ScanClusterer`` uses, ``bridge`` missing beams bridged): the per-cluster loop of
    ``MultiTargetTracker.detect`` compiled, in its arithmetic (CPython's ``math.hypot`` for
    the chord, the C library's for numpy's ``np.hypot`` to the sensor, the builtins' min and
    max); tests/test_tracking.py checks it against that loop, bit for bit."""
    idx, order, bounds = _groups_kernel(x, y, valid, gap, full_circle, bridge)
    px = x[idx]
    py = y[idx]
    out = np.empty((len(bounds) - 1, 3))
    m = 0
    for i in range(len(bounds) - 1):
        g = order[bounds[i] : bounds[i + 1]]
        gx = px[g]
        gy = py[g]
        width = hypot(gx[-1] - gx[0], gy[-1] - gy[0])
        if width > max_width:
            continue
        radius = py_clamp(0.5 * width, min_radius, max_radius)
        k, best = _nearest_return(gx, gy, mx, my)
        dk = py_max(best, 1e-9)
        ux = (gx[k] - mx) / dk
        uy = (gy[k] - my) / dk
        out[m, 0] = gx[k] + radius * ux
        out[m, 1] = gy[k] + radius * uy
        out[m, 2] = radius
        m += 1
    return out[:m]


@njit(cache=True)
def _person_detections_kernel(
    x: np.ndarray,
    y: np.ndarray,
    valid: np.ndarray,
    gap: float,
    full_circle: bool,
    mx: float,
    my: float,
    max_width: float,
    radius: float,
    rx: float,
    ry: float,
    cy: float,
    sy: float,
) -> np.ndarray:
    """:meth:`PersonScanTracker.detections`' per-cluster loop compiled, (N, 2) centres in the
    tracking frame (the robot at ``(rx, ry)``, heading cosine and sine ``cy, sy``): the
    clusters of :func:`agents.avoidance._groups_kernel`, those at most ``max_width`` wide
    (CPython's ``math.hypot`` for the chord), each one's return nearest the sensor (the C
    library's ``hypot``, as ``np.hypot``) pushed back along its ray by ``radius``;
    tests/test_tracking.py checks it against the Python loop it replaced, bit for bit."""
    idx, order, bounds = _groups_kernel(x, y, valid, gap, full_circle)
    px = x[idx]
    py = y[idx]
    out = np.empty((len(bounds) - 1, 2))
    m = 0
    for i in range(len(bounds) - 1):
        g = order[bounds[i] : bounds[i + 1]]
        gx = px[g]
        gy = py[g]
        if hypot(gx[-1] - gx[0], gy[-1] - gy[0]) > max_width:
            continue
        k, best = _nearest_return(gx, gy, mx, my)
        dk = py_max(best, 1e-9)
        bx = gx[k] + radius * (gx[k] - mx) / dk
        by = gy[k] + radius * (gy[k] - my) / dk
        out[m, 0] = rx + cy * bx - sy * by
        out[m, 1] = ry + sy * bx + cy * by
        m += 1
    return out[:m]


def _pair_legs(
    dets: list[tuple[float, float, float]], max_gap_m: float
) -> list[tuple[float, float, float]]:
    """Narrow detections closer than ``max_gap_m`` merged in pairs (closest first) into one
    at their midpoint, with the radius of the pair."""
    narrow = [i for i, (_, _, r) in enumerate(dets) if r <= 0.12]
    pairs = sorted(
        (math.hypot(dets[i][0] - dets[j][0], dets[i][1] - dets[j][1]), i, j)
        for a, i in enumerate(narrow)
        for j in narrow[a + 1 :]
    )
    used: set[int] = set()
    out = []
    for gap, i, j in pairs:
        if gap > max_gap_m or i in used or j in used:
            continue
        used |= {i, j}
        (xi, yi, ri), (xj, yj, rj) = dets[i], dets[j]
        out.append((0.5 * (xi + xj), 0.5 * (yi + yj), 0.5 * gap + max(ri, rj)))
    out += [d for k, d in enumerate(dets) if k not in used]
    return out


def tracks_in_robot_frame(
    tracks: list[Track], t_s: float, robot_pose: tuple[float, float, float]
) -> np.ndarray:
    """The tracks predicted to ``t_s`` (constant velocity) in the frame of ``robot_pose`` (the
    pose in the tracks' own frame): (N, 6) rows (x [m], y [m], vx [m/s], vy [m/s], radius [m],
    velocity std [m/s]), in the order of ``tracks``."""
    out = np.empty((len(tracks), 6))
    px, py, pyaw = robot_pose
    for i, tr in enumerate(tracks):
        dt = t_s - tr.t_s
        wx, wy = tr.x[0] + tr.x[2] * dt, tr.x[1] + tr.x[3] * dt
        bx, by = world_to_body(wx, wy, px, py, pyaw)
        vx, vy = world_to_body(tr.x[2], tr.x[3], 0.0, 0.0, pyaw)  # a direction: rotate only
        out[i] = (bx, by, vx, vy, tr.radius_m, tr.velocity_std_mps)
    return out



@dataclass(frozen=True)
class PersonScanConfig(ConfigBase):
    """How :class:`PersonScanTracker` finds the person in the LiDAR scan (SI units)."""

    #: A detection is the person's when within this of where they are (the EMTM's estimate
    #: while it has them) ...
    gate_m: float = 0.5
    #: ... or, while the EMTM has lost them, of the filter's prediction, the gate growing at
    #: this rate with the time since the last detection, up to ``max_gate_m``.
    gate_growth_mps: float = 0.5
    max_gate_m: float = 1.0
    #: Clusters wider than this are not a person (walls, boxes, two people side by side).
    max_width_m: float = 0.8
    cluster_gap_m: float = 0.3
    measurement_std_m: float = 0.05
    accel_std_mps2: float = 1.0
    initial_speed_std_mps: float = 2.0

    def __post_init__(self) -> None:
        _positive(
            self, "gate_m", "max_gate_m", "max_width_m", "cluster_gap_m", "measurement_std_m",
            "accel_std_mps2", "initial_speed_std_mps",
        )
        if self.gate_growth_mps < 0:
            raise ConfigError(
                f"PersonScanConfig.gate_growth_mps must be >= 0, got {self.gate_growth_mps}"
            )
        if self.max_gate_m < self.gate_m:
            raise ConfigError(
                f"PersonScanConfig.max_gate_m ({self.max_gate_m}) must be >= gate_m ({self.gate_m})"
            )


class PersonScanTracker:
    """The person as a LiDAR target: a constant-velocity Kalman filter on (x, y, vx, vy) in
    the odometry frame, fed with the scan's cluster nearest to where the person is.

    The EMTM reaches 4 m (and grows noisy well before); the LiDAR sees 10 m. While the EMTM
    has the person, each new scan's detection nearest to its estimate (within ``gate_m``)
    updates the filter, so its position and velocity are the LiDAR's when the EMTM loses them;
    from then on the detection nearest to the filter's own prediction does, within a gate
    that grows with the time since the last one. A detection is a compact cluster (at most
    ``max_width_m`` wide), its centre the nearest return pushed back along its ray by the
    person's radius. A person pressed against a wall or walking shoulder to shoulder with
    someone is one wide cluster: no detection, the filter predicts on.
    """

    def __init__(
        self,
        angles: np.ndarray,
        max_range_m: float,
        person_radius_m: float,
        cfg: PersonScanConfig | None = None,
        mount_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.cfg = cfg or PersonScanConfig()
        self.person_radius_m = float(person_radius_m)
        self.mount_pose = mount_pose
        self._scan = ScanPoints(angles, max_range_m, mount_pose)
        a = self._scan.angles
        self._full_circle = len(a) > 1 and abs((a[-1] - a[0]) + (a[1] - a[0]) - 2 * math.pi) < 1e-6
        self.reset()

    def config_key(self) -> tuple[Any, ...]:
        """Everything that fixes the filter's states: two trackers with equal keys fed the
        same scans, poses and times follow the same person (so one can serve two users)."""
        return (
            self.cfg,
            self.person_radius_m,
            tuple(float(v) for v in self.mount_pose),
            self._scan.angles.tobytes(),
            self._scan.no_return,
        )

    def reset(self) -> None:
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.t_s = 0.0
        #: Time of the last detection (-inf: none yet).
        self.last_hit_s = -math.inf
        self._key: bytes | None = None

    def detections(
        self,
        ranges: np.ndarray,
        robot_pose: tuple[float, float, float],
        near_xy: tuple[float, float] | None = None,
        within_m: float = math.inf,
    ) -> list[tuple[float, float]]:
        """The scan's compact clusters as disc centres (the person's radius) in the frame of
        ``robot_pose``; with ``near_xy`` only those of the returns within ``within_m`` of it
        (plus ``2 max_width_m``, so that a wall cut off by that circle still counts as wide)
        are formed: the person is looked for near where they are, not in the whole scan."""
        c = self.cfg
        scan = self._scan
        r = np.asarray(ranges, dtype=np.float64)
        x, y, keep = scan.points(r)
        rx, ry, ryaw = robot_pose
        cy, sy = math.cos(ryaw), math.sin(ryaw)
        if near_xy is not None:
            # The reference in the robot frame.
            dx, dy = near_xy[0] - rx, near_xy[1] - ry
            qx, qy = cy * dx + sy * dy, -sy * dx + cy * dy
            reach = within_m + 2.0 * c.max_width_m
            keep &= (x - qx) ** 2 + (y - qy) ** 2 <= reach * reach
        found = _person_detections_kernel(
            x, y, keep, c.cluster_gap_m, self._full_circle, float(self.mount_pose[0]),
            float(self.mount_pose[1]), c.max_width_m, self.person_radius_m, rx, ry, cy, sy,
        )  # fmt: skip
        return [(a, b) for a, b in found.tolist()]

    def update(
        self,
        t_s: float,
        ranges: np.ndarray,
        robot_pose: tuple[float, float, float],
        person_xy: tuple[float, float] | None = None,
    ) -> bool:
        """One step: a new scan (the same ranges as the last call: nothing to do) taken at
        ``t_s`` with the robot at ``robot_pose`` (odometry frame); ``person_xy``: where the
        EMTM has the person (None: lost). Returns whether the person was detected."""
        key = np.asarray(ranges).tobytes()
        if key == self._key:
            return False
        self._key = key
        c = self.cfg
        if person_xy is not None:
            ref, gate = person_xy, c.gate_m
        elif self.x is not None:
            ref = self.state(t_s)[:2]  # type: ignore[index]
            gate = min(c.gate_m + c.gate_growth_mps * (t_s - self.last_hit_s), c.max_gate_m)
        else:
            return False
        best, best_d = None, gate
        for dx, dy in self.detections(ranges, robot_pose, ref, gate):
            dist = math.hypot(dx - ref[0], dy - ref[1])
            if dist <= best_d:
                best, best_d = (dx, dy), dist
        if best is None:
            return False
        if self.x is not None:
            px, py = self.state(t_s)[:2]  # type: ignore[index]
            if math.hypot(best[0] - px, best[1] - py) > gate:
                self.x = None  # the filter had drifted off the person: start again on them
        self.observe(t_s, best)
        return True

    def observe(self, t_s: float, xy: tuple[float, float]) -> None:
        """The filter's predict-and-correct with the person's position ``xy`` measured at
        ``t_s`` (the first one starts it, at rest with ``initial_speed_std_mps``)."""
        c = self.cfg
        s2 = c.measurement_std_m**2
        z = np.array([float(xy[0]), float(xy[1])])
        if self.x is None or self.P is None:
            v2 = c.initial_speed_std_mps**2
            self.x = np.array([z[0], z[1], 0.0, 0.0])
            self.P = np.diag([s2, s2, v2, v2])
        else:
            if t_s > self.t_s:
                self.x, self.P = _cv_predict(self.x, self.P, t_s - self.t_s, c.accel_std_mps2)
            self.x, self.P = _person_correct(self.x, self.P, float(z[0]), float(z[1]), s2)
        self.t_s = t_s
        self.last_hit_s = t_s

    def state(self, t_s: float) -> tuple[float, float, float, float] | None:
        """(x, y, vx, vy) predicted to ``t_s`` (constant velocity); None before a detection."""
        if self.x is None:
            return None
        dt = t_s - self.t_s
        x, y, vx, vy = (float(v) for v in self.x)
        return x + vx * dt, y + vy * dt, vx, vy


def crossing_slope(deg: float) -> float:
    """The slope that says a velocity (robot frame, x along the heading) crosses the robot's
    heading at least ``deg`` steeply: ``|vy| >= slope |vx|``. 0 for 0 degrees: every track."""
    return math.tan(math.radians(deg))


def moving_track_at_points(
    points_xy: np.ndarray,
    robot_pose: tuple[float, float, float],
    tracks: list[Track],
    t_s: float,
    match_m: float,
    min_speed_mps: float,
    crossing_slope: float,
    passer_min_speed_mps: float = math.inf,
) -> np.ndarray:
    """Per point (robot frame, (N, 2)): the velocity in the robot frame and its standard
    deviation, (vx, vy, std), of the nearest track predicted to ``t_s`` (constant velocity) whose
    centre lies within its radius + ``match_m`` of the point and which moves faster than
    ``min_speed_mps`` and crosses the robot's heading (``|vy| >= crossing_slope |vx|``); zeros
    where none does. A fourth column is 1 where the point's track moves along the heading
    (velocity columns 0) at ``passer_min_speed_mps`` or faster: a passer-by at walking pace,
    the same way or oncoming; else 0. (N, 4). The tracks run in the frame of ``robot_pose``
    (odometry)."""
    n = len(tracks)
    states = np.array([tr.x for tr in tracks]).reshape(n, 4)
    times = np.array([tr.t_s for tr in tracks], dtype=np.float64)
    radii = np.array([tr.radius_m for tr in tracks], dtype=np.float64)
    stds = np.array([tr.velocity_std_mps for tr in tracks], dtype=np.float64)
    where = _where_kernel(states, times, radii, stds, float(t_s), float(match_m))
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    return _match_kernel(
        pts, robot_pose, where, min_speed_mps, crossing_slope, float(passer_min_speed_mps)
    )


@njit(cache=True)
def _where_kernel(
    states: np.ndarray,
    times: np.ndarray,
    radii: np.ndarray,
    stds: np.ndarray,
    t_s: float,
    match_m: float,
) -> np.ndarray:
    """Per track the row :func:`_match_kernel` reads: its position predicted to ``t_s``, its
    matching reach, speed (CPython's ``math.hypot``), velocity and velocity std, in the
    arithmetic of the Python loop it replaced (tests/test_tracking.py checks it, bit for
    bit)."""
    n = states.shape[0]
    where = np.empty((n, 7))
    for k in range(n):
        dt = t_s - times[k]
        x0, y0, vx0, vy0 = states[k, 0], states[k, 1], states[k, 2], states[k, 3]
        where[k, 0] = x0 + vx0 * dt
        where[k, 1] = y0 + vy0 * dt
        where[k, 2] = radii[k] + match_m
        where[k, 3] = hypot(vx0, vy0)
        where[k, 4] = vx0
        where[k, 5] = vy0
        where[k, 6] = stds[k]
    return where


@njit(cache=True)
def _match_kernel(
    pts: np.ndarray,
    pose: tuple[float, float, float],
    where: np.ndarray,
    min_speed: float,
    slope: float,
    passer_speed: float,
) -> np.ndarray:
    """:func:`moving_track_at_points` compiled (``where``: per track its predicted x, y, the
    matching reach, its speed, vx, vy (tracking frame) and velocity std), in the arithmetic of
    the Python loop it replaced (tests/test_tracking.py checks it, bit for bit)."""
    out = np.zeros((pts.shape[0], 4))
    px, py, yaw = pose
    for p in range(pts.shape[0]):
        wx, wy = body_to_world(pts[p, 0], pts[p, 1], px, py, yaw)
        best = -1
        best_d = math.inf
        for k in range(where.shape[0]):
            dist = hypot(wx - where[k, 0], wy - where[k, 1])
            if dist < where[k, 2] and dist < best_d:
                best = k
                best_d = dist
        if best < 0 or where[best, 3] < min_speed:
            continue
        vx, vy = world_to_body(where[best, 4], where[best, 5], 0.0, 0.0, yaw)
        if abs(vy) < slope * abs(vx):
            if where[best, 3] >= passer_speed:
                out[p, 3] = 1.0  # along the heading at walking pace: a passer-by
            continue
        out[p, 0] = vx
        out[p, 1] = vy
        out[p, 2] = where[best, 6]
    return out
