"""The figure worker of :mod:`mocap.pipeline.figures_ahead`: ``python -m mocap.pipeline.figure_worker FOLDER``.

Reads one request path per line on stdin: a pickle of ``(figure names, outputs)``. Draws
each figure it can claim (:func:`~mocap.pipeline.figures_ahead.claim`: the report stage
may have taken it back) with :func:`mocap.report.draw_figures`, pickles what it drew next
to the request (``.out``) and answers ``ok <request>`` (or ``failed <request>``) on one
line of stdout; its first line, ``ready``, says it has imported matplotlib. It ends at the
end of its input, or when its parent is gone, and removes FOLDER, the request folder.
Ctrl-C is ignored: the parent process decides when to stop.
"""

from __future__ import annotations

import pickle
import shutil
import signal
import sys
from pathlib import Path


def main(folder: str | None = None) -> None:
    """Serve requests until the end of stdin, then remove ``folder`` (the request folder,
    also the first command-line argument): the parent may have been killed."""
    folder = folder if folder is not None else (sys.argv[1] if len(sys.argv) > 1 else None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    answers = sys.stdout.buffer
    sys.stdout = sys.stderr            # nothing drawn may write into the answers
    try:
        from matplotlib import figure  # noqa: F401 - import the drawing stack before the first request
        from matplotlib.backends import backend_agg  # noqa: F401

        from mocap.pipeline.figures_ahead import claim
        from mocap.report import draw_figures

        _answer(answers, "ready")
        for line in sys.stdin.buffer:
            request = Path(line.decode().strip())
            _answer(answers, f"{_serve(request, claim, draw_figures)} {request}")
    except BrokenPipeError:            # the parent is gone
        pass
    finally:
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)


def _serve(request: Path, claim, draw_figures) -> str:
    """Draw what can be claimed of one request; "ok" or "failed"."""
    try:
        with open(request, "rb") as fh:
            names, outputs = pickle.load(fh)
        request.unlink()               # read: its tens of MB need not wait for the answer
        body = {}
        for name in names:
            if claim(request, name):
                body.update(draw_figures([name], outputs))
        with open(request.with_suffix(".out"), "wb") as fh:
            pickle.dump(body, fh, protocol=pickle.HIGHEST_PROTOCOL)
        return "ok"
    except Exception:  # noqa: BLE001 - the parent draws the figures itself
        return "failed"


def _answer(stream, text: str) -> None:
    stream.write(f"{text}\n".encode())
    stream.flush()


if __name__ == "__main__":
    main()
