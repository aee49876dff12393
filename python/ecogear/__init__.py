"""ecogear: learned ecological gearshift MPC, compiled to allocation-free C for ECUs."""

__version__ = "0.1.0"
