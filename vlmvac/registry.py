"""One registry helper for every kind of named component (teachers, students, sources, ...).

A `Registry` maps names to entries (a class, or a factory, or the functions a module names after
them: `of_functions`) and answers an unknown name with one line naming the valid ones. Whatever a
component says about itself (`needs_truth`, `default_grounder`, ...) is read from its class
through `trait`, never from its name.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

from vlmvac.errors import UsageError

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])


class UnknownName(UsageError, KeyError):
    """A name no entry of the registry has; the message names the valid ones."""

    def __str__(self) -> str:
        return str(self.args[0])


def builds(cls: type) -> Callable[[F], F]:
    """Mark a factory with the class it builds, whose attributes then speak for its entry."""

    def mark(factory: F) -> F:
        factory.builds = cls  # type: ignore[attr-defined]
        return factory

    return mark


class Registry(dict[str, T]):
    """The entries of one `kind` by name: `reg["name"]`, `reg.register("name", entry)`, `names()`."""

    def __init__(
        self, kind: str, entries: Mapping[str, T] | Iterable[tuple[str, T]] = (), **named: T
    ):
        super().__init__(entries, **named)
        self.kind = kind

    def __missing__(self, name: str) -> T:
        raise UnknownName(f"unknown {self.kind} {name!r}; choose from {', '.join(self)}")

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {', '.join(self)})"

    def register(self, name: str, entry: T) -> T:
        """Add (or replace) the entry called `name`; returns it."""
        self[name] = entry
        return entry

    @classmethod
    def of_functions(
        cls, kind: str, names: Iterable[str], *namespaces: Mapping[str, Any]
    ) -> Registry[Any]:
        """Each name's function, found by its name: `_<name>` in lower case with `_` for spaces
        (`"USB drive"`: `_usb_drive`), in exactly one of the namespaces (a module's `globals()`)."""
        entries = []
        for name in names:
            key = "_" + name.lower().replace(" ", "_")
            found = [space[key] for space in namespaces if key in space]
            if len(found) != 1:
                raise ValueError(f"{kind} {name!r}: {len(found)} functions {key}, not one")
            entries.append((name, found[0]))
        return cls(kind, entries)

    def names(self) -> list[str]:
        """The registered names, in registration order."""
        return list(self)

    def trait(self, name: str, attr: str, default: Any = None) -> Any:
        """What the class behind `name` says about `attr` (`default`: no such name or attribute).

        The class is the entry itself, or the one a factory was marked with by `builds`."""
        entry = self.get(name)
        return getattr(getattr(entry, "builds", entry), attr, default)
