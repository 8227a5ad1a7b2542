"""The user-facing error of the pipelines, in a module that imports nothing heavy.

Spawned worker processes (:mod:`study.common.parallel`) and both command lines import it
without loading pandas, pyarrow or the library.
"""


class StudyError(ValueError):
    """A user-facing error of a pipeline (bad config, bad input, unwritable output).

    Printed as one line ``error: <message>`` with exit status 2 by both command lines.
    """
