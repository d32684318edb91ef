"""The synthetic lab: cameras, a calibration cube and a tool pivoting in a trocar, with exact truth.

:func:`make_session` (:mod:`~mocap.synth.lab`) builds a session in memory;
:func:`write_session` (:mod:`~mocap.synth.session`) writes it in the session layout of
docs/formats.md, with its truth in ``truth/``.
"""

from .lab import make_session

__all__ = ["make_session", "write_session"]


def __getattr__(name):
    if name == "write_session":
        from .session import write_session

        return write_session
    raise AttributeError(f"module 'mocap.synth' has no attribute {name!r}")
