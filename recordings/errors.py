"""Exceptions of the recordings package: one root, typed children."""


class RecordingError(Exception):
    """Root of every error raised by :mod:`recordings`."""


class NotMcapError(RecordingError):
    """The file is not an MCAP file."""


class FormatError(RecordingError):
    """The file is MCAP but not a topo-nbv recording (or of an unsupported version)."""


class WriterError(RecordingError):
    """Writing failed (disk full, permission denied, file exists, ...)."""


class MetadataError(FormatError):
    """A topo-nbv metadata record is malformed (missing keys, unparsable values): damage
    in a file of ours, unlike a newer format version."""


class CorruptRecordingError(RecordingError):
    """A CRC or structural check failed."""


class InvalidCaptureError(WriterError):
    """The capture given to the writer is malformed; nothing was written, the writer
    stays usable."""


class NotASessionError(RecordingError):
    """The path holds no recording (no segment files)."""


class InvalidNameError(RecordingError, ValueError):
    """An object name or session id that cannot be used as a directory name."""


class MeshFormatError(RecordingError):
    """A mesh blob (e.g. the ``ground_truth_mesh.ply`` attachment) is malformed."""
