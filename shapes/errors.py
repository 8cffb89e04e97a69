"""User-facing input errors of the shapes package."""


class InputError(ValueError):
    """Bad user input (a photo, a scale, a template file): the message names what and how to fix it."""
