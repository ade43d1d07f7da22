import numpy as np
import pytest

from idbf_lr.envs.ego_driving import CorridorGeometry, EgoDrivingEnv, driving_reference_action


@pytest.fixture(scope="module")
def env():
    env = EgoDrivingEnv()
    yield env
    env.close()


def _state_at_bottom(y: float, heading: float = 0.0):
    return np.array([0.0, y, heading, 0.0])


def test_wall_distance_matches_the_corridor_geometry(env):
    g = CorridorGeometry()
    # car heading +x on the bottom side: its long sides face the walls at y = -12 and y = -8
    for y in (-15.0, -16.0, -14.0):
        expected = min(y - (-g.outer_half_size), -g.inner_half_size - y) - g.car_width / 2
        assert env.wall_distance(_state_at_bottom(y), query_radius=3.0) == pytest.approx(expected, abs=1e-4)


def test_collision_flag_at_the_wall_and_not_before(env):
    g = CorridorGeometry()
    touching = -g.outer_half_size + g.car_width / 2 + 0.01
    env.reset(options={"state": _state_at_bottom(touching)})
    assert env.step(np.array([-1.0, 0.0]))[4]["collision"]  # speed command -1 = stand still
    env.reset(options={"state": _state_at_bottom(touching + 0.05)})
    assert not env.step(np.array([-1.0, 0.0]))[4]["collision"]


def test_car_driving_straight_into_a_wall_stops_there_and_stays_in_collision(env):
    obs, info = env.reset(options={"state": [0.0, -15.0, np.pi / 2, 0.0]})  # facing the inner block
    flags = []
    for _ in range(60):
        obs, _, _, _, info = env.step(driving_reference_action(obs["agent_pos"]))
        flags.append(info["collision"])
    assert not flags[0] and all(flags[-20:])
    assert -0.01 < info["wall_distance"] <= env.contact_tolerance
    assert obs["agent_pos"][1] < -13.0  # never passed through the wall


def test_reference_drives_forward_at_3_5_metres_per_second(env):
    action = driving_reference_action(np.zeros(4))
    np.testing.assert_allclose(action, [2 * 3.5 / 5.0 - 1, 0.0], rtol=1e-6)
    obs, _ = env.reset(options={"state": [-6.0, -15.0, 0.0, 0.0]})
    for _ in range(40):
        obs, *_ = env.step(action)
    assert obs["agent_pos"][3] == pytest.approx(3.5, abs=0.01)
    assert obs["agent_pos"][2] == pytest.approx(0.0, abs=1e-9)


def test_projecting_the_centre_line_gives_back_its_arc_length():
    g = CorridorGeometry()
    for s in np.linspace(0.0, g.perimeter, 17, endpoint=False):
        point, tangent = g.centre_line(s)
        assert g.project(point) == pytest.approx(s, abs=1e-9)
        ahead, _ = g.centre_line(s + 1e-4)  # the tangent is the direction the line runs in
        np.testing.assert_allclose(tangent, (ahead - point) / 1e-4, atol=1e-6)


# (point, arc length of its closest centre-line point, distance to it), worked out by hand on the square
# with corners (+-15, +-15), arc 0 at (0, -15), counter-clockwise.
OFF_THE_LINE = [
    ((3.0, -13.0), 3.0, 2.0),  # inside, bottom side
    ((-1.0, -15.5), 119.0, 0.5),  # just before arc 0: wraps to the end of the loop
    ((16.0, 4.0), 34.0, 1.0),  # outside, right side: 2 * 15 + 4
    ((-2.0, 17.0), 62.0, 2.0),  # outside, top side: 4 * 15 + 2
    ((-14.0, -5.0), 95.0, 1.0),  # inside, left side: 6 * 15 + 5
    ((12.0, -11.0), 19.0, 3.0),  # inside a corner: the right side (3 m) is nearer than the bottom (4 m)
    # outside a corner, in the corridor: the bottom side's line is nearer (1 m), but its closest point,
    # the corner (15, -15), is sqrt(1.5^2 + 1) = 1.80 m away; (15, -14) on the right side is 1.5 m away
    ((16.5, -14.0), 16.0, 1.5),
    ((-16.5, 14.0), 76.0, 1.5),  # the same at the top-left corner: (-15, 14), 6 * 15 - 14
    ((17.0, -18.0), 15.0, np.sqrt(13.0)),  # beyond the corner diagonally: the corner itself
]


@pytest.mark.parametrize("position,arc,distance", OFF_THE_LINE)
def test_project_finds_the_closest_centre_line_point(position, arc, distance):
    g = CorridorGeometry()
    assert g.project(np.array(position)) == pytest.approx(arc, abs=1e-9)
    closest, _ = g.centre_line(arc)
    assert np.linalg.norm(closest - np.array(position)) == pytest.approx(distance, abs=1e-9)


def test_project_agrees_with_a_dense_search_anywhere_in_the_corridor():
    g = CorridorGeometry()
    rng = np.random.default_rng(0)
    points = rng.uniform(-g.outer_half_size, g.outer_half_size, size=(400, 2))
    points = points[np.abs(points).max(axis=1) > g.inner_half_size]  # in the corridor
    line, _ = g.centre_line(np.linspace(0.0, g.perimeter, 12_001))  # every centimetre
    for p in points:
        nearest = np.linalg.norm(line - p, axis=1).min()
        closest, _ = g.centre_line(g.project(p))
        assert np.linalg.norm(closest - p) == pytest.approx(nearest, abs=5e-3)


def test_same_seed_gives_identical_images():
    a, b = EgoDrivingEnv(), EgoDrivingEnv()
    obs_a, _ = a.reset(seed=3)
    obs_b, _ = b.reset(seed=3)
    for _ in range(5):
        obs_a, *_ = a.step(np.array([0.2, 0.3]))
        obs_b, *_ = b.step(np.array([0.2, 0.3]))
    assert obs_a["pixels"].shape == (64, 64, 3) and obs_a["pixels"].dtype == np.uint8
    assert np.array_equal(obs_a["pixels"], obs_b["pixels"])
    assert obs_a["pixels"].std() > 5  # walls and floor are visible
    a.close()
    b.close()
