"""The ETH/UCY and dog mocap adapters on the real files in ../shared/data (skipped where missing).
Counts are recomputed here from the raw lines in the simplest way, not with the adapters' code."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest
import torch
from support import DATA, need

from a2s_behavior import datasets
from a2s_behavior.adapters import dog_mocap, eth_ucy
from a2s_behavior.config import DataConfig
from a2s_behavior.data import MotionError
from a2s_behavior.encode import WindowSpec, make_windows

ETH_UCY = DATA / "eth-ucy"
DOG = DATA / "dog-mocap"

ROWS = {"biwi_eth": 5492, "biwi_hotel": 6543, "crowds_zara01": 5153, "crowds_zara02": 9722, "crowds_zara03": 5005,
        "students001": 21813, "students003": 17953, "uni_examples": 2747}
PEDESTRIANS = {"biwi_eth": 360, "biwi_hotel": 389, "crowds_zara01": 148, "crowds_zara02": 204, "crowds_zara03": 137,
               "students001": 415, "students003": 434, "uni_examples": 118}
WINDOWS_8_12 = {"eth": 364, "hotel": 1197, "univ": 24334, "zara1": 2356, "zara2": 5910}
DOG_CLIPS = ["dog_pace", "dog_run00", "dog_run01", "dog_run02", "dog_run04", "dog_trot", "dog_turn00", "dog_walk00",
             "dog_walk01", "dog_walk02", "dog_walk03", "dog_walk04", "dog_walk05", "dog_walk06", "dog_walk09"]
STRAIGHT_CLIPS = [c for c in DOG_CLIPS if c not in ("dog_turn00", "dog_walk09")]  # those two turn on the spot


def eth_file(stem: str) -> Path:
    return need(ETH_UCY) / f"{stem}.txt"


@cache
def raw_rows(stem: str) -> dict[tuple[int, int], tuple[float, float]]:
    """{(frame, pedestrian): (x, y)} straight from the text."""
    out = {}
    for line in eth_file(stem).read_text().splitlines():
        f, p, x, y = line.split()
        out[(int(float(f)), int(float(p)))] = (float(x), float(y))
    return out


@cache
def tracks(stem: str):
    return eth_ucy.read_tracks(eth_file(stem))


@cache
def windows(stem: str):
    return eth_ucy.test_windows(eth_file(stem))


@cache
def dog_clips(fps: float | None):
    return dog_mocap.read_all(need(DOG), fps=fps)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


# ------------------------------------------------------------------------------------- ETH/UCY

@pytest.mark.parametrize("stem", sorted(ROWS))
def test_eth_ucy_rows_pedestrians_and_time(stem):
    raw = raw_rows(stem)
    assert len(raw) == ROWS[stem] and len({p for _, p in raw}) == PEDESTRIANS[stem]
    assert eth_ucy.frame_step(eth_file(stem)) == 10
    ts = tracks(stem)
    assert sum(len(m) for m in ts) == ROWS[stem]
    assert len({m.name.split("/ped")[1].split("_")[0] for m in ts}) == PEDESTRIANS[stem]
    for m in ts[:20]:
        assert m.name.startswith(f"{stem}/ped") and m.source.endswith(f"{stem}.txt")
        pid = int(m.name.split("/ped")[1].split("_")[0])
        frames = np.round(m.timestamps / 0.4 * 10).astype(int)  # 0.4 s per step of 10 frame ids
        np.testing.assert_allclose(np.diff(m.timestamps), 0.4, atol=1e-9)
        np.testing.assert_allclose(m.root_xyz[:, :2], [raw[(f, pid)] for f in frames])
        assert (m.root_xyz[:, 2] == 0).all() and m.observers.shape == (len(m), 8, 3)


def test_eth_ucy_splits_a_pedestrian_at_gaps(tmp_path):
    f = tmp_path / "gappy.txt"
    f.write_text("0 1 0 0\n10 1 1 0\n20 1 2 0\n50 1 3 0\n60 1 4 0\n10 2 5 5\n")
    ts = eth_ucy.read_tracks(f)
    assert [m.name for m in ts] == ["gappy/ped1_0", "gappy/ped1_1", "gappy/ped2_0"]
    assert [len(m) for m in ts] == [3, 2, 1]
    np.testing.assert_allclose(ts[1].timestamps, [2.0, 2.4])
    np.testing.assert_allclose(ts[0].heading, 0.0)  # moving along +x
    assert np.isnan(ts[0].observers[0]).all()  # frame 0: alone
    np.testing.assert_allclose(ts[0].observers[1, 0], [5, 5, 0])  # frame 10: pedestrian 2


@pytest.mark.parametrize("stem", ["biwi_eth", "crowds_zara01", "students003"])
def test_eth_ucy_heading_follows_velocity(stem):
    checked = 0
    for m in tracks(stem):
        xy = m.root_xyz[:, :2]
        if len(xy) < 3:
            continue
        v = (xy[1:] - xy[:-1]) / 0.4  # the last step's velocity: no later position
        fast = np.hypot(v[:, 0], v[:, 1]) > 0.3
        err = angle_between(m.heading[1:], np.arctan2(v[:, 1], v[:, 0]))[fast]
        assert (err < 1e-6).all(), m.name
        checked += fast.sum()
        # once it has moved, the heading never changes while standing still
        speed = np.hypot(v[:, 0], v[:, 1])
        still = (speed < 0.05) & np.maximum.accumulate(speed >= eth_ucy.STILL_SPEED)
        assert (np.abs(np.diff(m.heading))[still] < 1e-12).all(), m.name
    assert checked > 1000


def test_eth_ucy_windows_see_no_future(tmp_path):
    """A window's inputs (past, observers, its ego frame) are the same whatever the pedestrian does
    after its last observed step: moving every later position changes only the future."""
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.normal(0.4, 0.2, (40, 2)), 0)
    other = xy + [2.0, 0.0]
    rows = lambda a: "".join(f"{10 * k}\t1\t{a[k, 0]}\t{a[k, 1]}\n{10 * k}\t2\t{other[k, 0]}\t{other[k, 1]}\n"
                             for k in range(len(a)))
    bent = xy.copy()
    bent[20:] += np.cumsum(rng.normal(0, 1.0, (20, 2)), 0)
    spec = WindowSpec(past=8, future=12, fps=2.5)
    w = []
    for name, a in (("walked", xy), ("bent", bent)):
        (tmp_path / f"{name}.txt").write_text(rows(a))
        w.append(make_windows(eth_ucy.read_tracks(tmp_path / f"{name}.txt", history=True)[:1], spec, max_observers=1))
    t = 19  # the last observed step of the first window whose future is changed
    i = int(np.nonzero(w[0].frame == t)[0][0])
    for key in ("past", "observer", "T_world_ego", "context"):
        np.testing.assert_allclose(getattr(w[1], key)[i], getattr(w[0], key)[i], atol=1e-9, err_msg=key)
    assert not np.allclose(w[1].path[i], w[0].path[i])


def test_eth_ucy_history_map_shows_where_and_which_way_others_walked(tmp_path):
    """Pedestrian 1 walks along world +x (y = 0) at steps 0-24; pedestrian 2 walks the same line at steps
    30-54 and pedestrian 3 crosses it along world +y at x = 6. For 2, the trail lies straight ahead in its
    map and moves its way (ego bin 0); for 3 it lies across its path, moving from its left to its right
    (bin 6 of 8, 270 degrees). Before step 30 nobody but 1 has been seen, and nothing ahead of 1 appears in its map."""
    lines = []
    for k in range(25):
        lines.append(f"{10 * k}\t1\t{0.4 * k}\t0.0")
    for k in range(25):
        lines.append(f"{10 * (30 + k)}\t2\t{0.4 * k}\t0.0")
        lines.append(f"{10 * (30 + k)}\t3\t6.0\t{-5.0 + 0.4 * k}")
    (tmp_path / "walks.txt").write_text("\n".join(lines) + "\n")
    one, two, three = eth_ucy.read_tracks(tmp_path / "walks.txt", history=True)
    n, cell = eth_ucy.HISTORY_CELLS, eth_ucy.HISTORY_CELL_M
    row = lambda x: int((x + eth_ucy.HISTORY_BEHIND) // cell)  # the cell of ego x (forward), y = 0
    mid = n // 2
    assert two.context.shape == (25, 1 + eth_ucy.HISTORY_DIRECTIONS, n, n)
    ahead = two.context[2].astype(float)  # at x = 0.8 m: 1's trail from there to 9.6 m
    assert ahead[0, row(3.0), mid - 1: mid + 1].min() > 0.5 and ahead[0, row(3.0), :mid - 2].max() == 0
    assert ahead[1, row(3.0), mid - 1] > 0.5 and ahead[2:, row(3.0)].max() < 0.05
    across = three.context[12].astype(float)  # at (6, -0.2), facing +y: the trail crosses 0.2 m ahead
    stream = across[:, row(0.2), mid + 2:]  # to its left (ego y > 0, world x < 6), where 1 came from
    assert stream[0].min() > 0.3 and stream[7].min() > 0.3  # the 1 + 6 channel: moving to its right
    assert np.delete(stream, [0, 7], axis=0).max() < 0.05
    # pedestrian 1 at step 10 (x = 4 m) sees only its own past: nothing ahead of it
    assert one.context[10, 0, row(1.2):].max() == 0 and one.context[10, 0, row(-1.0), mid - 1] > 0


def test_history_maps_mirror_and_scale_as_their_files_would(tmp_path):
    """``mirror_and_scale_maps`` (train.mirror and train.speed_scale under data.history): the maps of a
    file flipped left-right are the flipped maps of the file (its direction bins too), and a map of a
    world three times as large shows each cell three times as far from the pedestrian (a third as far at
    scale 1/3)."""
    def walks(sign):
        lines = [f"{10 * k}\t1\t{0.4 * k}\t{sign * 0.3 * k}" for k in range(25)]
        lines += [f"{10 * (30 + k)}\t2\t{0.4 * k}\t{sign * 0.1 * k}" for k in range(25)]
        lines += [f"{10 * (30 + k)}\t3\t6.0\t{sign * (-5.0 + 0.4 * k)}" for k in range(25)]
        (tmp_path / f"walks{sign}.txt").write_text("\n".join(lines) + "\n")
        return eth_ucy.read_tracks(tmp_path / f"walks{sign}.txt", history=True)
    for a, b in zip(walks(1), walks(-1)):
        maps = torch.from_numpy(a.context.astype(np.float32))
        ones = torch.ones(len(maps))
        flipped = eth_ucy.mirror_and_scale_maps(maps, -ones, ones).numpy()
        np.testing.assert_allclose(flipped, b.context.astype(np.float32), atol=2e-3)
        assert flipped.max() > 0.5
        np.testing.assert_allclose(eth_ucy.mirror_and_scale_maps(maps, ones, ones).numpy(), maps.numpy(), atol=1e-6)
    n, cell = eth_ucy.HISTORY_CELLS, eth_ucy.HISTORY_CELL_M
    cell_of = lambda x, y: (int((x + eth_ucy.HISTORY_BEHIND) // cell), int((y + n * cell / 2) // cell))
    for scale, (x, y) in ((3.0, (1.125, 0.375)), (1 / 3, (3.375, 1.125))):  # cell centres to cell centres
        one = torch.zeros(1, 1 + eth_ucy.HISTORY_DIRECTIONS, n, n)
        one[(0, 2) + cell_of(x, y)] = 1.0
        x, y = x * scale, y * scale
        out = eth_ucy.mirror_and_scale_maps(one, torch.ones(1), torch.tensor([scale]))[0]
        assert out[2].sum() > 0 and out[[0, 1, *range(3, 9)]].max() == 0
        assert tuple(np.unravel_index(int(out[2].argmax()), (n, n))) == cell_of(x, y)


def test_read_tracks_scale_shrinks_a_file_as_mid_reads_eth(tmp_path):
    """``scale`` (bench_behavior.py --eth-test-scale): positions and the others' positions scaled, the
    times and headings as they were."""
    lines = [f"{10 * k}\t{p}\t{0.4 * k + p}\t{0.2 * k * p}" for k in range(12) for p in (1, 2)]
    (tmp_path / "two.txt").write_text("\n".join(lines) + "\n")
    full, half = eth_ucy.read_tracks(tmp_path / "two.txt"), eth_ucy.read_tracks(tmp_path / "two.txt", scale=0.5)
    for a, b in zip(full, half):
        np.testing.assert_allclose(b.T_world_agent[:, :3, 3], 0.5 * a.T_world_agent[:, :3, 3])
        np.testing.assert_allclose(b.T_world_agent[:, :3, :3], a.T_world_agent[:, :3, :3], atol=1e-12)
        np.testing.assert_allclose(b.observers[..., :2], 0.5 * a.observers[..., :2])
        np.testing.assert_array_equal(b.timestamps, a.timestamps)


@pytest.mark.parametrize("stem", ["crowds_zara02", "students001"])
def test_eth_ucy_observers_are_the_nearest_others(stem):
    raw = raw_rows(stem)
    at_frame: dict[int, list[tuple[int, tuple[float, float]]]] = {}
    for (f, p), xy in raw.items():
        at_frame.setdefault(f, []).append((p, xy))
    for m in tracks(stem)[::7]:
        pid = int(m.name.split("/ped")[1].split("_")[0])
        for i in range(0, len(m), 5):
            f = round(float(m.timestamps[i]) / 0.4 * 10)
            me = np.array(raw[(f, pid)])
            others = np.array([xy for p, xy in at_frame[f] if p != pid]).reshape(-1, 2)
            want = np.sort(np.linalg.norm(others - me, axis=1))[:8]
            got = m.observers[i]
            n = len(want)
            assert np.isnan(got[n:]).all() and np.isfinite(got[:n]).all()
            np.testing.assert_allclose(np.linalg.norm(got[:n, :2] - me, axis=1), want, atol=1e-9)
            assert (got[:n, 2] == 0).all()


def test_eth_ucy_split():
    train, test = eth_ucy.split("univ", need(ETH_UCY))
    assert [p.stem for p in test] == ["students001", "students003"]
    assert [p.stem for p in train] == ["biwi_eth", "biwi_hotel", "crowds_zara01", "crowds_zara02", "crowds_zara03",
                                       "uni_examples"]
    for scene in eth_ucy.SCENES:
        train, test = eth_ucy.split(scene, ETH_UCY)
        assert len(train) + len(test) == 8 and not set(train) & set(test)
    with pytest.raises(ValueError, match="eth, hotel, univ, zara1, zara2"):
        eth_ucy.split("students", ETH_UCY)


@pytest.mark.parametrize("scene", sorted(WINDOWS_8_12))
def test_eth_ucy_test_window_counts(scene):
    _, test = eth_ucy.split(scene, need(ETH_UCY))
    total = 0
    for path in test:
        raw = raw_rows(path.stem)
        # a window ends 19 steps of 10 frame ids after a row of the same pedestrian, all rows present
        want = sum(all((f + 10 * k, p) in raw for k in range(1, 20)) for f, p in raw)
        got = windows(path.stem)
        assert len(got["frame_id"]) == want
        total += want
    assert total == WINDOWS_8_12[scene]


@pytest.mark.parametrize("stem", ["biwi_hotel", "crowds_zara01"])
def test_eth_ucy_windows_cut_from_the_tracks(stem):
    w = windows(stem)
    n = len(w["frame_id"])
    assert w["past"].shape == (n, 8, 2) and w["future"].shape == (n, 12, 2) and w["others"].shape == (n, 8, 8, 2)
    by_ped = {}
    for m in tracks(stem):
        by_ped.setdefault(int(m.name.split("/ped")[1].split("_")[0]), []).append(m)
    for i in range(0, n, 11):
        (m,) = [m for m in by_ped[int(w["agent_id"][i])]
                if np.isclose(m.timestamps, w["frame_id"][i] / 10 * 0.4).any()]
        last = int(np.argmin(np.abs(m.timestamps - w["frame_id"][i] / 10 * 0.4)))
        np.testing.assert_allclose(w["past"][i], m.root_xyz[last - 7:last + 1, :2])
        np.testing.assert_allclose(w["future"][i], m.root_xyz[last + 1:last + 13, :2])
        # those present at the last observed step come first, in the track's observer order
        here = np.isfinite(m.observers[last, :, 0])
        np.testing.assert_allclose(w["others"][i, -1, : here.sum()], m.observers[last, here, :2])
    assert (np.diff(w["frame_id"]) >= 0).all()


def test_eth_ucy_social_gan_filter_keeps_fewer_windows():
    assert len(eth_ucy.test_windows(eth_file("biwi_eth"), min_agents=2)["frame_id"]) < WINDOWS_8_12["eth"]


@pytest.mark.parametrize("scene, social_gan", [("eth", 181), ("hotel", 1053)])
def test_eth_ucy_test_sets_by_rule(scene, social_gan):
    d = DataConfig(dataset="eth-ucy", fps=2.5, past=8, future=12, max_observers=8, scene=scene, root=str(need(ETH_UCY)))
    every, sgan = datasets.eth_ucy_test_keys(d), datasets.eth_ucy_test_keys(d, "social-gan")
    assert len(every) == WINDOWS_8_12[scene] and len(sgan) == social_gan and sgan < every


@pytest.mark.parametrize("text, problem", [("0 1 2\n", "3 columns"), ("0 1 a b\n", "not a number"),
                                           ("0 1 2 3\n0 1 4 5\n", "appears twice"), ("0 1.5 2 3\n", "whole number")])
def test_eth_ucy_malformed_files(tmp_path, text, problem):
    f = tmp_path / "bad.txt"
    f.write_text(text)
    with pytest.raises(MotionError, match=problem) as e:
        eth_ucy.read_tracks(f)
    assert "bad.txt" in str(e.value)


# ------------------------------------------------------------------------------------- dog mocap

def test_dog_clips_and_frame_counts():
    raw = {p: sum(1 for line in p.read_text().splitlines() if line.strip())
           for p in sorted(need(DOG).glob("dog_*_joint_pos.txt"))}
    assert sum(raw.values()) == 13772 and len(raw) == 15
    full, low = dog_clips(None), dog_clips(10.0)
    assert [m.name for m in full] == DOG_CLIPS == [m.name for m in low]
    for m60, m10, n in zip(full, low, raw.values()):
        assert len(m60) == n and m60.joints.shape == (n, 27, 3) and m60.fps == pytest.approx(60.0)
        duration = (n - 1) / 60
        assert abs(len(m10) - (duration * 10 + 1)) < 1 and m10.fps == pytest.approx(10.0)
        assert m10.joints.shape == (len(m10), 27, 3) and m10.observers is None and m10.scene is None
        np.testing.assert_allclose(m10.joints[1], m60.joints[6])  # 0.1 s = 6 frames at 60 Hz


def test_dog_heading_points_the_way_it_walks():
    for m in dog_clips(10.0):
        if m.name not in STRAIGHT_CLIPS:
            continue
        d = m.root_xyz[-1, :2] - m.root_xyz[0, :2]
        mean_heading = np.angle(np.exp(1j * m.heading).mean())
        assert np.degrees(angle_between(mean_heading, np.arctan2(d[1], d[0]))) < 20, m.name
        v = np.gradient(m.root_xyz[:, :2], m.timestamps, axis=0)
        fast = np.hypot(v[:, 0], v[:, 1]) > 0.5
        err = angle_between(m.heading, np.arctan2(v[:, 1], v[:, 0]))[fast]
        assert np.degrees(np.median(err)) < 10, m.name


def test_dog_z_up_feet_on_the_floor_head_above():
    assert np.linalg.det(dog_mocap.R_ZUP_FROM_YUP) == pytest.approx(1.0)
    feet = list(dog_mocap.FEET)
    for m in dog_clips(10.0):
        z = m.joints[..., 2]
        lowest_foot = z[:, feet].min(1)
        assert -0.01 < np.median(lowest_foot) < 0.03, m.name
        assert np.median(z[:, dog_mocap.HEAD] - lowest_foot) > 0.2, m.name
        assert (z[:, dog_mocap.PELVIS] > 0.03).all() and (z[:, dog_mocap.HEAD] > z[:, feet].max(1)).mean() > 0.95
        np.testing.assert_allclose(m.root_xyz, m.joints[:, dog_mocap.PELVIS])


def test_dog_z_up_keeps_left_on_the_left():
    path = need(DOG) / "dog_walk03_joint_pos.txt"
    y_up = np.loadtxt(path, delimiter=",").reshape(-1, 27, 3)
    fwd = y_up[:, dog_mocap.NECK] - y_up[:, dog_mocap.PELVIS]
    left_yup = np.cross([0.0, 1.0, 0.0], fwd)  # left = up x forward in the stored (y up) frame
    side_yup = ((y_up[:, 6] - y_up[:, 11]) * left_yup).sum(1)
    m = dog_mocap.read_clip(path, fps=None)
    h = m.heading
    left = np.stack([-np.sin(h), np.cos(h)], 1)  # z up: left = z x forward
    side = ((m.joints[:, 6, :2] - m.joints[:, 11, :2]) * left).sum(1)
    assert (side_yup > 0).mean() > 0.95 and (side > 0).mean() > 0.95
    for chain in (dog_mocap.FRONT_LEFT, dog_mocap.HIND_LEFT):
        assert (((m.joints[:, list(chain), :2] - m.root_xyz[:, None, :2]) * left[:, None]).sum(-1).mean(0) > 0).all()


def test_dog_malformed_file(tmp_path):
    f = tmp_path / "dog_bad_joint_pos.txt"
    f.write_text(",".join(["0.1"] * 81) + "\n" + ",".join(["0.1"] * 80) + "\n")
    with pytest.raises(MotionError, match=r"dog_bad_joint_pos.txt, line 2: 80 values"):
        dog_mocap.read_clip(f)


def test_synthetic_oracle_replays_the_truth_and_branches_from_it():
    from a2s_behavior.adapters.synthetic import oracle_futures, simulate_world

    motions = simulate_world(2, 300, seed=3, days=1)
    truth = motions[1].T_world_agent[:, :2, 3]
    future = 40
    starts = {1: list(range(9, 300 - future, 20))}
    replay = oracle_futures(starts, 1, future, 2, 300, seed=3, days=1, rollout_seed=None)
    branched = oracle_futures(starts, 4, future, 2, 300, seed=3, days=1, rollout_seed=0)
    spread = []
    for t in starts[1]:
        np.testing.assert_allclose(replay[(1, t)][0, :, :2], truth[t + 1:t + 1 + future], atol=1e-12)
        b = branched[(1, t)][..., :2]
        assert (np.linalg.norm(b[:, 0] - truth[t], axis=1) < 0.3).all()  # one 0.1 s step from the true state
        spread.append(np.linalg.norm(b[1:, -1] - b[:1, -1], axis=-1).max())
    # fresh randomness: where the agent decides something, the rollouts part from each other
    assert max(spread) > 0.3, spread


def test_synthetic_world_places_are_where_the_agent_dwells():
    """``world_places``: each agent video's four places, in ``simulate_world``'s order; the agent
    starts every video at one of them, and where it stands still it is within 0.5 m of one far more
    often than where it walks (seed 5: 42-69 % of its still frames against 9-17 % of the others)."""
    from a2s_behavior.adapters.synthetic import simulate_world, world_places

    motions = simulate_world(3, 600, seed=5, days=2)
    places = world_places(3, 600, seed=5, days=2)
    assert len(places) == len(motions) and all(p.shape == (4, 2) for p in places)
    for m, p in zip(motions, places):
        xy = m.T_world_agent[:, :2, 3]
        assert np.linalg.norm(p - xy[0], axis=1).min() < 0.05  # a video starts at a place
        still = np.linalg.norm(np.diff(xy, axis=0), axis=1) < 1e-3
        near_place = np.linalg.norm(xy[1:, None] - p[None], axis=-1).min(1) < 0.5
        assert near_place[still].mean() > 2 * near_place[~still].mean()
