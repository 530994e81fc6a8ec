"""``veg descriptors``: dense descriptor images of camera frames, with each frame's header."""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import DescriptorImage, RGBDFrame, encode
from common.service import ServiceRuntime, parse_service_args, service_parser
from common.training import ModelFileError, choose_device
from services.descriptors.config import DescriptorsConfig
from services.descriptors.node import DescriptorsNode


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("descriptors", "Descriptor images of veg/<rig>/camera/<camera>/rgbd on veg/<rig>/descriptors/<camera>/image.")
    add_dataclass_arguments(parser, DescriptorsConfig)
    args = parse_service_args(parser, argv)
    try:
        config = dataclass_from_args(DescriptorsConfig, args)
        if config.threads:
            import torch

            torch.set_num_threads(config.threads)
        node = DescriptorsNode.from_file(config.model, choose_device(config.device), config.crop_margin)
    except (ValueError, ModelFileError) as e:
        parser.error(str(e))
    with ServiceRuntime.from_args("descriptors", args) as rt:
        pub = rt.bus.publisher(keys.descriptors_image(args.rig, config.camera), DescriptorImage)

        def on_frame(frame: RGBDFrame) -> None:  # on the bus's worker thread; latest only
            pub.put_raw(encode(node.process(frame)), DescriptorImage.encoding())  # keeps the frame's header (seq too)

        sub = rt.bus.subscribe(keys.camera_rgbd(args.rig, config.camera), RGBDFrame, on_frame, mode="latest")
        rt.ready()
        rt.log.info("descriptors (D=%d, model %s) of camera %s", node.dim, node.model_id, config.camera)
        rt.wait(stats_every=10.0, stats=lambda: {**node.stats.as_dict(), **sub.stats.as_dict()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
