"""One exception type for every problem a user can fix.

The CLI prints its message as a single line and exits non-zero; library users
catch it like any other exception. Messages name the problem and the fix.
"""


class HangnetError(Exception):
    """A user-facing error: bad config, bad input file, incompatible dataset.

    >>> import hangnet
    >>> try:
    ...     hangnet.preset("papr")
    ... except hangnet.HangnetError as exc:
    ...     print(str(exc).split(":")[0])
    unknown preset 'papr'
    """
