"""Errors of the DEM engine."""


class InputError(ValueError):
    """Bad user input (a scene file, a setting): the message names what is wrong and how to fix it."""


class SimulationError(RuntimeError):
    """The run became unstable or invalid; the message names the likely cause."""


class Stopped(Exception):
    """A study or discovery stopped at its caller's request (should_stop); the runs finished are kept."""


class LayingError(InputError):
    """The laying crossed the overlap bound (a setting made it unphysical): the message names the
    phase, the step and a setting that keeps the bound."""
