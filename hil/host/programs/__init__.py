"""Host programs of the scenarios, by kind (they use drivers and controllers only).

Each is a :class:`hil.host.program.HostProgram`; a scenario names one in ``[scenario]
program``. :data:`PROGRAMS` imports a program's module the first time its kind is looked
up (a scenario runs one; each program pulls its drivers and controllers), and a program
imports heavy synthesis (python-control, scipy.signal) only where it uses it.
"""

from hil.params import LazyRegistry

#: program kind -> its class (imported when first looked up); in this order in
#: docs/PARAMETERS.md
PROGRAMS = LazyRegistry(
    {
        "cell_safety": "hil.host.programs.cell_safety:CellSafetyProgram",
        "current_loop": "hil.host.programs.current_loop:CurrentLoopProgram",
        "ft_redundancy": "hil.host.programs.ft_redundancy:FtRedundancyProgram",
        "impact_study": "hil.host.programs.impact_study:ImpactStudyProgram",
        "impedance": "hil.host.programs.impedance:ImpedanceProgram",
        "jr3_payload": "hil.host.programs.jr3_payload:Jr3PayloadProgram",
        "machining": "hil.host.programs.machining:MachiningProgram",
        "manipulator": "hil.host.programs.manipulator:ManipulatorProgram",
        "machining_stiffness": "hil.host.programs.machining_stiffness:StiffnessCompensationProgram",
        "tentacle": "hil.host.programs.tentacle:TentacleProgram",
        "tentacle_visual_servo": (
            "hil.host.programs.tentacle_visual_servo:TentacleVisualServoProgram"
        ),
    }
)
