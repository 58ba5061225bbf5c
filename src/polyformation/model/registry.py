"""Variants declared once. Each formation law, counting strategy, executor backend, body and
transport is one registered object with a name, a one-line description and its parameters;
the scenario schema, the command's choices and help, the refusals and the docs read the
registries, so a variant added here (or by a plugin, ``load_plugins``) is known everywhere.

Examples
--------
>>> colours = Registry("colour")
>>> _ = colours.register(Variant("red", "warm"))
>>> _ = colours.register(Variant("blue", "cold", aliases=("azure",)))
>>> colours.names(), colours.get("blue").about
(('red', 'blue'), 'cold')
>>> try:
...     colours.get("green")
... except InputError as e:
...     print(e)
unknown colour 'green' (choose from red, blue)
"""

from __future__ import annotations

import importlib
import os
import warnings
from dataclasses import dataclass
from typing import Generic, Iterator, TypeVar

from ..errors import InputError

__all__ = ["Variant", "Registry", "notice", "load_plugins", "PLUGINS_ENV"]

#: Modules to import before any run (comma-separated), so that the variants they register are
#: known to the command and to every robot process it starts (the environment is inherited).
PLUGINS_ENV = "POLYFORMATION_PLUGINS"

def notice(message: str) -> None:
    """Say that a former name was used (a ``FutureWarning``; the command prints it as one line,
    ``polyform: notice: ...``, once per command).

    Examples
    --------
    >>> import warnings
    >>> with warnings.catch_warnings(record=True) as seen:
    ...     warnings.simplefilter("always")
    ...     notice("the option --x is now called --y")
    >>> str(seen[0].message)
    'the option --x is now called --y'
    """
    warnings.warn(message, FutureWarning, stacklevel=3)


@dataclass(frozen=True)
class Variant:
    """One registered variant: ``name``, a one-line ``about``, the scenario or command
    ``params`` it reads, and former names (``aliases``) that still work with a notice.

    Examples
    --------
    >>> Variant("numpy", "all robots at once", params=("batch",)).params
    ('batch',)
    """

    name: str
    about: str
    params: tuple[str, ...] = ()
    aliases: tuple[str, ...] = ()


V = TypeVar("V", bound=Variant)


class Registry(Generic[V]):
    """The variants of one kind, in the order they were registered.

    Examples
    --------
    >>> r = Registry("law")
    >>> _ = r.register(Variant("a", "first"))
    >>> "a" in r, len(r), r.choices(), r.help()
    (True, 1, 'a', 'a: first')
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, V] = {}
        self._aliases: dict[str, str] = {}

    def register(self, variant: V, *, replace: bool = False) -> V:
        """Add ``variant`` (``replace=True`` to change one already there); returns it.

        Examples
        --------
        >>> r = Registry("law")
        >>> r.register(Variant("a", "first")).name
        'a'
        """
        if not replace and variant.name in self._items:
            raise ValueError(f"a {self.kind} named {variant.name!r} is registered already")
        self._items[variant.name] = variant
        for old in variant.aliases:
            self._aliases[old] = variant.name
        return variant

    def unregister(self, name: str) -> None:
        """Remove a variant (a plugin's, in tests).

        Examples
        --------
        >>> r = Registry("law"); _ = r.register(Variant("a", "first")); r.unregister("a")
        >>> r.names()
        ()
        """
        variant = self._items.pop(name)
        for old in variant.aliases:
            self._aliases.pop(old, None)

    def canonical(self, name: str) -> str:
        """The registered name for ``name`` (a former name gives a one-line notice), or an
        ``InputError`` naming the choices.

        Examples
        --------
        >>> r = Registry("strategy")
        >>> _ = r.register(Variant("echo", "an echo", aliases=("fast",)))
        >>> r.canonical("echo")
        'echo'
        """
        if name in self._items:
            return name
        if name in self._aliases:
            new = self._aliases[name]
            notice(f"the {self.kind} '{name}' is now called '{new}'")
            return new
        raise InputError(f"unknown {self.kind} '{name}' (choose from {', '.join(self._items)})")

    def get(self, name: str) -> V:
        """The variant called ``name`` (or a former name of it).

        Examples
        --------
        >>> r = Registry("law"); _ = r.register(Variant("a", "first"))
        >>> r.get("a").about
        'first'
        """
        return self._items[self.canonical(name)]

    def names(self) -> tuple[str, ...]:
        """The registered names, in order.

        Examples
        --------
        >>> Registry("law").names()
        ()
        """
        return tuple(self._items)

    def choices(self, sep: str = " | ") -> str:
        """The names for a command's help (``a | b``).

        Examples
        --------
        >>> r = Registry("law")
        >>> _ = r.register(Variant("a", "x")); _ = r.register(Variant("b", "y"))
        >>> r.choices()
        'a | b'
        """
        return sep.join(self._items)

    def help(self) -> str:
        """Each name with its description, for help texts and docs.

        Examples
        --------
        >>> r = Registry("law")
        >>> _ = r.register(Variant("a", "x")); _ = r.register(Variant("b", "y"))
        >>> r.help()
        'a: x; b: y'
        """
        return "; ".join(f"{v.name}: {v.about}" for v in self._items.values())

    def __contains__(self, name: object) -> bool:
        return name in self._items or name in self._aliases

    def __iter__(self) -> Iterator[V]:
        return iter(list(self._items.values()))

    def __len__(self) -> int:
        return len(self._items)


def load_plugins(names: str | None = None) -> list[str]:
    """Import the plugin modules named in ``names`` or in ``$POLYFORMATION_PLUGINS``
    (comma-separated); each registers its variants when imported. A module that cannot be
    imported is an ``InputError`` with its name.

    Examples
    --------
    >>> load_plugins("")
    []
    """
    text = os.environ.get(PLUGINS_ENV, "") if names is None else names
    done = []
    for name in (n.strip() for n in text.split(",")):
        if not name:
            continue
        try:
            importlib.import_module(name)
        except ImportError as e:
            raise InputError(f"cannot import the plugin {name!r} named in ${PLUGINS_ENV}: "
                             f"{e}") from None
        done.append(name)
    return done
