"""``veg export foxglove IN.mcap OUT.mcap``: a recording (and the rest of its series) rewritten
with its Foxglove views (common.views.convert) beside its msgpack channels, for a recording
made with ``--no-views`` or before views existed. The msgpack channels and the metadata are
copied as they are (replay reads the new file as it read the old); views already in IN are
made anew, not copied twice."""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

from common.recording.info import MCAP_MAGIC, read_metadata
from common.recording.reader import cut_off, read_series
from common.recording.series import series
from common.recording.sink import McapSink

log = logging.getLogger("veg.export")


@dataclass
class Exported:
    path: str
    messages: int = 0  # msgpack messages copied
    views: int = 0  # Foxglove view messages written
    undrawn: int = 0  # messages that decode but whose views could not be made
    undecodable: int = 0  # payloads of IN that are no veg message (copied to @undecodable/ as they were)


def check(src: str, out: str, overwrite: bool = False) -> list[Path]:
    """The parts of IN's series, after the checks (ValueError naming the problem, before any work)."""
    parts = series(src)
    if not parts:
        raise ValueError(f"{src}: no such recording")
    for p in parts:
        with open(p, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise ValueError(f"{p}: not an MCAP recording (it does not start with the MCAP magic)")
    if not out.endswith(".mcap"):
        raise ValueError(f"{out}: the exported file's name must end in .mcap")
    if Path(out).resolve() in {p.resolve() for p in parts}:
        raise ValueError(f"{out}: is the recording itself (write the export to another file)")
    if Path(out).exists() and not overwrite:
        raise ValueError(f"{out} exists: name another file, or --overwrite")
    if not Path(out).resolve().parent.is_dir():
        raise ValueError(f"cannot write {out}: folder {Path(out).parent} does not exist")
    return parts


def export(src: str, out: str, overwrite: bool = False, progress: bool = False, images: str = "raw") -> Exported:
    """Write ``out``: every message of ``src``'s series with the views of those that have them."""
    from common.recording.channel import UNDECODABLE

    parts = check(src, out, overwrite)
    first = parts[0]
    meta = read_metadata(first, not cut_off(first))
    result = Exported(out)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(desc=f"export {Path(src).name}", unit=" msg", file=sys.stderr)
    with McapSink(out, metadata=meta, overwrite=overwrite) as sink:
        for rec in read_series(src):
            if rec.key.startswith(UNDECODABLE) or not rec.schema:
                sink.write(rec.key, rec.payload, rec.encoding, rec.log_time_ns, rec.publish_time_ns)
                result.undecodable += 1
                continue
            sink.write(rec.key, rec.payload, rec.encoding, rec.log_time_ns, rec.publish_time_ns)
            result.messages += 1
            if sink.write_views_of(rec.key, rec.payload, rec.encoding, rec.log_time_ns, images) is False:
                result.undrawn += 1
                if result.undrawn == 1:
                    log.warning("%s: no views of a message (it does not decode as its schema's current version, or cannot be drawn)", rec.key)
            if bar is not None:
                bar.update(1)
        result.views = sink.views
    if bar is not None:
        bar.close()
    return result


def main(argv: list[str] | None = None) -> int:
    from common.config import parse

    parser = argparse.ArgumentParser(prog="veg export", description="Convert a recording for other tools (Foxglove, Lichtblick).")
    sub = parser.add_subparsers(dest="format", required=True, metavar="{foxglove,layout,still}")
    fox = sub.add_parser("foxglove", help="IN with its Foxglove views beside its msgpack channels", description=__doc__.split("\n\n")[0])
    fox.add_argument("file", help="the recording (with the rest of its series)")
    fox.add_argument("out", help="the MCAP file to write")
    fox.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    fox.add_argument("--images", choices=("raw", "jpeg", "png"), default="raw", help="the colour image in the views: as it is, or compressed")
    lay = sub.add_parser("layout", help="the Foxglove layout of a run (Layouts, Import from file)")
    lay.add_argument("out", help="the JSON file to write")
    lay.add_argument("--rig", default="robot-0", help="the robot rig the panels show (veg imitate's first worker: robot-0)")
    still = sub.add_parser("still", help="a PNG of the layout's panels drawn from a recording's view channels (matplotlib)")
    still.add_argument("file", help="a recording with views (veg record writes them; veg export foxglove adds them)")
    still.add_argument("out", help="the PNG to write")
    still.add_argument("--rig", default="robot-0", help="the robot rig to draw")
    still.add_argument("--camera", default="front", help="the camera to draw")
    still.add_argument("--at", type=float, default=0.5, help="where in the recording, 0 (first graph step) to 1 (last)")

    def checked(a):
        if a.format == "foxglove":
            return check(a.file, a.out, a.overwrite)
        from common import keys

        keys.check_rig(a.rig)
        if a.format == "still":
            if not Path(a.file).is_file():
                raise ValueError(f"{a.file}: no such recording")
            if not 0 <= a.at <= 1:
                raise ValueError(f"--at {a.at}: expected 0 to 1")
            if not a.out.endswith(".png"):
                raise ValueError(f"{a.out}: the still's name must end in .png")
        if not Path(a.out).resolve().parent.is_dir():
            raise ValueError(f"cannot write {a.out}: folder {Path(a.out).parent} does not exist")
        return None

    args, _ = parse(parser, argv, checked)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.format == "layout":
        from common.views.layout import layout_json

        Path(args.out).write_text(layout_json(args.rig) + "\n")
        print(f"wrote {args.out}: the Foxglove layout of {args.rig} (in Foxglove: Layouts, Import from file)")
        return 0
    if args.format == "still":
        from common.views.still import render_still

        try:
            path = render_still(args.file, args.out, args.rig, args.camera, args.at)
        except ValueError as e:
            print(f"veg export still: error: {e}", file=sys.stderr)
            return 2
        print(f"wrote {path}")
        return 0
    got = export(args.file, args.out, args.overwrite, progress=sys.stderr.isatty(), images=args.images)
    extra = f", {got.undrawn} without views" if got.undrawn else ""
    print(f"wrote {got.path}: {got.messages} messages and {got.views} Foxglove view messages{extra}"
          + (f", {got.undecodable} undecodable copied as they were" if got.undecodable else ""))
    return 0
