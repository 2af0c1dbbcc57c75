"""R2R-style instructions generated from a reference path.

A `Route` cuts the path into segments (rooms, stairs) with their turns and landmarks. Each
instruction is then written by an `InstructionWriter`, whose methods each render one kind of
event (start, pass a landmark, take the stairs, leave, cross or enter a room, turn, stop) from the
phrase tables of `templates`, realising a random subset of the optional events at one of three
levels of detail. Rooms and objects are named only when the clean features show them from a
viewpoint of the path, so every instruction is groundable.

Every draw comes from the path's instruction stream in a fixed order, so the order of the calls
below is part of the output format (a change needs a `GENERATOR_VERSION` bump).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from coopvln_env.procedural.catalog import (
    DOOR_WORDS,
    OBJECT_TYPES,
    OBJECT_WORDS,
    ROOM_TYPES,
    ROOM_WORDS,
    STAIRS_WORDS,
)
from coopvln_env.procedural.features import wrap_deg
from coopvln_env.procedural.houses import House
from coopvln_env.procedural.route import HouseSight, Route, Segment, side_of, turn_side
from coopvln_env.procedural.templates import FORMS, PHRASES
from coopvln_env.procedural.viewpoints import KIND_DOOR, KIND_FLIGHT, KIND_FOOT, KIND_LANDING

DETAIL_LEVELS = ("terse", "normal", "verbose")
_DETAIL_WEIGHTS = (0.3, 0.5, 0.2)
#: Per level, the weight of the optional clauses (the chance of saying each grows with it).
_KEEP = {"terse": 0.3, "normal": 0.6, "verbose": 1.0}
#: Smallest turn (deg) worth saying when entering a segment; zig-zags on the grid stay below it.
TURN_DEG = 40.0
#: Smallest turn (deg) worth saying inside a room.
INNER_TURN_DEG = 55.0
#: Inner turns below this (deg) may be said as slight ones.
SLIGHT_INNER_TURN_DEG = 70.0
#: Start: facing further off the path than this (deg) means turning around, less than
#: `START_AHEAD_DEG` means walking on, less than `START_SLIGHT_DEG` may be a slight turn.
START_BEHIND_DEG = 140.0
START_AHEAD_DEG = 40.0
START_SLIGHT_DEG = 60.0
#: Sentences hold at most this many clauses.
_MAX_CLAUSES_PER_SENTENCE = 3


class InstructionWriter:
    """Writes one instruction for a route: one method per event, phrasings from `templates`.

    Args:
        route: The analysed path.
        rng: The path's instruction stream; the writer draws its level of detail first.
    """

    def __init__(self, route: Route, rng: np.random.Generator) -> None:
        self.route = route
        self.house = route.house
        self.rng = rng
        detail = DETAIL_LEVELS[int(rng.choice(len(DETAIL_LEVELS), p=list(_DETAIL_WEIGHTS)))]
        self.keep = _KEEP[detail]
        # Both draws are made whatever the level: part of the output format.
        terse_extra, verbose_extra = rng.random() < 0.3, rng.random() < 0.3
        #: Landmarks this instruction may still name on the way.
        self.budget = {"terse": int(terse_extra), "normal": 1, "verbose": 2 + int(verbose_extra)}[detail]
        self.used: set[int] = set()  # objects already named
        self.clauses: list[str] = []

    def write(self) -> str:
        """The whole instruction: the stop is chosen first (so no landmark is named twice)."""
        stop = self.stop()
        self.start()
        for s, seg in enumerate(self.route.segments):
            self.segment(s, seg)
        return self.join(stop)

    # -- drawing phrases -----------------------------------------------------------------------

    def pick(self, options: Sequence[str]) -> str:
        """One option, uniformly (one draw even for a single option: part of the format)."""
        return options[int(self.rng.integers(len(options)))]

    def chance(self, p: float) -> bool:
        """True with probability p (one draw)."""
        return bool(self.rng.random() < p)

    def phrase(self, *kinds: str, **slots: str) -> str:
        """One phrasing drawn from the tables of `kinds` together, its slots filled."""
        options = PHRASES[kinds[0]] if len(kinds) == 1 else [t for kind in kinds for t in PHRASES[kind]]
        return self.pick(options).format(**slots)

    def say(self, *kinds: str, **slots: str) -> None:
        """Adds a clause drawn like `phrase`."""
        self.clauses.append(self.phrase(*kinds, **slots))

    def synonym(self, words: tuple[str, ...]) -> str:
        """The canonical word most of the time, else one of its synonyms."""
        return words[0] if len(words) == 1 or self.chance(0.7) else self.pick(words[1:])

    def room_word(self, room_type: str) -> str:
        """A word for a room type."""
        return self.synonym(ROOM_WORDS[room_type])

    def object_word(self, index: int) -> str:
        """A word for the type of object instance `index`."""
        return self.synonym(OBJECT_WORDS[self.house.objects[index].type])

    def turn(self, side: str, slight: bool) -> str:
        """A turn phrase; a `slight` turn is said as one half of the time."""
        if slight and self.chance(0.5):
            return self.phrase("turn_slight", side=side)
        return self.phrase("turn", side=side)

    # -- events --------------------------------------------------------------------------------

    def start(self) -> None:
        """Orient from the start heading, and leave a start doorway."""
        route = self.route
        rel0 = wrap_deg(route.edge_heading[0] - math.degrees(route.heading))
        side0 = "behind" if abs(rel0) > START_BEHIND_DEG else side_of(rel0, START_AHEAD_DEG)
        if side0 == "behind":
            self.say("turn_around")
        elif side0 != "ahead":
            self.clauses.append(self.turn(side0, abs(rel0) < START_SLIGHT_DEG))
        elif self.chance(0.4 * self.keep + 0.1):
            self.say("walk_forward")
        if route.start_door and self.chance(0.4):
            self.say("leave_start_door")

    def segment(self, s: int, seg: Segment) -> None:
        """The clauses of the s-th segment: how it is reached, turns inside it, landmarks."""
        segs = self.route.segments
        if seg.region[0] == "flight":
            self.stairs(seg)
            return
        if s == 0:
            if len(segs) > 1 or self.route.end_door is not None:
                self.leave_start_room(seg)
            else:
                self.cross_only_room(seg)
            return
        final = s == len(segs) - 1
        turn = self.route.entry_turn(seg)
        side = turn_side(turn)
        turning = abs(turn) >= TURN_DEG
        if self.route.room_type(seg) == "staircase":
            self.reach_stair_room(seg, segs[s - 1], side, turning, final)
        elif final:
            self.enter_goal_room(seg, side, turning)
        else:
            self.go_through_room(seg, side, turning)
        self.inner_turns(seg)
        self.pass_landmarks(seg, final)

    def stairs(self, seg: Segment) -> None:
        """A flight of stairs, up or down."""
        self.say("stairs_up" if self.route.climbs(seg) else "stairs_down")

    def leave_start_room(self, seg: Segment) -> None:
        """Leaving the start room, with landmarks before or after saying so."""
        route = self.route
        rtype = route.room_type(seg)
        before_exit = self.pass_landmarks(seg) if self.chance(0.6) else 0
        climbs_next = len(route.segments) > 1 and route.segments[1].region[0] == "flight"
        if rtype == "staircase":
            if not climbs_next and route.stairs_seen([seg.nodes[0]]) and self.chance(self.keep):
                self.say("leave_stairs")
        elif route.room_visible(seg) and self.chance(0.55 + 0.45 * self.keep):
            room = self.room_word(rtype)
            along = rtype == "hallway" and len(seg.nodes) > 1
            self.say("along_hallway" if along else "exit_room", room=room)
        self.inner_turns(seg)
        if not before_exit:
            self.pass_landmarks(seg)

    def cross_only_room(self, seg: Segment) -> None:
        """A path that never leaves its start room."""
        if self.route.room_visible(seg):
            self.say("cross_room", room=self.room_word(self.route.room_type(seg)))
        self.inner_turns(seg)
        self.pass_landmarks(seg)

    def reach_stair_room(
        self, seg: Segment, previous: Segment, side: str, turning: bool, final: bool
    ) -> None:
        """Arriving in a staircase room: off the stairs, or walking up to them."""
        route = self.route
        if previous.region[0] == "flight":
            # Arrived by the stairs: say what to do at their top (or bottom).
            if turning and not final:
                here = route.path[seg.nodes[0]]
                up = self.house.level[here] > self.house.level[route.path[seg.nodes[0] - 1]]
                turn = self.turn(side, False)
                self.clauses.append(
                    FORMS["turn_at_stairs_end"].format(where="top" if up else "bottom", turn=turn)
                )
            return
        if route.stairs_seen(seg.nodes):
            target = "the stairs"
        else:
            target = "the landing" if route.room_visible(seg) else ""
        if target and (final or self.chance(self.keep)):
            if turning:
                self.clauses.append(FORMS["turn_towards"].format(turn=self.turn(side, False), target=target))
            else:
                self.say("to_stairs", target=target)

    def enter_goal_room(self, seg: Segment, side: str, turning: bool) -> None:
        """Entering the last room, by its name, one of its objects, or as "the next room"."""
        route = self.route
        if route.room_visible(seg):
            room = self.room_word(route.room_type(seg))
            marks = [
                m
                for m in route.landmarks(seg.nodes)
                if m[0] not in self.used
                and self.house.objects[m[0]].room == seg.region[1]
                and not self.house.objects[m[0]].distractor
            ]
            if marks and self.chance(0.2):
                self.used.add(marks[0][0])
                room = FORMS["room_with_object"].format(object=self.object_word(marks[0][0]))
            if turning and self.chance(0.8):
                self.say("turn_into_goal_room", side=side, room=room)
            else:
                self.say("enter_goal_room", room=room)
            return
        door = route.door_seen(seg)
        if turning:
            self.say("turn_into_next_room", *(["turn_through_door"] if door else []), side=side)
        else:
            self.say("enter_next_room", *(["through_door"] if door else []))

    def go_through_room(self, seg: Segment, side: str, turning: bool) -> None:
        """A room between the start and the goal (a hallway is walked down)."""
        rtype = self.route.room_type(seg)
        if self.route.room_visible(seg) and self.chance(0.5 + 0.5 * self.keep):
            room = self.room_word(rtype)
            if rtype == "hallway":
                body = self.phrase("down_hallway", room=room)
                if turning and self.chance(0.6):
                    body = FORMS["turn_and"].format(turn=self.turn(side, False), body=body)
                elif turning:
                    body = FORMS["turn_into"].format(side=side, room=room)
                self.clauses.append(body)
            elif turning and self.chance(0.7):
                self.say("turn_into_room", side=side, room=room)
                if self.chance(0.5):
                    self.say("on_through_room", room=room)
            else:
                self.say("through_room", room=room)
        elif turning and self.chance(0.3 + 0.7 * self.keep):
            self.clauses.append(self.turn(side, False))

    def inner_turns(self, seg: Segment) -> None:
        """Sharp turns inside a segment, some at a landmark."""
        route = self.route
        for i in seg.nodes[1:]:
            turn = route.turns[i]
            if 1 <= i < route.last and abs(turn) >= INNER_TURN_DEG and self.chance(0.3 + 0.6 * self.keep):
                side = turn_side(turn)
                marks = [m for m in route.landmarks([i], 2.0) if m[0] not in self.used]
                if marks and self.chance(0.5):
                    self.used.add(marks[0][0])
                    text = self.turn(side, False)
                    obj = self.object_word(marks[0][0])
                    self.clauses.append(FORMS["turn_at_object"].format(turn=text, object=obj))
                else:
                    self.clauses.append(self.turn(side, abs(turn) < SLIGHT_INNER_TURN_DEG))

    def pass_landmarks(self, seg: Segment, final: bool = False) -> int:
        """Up to two landmarks of a segment, within the budget (one in the goal room).

        Returns:
            How many were named.
        """
        budget = min(self.budget, 1) if final else self.budget
        if budget <= 0 or not self.chance(0.5 + 0.5 * self.keep):
            return 0
        named = 0
        for o, _node, side in self.route.landmarks([i for i in seg.nodes if i < self.route.last]):
            if o in self.used or named >= min(budget, 2):
                continue
            self.used.add(o)
            name = self.object_word(o)
            if side == "ahead":
                self.say("towards_object", object=name)
            elif self.chance(0.5):
                self.say("pass_object_on_side", object=name, side=side)
            else:
                self.say("pass_object", object=name)
            named += 1
        self.budget -= named
        return named

    def stop(self) -> str:
        """The stop clause: at a landmark, in a doorway, on the stairs or in the goal room."""
        route = self.route
        goal = route.path[-1]
        kind = self.house.kind[goal]
        marks = route.landmarks([route.last], max_dist=2.5)
        if (
            marks
            and (kind not in (KIND_DOOR, KIND_FOOT, KIND_LANDING) or self.chance(0.4))
            and self.chance(0.8)
        ):
            o, _, side = marks[0]
            self.used.add(o)
            name = self.object_word(o)
            facing = side == "ahead" and self.chance(0.6)
            return self.phrase("stop_facing_object" if facing else "stop_by_object", object=name)
        if kind == KIND_DOOR:
            return self._stop_in_doorway(goal)
        if kind == KIND_LANDING and route.stairs_seen([route.last]):
            return self.phrase("stop_top_of_stairs")
        if kind == KIND_FOOT and route.stairs_seen([route.last]):
            return self.phrase("stop_bottom_of_stairs")
        if kind == KIND_FLIGHT:
            return self.phrase("stop_on_stairs")
        room = self.house.rooms[int(self.house.room[goal])]
        if route.sight.rooms[goal, ROOM_TYPES.index(room.type)]:
            name = self.room_word(room.type)
            first_inside = len(route.segments) > 1 and route.segments[-1].nodes[0] == route.last
            if first_inside and self.chance(0.6):
                return self.phrase("stop_just_inside", room=name)
            return self.phrase("stop_in_room", room=name)
        return self.phrase("stop_there")

    def _stop_in_doorway(self, goal: int) -> str:
        """Stopping in a doorway, named by the room it opens onto when the features show it."""
        route = self.route
        door = self.house.doors[int(self.house.door[goal])]
        prev_rooms = set(self.house.node_room_ids(route.path[-2]))
        ahead = [r for r in door.rooms if r not in prev_rooms] or list(door.rooms)
        named = [r for r in ahead if route.sight.rooms[goal, ROOM_TYPES.index(self.house.rooms[r].type)]]
        if named:
            return self.phrase("stop_in_doorway_of", room=self.room_word(self.house.rooms[named[0]].type))
        return self.phrase("stop_in_doorway")

    def join(self, stop: str) -> str:
        """Groups the clauses into sentences of up to three, the stop clause last."""
        sentences: list[list[str]] = []
        for c in self.clauses:
            if sentences and len(sentences[-1]) < _MAX_CLAUSES_PER_SENTENCE and self.chance(0.5):
                sentences[-1].append(c)
            else:
                sentences.append([c])
        if sentences and self.chance(0.2) and len(sentences[-1]) < _MAX_CLAUSES_PER_SENTENCE:
            sentences[-1].append(stop)
        else:
            sentences.append([stop])
        out = []
        for parts in sentences:
            if len(parts) == 1:
                text = parts[0]
            else:
                link = self.phrase("link") if self.chance(0.8) else ", "
                text = ", ".join(parts[:-1]) + link + parts[-1]
            out.append(text[0].upper() + text[1:] + ".")
        return " ".join(out)


def describe_path(
    house: House, sight: HouseSight, path: list[int], heading: float, count: int, rng: np.random.Generator
) -> list[str]:
    """`count` different instructions for one path (retrying a few times to avoid repeats)."""
    route = Route(house, sight, path, heading)
    out: list[str] = []
    for _ in range(count):
        text = InstructionWriter(route, rng).write()
        for _retry in range(4):
            if text not in out:
                break
            text = InstructionWriter(route, rng).write()
        out.append(text)
    return out


def _word_pattern(words: tuple[str, ...]) -> re.Pattern[str]:
    return re.compile(rf"\b({'|'.join(re.escape(w) for w in words)})\b")


_STAIRS_PATTERN = _word_pattern(STAIRS_WORDS)
_DOOR_PATTERN = _word_pattern(DOOR_WORDS)


def mentions(text: str) -> dict[str, set[str]]:
    """Canonical room types, object types and the words "stairs"/"door" an instruction names.

    Rooms are matched first and blanked out, so "living room" never also counts as anything
    else. Used by tests and by anyone checking groundability.
    """
    low = " " + text.lower() + " "
    found: dict[str, set[str]] = {"rooms": set(), "objects": set(), "stairs": set(), "door": set()}
    for key, canon_words in (("rooms", (ROOM_TYPES, ROOM_WORDS)), ("objects", (OBJECT_TYPES, OBJECT_WORDS))):
        canons, words = canon_words
        for canon in canons:
            for word in sorted(words[canon], key=len, reverse=True):
                pattern = re.compile(rf"\b{re.escape(word)}\b")
                if pattern.search(low):
                    found[key].add(canon)
                    low = pattern.sub(" ", low)
    if _STAIRS_PATTERN.search(low):
        found["stairs"].add("stairs")
    if _DOOR_PATTERN.search(low):
        found["door"].add("door")
    return found
