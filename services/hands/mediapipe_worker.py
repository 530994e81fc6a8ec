"""MediaPipe Hands as a worker process: msgpack requests on stdin, replies on stdout.

Runs in its own environment (``make mediapipe-env`` -> ``.venv-mediapipe``: mediapipe 0.10.21,
the last release with its hand models inside the package, needs numpy<2). Imports nothing
from veg, so the main environment's packages never meet this one's.

Request: ``{"op": "detect", "width": W, "height": H, "rgb": bytes (H*W*3, uint8), "static": bool}``
(``static``: each image on its own; otherwise video mode, which tracks across calls), or
``{"op": "ping"}`` / ``{"op": "quit"}``.
Reply: ``{"ok": true, "hands": [{"uv": [[x, y] * 21] pixels, "score": s, "handedness": "Left"}]}``
or ``{"ok": false, "error": "..."}``. Landmark order: MediaPipe's 21 (0 wrist, 4 thumb tip, 8 index tip).
"""

from __future__ import annotations

import sys


def main() -> int:
    import msgpack
    import numpy as np

    out = sys.stdout.buffer
    try:
        import mediapipe as mp

        hands_mod = mp.solutions.hands
    except Exception as e:  # noqa: BLE001 - reported to the client, which names the environment
        out.write(msgpack.packb({"ok": False, "error": f"cannot import mediapipe: {type(e).__name__}: {e}"}))
        out.flush()
        return 1
    out.write(msgpack.packb({"ok": True, "ready": True, "version": mp.__version__}))
    out.flush()
    models: dict[bool, object] = {}

    def model(static: bool):
        if static not in models:
            models[static] = hands_mod.Hands(static_image_mode=static, max_num_hands=2, model_complexity=1,
                                             min_detection_confidence=0.5, min_tracking_confidence=0.5)
        return models[static]

    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=64 << 20)
    stdin = sys.stdin.buffer
    while True:
        chunk = stdin.read1(1 << 16)
        if not chunk:
            return 0
        unpacker.feed(chunk)
        for req in unpacker:
            if not isinstance(req, dict):
                reply = {"ok": False, "error": f"request must be a map, got {type(req).__name__}"}
            elif req.get("op") == "quit":
                return 0
            elif req.get("op") == "ping":
                reply = {"ok": True}
            elif req.get("op") == "detect":
                try:
                    w, h = int(req["width"]), int(req["height"])
                    rgb = np.frombuffer(req["rgb"], np.uint8)
                    if rgb.size != w * h * 3:
                        raise ValueError(f"rgb has {rgb.size} bytes, {w}x{h}x3 needs {w * h * 3}")
                    res = model(bool(req.get("static", True))).process(rgb.reshape(h, w, 3))
                    hands = []
                    for lm, hd in zip(res.multi_hand_landmarks or [], res.multi_handedness or []):
                        hands.append({"uv": [[p.x * w, p.y * h] for p in lm.landmark],
                                      "score": float(hd.classification[0].score),
                                      "handedness": hd.classification[0].label})
                    reply = {"ok": True, "hands": hands}
                except (KeyError, ValueError, TypeError) as e:
                    reply = {"ok": False, "error": f"bad detect request: {e}"}
            else:
                reply = {"ok": False, "error": f"unknown op {req.get('op')!r}"}
            out.write(msgpack.packb(reply, use_bin_type=True))
            out.flush()


if __name__ == "__main__":
    sys.exit(main())
