"""The multi-target tracker: its Kalman filter against a batch least-squares fit, its
detections against known discs, identities kept through a crossing, legs paired, and its
figures against the env's ground truth (eval.tracking)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from accompany_gym.config import LidarConfig
from accompany_gym.config_base import ConfigError
from accompany_gym.sensors.lidar import RayCaster, beam_angles
from agents.tracking import (
    _H,
    Detection,
    MultiTargetTracker,
    Track,
    TrackerConfig,
    _cv,
    imm_correct,
    imm_mixture,
    imm_predict,
    imm_transition,
)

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


def test_a_dropped_beam_splits_a_disc_unless_bridged():
    """One beam dropped in the middle of a disc (it reads "no return", as the simulated
    LiDAR's dropouts do): two detections without bridging, one at the disc's centre with
    ``bridge_missing_beams=1``; two beams dropped stay two detections at 1 and one at 2; two
    discs a beam's gap apart but 0.5 m apart in depth stay two (the distance still splits);
    on a full turn the bridge also joins the clusters across the seam."""
    disc = (1.0, 0.0, 0.44)
    scan = _scan([disc])
    hit = np.flatnonzero(scan < LIDAR.max_range_m)
    mid = int(hit[len(hit) // 2])
    one, two = scan.copy(), scan.copy()
    one[mid] = LIDAR.max_range_m
    two[mid : mid + 2] = LIDAR.max_range_m

    def dets(ranges, bridge):
        trk = MultiTargetTracker(ANGLES, 10.0, TrackerConfig(bridge_missing_beams=bridge))
        return trk.detect(ranges, (0.0, 0.0, 0.0))

    assert len(dets(scan, 0)) == 1
    assert len(dets(one, 0)) == 2
    (d,) = dets(one, 1)
    assert math.hypot(d.x - disc[0], d.y - disc[1]) < 0.08
    assert len(dets(two, 1)) == 2 and len(dets(two, 2)) == 1
    # The disc's returns past the dropped beam 0.5 m farther: a step in depth, not one
    # object, so it splits however many beams are bridged.
    step = one.copy()
    step[mid + 1 : hit[-1] + 1] += 0.5
    assert len(dets(step, 0)) == len(dets(step, 3)) == 2
    # A disc behind the robot straddles the seam of the full turn (beam 0 and the last).
    behind = _scan([(-1.0, 0.0, 0.3)])
    assert behind[0] < LIDAR.max_range_m and behind[-1] < LIDAR.max_range_m
    cut = behind.copy()
    cut[0] = LIDAR.max_range_m
    assert len(dets(cut, 0)) == 2 and len(dets(cut, 1)) == 1
    for bad in (-1, 11, 1.5, True):
        with pytest.raises(ValueError, match="bridge_missing_beams"):
            TrackerConfig(bridge_missing_beams=bad)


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


# ------------------------------------------------------------------ the IMM


def _imm_case(rng):
    x = rng.normal(size=4)
    P = _random_covariance(rng)
    mu = rng.dirichlet([1.0, 1.0])
    trans = imm_transition(0.1, *rng.uniform(0.2, 3.0, size=2))
    return x, P, mu, trans


def test_imm_transition_is_the_matrix_exponential_of_the_switching_rates():
    from scipy.linalg import expm

    for dt, a, b in ((0.1, 0.5, 2.0), (0.033, 3.0, 0.2), (1.5, 1.0, 1.0)):
        T = imm_transition(dt, a, b)
        np.testing.assert_allclose(T, expm(np.array([[-a, a], [b, -b]]) * dt), atol=1e-14)
        assert np.allclose(T.sum(axis=1), 1.0) and (T > 0).all()
    # A continuous-time chain: two steps of dt are one step of 2 dt.
    T = imm_transition(0.1, 0.5, 2.0)
    np.testing.assert_allclose(T @ T, imm_transition(0.2, 0.5, 2.0), rtol=0, atol=1e-15)


def test_imm_mixture_is_the_moments_of_the_mixture():
    """Mean and covariance of a Gaussian mixture, against E[x x^T] - E[x] E[x]^T."""
    rng = np.random.default_rng(7)
    xm = rng.normal(size=(2, 4))
    Pm = np.stack([_random_covariance(rng), _random_covariance(rng)])
    w = np.array([0.3, 0.7])
    x, P = imm_mixture(xm, Pm, w)
    second = sum(w[i] * (Pm[i] + np.outer(xm[i], xm[i])) for i in range(2))
    np.testing.assert_allclose(x, w[0] * xm[0] + w[1] * xm[1], atol=1e-14)
    np.testing.assert_allclose(P, second - np.outer(x, x), atol=1e-12)


def test_one_imm_step_is_the_exact_bayesian_posterior():
    """From one Gaussian, one predict-and-correct of the IMM is exact: the posterior is the
    mixture over the two models, each the conditional of its joint Gaussian of (state,
    measurement), weighted by the prior mode probability times the measurement's density.
    Computed here by dense conditioning (np.linalg.solve) and scipy's normal density."""
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(3)
    R = 0.01 * np.eye(2)
    for _ in range(20):
        x, P, mu, trans = _imm_case(rng)
        qs = (0.7, 6.0)
        dt = 0.1
        z = x[:2] + dt * x[2:] + rng.normal(scale=0.3, size=2)
        xm, Pm = np.stack([x, x]), np.stack([P, P])
        xp, Pp, c = imm_predict(xm, Pm, mu, dt, qs, trans)
        xc, Pc, mu_post = imm_correct(xp, Pp, c, float(z[0]), float(z[1]), R)
        x_imm, P_imm = imm_mixture(xc, Pc, mu_post)
        # The exact posterior, independently.
        prior = trans.T @ mu
        means, covs, weights = [], [], []
        for j in range(2):
            F, Q = _cv(dt, qs[j])
            m, C = F @ x, F @ P @ F.T + Q
            Szz = _H @ C @ _H.T + R
            Cxz = C @ _H.T
            gain = np.linalg.solve(Szz, Cxz.T).T
            means.append(m + gain @ (z - _H @ m))
            covs.append(C - gain @ Cxz.T)
            weights.append(prior[j] * multivariate_normal(_H @ m, Szz).pdf(z))
        w = np.array(weights) / sum(weights)
        mean = w[0] * means[0] + w[1] * means[1]
        cov = sum(w[j] * (covs[j] + np.outer(means[j] - mean, means[j] - mean)) for j in range(2))
        np.testing.assert_allclose(mu_post, w, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(x_imm, mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(P_imm, cov, rtol=1e-8, atol=1e-12)


def test_imm_with_equal_noises_is_the_one_model_filter():
    """Two models with the same noise are one model: the tracker's tracks are the same."""
    q = TrackerConfig().accel_std_mps2
    one = MultiTargetTracker(ANGLES, 10.0)
    # (the second noise must be above the first: the next float up)
    two = MultiTargetTracker(
        ANGLES, 10.0, TrackerConfig(manoeuvre_accel_std_mps2=float(np.nextafter(q, 1.0)))
    )
    for k in range(40):
        t = 0.1 * k
        disc = (2.0 + 0.6 * t, 1.0 - 0.3 * t + 0.05 * math.sin(3 * t), 0.25)
        a = one.update(t, _scan([disc]), (0.0, 0.0, 0.0))
        b = two.update(t, _scan([disc]), (0.0, 0.0, 0.0))
        assert [tr.id for tr in a] == [tr.id for tr in b]
        for ta, tb in zip(a, b):
            np.testing.assert_allclose(tb.x, ta.x, rtol=0, atol=1e-9)
            np.testing.assert_allclose(tb.P, ta.P, rtol=0, atol=1e-9)
            assert 0.0 < tb.manoeuvre_probability < 1.0
    assert a and a[0].manoeuvre_probability == 0.0


def _shuttle_errors(cfg, seed):
    """A disc shuttling at 0.4 m/s over 2 m (it turns round at 2.5 s and 7.5 s), the returns
    with 1 cm range noise: (seconds after a turn, velocity error) of its track."""
    trk = MultiTargetTracker(ANGLES, 10.0, cfg)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(100):
        t = 0.1 * k
        u = (0.4 * t) % 4.0
        off, v = (u, 0.4) if u < 1.0 else ((2.0 - u, -0.4) if u < 3.0 else (u - 4.0, 0.4))
        scan = _scan([(1.0, 2.0 + off, 0.3)])
        scan = np.where(scan < 10.0, scan + rng.normal(0.0, 0.01, scan.shape), scan)
        tracks = trk.update(t, scan.astype(np.float32), (0.0, 0.0, 0.0))
        since = min((t - turn for turn in (2.5, 7.5) if t >= turn - 1e-9), default=math.inf)
        if tracks:
            out.append((since, math.hypot(tracks[0].x[2], tracks[0].x[3] - v)))
    return out


def test_the_imm_follows_a_target_that_turns_round_sooner():
    """Between 0.3 and 0.8 s after the disc turns round (a 0.8 m/s jump), the one-model
    filter's velocity is still off by over 0.3 m/s RMS, the IMM's by a quarter less at least
    (0.41-0.44 against 0.24-0.29 when written); in steady motion both within 0.1 m/s RMS."""
    imm = TrackerConfig(manoeuvre_accel_std_mps2=6.0)
    for seed in range(3):
        one, two = _shuttle_errors(TrackerConfig(), seed), _shuttle_errors(imm, seed)
        late = [[e for s, e in run if 0.3 <= s < 0.8] for run in (one, two)]
        rms = [math.sqrt(np.mean(np.square(x))) for x in late]
        assert rms[0] > 0.3 and rms[1] < 0.75 * rms[0], rms
        steady = [[e for s, e in run if 1.5 <= s < 2.4] for run in (one, two)]
        steady_rms = [math.sqrt(np.mean(np.square(x))) for x in steady]
        assert max(steady_rms) < 0.1, steady_rms


@pytest.mark.parametrize(
    "kw",
    [
        {"manoeuvre_accel_std_mps2": 0.5},  # not above accel_std_mps2
        {"manoeuvre_accel_std_mps2": -1.0},
        {"manoeuvre_accel_std_mps2": math.inf},
        {"manoeuvre_accel_std_mps2": math.nan},
        {"manoeuvre_enter_hz": 0.0},
        {"manoeuvre_leave_hz": -1.0},
    ],
)
def test_bad_imm_settings_are_refused_with_what_is_allowed(kw):
    with pytest.raises(ConfigError, match="manoeuvre"):
        TrackerConfig(**kw)


def test_against_the_env_ground_truth():
    from eval.tracking import evaluate

    m = evaluate("SideBySideCrowd-v0", seed=1, steps=600)
    assert m["vel_rmse_mps"] < 0.35
    assert m["false_per_min"] < 2.0
    assert m["matched_fraction"] > 0.85
    legs = evaluate("SideBySideCrowd-v0", seed=1, legs=True, steps=600)
    assert legs["matched_fraction"] > 0.85 and legs["vel_rmse_mps"] < 0.35
    # Bridging a dropped beam keeps the walkers' tracks: far fewer identity switches on the
    # same episode of head-on traffic (10.3 -> 4.4 per target-minute when written).
    plain = evaluate("SideBySideFrontal-v0", seed=1, steps=600)
    bridged = evaluate("SideBySideFrontal-v0", seed=1, steps=600, bridge=1)
    assert bridged["switches_per_min"] < 0.6 * plain["switches_per_min"]
    assert bridged["matched_fraction"] >= plain["matched_fraction"] - 0.01
    # Two motion models follow the crossing stream's walkers who turn round at its edges:
    # a smaller velocity error within a second of a turn (1.50 -> 1.15 m/s RMS when written)
    # and no larger one overall.
    one = evaluate("SideBySideCrossing-v0", seed=1, steps=600)
    two = evaluate("SideBySideCrossing-v0", seed=1, steps=600, tracker={"manoeuvre_accel_std_mps2": 6.0})
    assert one["turned_scans"] > 50 and two["turned_scans"] > 50
    assert two["turned_rmse_mps"] < 0.85 * one["turned_rmse_mps"]
    assert two["vel_rmse_mps"] <= one["vel_rmse_mps"]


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


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _filter_cases(n: int, seed: int):
    """Tracker-like states (fresh tracks with zero velocities and diagonal covariances, filtered
    ones, signed zeros, large and tiny entries) and random steps and measurements."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        kind = k % 4
        if kind == 0:  # a fresh track: the birth's diagonal prior, zero velocity
            x = np.array([rng.normal(scale=5.0), rng.normal(scale=5.0), 0.0, 0.0])
            P = np.diag([0.01, 0.01, 4.0, 4.0])
        else:
            x = rng.normal(scale=[5.0, 5.0, 1.0, 1.0])
            A = rng.normal(size=(4, 4)) * rng.choice([1e-3, 0.1, 1.0, 30.0])
            P = A @ A.T + 1e-6 * np.eye(4)
            if kind == 2:  # exact zeros and negative zeros, as the filter's products make them
                x[rng.random(4) < 0.3] = -0.0
                P[np.triu(rng.random((4, 4)) < 0.3, 1)] = 0.0
                P = np.triu(P) + np.triu(P, 1).T
            if kind == 3:
                P = np.ascontiguousarray(P.T)  # not exactly symmetric after rounding
        yield x, P, rng.uniform(0.0, 0.5), rng.choice([0.3, 0.7, 2.0]), x[:2] + rng.normal(size=2)


def test_the_compiled_filter_is_the_numpy_filter():
    """The compiled predict and Joseph update (``_cv_predict``, ``_kalman_correct``) against
    their numpy expressions on 4,000 tracker-like cases: equal to 1e-12 everywhere; bit for bit
    (signed zeros included) where numpy's BLAS is the Haswell OpenBLAS the kernels follow."""
    from accompany_gym.compiled import blas_like_haswell
    from agents.tracking import _correct_numpy, _cv_predict, _kalman_correct

    exact = blas_like_haswell()
    R = 0.1**2 * np.eye(2)
    for x, P, dt, q, z in _filter_cases(4000, 11):
        F, Q = _cv(dt, q)
        want = (F @ x, F @ P @ F.T + Q)
        got = _cv_predict(x, P, dt, q)
        want_c = _correct_numpy(x, P, float(z[0]), float(z[1]), R)
        got_c = _kalman_correct(x, P, float(z[0]), float(z[1]), R)
        for w, g in zip((*want, *want_c), (*got, *got_c)):
            assert g.shape == w.shape
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
            if exact:
                assert np.array_equal(_bits(g), _bits(w)), (x, P, dt, q, z)


def test_the_compiled_person_filter_is_the_numpy_person_filter():
    """The person filter's compiled update (``_person_correct``, with ``_inv2`` for
    ``np.linalg.inv``) against its numpy expression on 4,000 tracker-like cases and the 2x2
    inverse on 20,000 random matrices (half of them pivoting rows): equal to 1e-12; bit for
    bit where numpy's BLAS is the Haswell OpenBLAS (a division for a pivot's reciprocal, or an
    ``fma`` in the elimination, fails it)."""
    from accompany_gym.compiled import blas_like_haswell
    from agents.tracking import _inv2, _person_correct, _person_correct_numpy

    exact = blas_like_haswell()
    rng = np.random.default_rng(17)
    swapped = 0
    for _ in range(20000):
        S = rng.normal(size=(2, 2)) * 10.0 ** rng.uniform(-3, 1)
        if abs(S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]) < 1e-9:
            continue
        swapped += abs(S[1, 0]) > abs(S[0, 0])
        want, got = np.linalg.inv(S), _inv2(S)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
        if exact:
            assert np.array_equal(_bits(got), _bits(want)), S
    assert swapped > 5000
    for x, P, _, _, z in _filter_cases(4000, 19):
        want = _person_correct_numpy(x, P, float(z[0]), float(z[1]), 0.05**2)
        got = _person_correct(x, P, float(z[0]), float(z[1]), 0.05**2)
        for w, g in zip(want, got):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
            if exact:
                assert np.array_equal(_bits(g), _bits(w)), (x, P, z)


@pytest.mark.skipif(
    not __import__("accompany_gym.compiled").compiled.blas_like_haswell(),
    reason="numpy's BLAS here is not OpenBLAS's Haswell kernels",
)
def test_the_compiled_products_are_numpys_products_here():
    """The kernels' small products against numpy's ``@`` on dense random matrices with exact
    zeros, negative zeros and ones, bit for bit: 4x4 and 4x2 by 2x2 / 2x4 (dgemm), 4x4 by a
    4-vector and 4x2 by a 2-vector (dgemv). Regrouping a 4-vector sum or dropping the final
    +0 of a vector product fails it."""
    from agents.tracking import _gemm, _gemv2, _gemv4

    rng = np.random.default_rng(13)

    def mat(*shape):
        a = rng.normal(size=shape)
        zero = rng.random(shape) < 0.3
        a[zero] = np.where(rng.random(shape) < 0.5, 0.0, -0.0)[zero]
        a[rng.random(shape) < 0.1] = 1.0
        return a

    for _ in range(3000):
        a4, b4, a42, b22, b24 = mat(4, 4), mat(4, 4), mat(4, 2), mat(2, 2), mat(2, 4)
        v4, v2 = mat(4), mat(2)
        for got, want in (
            (_gemm(a4, b4), a4 @ b4),
            (_gemm(a42, b22), a42 @ b22),
            (_gemm(a42, b24), a42 @ b24),
            (_gemm(a4[:, :2], b22), a4[:, :2] @ b22),
            (_gemm(a4, b4.T.copy()), a4 @ b4.T),
            (_gemv4(a4, v4), a4 @ v4),
            (_gemv2(a42, v2), a42 @ v2),
        ):
            assert np.array_equal(_bits(got), _bits(want))


def test_the_numpy_filter_update_is_the_textbook_update():
    """``_correct_numpy`` (the reference above) against the textbook gain with a dense inverse:
    K = P H^T (H P H^T + R)^-1, x + K (z - H x), (I - K H) P (I - K H)^T + K R K^T."""
    from agents.tracking import _correct_numpy

    R = 0.05**2 * np.eye(2)
    for x, P, _, _, z in _filter_cases(200, 12):
        K = P @ _H.T @ np.linalg.inv(_H @ P @ _H.T + R)
        IKH = np.eye(4) - K @ _H
        xn, Pn = _correct_numpy(x, P, float(z[0]), float(z[1]), R)
        np.testing.assert_allclose(xn, x + K @ (z - _H @ x), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(Pn, IKH @ P @ IKH.T + K @ R @ K.T, rtol=1e-9, atol=1e-9)


def _motion_loop(points, pose, tracks, t_s, match_m, min_speed, slope, passer_speed):
    """The controller's per-point loop that ``moving_track_at_points`` replaced (the
    reference), in Python floats."""
    from accompany_gym.geometry import body_to_world, world_to_body

    where = []
    for tr in tracks:
        dt = t_s - tr.t_s
        x0, y0, vx0, vy0 = tr.x.tolist()
        where.append((tr, x0 + vx0 * dt, y0 + vy0 * dt, tr.radius_m + match_m))
    out = []
    for qx, qy in points:
        wx, wy = body_to_world(qx, qy, *pose)
        best, best_d = None, math.inf
        for tr, tx, ty, reach in where:
            dist = math.hypot(wx - tx, wy - ty)
            if dist < reach and dist < best_d:
                best, best_d = tr, dist
        if best is None or math.hypot(*best.velocity) < min_speed:
            out.append((0.0, 0.0, 0.0, 0.0))
            continue
        vx, vy = world_to_body(*best.velocity, 0.0, 0.0, pose[2])
        if abs(vy) < slope * abs(vx):
            # Along the heading: a passer-by at walking pace.
            out.append((0.0, 0.0, 0.0, 1.0 if math.hypot(*best.velocity) >= passer_speed else 0.0))
            continue
        out.append((vx, vy, best.velocity_std_mps, 0.0))
    return np.array(out, dtype=np.float64).reshape(-1, 4)


def test_moving_tracks_at_points_is_the_per_point_loop():
    """``moving_track_at_points`` (compiled) against the Python loop it replaced, bit for bit, on
    1,500 random scenes: points near and far from 0-8 tracks (some overlapping, so the nearest
    must win; some slow, some along the heading: the passers-by of the fourth column), slopes
    0 and tan 45 degrees."""
    from agents.tracking import moving_track_at_points

    rng = np.random.default_rng(21)
    matched = passers = 0
    for k in range(1500):
        n_tr = int(rng.integers(0, 9))
        tracks = []
        for i in range(n_tr):
            x = np.array([*rng.uniform(-4, 4, 2), *rng.normal(scale=0.8, size=2)])
            if rng.random() < 0.2:
                x[2:] = rng.normal(scale=0.05, size=2)  # slower than the threshold
            A = rng.normal(size=(4, 4)) * 0.1
            tracks.append(
                Track(i, x, A @ A.T, t_s=float(rng.uniform(0.0, 0.3)), radius_m=float(rng.uniform(0.1, 0.4)))
            )
        pose = (float(rng.normal()), float(rng.normal()), float(rng.uniform(-math.pi, math.pi)))
        pts = [(float(a), float(b)) for a, b in rng.uniform(-5, 5, size=(int(rng.integers(0, 40)), 2))]
        # Points on the tracks' predicted centres (in the robot frame), so that matches happen.
        from accompany_gym.geometry import world_to_body

        for tr in tracks[:3]:
            wx, wy = tr.x[0] + tr.x[2] * (0.3 - tr.t_s), tr.x[1] + tr.x[3] * (0.3 - tr.t_s)
            bx, by = world_to_body(float(wx), float(wy), *pose)
            pts.append((bx + 0.05 * float(rng.normal()), by + 0.05 * float(rng.normal())))
        slope = (0.0, 1.0)[k % 2]
        want = _motion_loop(pts, pose, tracks, 0.3, 0.3, 0.15, slope, 0.5)
        got = moving_track_at_points(
            np.array(pts).reshape(-1, 2), pose, tracks, 0.3, 0.3, 0.15, slope, 0.5
        )
        assert np.array_equal(_bits(got), _bits(want)), k
        matched += int(np.count_nonzero(want[:, 2]))
        passers += int(np.count_nonzero(want[:, 3]))
    assert matched > 1000  # the comparison saw many matched points, not only zeros
    assert passers > 100  # and many passers-by (slope tan 45 degrees)


def _random_scan(rng, caster, over_seam):
    """A scan of 0-11 random discs and 0-2 walls (and, with ``over_seam``, a disc behind the
    sensor, over a full turn's seam), float32 as in the observation."""
    discs = rng.uniform([-6, -6, 0.03], [6, 6, 0.5], size=(int(rng.integers(0, 12)), 3))
    if over_seam:
        discs = np.vstack([discs, [-rng.uniform(0.6, 4.0), rng.normal(scale=0.05), 0.3]])
    walls = rng.uniform(-8, 8, size=(int(rng.integers(0, 3)), 4))
    ranges = caster.cast((0.0, 0.0, 0.0), discs[:, :2].copy(), discs[:, 2].copy(), walls)
    return np.minimum(ranges, LIDAR.max_range_m).astype(np.float32)


def _detect_reference(trk, ranges, robot_pose, person_xy_robot=None):
    """``MultiTargetTracker.detect`` as it was in Python (the reference of the compiled loop)."""
    from agents.tracking import _pair_legs

    c = trk.cfg
    rx, ry, ryaw = robot_pose
    cy, sy = math.cos(ryaw), math.sin(ryaw)
    mx, my = trk.mount_pose[0], trk.mount_pose[1]
    out = []
    for px, py in trk._clusterer.segments(ranges, person_xy_robot):
        width = math.hypot(float(px[-1] - px[0]), float(py[-1] - py[0]))
        if width > c.max_width_m:
            continue
        radius = min(max(0.5 * width, c.min_radius_m), c.max_radius_m)
        d = np.hypot(px - mx, py - my)
        k = int(np.argmin(d))
        ux, uy = (
            (float(px[k]) - mx) / max(float(d[k]), 1e-9),
            (float(py[k]) - my) / max(float(d[k]), 1e-9),
        )
        out.append((float(px[k]) + radius * ux, float(py[k]) + radius * uy, radius))
    if c.pair_legs:
        out = _pair_legs(out, c.leg_pair_m)
    return [(rx + cy * x - sy * y, ry + sy * x + cy * y, r) for x, y, r in out]


@pytest.mark.parametrize("fan", ["full", "front"])
def test_compiled_detections_are_the_python_loops(fan):
    """``detect`` (its per-cluster loop compiled) against the Python loop it replaced, bit for
    bit, on 400 random scans of discs and walls (a full turn with discs over its seam, or a
    front fan), an offset mount, the person's returns excluded or not, legs paired or not."""
    rng = np.random.default_rng(31 if fan == "full" else 32)
    angles = ANGLES if fan == "full" else ANGLES[200:520]
    caster = RayCaster(angles, LIDAR.max_range_m)
    n_dets = 0
    for k in range(400):
        ranges = _random_scan(rng, caster, fan == "full" and k % 3 == 0)
        cfg = TrackerConfig(pair_legs=bool(k % 2), max_width_m=float(rng.choice([0.3, 1.0, 3.0])))
        mount = (0.1, -0.05, 0.0) if k % 4 == 1 else (0.0, 0.0, 0.0)
        trk = MultiTargetTracker(angles, LIDAR.max_range_m, cfg, mount)
        pose = (float(rng.normal()), float(rng.normal()), float(rng.uniform(-3, 3)))
        person = None if k % 5 == 0 else (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)))
        want = _detect_reference(trk, ranges, pose, person)
        got = [(d.x, d.y, d.radius_m) for d in trk.detect(ranges, pose, person)]
        assert np.array_equal(_bits(np.array(got).reshape(-1, 3)), _bits(np.array(want).reshape(-1, 3))), k
        n_dets += len(want)
    assert n_dets > 800


def _person_detections_reference(trk, ranges, robot_pose, near_xy=None, within_m=math.inf):
    """``PersonScanTracker.detections`` as it was in Python (the reference of the compiled loop)."""
    c = trk.cfg
    scan = trk._scan
    r = np.asarray(ranges, dtype=np.float64)
    x, y = scan.xy(r)
    rx, ry, ryaw = robot_pose
    cy, sy = math.cos(ryaw), math.sin(ryaw)
    keep = scan.returns(r, x, y)
    if near_xy is not None:
        dx, dy = near_xy[0] - rx, near_xy[1] - ry
        qx, qy = cy * dx + sy * dy, -sy * dx + cy * dy
        reach = within_m + 2.0 * c.max_width_m
        keep &= (x - qx) ** 2 + (y - qy) ** 2 <= reach * reach
    idx = keep.nonzero()[0]
    if not len(idx):
        return []
    px, py = x[idx], y[idx]
    split = (np.hypot(px[1:] - px[:-1], py[1:] - py[:-1]) > c.cluster_gap_m) | (
        (idx[1:] - idx[:-1]) > 1
    )
    starts = [0, *(split.nonzero()[0] + 1).tolist()]
    groups = [list(range(a, b)) for a, b in zip(starts, [*starts[1:], len(idx)])]
    if (
        trk._full_circle
        and len(groups) > 1
        and idx[0] == 0
        and idx[-1] == len(r) - 1
        and math.hypot(px[0] - px[-1], py[0] - py[-1]) <= c.cluster_gap_m
    ):
        groups[0] = groups.pop() + groups[0]
    mx, my = trk.mount_pose[0], trk.mount_pose[1]
    rad = trk.person_radius_m
    out = []
    for g in groups:
        a, b = g[0], g[-1]
        if math.hypot(float(px[b] - px[a]), float(py[b] - py[a])) > c.max_width_m:
            continue
        gx, gy = px[g], py[g]
        d = np.hypot(gx - mx, gy - my)
        k = int(np.argmin(d))
        dk = max(float(d[k]), 1e-9)
        bx = float(gx[k]) + rad * (float(gx[k]) - mx) / dk
        by = float(gy[k]) + rad * (float(gy[k]) - my) / dk
        out.append((rx + cy * bx - sy * by, ry + sy * bx + cy * by))
    return out


@pytest.mark.parametrize("fan", ["full", "front"])
def test_compiled_person_detections_are_the_python_loop(fan):
    """``PersonScanTracker.detections`` (its per-cluster loop compiled) against the Python loop
    it replaced, bit for bit, on 400 random scans of discs and walls (a full turn with a disc
    over its seam, or a front fan), an offset mount, random person radii, near a reference or
    in the whole scan."""
    from agents.tracking import PersonScanConfig, PersonScanTracker

    rng = np.random.default_rng(41 if fan == "full" else 42)
    angles = ANGLES if fan == "full" else ANGLES[200:520]
    caster = RayCaster(angles, LIDAR.max_range_m)
    n_dets = seams = 0
    for k in range(400):
        ranges = _random_scan(rng, caster, fan == "full" and k % 3 == 0)
        cfg = PersonScanConfig(max_width_m=float(rng.choice([0.3, 0.8, 3.0])))
        mount = (0.1, -0.05, 0.0) if k % 4 == 1 else (0.0, 0.0, 0.0)
        radius = float(rng.uniform(0.15, 0.35))  # not a power of two: regrouping shows
        trk = PersonScanTracker(angles, LIDAR.max_range_m, radius, cfg, mount_pose=mount)
        pose = (float(rng.normal()), float(rng.normal()), float(rng.uniform(-3, 3)))
        near = None if k % 3 == 0 else (float(rng.uniform(-4, 4)), float(rng.uniform(-4, 4)))
        within = float(rng.uniform(0.3, 3.0))
        want = _person_detections_reference(trk, ranges, pose, near, within)
        got = trk.detections(ranges, pose, near, within)
        assert np.array_equal(_bits(np.array(got).reshape(-1, 2)), _bits(np.array(want).reshape(-1, 2))), k
        n_dets += len(want)
        seams += int(fan == "full" and ranges[0] < LIDAR.max_range_m and ranges[-1] < LIDAR.max_range_m)
    assert n_dets > 400
    assert fan == "front" or seams > 50
