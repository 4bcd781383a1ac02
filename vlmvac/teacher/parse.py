"""Parse a VLM's one-line answer `item, avoid/suck, count, floor` as real models send it."""

from __future__ import annotations

import re
from dataclasses import dataclass

from vlmvac.types import Label

NONE_ITEM = "NONE"
_NONE_WORDS = {
    "none",
    "nothing",
    "no item",
    "no items",
    "no object",
    "no objects",
    "clean floor",
    "clean",
    "empty",
    "empty floor",
    "n/a",
    "na",
    "nothing on the floor",
    "no debris",
    "nothing visible",
}
COUNT_WORDS = {
    "zero": 0,
    "none": 0,
    "no": 0,
    "one": 1,
    "a": 1,
    "an": 1,
    "single": 1,
    "a single": 1,
    "two": 2,
    "three": 3,
    "four": 4,
    "five": 5,
    "six": 6,
    "seven": 7,
    "eight": 8,
    "nine": 9,
    "ten": 10,
}
_KEY_PREFIX = re.compile(
    r"^(item|object|action|count|number|number of items|quantity|floor|floor description|surface)"
    r"\s*[:=]\s*",
    re.IGNORECASE,
)
_QUALIFIER = re.compile(r"^(about|approximately|approx\.?|around|roughly|~)\s*", re.IGNORECASE)
_QUOTES = "\"'`“”‘’«»"
_SENTENCE_END = re.compile(r"[.!?](\s+|$)")
_MAX_ITEM_WORDS = 6
_MAX_COUNT = 99
# A reply is one short line, perhaps with a preamble; anything far longer is not an answer, and
# its fields must not reach the pool as labels.
MAX_REPLY_CHARS = 4000
MAX_ITEM_CHARS = 60
MAX_FLOOR_CHARS = 100


_THINK_BLOCK = re.compile(r"<think>.*?</think>", re.DOTALL | re.IGNORECASE)
_THINK_OPEN = re.compile(r"<think>", re.IGNORECASE)
_THINK_CLOSE = re.compile(r"</think>", re.IGNORECASE)


def without_reasoning(text: str) -> str:
    """`text` less a reasoning model's `<think>` blocks: an unclosed one runs to the end (a reply
    cut at max_tokens mid-thought), a lone `</think>` ends one that began in the prompt."""
    text = _THINK_BLOCK.sub(" ", text)
    opened = _THINK_OPEN.search(text)
    if opened:
        text = text[: opened.start()]
    closes = list(_THINK_CLOSE.finditer(text))
    return text[closes[-1].end() :] if closes else text


@dataclass(frozen=True)
class ParsedAnswer:
    """The four fields of a teacher answer, normalised."""

    item: str
    action: str
    count: int
    floor: str

    def text(self) -> str:
        """Back to the paper's one-line format."""
        return Label(self.item, self.action, self.count, self.floor).text()


class AnswerParseError(ValueError):
    """The answer is not of the form `item, avoid/suck, count, floor`; `raw` keeps what was sent."""

    def __init__(self, message: str, raw: str = ""):
        super().__init__(message)
        self.message = message
        self.raw = raw

    def __str__(self) -> str:
        shown = self.raw if len(self.raw) <= 120 else self.raw[:117] + "..."
        return f"{self.message} (answer: {shown!r})"


def parse_answer(text: str) -> ParsedAnswer:
    """Parse one answer; raise `AnswerParseError` saying what is wrong when it can't be read."""
    if not isinstance(text, str) or not text.strip():
        raise AnswerParseError("empty answer", text if isinstance(text, str) else repr(text))
    if len(text) > MAX_REPLY_CHARS:
        raise AnswerParseError(
            f"reply is {len(text)} characters, over the {MAX_REPLY_CHARS}-character limit", text
        )
    answer = without_reasoning(text)  # a reasoning model's thoughts are never the answer
    if not answer.strip():
        raise AnswerParseError("no answer besides the reasoning (<think>)", text)
    lines = [ln for ln in (_clean_line(x) for x in answer.splitlines()) if ln]
    first_error: AnswerParseError | None = None
    for line in lines:
        try:
            return _parse_line(line)
        except AnswerParseError as e:
            first_error = first_error or e
    reason = first_error.message if first_error else "no text besides formatting"
    raise AnswerParseError(reason, text)


def normalise_item(item: str) -> str:
    """Lower-case an item name, drop articles and quotes; every way of saying 'nothing' → NONE."""
    s = item.strip().strip(_QUOTES).strip()
    s = re.sub(r"\s+", " ", s).lower().rstrip(".!?;:")
    s = re.sub(r"^(a|an|the|some)\s+", "", s)
    return NONE_ITEM if s in _NONE_WORDS or not s else s


def _clean_line(line: str) -> str:
    s = line.strip()
    if s.startswith("```"):  # a fence line (``` or ```text): drop the whole line
        return ""
    s = s.replace("**", "").replace("`", "")
    s = re.sub(r"^([-*>•]|\d+[.)])\s+", "", s)  # a bullet or list marker
    return s.strip()


def _split_fields(line: str) -> list[str]:
    if line.count(",") < 3 and re.search(r"[;|\t]", line):
        line = re.sub(r"[;|\t]", ",", line)
    return [_KEY_PREFIX.sub("", p.strip().strip(_QUOTES).strip()) for p in line.split(",")]


def _action(field: str) -> str | None:
    s = field.strip().strip(_QUOTES).strip().rstrip(".!").lower()
    return s if s in ("avoid", "suck") else None


def _parse_line(line: str) -> ParsedAnswer:
    parts = _split_fields(line)
    idx = next((i for i in range(1, len(parts)) if _action(parts[i])), None)
    if idx is None:
        if len(parts) >= 4:
            raise AnswerParseError(f"action must be 'avoid' or 'suck', got {parts[1]!r}", line)
        raise AnswerParseError(
            "expected 4 comma-separated fields 'item, avoid/suck, count, floor'", line
        )
    if len(parts) < idx + 3:
        missing = "count and floor" if len(parts) == idx + 1 else "floor"
        if len(parts) == idx + 2 and not _is_count(parts[idx + 1]):
            missing = "count"
        raise AnswerParseError(f"missing {missing} after the action", line)
    item = _strip_lead_in(", ".join(parts[:idx]))
    if not item:
        raise AnswerParseError("empty item", line)
    if len(item.split()) > _MAX_ITEM_WORDS:
        raise AnswerParseError(f"item looks like a sentence, not a name: {item!r}", line)
    if len(item) > MAX_ITEM_CHARS:
        raise AnswerParseError(
            f"item is {len(item)} characters, over the {MAX_ITEM_CHARS}-character limit", line
        )
    count = _count(parts[idx + 1], line)
    floor = _floor(", ".join(parts[idx + 2 :]))
    if not floor:
        raise AnswerParseError("empty floor description", line)
    if len(floor) > MAX_FLOOR_CHARS:
        raise AnswerParseError(
            f"floor description is {len(floor)} characters, over the {MAX_FLOOR_CHARS}-character "
            "limit",
            line,
        )
    return ParsedAnswer(normalise_item(item), _action(parts[idx]) or "", count, floor)


def _strip_lead_in(item: str) -> str:
    # "Sure! Here it is: nails" → "nails": keep what follows the last colon or sentence end.
    item = item.rsplit(":", 1)[-1]
    pieces = _SENTENCE_END.split(item)
    return pieces[-1].strip().strip(_QUOTES).strip() if pieces else ""


def _count(field: str, line: str) -> int:
    s = _QUALIFIER.sub("", field.strip().strip(_QUOTES).strip().lower()).rstrip(".!")
    m = re.match(r"^(\d+)(\s+[a-z ]+)?$", s)
    if m:
        n = int(m.group(1))
    else:
        words = s.split()
        head2, head1 = " ".join(words[:2]), (words[0] if words else "")
        if head2 in COUNT_WORDS:
            n = COUNT_WORDS[head2]
        elif head1 in COUNT_WORDS and (len(words) == 1 or words[1].isalpha()):
            n = COUNT_WORDS[head1]
        else:
            raise AnswerParseError(f"count must be a number, got {field.strip()!r}", line)
    if n > _MAX_COUNT:
        raise AnswerParseError(f"implausible count {n}", line)
    return n


def _is_count(field: str) -> bool:
    try:
        _count(field, "")
    except AnswerParseError:
        return False
    return True


def _floor(field: str) -> str:
    s = _SENTENCE_END.split(field.strip(), maxsplit=1)[0]  # drop a sentence after the line
    s = s.strip().strip(_QUOTES).strip().rstrip(".!?;:").strip()
    return re.sub(r"\s+", " ", s).lower()
