"""What a procedural house is made of, and the feature layout that names it.

Room types, object types, which objects each room holds, the words instructions use for them,
and the per-view feature layout built from these lists. The order of `ROOM_TYPES` and
`OBJECT_TYPES` is the order of their feature dims, so it is part of the output format: changing
it needs a `GENERATOR_VERSION` bump. The layout lives here, at the bottom of the package, so that
the config (which checks the feature width), the feature builder and the instruction writer all
read it without importing one another.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Room types, in feature-dim order (Matterport region labels that R2R instructions name).
ROOM_TYPES: tuple[str, ...] = (
    "kitchen",
    "living room",
    "dining room",
    "bedroom",
    "bathroom",
    "hallway",
    "office",
    "laundry room",
    "closet",
    "garage",
    "staircase",
    "balcony",
    "entryway",
    "family room",
    "gym",
)


@dataclass(frozen=True)
class ObjectSpec:
    """Shape of one object type.

    Attributes:
        radius: Footprint radius in metres (also its horizontal angular size in a view).
        z0: Bottom above the floor, metres.
        z1: Top above the floor, metres; with z0 it decides in which elevation rows it shows.
        placement: "wall" (stands against a wall), "mounted" (hangs on a wall) or "center".
    """

    radius: float
    z0: float
    z1: float
    placement: str


#: Object types, in feature-dim order.
OBJECT_SPECS: dict[str, ObjectSpec] = {
    "bed": ObjectSpec(1.0, 0.0, 0.6, "wall"),
    "sofa": ObjectSpec(0.9, 0.0, 0.9, "wall"),
    "armchair": ObjectSpec(0.45, 0.0, 0.9, "wall"),
    "table": ObjectSpec(0.7, 0.0, 0.75, "center"),
    "chair": ObjectSpec(0.3, 0.0, 0.9, "wall"),
    "desk": ObjectSpec(0.6, 0.0, 0.75, "wall"),
    "sink": ObjectSpec(0.35, 0.75, 0.95, "wall"),
    "fridge": ObjectSpec(0.4, 0.0, 1.8, "wall"),
    "stove": ObjectSpec(0.35, 0.0, 0.9, "wall"),
    "toilet": ObjectSpec(0.3, 0.0, 0.75, "wall"),
    "bathtub": ObjectSpec(0.8, 0.0, 0.6, "wall"),
    "shower": ObjectSpec(0.45, 0.0, 2.0, "wall"),
    "plant": ObjectSpec(0.3, 0.0, 1.2, "wall"),
    "painting": ObjectSpec(0.5, 1.2, 1.9, "mounted"),
    "lamp": ObjectSpec(0.25, 0.0, 1.6, "wall"),
    "television": ObjectSpec(0.6, 0.6, 1.4, "wall"),
    "bookshelf": ObjectSpec(0.6, 0.0, 2.0, "wall"),
    "washing machine": ObjectSpec(0.35, 0.0, 0.9, "wall"),
    "dresser": ObjectSpec(0.55, 0.0, 1.0, "wall"),
    "wardrobe": ObjectSpec(0.6, 0.0, 2.1, "wall"),
    "mirror": ObjectSpec(0.4, 1.0, 1.9, "mounted"),
    "rug": ObjectSpec(0.9, 0.0, 0.05, "center"),
    "car": ObjectSpec(1.4, 0.0, 1.5, "center"),
    "piano": ObjectSpec(0.8, 0.0, 1.1, "wall"),
    "fireplace": ObjectSpec(0.7, 0.0, 1.1, "wall"),
    "cabinet": ObjectSpec(0.5, 0.0, 0.9, "wall"),
    "clock": ObjectSpec(0.2, 1.6, 1.9, "mounted"),
    "computer": ObjectSpec(0.3, 0.75, 1.2, "wall"),
    "bicycle": ObjectSpec(0.7, 0.0, 1.0, "wall"),
    "treadmill": ObjectSpec(0.8, 0.0, 1.4, "wall"),
}
OBJECT_TYPES: tuple[str, ...] = tuple(OBJECT_SPECS)

#: Objects a room of each type holds: (object, probability). At least one is always placed, so
#: that a room type can be told apart by its furniture as in real images.
ROOM_OBJECTS: dict[str, tuple[tuple[str, float], ...]] = {
    "kitchen": (
        ("fridge", 0.95),
        ("stove", 0.9),
        ("sink", 0.9),
        ("table", 0.5),
        ("cabinet", 0.6),
        ("chair", 0.4),
    ),
    "living room": (
        ("sofa", 0.95),
        ("television", 0.7),
        ("armchair", 0.6),
        ("rug", 0.5),
        ("fireplace", 0.35),
        ("lamp", 0.5),
        ("piano", 0.2),
        ("bookshelf", 0.3),
        ("plant", 0.4),
    ),
    "dining room": (("table", 0.95), ("chair", 0.8), ("cabinet", 0.4), ("painting", 0.5), ("plant", 0.3)),
    "bedroom": (
        ("bed", 1.0),
        ("dresser", 0.6),
        ("lamp", 0.6),
        ("wardrobe", 0.5),
        ("mirror", 0.3),
        ("rug", 0.3),
        ("desk", 0.2),
    ),
    "bathroom": (("toilet", 0.95), ("sink", 0.95), ("bathtub", 0.5), ("shower", 0.5), ("mirror", 0.7)),
    "hallway": (("painting", 0.5), ("plant", 0.3), ("mirror", 0.2), ("rug", 0.3), ("clock", 0.2)),
    "office": (("desk", 0.95), ("chair", 0.8), ("computer", 0.7), ("bookshelf", 0.6), ("lamp", 0.4)),
    "laundry room": (("washing machine", 1.0), ("sink", 0.5), ("cabinet", 0.5)),
    "closet": (("wardrobe", 0.6), ("cabinet", 0.4)),
    "garage": (("car", 0.9), ("bicycle", 0.5), ("cabinet", 0.5)),
    "staircase": (("painting", 0.4), ("plant", 0.3), ("clock", 0.2)),
    "balcony": (("plant", 0.8), ("chair", 0.6), ("table", 0.4)),
    "entryway": (("mirror", 0.5), ("rug", 0.5), ("clock", 0.3), ("plant", 0.4), ("painting", 0.3)),
    "family room": (("sofa", 0.9), ("television", 0.8), ("rug", 0.4), ("armchair", 0.4), ("lamp", 0.4)),
    "gym": (("treadmill", 0.95), ("mirror", 0.6), ("bicycle", 0.4)),
}

#: Objects that may turn up anywhere as distractors (things that wander between rooms).
DISTRACTOR_OBJECTS: tuple[str, ...] = (
    "plant",
    "painting",
    "lamp",
    "chair",
    "clock",
    "mirror",
    "rug",
    "cabinet",
    "bookshelf",
    "armchair",
    "television",
    "bicycle",
    "table",
    "desk",
)

#: Words an instruction may use for each room type; the first is the canonical name.
ROOM_WORDS: dict[str, tuple[str, ...]] = {
    "kitchen": ("kitchen",),
    "living room": ("living room", "lounge"),
    "dining room": ("dining room", "dining area"),
    "bedroom": ("bedroom",),
    "bathroom": ("bathroom",),
    "hallway": ("hallway", "hall", "corridor"),
    "office": ("office", "study"),
    "laundry room": ("laundry room",),
    "closet": ("closet",),
    "garage": ("garage",),
    "staircase": ("staircase", "landing", "stairwell"),
    "balcony": ("balcony",),
    "entryway": ("entryway", "foyer"),
    "family room": ("family room",),
    "gym": ("gym", "exercise room"),
}

#: Words an instruction may use for each object type; the first is the canonical name.
OBJECT_WORDS: dict[str, tuple[str, ...]] = {name: (name,) for name in OBJECT_TYPES} | {
    "sofa": ("sofa", "couch"),
    "television": ("television", "tv"),
    "fridge": ("fridge", "refrigerator"),
    "bathtub": ("bathtub", "tub"),
    "painting": ("painting", "picture"),
    "plant": ("plant", "potted plant"),
    "washing machine": ("washing machine", "washer"),
    "bookshelf": ("bookshelf", "bookcase"),
}

#: Words that refer to the stairs (feature dim `stairs`) and to doors (feature dim `door`).
STAIRS_WORDS: tuple[str, ...] = ("stairs", "steps", "upstairs", "downstairs")
DOOR_WORDS: tuple[str, ...] = ("door", "doorway", "entrance")


# --------------------------------------------------------------------------------------------
# Feature layout (the dims of every per-view feature vector)
# --------------------------------------------------------------------------------------------

N_ROOM_TYPES = len(ROOM_TYPES)
N_OBJECT_TYPES = len(OBJECT_TYPES)
ROOM_DIMS = slice(0, N_ROOM_TYPES)
OBJECT_DIMS = slice(N_ROOM_TYPES, N_ROOM_TYPES + N_OBJECT_TYPES)
_SCALARS = (
    "wall_distance",
    "free_space",
    "navigable",
    "navigable_proximity",
    "door",
    "stairs",
    "height_change",
)
#: Dim of each single-valued feature, by name.
DIM = {name: N_ROOM_TYPES + N_OBJECT_TYPES + k for k, name in enumerate(_SCALARS)}
#: Dims that carry information; the remaining `feature_dim - INFORMATIVE_DIMS` are distractors.
INFORMATIVE_DIMS = N_ROOM_TYPES + N_OBJECT_TYPES + len(_SCALARS)
#: Below this clean value a room type or object counts as not visible in a view.
VISIBLE_THRESHOLD = 0.1


def feature_layout(feature_dim: int = 64) -> dict[str, tuple[int, int]]:
    """Names of the feature dims as [start, stop) ranges.

    `room_types` follows `ROOM_TYPES` and `objects` follows `OBJECT_TYPES`; every other name is a
    single dim; `distractors` fills the rest of the width.

    >>> feature_layout(64)["objects"]
    (15, 45)
    """
    layout = {
        "room_types": (ROOM_DIMS.start, ROOM_DIMS.stop),
        "objects": (OBJECT_DIMS.start, OBJECT_DIMS.stop),
    }
    layout |= {name: (d, d + 1) for name, d in DIM.items()}
    layout["distractors"] = (INFORMATIVE_DIMS, feature_dim)
    return layout
