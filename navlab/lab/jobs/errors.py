"""Errors of the job queue; messages say what was wrong and what to do."""

from navlab.sim.errors import NavlabError


class JobError(NavlabError):
    """Base class of the job queue's errors."""


class UnknownJobError(JobError):
    """No job with this id exists in the lab."""


class UnknownKindError(JobError):
    """A job kind that no handler is registered for."""


class JobStateError(JobError):
    """The operation does not fit the job's state (e.g. cancelling a finished job)."""
