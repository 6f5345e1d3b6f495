"""The NYU40 label set (Gupta et al. 2013, as used by NYU Depth v2 and ScanNet).

Class id 0 is "unlabeled"; ids 1..40 are the NYU40 classes. ``PALETTE`` is the colour map of the
ScanNet benchmark scripts (``create_color_palette``), with unlabeled black.
"""
from __future__ import annotations

import numpy as np

CLASS_NAMES: tuple[str, ...] = (
    "unlabeled",
    "wall", "floor", "cabinet", "bed", "chair",
    "sofa", "table", "door", "window", "bookshelf",
    "picture", "counter", "blinds", "desk", "shelves",
    "curtain", "dresser", "pillow", "mirror", "floormat",
    "clothes", "ceiling", "books", "refrigerator", "television",
    "paper", "towel", "showercurtain", "box", "whiteboard",
    "person", "nightstand", "toilet", "sink", "lamp",
    "bathtub", "bag", "otherstructure", "otherfurniture", "otherprop",
)

NUM_CLASSES: int = len(CLASS_NAMES)  # 41, unlabeled included
assert NUM_CLASSES == 41

PALETTE: np.ndarray = np.array([
    (0, 0, 0),          # unlabeled
    (174, 199, 232),    # wall
    (152, 223, 138),    # floor
    (31, 119, 180),     # cabinet
    (255, 187, 120),    # bed
    (188, 189, 34),     # chair
    (140, 86, 75),      # sofa
    (255, 152, 150),    # table
    (214, 39, 40),      # door
    (197, 176, 213),    # window
    (148, 103, 189),    # bookshelf
    (196, 156, 148),    # picture
    (23, 190, 207),     # counter
    (178, 76, 76),      # blinds
    (247, 182, 210),    # desk
    (66, 188, 102),     # shelves
    (219, 219, 141),    # curtain
    (140, 57, 197),     # dresser
    (202, 185, 52),     # pillow
    (51, 176, 203),     # mirror
    (200, 54, 131),     # floormat
    (92, 193, 61),      # clothes
    (78, 71, 183),      # ceiling
    (172, 114, 82),     # books
    (255, 127, 14),     # refrigerator
    (91, 163, 138),     # television
    (153, 98, 156),     # paper
    (140, 153, 101),    # towel
    (158, 218, 229),    # showercurtain
    (100, 125, 154),    # box
    (178, 127, 135),    # whiteboard
    (120, 185, 128),    # person
    (146, 111, 194),    # nightstand
    (44, 160, 44),      # toilet
    (112, 128, 144),    # sink
    (96, 207, 209),     # lamp
    (227, 119, 194),    # bathtub
    (213, 92, 176),     # bag
    (94, 106, 211),     # otherstructure
    (82, 84, 163),      # otherfurniture
    (100, 85, 144),     # otherprop
], dtype=np.uint8)
PALETTE.setflags(write=False)
assert PALETTE.shape == (NUM_CLASSES, 3)

_NAME_TO_ID: dict[str, int] = {name: i for i, name in enumerate(CLASS_NAMES)}


def class_id(name: str) -> int:
    """The NYU40 id of a class name (case-insensitive; spaces, '-' and '_' are ignored).

    Raises KeyError for an unknown name.
    """
    key = name.strip().lower().replace(" ", "").replace("_", "").replace("-", "")
    try:
        return _NAME_TO_ID[key]
    except KeyError:
        raise KeyError(f"unknown NYU40 class name {name!r}") from None


def colorize(labels: np.ndarray) -> np.ndarray:
    """An H x W x 3 uint8 RGB image of an H x W label image in the NYU40 palette.

    Ids outside 0..40 (e.g. 255 = ignore) are drawn white.
    """
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise ValueError(f"labels must be H x W, got shape {lab.shape}")
    lut = np.full((256, 3), 255, dtype=np.uint8)
    lut[:NUM_CLASSES] = PALETTE
    if lab.dtype != np.uint8:
        lab = np.where((lab >= 0) & (lab < 256), lab, 255).astype(np.uint8)
    return lut[lab]
