"""``veg imitate --demo R.mcap`` before any worker: the recording's checks, and the cache of what it trains and parses."""

import json

import pytest

from common.recording.sink import McapSink
from services.controller.prepare import check_run
from services.controller.recorded import Cache
from services.controller.run_config import RunConfig

pytestmark = pytest.mark.unit


def _recording(path, task="push-straight", cameras=("front", "side"), run=True):
    meta = {"veg.run": {"task": task, "seed": "3", "variation": "{}"}} if run else {}
    with McapSink(path, metadata=meta) as sink:
        for c in cameras:
            sink.write(f"veg/demo/camera/{c}/rgbd", b"\x80", "msgpack", 1)
        sink.write("veg/demo/sim/episode", b"\x80", "msgpack", 1)
    return str(path)


def test_a_recording_of_the_task_with_its_camera_passes_the_checks(tmp_path):
    check_run(RunConfig(task="push-straight", demo=_recording(tmp_path / "r.mcap")))  # no --objects-model needed: the run trains it


def test_a_recording_is_refused_naming_what_is_wrong_before_any_work(tmp_path):
    cases = [
        (RunConfig(task="stack", demo=_recording(tmp_path / "push.mcap")), "a recording of push-straight, the run's task is stack"),
        (RunConfig(task="push-straight", demo=_recording(tmp_path / "nofront.mcap", cameras=("side",))), "no frames of camera 'front'"),
        (RunConfig(task="push-straight", demo=_recording(tmp_path / "bare.mcap", run=False)), "no veg.run metadata"),
        (RunConfig(task="push-straight", demo=str(tmp_path / "absent.mcap")), "no such recording"),
        (RunConfig(task="push-straight", demo=_recording(tmp_path / "r.mcap"), record_demo=True), "--demo and --record-demo"),
        (RunConfig(task="push-straight", record_demo=True, demo_groundtruth=True), "--record-demo and --demo-groundtruth"),
        (RunConfig(task="push-straight", perception="groundtruth", demo=str(tmp_path / "r.mcap")), "parsed with learned perception"),
        (RunConfig(task="push-straight", perception="groundtruth", record_demo=True), "--record-demo"),
        (RunConfig(task="push-straight", demo="d.npz"), "--demo R.mcap"),  # a parsed file needs the detector it was parsed with
        (RunConfig(task="push-straight"), "--record-demo"),  # learned perception needs a demonstration: the message names the ways
    ]
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    cases.append((RunConfig(task="push-straight", demo=str(tmp_path / "junk.mcap")), "not a readable MCAP recording"))
    for config, words in cases:
        with pytest.raises(ValueError, match=None) as e:
            check_run(config)
        assert words in str(e.value), (config, str(e.value))
    with pytest.raises(ValueError, match="R.mcap or a demonstration file F.npz"):
        RunConfig(task="push-straight", demo="demo.json")
    with pytest.raises(ValueError, match="objects_steps"):
        RunConfig(objects_steps=-1)


def test_the_cache_keeps_a_file_under_a_hash_of_what_made_it(tmp_path):
    cache = Cache(str(tmp_path / "cache"))
    (tmp_path / "cache").mkdir()
    inputs = {"recording_sha256": "ab" * 32, "command": ["train", "objects", "--robot-seed", "3"]}
    path, have = cache.path("objects", inputs, ".pt", tmp_path / "fallback.pt")
    assert not have and path.parent == tmp_path / "cache" and path.name.startswith("objects-") and path.suffix == ".pt"
    path.write_bytes(b"model")
    assert not cache.path("objects", inputs, ".pt", tmp_path / "x.pt")[1]  # a file without its record of inputs is not a hit
    cache.keep(path, inputs, {"steps": 200})
    assert cache.path("objects", inputs, ".pt", tmp_path / "x.pt") == (path, True)
    assert json.loads(path.with_suffix(".json").read_text()) == {"inputs": inputs, "made": {"steps": 200}}
    other = {**inputs, "command": ["train", "objects", "--robot-seed", "4"]}  # another robot scene: another model
    assert cache.path("objects", other, ".pt", tmp_path / "x.pt")[0] != path
    assert Cache("").path("objects", inputs, ".pt", tmp_path / "x.pt") == (tmp_path / "x.pt", False)  # no cache: the run's folder


def test_a_recorded_demonstration_replaces_an_earlier_runs(tmp_path, monkeypatch):
    """Seen: with demo.mcap left by an earlier run the recorder wrote demo.1.mcap beside it, the loss
    check read the old file and veg demo record exited 4."""
    from services.controller import recorded

    out = tmp_path / "run"
    out.mkdir()
    for name in ("demo.mcap", "demo.1.mcap", "demo.2.mcap", "demo.png", "keep.mcap"):
        (out / name).write_bytes(b"old")
    seen = []

    def veg_command(*argv, stop=None, echo=None):
        seen.append(sorted(p.name for p in out.iterdir()))  # what the recorder would find
        return {}

    monkeypatch.setattr(recorded, "veg_command", veg_command)
    got = recorded.record_demonstration(RunConfig(task="push-straight", seed=4, record_demo=True, out=str(out)), lambda m: None)
    assert got == out / "demo.mcap"
    assert seen == [["demo.png", "keep.mcap"]]  # the recording and its parts gone, nothing else


def test_the_demonstration_is_recorded_in_the_runs_scene_variation(monkeypatch, tmp_path):
    """Seen: --record-demo with --variation '{"block": "square"}' recorded the hand pushing the octagon."""
    from services.controller import recorded

    argvs = []
    monkeypatch.setattr(recorded, "veg_command", lambda *argv, stop=None, echo=None: argvs.append(argv) or {})
    recorded.record_demonstration(RunConfig(task="stack", seed=3, variation={"block": "square"}, record_demo=True, out=str(tmp_path)),
                                  lambda m: None)
    (argv,) = argvs
    assert argv[:2] == ("demo", "record") and json.loads(argv[argv.index("--variation") + 1]) == {"block": "square"}
    assert argv[argv.index("--seed") + 1] == "3"


def test_a_stages_progress_bar_is_drawn_live_and_its_errors_read_as_a_person_sees_them():
    import io
    import os

    from services.controller import recorded

    rfd, wfd = os.pipe()
    os.write(wfd, "loading model\n\r  0%|          | 0/10\r 50%|█████     | 5/10\r100%|██████████| 10/10\n".encode())
    os.write(wfd, b"veg train objects: error: something\n")
    os.close(wfd)
    keep, echo = bytearray(), io.StringIO()
    with os.fdopen(rfd, "rb") as stream:
        recorded._pump(stream, keep, echo)
    assert "loading model" not in echo.getvalue() and "100%|██████████| 10/10" in echo.getvalue()  # the bar only, in full
    assert recorded._last_lines(bytes(keep), 2) == "100%|██████████| 10/10\nveg train objects: error: something"


def test_the_descriptor_model_of_a_point_task_is_trained_on_tipped_views_and_cached(tmp_path, monkeypatch):
    from services.controller import recorded

    calls = []

    def veg_command(*argv, stop=None, echo=None):
        calls.append(argv)
        out = argv[argv.index("--out") + 1]
        open(out, "wb").write(b"made")
        return {"steps": 3}

    monkeypatch.setattr(recorded, "veg_command", veg_command)
    config = RunConfig(task="pour", seed=5, record_demo=True, out=str(tmp_path / "run"), descriptors_seconds=30)
    (tmp_path / "run").mkdir()
    said = []
    cache = Cache(str(tmp_path / "cache"))
    (tmp_path / "cache").mkdir()
    model = recorded.train_descriptors(config, {"textures": True}, cache, said.append)
    collect, train = calls
    assert collect[:2] == ("collect", "views") and "--object-tilt" in collect and collect[collect.index("--scenes") + 1] == "3"
    assert collect[collect.index("--seed") + 1] == "5" and ("--set", "textures=true") == collect[collect.index("--set"):][:2]
    assert train[:2] == ("train", "descriptors") and train[train.index("--seconds") + 1] == "30" and "--no-canonical" in train
    assert model.is_file() and not list((tmp_path / "cache").glob("*-views.mcap"))  # the views are not kept
    calls.clear()
    assert recorded.train_descriptors(config, {"textures": True}, cache, said.append) == model and calls == []
    assert "cached" in said[-1]
