"""``veg imitate --demo R.mcap``: from a recorded demonstration to the demonstration file a run registers.

Three stages, each a ``veg`` command in its own process, as a user would type them:

* ``--record-demo``: ``veg demo record`` with the simulated hand at the run's seed -> ``<out>/demo.mcap``;
* the per-scene objects detector: ``veg train objects --for-demo R.mcap`` (the recording's first
  frame and the run's robot scene, the objects named by the task's layout, no ``--names``);
* a task whose point edges weigh more than 0 (pour): the robot scene's descriptor model, ``veg collect
  views`` and ``veg train descriptors`` (``train_descriptors``);
* the parse: ``veg demo parse R.mcap`` with that detector and the shipped hands model (and the
  descriptor model, for point edges).

Trained models and parsed demonstrations are kept in the cache folder (``--cache``) under a hash of
what each was made from (the recording's bytes, the robot scene, the camera, the models it used and
the command), with a JSON file beside each saying so; a second run on the same inputs skips the stage
and says so.
"""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from common.digest import file_sha256
from common.shipped import HANDS_MODEL
from common.tasks import get_task
from services.controller.run_config import RunConfig


# Part of every cache key: raised when what a stage makes from the same inputs changes (the parse's
# grasp band, the gripper vote; 3: the descriptors trainer's default network, lite0 on pose-canonical
# views), so a file made by older code is not taken for this code's.
CACHE_VERSION = 3


ERR_TAIL = 16384  # bytes of a stage's stderr kept for its error message


def _pump(stream, keep: bytearray, echo) -> None:
    """Read ``stream`` to its end into ``keep`` (its last ERR_TAIL bytes); the progress-bar updates in it
    (text that redraws a line: from a carriage return on) go on to ``echo`` as they come."""
    import codecs
    import os

    decode = codecs.getincrementaldecoder("utf-8")(errors="replace").decode  # a bar's block characters span chunks
    fd = stream.fileno()
    while chunk := os.read(fd, 4096):
        keep += chunk
        del keep[:-ERR_TAIL]
        text = decode(chunk)
        if echo is not None and "\r" in text:
            echo.write(text[text.find("\r"):])
            echo.flush()


def _last_lines(raw: bytes, n: int = 3) -> str:
    """The last ``n`` lines a person would see: a line redrawn by carriage returns is its last drawing."""
    lines = [ln.split("\r")[-1].rstrip() for ln in raw.decode(errors="replace").splitlines()]
    return "\n".join([ln for ln in lines if ln.strip()][-n:])


def veg_command(*argv: str, stop: threading.Event | None = None, echo=None) -> dict:
    """Run a ``veg`` command in its own process; its last stdout line is JSON. ValueError with its stderr's end
    otherwise; KeyboardInterrupt once ``stop`` is set (the command is stopped first: SIGINT, then SIGKILL).
    ``echo`` (a text stream, e.g. sys.stderr): the command's progress bars are drawn there as it runs."""
    with subprocess.Popen([sys.executable, "-m", "common.cli", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE) as p:
        err = bytearray()
        out: list[bytes] = []
        pumps = [threading.Thread(target=_pump, args=(p.stderr, err, echo), daemon=True),
                 threading.Thread(target=lambda: out.append(p.stdout.read()), daemon=True)]
        for t in pumps:
            t.start()
        while p.poll() is None:
            time.sleep(0.2)
            if stop is not None and stop.is_set() and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(10.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
                raise KeyboardInterrupt(f"veg {' '.join(argv[:2])} stopped")
        for t in pumps:
            t.join(10.0)
    if p.returncode != 0:
        raise ValueError(f"veg {' '.join(argv[:2])} failed (exit {p.returncode}): {_last_lines(bytes(err))}")
    lines = b"".join(out).decode(errors="replace").strip().splitlines()
    try:
        return json.loads(lines[-1]) if lines else {}
    except json.JSONDecodeError:
        return {}


class Cache:
    """Files kept under a hash of what made them (``<folder>/<kind>-<hash16><suffix>`` and ``.json`` beside)."""

    def __init__(self, folder: str) -> None:
        self.folder = Path(folder) if folder else None

    def path(self, kind: str, inputs: dict, suffix: str, fallback: Path) -> tuple[Path, bool]:
        """(where the file goes, whether it is there already). No cache folder: ``fallback``, never there."""
        if self.folder is None:
            return fallback, False
        key = hashlib.sha256(json.dumps({**inputs, "cache_version": CACHE_VERSION}, sort_keys=True).encode()).hexdigest()[:16]
        p = self.folder / f"{kind}-{key}{suffix}"
        return p, p.is_file() and p.with_suffix(".json").is_file()

    def keep(self, path: Path, inputs: dict, made: dict) -> None:
        if self.folder is not None:
            path.with_suffix(".json").write_text(json.dumps({"inputs": inputs, "made": made}, indent=2))


def record_demonstration(config: RunConfig, say: Callable[[str], None], stop: threading.Event | None = None, echo=None) -> Path:
    """``veg demo record`` by the simulated hand at the run's seed and scene variation -> ``<out>/demo.mcap`` (and ``demo.png``), in place
    of an earlier run's (the recorder never overwrites: it would start ``demo.1.mcap`` beside it)."""
    out = Path(config.out_dir) / "demo.mcap"
    out.parent.mkdir(parents=True, exist_ok=True)
    for old in [out, *out.parent.glob("demo.[0-9]*.mcap")]:  # an earlier run's, with the parts the recorder split it into
        old.unlink(missing_ok=True)
    what = f" with {json.dumps(config.variation)}" if config.variation else ""
    say(f"recording the demonstration of {config.task} by the simulated hand at seed {config.seed}{what} -> {out}")
    # the run's scene variation too (the square block, the tall can): the hand demonstrates in the scene the robot imitates in
    veg_command("demo", "record", "--task", config.task, "--seed", str(config.seed), "--variation", json.dumps(config.variation),
                "--out", str(out), "--preview", str(out.with_suffix(".png")), stop=stop, echo=echo)
    return out


def train_descriptors(config: RunConfig, robot_variation: dict, cache: "Cache", say: Callable[[str], None],
                      stop: threading.Event | None = None, echo=None) -> Path:
    """The descriptor model of the run's robot scene (paper 3.1): ``veg collect views`` (the wrist camera
    around the static workspace at the run's seed) and ``veg train descriptors`` on them, cached by the scene
    and the commands."""
    out = Path(config.out_dir)
    sets = [x for k, v in sorted(robot_variation.items()) if isinstance(v, (str, int, float, bool))
            for x in ("--set", f"{k}={str(v).lower() if isinstance(v, bool) else v}")]
    # three scenes of 100 views: the laid-out one, and two with every object tipped up to 120 degrees (a pour
    # tips the can; views of the upright can alone leave the tipped can's matches off by centimetres)
    collect = ["collect", "views", "--task", config.task, "--seed", str(config.seed), "--scenes", "3", "--views", "100",
               "--object-tilt", "120", "--no-ground-truth", *sets]
    # not pose-canonical: a pour tips the can, which turns its print in the image as no camera roll does; the model
    # trained with 180-degree turns instead follows it (bench track p90 2.8 cm against 8.9) and its run tipped the
    # can to 1.66 rad, where the canonical model's tipped it the wrong way (docs/measurements/controller.md)
    train = ["train", "descriptors", "--seconds", f"{config.descriptors_seconds:g}", "--no-canonical"]
    inputs = {"collect": collect, "train": train}
    model, have = cache.path("descriptors", inputs, ".pt", out / "descriptors.pt")
    if have:
        say(f"descriptor model: cached {model} (trained before on this robot scene), collection and training skipped")
        return model
    views = model.with_name(model.stem + "-views.mcap")
    say(f"collecting wrist-camera views of the robot's scene at seed {config.seed} for its descriptor model -> {views}")
    veg_command(*collect, "--out", str(views), stop=stop, echo=echo)
    say(f"training the descriptor model on them for {config.descriptors_seconds:g} s -> {model}")
    got = veg_command(*train, "--views", str(views), "--out", str(model), stop=stop, echo=echo)
    views.unlink(missing_ok=True)
    cache.keep(model, inputs, got)
    return model


def parse_recording(config: RunConfig, robot_variation: dict, say: Callable[[str], None],
                    stop: threading.Event | None = None, echo=None) -> tuple[RunConfig, Path, dict[str, float]]:
    """The detector trained for the recording ``config.demo`` and the run's robot scene, and the
    recording parsed with it: (config naming that detector, the parsed demonstration file, seconds per stage)."""
    cache = Cache(config.cache)
    if cache.folder is not None:
        cache.folder.mkdir(parents=True, exist_ok=True)
    out = Path(config.out_dir)
    stages: dict[str, float] = {}
    recording = config.demo
    rec_sha = file_sha256(recording)
    t0 = time.perf_counter()
    if not config.objects_model:
        argv = ["train", "objects", "--for-demo", recording, "--robot-seed", str(config.seed),
                "--robot-variation", json.dumps(robot_variation, sort_keys=True), "--camera", config.camera]
        argv += ["--steps", str(config.objects_steps)] if config.objects_steps else []
        inputs = {"recording_sha256": rec_sha, "command": argv[:3] + argv[4:]}
        model, have = cache.path("objects", inputs, ".pt", out / "objects.pt")
        if have:
            say(f"objects detector: cached {model} (trained before on this recording and robot scene), training skipped")
        else:
            say(f"training the objects detector of this run's scenes (the recording's first frame and the robot's scene at seed "
                f"{config.seed}, objects named by the task's layout) -> {model}")
            got = veg_command(*argv, "--out", str(model), stop=stop, echo=echo)
            say(f"objects detector {', '.join(got.get('names', []))}: {got.get('steps')} steps in {got.get('seconds', 0):.0f} s")
            cache.keep(model, inputs, got)
        config = replace(config, objects_model=str(model))
        stages["objects_train"] = time.perf_counter() - t0
    if get_task(config.task).edge_weights.point > 0 and not config.descriptors_model:
        t2 = time.perf_counter()
        config = replace(config, descriptors_model=str(train_descriptors(config, robot_variation, cache, say, stop, echo)))
        stages["descriptors_train"] = time.perf_counter() - t2
    t1 = time.perf_counter()
    argv = ["demo", "parse", recording, "--objects-model", config.objects_model, "--camera", config.camera]
    if config.anchor != "saliency":  # an ablation (the default's cache key stays as it was)
        argv += ["--anchor", config.anchor]
    inputs = {"recording_sha256": rec_sha, "objects_sha256": file_sha256(config.objects_model),
              "hands_sha256": file_sha256(HANDS_MODEL), "command": argv[:3] + argv[4:5] + argv[6:]}
    if get_task(config.task).edge_weights.point > 0:  # point nodes: the demonstration's descriptor images
        argv += ["--descriptors-model", config.descriptors_model]
        inputs["descriptors_sha256"] = file_sha256(config.descriptors_model)
    parsed, have = cache.path("demo", inputs, ".npz", out / "demo_parsed.npz")
    if have:
        say(f"demonstration: cached {parsed} (parsed before from this recording with these models), parse skipped")
    else:
        services = "objects, hands, descriptors" if get_task(config.task).edge_weights.point > 0 else "objects, hands"
        say(f"parsing {recording} with learned perception ({services}; each its own process) -> {parsed}")
        got = veg_command(*argv, "--out", str(parsed), stop=stop, echo=echo)
        say(f"parsed {got.get('frames')} frames: anchors {', '.join(got.get('anchors', []))}; gripper events "
            f"{', '.join(f'{e} at {t}' for t, e in got.get('events', [])) or 'none'}")
        cache.keep(parsed, inputs, got)
    stages["parse"] = time.perf_counter() - t1
    return config, parsed, stages
