"""The one base class of the station's own errors.

Every error raised for bad input the caller can fix (a robot file, joints, a pose, solve
options, settings) derives from `DpsoError`, so the REST layer answers it with 422 and its
message, while any other exception stays a bug (a 500 that gets logged), not a silent 422.
"""

from __future__ import annotations


class DpsoError(Exception):
    """Invalid input named in the message; callers may show it as it is."""
