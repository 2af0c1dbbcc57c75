"""The phrases of the instruction writer, as data.

`PHRASES` maps each kind of clause to its phrasings; the writer draws one uniformly and fills its
slots: `{side}` ("left"/"right"), `{room}` and `{object}` (a word from the catalogue),
`{target}` ("the stairs"/"the landing"). `FORMS` are fixed compositions, filled without a draw.
The tuples' order and length decide which phrasing each draw picks, so editing them changes the
generated world and needs a `GENERATOR_VERSION` bump.
"""

from __future__ import annotations

PHRASES: dict[str, tuple[str, ...]] = {
    # Turns, anywhere on the path.
    "turn": ("turn {side}", "make a {side}", "take a {side}", "go {side}", "turn to your {side}"),
    "turn_slight": ("bear {side}", "veer {side}", "turn slightly {side}"),
    # The start.
    "turn_around": (
        "turn around",
        "turn around",
        "turn to face the opposite direction",
        "turn all the way around",
    ),
    "walk_forward": ("walk forward", "go straight ahead", "head straight", "walk straight", "move forward"),
    "leave_start_door": ("walk through the doorway", "go through the door", "step through the doorway"),
    # Landmarks passed on the way.
    "towards_object": ("walk towards the {object}", "head towards the {object}", "go towards the {object}"),
    "pass_object_on_side": (
        "pass the {object} on your {side}",
        "walk past the {object} on your {side}",
        "keep the {object} on your {side}",
    ),
    "pass_object": (
        "walk past the {object}",
        "go past the {object}",
        "pass the {object}",
        "walk by the {object}",
    ),
    # Stairs.
    "stairs_up": (
        "go up the stairs",
        "walk up the stairs",
        "climb the stairs",
        "head upstairs",
        "take the stairs up",
        "walk up the steps",
    ),
    "stairs_down": (
        "go down the stairs",
        "walk down the stairs",
        "head downstairs",
        "take the stairs down",
        "walk down the steps",
    ),
    "leave_stairs": ("walk away from the stairs", "leave the stairs behind you"),
    "to_stairs": ("walk to {target}", "head towards {target}", "go to {target}"),
    # Leaving the start room, or crossing it when the path never leaves it.
    "along_hallway": ("walk down the {room}", "go down the {room}", "walk along the {room}"),
    "exit_room": (
        "exit the {room}",
        "leave the {room}",
        "walk out of the {room}",
        "go out of the {room}",
        "head out of the {room}",
    ),
    "cross_room": (
        "walk across the {room}",
        "walk to the other side of the {room}",
        "go straight through the {room}",
    ),
    # Rooms walked through on the way.
    "down_hallway": (
        "walk down the {room}",
        "go down the {room}",
        "continue down the {room}",
        "walk along the {room}",
    ),
    "turn_into_room": ("turn {side} into the {room}", "take a {side} into the {room}"),
    "on_through_room": ("walk through the {room}", "cross the {room}", "walk through it"),
    "through_room": (
        "walk through the {room}",
        "go through the {room}",
        "walk across the {room}",
        "continue through the {room}",
        "pass through the {room}",
    ),
    # The goal room.
    "turn_into_goal_room": (
        "turn {side} into the {room}",
        "take a {side} into the {room}",
        "make a {side} into the {room}",
        "turn {side} and enter the {room}",
        "go {side} into the {room}",
    ),
    "enter_goal_room": (
        "enter the {room}",
        "go into the {room}",
        "walk into the {room}",
        "head into the {room}",
        "step into the {room}",
    ),
    "turn_into_next_room": ("turn {side} into the next room",),
    "turn_through_door": ("take a {side} through the door",),
    "enter_next_room": ("enter the next room",),
    "through_door": ("go through the door", "walk through the doorway"),
    # Stopping.
    "stop_facing_object": (
        "stop in front of the {object}",
        "wait in front of the {object}",
        "stop when you reach the {object}",
    ),
    "stop_by_object": (
        "stop next to the {object}",
        "wait by the {object}",
        "stop beside the {object}",
        "stop near the {object}",
        "wait next to the {object}",
        "stop by the {object}",
    ),
    "stop_in_doorway_of": (
        "wait in the doorway of the {room}",
        "stop in the doorway of the {room}",
        "stop at the entrance to the {room}",
        "wait at the door of the {room}",
    ),
    "stop_in_doorway": ("wait in the doorway", "stop in the doorway"),
    "stop_top_of_stairs": (
        "stop at the top of the stairs",
        "wait at the top of the stairs",
        "stop on the landing at the top of the stairs",
    ),
    "stop_bottom_of_stairs": (
        "stop at the bottom of the stairs",
        "wait at the foot of the stairs",
        "stop in front of the stairs",
    ),
    "stop_on_stairs": ("stop on the stairs", "wait halfway up the stairs", "stop partway up the stairs"),
    "stop_just_inside": (
        "stop just inside the {room}",
        "wait just inside the {room}",
        "stop once you enter the {room}",
    ),
    "stop_in_room": (
        "stop in the {room}",
        "wait in the {room}",
        "stop inside the {room}",
        "wait in the middle of the {room}",
        "stop once you are in the {room}",
    ),
    "stop_there": ("stop there", "wait there", "stop"),
    # How two clauses of one sentence are joined.
    "link": (" and ", ", then ", " and then ", ", and "),
}

FORMS: dict[str, str] = {
    "turn_at_object": "{turn} at the {object}",
    "turn_at_stairs_end": "at the {where} of the stairs, {turn}",
    "turn_towards": "{turn} towards {target}",
    "turn_and": "{turn} and {body}",
    "turn_into": "turn {side} into the {room}",
    "room_with_object": "room with the {object}",
}
