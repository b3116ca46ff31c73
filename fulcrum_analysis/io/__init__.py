"""io layer (see DESIGN.md §2): sessions as ROS 2 MCAP files, and MCAP files described/checked.

Public API: :func:`write_session`, :func:`read_session`, :class:`SessionTopics`,
:func:`describe_file` (what ``fulcrum-analysis info`` prints), :func:`validate_file` (what
``fulcrum-analysis validate`` checks). The format itself is specified in ``data_schema/``.
"""

from fulcrum_analysis.io.inspect import (
    ChannelSummary,
    FileDescription,
    ValidationResult,
    check_metadata,
    describe_file,
    validate_file,
)
from fulcrum_analysis.io.session_io import (
    FORMAT_VERSION,
    FRAME_ID,
    METADATA_NAME,
    QUATERNION_NORM_TOLERANCE,
    TRUTH_PREFIX,
    SessionTopics,
    axis_to_quaternion,
    quaternion_to_axis,
    read_session,
    write_session,
)

__all__ = [
    "FORMAT_VERSION",
    "FRAME_ID",
    "METADATA_NAME",
    "QUATERNION_NORM_TOLERANCE",
    "TRUTH_PREFIX",
    "ChannelSummary",
    "FileDescription",
    "SessionTopics",
    "ValidationResult",
    "axis_to_quaternion",
    "check_metadata",
    "describe_file",
    "quaternion_to_axis",
    "read_session",
    "validate_file",
    "write_session",
]
