"""Sensor models against the truth and against their configured statistics."""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pytest

from accompany_gym.config import EmtmConfig, LidarConfig, OdometryConfig
from accompany_gym.geometry import relative_pose
from accompany_gym.observation import encode_scan
from accompany_gym.sensors import (
    LOST,
    TRACKING,
    UNCERTAIN,
    EmtmSensor,
    LidarSensor,
    Odometry,
    RayCaster,
)
from accompany_gym.sensors.base import SampleClock
from accompany_gym.sensors.emtm import STATUS_NAMES
from accompany_gym.sensors.lidar import (
    _NO_DRAWS,
    _cast_culled_kernel,
    _cast_kernel,
    _finish_kernel,
    finish_scan_numpy,
)


def _emtm(seed=0, **kw):
    return EmtmSensor(EmtmConfig(**kw), np.random.default_rng(seed))


# ----------------------------------------------------------------------------- EMTM


def test_emtm_zero_noise_equals_truth_in_robot_frame():
    geometry_only = {"transmitter_pose_robot": (0.1, -0.05, 0.3), "reject_quality": 0.0}
    s = _emtm(**{**EmtmConfig.noise_free().to_dict(), **geometry_only})
    rng = np.random.default_rng(1)
    for _ in range(200):
        robot = tuple(rng.uniform(-3, 3, 3))
        rel = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3, 3))
        person = (
            robot[0] + rel[0] * math.cos(robot[2]) - rel[1] * math.sin(robot[2]),
            robot[1] + rel[0] * math.sin(robot[2]) + rel[1] * math.cos(robot[2]),
            robot[2] + rel[2],
        )
        r = s.measure(0.0, robot, person)
        assert r.status in (TRACKING, UNCERTAIN)
        truth = relative_pose(person, robot)
        assert (r.x_m, r.y_m) == pytest.approx(truth[:2], abs=1e-12)
        assert math.isclose(math.cos(r.yaw_rad - truth[2]), 1.0, abs_tol=1e-12)


@pytest.mark.parametrize("r", [1.0, 2.0, 2.4])
def test_emtm_noise_std_grows_as_r4_beyond_reference(r):
    cfg = dict(
        bias_amplitude_m=0.0, dropout_start_prob=0.0, pos_noise_std_m=0.005, yaw_noise_std_rad=0.01
    )
    s = _emtm(seed=2, **cfg)
    n = 20000
    xs, ys, yaws = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        m = s.measure(0.0, (0.0, 0.0, 0.0), (r, 0.0, 0.0))
        xs[k], ys[k], yaws[k] = m.x_m, m.y_m, m.yaw_rad
    expect = 0.005 * max(1.0, r / 1.5) ** 4
    # Sample std of n normals: relative standard error 1/sqrt(2n) ~ 0.5 %; allow 3 %.
    assert xs.std() == pytest.approx(expect, rel=0.03)
    assert ys.std() == pytest.approx(expect, rel=0.03)
    assert yaws.std() == pytest.approx(0.01 * max(1.0, r / 1.5) ** 4, rel=0.03)
    # Unbiased without the bias field: |mean| within 4 standard errors.
    assert abs(xs.mean() - r) < 4 * expect / math.sqrt(n)
    assert abs(ys.mean()) < 4 * expect / math.sqrt(n)


def test_emtm_noise_is_capped_and_status_follows_range():
    s = _emtm(dropout_start_prob=0.0)
    assert s.noise_std(3.9)[0] == pytest.approx(min(0.005 * (3.9 / 1.5) ** 4, 0.3))
    assert s.noise_std(10.0) == (0.3, 0.5)
    assert s.measure(0.0, (0, 0, 0), (1.0, 0.0, 0.0)).status == TRACKING
    assert s.measure(0.0, (0, 0, 0), (2.6, 0.0, 0.0)).status == UNCERTAIN
    assert s.measure(0.0, (0, 0, 0), (3.0, 0.0, 0.0)).status == LOST  # quality 0.06 < 0.1
    lost = s.measure(0.0, (0, 0, 0), (4.5, 0.0, 0.0))
    assert lost.status == LOST and lost.quality == 0.0
    assert s.quality(0.5) == 1.0 and s.quality(3.0) == pytest.approx((1.5 / 3.0) ** 4)


def test_emtm_dropouts_come_in_bursts_at_the_configured_rate():
    p_start, p_end = 0.02, 0.25
    s = _emtm(seed=3, dropout_start_prob=p_start, dropout_end_prob=p_end)
    n = 100000
    lost = np.array([s.measure(0.0, (0, 0, 0), (1.0, 0, 0)).status == LOST for _ in range(n)])
    # Stationary loss fraction of the two-state chain and the mean burst length 1/p_end.
    frac = p_start / (p_start + p_end)
    assert lost.mean() == pytest.approx(frac, rel=0.1)
    edges = np.flatnonzero(np.diff(lost.astype(int)) == 1)
    ends = np.flatnonzero(np.diff(lost.astype(int)) == -1)
    bursts = (
        ends[ends > edges[0]][: len(edges) - 1]
        - edges[: len(ends[ends > edges[0]][: len(edges) - 1])]
    )
    assert bursts.mean() == pytest.approx(1 / p_end, rel=0.1)


def test_emtm_bias_field_is_smooth_static_and_of_configured_size():
    s = _emtm(seed=4, bias_amplitude_m=0.02, bias_wavelength_m=2.0)
    pts = np.random.default_rng(0).uniform(-3, 3, (4000, 2))
    b = np.array([s.bias(x, y) for x, y in pts])
    assert np.sqrt((b**2).mean()) == pytest.approx(0.02, rel=0.2)
    assert s.bias(1.0, 0.5) == s.bias(1.0, 0.5)  # static
    # Smooth: 1 cm apart changes by well under a millimetre.
    d = np.array([np.subtract(s.bias(x + 0.01, y), s.bias(x, y)) for x, y in pts[:500]])
    assert np.max(np.abs(d)) < 0.02 * 2 * math.pi / 2.0 * 0.01 * 4
    # Another seed, another field.
    assert _emtm(seed=5, bias_amplitude_m=0.02).bias(1.0, 0.5) != s.bias(1.0, 0.5)


def test_sample_clock_latency_and_rate():
    clock: SampleClock[float] = SampleClock(rate_hz=10.0, latency_s=0.05)
    dt = 1 / 60
    seen = []
    for k in range(1, 200):
        t = k * dt
        if clock.due(t):
            clock.push(t, t)  # the reading is its own sample time
        reading, ts = clock.read(t)
        if reading is not None:
            seen.append((t, reading))
            assert ts == reading
            # The newest visible sample is at least the latency old and at most latency + period + dt.
            assert 0.05 - 1e-9 <= t - reading <= 0.05 + 0.1 + dt + 1e-9
    samples = sorted({r for _, r in seen})
    assert np.allclose(np.diff(samples), 0.1, atol=dt + 1e-9)


# ----------------------------------------------------------------------------- LiDAR


def _random_scene(rng):
    n, m = rng.integers(0, 9), rng.integers(0, 7)
    return rng.uniform(-6, 6, (n, 2)), rng.uniform(0.1, 1.0, n), rng.uniform(-8, 8, (m, 4))


def test_raycaster_matches_pymunk_segment_queries_on_random_scenes():
    rng = np.random.default_rng(0)
    angles = np.linspace(-math.pi, math.pi, 120, endpoint=False)
    caster = RayCaster(angles, 10.0)
    checked = hits = 0
    for _ in range(150):
        centres, radii, segs = _random_scene(rng)
        pose = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi))
        ours = caster.cast(pose, centres, radii, segs)
        space = pymunk.Space()
        for c, r in zip(centres, radii):
            space.add(pymunk.Circle(space.static_body, float(r), offset=(float(c[0]), float(c[1]))))
        for s in segs:
            space.add(pymunk.Segment(space.static_body, tuple(s[:2]), tuple(s[2:]), 0.0))
        for k, a in enumerate(angles):
            th = pose[2] + a
            end = (pose[0] + 10 * math.cos(th), pose[1] + 10 * math.sin(th))
            hit = space.segment_query_first(pose[:2], end, 0.0, pymunk.ShapeFilter())
            ref = math.inf if hit is None else hit.alpha * 10
            checked += 1
            hits += math.isfinite(ref)
            if math.isinf(ref):
                assert math.isinf(ours[k])
            else:
                assert ours[k] == pytest.approx(ref, abs=1e-9)
    assert hits > 0.2 * checked  # the scenes do exercise hits


@pytest.mark.parametrize("num_beams", [64, 360])
def test_compiled_raycaster_gives_the_numpy_ranges_bit_for_bit(num_beams):
    """The env casts with the compiled loop; its ranges are the numpy reference's to the last
    bit (same operations, same rounding, BLAS's fused foot point included), on random scenes
    with one disc (numpy's matrix-vector path) or many, sensors inside discs, no obstacles."""
    rng = np.random.default_rng(7)
    caster = RayCaster(-math.pi + 2 * math.pi / num_beams * np.arange(num_beams), 8.0)
    kinds = {"one disc": 0, "inside a disc": 0, "hits": 0}
    for trial in range(600):
        n = 1 if trial % 5 == 0 else int(rng.integers(0, 14))
        m = int(rng.integers(0, 8))
        centres = rng.uniform(-6, 6, (n, 2))
        radii = rng.uniform(0.05, 1.5, n)
        segs = rng.uniform(-6, 6, (m, 4))
        pose = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-4, 4))
        ours = caster.cast(pose, centres, radii, segs)
        ref = caster.cast_numpy(pose, centres, radii, segs)
        assert ours.tobytes() == ref.tobytes(), (trial, pose, n, m)
        kinds["one disc"] += n == 1
        kinds["inside a disc"] += bool(
            n and np.any(np.hypot(*(centres - pose[:2]).T) <= radii)
        )
        kinds["hits"] += int(np.isfinite(ref).sum())
    assert kinds["one disc"] >= 100 and kinds["inside a disc"] >= 5
    assert kinds["hits"] > 0.2 * 600 * num_beams



def test_culled_cast_gives_the_full_loops_ranges_bit_for_bit():
    """The caster tries each shape only on the beams within its angular extent (plus two
    beams); the ranges are the full loop's (every beam against every shape) to the last bit:
    fans of 2 to 1,000 beams, whole turns starting anywhere and partial fans, discs straddling
    the fan's seam and its edges, sensors inside or on a disc, segments through the sensor or
    along its line, far and near shapes."""
    rng = np.random.default_rng(1)
    seen = {"inside a disc": 0, "on a segment's line": 0, "partial fan": 0, "hits": 0}
    for trial in range(1500):
        nb = int(rng.choice([2, 3, 7, 16, 64, 100, 360, 1000]))
        kind = trial % 4
        a0, fov = [(-math.pi, 2 * math.pi), (0.0, 2 * math.pi), (-0.75 * math.pi, 1.5 * math.pi),
                   (rng.uniform(-4, 4), rng.uniform(0.1, 2 * math.pi))][kind]  # fmt: skip
        caster = RayCaster(a0 + fov / nb * np.arange(nb), 8.0)
        assert caster.fan is not None
        n, m = int(rng.integers(0, 14)), int(rng.integers(0, 10))
        centres, radii = rng.uniform(-12, 12, (n, 2)), rng.uniform(0.01, 2.0, n)
        segs = rng.uniform(-12, 12, (m, 4))
        x, y, yaw = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-7, 7)
        if m and trial % 7 == 0:  # a segment through the sensor, or ending on its line
            t, (dx, dy) = rng.uniform(-2, 2), rng.normal(size=2)
            segs[0] = [x - dx, y - dy, x + t * dx, y + t * dy]
            seen["on a segment's line"] += 1
        if n and trial % 5 == 0:  # inside a disc, on its surface, just outside
            centres[0] = (x, y) + rng.normal(size=2) * 0.3
            d = math.hypot(centres[0, 0] - x, centres[0, 1] - y)
            radii[0] = d * rng.choice([0.999999, 1.0, 1.000001, 2.0])
            seen["inside a disc"] += bool(radii[0] >= d)
        full, culled = np.empty(nb), np.empty(nb)
        args = (x, y, math.cos(yaw), math.sin(yaw), caster.cos, caster.sin)
        _cast_kernel(*args, centres, radii, segs, 8.0, full)
        _cast_culled_kernel(*args, *caster.fan, centres, radii, segs, 8.0, culled)
        assert culled.tobytes() == full.tobytes(), (trial, nb, a0, fov)
        assert caster.cast((x, y, yaw), centres, radii, segs).tobytes() == full.tobytes()
        seen["partial fan"] += fov < 2 * math.pi - 1e-9
        seen["hits"] += int(np.isfinite(full).sum())
    assert min(seen.values()) >= 50, seen
    assert seen["hits"] > 100_000


def test_caster_casts_uneven_fans_with_the_full_loop_and_rejects_bad_shapes():
    """Beams not evenly spaced (or decreasing, or a single one) are cast with the full loop,
    still the numpy reference's ranges; arrays of the wrong shape are an error that says so."""
    rng = np.random.default_rng(3)
    uneven = np.sort(rng.uniform(-math.pi, math.pi, 50))
    for angles in (uneven, np.array([0.5 * math.pi, -0.5 * math.pi]), np.array([0.3])):
        caster = RayCaster(angles, 8.0)
        assert caster.fan is None
        for _ in range(50):
            centres, radii, segs = _random_scene(rng)
            pose = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-4, 4))
            ours = caster.cast(pose, centres, radii, segs)
            assert ours.tobytes() == caster.cast_numpy(pose, centres, radii, segs).tobytes()
    caster = RayCaster(np.linspace(-1.0, 1.0, 20), 8.0)
    assert caster.fan is not None
    # Lists and other dtypes are converted; (N, 3) centres are not centres.
    assert np.array_equal(
        caster.cast((0.0, 0.0, 0.0), [[2.0, 0.0]], [0.5], np.zeros((0, 4), np.float32)),
        caster.cast((0.0, 0.0, 0.0), np.array([[2.0, 0.0]]), np.array([0.5]), np.zeros((0, 4))),
    )
    with pytest.raises(ValueError, match=r"centres \(N, 2\)"):
        caster.cast((0.0, 0.0, 0.0), np.zeros((2, 3)), np.ones(2), np.zeros((0, 4)))

def test_compiled_scan_finishing_gives_the_numpy_scan_bit_for_bit():
    """The sensor turns true ranges into a REP 117 scan (noise, no return past the maximum,
    too close before and after the noise, dropouts) in one compiled loop; its scans are the
    numpy reference's to the last bit, each code exercised, with noise and dropouts on or off,
    and the float32 ranges it encodes with them are ``encode_scan``'s."""
    rng = np.random.default_rng(11)
    seen = {"+inf": 0, "-inf": 0, "nan": 0, "noise pushed past max": 0, "noise pushed close": 0}
    for trial in range(400):
        b = int(rng.integers(1, 80))
        true = rng.uniform(0.0, 8.3, b)
        true[rng.random(b) < 0.2] = np.inf
        true[rng.random(b) < 0.1] = rng.uniform(0.04, 0.06)  # about min_range_m
        true[rng.random(b) < 0.1] = rng.uniform(7.95, 8.05)  # about max_range_m
        noisy, dropping = trial % 4 in (0, 1), trial % 4 in (0, 2)
        noise = rng.standard_normal(b) if noisy else _NO_DRAWS
        drops = rng.random(b) if dropping else _NO_DRAWS
        args = (noise, 0.05, drops, 0.1, 0.05, 8.0)
        ref, ours = true.copy(), true.copy()
        finish_scan_numpy(ref, *args)
        observed = np.empty(b, np.float32)
        _finish_kernel(ours, *args, observed)
        assert ours.tobytes() == ref.tobytes(), trial
        assert observed.tobytes() == encode_scan(ref, 8.0).tobytes(), trial
        seen["+inf"] += int(np.isposinf(ref).sum())
        seen["-inf"] += int(np.isneginf(ref).sum())
        seen["nan"] += int(np.isnan(ref).sum())
        if noisy:
            moved = true + 0.05 * noise
            seen["noise pushed past max"] += int(((true <= 8.0) & (moved > 8.0)).sum())
            seen["noise pushed close"] += int(((true >= 0.05) & (moved < 0.05)).sum())
    assert min(seen.values()) >= 20, seen

def test_lidar_noise_dropout_and_rep117():
    cfg = LidarConfig(num_beams=360, range_noise_std_m=0.02, dropout_prob=0.05, max_range_m=8.0)
    s = LidarSensor(cfg, np.random.default_rng(0))
    centres, radii = np.zeros((0, 2)), np.zeros(0)
    # A ring of walls 5 m away in every direction (a 64-gon).
    k = np.arange(64)
    a0 = 2 * math.pi * k / 64
    a1 = 2 * math.pi * (k + 1) / 64
    segs = np.column_stack([5 * np.cos(a0), 5 * np.sin(a0), 5 * np.cos(a1), 5 * np.sin(a1)])
    exact = RayCaster(np.array(s.caster.angles), 8.0).cast((0, 0, 0), centres, radii, segs)
    errs, drops, n = [], 0, 0
    for _ in range(100):
        scan = s.measure(0.0, (0.0, 0.0, 0.0), centres, radii, segs).ranges
        drop = np.isnan(scan)
        drops += int(drop.sum())
        n += scan.size
        errs.append(scan[~drop] - exact[~drop])
    e = np.concatenate(errs)
    assert drops / n == pytest.approx(0.05, rel=0.1)
    assert e.std() == pytest.approx(0.02, rel=0.05)
    assert abs(e.mean()) < 4 * 0.02 / math.sqrt(e.size)
    # Nothing to hit: +inf; too close: -inf.
    empty = s.measure(0.0, (0.0, 0.0, 0.0), centres, radii, segs[:0]).ranges
    assert np.all(np.isposinf(empty) | np.isnan(empty))
    inside = s.measure(
        0.0, (0.0, 0.0, 0.0), np.array([[0.0, 0.0]]), np.array([0.5]), segs[:0]
    ).ranges
    assert np.all(np.isneginf(inside) | np.isnan(inside))
    enc = encode_scan(np.array([1.0, np.inf, np.nan, -np.inf, 9.0]), 8.0)
    assert enc.dtype == np.float32 and enc.tolist() == [1.0, 8.0, 8.0, 0.0, 8.0]


# ----------------------------------------------------------------------------- odometry


def test_odometry_noise_and_drift():
    o = Odometry(OdometryConfig(0.02, 0.01, 0.0), np.random.default_rng(0))
    m = np.array([o.measure(1.0, 0.5, 1 / 30) for _ in range(20000)])
    assert m[:, 0].std() == pytest.approx(0.02, rel=0.05) and m[:, 0].mean() == pytest.approx(
        1.0, abs=1e-3
    )
    assert m[:, 1].std() == pytest.approx(0.01, rel=0.05)
    exact = Odometry(OdometryConfig(0.0, 0.0, 0.0), np.random.default_rng(0))
    assert exact.measure(1.0, 0.5, 1 / 30) == (1.0, 0.5)
    drift = Odometry(OdometryConfig(0.0, 0.0, 0.05), np.random.default_rng(0))
    biases = []
    for _ in range(3000):  # 100 s
        biases.append(drift.measure(0.0, 0.0, 1 / 30)[1])
    # Random walk: after T seconds the bias has std 0.05 sqrt(T); here it must have moved.
    assert abs(biases[-1]) > 0.0 and np.std(np.diff(biases)) == pytest.approx(
        0.05 * math.sqrt(1 / 30), rel=0.1
    )


def test_emtm_reports_low_quality_samples_lost_as_the_deploy_gate_does():
    """One gate on both sides: the simulated tracker reports a sample below
    ``reject_quality`` LOST, and the deployment's converter (which reads the same field of the
    env's config) turns the same packet into the same status."""
    from accompany_gym.deploy.emtm import DeployEmtmConfig, EmtmConverter
    from accompany_gym.deploy.messages import EmtmPacket

    cfg = EmtmConfig.noise_free()
    sensor = EmtmSensor(cfg, np.random.default_rng(0))
    robot = (0.0, 0.0, 0.0)
    conv = EmtmConverter(DeployEmtmConfig(position_unit_m=1.0), cfg)
    for r, expected in ((1.0, TRACKING), (2.6, UNCERTAIN), (3.0, LOST), (3.9, LOST)):
        q = sensor.quality(r)
        assert (q < cfg.reject_quality) == (expected == LOST)
        got = sensor.measure(0.0, robot, (0.0, r, 0.0))
        assert got.status == expected, r
        packet = EmtmPacket(
            position_m=(0.0, r, 0.0), quaternion_xyzw=(0.0, 0.0, 0.0, 1.0), tracking=True,
            quality=q, metal_distortion=float("nan"), frame_id=-1, arrival_s=0.0,
            latency_s=0.0, status=STATUS_NAMES[got.status] if got.valid else None,
        )
        assert conv.convert(packet)[0].status == expected, r
    loose = EmtmSensor(EmtmConfig.noise_free(reject_quality=0.0), np.random.default_rng(0))
    assert loose.measure(0.0, robot, (0.0, 3.0, 0.0)).status == UNCERTAIN


def test_scan_points_are_the_one_scan_to_obstacle_conversion():
    """ScanPoints against a hand computation: the mount offset and yaw, "no return" at max
    range (as float32), a 0 reading (too close) kept as an obstacle, the person's returns
    excluded by distance; the safety layer, the shield and the clusterer all use it."""
    from accompany_gym.observation import ScanPoints

    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2])
    sp = ScanPoints(angles, 5.6, mount_pose=(0.1, -0.2, math.pi / 2))
    r = np.array([1.0, np.float32(5.6), 0.0, 2.0], dtype=np.float64)
    x, y = sp.xy(r)
    np.testing.assert_allclose(x, [0.1, 0.1 - 5.6, 0.1, 0.1 + 2.0], atol=1e-6)
    np.testing.assert_allclose(y, [-0.2 + 1.0, -0.2, -0.2, -0.2], atol=1e-6)
    assert sp.returns(r, x, y).tolist() == [True, False, True, True]
    person = (0.1, 0.8)  # where beam 0's return lies
    assert sp.returns(r, x, y, person, 0.45).tolist() == [False, False, True, True]


def test_scan_points_in_one_pass_are_xy_and_returns():
    """``ScanPoints.points`` (one compiled pass) against ``xy`` then ``returns``, bit for bit,
    on 2,000 random scans: with and without a mount offset, moved to an origin or not, the
    person's returns excluded or not; max-range, zero, NaN and infinite readings."""
    from accompany_gym.observation import ScanPoints

    rng = np.random.default_rng(29)
    excluded = moved = 0
    for k in range(2000):
        n = int(rng.integers(1, 400))
        angles = np.sort(rng.uniform(-math.pi, math.pi, n))
        mount = (0.0, 0.0, 0.0) if k % 3 else tuple(float(v) for v in rng.normal(scale=0.2, size=3))
        sp = ScanPoints(angles, 8.0, mount_pose=mount)
        r = rng.uniform(0.0, 8.0, n).astype(np.float32).astype(np.float64)
        r[rng.random(n) < 0.2] = np.float32(8.0)
        r[rng.random(n) < 0.02] = rng.choice([0.0, np.nan, np.inf])
        origin = None if k % 2 else tuple(float(v) for v in rng.normal(scale=0.1, size=3))
        person = None if k % 5 == 0 else tuple(float(v) for v in rng.uniform(-3, 3, 2))
        excl = float(rng.uniform(0.0, 1.0))
        with np.errstate(invalid="ignore"):  # an infinite reading moved is NaN, as it should
            x, y = sp.xy(r, origin)
            keep = sp.returns(r, x, y, person, excl)
        gx, gy, gkeep = sp.points(r, origin, person, excl)
        assert np.array_equal(gx.view(np.int64), x.view(np.int64)), k
        assert np.array_equal(gy.view(np.int64), y.view(np.int64)), k
        assert np.array_equal(gkeep, keep), k
        excluded += int(np.sum(sp.returns(r, x, y) & ~keep))
        moved += origin is not None
    assert excluded > 1000 and moved == 1000


def _ages_to_check(rng: np.random.Generator) -> np.ndarray:
    """Ages as the env makes them (differences of sample clocks), near-ties of the rounding
    to 1 us, exact ties, zeros of both signs, huge, infinite and NaN values, random bits."""
    grid = np.arange(-40, 400) / 30.0
    clock = (grid[:, None] - grid[None, ::7]).ravel()
    k = rng.integers(-(10**9), 10**9, 200_000).astype(np.float64)
    near_half = (k + 0.5) / 1e6 + rng.integers(-3, 4, k.size) * 1e-16
    ties = np.array([0.0078125, -0.0078125, 0.5078125, 1.0 / 64, 3.0 / 128, 2.0**-7 * 5**6])
    specials = np.array([0.0, -0.0, 1e-9, -1e-9, 4.9e-7, 5e-7, -5e-7, 2147.48, 2147.49, 1e300, -1e300,
                         np.inf, -np.inf, np.nan, 5e-324, -5e-324])
    uniform = rng.uniform(-3.0, 3.0, 200_000)
    bits = rng.integers(0, 2**63, 200_000, dtype=np.uint64).view(np.float64)
    return np.concatenate([clock, near_half, ties, specials, uniform, bits])


def test_round_to_us_is_pythons_round_to_6_decimals_bit_for_bit():
    from accompany_gym.observation import round_to_us

    values = _ages_to_check(np.random.default_rng(7)).tolist()
    got = np.array([round_to_us(x) for x in values])
    want = np.array([round(x, 6) for x in values])
    assert got.view(np.uint64).tolist() == want.view(np.uint64).tolist()
    # The fallback is taken where it must be: exactly on a tie and next to one.
    assert round_to_us(0.0078125) == round(0.0078125, 6) == 0.007812
    assert math.copysign(1.0, round_to_us(-1e-9)) == -1.0


def test_sample_age_clamps_like_min_of_max():
    from accompany_gym.observation import round_to_us, sample_age

    rng = np.random.default_rng(8)
    for t, ts in zip(rng.uniform(-1, 5, 20_000).tolist(), rng.uniform(-2, 5, 20_000).tolist()):
        want = min(max(round(t - ts, 6), 0.0), 1.0)
        got = sample_age(t, ts, 1.0)
        assert np.float64(got).tobytes() == np.float64(want).tobytes()
    assert sample_age(1.0, -math.inf, 0.5) == 0.5
    assert math.isnan(sample_age(math.nan, 0.0, 0.5))
    assert math.copysign(1.0, sample_age(1.0, 1.0 + 1e-9, 0.5)) == math.copysign(1.0, round_to_us(-1e-9))


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"transmitter_pose_robot": (0.12, -0.05, 0.3)},
        {"bias_amplitude_m": 0.0, "yaw_noise_std_rad": 0.0},
        {"pos_noise_std_m": 0.0, "dropout_start_prob": 0.05, "reject_quality": 0.05},
    ],
)
def test_compiled_emtm_sample_is_the_interpreted_one_bit_for_bit(kw):
    """The EMTM's sample runs as one compiled call; two sensors of one seed, one compiled and
    one interpreted, give the same readings to the bit and leave their noise streams in the
    same place, over ranges inside, about and beyond the uncertain and maximum ranges,
    through dropout bursts and across the noise blocks' ends (where the compiled path hands
    over to the interpreted one)."""
    a, b = _emtm(5, **kw), _emtm(5, **kw)
    rng = np.random.default_rng(9)
    statuses = set()
    for k in range(6000):
        robot = (float(rng.uniform(-5, 5)), float(rng.uniform(-5, 5)), float(rng.uniform(-4, 4)))
        r, phi = float(rng.uniform(0.0, 5.0)), float(rng.uniform(-math.pi, math.pi))
        person = (robot[0] + r * math.cos(phi), robot[1] + r * math.sin(phi), float(rng.uniform(-4, 4)))
        t = k / 30.0
        got = a.measure(t, robot, person)
        want = b.measure_python(t, robot, person)
        assert np.array(got).tobytes() == np.array(want).tobytes(), k
        assert a.in_burst == b.in_burst and a.noise.positions == b.noise.positions, k
        statuses.add(got.status)
    assert statuses == {TRACKING, UNCERTAIN, LOST}
    assert a.noise.rng.bit_generator.state == b.noise.rng.bit_generator.state  # blocks refilled alike


def test_observation_clamps_are_min_of_max_bit_for_bit():
    """emtm_fields and sensor_observation write their clamps out; against min(max(.)) on
    poses and twists beyond the bounds, at them, signed zeros, infinities and NaN."""
    from accompany_gym.config import EnvConfig
    from accompany_gym.observation import ObservationLayout, emtm_fields, sensor_observation
    from accompany_gym.sensors.emtm import EmtmReading

    layout = ObservationLayout.from_config(EnvConfig())
    r = layout.emtm_max_range_m + 1.0
    pi32 = float(np.nextafter(np.float32(math.pi), np.float32(0.0)))
    v_lim, w_lim = layout.twist_limits
    values = [0.0, -0.0, 1.0, -1.0, r, -r, 7.0, -7.0, 3.2, -3.2, math.inf, -math.inf, math.nan]
    scan = np.zeros(layout.num_beams, np.float32)
    for x in values:
        for yaw in values:
            reading = EmtmReading(x, -x, yaw, TRACKING, 0.5, 0.9)
            got = emtm_fields(reading, reading, 1.0, layout)[:3]
            want = (min(max(x, -r), r), min(max(-x, -r), r), min(max(yaw, -pi32), pi32))
            assert np.array(got).tobytes() == np.array(want).tobytes(), (x, yaw)
            obs = sensor_observation(layout, reading, reading, scan, 0.9, (x * 3, yaw * 5), 1.0)
            twist = (min(max(x * 3, -v_lim), v_lim), min(max(yaw * 5, -w_lim), w_lim))
            assert obs["odom_twist"].tobytes() == np.array(twist, np.float32).tobytes(), (x, yaw)
