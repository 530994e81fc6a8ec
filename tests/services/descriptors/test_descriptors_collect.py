"""``veg collect views``: wrist frames with their poses in MCAP, read back by scene."""

import numpy as np
import pytest

from common import keys
from common.recording.reader import channels
from services.descriptors.collect import CollectConfig, collect, read_views
from services.descriptors.correspondence import View


@pytest.mark.unit
@pytest.mark.slow
def test_views_are_recorded_with_poses_and_read_back(tmp_path):
    out = tmp_path / "views.mcap"
    got = collect(CollectConfig(task="push-straight", views=4, views_per_trajectory=2, seed=3), {"textures": False}, out)
    assert got["frames"] == 4 and got["ik_miss_median_m"] < 0.02  # the arm reaches the asked viewpoints
    chans = dict(channels(out))
    assert chans[keys.camera_rgbd("robot", "wrist")] == "veg.RGBDFrame"
    assert keys.sim_ground_truth("robot") in chans and keys.sim_episode("robot") in chans
    (scene,) = read_views(out)
    assert (scene.task, scene.seed, scene.variation) == ("push-straight", 3, {"textures": False})
    assert [f.header.seq for f in scene.frames] == [0, 1, 2, 3]
    eyes = np.array([f.calibration.pose[:3, 3] for f in scene.frames])
    assert np.min(np.linalg.norm(eyes[1:] - eyes[:-1], axis=1)) > 0.01  # the camera moved between frames
    assert all(View.of(f).mask.sum() > 20 for f in scene.frames)  # and looked at the objects


@pytest.mark.process
def test_bad_arguments_fail_before_work(tmp_path, procs):
    r = procs.run_veg("collect", "views", "--out", str(tmp_path / "no" / "v.mcap"))
    assert r.returncode == 2 and "does not exist" in r.stderr
    r = procs.run_veg("collect", "views", "--out", str(tmp_path / "v.mcap"), "--set", "textures=maybe")
    assert r.returncode == 2 and "textures" in r.stderr


@pytest.mark.process
def test_train_cli_names_a_missing_views_file_and_trains_from_two(tmp_path, procs):
    r = procs.run_veg("train", "descriptors", "--views", str(tmp_path / "nope.mcap"))
    assert r.returncode == 2 and "nope.mcap" in r.stderr
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    collect(CollectConfig(task="push-straight", views=3, views_per_trajectory=3), {}, a)
    collect(CollectConfig(task="pour", views=3, views_per_trajectory=3), {}, b)
    r = procs.run_veg("train", "descriptors", "--views", f"{a},{b}", "--out", str(tmp_path / "d.pt"), "--steps", "3",
                      "--base", "4", "--levels", "2", "--crop", "48", "--matches", "16", timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "3 steps" in r.stdout and (tmp_path / "d.pt").is_file()
    from common.training import load_model
    from services.descriptors.net import DescriptorNet

    m = load_model(tmp_path / "d.pt", expect=DescriptorNet)
    assert [s["task"] for s in m.meta["scenes"]] == ["push-straight", "pour"]


@pytest.mark.unit
@pytest.mark.slow
def test_tipped_objects_for_views_stay_above_the_table_and_the_spheres_go_with_the_can():
    from scipy.spatial.transform import Rotation

    from services.descriptors.collect import tilt_objects
    from services.sim.node import SimNode

    with SimNode() as node:
        node.reset("pour", 0, rig="robot")
        before = node.object_poses()
        tilt_objects(node, 120.0, np.random.default_rng(0))
        after = node.object_poses()
        for name in ("can", "mug"):
            z0 = Rotation.from_quat(before[name][3:]).apply([0, 0, 1.0])
            z1 = Rotation.from_quat(after[name][3:]).apply([0, 0, 1.0])
            assert 0 < np.degrees(np.arccos(np.clip(z0 @ z1, -1, 1))) <= 120.0 + 1e-6
            lo, _ = node.bc.getAABB(dict(node.scene.names)[name])
            assert lo[2] > -1e-3  # nothing sinks into the table
        spheres = [n for n in before if n.startswith("sphere_")]
        assert spheres
        # each sphere keeps its place in the can's frame
        def local(poses, n):
            R = Rotation.from_quat(poses["can"][3:])
            return R.inv().apply(poses[n][:3] - poses["can"][:3])
        for n in spheres:
            assert np.allclose(local(before, n), local(after, n), atol=1e-4)
    assert CollectConfig(object_tilt_deg=90).object_tilt_deg == 90
    with pytest.raises(ValueError, match="object_tilt_deg"):
        CollectConfig(object_tilt_deg=200)
