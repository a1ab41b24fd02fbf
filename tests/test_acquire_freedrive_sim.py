"""--freedrive on the simulated rig: the operator model drags the arm (no motion command is
sent) and the session captures each new still pose, unattended."""

from __future__ import annotations

import copy

import numpy as np
from hybrid_handeye.acquire.session import Session
from hybrid_handeye.drivers.sim.example import example_rig
from hybrid_handeye.recordings.reader import open_recording
from hybrid_handeye.recordings.rig import parse_rig


def test_simulated_freedrive_session_completes_without_motion_commands(tmp_path):
    raw = example_rig(640, 480)
    raw["robot"] = {"driver": "sim", "sim": {"time_scale": 500}}
    raw["capture"] = {"settle_s": 0.0}
    raw["plan"] = {"groups": 1, "moves_per_group": 4}
    out = tmp_path / "fd.mcap"
    lines = []
    session = Session(parse_rig(copy.deepcopy(raw)), out, progress=lines.append, freedrive=True)
    summary = session.run()
    assert summary.samples == 4
    # the plan line and the request agree on the number of views (the spares are named as such)
    planned = [ln for ln in lines if "planned" in ln]
    assert planned and all("planned 4 views for the simulated hand (and 2 spare" in ln for ln in planned), planned
    assert any("freedrive on. Move the arm by hand to 4 different views" in ln for ln in lines)
    accepted = [t for t in session.robot.commanded_targets if t.accepted]
    # only the aiming move to the home view of the board is commanded; the views come from the hand
    assert len(accepted) <= 1
    samples = open_recording(out).samples(load_images=False)
    poses = np.array([s.T_base_tcp for s in samples])
    assert len(samples) == 4 and all(s.views["wrist"].accepted for s in samples)
    # four different views of the board
    assert min(np.linalg.norm(poses[i] - poses[j]) for i in range(4) for j in range(i)) > 1e-3


def test_a_fixed_only_simulated_rig_in_freedrive_is_refused_with_the_reason(tmp_path, capsys):
    """The simulated board stands still and no camera moves with the arm: freedrive would record
    nothing new. Exit 2 and the reason, not an IndexError in the plan."""
    import yaml
    from hybrid_handeye.acquire.cli import main

    raw = example_rig(640, 480)
    raw["cameras"] = {"fixed": raw["cameras"]["fixed"]}
    rig = tmp_path / "fixed_only.yaml"
    rig.write_text(yaml.safe_dump(raw))
    out = tmp_path / "fo.mcap"
    assert main(["acquire", "--rig", str(rig), "--freedrive", "--out", str(out)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "no wrist camera" in err and "mount: wrist" in err and "Traceback" not in err
    assert not out.exists()


def test_real_cameras_on_the_simulated_robot_do_not_break_the_simulated_operator():
    """OAK cameras on a simulated robot: no simulated camera to place the board for, so the board
    stays where it is (the OAK driver then says that no device is attached)."""
    from hybrid_handeye.drivers.factory import build_rig_drivers

    raw = example_rig(640, 480)
    raw["cameras"] = {"w": {"mount": "wrist", "driver": "oak", "device_id": "14442C10D13EABCE00"},
                      "f": {"mount": "fixed", "driver": "oak", "device_id": "19443010A1B2C3D400"}}
    drivers = build_rig_drivers(raw)
    before = drivers.world.T_base_board.copy()
    assert drivers.operator.place_board(1).shape == (4, 4)
    np.testing.assert_allclose(drivers.world.T_base_board, before)
