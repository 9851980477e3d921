"""The built-in temporal fusers through their public API: bayes, vote, ema."""
from __future__ import annotations

import numpy as np
import pytest

from dtsbench import plugins
from dtsbench.fusers.base import Fuser
from dtsbench.fusers.ema import EMAFuser
from dtsbench.fusers.vote import MajorityVoteFuser
from dtsbench.scan import Scan

BUILTIN = ("bayes", "vote", "ema")


def _scan(frame: int, n: int = 6, dx: float = 0.0, pose_dx: float = 0.0) -> Scan:
    """n points on a 10 m circle; the sensor moved ``pose_dx`` along x, the points ``dx``."""
    theta = 2 * np.pi * np.arange(n) / n
    pts = np.zeros((n, 4), np.float32)
    pts[:, 0] = 10 * np.cos(theta) + dx - pose_dx
    pts[:, 1] = 10 * np.sin(theta)
    pose = np.eye(4)
    pose[0, 3] = pose_dx
    return Scan(pts, pose=pose, frame=frame)


def _onehot(labels, c=4, hi=0.85):
    p = np.full((len(labels), c), (1 - hi) / (c - 1), np.float32)
    p[np.arange(len(labels)), labels] = hi
    return p


@pytest.mark.parametrize("name", BUILTIN)
def test_builtins_load_by_entry_point_and_follow_the_protocol(name):
    cls = plugins.load("fusers", name)
    f = cls(pose="data")
    assert isinstance(f, Fuser)
    p = _onehot([0, 1, 2, 3, 1, 0])
    out = f.update(_scan(0), p)
    assert out.shape == p.shape and out.dtype == np.float32 and np.isfinite(out).all()
    # the first scan of a sequence has no history: every fuser keeps the segmenter's labels
    assert out.argmax(1).tolist() == p.argmax(1).tolist()


@pytest.mark.parametrize("name", BUILTIN)
def test_an_isolated_wrong_scan_is_outvoted_and_reset_forgets(name):
    f = plugins.load("fusers", name)(pose="data")
    right, wrong = _onehot([1] * 6), _onehot([0] * 6, hi=0.6)
    for t in range(4):
        f.update(_scan(t, pose_dx=0.8 * t), right)  # the sensor drives; the scene is static
    assert (f.update(_scan(4, pose_dx=3.2), wrong).argmax(1) == 1).all()
    f.reset()
    assert (f.update(_scan(0), wrong).argmax(1) == 0).all()


@pytest.mark.parametrize("name", BUILTIN)
def test_options_arrive_as_text_from_the_command_line(name):
    cls = plugins.load("fusers", name)
    f = cls(gate="0.3", motion="object", pose="data", method="kdtree")
    assert f.associator.gate == pytest.approx(0.3) and f.associator.motion == "object"
    with pytest.raises(ValueError, match="gate"):
        cls(gate="near")


def test_vote_keeps_the_last_k_labels_along_the_matches():
    f = MajorityVoteFuser(k=3, pose="data")
    seq = [2, 2, 1, 1, 1, 3]
    got = [int(f.update(_scan(t), _onehot([lab] * 6)).argmax(1)[0]) for t, lab in enumerate(seq)]
    # majority of the last 3 (ties to the current label): 2, 2, 2, 1, 1, 1
    assert got == [2, 2, 2, 1, 1, 1]
    assert f.history.shape == (6, 3) and f.history[0].tolist() == [3, 1, 1]
    with pytest.raises(ValueError, match="k"):
        MajorityVoteFuser(k=0)


def test_ema_is_the_exponential_average_and_unmatched_points_restart():
    f = EMAFuser(alpha=0.25, pose="data")
    p1, p2 = _onehot([1] * 6), _onehot([2] * 6)
    f.update(_scan(0), p1)
    np.testing.assert_allclose(f.update(_scan(1), p2), 0.25 * p2 + 0.75 * p1, rtol=1e-6)
    far = f.update(_scan(2, dx=50.0), p2)  # every point moved far beyond the gate
    np.testing.assert_allclose(far, p2)
    with pytest.raises(ValueError, match="alpha"):
        EMAFuser(alpha=1.5)


def test_fusers_follow_the_poses_through_ego_motion():
    """The sensor moves 5 m; with the poses the points still meet their earlier selves."""
    for cls in (EMAFuser, MajorityVoteFuser):
        f = cls(pose="data")
        f.update(_scan(0), _onehot([3] * 6))
        out = f.update(_scan(1, pose_dx=5.0), _onehot([3] * 6))
        assert out.argmax(1).tolist() == [3] * 6
    f = EMAFuser(alpha=0.5, pose="data")
    f.update(_scan(0), _onehot([3] * 6))
    moved = f.update(_scan(1, pose_dx=5.0), _onehot([1] * 6))
    np.testing.assert_allclose(moved, 0.5 * _onehot([1] * 6) + 0.5 * _onehot([3] * 6), rtol=1e-6)
