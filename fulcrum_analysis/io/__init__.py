"""io layer (docs/design/layers.md): sessions as ROS 2 MCAP files, and recordings described/checked.

Reading is three steps: the source (:mod:`.sources`: MCAP, rosbag2 folder, ROS 1 bag -> raw
payloads per topic), the codec (:data:`._cdr.CODECS`: bulk decoding by message type) and the
mapping (:mod:`._mapping`: streams -> :class:`~fulcrum_analysis.session.Session`, checked once).

Public API: :func:`write_session`, :func:`read_session`, :class:`SessionTopics`,
:func:`describe_file` (what ``fulcrum-analysis info`` prints), :func:`validate_file` (what
``fulcrum-analysis validate`` checks). The format itself is specified in ``data_schema/``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fulcrum_analysis.io._format import (
        AXIS_OFFSET_NOTE_DEG,
        CSV_TIME_UNITS,
        CSV_UNITS,
        FORMAT_VERSION,
        FRAME_ID,
        JOINTS_TOPIC,
        LOAD_SOURCES,
        LOAD_TIMES,
        METADATA_NAME,
        QUATERNION_NORM_TOLERANCE,
        TRUTH_PREFIX,
        LoadOptions,
        SessionTopics,
        axis_to_quaternion,
        probe_axis_vector,
        quaternion_to_axis,
    )
    from fulcrum_analysis.io.inspect import (
        ChannelSummary,
        FileDescription,
        ValidationResult,
        check_metadata,
        describe_file,
        validate_file,
    )
    from fulcrum_analysis.io.session_io import (
        convert_recording,
        load_csv_session,
        read_session,
        write_session,
    )
    from fulcrum_analysis.io.sources import is_recording

#: Each public name of the package and the module that defines it, imported when first used:
#: the format's constants and the loading options (:mod:`._format`) without the readers, so that
#: the command line starts in a fraction of a second.
_EXPORTS = {
    "is_recording": "fulcrum_analysis.io.sources",
    "ChannelSummary": "fulcrum_analysis.io.inspect",
    "FileDescription": "fulcrum_analysis.io.inspect",
    "ValidationResult": "fulcrum_analysis.io.inspect",
    "check_metadata": "fulcrum_analysis.io.inspect",
    "describe_file": "fulcrum_analysis.io.inspect",
    "validate_file": "fulcrum_analysis.io.inspect",
    "AXIS_OFFSET_NOTE_DEG": "fulcrum_analysis.io._format",
    "CSV_TIME_UNITS": "fulcrum_analysis.io._format",
    "CSV_UNITS": "fulcrum_analysis.io._format",
    "LOAD_SOURCES": "fulcrum_analysis.io._format",
    "LOAD_TIMES": "fulcrum_analysis.io._format",
    "FORMAT_VERSION": "fulcrum_analysis.io._format",
    "FRAME_ID": "fulcrum_analysis.io._format",
    "JOINTS_TOPIC": "fulcrum_analysis.io._format",
    "METADATA_NAME": "fulcrum_analysis.io._format",
    "QUATERNION_NORM_TOLERANCE": "fulcrum_analysis.io._format",
    "TRUTH_PREFIX": "fulcrum_analysis.io._format",
    "LoadOptions": "fulcrum_analysis.io._format",
    "SessionTopics": "fulcrum_analysis.io._format",
    "axis_to_quaternion": "fulcrum_analysis.io._format",
    "probe_axis_vector": "fulcrum_analysis.io._format",
    "convert_recording": "fulcrum_analysis.io.session_io",
    "load_csv_session": "fulcrum_analysis.io.session_io",
    "quaternion_to_axis": "fulcrum_analysis.io._format",
    "read_session": "fulcrum_analysis.io.session_io",
    "write_session": "fulcrum_analysis.io.session_io",
}

__all__ = [
    "AXIS_OFFSET_NOTE_DEG",
    "CSV_TIME_UNITS",
    "CSV_UNITS",
    "FORMAT_VERSION",
    "FRAME_ID",
    "JOINTS_TOPIC",
    "LOAD_SOURCES",
    "LOAD_TIMES",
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
    "probe_axis_vector",
    "quaternion_to_axis",
    "read_session",
    "validate_file",
    "write_session",
]


def __getattr__(name: str) -> Any:
    """The public names, imported on first use."""
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
