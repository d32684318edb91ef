"""Readers and writers: the only part of mocap that knows file formats.

Readers validate and turn every problem into :class:`mocap.core.errors.InputFileError`
(file, row, field); writers are atomic (temporary file in the same folder, then rename).
"""
