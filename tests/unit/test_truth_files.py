"""The mocks' ground-truth files read back as columns (what the SITL summary and the fault
campaign judge on)."""

from __future__ import annotations

import numpy as np

from swarm.field.truth import read_track, read_tracks

HEAD = "t_s,sysid,x_m,y_m,z_m,theta_rad,v_m_s,w_rad_s,mode,armed,landed,battery\n"


def test_known_rows_become_columns(tmp_path):
    (tmp_path / "mock_2.truth.csv").write_text(
        HEAD + "100.000000,2,1.5,-2.0,0.0,0.5,1.2,0.1,OFFBOARD,1,0,0.9500\n"
        "100.050000,2,1.56,-1.97,0.0,0.505,1.2,0.1,HOLD,0,1,0.9499\n", encoding="utf-8")
    r = read_track(tmp_path / "mock_2.truth.csv")
    assert len(r) == 2
    np.testing.assert_allclose(r.t, [100.0, 100.05])
    np.testing.assert_allclose(r.x, [1.5, 1.56])
    np.testing.assert_allclose(r.y, [-2.0, -1.97])
    np.testing.assert_allclose(r.theta, [0.5, 0.505])
    assert list(r.mode) == ["OFFBOARD", "HOLD"]
    assert list(r.armed) == [True, False]
    assert list(r.landed) == [False, True]
    np.testing.assert_allclose(r.battery, [0.95, 0.9499])


def test_a_line_cut_by_a_killed_writer_is_dropped(tmp_path):
    p = tmp_path / "mock_1.truth.csv"
    p.write_text(HEAD + "1.0,1,0,0,0,0,0,0,HOLD,0,1,1.0\n2.0,1,0.5,0,0,0,0,0,HOLD,0,1,1.0\n"
                 "3.0,1,0.5,0,0,0,0,0,HO", encoding="utf-8")
    assert list(read_track(p).t) == [1.0, 2.0]
    p.write_text(HEAD + "1.0,1,0,0,0,0,0,0,HOLD,0,1,1.0\n2.0,1,0.5,0,0,0,0,0,HOLD,0,1,-",
                 encoding="utf-8")
    assert list(read_track(p).t) == [1.0]


def test_tracks_are_keyed_by_the_sysid_in_the_rows(tmp_path):
    (tmp_path / "mock_3.truth.csv").write_text(HEAD + "1.0,3,0,0,0,0,0,0,HOLD,0,1,1.0\n",
                                               encoding="utf-8")
    (tmp_path / "mock_target.truth.csv").write_text(
        HEAD + "1.0,200,4,0,0,0,1,0,OFFBOARD,1,0,1.0\n", encoding="utf-8")
    (tmp_path / "mock_4.truth.csv").write_text(HEAD, encoding="utf-8")  # nothing yet
    tracks = read_tracks(tmp_path)
    assert sorted(tracks) == [3, 200]
    assert tracks[200].x[0] == 4.0
