"""Mocap faults on a frame: occluded markers go missing, swapped ones trade places, the
head's rigid body is solved from what is left; the stream flags."""

from __future__ import annotations

import numpy as np

from bench.faults.mocap_faults import MocapFaults
from bench.mocap.fast_path import MocapFrame

NAMES = ("a", "b", "c")


class Markers:
    names = NAMES

    def __init__(self):
        self.seen = None

    def rigid_body_pose(self, positions):
        self.seen = positions.copy()
        return None if np.isnan(positions).any() else ("pose",)


def frame():
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    return MocapFrame(time=0.0, positions=pos, views=np.full(3, 4), seen=np.ones((4, 3), bool),
                      pixels=np.zeros((4, 3, 2)), rigid_body=("pose",))


def test_occluded_and_swapped_markers():
    f, m = MocapFaults(), Markers()
    original = frame()
    assert f.frame(original, m) is original                  # nothing in force
    f.set(0, "markers_swapped", ["a", "c"], True, NAMES)
    out = f.frame(original, m)
    assert out.positions[:, 0].tolist() == [2, 1, 0] and out.rigid_body == ("pose",)
    f.set(1, "markers_occluded", ["b"], True, NAMES)
    out = f.frame(original, m)
    assert np.isnan(out.positions[1]).all() and out.rigid_body is None
    assert original.positions[1, 0] == 1                      # the capture itself untouched
    f.set(0, "markers_swapped", [], False, NAMES)
    f.set(1, "markers_occluded", [], False, NAMES)
    f.set(2, "markers_occluded", [], True, NAMES)             # [] = every marker
    assert np.isnan(f.frame(original, m).positions).all()


def test_stream_flags():
    f = MocapFaults()
    f.set(0, "mavlink_lost", [], True, NAMES)
    assert f.stream_lost and not f.natnet_lost
    f.set(1, "natnet_lost", [], True, NAMES)
    f.set(0, "mavlink_lost", [], False, NAMES)
    assert f.natnet_lost and not f.stream_lost
