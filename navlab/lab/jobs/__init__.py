"""navlab's persistent job queue: jobs are submitted by tools and run by worker processes.

`queue` holds the SQLite state, `handlers` the registry of job kinds, `worker` the loop that
claims jobs and runs each in its own process group, `runner` the entry point of that process.
"""

from navlab.lab.jobs.errors import JobError, JobStateError, UnknownJobError, UnknownKindError
from navlab.lab.jobs.queue import Job, JobQueue, Progress

__all__ = ["Job", "JobError", "JobQueue", "JobStateError", "Progress", "UnknownJobError", "UnknownKindError"]
