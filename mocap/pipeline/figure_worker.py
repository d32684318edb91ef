"""The figure worker of :mod:`mocap.pipeline.figures_ahead`: ``python -m mocap.pipeline.figure_worker``.

Reads one request path per line on stdin: a pickle of ``(figure names, outputs)``. Draws
each figure it can claim (:func:`~mocap.pipeline.figures_ahead.claim`: the report stage
may have taken it back) with :func:`mocap.report.draw_figures`, pickles what it drew next
to the request (``.out``) and answers ``ok <request>`` (or ``failed <request>``) on one
line of stdout; its first line, ``ready``, says it has imported matplotlib. Ends at the end of its input, removing the request folder. Ctrl-C is ignored: the parent process
decides when to stop.
"""

from __future__ import annotations

import pickle
import shutil
import signal
import sys
from pathlib import Path


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    answers = sys.stdout.buffer
    sys.stdout = sys.stderr            # nothing drawn may write into the answers
    from matplotlib import figure  # noqa: F401 - import the drawing stack before the first request
    from matplotlib.backends import backend_agg  # noqa: F401

    from mocap.pipeline.figures_ahead import claim
    from mocap.report import draw_figures

    answers.write(b"ready\n")
    answers.flush()
    folder = None
    for line in sys.stdin.buffer:
        request = Path(line.decode().strip())
        folder = request.parent
        try:
            with open(request, "rb") as fh:
                names, outputs = pickle.load(fh)
            body = {}
            for name in names:
                if claim(request, name):
                    body.update(draw_figures([name], outputs))
            with open(request.with_suffix(".out"), "wb") as fh:
                pickle.dump(body, fh, protocol=pickle.HIGHEST_PROTOCOL)
            answers.write(f"ok {request}\n".encode())
        except Exception:  # noqa: BLE001 - the parent draws the figures itself
            answers.write(f"failed {request}\n".encode())
        answers.flush()
    if folder is not None:             # the parent is gone (or done): leave no request behind
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
