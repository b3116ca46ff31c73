"""io layer (docs/design/layers.md): sessions as ROS 2 MCAP files, and recordings described/checked.

Reading is three steps: the source (:mod:`._source`: MCAP, rosbag2 folder, ROS 1 bag -> raw
payloads per topic), the codec (:data:`._cdr.CODECS`: bulk decoding by message type) and the
mapping (:mod:`._mapping`: streams -> :class:`~fulcrum_analysis.session.Session`, checked once).

Public API: :func:`write_session`, :func:`read_session`, :class:`SessionTopics`,
:func:`describe_file` (what ``fulcrum-analysis info`` prints), :func:`validate_file` (what
``fulcrum-analysis validate`` checks). The format itself is specified in ``data_schema/``.
"""

from fulcrum_analysis.io._source import is_recording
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
    LoadOptions,
    SessionTopics,
    axis_to_quaternion,
    convert_recording,
    load_csv_session,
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
    "LoadOptions",
    "SessionTopics",
    "ValidationResult",
    "axis_to_quaternion",
    "check_metadata",
    "convert_recording",
    "describe_file",
    "is_recording",
    "load_csv_session",
    "quaternion_to_axis",
    "read_session",
    "validate_file",
    "write_session",
]
