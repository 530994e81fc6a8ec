"""Model files that ship with the package (trained once, independent of the scene), by path only:
a service that uses one loads it, and a client that only names or hashes one (``veg imitate``'s
cache keys) reads the path here instead of importing the service."""

from __future__ import annotations

from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
# the simulated hand's keypoint network (services/hands/weights/README.md: settings, seeds, sha256)
HANDS_MODEL = _ROOT / "services" / "hands" / "weights" / "hands.pt"
