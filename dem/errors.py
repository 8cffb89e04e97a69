"""Errors of the DEM engine."""


class InputError(ValueError):
    """Bad user input (a scene file, a setting): the message names what is wrong and how to fix it."""


class SimulationError(RuntimeError):
    """The run became unstable or invalid; the message names the likely cause."""
