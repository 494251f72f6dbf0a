"""World couplings: plants that several devices share, and what acts on them from outside.

A cell names its world (``[cell] world``, ``"none"`` for no coupling) and may configure
it in a ``[world]`` table, validated by the world's class (a bad key or value fails
before anything starts, naming file, key and accepted values). One module per world,
each world a :class:`hil.worlds.base.World` (kind, PARAMS, parse, the devices it needs);
:data:`WORLDS` lists them.
"""

from __future__ import annotations

from hil.params import LazyRegistry

#: ``[cell] world`` of a cell whose devices share no plant
NO_WORLD = "none"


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
