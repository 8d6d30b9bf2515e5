"""The exceptions the pure core raises: small, named for what went wrong."""


class FormationError(Exception):
    """Base of every error this project raises on purpose."""


class ShapeError(FormationError, ValueError):
    """An array has the wrong shape or dtype for the function it was given to."""


class GraphError(FormationError, ValueError):
    """A communication graph breaks Assumption 1 or is malformed."""


class ParameterError(FormationError, ValueError):
    """A gain or limit is outside the range the theory (or physics) allows."""
