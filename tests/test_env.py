"""The Gymnasium stream: check_env on every registered id, the oracle through the env, no labels in observations."""
from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dtsbench.env  # noqa: F401  (registers the ids)
from dtsbench.agent import Agent
from dtsbench.env import StreamEnv, env_ids
from dtsbench.errors import DataError, DtsbenchError, PluginError
from dtsbench.fusers.none import NoFuser
from dtsbench.metrics import ConfusionMatrix
from dtsbench.segmenters.oracle import OracleSegmenter

from toydata_benchmark import SHARED_DATA, ConstantFuser, ToyDataset, write_kitti_tracking, write_semantic_kitti


def present(cm: ConfusionMatrix) -> np.ndarray:
    """(C,) bool: the class occurs in the ground truth or the predictions."""
    return (cm.matrix.sum(axis=0) + cm.matrix.sum(axis=1)) > 0


SEMANTIC_KITTI = SHARED_DATA / "semantickitti"


def _make(env_id: str, **kwargs) -> StreamEnv:
    try:
        env = gym.make(env_id, **kwargs)
    except PluginError as exc:  # a reader another engineer has not delivered yet
        pytest.skip(f"reader not available: {exc}")
    return env.unwrapped


def _check(env: StreamEnv) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # check_env must pass cleanly, without warnings
        check_env(env, skip_render_check=True)


def run_oracle(env: StreamEnv) -> tuple[list[float], ConfusionMatrix]:
    seg = OracleSegmenter()
    seg.classes = env.classes
    agent = Agent(seg, [NoFuser()])
    obs, info = env.reset(seed=0)
    agent.reset()
    rewards, done = [], False
    while not done:
        agent.observe_ground_truth(env.ground_truth)
        scan = StreamEnv.scan_from_obs(obs, env.sequence_id, info["frame"])
        obs, reward, done, truncated, info = env.step(agent.act(scan))
        assert not truncated
        if info["has_labels"]:
            rewards.append(reward)
    return rewards, env.confusion


def test_every_reader_of_the_registry_has_an_id():
    from dtsbench import plugins

    ids = env_ids()
    assert set(ids) == {
        "dtsbench/KittiTracking-v0", "dtsbench/SemanticKitti-v0", "dtsbench/SqueezeSeg-v0",
        "dtsbench/Folder-v0", "dtsbench/Rosbag-v0", "dtsbench/Synthetic-v0",
    }
    assert {fmt for fmt in ids.values() if fmt} == set(plugins.available("datasets"))
    for env_id in ids:
        assert env_id in gym.registry


@pytest.mark.skipif(not SEMANTIC_KITTI.is_dir(), reason="shared SemanticKITTI sample absent")
def test_module_prefixed_id_imports_the_registry():
    env = gym.make("dtsbench.env:dtsbench/SemanticKitti-v0", path=SEMANTIC_KITTI, max_frames=2)
    assert env.unwrapped.sequence_id == "00" and env.unwrapped.num_frames == 2


def test_check_env_in_memory_and_oracle_scores_one():
    env = StreamEnv(dataset=ToyDataset(n_seqs=2, n_frames=3, n_points=300), sequence="0001", max_points=1024)
    _check(env)
    rewards, cm = run_oracle(env)
    assert rewards == [1.0, 1.0, 1.0]
    iou = cm.compute()
    assert np.all(iou[present(cm)] == 1.0)


def test_spaces_and_observation_hold_no_labels():
    ds = ToyDataset(n_seqs=1, n_frames=2, n_points=200)
    env = StreamEnv(dataset=ds, max_points=512)
    obs, info = env.reset()
    assert set(obs) == {"points", "num_points", "pose", "timestamp"}
    assert obs in env.observation_space
    frame = ds.sequence("0000").frame(0)
    n = obs["num_points"]
    assert n == len(frame.scan) == info["num_points"]
    np.testing.assert_array_equal(obs["points"][:n], frame.scan.points)
    assert not obs["points"][n:].any()
    # Changing the labels changes nothing the agent sees.
    env2 = StreamEnv(dataset=ds, max_points=512)
    orig = ds.sequence("0000").frame

    def relabelled(i):
        f = orig(i)
        return type(f)(f.scan, np.zeros_like(f.labels), None)

    ds.sequence("0000").frame = relabelled
    obs2, _ = env2.reset()
    for k in obs:
        np.testing.assert_array_equal(obs[k], obs2[k])
    for v in info.values():
        assert not (isinstance(v, np.ndarray) and v.shape == frame.labels.shape)


def test_reward_is_mean_iou_of_present_classes_and_info():
    ds = ToyDataset(n_seqs=1, n_frames=2, n_points=300)
    env = StreamEnv(dataset=ds, max_points=1024)
    obs, _ = env.reset()
    labels = ds.sequence("0000").frame(0).labels
    action = np.full(obs["num_points"], 1)
    obs, reward, terminated, _, info = env.step(action)
    cm = ConfusionMatrix(4).update(labels, action)
    assert np.array_equal(info["confusion"], cm.matrix)
    iou = cm.compute()
    assert reward == pytest.approx(np.nanmean(iou))
    assert info["frame"] == 0 and info["has_labels"] and not terminated
    # A padded full-length action is accepted too; the padding is ignored.
    padded = np.zeros(1024, dtype=np.int64)
    padded[obs["num_points"]:] = 3
    obs, reward, terminated, _, info = env.step(padded)
    assert terminated and obs["num_points"] == 0 and info["frame"] == 1
    assert info["confusion"][:, 3].sum() == 0
    with pytest.raises(DtsbenchError):
        env.step(padded)  # the sequence has ended


def test_bad_action_and_too_many_points_refused():
    env = StreamEnv(dataset=ToyDataset(n_seqs=1, n_frames=2, n_points=300), max_points=1024)
    obs, _ = env.reset()
    with pytest.raises(DtsbenchError):
        env.step(np.zeros(5, dtype=np.int64))
    with pytest.raises(DtsbenchError):
        env.step(np.full(obs["num_points"], 7))
    small = StreamEnv(dataset=ToyDataset(n_seqs=1, n_frames=2, n_points=300), max_points=100)
    with pytest.raises(DataError, match="max_points"):
        small.reset()


def test_unlabelled_scans_reward_zero():
    env = StreamEnv(dataset=ToyDataset(n_seqs=1, n_frames=3, n_points=100, labelled={1}), max_points=256)
    obs, _ = env.reset()
    _, r0, _, _, i0 = env.step(np.zeros(obs["num_points"], dtype=np.int64))
    assert r0 == 0.0 and i0["has_labels"] is False and i0["confusion"].sum() == 0


def test_kitti_tracking_env(tmp_path):
    pytest.importorskip("dtsbench.sim.kitti_format")
    root = write_kitti_tracking(tmp_path / "kt", n_seqs=2, n_frames=3, n_points=300)
    env = _make("dtsbench/KittiTracking-v0", path=root, sequence="0001", max_points=2048)
    _check(env)
    rewards, cm = run_oracle(env)
    assert len(rewards) == 3 and all(r == 1.0 for r in rewards)
    assert np.all(cm.compute()[present(cm)] == 1.0)


def test_synthetic_env_on_a_given_path(tmp_path):
    pytest.importorskip("dtsbench.sim.kitti_format")
    root = write_kitti_tracking(tmp_path / "kt", n_seqs=1, n_frames=3, n_points=200)
    env = _make("dtsbench/Synthetic-v0", path=root, max_points=1024)
    _check(env)
    assert run_oracle(env)[0] == [1.0, 1.0, 1.0]


def test_semantic_kitti_env_synthetic_folder(tmp_path):
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=3, n_points=300, unlabelled_from=2)
    env = _make("dtsbench/SemanticKitti-v0", path=root, sequence="00", max_points=1024)
    _check(env)
    rewards, cm = run_oracle(env)
    assert rewards == [1.0, 1.0]  # the third scan has no labels: streamed, not scored


@pytest.mark.skipif(not SEMANTIC_KITTI.is_dir(), reason="shared SemanticKITTI sample absent")
@pytest.mark.parametrize("classes", ["objects", "semantic-kitti-19"])
def test_semantic_kitti_env_real_scans(classes):
    env = _make("dtsbench/SemanticKitti-v0", path=SEMANTIC_KITTI, sequence="00", classes=classes, max_frames=4)
    _check(env)
    rewards, cm = run_oracle(env)
    assert rewards == [1.0, 1.0, 1.0]  # frames 0-2 are labelled, frame 3 is not
    iou = cm.compute()
    assert present(cm).sum() >= 2 and np.all(iou[present(cm)] == 1.0)


def test_squeezeseg_env(tmp_path):
    rng = np.random.default_rng(0)
    for f in range(3):
        img = np.zeros((64, 512, 6), dtype=np.float32)
        rows, cols = rng.integers(0, 64, 200), rng.integers(0, 512, 200)
        img[rows, cols, 0] = rng.uniform(5, 20, 200)
        img[rows, cols, 3] = rng.uniform(0, 1, 200)
        img[rows, cols, 4] = img[rows, cols, 0]
        img[rows, cols, 5] = rng.integers(0, 4, 200)
        np.save(tmp_path / f"2011_09_26_0001_{f:010d}.npy", img)
    env = _make("dtsbench/SqueezeSeg-v0", path=tmp_path, max_points=1024)
    _check(env)
    rewards, cm = run_oracle(env)
    assert rewards == [1.0, 1.0, 1.0]


def test_folder_env_has_no_labels(tmp_path):
    rng = np.random.default_rng(1)
    for f in range(3):
        rng.normal(size=(100 + f, 4)).astype(np.float32).tofile(tmp_path / f"{f:010d}.bin")
    env = _make("dtsbench/Folder-v0", path=tmp_path, max_points=512)
    _check(env)
    obs, info = env.reset()
    assert info["has_labels"] is False and env.ground_truth is None
    _, reward, _, _, info = env.step(np.zeros(obs["num_points"], dtype=np.int64))
    assert reward == 0.0 and info["has_labels"] is False


def test_constant_agent_through_env_matches_confusion():
    ds = ToyDataset(n_seqs=1, n_frames=3, n_points=200)
    env = StreamEnv(dataset=ds, max_points=512)
    seg = OracleSegmenter()
    seg.classes = env.classes
    agent = Agent(seg, [ConstantFuser(2)])
    obs, _ = env.reset()
    agent.reset()
    done = False
    expected = ConfusionMatrix(4)
    while not done:
        gt = env.ground_truth
        agent.observe_ground_truth(gt)
        labels = agent.act(StreamEnv.scan_from_obs(obs))
        expected.update(gt, labels)
        obs, _, done, _, _ = env.step(labels)
    assert env.confusion == expected
    assert env.confusion.compute()[[0, 1, 3]].tolist() == [0.0, 0.0, 0.0]
