"""A simulated VLM that answers from a world frame's ground truth, with a real VLM's
wording variety and occasional mistakes, and the errors of a `TeacherProfile` on top (the oracle
profile adds none); deterministic per (seed, frame_id). The grounder is in `simulated_ground`."""

from __future__ import annotations

import functools
import hashlib
import json
import random

import numpy as np

from vlmvac.config import DEFAULT_WORLD
from vlmvac.sources.world import WORLDS
from vlmvac.teacher import profile as prof
from vlmvac.teacher.base import TeacherReply
from vlmvac.teacher.parse import NONE_ITEM, normalise_item
from vlmvac.teacher.profile import TeacherProfile, make_profile
from vlmvac.teacher.prompt import PROMPT_VERSION
from vlmvac.types import Frame, Label


def _canonical_map(*synonyms: dict[str, tuple[str, ...]]) -> dict[str, str]:
    """Every normalised name to its canonical item; a name may never mean two items."""
    out: dict[str, str] = {}
    for table in synonyms:
        for c, names in table.items():
            for s in names:
                key = normalise_item(s)
                if out.setdefault(key, c) != c:
                    raise ValueError(f"{s!r} names both {out[key]!r} and {c!r}")
    return out


@functools.cache
def _canonical(worlds: tuple[str, ...]) -> dict[str, str]:
    """Every registered world's item names, normalised, to their canonical item."""
    return _canonical_map(*(WORLDS[w].item_names for w in worlds))


_NUMBER_WORDS = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")
_GARBAGE = (
    "I'm sorry, I can't determine what is on the floor in this image.",
    "The floor appears to be {floor} with {item} on it.",
    "{item} {action} {count} {floor}",
    "{item}, {count}, {floor}",
    "Item: {item}\nThe robot should probably be careful here.",
)


def canonical_item(name: str) -> str | None:
    """The world's canonical item for a name a VLM used (a synonym), or None when unknown."""
    key, known = normalise_item(name), _canonical(tuple(WORLDS))  # a world registered later too
    if key in known:
        return known[key]
    return known.get(key[:-1]) if key.endswith("s") else known.get(key + "s")


def canonical_floor(description: str) -> str | None:
    """The world's floor for a description a VLM used, or None when unknown."""
    key = description.strip().lower()
    tables = (w.floor_names.items() for w in WORLDS.values())
    return next((f for table in tables for f, said in table if key in said), None)


def seeded_rng(seed: int, *parts: str) -> random.Random:
    """A Random seeded by a stable hash of (seed, *parts): the same draws for the same frame."""
    digest = hashlib.sha256("\x1f".join([str(seed), *parts]).encode()).digest()
    return random.Random(int.from_bytes(digest[:8], "little"))


def error_group(truth: Label) -> str:
    """What a systematic error is tied to: the true item and the floor it lies on."""
    return f"{truth.item}\x1f{truth.floor}"


def truth_of(frame: Frame, who: str) -> Label:
    """The frame's ground truth; a clear error naming `who` on a frame without one."""
    if frame.truth is None:
        raise ValueError(
            f"{who} needs world frames with ground truth; frame {frame.frame_id!r} has none "
            "(use the openai teacher / owlvit grounder for real frames)"
        )
    return frame.truth


def _styled(rng: random.Random, item: str, action: str, count: int, floor: str) -> str:
    """The answer line, sometimes formatted sloppily in the ways real models do (all parseable)."""
    style = rng.random()
    if style < 0.6:
        return f"{item}, {action}, {count}, {floor}"
    variants = (
        lambda: f"{item[:1].upper()}{item[1:]}, {action}, {count}, {floor}.",
        lambda: f"{item}, {action}, {count} item{'s' if count != 1 else ''}, {floor}",
        lambda: f"{item}, {action}, {_NUMBER_WORDS[count] if count < 10 else count}, {floor}",
        lambda: f"```\n{item}, {action}, {count}, {floor}\n```",
        lambda: f"Answer: {item}, {action}, {count}, {floor}",
        lambda: f"{item}, {action.upper()}, {count}, {floor}",
        lambda: f"  {item} ,  {action} , {count} , {floor}  ",
        lambda: f'"{item}, {action}, {count}, {floor}"',
        lambda: f"Sure! Here it is: {item}, {action}, {count}, {floor}.",
    )
    return rng.choice(variants)()


def resolve_profile(profile: TeacherProfile | str, scale: float) -> TeacherProfile:
    """A profile by name or as given, with every rate times `scale`."""
    if isinstance(profile, str):
        return make_profile(profile, scale)
    return profile.scaled(scale) if scale != 1.0 else profile


# Free-form nouns a VLM uses instead of a name, per category; the simulated grounder takes a
# description holding one of the truth's nouns as naming it (an open-vocabulary query).
_METAL = ("metal object", "metal piece", "bit of metal")
_PLASTIC = ("plastic piece", "plastic object", "toy piece")
_DEBRIS = ("specks", "particles", "bits of debris")
NOUNS: dict[str, tuple[str, ...]] = {
    **{c: _METAL for c in ("ring", "nails", "paperclip", "safety pin", "thumbtack", "earring")},
    **{c: _PLASTIC for c in ("lego", "puzzle piece", "USB drive", "earbud")},
    **{
        c: _DEBRIS
        for c in ("crumbs", "sprinkles", "dust", "rice", "coffee grounds", "glitter", "sand")
    },
    "cereal": ("round bits", *_DEBRIS),
    "hair": ("strands", "fibres"),
    "pet feces": ("brown blob", "dark lump"),
    "pet vomit": ("wet blob", "messy patch"),
    "liquid spill": ("wet patch", "shiny patch"),
    "glass shards": ("sharp fragments", "broken pieces"),
    "socks": ("piece of fabric", "soft item"),
    "towel": ("piece of fabric", "soft item"),
    "chair leg": ("wooden post", "furniture part"),
    "shoe": ("footwear", "large object"),
    "phone": ("dark rectangle", "device"),
    "book": ("flat rectangle", "large object"),
    "toy ball": ("round object", "ball-shaped object"),
    "glass bead": ("round object", "small bead"),
    "pill": ("round object", "small tablet"),
}
_SIZE_WORDS = {"small": ("small", "tiny"), "large": ("large", "big")}
_KIND_WORDS = {
    "carpet": ("carpet", "carpeted floor", "rug"),
    "wood": ("wood floor", "wooden surface", "laminate"),
    "tile": ("tiled floor", "tile floor", "hard floor"),
    "rug": ("rug", "area rug", "mat"),
    "floor": ("floor",),
}
_PATTERN_WORDS = ("patterned", "striped", "geometric", "busy patterned")


def describes(text: str, category: str) -> bool:
    """Whether a free-form description names one of `category`'s nouns."""
    t = normalise_item(text)
    return any(n in t for n in NOUNS.get(category, ()))


class SimulatedVLM:
    """Answers like a VLM from `frame.truth`; wrong with p=error_rate, unparseable with p/5, and
    the errors of its `TeacherProfile` on top (none for `oracle`, the default here)."""

    name = "simulated"
    prompt_version = PROMPT_VERSION
    needs_truth = True
    default_grounder = "simulated"
    has_profile = True  # --teacher-profile and --teacher-error-scale shape its answers
    audit_share = 1.0  # free to ask: every confident frame is also scored against it

    def __init__(
        self,
        seed: int = 0,
        error_rate: float = 0.03,
        world: str = "paper",
        profile: TeacherProfile | str = "oracle",
        error_scale: float = 1.0,
    ):
        if not 0.0 <= error_rate <= 0.8:
            raise ValueError(f"error_rate must be in [0, 0.8], got {error_rate}")
        WORLDS[world]  # an unknown name is a ValueError naming the registered ones
        self.seed = seed
        self.error_rate = error_rate
        self.world = world
        self.profile = resolve_profile(profile, error_scale)
        self.error_scale = error_scale

    @property
    def model(self) -> str:
        """The model name replies carry (and the reply cache keys on): profile, scale, knobs."""
        if self.profile.is_oracle:
            return "simulated-vlm"
        p = self.profile
        return f"simulated-vlm+{p.name}x{self.error_scale:g}-{p.digest()}"

    def __repr__(self) -> str:
        extra = "" if self.world == DEFAULT_WORLD else f", world={self.world!r}"
        if not self.profile.is_oracle:
            extra += f", profile={self.profile.name!r}, error_scale={self.error_scale:g}"
        return f"SimulatedVLM(seed={self.seed}, error_rate={self.error_rate}{extra})"

    def ask(self, frame: Frame) -> TeacherReply:
        """One answer line for a world frame."""
        return TeacherReply(
            self.answer(frame), 0.0, model=self.model, prompt_version=self.prompt_version
        )

    def answer(self, frame: Frame) -> str:
        """The raw text this simulated VLM sends for `frame`."""
        truth = truth_of(frame, "the simulated teacher")
        rng = seeded_rng(self.seed, "vlm", frame.frame_id)
        w = WORLDS[self.world]
        items, floors, actions = w.item_names, w.floor_names, w.action
        item, action, count = truth.item, truth.action, max(int(truth.count), 1)
        floor = truth.floor
        u = rng.random()
        if u < self.error_rate / 5:
            template = rng.choice(_GARBAGE)
            return template.format(item=item, action=action, count=count, floor=floor)
        if u < self.error_rate / 5 + self.error_rate:
            if action == "avoid" and rng.random() < 0.5:
                count = count + 1 if count == 1 or rng.random() < 0.5 else count - 1
            else:
                item = rng.choice([c for c in items if c != item])
                action = actions[item]
        said_item = rng.choice(items.get(item, (item,)))
        said_floor = rng.choice(floors.get(floor, (floor,)))
        if not self.profile.is_oracle:
            fields = self._errors(frame, item, said_item, action, count, said_floor)
            if isinstance(fields, str):
                return fields
            said_item, action, count, said_floor = fields
        # the style draws come last, from the same stream, so an error never changes the format
        return _styled(rng, said_item, action, count, said_floor)

    def _errors(
        self, frame: Frame, item: str, said: str, action: str, count: int, floor_said: str
    ) -> tuple[str, str, int, str] | str:
        """The profile's naming errors on one answer: its fields, or a drifted (unparseable) line.

        Each knob draws from its own stream of (seed, frame, knob), or, for a `consistency`
        share of frames, of (seed, true item and floor, knob): so a knob at 0 changes nothing,
        one knob's draws never move another's, and some errors repeat for one item on one floor.
        """
        p, truth, image = self.profile, frame.truth, frame.image
        w = WORLDS[self.world]
        items, actions = w.item_names, w.action
        fid, seed, group = frame.frame_id, self.seed, error_group(truth)

        def draw(knob: str) -> tuple[float, np.random.Generator]:
            g = prof.tied(seed, fid, knob, group, p.consistency)
            return float(g.random()), g

        def pick(g: np.random.Generator, options):
            return options[int(g.integers(len(options)))]

        busy = prof.is_busy(truth.floor)
        u, g = draw("hallucination")
        rate = min(1.0, p.hallucination + p.hallucination_busy * busy)
        if truth.action == "suck" and item == truth.item and u < rate:
            item = pick(g, [c for c in prof.HALLUCINATED if c in items])
            said, action, count = pick(g, items[item]), "avoid", 1
        u, g = draw("confusion")
        alikes = prof.look_alikes(item, self.world)
        if alikes and u < p.confusion:
            item = pick(g, alikes)
            said, action = pick(g, items.get(item, (item,))), actions.get(item, action)
        u, _ = draw("wrong_action")
        if item in prof.AMBIGUOUS and u < p.wrong_action:
            action = "suck" if action == "avoid" else "avoid"
        u, g = draw("miscount")
        if action == "avoid" and u < p.miscount:
            count = count + 1 if count == 1 or g.random() < 0.5 else count - 1
        u, g = draw("description")
        if item != NONE_ITEM and item in NOUNS and u < p.description:
            said, where = self._describe(g, frame, item)
            if where:
                floor_said = f"{floor_said}, {where}"
        u, g = draw("floor_drift")
        light = prof.lighting(image)
        drift = p.floor_drift + p.floor_drift_pattern * busy
        drift += p.floor_drift_lighting * (light != "even")
        if u < min(1.0, drift):
            floor_said = _drifted_floor(g, image, truth.floor, light, busy)
        u, g = draw("format_drift")
        if u < p.format_drift:
            return _drifted_format(g, said, action, count, floor_said)
        return said, action, count, floor_said

    def _describe(self, g: np.random.Generator, frame: Frame, item: str) -> tuple[str, str]:
        """(a free-form name for `item` from what the frame shows, position words or "")."""
        truth, image = frame.truth, frame.image
        h, w = image.shape[:2]
        boxes = truth.boxes if truth.action == "avoid" and len(truth.boxes) else None
        box = boxes[0] if boxes is not None else np.array([w * 0.3, h * 0.3, w * 0.7, h * 0.7])
        words = []
        size = prof.size_of(item)
        if size and g.random() < 0.7:
            words.append(_SIZE_WORDS[size][int(g.integers(2))])
        if prof.is_translucent(item) and g.random() < 0.6:
            words.append("clear")
        elif prof.finish_of(item) == "shiny" and g.random() < 0.6:
            words.append("shiny")
        if g.random() < 0.6:
            words.append(prof.colour_word(image, box))
        nouns = NOUNS[item]
        words.append(nouns[int(g.integers(len(nouns)))])
        where = prof.position_word(image, box) if boxes is not None and g.random() < 0.5 else ""
        text = " ".join(words)
        if where and len((text + " " + where).split()) <= 6 and g.random() < 0.5:
            return f"{text} {where}", ""
        return text, where


def _drifted_floor(
    g: np.random.Generator, image: np.ndarray, floor: str, light: str, busy: bool
) -> str:
    """Another description of the floor: its kind in colour, lightness or pattern words."""
    kinds = _KIND_WORDS[prof.floor_kind(floor)]
    kind = kinds[int(g.integers(len(kinds)))]
    h, w = image.shape[:2]
    tone = prof.colour_word(image, np.array([w * 0.45, h * 0.45, w * 0.55, h * 0.55]))
    if busy and g.random() < 0.5:
        tone = _PATTERN_WORDS[int(g.integers(len(_PATTERN_WORDS)))]
    elif light != "even" and g.random() < 0.6:
        tone = "dark" if light == "dim" else "light"
    return f"{tone} {kind}"


def _drifted_format(g: np.random.Generator, item: str, action: str, count: int, floor: str) -> str:
    """The answer in a format the prompt did not ask for (none of them parses)."""
    forms = (
        lambda: json.dumps({"item": item, "action": action, "count": count, "floor": floor}),
        lambda: (
            f"There {'is' if count == 1 else 'are'} {count} {item} on the {floor} so the "
            f"robot should {action}"
        ),
        lambda: f"{action}, {item}, {count}, {floor}",
        lambda: f"{item}, {action}, {count}-{count + 1}, {floor}",
        lambda: f"| item | action | count | floor |\n|---|---|---|---|\n| {item} | {action} |",
    )
    return forms[int(g.integers(len(forms)))]()
