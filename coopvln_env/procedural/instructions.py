"""R2R-style instructions generated from a reference path.

The path is cut into segments by the rooms it crosses (doorways are the cuts, stairs are their
own segments). Each segment yields events (leave a room, walk through one, turn into one, pass a
landmark, take the stairs) and the goal yields a stop event; each instruction then realises a
random subset of the optional events with varied templates, synonyms and sentence joins, at one of
three levels of detail. Rooms and objects are named only when the clean features show them
from a viewpoint of the path, so every instruction is groundable.
"""

from __future__ import annotations

import math
import re
import string
from dataclasses import dataclass, field

import numpy as np

from coopvln_env.procedural.catalog import OBJECT_TYPES, OBJECT_WORDS, ROOM_TYPES, ROOM_WORDS
from coopvln_env.procedural.features import DIM, VISIBLE_THRESHOLD, visible_room_types
from coopvln_env.procedural.houses import KIND_DOOR, KIND_FLIGHT, KIND_FOOT, KIND_LANDING, House

_SPLIT = re.compile(r"(\W+)")

#: Smallest turn (deg) worth saying; zig-zags on the viewpoint grid stay below it.
TURN_DEG = 40.0
#: An object is a usable landmark from a viewpoint when its best view weight reaches this.
LANDMARK_WEIGHT = 0.25
DETAIL_LEVELS = ("terse", "normal", "verbose")


def r2r_tokens(sentence: str) -> list[str]:
    """Tokens as the Anderson/EnvDrop tokenizer counts them (words and punctuation marks)."""
    toks: list[str] = []
    for word in (s.strip().lower() for s in _SPLIT.split(sentence.strip()) if s.strip()):
        if all(c in string.punctuation for c in word) and not all(c == "." for c in word):
            toks.extend(word)
        else:
            toks.append(word)
    return toks


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _side(rel_deg: float, ahead: float = 35.0) -> str:
    if abs(rel_deg) <= ahead:
        return "ahead"
    return "right" if rel_deg > 0 else "left"


@dataclass
class _Segment:
    region: tuple[str, int]  # ("room", room index) or ("flight", flight index)
    nodes: list[int] = field(default_factory=list)  # positions in the path
    door_before: int | None = None  # path position of the doorway just before it


@dataclass
class HouseSight:
    """What the clean features show from each viewpoint of a house (computed once per house)."""

    rooms: np.ndarray  # (n, 15) bool
    door: np.ndarray  # (n,) bool
    stairs: np.ndarray  # (n,) bool
    object_weight: np.ndarray  # (n, n_objects)

    @classmethod
    def from_features(cls, features: np.ndarray, object_weight: np.ndarray) -> HouseSight:
        """Summarises (n, 36, D) clean features."""
        return cls(
            rooms=visible_room_types(features),
            door=features[:, :, DIM["door"]].max(axis=1) >= VISIBLE_THRESHOLD,
            stairs=features[:, :, DIM["stairs"]].max(axis=1) >= VISIBLE_THRESHOLD,
            object_weight=object_weight,
        )


class _Writer:
    """Realises the events of one path as one instruction."""

    def __init__(self, rng: np.random.Generator, detail: str) -> None:
        self.rng = rng
        self.detail = detail

    def pick(self, options) -> str:
        return options[int(self.rng.integers(len(options)))]

    def chance(self, p: float) -> bool:
        return bool(self.rng.random() < p)

    def room(self, room_type: str) -> str:
        words = ROOM_WORDS[room_type]
        return words[0] if len(words) == 1 or self.chance(0.7) else self.pick(words[1:])

    def obj(self, object_type: str) -> str:
        words = OBJECT_WORDS[object_type]
        return words[0] if len(words) == 1 or self.chance(0.7) else self.pick(words[1:])


def _turn_phrase(w: _Writer, side: str, slight: bool) -> str:
    if slight and w.chance(0.5):
        return w.pick([f"bear {side}", f"veer {side}", f"turn slightly {side}"])
    return w.pick([f"turn {side}", f"make a {side}", f"take a {side}", f"go {side}", f"turn to your {side}"])


class PathDescriber:
    """Builds the events of one path of a house and writes instructions from them."""

    def __init__(self, house: House, sight: HouseSight, path: list[int], heading: float) -> None:
        self.house = house
        self.sight = sight
        self.path = path
        self.heading = heading
        pos = house.positions[path]
        self.pos = pos
        d = pos[1:] - pos[:-1]
        self.edge_heading = np.degrees(np.arctan2(d[:, 0], d[:, 1]))  # per edge, world
        self.turns = (
            [0.0]
            + [_wrap_deg(self.edge_heading[i] - self.edge_heading[i - 1]) for i in range(1, len(path) - 1)]
            + [0.0]
        )
        self.segments, self.end_door, self.start_door = self._segments()
        self._sight_cache: dict[int, list[tuple[int, float, str]]] = {}

    # -- analysis ------------------------------------------------------------------------------

    def _region(self, i: int) -> tuple[str, int] | None:
        v = self.path[i]
        k = self.house.kind[v]
        if k == KIND_DOOR:
            return None
        if k == KIND_FLIGHT:
            return ("flight", int(self.house.flight[v]))
        return ("room", int(self.house.room[v]))

    def _segments(self) -> tuple[list[_Segment], int | None, bool]:
        segs: list[_Segment] = []
        pending: int | None = None
        for i in range(len(self.path)):
            r = self._region(i)
            if r is None:
                pending = i
                continue
            if segs and segs[-1].region == r:
                segs[-1].nodes.append(i)
            else:
                segs.append(_Segment(r, [i], pending))
            pending = None
        start_door = self.house.kind[self.path[0]] == KIND_DOOR
        return segs, pending, bool(start_door)

    def room_type(self, seg: _Segment) -> str:
        return self.house.rooms[seg.region[1]].type if seg.region[0] == "room" else "staircase"

    def room_visible(self, seg: _Segment) -> bool:
        """Whether the segment's room type shows in a view of one of its viewpoints (or doors)."""
        t = ROOM_TYPES.index(self.room_type(seg))
        idx = list(seg.nodes) + ([seg.door_before] if seg.door_before is not None else [])
        return bool(self.sight.rooms[[self.path[i] for i in idx], t].any())

    def door_seen(self, seg: _Segment) -> bool:
        """Whether a door shows from the viewpoints just before or at the start of a segment."""
        first = seg.nodes[0] if seg.door_before is None else seg.door_before
        idx = [i for i in (first - 1, first) if i >= 0]
        return bool(self.sight.door[[self.path[i] for i in idx]].any())

    def walk_heading(self, i: int) -> float:
        return float(self.edge_heading[min(i, len(self.path) - 2)])

    def _sightings(self, i: int) -> list[tuple[int, float, str]]:
        """(object index, distance, side) of the usable landmarks seen from path position i."""
        if i not in self._sight_cache:
            v = self.path[i]
            objs = np.nonzero(self.sight.object_weight[v] >= LANDMARK_WEIGHT)[0]
            out = []
            if len(objs):
                xy = np.array([(self.house.objects[int(o)].x, self.house.objects[int(o)].y) for o in objs])
                local = xy - self.house.local_xy[v]
                dist = np.hypot(local[:, 0], local[:, 1])
                # A local heading h is the world heading h + rotation.
                heading = np.degrees(np.arctan2(local[:, 0], local[:, 1]) + self.house.rotation)
                for o, d, h in zip(objs, dist, heading):
                    out.append((int(o), float(d), _side(_wrap_deg(float(h) - self.walk_heading(i)))))
            self._sight_cache[i] = out
        return self._sight_cache[i]

    def landmarks(self, positions: list[int], max_dist: float = 4.0) -> list[tuple[int, int, str]]:
        """(object index, path position, side) of usable landmarks seen from these positions,
        nearest first."""
        found: dict[int, tuple[float, int, str]] = {}
        for i in positions:
            for o, dist, side in self._sightings(i):
                if dist > max_dist:
                    continue
                if o not in found or dist < found[o][0]:
                    found[o] = (dist, i, side)
        order = sorted(found, key=lambda o: (found[o][0], o))
        # Two instances of one type near the path would make "the plant" ambiguous: keep the nearest.
        seen_types: set[str] = set()
        out = []
        for o in order:
            t = self.house.objects[o].type
            if t in seen_types:
                continue
            seen_types.add(t)
            out.append((o, found[o][1], found[o][2]))
        return out

    def entry_turn(self, seg: _Segment) -> float:
        """Largest turn made just before entering the segment (deg, right positive)."""
        b = seg.nodes[0] if seg.door_before is None else seg.door_before
        cands = [i for i in (b - 2, b - 1, b) if 1 <= i <= len(self.path) - 2]
        if not cands:
            return 0.0
        return max((self.turns[i] for i in cands), key=abs)

    # -- writing -------------------------------------------------------------------------------

    def write(self, rng: np.random.Generator) -> str:
        """One instruction for this path (each call draws a new realisation)."""
        detail = DETAIL_LEVELS[int(rng.choice(3, p=[0.3, 0.5, 0.2]))]
        w = _Writer(rng, detail)
        keep = {"terse": 0.3, "normal": 0.6, "verbose": 1.0}[detail]
        landmark_budget = {
            "terse": int(rng.random() < 0.3),
            "normal": 1,
            "verbose": 2 + int(rng.random() < 0.3),
        }[detail]
        clauses: list[str] = []
        used_objects: set[int] = set()
        segs = self.segments
        last = len(self.path) - 1

        stop_clause, stop_obj = self._stop(w)
        if stop_obj is not None:
            used_objects.add(stop_obj)

        # Start orientation relative to the agent's initial heading.
        rel0 = _wrap_deg(self.edge_heading[0] - math.degrees(self.heading))
        side0 = "behind" if abs(rel0) > 140 else _side(rel0, 40.0)
        if side0 == "behind":
            clauses.append(
                w.pick(
                    [
                        "turn around",
                        "turn around",
                        "turn to face the opposite direction",
                        "turn all the way around",
                    ]
                )
            )
        elif side0 != "ahead":
            clauses.append(_turn_phrase(w, side0, abs(rel0) < 60))
        elif w.chance(0.4 * keep + 0.1):
            clauses.append(
                w.pick(
                    ["walk forward", "go straight ahead", "head straight", "walk straight", "move forward"]
                )
            )
        if self.start_door and w.chance(0.4):
            clauses.append(
                w.pick(["walk through the doorway", "go through the door", "step through the doorway"])
            )

        def pass_clauses(seg: _Segment, budget_left: int) -> list[str]:
            if budget_left <= 0 or not w.chance(0.5 + 0.5 * keep):
                return []
            out: list[str] = []
            for o, _node, side in self.landmarks([i for i in seg.nodes if i < last]):
                if o in used_objects or len(out) >= min(budget_left, 2):
                    continue
                used_objects.add(o)
                name = w.obj(self.house.objects[o].type)
                if side == "ahead":
                    out.append(
                        w.pick(
                            [f"walk towards the {name}", f"head towards the {name}", f"go towards the {name}"]
                        )
                    )
                elif w.chance(0.5):
                    out.append(
                        w.pick(
                            [
                                f"pass the {name} on your {side}",
                                f"walk past the {name} on your {side}",
                                f"keep the {name} on your {side}",
                            ]
                        )
                    )
                else:
                    out.append(
                        w.pick(
                            [
                                f"walk past the {name}",
                                f"go past the {name}",
                                f"pass the {name}",
                                f"walk by the {name}",
                            ]
                        )
                    )
            return out

        def inner_turns(seg: _Segment) -> list[str]:
            out = []
            for i in seg.nodes[1:]:
                if 1 <= i < last and abs(self.turns[i]) >= 55 and w.chance(0.3 + 0.6 * keep):
                    side = "right" if self.turns[i] > 0 else "left"
                    marks = [m for m in self.landmarks([i], 2.0) if m[0] not in used_objects]
                    if marks and w.chance(0.5):
                        used_objects.add(marks[0][0])
                        out.append(
                            f"{_turn_phrase(w, side, False)} at the {w.obj(self.house.objects[marks[0][0]].type)}"
                        )
                    else:
                        out.append(_turn_phrase(w, side, abs(self.turns[i]) < 70))
            return out

        budget = landmark_budget
        for s, seg in enumerate(segs):
            first, final = s == 0, s == len(segs) - 1
            rtype = self.room_type(seg)
            named = self.room_visible(seg)
            if seg.region[0] == "flight":
                before = self.path[max(seg.nodes[0] - 1, 0)]
                after = self.path[min(seg.nodes[-1] + 1, last)]
                up = self.house.level[after] >= self.house.level[before]
                clauses.append(
                    w.pick(
                        [
                            "go up the stairs",
                            "walk up the stairs",
                            "climb the stairs",
                            "head upstairs",
                            "take the stairs up",
                            "walk up the steps",
                        ]
                        if up
                        else [
                            "go down the stairs",
                            "walk down the stairs",
                            "head downstairs",
                            "take the stairs down",
                            "walk down the steps",
                        ]
                    )
                )
                continue
            if first and (len(segs) > 1 or self.end_door is not None):
                before_exit = pass_clauses(seg, budget) if w.chance(0.6) else []
                budget -= len(before_exit)
                clauses += before_exit
                climbs_next = len(segs) > 1 and segs[1].region[0] == "flight"
                if rtype == "staircase":
                    if not climbs_next and self.sight.stairs[self.path[seg.nodes[0]]] and w.chance(keep):
                        clauses.append(w.pick(["walk away from the stairs", "leave the stairs behind you"]))
                elif named and w.chance(0.55 + 0.45 * keep):
                    r = w.room(rtype)
                    if rtype == "hallway" and len(seg.nodes) > 1:
                        clauses.append(
                            w.pick([f"walk down the {r}", f"go down the {r}", f"walk along the {r}"])
                        )
                    else:
                        clauses.append(
                            w.pick(
                                [
                                    f"exit the {r}",
                                    f"leave the {r}",
                                    f"walk out of the {r}",
                                    f"go out of the {r}",
                                    f"head out of the {r}",
                                ]
                            )
                        )
                clauses += inner_turns(seg)
                if not before_exit:
                    p = pass_clauses(seg, budget)
                    budget -= len(p)
                    clauses += p
                continue
            if first:
                # The whole path stays in one room.
                if named:
                    r = w.room(rtype)
                    clauses.append(
                        w.pick(
                            [
                                f"walk across the {r}",
                                f"walk to the other side of the {r}",
                                f"go straight through the {r}",
                            ]
                        )
                    )
                clauses += inner_turns(seg)
                p = pass_clauses(seg, budget)
                budget -= len(p)
                clauses += p
                continue
            turn = self.entry_turn(seg)
            side = "right" if turn > 0 else "left"
            turning = abs(turn) >= TURN_DEG
            if rtype == "staircase":
                after_flight = segs[s - 1].region[0] == "flight"
                if after_flight:
                    # Arrived by the stairs: say what to do at their top (or bottom).
                    if turning and not final:
                        up = (
                            self.house.level[self.path[seg.nodes[0]]]
                            > self.house.level[self.path[seg.nodes[0] - 1]]
                        )
                        where = "top" if up else "bottom"
                        clauses.append(f"at the {where} of the stairs, {_turn_phrase(w, side, False)}")
                else:
                    target = (
                        "the stairs"
                        if self.sight.stairs[[self.path[i] for i in seg.nodes]].any()
                        else "the landing"
                        if named
                        else ""
                    )
                    if target and (final or w.chance(keep)):
                        if turning:
                            clauses.append(f"{_turn_phrase(w, side, False)} towards {target}")
                        else:
                            clauses.append(
                                w.pick([f"walk to {target}", f"head towards {target}", f"go to {target}"])
                            )
            elif final:
                if named:
                    r = w.room(rtype)
                    marks = [
                        m
                        for m in self.landmarks(seg.nodes)
                        if m[0] not in used_objects
                        and self.house.objects[m[0]].room == seg.region[1]
                        and not self.house.objects[m[0]].distractor
                    ]
                    if marks and w.chance(0.2):
                        used_objects.add(marks[0][0])
                        r = f"room with the {w.obj(self.house.objects[marks[0][0]].type)}"
                    if turning and w.chance(0.8):
                        clauses.append(
                            w.pick(
                                [
                                    f"turn {side} into the {r}",
                                    f"take a {side} into the {r}",
                                    f"make a {side} into the {r}",
                                    f"turn {side} and enter the {r}",
                                    f"go {side} into the {r}",
                                ]
                            )
                        )
                    else:
                        clauses.append(
                            w.pick(
                                [
                                    f"enter the {r}",
                                    f"go into the {r}",
                                    f"walk into the {r}",
                                    f"head into the {r}",
                                    f"step into the {r}",
                                ]
                            )
                        )
                elif turning:
                    clauses.append(
                        w.pick(
                            [f"turn {side} into the next room"]
                            + ([f"take a {side} through the door"] if self.door_seen(seg) else [])
                        )
                    )
                else:
                    clauses.append(
                        w.pick(
                            ["enter the next room"]
                            + (
                                ["go through the door", "walk through the doorway"]
                                if self.door_seen(seg)
                                else []
                            )
                        )
                    )
            else:
                if named and w.chance(0.5 + 0.5 * keep):
                    r = w.room(rtype)
                    if rtype == "hallway":
                        body = w.pick(
                            [
                                f"walk down the {r}",
                                f"go down the {r}",
                                f"continue down the {r}",
                                f"walk along the {r}",
                            ]
                        )
                        clauses.append(
                            f"{_turn_phrase(w, side, False)} and {body}"
                            if turning and w.chance(0.6)
                            else (f"turn {side} into the {r}" if turning else body)
                        )
                    elif turning and w.chance(0.7):
                        clauses.append(w.pick([f"turn {side} into the {r}", f"take a {side} into the {r}"]))
                        if w.chance(0.5):
                            clauses.append(
                                w.pick([f"walk through the {r}", f"cross the {r}", "walk through it"])
                            )
                    else:
                        clauses.append(
                            w.pick(
                                [
                                    f"walk through the {r}",
                                    f"go through the {r}",
                                    f"walk across the {r}",
                                    f"continue through the {r}",
                                    f"pass through the {r}",
                                ]
                            )
                        )
                elif turning and w.chance(0.3 + 0.7 * keep):
                    clauses.append(_turn_phrase(w, side, False))
            clauses += inner_turns(seg)
            p = pass_clauses(seg, budget if not final else min(budget, 1))
            budget -= len(p)
            clauses += p
        return self._join(w, clauses, stop_clause)

    def _stop(self, w: _Writer) -> tuple[str, int | None]:
        """The stop clause and the object it names (if any)."""
        goal = self.path[-1]
        kind = self.house.kind[goal]
        marks = self.landmarks([len(self.path) - 1], max_dist=2.5)
        if marks and (kind not in (KIND_DOOR, KIND_FOOT, KIND_LANDING) or w.chance(0.4)) and w.chance(0.8):
            o, _, side = marks[0]
            name = w.obj(self.house.objects[o].type)
            if side == "ahead" and w.chance(0.6):
                return w.pick(
                    [
                        f"stop in front of the {name}",
                        f"wait in front of the {name}",
                        f"stop when you reach the {name}",
                    ]
                ), o
            return w.pick(
                [
                    f"stop next to the {name}",
                    f"wait by the {name}",
                    f"stop beside the {name}",
                    f"stop near the {name}",
                    f"wait next to the {name}",
                    f"stop by the {name}",
                ]
            ), o
        if kind == KIND_DOOR:
            door = self.house.doors[int(self.house.door[goal])]
            prev_rooms = set(self.house.node_room_ids(self.path[-2]))
            ahead = [r for r in door.rooms if r not in prev_rooms] or list(door.rooms)
            named = [r for r in ahead if self.sight.rooms[goal, ROOM_TYPES.index(self.house.rooms[r].type)]]
            if named:
                rtype = self.house.rooms[named[0]].type
                r = w.room(rtype)
                return w.pick(
                    [
                        f"wait in the doorway of the {r}",
                        f"stop in the doorway of the {r}",
                        f"stop at the entrance to the {r}",
                        f"wait at the door of the {r}",
                    ]
                ), None
            return w.pick(["wait in the doorway", "stop in the doorway"]), None
        if kind == KIND_LANDING and self.sight.stairs[goal]:
            return w.pick(
                [
                    "stop at the top of the stairs",
                    "wait at the top of the stairs",
                    "stop on the landing at the top of the stairs",
                ]
            ), None
        if kind == KIND_FOOT and self.sight.stairs[goal]:
            return w.pick(
                [
                    "stop at the bottom of the stairs",
                    "wait at the foot of the stairs",
                    "stop in front of the stairs",
                ]
            ), None
        if kind == KIND_FLIGHT:
            return w.pick(
                ["stop on the stairs", "wait halfway up the stairs", "stop partway up the stairs"]
            ), None
        room = self.house.rooms[int(self.house.room[goal])]
        if self.sight.rooms[goal, ROOM_TYPES.index(room.type)]:
            r = w.room(room.type)
            first_inside = len(self.segments) > 1 and self.segments[-1].nodes[0] == len(self.path) - 1
            if first_inside and w.chance(0.6):
                return w.pick(
                    [f"stop just inside the {r}", f"wait just inside the {r}", f"stop once you enter the {r}"]
                ), None
            return w.pick(
                [
                    f"stop in the {r}",
                    f"wait in the {r}",
                    f"stop inside the {r}",
                    f"wait in the middle of the {r}",
                    f"stop once you are in the {r}",
                ]
            ), None
        return w.pick(["stop there", "wait there", "stop"]), None

    def _join(self, w: _Writer, clauses: list[str], stop_clause: str) -> str:
        sentences: list[list[str]] = []
        for c in clauses:
            if sentences and len(sentences[-1]) < 3 and w.chance(0.5):
                sentences[-1].append(c)
            else:
                sentences.append([c])
        if sentences and w.chance(0.2) and len(sentences[-1]) < 3:
            sentences[-1].append(stop_clause)
        else:
            sentences.append([stop_clause])
        out = []
        for parts in sentences:
            if len(parts) == 1:
                text = parts[0]
            else:
                head = parts[:-1]
                link = w.pick([" and ", ", then ", " and then ", ", and "]) if w.chance(0.8) else ", "
                text = ", ".join(head) + link + parts[-1]
            out.append(text[0].upper() + text[1:] + ".")
        return " ".join(out)


def describe_path(
    house: House, sight: HouseSight, path: list[int], heading: float, count: int, rng: np.random.Generator
) -> list[str]:
    """`count` different instructions for one path (retrying a few times to avoid repeats)."""
    describer = PathDescriber(house, sight, path, heading)
    out: list[str] = []
    for _ in range(count):
        text = describer.write(rng)
        for _retry in range(4):
            if text not in out:
                break
            text = describer.write(rng)
        out.append(text)
    return out


def mentions(text: str) -> dict[str, set[str]]:
    """Canonical room types, object types and the words "stairs"/"door" an instruction names.

    Rooms are matched first and blanked out, so "living room" never also counts as anything
    else. Used by tests and by anyone checking groundability.
    """
    low = " " + text.lower() + " "
    found: dict[str, set[str]] = {"rooms": set(), "objects": set(), "stairs": set(), "door": set()}
    for canon in ROOM_TYPES:
        for word in sorted(ROOM_WORDS[canon], key=len, reverse=True):
            pattern = re.compile(rf"\b{re.escape(word)}\b")
            if pattern.search(low):
                found["rooms"].add(canon)
                low = pattern.sub(" ", low)
    for canon in OBJECT_TYPES:
        for word in sorted(OBJECT_WORDS[canon], key=len, reverse=True):
            pattern = re.compile(rf"\b{re.escape(word)}\b")
            if pattern.search(low):
                found["objects"].add(canon)
                low = pattern.sub(" ", low)
    if re.search(r"\b(stairs|steps|upstairs|downstairs)\b", low):
        found["stairs"].add("stairs")
    if re.search(r"\b(door|doorway|entrance)\b", low):
        found["door"].add("door")
    return found
