"""The strengths of a detector's training augmentation, as plain settings (no torch, no images).

`Augment` is what `DetectionImages` draws from (data/detection_batches.py says what each
strength does); it is a `Photometric` (data/photometric.py) with the geometry and Darknet's HSV
jitter added, so each photometric strength is defined once. The recipe's schema and the
training settings read these defaults without loading torch.
"""

from __future__ import annotations

from dataclasses import dataclass

from toolchain.data.photometric import NAMES as PHOTOMETRIC, Photometric


@dataclass(frozen=True)
class Augment(Photometric):
    """Strengths of the training augmentation (`DetectionImages` without one augments nothing).

    The light, colour temperature, optics, sensor and occlusion strengths after the warp are
    Photometric's (0: off)."""

    flip: float = 0.5             # chance of a horizontal flip
    flip_vertical: float = 0.0    # chance of a vertical flip
    hue: float = 0.1              # Darknet hue: shift up to this fraction of the hue circle
    saturation: float = 1.5       # Darknet saturation: scale by up to this factor or its inverse
    exposure: float = 1.5         # Darknet exposure: value scaled likewise
    scale: float = 0.25           # zoom U(1 - scale, 1 + scale)
    aspect: float = 0.2           # aspect change U(1 - aspect, 1 + aspect)
    translate: float = 0.1        # shift up to this fraction of the network size
    min_box_pixels: float = 2.0   # a box narrower or lower than this after augmentation is dropped
    min_box_kept: float = 0.2     # a box that keeps less of its area inside the image is dropped
    mosaic: float = 0.0           # chance of a four-image mosaic instead of one image

    def photometric(self) -> Photometric:
        """The photometric strengths alone (whose `active` asks only about them)."""
        return Photometric(**{name: getattr(self, name) for name in PHOTOMETRIC})
