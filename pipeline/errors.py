"""The errors a stage raises for bad input or a broken setup (docs/architecture.md, "Errors").

Every one carries a message a user can act on; the CLI prints it and exits 2. A trial
that finds no feasible grasp is a *result*, never one of these.
"""

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1


class PipelineError(Exception):
    """Base of every error a stage raises on purpose."""


class InvalidInputError(PipelineError, ValueError):
    """An argument has the wrong shape, dtype, range or content (NaN, bad face index...)."""


class UnknownNameError(PipelineError, LookupError):
    """A name (object, part, method, region) that is not one of the valid ones.

    The message lists the valid names.
    """

    def __init__(self, kind: str, name: str | None = None, valid=()):
        # UnknownNameError(message) is accepted too: Celery re-creates a task's exception
        # on the client from its message alone.
        self.kind, self.name, self.valid = kind, name, tuple(valid)
        message = kind if name is None else f"unknown {kind} {name!r}; valid: {', '.join(self.valid)}"
        super().__init__(message)

    def __str__(self) -> str:  # LookupError would repr() the message otherwise
        return self.args[0]


class EmptyInputError(PipelineError):
    """Nothing to work on: an empty scene, an empty cloud, an empty region."""


class ReconstructionError(PipelineError):
    """Surface reconstruction produced no usable mesh."""


class UnreachableError(PipelineError):
    """A pose the robot cannot reach (IK failed beyond tolerance)."""
