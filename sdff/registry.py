"""The one registry of choices: differentiators, feedforward structures, learners, initial values.

Every entry is registered next to its implementation with a decorator (as dm_control's
``@SUITE.add`` in ``suite/cartpole.py``)::

    @DIFFERENTIATORS.add("multirate", "Multirate ZOH differentiator: ...", equation="eq. (23)")
    class MultirateZOHDifferentiator(Differentiator):
        ...

and built by name through its factory (``DIFFERENTIATORS.create("multirate", Ts)``). The
command lines (``sdff``, ``hil``) and the scenario validation read their choices from here, so
adding a differentiator, a structure or a learner is one decorated implementation. A registry
knows the modules that hold its entries (:attr:`Registry.providers`) and imports them on the
first question about its entries, so that importing this module (``hil --help``) stays cheap.

The registries are :data:`DIFFERENTIATORS` (``sdff.differentiators``), :data:`STRUCTURES`
(``sdff.structure``), :data:`LEARNERS` (``sdff.ilc``, ``sdff.lifted_ilc``, ``sdff.rational``)
and :data:`INITIAL` (the initial parameters of a campaign; entries without a factory, the
campaign builder knows what each means).

Other packages add entries without editing this project, through entry points (as
:mod:`sdff.plugins` does for Table 1's plants and Gymnasium's ``entry_point="module:attr"``):
a registry made with ``entry_points="group"`` lists every entry point of that group by name,
without importing it, and loads it on first use. The entry point names either a factory
(``name = "pkg.mod:Factory"``: registered under the entry point's name, its summary the first
line of its docstring) or a module that registers the entry itself with the decorator
(``name = "pkg.mod"``). The groups are :data:`ENTRY_POINT_GROUPS`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable, Iterator, TypeVar

__all__ = ["Choice", "Registry", "ENTRY_POINT_GROUPS", "DIFFERENTIATORS", "STRUCTURES", "LEARNERS", "INITIAL", "REGISTRIES", "names",
           "describe", "check_choice", "registry"]

T = TypeVar("T")


@dataclass(frozen=True)
class Choice:
    """One registered option.

    Attributes
    ----------
    name : str
        The name used on command lines and in scenario files.
    summary : str
        One sentence for ``--help``.
    equation : str
        Where the paper defines it (e.g. ``"eq. (23)"``), or "" if it does not.
    campaign : bool
        Whether an emulator campaign can use it (the single-rate ZOH differentiator has
        poles at z = -1 and is for the SISO studies only).
    factory : callable or None
        What builds it (a class or a function); ``None`` for a plain choice.
    """

    name: str
    summary: str
    equation: str = ""
    campaign: bool = True
    factory: Callable[..., Any] | None = None


class Registry:
    """Named choices of one kind, each with a factory, registered next to the implementation.

    Parameters
    ----------
    kind : str
        What the entries are (``"differentiator"``), for messages.
    providers : tuple of str
        Modules whose import registers the entries; imported on the first look-up.
    lazy : dict of str -> str, optional
        Entries known by name before their module is imported (Gymnasium's
        ``entry_point``): name -> the module that registers it, imported when the entry is
        first used (a heavy dependency, e.g. the Rerun SDK, loads only then).
    entry_points : str, optional
        An entry-point group whose entries other packages provide (``name = "module:attr"``
        or ``name = "module"``): listed by name at the first look-up, loaded on first use.
    """

    def __init__(self, kind: str, providers: tuple[str, ...] = (), *, lazy: dict[str, str] | None = None,
                 entry_points: str | None = None) -> None:
        self.kind = kind
        self.providers = tuple(providers)
        self.lazy = dict(lazy or {})
        self.entry_point_group = entry_points
        self._plugins: dict[str, metadata.EntryPoint] = {}
        self._entries: dict[str, Choice] = {}
        self._loaded = not self.providers and entry_points is None

    def add(self, name: str, summary: str, *, equation: str = "", campaign: bool = True
            ) -> Callable[[T], T]:
        """Decorator registering a class or factory function under ``name``."""
        def deco(factory: T) -> T:
            self.register(Choice(name, summary, equation, campaign, factory))  # type: ignore[arg-type]
            return factory
        return deco

    def register(self, choice: Choice) -> Choice:
        """Register ``choice`` (a name may be registered once; re-importing a provider is harmless)."""
        old = self._entries.get(choice.name)
        if old is not None and old.factory is not None and choice.factory is not None and (
                getattr(old.factory, "__qualname__", None) != getattr(choice.factory, "__qualname__", None)):
            raise ValueError(f"{self.kind} name must be unique; got {choice.name!r} registered twice "
                             f"({old.factory!r} and {choice.factory!r})")
        self._entries[choice.name] = choice
        return choice

    def _load(self) -> None:
        if not self._loaded:
            self._loaded = True
            for mod in self.providers:
                importlib.import_module(mod)
            if self.entry_point_group:
                for ep in metadata.entry_points(group=self.entry_point_group):
                    if ep.name not in self._entries and ep.name not in self.lazy:
                        self._plugins[ep.name] = ep

    def reload_entry_points(self) -> None:
        """Look the entry-point group up again (after a package was installed in this process)."""
        self._plugins.clear()
        if self.entry_point_group:
            for ep in metadata.entry_points(group=self.entry_point_group):
                if ep.name not in self._entries and ep.name not in self.lazy:
                    self._plugins[ep.name] = ep

    def _load_plugin(self, name: str) -> None:
        ep = self._plugins.get(name)
        if ep is None or name in self._entries:
            return
        try:
            obj = ep.load()
        except Exception as exc:  # a broken plug-in names itself, never a bare traceback from importlib
            raise LookupError(f"{self.kind} {name!r} (entry point {ep.value!r} of group {ep.group!r}) "
                              f"could not be loaded: {type(exc).__name__}: {exc}") from exc
        if name not in self._entries:  # a factory, not a module that registered itself
            if not callable(obj):
                raise LookupError(f"{self.kind} {name!r}: entry point {ep.value!r} of group {ep.group!r} must name "
                                  f"a factory (module:attr) or a module that registers {name!r}; got {obj!r}")
            doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
            self.register(Choice(name, doc[0] if doc else f"{self.kind} from {ep.value}", factory=obj))

    def entries(self) -> dict[str, Choice]:
        """Name -> :class:`Choice`, in the order of :meth:`names` (lazy entries imported)."""
        self._load()
        for name in [*self.lazy, *self._plugins]:
            self._load_lazy(name)
        return {c.name: c for c in self._ordered()}

    def _load_lazy(self, name: str) -> None:
        if name in self._plugins:
            self._load_plugin(name)
            return
        if name in self.lazy and name not in self._entries:
            importlib.import_module(self.lazy[name])
            if name not in self._entries:
                raise LookupError(f"{self.kind} {name!r} must be registered by module {self.lazy[name]!r}; it is not")

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __contains__(self, name: object) -> bool:
        return name in self.names()

    def __getitem__(self, name: str) -> Choice:
        return self.get(name)

    def _ordered(self) -> list[Choice]:
        """Entries in the order of their providers (then of registration), whatever imported them first."""
        rank = {m: i for i, m in enumerate(self.providers)}
        seq = list(self._entries.values())
        return sorted(seq, key=lambda c: (rank.get(getattr(c.factory, "__module__", None), len(rank)), seq.index(c)))

    def names(self, *, campaign: bool = False) -> list[str]:
        """Registered names (only those an emulator campaign can use when ``campaign``); lazy entries
        are listed without importing them."""
        self._load()
        out = [c.name for c in self._ordered() if c.campaign or not campaign]
        return out + [n for n in [*self.lazy, *self._plugins] if n not in self._entries]

    def get(self, name: str, *, campaign: bool = False, key: str | None = None) -> Choice:
        """The entry ``name``; a ValueError naming ``key`` (default the kind) and the choices."""
        ok = self.names(campaign=campaign)
        if not isinstance(name, str) or name not in ok:
            raise ValueError(f"{key or self.kind} must be one of {ok}; got {key or self.kind}={name!r}")
        self._load_lazy(name)
        return self._entries[name]

    def create(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """Build entry ``name`` with its factory: ``factory(*args, **kwargs)``."""
        choice = self.get(name)
        if choice.factory is None:
            raise TypeError(f"{self.kind} {name!r} is a plain choice without a factory")
        return choice.factory(*args, **kwargs)


#: Kind -> the entry-point group through which other packages add entries of that kind
#: (``[project.entry-points."sdff.learners"]`` in their ``pyproject.toml``). ``hil`` uses the
#: same mechanism for ``hil.sinks`` and ``hil.transports``.
ENTRY_POINT_GROUPS: dict[str, str] = {"differentiator": "sdff.differentiators", "structure": "sdff.structures",
                                      "learner": "sdff.learners"}

DIFFERENTIATORS = Registry("differentiator", ("sdff.differentiators",), entry_points="sdff.differentiators")
STRUCTURES = Registry("structure", ("sdff.structure",), entry_points="sdff.structures")
LEARNERS = Registry("learner", ("sdff.ilc", "sdff.lifted_ilc", "sdff.rational"), entry_points="sdff.learners")
INITIAL = Registry("initial")
INITIAL.register(Choice("zero", "Start learning from theta = 0."))
INITIAL.register(Choice("model", "Start from the nominal rigid-body parameters (mass, inertia, stiffness, damping)."))

#: Kind -> registry.
REGISTRIES: dict[str, Registry] = {"differentiator": DIFFERENTIATORS, "structure": STRUCTURES, "learner": LEARNERS,
                                   "initial": INITIAL}


def registry(kind: str) -> Registry:
    """The registry of ``kind`` (``"differentiator"``, ``"structure"``, ``"learner"``, ``"initial"``)."""
    if kind not in REGISTRIES:
        raise ValueError(f"kind must be one of {sorted(REGISTRIES)}; got kind={kind!r}")
    return REGISTRIES[kind]


def names(kind: str, *, campaign: bool = False) -> list[str]:
    """Registered names of ``kind``.

    Parameters
    ----------
    kind : str
        ``"differentiator"``, ``"structure"``, ``"learner"`` or ``"initial"``.
    campaign : bool
        Only the choices an emulator campaign can use.
    """
    return registry(kind).names(campaign=campaign)


def describe(kind: str, *, campaign: bool = False) -> str:
    """``"name: summary ..."`` for a ``--help`` text."""
    reg = registry(kind).entries()
    return " ".join(f"{n}: {reg[n].summary}" for n in names(kind, campaign=campaign))


def check_choice(kind: str, value: object, *, campaign: bool = False, key: str | None = None) -> str:
    """``value`` if it is a registered ``kind``, else a ValueError naming the key and the choices."""
    return registry(kind).get(value, campaign=campaign, key=key).name  # type: ignore[arg-type]
