"""MediaPipe Hands as a worker process: msgpack requests on stdin, replies on stdout.

Runs in its own environment (``make mediapipe-env`` -> ``.venv-mediapipe``: mediapipe 0.10.21,
the last release with its hand models inside the package, needs numpy<2). Imports nothing
from veg, so the main environment's packages never meet this one's.

Request: ``{"op": "detect", "width": W, "height": H, "rgb": bytes (H*W*3, uint8), "static": bool,
"retry": bool}`` (``static``: each image on its own; otherwise video mode, which tracks across
calls; ``retry``, static only: when the image as it is shows no hand, try the fixed views of
:data:`RETRY_VIEWS`), or ``{"op": "ping"}`` / ``{"op": "quit"}``.
Reply: ``{"ok": true, "hands": [{"uv": [[x, y] * 21] pixels, "score": s, "handedness": "Left",
"view": "as is"}]}`` or ``{"ok": false, "error": "..."}``. Landmark order: MediaPipe's 21 (0 wrist,
4 thumb tip, 8 index tip); ``uv`` is always in the pixels of the image sent, whatever the view.

Retry views: MediaPipe's palm detector looks for a palm at a few sizes in a 192x192 resize of
the whole image, so a hand that fills the frame (a close-up) or is cut by the border can go
unseen, and it is not mirror- or rotation-symmetric. Each retry view is the image shrunk into
a larger grey canvas (zoomed out: the hand then fills 1/2 or 1/3 of it), optionally mirrored and
turned by 90 degrees, run through the full model and then the lite one; the first view with a
hand wins and its landmarks are mapped back to the original pixels (mirrored handedness swapped).
"""

from __future__ import annotations

import sys

# (zoom-out factor, mirrored, turned degrees): the canvas is factor x the image's size
RETRY_VIEWS = [(z, m, r) for z in (2.0, 3.0) for m in (False, True) for r in (0, 90, -90)]
RETRY_COMPLEXITY = (1, 0)
RETRY_LONG_SIDE = 1024  # retry views are made from the image shrunk to at most this long side
RETRY_CONFIDENCE = 0.3  # min_detection_confidence of the retry views (the image as is: 0.5)
RETRY_BORDER = 0  # canvas colour around the shrunk image (black)


def view_affine(w: int, h: int, zoom: float, mirror: bool, turn: int):
    """(2x3 affine from image pixels to view pixels, view width, view height) of one retry view
    of a (w, h) image: zoomed out into a square canvas ``zoom`` x its long side, mirrored, turned."""
    import numpy as np

    W = H = int(round(zoom * max(w, h)))  # a square canvas: the turned image fits
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    th = np.deg2rad(turn)
    R = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
    if mirror:
        R = R @ np.diag([-1.0, 1.0])
    t = np.array([(W - 1) / 2, (H - 1) / 2]) - R @ c
    return np.hstack([R, t[:, None]]), W, H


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
    import cv2

    models: dict[tuple[bool, int], object] = {}

    def model(static: bool, complexity: int = 1, confidence: float = 0.5):
        if (static, complexity, confidence) not in models:
            models[static, complexity, confidence] = hands_mod.Hands(
                static_image_mode=static, max_num_hands=2, model_complexity=complexity,
                min_detection_confidence=confidence, min_tracking_confidence=0.5)
        return models[static, complexity, confidence]

    def found(res, w: int, h: int, view: str, back=None, mirrored: bool = False) -> list[dict]:
        hands = []
        for lm, hd in zip(res.multi_hand_landmarks or [], res.multi_handedness or []):
            uv = np.array([[p.x * w, p.y * h] for p in lm.landmark])
            if back is not None:
                uv = uv @ back[:, :2].T + back[:, 2]
            label = hd.classification[0].label
            if mirrored:
                label = {"Left": "Right", "Right": "Left"}.get(label, label)
            hands.append({"uv": uv.tolist(), "score": float(hd.classification[0].score), "handedness": label,
                          "view": view})
        return hands

    def detect(img, static: bool, retry: bool) -> list[dict]:
        h, w = img.shape[:2]
        hands = found(model(static).process(img), w, h, "as is")
        if hands or not (static and retry):
            return hands
        shrink = min(1.0, RETRY_LONG_SIDE / max(w, h))
        small = cv2.resize(img, (round(w * shrink), round(h * shrink)), interpolation=cv2.INTER_AREA) if shrink < 1 else img
        for zoom, mirror, turn in RETRY_VIEWS:
            A, W, H = view_affine(small.shape[1], small.shape[0], zoom, mirror, turn)
            view = cv2.warpAffine(small, A, (W, H), flags=cv2.INTER_LINEAR, borderValue=(RETRY_BORDER,) * 3)
            back = cv2.invertAffineTransform(A) / shrink  # view pixels -> the image's pixels
            for complexity in RETRY_COMPLEXITY:
                name = f"zoom-out x{zoom:g}{', mirrored' if mirror else ''}{f', turned {turn}' if turn else ''}, complexity {complexity}"
                hands = found(model(True, complexity, RETRY_CONFIDENCE).process(view), W, H, name, back, mirror)
                if hands:
                    return hands
        return []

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
                    hands = detect(rgb.reshape(h, w, 3), bool(req.get("static", True)), bool(req.get("retry", False)))
                    reply = {"ok": True, "hands": hands}
                except (KeyError, ValueError, TypeError) as e:
                    reply = {"ok": False, "error": f"bad detect request: {e}"}
            else:
                reply = {"ok": False, "error": f"unknown op {req.get('op')!r}"}
            out.write(msgpack.packb(reply, use_bin_type=True))
            out.flush()


if __name__ == "__main__":
    sys.exit(main())
