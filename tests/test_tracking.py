"""The multi-target tracker: its Kalman filter against a batch least-squares fit, its
detections against known discs, identities kept through a crossing, legs paired, and its
figures against the env's ground truth (eval.tracking)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from accompany_gym.config import LidarConfig
from accompany_gym.sensors.lidar import RayCaster, beam_angles
from agents.tracking import _H, Detection, MultiTargetTracker, Track, TrackerConfig, _cv

LIDAR = LidarConfig(num_beams=720, max_range_m=10.0)
ANGLES = beam_angles(LIDAR)


def _scan(discs):
    caster = RayCaster(ANGLES, LIDAR.max_range_m)
    c = np.array([[x, y] for x, y, _ in discs]).reshape(-1, 2)
    r = np.array([r for *_, r in discs])
    ranges = caster.cast((0.0, 0.0, 0.0), c, r, np.zeros((0, 4)))
    return np.minimum(ranges, LIDAR.max_range_m).astype(np.float32)


def test_the_filter_without_process_noise_is_the_least_squares_line():
    """A constant-velocity target, noisy positions: with no process noise and a vague prior,
    the Kalman filter's final state is the weighted least-squares line through the data."""
    cfg = TrackerConfig(accel_std_mps2=1e-9, measurement_std_m=0.05, initial_speed_std_mps=1e4)
    trk = MultiTargetTracker(ANGLES, 10.0, cfg)
    rng = np.random.default_rng(0)
    t = np.arange(20) * 0.1
    truth = np.column_stack([1.0 + 0.8 * t, -2.0 + 0.3 * t])
    z = truth + 0.05 * rng.standard_normal(truth.shape)
    trk._birth(Detection(z[0, 0], z[0, 1], 0.2), t[0])
    tr = trk.tracks[0]
    tr.P = np.diag([1e8, 1e8, 1e8, 1e8])
    R = cfg.measurement_std_m**2 * np.eye(2)
    tr.P[:2, :2] = R  # the first measurement's information, nothing on the velocity
    for k in range(1, len(t)):
        tr.x, tr.P = tr.predict(t[k] - tr.t_s, cfg.accel_std_mps2)
        tr.t_s = t[k]
        trk._correct(tr, Detection(z[k, 0], z[k, 1], 0.2), R, t[k])
    for axis in (0, 1):
        slope, intercept = np.polyfit(t, z[:, axis], 1)
        assert tr.x[axis] == pytest.approx(intercept + slope * t[-1], abs=1e-6)
        assert tr.x[2 + axis] == pytest.approx(slope, abs=1e-6)


def _random_covariance(rng):
    m = rng.standard_normal((4, 4))
    return m @ m.T + 0.01 * np.eye(4)


def test_the_closed_form_2x2_algebra_equals_dense_linear_algebra():
    """The tracker's closed forms (largest standard deviation, the Mahalanobis gate, the
    Kalman correction) against numpy.linalg on random covariances."""
    rng = np.random.default_rng(5)
    cfg = TrackerConfig()
    R = cfg.measurement_std_m**2 * np.eye(2)
    outcomes = set()
    for _ in range(50):
        P = _random_covariance(rng)
        x = rng.standard_normal(4)
        tr = Track(id=0, x=x.copy(), P=P.copy(), t_s=0.0, radius_m=0.2)
        assert tr.velocity_std_mps == pytest.approx(
            math.sqrt(np.linalg.eigvalsh(P[2:, 2:]).max()), rel=1e-12
        )
        _, p_dt = tr.predict(0.4, 2.0)
        assert tr.position_std_m(0.4) == pytest.approx(
            math.sqrt(np.linalg.eigvalsh(p_dt[:2, :2]).max()), rel=1e-12
        )
        d = Detection(float(x[0] + 6 * rng.normal()), float(x[1] + 6 * rng.normal()), 0.2)
        S = _H @ P @ _H.T + R
        K = P @ _H.T @ np.linalg.inv(S)
        nu = np.array([d.x - x[0], d.y - x[1]])
        trk = MultiTargetTracker(ANGLES, 10.0, cfg)
        trk._correct(tr, d, R, 0.1)
        np.testing.assert_allclose(tr.x, x + K @ nu, rtol=1e-10, atol=1e-12)
        ikh = np.eye(4) - K @ _H
        np.testing.assert_allclose(tr.P, ikh @ P @ ikh.T + K @ R @ K.T, rtol=1e-10, atol=1e-12)
        # The gate: a detection is paired exactly when nu^T S^-1 nu <= gate_chi2.
        m2 = float(nu @ np.linalg.solve(S, nu))
        if abs(m2 - cfg.gate_chi2) > 1e-6:
            trk2 = MultiTargetTracker(ANGLES, 10.0, cfg)
            trk2.tracks = [Track(id=0, x=x.copy(), P=P.copy(), t_s=0.0, radius_m=0.2)]
            trk2._next_id = 1
            trk2.detect = lambda *a, d=d: [d]  # type: ignore[method-assign]
            trk2.update(0.0, np.zeros(3, np.float32), (0.0, 0.0, 0.0))
            paired = any(t.id == 0 and t.hits == 2 for t in trk2.tracks)
            assert paired == (m2 <= cfg.gate_chi2), (m2, cfg.gate_chi2)
            outcomes.add(paired)
    assert outcomes == {True, False}  # both sides of the gate were tried


def test_the_process_noise_is_the_integrated_white_acceleration():
    dt, q = 0.1, 0.7
    F, Q = _cv(dt, q)
    # Independent: the covariance of (x, v) under a constant acceleration drawn N(0, q^2)
    # over the step, sampled.
    rng = np.random.default_rng(1)
    a = q * rng.standard_normal((200_000, 2))
    d = np.column_stack(
        [0.5 * dt * dt * a[:, 0], 0.5 * dt * dt * a[:, 1], dt * a[:, 0], dt * a[:, 1]]
    )
    np.testing.assert_allclose(Q, np.cov(d.T), atol=2e-4 * q * q)
    np.testing.assert_array_equal(F @ np.array([1.0, 2.0, 3.0, 4.0]), [1.3, 2.4, 3.0, 4.0])


def test_detections_find_the_centres_of_discs():
    discs = [(3.0, 0.5, 0.25), (-2.0, 2.0, 0.25), (0.5, -4.0, 0.15)]
    trk = MultiTargetTracker(ANGLES, 10.0)
    dets = trk.detect(_scan(discs), (0.0, 0.0, 0.0))
    assert len(dets) == len(discs)
    for x, y, r in discs:
        d = min(dets, key=lambda d: math.hypot(d.x - x, d.y - y))
        assert math.hypot(d.x - x, d.y - y) < 0.06
        assert d.radius_m == pytest.approx(r, abs=0.06)
    # In another robot pose, the same centres in the world.
    pose = (1.0, -1.0, 0.6)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    local = [
        (c * (x - 1.0) + s * (y + 1.0), -s * (x - 1.0) + c * (y + 1.0), r) for x, y, r in discs
    ]
    dets = trk.detect(_scan(local), pose)
    for x, y, _ in discs:
        assert min(math.hypot(d.x - x, d.y - y) for d in dets) < 0.06


def test_two_walkers_crossing_keep_their_identities_and_velocities():
    trk = MultiTargetTracker(ANGLES, 10.0)
    va, vb = (1.2, 0.0), (-1.0, 0.4)
    ids = {}
    for k in range(60):
        t = 0.1 * k
        a = (-3.0 + va[0] * t, 3.0 + va[1] * t, 0.25)
        b = (3.0 + vb[0] * t, 1.0 + vb[1] * t, 0.25)
        tracks = trk.update(t, _scan([a, b]), (0.0, 0.0, 0.0))
        for name, (x, y, _), v in (("a", a, va), ("b", b, vb)):
            near = [tr for tr in tracks if math.hypot(tr.x[0] - x, tr.x[1] - y) < 0.4]
            if k >= 10 and near:
                ids.setdefault(name, set()).add(near[0].id)
                if near[0].hits >= 8:
                    assert math.hypot(near[0].x[2] - v[0], near[0].x[3] - v[1]) < 0.15
    assert ids["a"] and ids["b"] and len(ids["a"]) == 1 and len(ids["b"]) == 1
    assert ids["a"] != ids["b"]


def test_legs_are_paired_into_one_track_per_person():
    """Two legs 0.2 m apart: one track with pairing, two without."""
    legs = [(2.0, 0.1, 0.06), (2.0, -0.1, 0.06), (-3.0, 1.1, 0.06), (-3.0, 0.9, 0.06)]
    for pair, want in ((True, 2), (False, 4)):
        trk = MultiTargetTracker(ANGLES, 10.0, TrackerConfig(pair_legs=pair, confirm_hits=1))
        tracks = trk.update(0.0, _scan(legs), (0.0, 0.0, 0.0))
        assert len(tracks) == want
    paired = MultiTargetTracker(ANGLES, 10.0, TrackerConfig(pair_legs=True, confirm_hits=1))
    tracks = paired.update(0.0, _scan(legs), (0.0, 0.0, 0.0))
    for x, y in ((2.0, 0.0), (-3.0, 1.0)):  # each person's track between their legs
        assert min(math.hypot(t.x[0] - x, t.x[1] - y) for t in tracks) < 0.1


def test_a_target_that_leaves_is_deleted_and_a_predicted_position_grows_uncertain():
    trk = MultiTargetTracker(ANGLES, 10.0)
    for k in range(5):
        trk.update(0.1 * k, _scan([(2.0 + 0.1 * k, 0.0, 0.25)]), (0.0, 0.0, 0.0))
    (tr,) = trk.confirmed
    assert isinstance(tr, Track)
    assert tr.position_std_m(1.0) > 2 * tr.position_std_m(0.0)
    trk.update(0.5 + trk.cfg.delete_after_s + 0.05, _scan([]), (0.0, 0.0, 0.0))
    assert trk.tracks == []


def test_against_the_env_ground_truth():
    from eval.tracking import evaluate

    m = evaluate("SideBySideCrowd-v0", seed=1, steps=600)
    assert m["vel_rmse_mps"] < 0.35
    assert m["false_per_min"] < 2.0
    assert m["matched_fraction"] > 0.85
    legs = evaluate("SideBySideCrowd-v0", seed=1, legs=True, steps=600)
    assert legs["matched_fraction"] > 0.85 and legs["vel_rmse_mps"] < 0.35


# ------------------------------------------------------------------ the person in the scan


def test_the_person_filter_without_process_noise_is_the_least_squares_line():
    """PersonScanTracker.observe: no process noise and a vague velocity prior give the
    least-squares line through the measured positions (np.polyfit), at the last time."""
    from agents.tracking import PersonScanConfig, PersonScanTracker

    cfg = PersonScanConfig(accel_std_mps2=1e-9, measurement_std_m=0.05, initial_speed_std_mps=1e4)
    trk = PersonScanTracker(ANGLES, 10.0, 0.25, cfg)
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 2.0, 25))  # uneven scan times
    truth = np.column_stack([0.5 - 1.1 * t, 2.0 + 0.4 * t])
    z = truth + 0.05 * rng.standard_normal(truth.shape)
    for k in range(len(t)):
        trk.observe(float(t[k]), (float(z[k, 0]), float(z[k, 1])))
    x, y, vx, vy = trk.state(float(t[-1]))
    for axis, (pos, vel) in enumerate(((x, vx), (y, vy))):
        slope, intercept = np.polyfit(t, z[:, axis], 1)
        assert pos == pytest.approx(intercept + slope * t[-1], abs=1e-6)
        assert vel == pytest.approx(slope, abs=1e-6)
    assert trk.last_hit_s == t[-1]


def test_the_person_detection_is_the_disc_nearest_the_reference_within_the_gate():
    """Discs in the scan: the detection taken is the one nearest to the EMTM's position,
    its centre found within 3 cm; a person beyond the gate, or pressed into one wide cluster
    with a wall, is no detection; a new scan is needed for a new update."""
    from agents.tracking import PersonScanTracker

    person, other = (2.0, 1.0, 0.25), (2.0, -0.2, 0.25)
    trk = PersonScanTracker(ANGLES, 10.0, 0.25)
    scan = _scan([person, other])
    assert trk.update(0.0, scan, (0.0, 0.0, 0.0), (2.1, 0.9))
    x, y, _, _ = trk.state(0.0)
    assert math.hypot(x - 2.0, y - 1.0) < 0.03
    assert not trk.update(0.1, scan, (0.0, 0.0, 0.0), (2.1, 0.9))  # the same scan again
    far = PersonScanTracker(ANGLES, 10.0, 0.25)
    assert not far.update(0.0, scan, (0.0, 0.0, 0.0), (3.0, 2.5))  # 1.6 m off: nobody
    # A wall of touching discs through the person: one cluster over 0.8 m wide.
    wall = [(2.4, y, 0.15) for y in np.arange(-1.0, 3.0, 0.2)]
    pressed = PersonScanTracker(ANGLES, 10.0, 0.25)
    assert not pressed.update(0.0, _scan([(2.0, 1.0, 0.25), *wall]), (0.0, 0.0, 0.0), (2.0, 1.0))


def test_the_person_is_followed_in_the_scan_after_the_emtm_loses_them():
    """Against the env's ground truth (SideBySide-v0, seed 5, the robot pursuing the slot):
    fed the true position for 2 s and then nothing (the EMTM lost), the filter keeps on the
    person for the next 8 s: position within 5 cm and velocity within 0.15 m/s (medians;
    measured 0.027 m and 0.093 m/s over 80 scans), never more than 0.3 m off where it detects
    them (measured 0.076 m)."""
    import gymnasium as gym

    import accompany_gym  # noqa: F401
    from agents import make_policy
    from agents.base import ControllerSpec
    from agents.tracking import PersonScanTracker

    env = gym.make("SideBySide-v0")
    spec = ControllerSpec.from_env(env)
    policy = make_policy("scripted", env)
    trk = PersonScanTracker(
        spec.require_lidar("test"), spec.lidar_max_range_m, spec.person_radius_m,
        mount_pose=spec.lidar_mount_pose,
    )
    obs, info = env.reset(seed=5)
    pos_err, vel_err, hits = [], [], 0
    for _ in range(300):
        t = info["t_s"]
        px, py, pyaw = info["person_pose"]
        ref = (px, py) if t < 2.0 else None
        if trk.update(t, obs["lidar_ranges"], tuple(info["robot_pose"]), ref) and t >= 2.0:
            hits += 1
            x, y, vx, vy = trk.state(t)
            pos_err.append(math.hypot(x - px, y - py))
            v = info["person_velocity"][0]
            vel_err.append(math.hypot(vx - v * math.cos(pyaw), vy - v * math.sin(pyaw)))
        action, _ = policy.predict(obs)
        obs, _, term, trunc, info = env.step(action)
        assert not (term or trunc)
    assert hits > 60  # the scans of 8 s (10 Hz), most of them
    assert np.median(pos_err) < 0.05 and max(pos_err) < 0.3
    assert np.median(vel_err) < 0.15


def test_person_predictors_share_only_when_every_setting_agrees():
    """The collection wrapper runs one predictor for the expert and its features when their
    keys agree: any setting that changes a prediction changes the key."""
    from agents.formation import LostPersonPredictor
    from agents.tracking import PersonScanConfig, PersonScanTracker

    def key(reacquire_s=2.0, radius=0.25, cfg=None, mount=(0.0, 0.0, 0.0), angles=ANGLES, r=10.0):
        scan = PersonScanTracker(angles, r, radius, cfg, mount_pose=mount)
        return LostPersonPredictor(reacquire_s, scan).config_key()

    assert key() == key()
    for other in (
        key(reacquire_s=2.5),
        key(radius=0.3),
        key(cfg=PersonScanConfig(gate_m=0.6)),
        key(mount=(0.1, 0.0, 0.0)),
        key(angles=ANGLES[:-1]),
        key(r=8.0),
        LostPersonPredictor(2.0, None).config_key(),
    ):
        assert other != key()
