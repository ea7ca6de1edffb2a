"""Physics: exact unicycle motion in free space, contacts, the person's body, the drive."""

from __future__ import annotations

import math

import numpy as np
import pytest

from accompany_gym.config import RobotConfig
from accompany_gym.geometry import unicycle_step
from accompany_gym.humans.base import PersonState
from accompany_gym.world import CONTACT_TOLERANCE_M, DiffDrive, ObstacleSet, World

DT = 1 / 30


def _world(obs=None, robot=(0.0, 0.0, 0.0), person=None):
    person = person or PersonState(-10.0, -10.0, 0.0, 0.0, 0.0)
    return World(obs or ObstacleSet(), robot, 0.25, 30.0, person, 0.2)


def test_free_motion_is_the_exact_unicycle():
    w = _world()
    rng = np.random.default_rng(0)
    pose = (0.0, 0.0, 0.0)
    p = w.person
    for _ in range(600):
        v, om = rng.uniform(-1.5, 1.5), rng.uniform(-2, 2)
        w.step(v, om, p, DT)
        pose = unicycle_step(*pose, v, om, DT)
    got = w.robot_pose()
    assert got[:2] == pytest.approx(pose[:2], abs=1e-9)
    assert math.cos(got[2] - pose[2]) == pytest.approx(1.0, abs=1e-12)


def test_robot_cannot_drive_through_a_wall_and_the_contact_is_detected():
    obs = ObstacleSet()
    obs.add_segment(1.0, -2.0, 1.0, 2.0)
    obs.add_box(0.0, 3.0, 1.0, 1.0, 0.3)
    obs.add_circle(-2.0, 0.0, 0.5)
    w = _world(obs)
    touched = False
    min_d = math.inf
    for _ in range(90):
        w.step(1.0, 0.0, w.person, DT)
        d = w.robot_obstacle_distance()
        min_d = min(min_d, d)
        touched |= d <= CONTACT_TOLERANCE_M
    assert touched
    assert min_d > -0.05  # at most one step of overlap before the solver pushes back
    assert w.robot_pose()[0] < 1.0 - 0.25 + 0.01  # it stays in front of the wall
    # Distances to every kind of obstacle agree with geometry.
    assert obs.min_distance(0.0, 1.0, 0.25) == pytest.approx(
        min(1.0, 3.0 - 0.5 - 1.0, math.hypot(2, 1) - 0.5) - 0.25
    )


def _dense_distances(obs, x, y, radius):
    """Independent reference: every circle and every segment, vectorised, no pruning."""
    d = np.hypot(obs.centres[:, 0] - x, obs.centres[:, 1] - y) - obs.radii - radius
    seg = obs.segments
    ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    t = np.clip(((x - seg[:, 0]) * ex + (y - seg[:, 1]) * ey) / (ex * ex + ey * ey), 0.0, 1.0)
    return np.concatenate([d, np.hypot(seg[:, 0] + t * ex - x, seg[:, 1] + t * ey - y) - radius])


def test_min_distance_matches_dense_computation():
    rng = np.random.default_rng(1)
    obs = ObstacleSet()
    for _ in range(5):
        obs.add_circle(*rng.uniform(-5, 5, 2), rng.uniform(0.1, 0.8))
    for _ in range(3):
        obs.add_box(*rng.uniform(-5, 5, 2), *rng.uniform(0.2, 2.0, 2), rng.uniform(-3, 3))
    obs.add_segment(-6, -6, 6, -6)
    for x, y in rng.uniform(-6, 6, (300, 2)):
        assert obs.min_distance(x, y, 0.25) == pytest.approx(
            float(np.min(_dense_distances(obs, x, y, 0.25))), abs=1e-12
        )


def _push_out_python(obs, x, y, radius, iterations=3, circles=True):
    """The plain-Python sweeps the compiled :meth:`ObstacleSet.push_out` replaced (with
    ``math.hypot``): the reference it must reproduce bit for bit."""
    segs = []
    for k, (ax, ay, bx, by) in enumerate(obs.segments.tolist()):
        ex, ey = bx - ax, by - ay
        len2 = ex * ex + ey * ey
        segs.append((ax, ay, ex, ey, 1.0 / len2 if len2 > 0 else 0.0, obs.segment_groups[k]))
    boxes = obs.box_circles.tolist()
    cl = list(zip(obs.centres[:, 0].tolist(), obs.centres[:, 1].tolist(), obs.radii.tolist()))
    first = math.inf
    for sweep in range(iterations):
        changed = False
        for cx, cy, r in cl if circles else ():
            dx, dy = x - cx, y - cy
            dist = math.hypot(dx, dy)
            pen = r + radius - dist
            if sweep == 0 and -pen < first:
                first = -pen
            if pen > 0.0:
                if dist < 1e-12:
                    dx, dy, dist = 1.0, 0.0, 1.0
                x += dx / dist * pen
                y += dy / dist * pen
                changed = True
        for ax, ay, ex, ey, inv, group in segs:
            if group >= 0:
                bx, by, br = boxes[group]
                gap = math.hypot(bx - x, by - y) - br - radius
                if gap >= (first if sweep == 0 and circles else 0.0) or (sweep > 0 and gap >= 0.0):
                    continue
            px, py = x - ax, y - ay
            t = min(max((px * ex + py * ey) * inv, 0.0), 1.0)
            dx, dy = px - t * ex, py - t * ey
            dist = math.hypot(dx, dy)
            pen = radius - dist
            if sweep == 0 and -pen < first:
                first = -pen
            if pen > 0.0:
                if dist < 1e-12:
                    dx, dy, dist = -ey, ex, max(math.hypot(ex, ey), 1e-12)
                x += dx / dist * pen
                y += dy / dist * pen
                changed = True
        if not changed:
            break
    return x, y, first


def _min_distance_python(obs, x, y, radius):
    """The plain-Python loop the compiled :meth:`ObstacleSet.min_distance` replaced."""
    best = math.inf
    for (cx, cy), r in zip(obs.centres.tolist(), obs.radii.tolist()):
        best = min(best, math.hypot(cx - x, cy - y) - r)
    boxes = obs.box_circles.tolist()
    for k, (ax, ay, bx, by) in enumerate(obs.segments.tolist()):
        g = obs.segment_groups[k]
        if g >= 0 and math.hypot(boxes[g][0] - x, boxes[g][1] - y) - boxes[g][2] >= best:
            continue
        ex, ey = bx - ax, by - ay
        len2 = ex * ex + ey * ey
        px, py = x - ax, y - ay
        t = min(max((px * ex + py * ey) * (1.0 / len2 if len2 > 0 else 0.0), 0.0), 1.0)
        best = min(best, math.hypot(px - t * ex, py - t * ey))
    return best - radius


@pytest.mark.parametrize("layout", ["mixed", "corridor", "circles only", "walls only", "empty"])
def test_the_compiled_sweeps_are_the_python_loops_bit_for_bit(layout):
    """Push-out and distance on random scenes and points (many overlapping, some at a
    centre or on a wall exactly: the degenerate normals) against the plain-Python loops with
    math.hypot, to the bit: the env's episodes did not change when they were compiled."""
    rng = np.random.default_rng(len(layout))
    for scene in range(20):
        obs = ObstacleSet()
        if layout in ("mixed", "circles only"):
            for _ in range(rng.integers(1, 12)):
                obs.add_circle(*rng.uniform(-4, 4, 2), rng.uniform(0.1, 1.0))
        if layout in ("mixed", "walls only"):
            for _ in range(rng.integers(1, 4)):
                obs.add_box(*rng.uniform(-4, 4, 2), *rng.uniform(0.2, 2.0, 2), rng.uniform(-3, 3))
            obs.add_segment(-5, -5, 5, -5)
            obs.add_segment(1.0, 1.0, 1.0, 1.0)  # a segment of no length
        if layout == "corridor":
            obs.add_segment(-6, -0.6, 6, -0.6)
            obs.add_segment(-6, 0.6, 6, 0.6)
            obs.add_circle(0.0, 0.0, 0.3)
        points = rng.uniform(-5.5, 5.5, (200, 2)).tolist()
        points += [(float(c[0]), float(c[1])) for c in obs.centres]  # dead centre
        points += [(-2.0, -5.0), (1.0, 1.0)]  # on a wall; on the point segment
        for x, y in points:
            for radius, circles in ((0.25, True), (0.2, False), (0.0, True)):
                got = obs.push_out(x, y, radius, circles=circles)
                ref = _push_out_python(obs, x, y, radius, circles=circles)
                assert got == ref, (layout, scene, x, y, radius, circles, got, ref)
                assert type(got[0]) is float
            assert obs.min_distance(x, y, 0.25) == _min_distance_python(obs, x, y, 0.25)
        # Moved circles are seen where they are now.
        if obs.num_circles:
            obs.move_circle(0, 0.5, -0.5)
            assert obs.push_out(0.6, -0.4, 0.25) == _push_out_python(obs, 0.6, -0.4, 0.25)


def test_the_person_pushes_the_robot_and_is_not_pushed():
    person = PersonState(-2.0, 0.0, 0.0, 1.0, 0.0)
    w = _world(person=person)
    p = person
    for _ in range(90):
        p = PersonState(p.x + 1.0 * DT, 0.0, 0.0, 1.0, 0.0)
        w.step(0.0, 0.0, p, DT)
    assert w.person.x == pytest.approx(-2.0 + 3.0)
    # The robot was shoved ahead of the walking person instead of being walked through.
    assert w.robot_pose()[0] > w.person.x + 0.25 + 0.2 - 0.06
    assert w.robot_person_distance() > -0.06


def test_moving_obstacle_shuttles():
    obs = ObstacleSet()
    obs.add_moving_circle((0.0, 5.0), (1.0, 0.0), amp_m=2.0, speed_mps=1.0, r=0.3)
    w = _world(obs)
    xs = []
    for _ in range(300):
        w.step(0.0, 0.0, w.person, DT)
        xs.append(obs.centres[0, 0])
    assert max(xs) == pytest.approx(2.0, abs=0.05) and min(xs) == pytest.approx(-2.0, abs=0.05)
    body_x = w.moving_bodies[0][1].position.x
    assert body_x == pytest.approx(xs[-1], abs=1e-9)



class _PublicApi:
    """The Chipmunk calls ``World.step`` makes through pymunk's binding, made through pymunk's
    public properties and ``Space.step`` instead."""

    def __init__(self, world):
        bodies = [world.robot_body, world.person_body, *(b for _, b in world.moving_bodies)]
        self.bodies = {b._body: b for b in bodies}
        self.space = world.space

    def cpBodySetVelocity(self, ptr, v):
        self.bodies[ptr].velocity = v

    def cpBodySetAngularVelocity(self, ptr, w):
        self.bodies[ptr].angular_velocity = w

    def cpBodySetPosition(self, ptr, p):
        self.bodies[ptr].position = p

    def cpBodyGetPosition(self, ptr):
        return self.bodies[ptr].position

    def cpBodyGetAngle(self, ptr):
        return self.bodies[ptr].angle

    def cpSpaceStep(self, ptr, dt):
        assert ptr == self.space._space
        self.space.step(dt)


def _pushing_scene():
    """A robot driven at random among a wall, a box, a disc and a shuttling disc, a person
    walking up behind it."""
    obs = ObstacleSet()
    obs.add_segment(1.5, -3.0, 1.5, 3.0)
    obs.add_box(0.0, 1.6, 1.0, 1.0, 0.3)
    obs.add_circle(-1.0, -1.0, 0.4)
    obs.add_moving_circle((0.0, -0.2), (1.0, 0.0), amp_m=1.2, speed_mps=0.8, r=0.3)
    person = PersonState(-2.0, 0.0, 0.0, 1.0, 0.0)
    return World(obs, (0.0, 0.0, 0.0), 0.25, 30.0, person, 0.2), person


def test_the_fast_chipmunk_calls_move_the_world_as_the_public_api_does(monkeypatch):
    """``World.step`` sets and reads the bodies and steps the space through pymunk's cffi
    binding; the same episode through the public properties gives the same poses and
    distances to the last bit (contacts with the wall or the box and with the shuttling disc
    on the way, the person walking up to 0.03 m of the robot)."""
    import accompany_gym.world.world as world_module

    def run(public):
        w, p = _pushing_scene()
        if public:
            monkeypatch.setattr(world_module, "_cp", _PublicApi(w))
        rng = np.random.default_rng(3)
        out, touched = [], 0
        for _ in range(300):
            p = PersonState(p.x + 0.6 * DT, p.y, 0.0, 0.6, 0.0)
            w.step(rng.uniform(-0.5, 1.5), rng.uniform(-2, 2), p, DT)
            out.append((*w.robot_pose(), w.robot_obstacle_distance(), w.robot_person_distance()))
            touched += w.robot_obstacle_distance() <= CONTACT_TOLERANCE_M
        monkeypatch.undo()
        return np.array(out), touched, w

    fast, touched, w = run(public=False)
    public, _, _ = run(public=True)
    assert touched > 10  # the robot did push against obstacles
    assert fast.tobytes() == public.tobytes()
    body = w.robot_body.position  # the body itself where the world says the robot is
    assert (body.x, body.y) == w.robot_pose()[:2]

def test_drive_limits_and_delay():
    cfg = RobotConfig(
        max_speed_mps=1.5, max_turn_rate_radps=2.0, max_accel_mps2=3.0, max_angular_accel_radps2=6.0
    )
    d = DiffDrive(cfg, DT)
    v, w = d.apply(10.0, -10.0)
    assert (v, w) == pytest.approx((3.0 * DT, -6.0 * DT))
    for _ in range(60):
        v, w = d.apply(10.0, -10.0)
    assert (v, w) == (1.5, -2.0)
    wheel = DiffDrive(RobotConfig(max_wheel_speed_mps=1.0, wheel_base_m=0.5), DT)
    v, w = wheel.saturate(1.0, 2.0)
    assert abs(v) + abs(w) * 0.25 == pytest.approx(1.0)
    delayed = DiffDrive(RobotConfig(actuation_delay_s=0.1, max_accel_mps2=100.0), DT)
    out = [delayed.apply(1.0, 0.0)[0] for _ in range(5)]
    assert out == [0.0, 0.0, 0.0, 1.0, 1.0]  # three control steps late


def test_free_wall_ends_get_posts_that_end_where_the_wall_does():
    """Door jambs and hallway ends (ends touching no other wall) get a post set back by its
    radius along the wall: its far point is the wall's end, so an opening keeps its width;
    corners and T-junctions get none."""
    from accompany_gym.scenarios import _ROOM_WALLS
    from accompany_gym.world.obstacles import wall_end_posts

    r = 0.05
    posts = wall_end_posts(_ROOM_WALLS, r)
    ends = [(-10.0, -1.2), (30.0, -1.2), (-10.0, 1.8), (11.4, 1.8), (12.6, 1.8), (30.0, 1.8)]
    assert len(posts) == len(ends)
    for (x, y, pr), (ex, ey) in zip(posts, ends):
        assert pr == r and math.hypot(x - ex, y - ey) == pytest.approx(r)
        assert abs(y - ey) < 1e-12  # on the wall's own line (these walls run along x)
    joined = [(6.0, 1.8), (18.0, 1.8), (6.0, 10.0), (18.0, 10.0)]  # T-junctions and corners
    assert all(math.hypot(x - jx, y - jy) > 1.0 for x, y, _ in posts for jx, jy in joined)
    # The door's width is unchanged: the posts' surfaces reach the jambs, not beyond.
    obs = ObstacleSet()
    for seg in _ROOM_WALLS:
        obs.add_segment(*seg)
    bare = obs.min_distance(12.0, 1.8, 0.0)
    for x, y, pr in posts:
        obs.add_circle(x, y, pr)
    assert obs.min_distance(12.0, 1.8, 0.0) == pytest.approx(bare) == pytest.approx(0.6)
    # A wall shorter than a post's diameter, free at both ends: one post at its middle.
    assert wall_end_posts(((0.0, 0.0, 0.05, 0.0),), r) == [(0.025, 0.0, r)]


def test_the_lidar_sees_a_door_jamb_from_inside_the_doorway():
    """From inside a doorway, in the wall's own line, a bare segment's end is edge-on to every
    beam: the jamb 0.4 m ahead is invisible. Its post is seen where the jamb is."""
    from accompany_gym.config import LidarConfig
    from accompany_gym.sensors.lidar import RayCaster, beam_angles
    from accompany_gym.world.obstacles import wall_end_posts

    walls = ((12.0, -20.0, 12.0, -0.5), (12.0, 0.5, 12.0, 20.0))  # the doorway scene's wall
    caster = RayCaster(beam_angles(LidarConfig(num_beams=360)), 10.0)
    seg = np.array(walls)
    pose = (12.0, 0.1, math.pi / 2)  # in the door, facing along the wall
    ahead = int(np.argmin(np.abs(beam_angles(LidarConfig(num_beams=360)))))
    bare = caster.cast(pose, np.zeros((0, 2)), np.zeros(0), seg)
    assert not np.isfinite(bare[ahead])  # nothing seen straight ahead
    posts = np.array(wall_end_posts(walls, 0.05))
    seen = caster.cast(pose, posts[:, :2], posts[:, 2], seg)
    assert seen[ahead] == pytest.approx(0.4, abs=1e-9)  # the jamb at y = 0.5


def test_the_compiled_separation_is_the_python_one_bit_for_bit():
    """The robot pushed out of the obstacles and the person (World._resolve_penetration,
    compiled) against the same steps in plain Python on random overlaps, the person dead on
    the robot included."""
    from accompany_gym.world.world import _separate_kernel

    rng = np.random.default_rng(4)
    obs = ObstacleSet()
    for _ in range(6):
        obs.add_circle(*rng.uniform(-2, 2, 2), rng.uniform(0.1, 0.5))
    obs.add_box(0.5, -1.0, 1.0, 0.5, 0.3)
    obs.add_segment(-3, 1.2, 3, 1.2)
    r, pr = 0.25, 0.2
    pushed_off_person = 0
    for k in range(5000):
        x, y = rng.uniform(-2.5, 2.5, 2).tolist()
        px, py = (x, y) if k % 100 == 0 else tuple((np.array([x, y]) + rng.normal(0, 0.4, 2)).tolist())
        pyaw = float(rng.uniform(-3, 3))
        # The reference: the loop as written before it was compiled.
        rx, ry, d_obs = obs.push_out(x, y, r)
        moved = d_obs < 0.0
        dx, dy = rx - px, ry - py
        dist = math.hypot(dx, dy)
        pen = r + pr - dist
        if pen > 0.0:
            if dist < 1e-12:
                side = pyaw + math.pi / 2
                dx, dy, dist = math.cos(side), math.sin(side), 1.0
            rx += dx / dist * pen
            ry += dy / dist * pen
            rx, ry, d2 = obs.push_out(rx, ry, r)
            d_obs = min(d_obs, d2)
            moved = True
            pushed_off_person += 1
        ref = (rx, ry, max(d_obs, 0.0), max(-pen, 0.0), moved)
        assert _separate_kernel(x, y, r, px, py, pyaw, pr, *obs.sweep_arrays()) == ref
    assert pushed_off_person > 1000


def test_drive_apply_is_the_min_max_law_bit_for_bit():
    """DiffDrive.apply writes its clamps out; against the law as min/max (saturation, then
    the acceleration limits about the wheels' velocity) on random, signed-zero, infinite and
    NaN commands, to the bit."""
    import math

    cfg = RobotConfig()
    drive = DiffDrive(cfg, DT)
    v = w = 0.0
    rng = np.random.default_rng(3)
    special = [0.0, -0.0, math.inf, -math.inf, math.nan, 1e-300, -1e-300]
    for k in range(5000):
        a = float(rng.uniform(-3, 3)) if k % 7 else special[k // 7 % len(special)]
        b = float(rng.uniform(-4, 4)) if k % 5 else special[k // 5 % len(special)]
        vs = min(max(a, -cfg.max_speed_mps), cfg.max_speed_mps)
        ws = min(max(b, -cfg.max_turn_rate_radps), cfg.max_turn_rate_radps)
        dv, dw = cfg.max_accel_mps2 * DT, cfg.max_angular_accel_radps2 * DT
        v, w = min(max(vs, v - dv), v + dv), min(max(ws, w - dw), w + dw)
        got = drive.apply(a, b)
        assert np.array(got).tobytes() == np.array((v, w)).tobytes(), (k, a, b)
        if not (math.isfinite(v) and math.isfinite(w)):
            drive.v, drive.w, v, w = 0.0, 0.0, 0.0, 0.0  # NaN sticks: start again
