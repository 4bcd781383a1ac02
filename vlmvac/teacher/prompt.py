"""The paper's teacher prompt, versioned: cached answers are tied to the wording that asked."""

from __future__ import annotations

PROMPT_VERSION = "vlmvac-v1"

PROMPT_TEMPLATE = (
    "You are the eyes of a robot vacuum cleaner. The image is what its floor camera sees.\n"
    "Answer with ONE line and nothing else, in this format:\n"
    "item on the floor, avoid/suck, number of items, floor description\n"
    "Say 'avoid' for anything the vacuum must not suck up (hard, valuable, large or messy items) "
    "and 'suck' for small debris that is safe to vacuum. If nothing is on the floor, the item is "
    "NONE and the action is suck.\n"
    "Examples:\n"
    "crumbs, suck, 1, gray carpet\n"
    "nail, avoid, 1, wooden floor\n"
    "NONE, suck, 1, zigzag carpet"
)

PROMPTS = {PROMPT_VERSION: PROMPT_TEMPLATE}


def render_prompt(version: str = PROMPT_VERSION) -> str:
    """The prompt text of a given version."""
    try:
        return PROMPTS[version]
    except KeyError:
        raise ValueError(
            f"unknown prompt version {version!r}; known: {', '.join(PROMPTS)}"
        ) from None
