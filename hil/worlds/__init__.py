"""World couplings: plants that several devices share, and what acts on them from outside.

A cell names its world (``[cell] world``, ``"none"`` for no coupling) and may configure
it in a ``[world]`` table, validated by the world's class (a bad key or value fails
before anything starts, naming file, key and accepted values). One module per world,
each world a :class:`hil.worlds.base.World` (kind, PARAMS, parse, the devices it needs);
:data:`WORLDS` lists them.
"""

from __future__ import annotations

from collections.abc import Iterator, MutableMapping
from importlib import import_module

#: ``[cell] world`` of a cell whose devices share no plant
NO_WORLD = "none"


class LazyRegistry(MutableMapping):
    """``{kind: class}`` like :func:`hil.params.registry`, but each class is imported
    the first time it is looked up: a cell names one world (the default cell none), and
    importing every world with its plants cost ``hil up`` a tenth of its start-up (the
    tree has no bytecode cache). The kinds are listed with the module and class that
    define them; a class whose own ``kind`` differs is an error when it loads."""

    def __init__(self, where: dict[str, str]):
        self._where = dict(where)  # kind -> "module:Class"
        self._loaded: dict[str, type] = {}

    def __getitem__(self, kind: str) -> type:
        cls = self._loaded.get(kind)
        if cls is None:
            module, _, name = self._where[kind].partition(":")
            cls = getattr(import_module(module), name)
            if getattr(cls, "kind", None) != kind:
                raise TypeError(
                    f"{self._where[kind]} is listed as {kind!r} but its kind is "
                    f"{getattr(cls, 'kind', None)!r}"
                )
            self._loaded[kind] = cls
        return cls

    def __setitem__(self, kind: str, cls: type) -> None:
        self._where[kind] = f"{cls.__module__}:{cls.__qualname__}"
        self._loaded[kind] = cls

    def __delitem__(self, kind: str) -> None:
        del self._where[kind]
        self._loaded.pop(kind, None)

    def __iter__(self) -> Iterator[str]:
        return iter(self._where)

    def __len__(self) -> int:
        return len(self._where)

    def __contains__(self, kind: object) -> bool:
        return kind in self._where


#: world kind -> its class (imported when first looked up)
WORLDS = LazyRegistry(
    {
        "tentacle": "hil.worlds.tentacle:TentacleWorld",
        "linear_axis": "hil.worlds.linear_axis:LinearAxisWorld",
        "xy_rod": "hil.worlds.xy_rod:XyRodWorld",
        "ft_shell": "hil.worlds.ft:FtShellWorld",
        "ft_planar": "hil.worlds.ft:FtPlanarWorld",
        "jr3_payload": "hil.worlds.jr3_payload:Jr3PayloadWorld",
        "cell_safety": "hil.worlds.cell_safety:CellSafetyWorld",
        "machining": "hil.worlds.machining:MachiningWorld",
        "two_link_arm": "hil.worlds.two_link_arm:TwoLinkArmWorld",
        "impact_study": "hil.worlds.impact_study:ImpactStudyWorld",
    }
)
