"""The behaviour policy: observer-, past- and scene-dependent, stochastic, multi-modal, collision-free.
The policy runs here without rendering, over many episodes with fixed seeds."""

import numpy as np
import pytest
from synth_oracle import distance_to_occupied

from a2s_slam.synth import agent, home, policy


@pytest.fixture(scope="module")
def world():
    body = agent.make_body("cat")
    layout = home.base_layout()
    grid = home.occupancy_grid(layout)
    free = home.inflate(grid, body.radius)
    return body, grid, free, home.places(layout, free, grid)


def _episode(world, rng, observer_speed, steps=60):
    """The agent starts dwelling at the window; the observer starts 1.4-2.0 m away and either stands
    still or walks straight at the agent at ``observer_speed`` (until 1 m away, when the episode ends)."""
    body, grid, free, places = world
    pol = policy.Policy(body, grid, free, places, rng, start_place=home.PLACES.index("window"))
    pol.state.dwell_end = 1e9  # it would stay at the window, unless the observer changes its mind
    ang = rng.uniform(0, 2 * np.pi)
    obs = pol.state.xy + rng.uniform(1.4, 2.0) * np.array([np.cos(ang), np.sin(ang)])
    modes = []
    for i in range(steps):
        to_agent = pol.state.xy - obs
        dist = np.linalg.norm(to_agent)
        if observer_speed > 0 and dist < 1.0:
            break
        vel = observer_speed * to_agent / dist
        obs = obs + vel * 0.1
        modes.append(pol.step(i * 0.1, obs, vel).mode)
    return modes


def _two_proportion_z(k1, n1, k2, n2):
    p = (k1 + k2) / (n1 + n2)
    return (k1 / n1 - k2 / n2) / np.sqrt(p * (1 - p) * (1 / n1 + 1 / n2))


def test_still_observer_draws_the_agent_in_fast_one_makes_it_flee(world):
    n = 80
    rng = np.random.default_rng(11)
    still = [_episode(world, rng, 0.0) for _ in range(n)]
    fast = [_episode(world, rng, 1.3) for _ in range(n)]
    approach = policy.MODES.index("approach"), policy.MODES.index("flee")
    a_still = sum(approach[0] in m for m in still)
    a_fast = sum(approach[0] in m for m in fast)
    f_still = sum(approach[1] in m for m in still)
    f_fast = sum(approach[1] in m for m in fast)
    assert a_still / n > 0.5 and a_fast / n < 0.1
    assert _two_proportion_z(a_still, n, a_fast, n) > 5.0  # far beyond chance
    assert f_fast / n > 0.8 and f_still == 0
    assert _two_proportion_z(f_fast, n, f_still, n) > 5.0


def test_next_goal_depends_on_time_since_last_visit(world):
    body, grid, free, places = world
    pol = policy.Policy(body, grid, free, places, np.random.default_rng(0), start_place=1)
    bowl = home.PLACES.index("bowl")
    pol.state.last_visit[:4] = [-1000.0, -1000.0, -1000.0, -1000.0]
    hungry = pol.place_probabilities(0.0, exclude=1)[bowl]
    pol.state.last_visit[bowl] = -5.0  # just ate
    fed = pol.place_probabilities(0.0, exclude=1)[bowl]
    assert hungry > 0.3 and fed < 0.1 * hungry
    # and the sampled choices follow: over many decisions the bowl is chosen far less after eating
    counts = []
    for last in (-1000.0, -5.0):
        rng = np.random.default_rng(5)
        chosen = 0
        for _ in range(100):
            p = policy.Policy(body, grid, free, places, rng, start_place=1)
            p.state.last_visit[:4] = [last, -1000.0, -1000.0, -1000.0]
            p._choose_place(0.0)
            chosen += p.state.goal == bowl
        counts.append(chosen)
    assert _two_proportion_z(counts[0], 100, counts[1], 100) > 4.0


def _free_run(world, seed, steps=300):
    body, grid, free, places = world
    rng = np.random.default_rng(seed)
    pol = policy.Policy(body, grid, free, places, rng)
    xy, goals = [], []
    far = np.array([0.5, 0.5])  # an observer out of the way, still
    for i in range(steps):
        lab = pol.step(i * 0.1, far, np.zeros(2))
        xy.append(pol.state.xy.copy())
        goals.append(lab.goal)
    return np.array(xy), goals


def test_policy_is_stochastic_and_multimodal(world):
    """From the same start the agent heads for several different places and takes different paths."""
    body, grid, free, places = world
    first_goals, paths = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        pol = policy.Policy(body, grid, free, places, rng, start_place=2)
        pol.state.last_visit[:4] = -1000.0
        pol._choose_place(0.0)
        first_goals.append(pol.state.goal)
        if pol.state.goal == home.PLACES.index("bowl"):
            paths.append(pol.state.path)
    counts = np.bincount(first_goals, minlength=4)
    assert (counts[[0, 1, 3]] >= 4).all() and counts[2] == 0  # three modes; never the place it is at
    mids = np.array([p[len(p) // 2] if len(p) > 2 else p.mean(0) for p in paths])
    assert len(paths) >= 4 and np.ptp(mids, axis=0).max() > 0.3  # different routes to the same goal


def test_no_path_crosses_furniture(world, agent_gt):
    body, grid, _, _ = world
    points = np.concatenate([_free_run(world, seed)[0] for seed in range(12)])
    d = distance_to_occupied(points, grid.occupied, grid.origin, grid.cell)
    assert d.min() > body.radius
    # the generated videos: every ground-truth root position against that day's occupancy grid
    _, gt = agent_gt
    roots = gt["T_world_agent"][:, :2, 3]
    d = distance_to_occupied(roots, gt["occupancy"], gt["occupancy_origin"], float(gt["occupancy_cell"]))
    assert d.min() > float(gt["agent_radius"])


def test_goal_labels_are_consistent_with_the_motion(world):
    xy, goals = _free_run(world, 3, steps=600)
    places = world[3]
    # whenever the label switches away from a place the agent was dwelling at, it was at that place
    for i in range(1, len(goals)):
        if goals[i] != goals[i - 1] and goals[i - 1] < 4:
            assert np.linalg.norm(xy[i - 1] - places[goals[i - 1]]) < 0.15
